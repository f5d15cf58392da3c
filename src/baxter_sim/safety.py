"""A controller's safety layer, the parts that do not need the running simulation: how far
a first point may jump (:data:`JUMP_TOLERANCE`), tracking tolerances (:class:`Tolerances`,
like joint_trajectory_controller's path and goal tolerances), the self-collision check
of a path (:class:`~baxter_sim.pathcheck.PathChecker`, the retargeter's mesh checker) and :func:`check_motion`, which
checks a trajectory against the robot's state with them before it runs.
:meth:`baxter_sim.sim.BaxterSim.check_motion` and :meth:`~baxter_sim.sim.BaxterSim.execute`
(:mod:`baxter_sim.executor`) apply them. No pybullet.

Units: rad (m for the fingers), seconds.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .pathcheck import MAX_PATH_POINTS, PATH_COLLISION_MARGIN, PATH_RESOLUTION, PathChecker
from .validate import TrajectoryError

__all__ = ["DEFAULT_TOLERANCES", "JUMP_TOLERANCE", "JointTolerance", "JointTolerances", "MAX_PATH_POINTS",
           "PATH_COLLISION_MARGIN", "PATH_RESOLUTION", "PathChecker", "START_STATE_AGE", "START_STATE_EVERY",
           "Tolerances", "check_motion"]


#: rad (m for fingers): how far a first point may lie beyond what its joint's velocity limit
#: covers in the point's ``time_from_start`` from where the robot is (rounding, a state a few ms old)
JUMP_TOLERANCE = 0.05
#: s: the first point may also start from any setpoint of the last this many seconds: the
#: retarget node plans from the latest /baxter/joint_states, which while the robot moves
#: lags by tens of ms plus its planning time
START_STATE_AGE = 1.0
START_STATE_EVERY = 0.01  #: s between the recorded setpoints


@dataclass(frozen=True)
class JointTolerance:
    """One joint's tolerance, like control_msgs/JointTolerance: position (rad or m) and velocity
    (rad/s or m/s) of |measured - setpoint|; ``math.inf``: not checked."""

    position: float = math.inf
    velocity: float = math.inf


@dataclass(frozen=True)
class Tolerances:
    """Tracking tolerances of a trajectory, like joint_trajectory_controller's (rad or m, any joint).

    ``path``: the largest |measured - setpoint| while it runs; ``goal``: |measured - last
    point| to be reached within ``goal_time`` s after its end. Exceeded: the trajectory is
    aborted and the robot holds where it is. ``path_joints`` / ``goal_joints``: (joint name,
    :class:`JointTolerance`) pairs that replace ``path`` / ``goal`` for those joints (and add a
    velocity tolerance), as a FollowJointTrajectory goal's ``path_tolerance`` and ``goal_tolerance`` do.
    """

    path: float = 0.2
    goal: float = 0.02
    goal_time: float = 0.5
    path_joints: tuple[tuple[str, JointTolerance], ...] = ()
    goal_joints: tuple[tuple[str, JointTolerance], ...] = ()

    def for_joints(self, names: Sequence[str]) -> "JointTolerances":
        """The per-joint arrays for a trajectory of the joints ``names``."""
        def arrays(default: float, joints) -> tuple[np.ndarray, np.ndarray]:
            pos, vel = np.full(len(names), float(default)), np.full(len(names), math.inf)
            given = dict(joints)
            for k, n in enumerate(names):
                if n in given:
                    pos[k], vel[k] = given[n].position, given[n].velocity
            return pos, vel

        return JointTolerances(tuple(names), *arrays(self.path, self.path_joints), *arrays(self.goal, self.goal_joints),
                               float(self.goal_time))


@dataclass(frozen=True)
class JointTolerances:
    """:class:`Tolerances` for one trajectory's joints, as arrays (``math.inf``: not checked)."""

    names: tuple[str, ...]
    path_position: np.ndarray
    path_velocity: np.ndarray
    goal_position: np.ndarray
    goal_velocity: np.ndarray
    goal_time: float

    @staticmethod
    def _worst(err: np.ndarray, tol: np.ndarray) -> int | None:
        """The joint that exceeds its tolerance by the most, or None."""
        over = err - tol
        j = int(np.argmax(over))
        return j if over[j] > 0 else None

    def path_violation(self, q, q_des, v, v_des, t_into: float) -> str:
        """Why the measured ``q``, ``v`` are out of the path tolerance around the setpoint ``q_des``,
        ``v_des`` ``t_into`` s into the trajectory; "" when they are within it."""
        for what, err, tol in (("", np.abs(q - q_des), self.path_position),
                               ("'s velocity", np.abs(v - v_des), self.path_velocity)):
            j = self._worst(err, tol)
            if j is not None:
                return (f"path tolerance exceeded: {self.names[j]}{what} is {err[j]:.3g} from its setpoint "
                        f"{t_into:.3g} s into the trajectory (tolerance {tol[j]:g})")
        return ""

    def goal_violation(self, q, q_goal, v) -> str:
        """Why ``q``, ``v`` are not at the goal ``q_goal`` (at rest, within the goal tolerance); "" when they are."""
        for what, err, tol in (("", np.abs(q - q_goal), self.goal_position),
                               ("'s velocity", np.abs(v), self.goal_velocity)):
            j = self._worst(err, tol)
            if j is not None:
                return (f"goal tolerance exceeded: {self.names[j]}{what} is {err[j]:.3g} from its goal "
                        f"{self.goal_time:g} s after the end (tolerance {tol[j]:g})")
        return ""


