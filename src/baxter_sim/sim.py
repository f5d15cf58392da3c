"""A simulated Baxter in pybullet that executes joint trajectories like ros2_control's
joint_trajectory_controller. No ROS.

* pybullet in DIRECT mode (``gui=True`` opens a window), Baxter from the installed
  example-robot-data URDF, fixed base, gravity, a fixed physics step (1 kHz by default).
* Every movable joint (19: head_pan, 2 x 7 arm joints, 4 gripper fingers) runs a pybullet
  position motor whose force is the URDF effort limit and whose speed is the URDF velocity
  limit (head_pan's URDF says 10000 rad/s; it is capped at
  :data:`baxter_sim.validate.HEAD_PAN_MAX_VELOCITY`).
* Gravity compensation: the real Baxter's joint controllers compensate gravity and its
  shoulders (s1) carry springs. With the arms stretched out, s1 needs 56.4 N m just to hold
  its arm, more than its 50 N m effort limit, so without compensation the arm sags by
  0.6 rad. The simulator therefore adds the gravity torque g(q) (pybullet's inverse
  dynamics) as a feedforward on top of the motors; the motors' own torque stays limited to
  the URDF effort. ``gravity_compensation=False`` turns it off.
* Trajectories run in :class:`baxter_sim.executor.TrajectoryExecutor` (joint_trajectory_controller's
  semantics: Hermite or linear between points, a smooth hand-over from the current setpoint and
  velocity within the limits, tolerances); ``from_setpoint`` (the bridge, after
  :meth:`BaxterSim.check_motion`) replaces a first point at ``time_from_start`` 0 by the current setpoint.
* :func:`baxter_sim.validate.validate_trajectory` checks a trajectory before anything
  moves; it raises :class:`~baxter_sim.validate.TrajectoryError` (a ``ValueError``) naming
  the problem.
* A controller's safety layer (:mod:`baxter_sim.safety`), for the bridge:
  :meth:`BaxterSim.check_motion` rejects a first point the robot cannot reach in time from
  where it is (:data:`~baxter_sim.safety.JUMP_TOLERANCE`) and a path into self-collision
  (:class:`~baxter_sim.pathcheck.PathChecker`, the retargeter's mesh checker);
  :class:`~baxter_sim.safety.Tolerances` abort a trajectory that is not tracked (like JTC's
  path and goal tolerances), and the robot then holds where it is.
* Elsewhere: named start poses in :mod:`baxter_sim.poses`, real-time pacing in a thread in
  :mod:`baxter_sim.runner`, pybullet's self-contact report (for benches and tests) in
  :mod:`baxter_sim.contacts`.

Units: rad, rad/s, N m for the revolute joints; m, m/s, N for the fingers; seconds.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from .contacts import SelfContact, SelfContactReport
from .executor import TrajectoryEvent, TrajectoryExecutor
from .native import captured_stdout, display_problem
from .native import pybullet as p
from .poses import resolve_pose
from .robot import joint_limits
from .safety import PathChecker, Tolerances
from .safety import check_motion as _check_motion
from .trajectory import Trajectory
from .urdf import resolved_urdf_path
from .validate import has_velocities, validate_trajectory, velocity_limits

__all__ = ["BaxterSim", "JointState", "SelfContact", "TrajectoryEvent"]

DEFAULT_TIME_STEP = 1.0 / 1000.0  # s
#: pybullet position-motor gains (its ``positionGain`` / ``velocityGain``), tuned for tracking.
POSITION_GAIN = 0.5
VELOCITY_GAIN = 1.0
GRAVITY = 9.81  # m/s^2


@dataclass
class JointState:
    """The simulated joint state at sim time ``time`` (s), every movable joint in URDF order."""

    time: float
    names: tuple[str, ...]
    position: np.ndarray  #: rad or m
    velocity: np.ndarray  #: rad/s or m/s
    effort: np.ndarray  #: N m or N: motor torque plus gravity compensation


class BaxterSim:
    """Baxter in pybullet, stepping at a fixed ``time_step`` (s).

    Thread-safe: ``step``, ``execute``, ``state`` and friends take one lock, so a
    :class:`baxter_sim.runner.RealTimeRunner` thread can step while another thread sends
    trajectories.

    ``visuals``: load the URDF's visual meshes, which :func:`baxter_sim.render.render` and the
    GUI draw (4 s of the start-up here); without them the physics and the contacts are the same
    (pybullet's are the collision shapes') and :func:`~baxter_sim.render.render` refuses.
    """

    def __init__(self, *, gui: bool = False, time_step: float = DEFAULT_TIME_STEP,
                 start_pose: str | Mapping[str, float] | Sequence[float] = "neutral",
                 gravity: bool = True, gravity_compensation: bool = True,
                 position_gain: float = POSITION_GAIN, velocity_gain: float = VELOCITY_GAIN, visuals: bool = True):
        if not (0 < time_step <= 0.05):
            raise ValueError(f"time_step must be in (0, 0.05] s, got {time_step}")
        self.lock = threading.RLock()
        self.time_step = float(time_step)
        self.visuals = bool(visuals or gui)
        self.limits = joint_limits()
        self.joint_names: tuple[str, ...] = self.limits.names
        self.gravity_compensation = gravity_compensation
        #: what pybullet's C library printed while connecting and loading the URDF (see baxter_sim.native)
        self.native_output: list[str] = []
        if gui and (problem := display_problem()):
            raise ValueError(f"gui: {problem}")
        with captured_stdout(self.native_output):
            self._client = p.connect(p.GUI if gui else p.DIRECT)
            if self._client >= 0:
                self.robot = p.loadURDF(str(resolved_urdf_path()), useFixedBase=True, physicsClientId=self._client,
                                        flags=0 if self.visuals else p.URDF_IGNORE_VISUAL_SHAPES)
        if self._client < 0:
            raise RuntimeError("pybullet could not connect" + (" to a GUI (is there a display?)" if gui else ""))
        c = self._client
        p.setTimeStep(self.time_step, physicsClientId=c)
        p.setGravity(0, 0, -GRAVITY if gravity else 0.0, physicsClientId=c)
        by_name = {p.getJointInfo(self.robot, j, physicsClientId=c)[1].decode(): j
                   for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self._bullet_idx = [by_name[n] for n in self.joint_names]
        self._effort = self.limits.effort.astype(float).copy()
        self._max_vel = velocity_limits(self.limits)
        n = len(self.joint_names)
        self._kp = [float(position_gain)] * n
        self._kd = [float(velocity_gain)] * n
        q0 = resolve_pose(start_pose, self.limits)
        for k, j in enumerate(self._bullet_idx):
            p.resetJointState(self.robot, j, q0[k], 0.0, physicsClientId=c)
            # maxVelocity is stored in the motor and kept by later array commands
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=q0[k], force=self._effort[k],
                                    maxVelocity=self._max_vel[k], physicsClientId=c)
        self.executor = TrajectoryExecutor(self.limits, q0, self._max_vel, self.time_step)
        self._q = q0.copy()
        self._v = np.zeros(n)
        self._tau_motor = np.zeros(n)
        self._tau_ff = np.zeros(n)
        self._steps = 0
        self._path_checker: PathChecker | None = None
        #: pybullet's self-contact report (benches, tests): its pairs are found on first use
        self.contacts = SelfContactReport(c, self.robot, self._bullet_idx, self.limits)
        self._read()

    # -- lifecycle
    def close(self) -> None:
        with self.lock:
            if self._client is not None and self._client >= 0:
                try:
                    p.disconnect(physicsClientId=self._client)
                except p.error:
                    pass
                self._client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def client(self) -> int:
        return self._client

    @property
    def time(self) -> float:
        """Sim time, s (an integer number of steps, so it never drifts)."""
        return self._steps * self.time_step

    # -- trajectories
    def validate(self, joint_names, positions, velocities, times, info=None) -> Trajectory:
        return validate_trajectory(joint_names, positions, velocities, times, self.limits, info)

    def execute(self, traj: Trajectory, start_time: float | None = None, *, tolerances: Tolerances | None = None,
                from_setpoint: bool = False) -> int:
        """Validate ``traj`` and run it from sim time ``start_time`` (default: now).

        Replaces the running trajectory (its event: preempted) from the current setpoint;
        a start in the future lets the running one go on until then. ``tolerances``: abort
        it when exceeded (None: never). ``from_setpoint``: a first point at time 0 is
        replaced by the current setpoint (position and velocity) instead of being jumped
        to (for a first point that :meth:`check_motion` found near a recent setpoint).
        Returns an id that the :class:`TrajectoryEvent` s of this trajectory carry. Raises
        :class:`TrajectoryError` (and nothing changes) when the trajectory is invalid.
        """
        traj = self.validate(traj.joint_names, traj.positions, traj.velocities if has_velocities(traj) else None,
                             traj.times, traj.info)
        with self.lock:
            return self.executor.execute(traj, self.time, start_time, tolerances, from_setpoint, self._q)

    @property
    def path_checker(self) -> PathChecker:
        """The self-collision checker of :meth:`check_motion` (loaded on first use, ~1 s)."""
        if self._path_checker is None:
            self._path_checker = PathChecker.for_joints(self.limits)
        return self._path_checker

    def load_path_checker(self) -> PathChecker:
        """Load :attr:`path_checker` now (about 1 s) rather than with the first trajectory."""
        return self.path_checker

    def check_motion(self, traj: Trajectory, check_collisions: bool = True, from_setpoint: bool = True) -> dict:
        """What a controller's safety layer checks against the robot's state before it runs a
        (validated) trajectory from now; raises :class:`TrajectoryError` naming the problem.

        * The move to the first point: no joint may be farther from where it is than its
          velocity limit covers in the first point's ``time_from_start``, plus
          :data:`JUMP_TOLERANCE`. "Where it is" is the current setpoint (what the motors
          track; while a trajectory runs, where it is now), the measured position, or any
          setpoint of the last :data:`START_STATE_AGE` s (a plan from a joint state that old
          passes; run it with ``from_setpoint`` so that the robot does not go back there).
        * ``check_collisions``: the path (as :meth:`execute` with ``from_setpoint`` would run
          it, joints it leaves out held) must stay clear of self-collision
          (:class:`~baxter_sim.pathcheck.PathChecker`, points :data:`~baxter_sim.pathcheck.PATH_RESOLUTION` rad apart).

        Returns ``{"path_points": points checked, "check_ms": time taken}``.
        """
        ex = self.executor
        idx = ex.index(traj.joint_names)
        with self.lock:
            q_des, v_des = ex.q_des.copy(), ex.v_des.copy()
            refs = np.vstack([*ex.recent, self._q, q_des])[:, idx]  # current setpoint last
        return _check_motion(traj, idx, refs, self._max_vel[idx],
                             lambda: ex.knots(traj, idx, q_des, v_des, from_setpoint), q_des,
                             (lambda: self.path_checker) if check_collisions else None)

    def cancel(self, reason: str = "", only: int | None = None) -> None:
        """Stop the running trajectory (its event: preempted, with ``reason`` if given) and drop one
        waiting to start; the robot holds its current setpoint. ``only``: stop or drop only the trajectory
        of this id, if it is running or waiting (an action goal's, which a newer trajectory may have replaced)."""
        with self.lock:
            self.executor.cancel(self.time, self._q, reason, only)

    @property
    def active(self) -> bool:
        """A trajectory is running or waiting for its start time."""
        return self.executor.active

    def take_events(self) -> list[TrajectoryEvent]:
        with self.lock:
            return self.executor.take_events()

    # -- stepping
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``time_step`` seconds."""
        with self.lock:
            c = self._client
            for _ in range(n):
                t_next = (self._steps + 1) * self.time_step
                q_des, v_des = self.executor.setpoint(t_next, self.time, self._q)
                if self.gravity_compensation:
                    self._tau_ff = np.asarray(p.calculateInverseDynamics(
                        self.robot, self._q.tolist(), [0.0] * len(self._q), [0.0] * len(self._q), physicsClientId=c))
                p.setJointMotorControlArray(
                    self.robot, self._bullet_idx, p.POSITION_CONTROL, targetPositions=q_des.tolist(),
                    targetVelocities=v_des.tolist(), forces=self._effort.tolist(),
                    positionGains=self._kp, velocityGains=self._kd, physicsClientId=c)
                if self.gravity_compensation:
                    p.setJointMotorControlArray(self.robot, self._bullet_idx, p.TORQUE_CONTROL,
                                                forces=self._tau_ff.tolist(), physicsClientId=c)
                p.stepSimulation(physicsClientId=c)
                self._steps += 1
                self._read()
                self.executor.after_step(self._steps, self.time, self._q, self._v)

    def run(self, seconds: float) -> None:
        """Advance the physics by ``seconds`` (rounded to whole steps), unpaced."""
        self.step(max(0, int(round(seconds / self.time_step))))

    def run_until_idle(self, timeout: float = 60.0) -> None:
        """Step (unpaced) until no trajectory is running, or ``timeout`` sim seconds pass."""
        end = self.time + timeout
        while self.active and self.time < end:
            self.step(10)

    def _read(self) -> None:
        s = p.getJointStates(self.robot, self._bullet_idx, physicsClientId=self._client)
        self._q = np.fromiter((x[0] for x in s), float, len(s))
        self._v = np.fromiter((x[1] for x in s), float, len(s))
        self._tau_motor = np.fromiter((x[3] for x in s), float, len(s))

    # -- readout
    def state(self) -> JointState:
        with self.lock:
            eff = self._tau_motor + (self._tau_ff if self.gravity_compensation else 0.0)
            return JointState(self.time, self.joint_names, self._q.copy(), self._v.copy(), np.asarray(eff, float).copy())

    def positions(self, names: Iterable[str] | None = None) -> np.ndarray:
        with self.lock:
            if names is None:
                return self._q.copy()
            return self._q[[self.limits.index(n) for n in names]]

    def setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        """The commanded position and velocity of every joint (URDF order)."""
        with self.lock:
            return self.executor.q_des.copy(), self.executor.v_des.copy()

    def reset(self, pose: str | Mapping[str, float] | Sequence[float] = "neutral") -> None:
        """Teleport to ``pose`` and hold it (cancels any trajectory)."""
        q = resolve_pose(pose, self.limits)
        with self.lock:
            self.cancel()
            for k, j in enumerate(self._bullet_idx):
                p.resetJointState(self.robot, j, q[k], 0.0, physicsClientId=self._client)
            self.executor.hold(q)
            self._read()

    # -- self-contacts
    def self_contacts(self, margin: float = 0.0) -> list[SelfContact]:
        """Pairs of non-adjacent robot links in contact (closer than ``margin`` m) now
        (:meth:`baxter_sim.contacts.SelfContactReport.now`: convex hulls, so it over-reports;
        physics ignores self-contacts, this is a report only)."""
        with self.lock:
            return self.contacts.now(margin)