#: the bridge's tolerances; trajectories retargeted within the URDF limits stay well inside them
DEFAULT_TOLERANCES = Tolerances()


def check_motion(traj, idx: np.ndarray, refs: np.ndarray, vlim: np.ndarray, knots: Callable | None,
                 q_des: np.ndarray, path_checker: Callable[[], PathChecker] | None) -> dict:
    """What a controller's safety layer checks against the robot's state before it runs a
    (validated) trajectory from now; raises :class:`TrajectoryError` naming the problem.

    * The move to the first point: no joint may be farther from where it is than its velocity
      limit ``vlim`` (J,) covers in the first point's ``time_from_start``, plus :data:`JUMP_TOLERANCE`.
      "Where it is" is any row of ``refs`` (R, J): setpoints of the last :data:`START_STATE_AGE` s,
      the measured position and, last, the current setpoint (a plan from a joint state that old passes).
    * ``path_checker`` (None: no collision check): the path as it will run, ``knots()`` -> (times,
      positions, velocities or None) of the trajectory's joints ``idx``, the others held at ``q_des``,
      must stay clear of self-collision (points :data:`PATH_RESOLUTION` rad apart).

    Returns ``{"path_points": points checked, "check_ms": time taken}``.
    """
    t_start = time.perf_counter()
    t0 = float(traj.times[0])
    allowed = vlim * t0 + JUMP_TOLERANCE
    dist = np.abs(traj.positions[0] - refs)
    if not np.any(np.all(dist <= allowed, axis=1)):
        j = int(np.argmax(dist[-1] - allowed))
        name = traj.joint_names[j]
        unit = "m" if "finger" in name else "rad"
        raise TrajectoryError(
            f"the first point is a jump: {name} at {traj.positions[0][j]:.4g} is {dist[-1][j]:.4g} {unit} from "
            f"where it is ({refs[-1][j]:.4g}), more than its velocity limit {vlim[j]:.4g} {unit}/s covers in "
            f"{t0:.4g} s plus {JUMP_TOLERANCE:g} {unit} (limit {allowed[j]:.4g} {unit})")
    checked = 0
    if path_checker is not None:
        t_rel, q, v = knots()
        Q = np.tile(q_des, (len(q), 1))
        Q[:, idx] = q
        V = None
        if v is not None:
            V = np.zeros_like(Q)
            V[:, idx] = v
        checker = path_checker()
        hit, checked = checker.first_collision(t_rel, Q, V)
        if hit is not None:
            t_hit, (a, b) = hit
            now = checker.in_collision(Q[0])
            raise TrajectoryError(
                f"the path collides: {a} with {b} at t={t_hit:.3f} s"
                + (f" (the robot is in self-collision now, {now[0][0]} with {now[0][1]}: turn the collision "
                   "check off to move it out)" if now else ""))
    return {"path_points": checked, "check_ms": (time.perf_counter() - t_start) * 1e3}
