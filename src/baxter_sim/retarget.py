"""Retargeting generated human actions onto Baxter's arms (no ROS, no torch).

``Retargeter().retarget(poses, start=None)`` (or ``retarget_with_info``, which also returns
what was done, a :class:`RetargetResult`) turns (T, 24) Text2Action pose vectors
(t2a_model.pose) into a :class:`~baxter_sim.trajectory.Trajectory` of the 14 arm joints
(:data:`~baxter_sim.robot.ARM_JOINTS`: right s0..w2, then left s0..w2), in four steps:

1. **Mapping (imitation, not mirror).** The dataset's frame is x forward (the way the
   person faces), y to the person's left, z up; Baxter's base frame is x forward, y to
   the robot's left, z up. The person's bone directions are used as they are in the
   robot's base frame, so the person's *right* arm (arm "A", bones v3, v4) drives the
   robot's *right* arm and the left (v6, v7) the left: the robot does what the person
   does, as if the person stood in the robot's place. Only directions are used; they
   are scaled to Baxter's own upper arm (s1 -> e1, 0.371 m) and forearm (e1 -> w1,
   0.374 m). The neck position and head direction are not used (head_pan is not
   commanded: the head direction in the data is a tilt, not a pan).
2. **IK per frame** (:mod:`baxter_sim.ik`): damped least squares on elbow and wrist
   targets relative to the robot's shoulder, posture term, URDF limits, warm start.
   Then **the arm's redundancy used for tempo** (issue 11): the per-frame solutions are
   smoothed over the whole clip (:meth:`~baxter_sim.ik.BoneIK.smooth_path`) with a cost on
   joint accelerations and velocities between frames, measured against the bone change it
   causes (J^T J), so the joint motion that moves no bone (s0 against e0 near the
   hanging-arm singularity, the jitter of the per-frame solutions) goes first and the
   bones are still followed. ``acceleration_cost = velocity_cost = 0`` is the retargeter
   before issue 11 (with ``time_scaling="segments"``).
3. **Self-collision** (:mod:`baxter_sim.frames`): the IK and the smoothing carry a
   self-collision term (:mod:`baxter_sim.spheres`: the arms as spheres, the torso and pedestal as
   distance fields; sphere pairs within ``IKConfig.clearance`` push apart), so an arm slides
   along the body instead of entering it. coal's mesh check (:mod:`baxter_sim.collision`)
   verifies every frame and the straight joint-space path to it from the previous frame
   (checked at points ``path_resolution`` apart); a frame that fails is solved again from the
   previous frame, else moved back along that path toward the previous frame, as little as
   needed (bisection, before the path's first colliding point; settings :class:`RepairConfig`).
   The previous frame is collision-free by construction, so this cannot fail: every frame of
   the result is collision-free. The start blend is planned by
   :class:`~baxter_sim.blend.BlendPlanner` (RRT-connect, the straight path and the usual detours
   as its first samples), its legs checked in the same way (:class:`~baxter_sim.pathcheck.PathChecker`).
4. **Time scaling** (:mod:`baxter_sim.timeopt`, :mod:`baxter_sim.timescale`): the nominal timing
   is 10 frames/s; the robot goes as fast as it can without any joint exceeding its URDF velocity
   limit times ``velocity_safety`` nor ``acceleration_limit`` on the executed curve, but never faster
   than the person (``time_scaling``: "optimal", path speeds chosen along the spline through the
   frames; "rebalanced", each segment as slow as it needs; "segments", the stretch-only passes used
   before issue 11; "uniform", one factor). With a ``start``
   configuration (the robot's current state, at rest) a rest-to-rest cubic within the
   same limits leads into the first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np

from t2a_model.pose import MAX_FRAMES, POSE_DIM, normalize_pose

from .blend import BlendPlanner, BlendRoute
from .collision import DEFAULT_MARGIN, SelfCollision
from .frames import FrameSolver, RepairConfig
from .ik import BoneIK, IKConfig
from .pathcheck import PathChecker
from .robot import ARM_JOINTS, Baxter, load_baxter
from .timeopt import TIME_SCALINGS, time_scale
from .timescale import DEFAULT_ACCELERATION
from .trajectory import Trajectory

__all__ = ["ACCELERATION_LIMIT_RANGE", "BlendRoute", "DEFAULT_VELOCITY_SAFETY", "NOMINAL_FRAME_DT", "RepairConfig",
           "RetargetConfig", "RetargetResult", "Retargeter", "TIME_SCALINGS", "VELOCITY_SAFETY_RANGE", "check_limits", "human_bones",
           "validate_poses"]

NOMINAL_FRAME_DT = 0.1  #: s, the paper's 10 frames per second

#: rows of the (8, 3) pose layout holding each robot bone: (arm, bone) -> row
_BONE_ROWS = ((3, 4), (6, 7))  # right: v3 upper arm, v4 forearm; left: v6, v7


#: allowed ranges of the time-scaling limits (closed intervals); a fraction above 1 would command
#: more than the URDF velocity limit
VELOCITY_SAFETY_RANGE = (0.05, 1.0)  #: fraction of each joint's URDF velocity limit
ACCELERATION_LIMIT_RANGE = (0.1, 20.0)  #: rad/s^2


def check_limits(velocity_safety, acceleration_limit) -> tuple[float, np.ndarray]:
    """(velocity_safety, acceleration limits (14,) rad/s^2), or ValueError naming the bad value and its range."""
    lo, hi = VELOCITY_SAFETY_RANGE
    vs = float(velocity_safety)
    if not lo <= vs <= hi:  # also false for NaN
        raise ValueError(f"velocity_safety must be a fraction of the URDF velocity limits from {lo} to {hi}, got {vs}")
    lo, hi = ACCELERATION_LIMIT_RANGE
    acc = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (len(ARM_JOINTS),))
    if not np.all((acc >= lo) & (acc <= hi)):
        raise ValueError(f"acceleration_limit must be from {lo} to {hi} rad/s^2, got {acceleration_limit}")
    return vs, np.array(acc)


#: the default limits (RetargetConfig); the whole-clip smoothing weighs joint velocities and accelerations by these,
#: whatever limits the timing uses, so that a stricter limit stretches the time and leaves the path alone
DEFAULT_VELOCITY_SAFETY = 0.9


@dataclass
class RetargetConfig:
    """The retargeter's settings (units in each comment); the frame repair's own are :class:`RepairConfig`."""

    frame_dt: float = NOMINAL_FRAME_DT  #: s between pose frames at nominal speed
    velocity_safety: float = DEFAULT_VELOCITY_SAFETY  #: fraction (0.05 to 1) of each joint's URDF velocity limit used
    #: rad/s^2, one value or one per arm joint. Source: Rethink publishes no joint
    #: acceleration limit for Baxter (the SDK wiki's Hardware Specifications give ranges,
    #: speeds and peak torques; the URDF has none); the only Rethink file with one,
    #: baxter_simulator's baxter_moveit_config/config/joint_limits.yaml, sets 1.0 for every
    #: joint, MoveIt's planning default rather than a property of the arm. So the value is
    #: derived from the URDF instead (test_acceleration_limit_is_within_the_effort_limits):
    #: with gravity compensated (the robot's controllers and our simulator do), any joint
    #: accelerations within 4.0 rad/s^2 need |M(q) a + C(q, v) v| below the effort limits
    #: (50 N m shoulder/elbow, 15 N m wrist) at every configuration, at up to 0.9 x the
    #: velocity limits; measured worst case 4.8 rad/s^2 (3,000 random configurations), and
    #: 7.7 rad/s^2 at rest.
    acceleration_limit: float | Sequence[float] = DEFAULT_ACCELERATION
    collision_margin: float = DEFAULT_MARGIN  #: m: objects closer than this count as colliding
    #: rad: the straight joint-space path between consecutive frames, and the blend's legs, are
    #: checked at points at most this far apart (largest joint change)
    path_resolution: float = 0.05
    #: rad: a segment whose timed (Hermite) curve leaves the straight path by more than this
    #: is checked along the curve; if it collides, the robot comes to rest at both its knots,
    #: which makes the segment the straight path (checked when the frames were)
    curve_deviation_check: float = 0.01
    #: collision checks (~20 us each on a 2-core EPYC) the start blend's planner may make
    #: (:class:`~baxter_sim.blend.BlendPlanner`): a count rather than a clock, so that the route is the
    #: same on any machine
    blend_checks: int = 1500
    #: m^2: the tempo terms of the whole-clip smoothing of the IK solutions
    #: (:meth:`~baxter_sim.ik.BoneIK.smooth_path`): a joint changing by its acceleration limit
    #: x frame_dt^2 between frames (second difference), or by its velocity limit x frame_dt
    #: (first difference), costs as much as this squared bone-endpoint error. 0 and 0: no
    #: smoothing, the per-frame IK alone (the retargeter before issue 11)
    acceleration_cost: float = 3e-4
    velocity_cost: float = 3e-4  #: m^2, see ``acceleration_cost``
    #: "optimal" (near time-optimal path speeds on the executed curve, never faster than frame_dt:
    #: :func:`~baxter_sim.timeopt.optimal_segments`), "rebalanced" (stretch and shrink segments toward
    #: their limit), "segments" (stretch only; the retargeter before issue 11) or "uniform" (one factor):
    #: see :func:`~baxter_sim.timescale.scale_segments`
    time_scaling: str = "optimal"
    ik: IKConfig = field(default_factory=IKConfig)  #: the per-frame IK (:mod:`baxter_sim.ik`)
    repair: RepairConfig = field(default_factory=RepairConfig)  #: the mesh check's fallback (:mod:`baxter_sim.frames`)

    @classmethod
    def per_frame(cls, **kw) -> "RetargetConfig":
        """The retargeter before issue 11: per-frame IK only (no whole-clip smoothing), stretch-only time scaling."""
        return cls(**{"acceleration_cost": 0.0, "velocity_cost": 0.0, "time_scaling": "segments", **kw})


def human_bones(poses: np.ndarray) -> np.ndarray:
    """Unit upper-arm and forearm directions (T, 2 arms [right, left], 2 bones, 3)."""
    rows = normalize_pose(np.asarray(poses, dtype=np.float64)).reshape(-1, 8, 3)
    return np.stack([rows[:, list(_BONE_ROWS[0])], rows[:, list(_BONE_ROWS[1])]], axis=1)




def validate_poses(poses) -> np.ndarray:
    """``poses`` as a float64 (T, 24) array, or ValueError saying what is wrong with it."""
    a = np.asarray(poses)
    if a.dtype == object or not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"pose sequence must be numeric, got dtype {a.dtype}")
    if a.ndim != 2 or a.shape[1] != POSE_DIM:
        raise ValueError(f"pose sequence must have shape (T, {POSE_DIM}), got {a.shape}")
    if a.shape[0] == 0:
        raise ValueError("pose sequence is empty (T = 0 frames)")
    if a.shape[0] > MAX_FRAMES:
        raise ValueError(f"pose sequence has {a.shape[0]} frames; the limit is {MAX_FRAMES}")
    a = a.astype(np.float64)
    bad = ~np.isfinite(a)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        raise ValueError(f"pose sequence has {int(bad.sum())} non-finite values (first at frame {t}, value {k}: {a[t, k]})")
    return a



@dataclass
class RetargetResult:
    """What :meth:`Retargeter.retarget_with_info` returns: the trajectory and how it was made."""

    trajectory: Trajectory
    slowdown: float  #: duration / nominal duration of the pose frames (>= 1)
    uniform_factor: float  #: the time scaling's uniform stretch (baxter_sim.timescale)
    repaired_frames: list[int]  #: pose frames that failed the mesh check after the smoothing (re-solved or moved back)
    collision_pairs: list[tuple[str, str]] = field(default_factory=list)  #: one pair per run of repaired frames
    rest_knots: list[int] = field(default_factory=list)  #: pose frames where the robot stops (``curve_deviation_check``)
    blend_route: BlendRoute = BlendRoute.NONE
    blend_duration: float = 0.0  #: s from the start to the first pose frame
    frame_offset: int = 0  #: index of pose frame 0 in the trajectory's points
    start_clamped: float = 0.0  #: rad the start was moved to bring it into the joint limits


class Retargeter:
    """Human pose sequences to Baxter arm trajectories (see the module docstring)."""

    joint_names: tuple[str, ...] = ARM_JOINTS

    def __init__(self, robot: Baxter | None = None, config: RetargetConfig | None = None):
        self.config = cfg = config or RetargetConfig()
        rep = cfg.repair
        if cfg.time_scaling not in TIME_SCALINGS:
            raise ValueError(f"time_scaling must be one of {TIME_SCALINGS}, got {cfg.time_scaling!r}")
        if not (cfg.acceleration_cost >= 0 and cfg.velocity_cost >= 0):
            raise ValueError("acceleration_cost and velocity_cost must be >= 0 (m^2)")
        if rep.repair_margin < cfg.collision_margin:
            raise ValueError(f"repair_margin ({rep.repair_margin} m) must not be below "
                             f"collision_margin ({cfg.collision_margin} m)")
        self.robot = robot or load_baxter(with_collision=True)
        self.collision = SelfCollision(self.robot, cfg.collision_margin)
        self.ik = BoneIK(self.robot, cfg.ik, self.collision)
        #: the checker of frames, of the paths between them and of the blend's legs
        self.paths = PathChecker(self.collision, self.ik.arm_q, cfg.path_resolution, cfg.collision_margin,
                                 near_margin=rep.repair_margin)
        lim = self.robot.limits.subset(self.joint_names)
        self.lower, self.upper = lim.lower, lim.upper  #: rad
        self._urdf_velocity = lim.velocity
        self.rest_posture = self.ik.posture.copy()  #: the IK seed for a first frame (rad)
        if self.paths.collides(self.rest_posture):
            raise RuntimeError("the IK rest posture is in self-collision; the move-back has no safe fallback")
        smooth = None
        if cfg.acceleration_cost > 0 or cfg.velocity_cost > 0:
            # by the default limits, not the ones in use: those scale time only
            smooth = (np.full(len(self.joint_names), cfg.acceleration_cost / (DEFAULT_ACCELERATION * cfg.frame_dt**2) ** 2),
                      cfg.velocity_cost / (self._urdf_velocity * DEFAULT_VELOCITY_SAFETY * cfg.frame_dt) ** 2)
        self.frames = FrameSolver(self.ik, self.paths, rep, self.rest_posture, smooth)
        elbows = [self.joint_names.index("right_e1"), self.joint_names.index("left_e1")]
        self.blend = BlendPlanner(self.paths, cfg.blend_checks, self.rest_posture, self.lower, self.upper, elbows)
        self.set_limits(cfg.velocity_safety, cfg.acceleration_limit)

    def set_limits(self, velocity_safety: float, acceleration_limit) -> None:
        """Change the time-scaling limits (also between requests); ValueError, and no change, when out of range."""
        vs, acc = check_limits(velocity_safety, acceleration_limit)
        self.config = replace(self.config, velocity_safety=vs, acceleration_limit=acceleration_limit)
        self.max_velocity = self._urdf_velocity * vs  #: rad/s used
        self.max_acceleration = acc  #: rad/s^2
        self.blend.set_limits(self.max_velocity, self.max_acceleration)

    def solve_frames(self, poses: np.ndarray) -> tuple[np.ndarray, list[int], list[tuple[str, str]]]:
        """Joint angles (T, 14) rad, one collision-checked IK solution per pose frame; the
        repaired frames; one colliding pair named at the first frame of each run of them.

        Per frame IK, warm-started from the previous frame's solution; then, with a tempo
        cost (``acceleration_cost``, ``velocity_cost``), the whole-clip smoothing of those
        solutions (:meth:`~baxter_sim.ik.BoneIK.smooth_path`); then the collision repair
        (step 3 of the module docstring).
        """
        return self.frames.solve(human_bones(poses))[:3]

    def start_vector(self, start) -> np.ndarray:
        """A start configuration as (14,) rad in :attr:`joint_names` order.

        ``start`` is a mapping joint name -> position (rad; extra names ignored) or a
        sequence of 14 values.
        """
        if isinstance(start, Mapping):
            missing = [n for n in self.joint_names if n not in start]
            if missing:
                raise ValueError(f"start configuration lacks joints {missing}")
            s = np.array([float(start[n]) for n in self.joint_names])
        else:
            s = np.asarray(start, dtype=float).reshape(-1)
            if s.shape != (len(self.joint_names),):
                raise ValueError(f"start configuration needs {len(self.joint_names)} values, got {s.shape[0]}")
        if not np.all(np.isfinite(s)):
            raise ValueError("start configuration has non-finite values")
        return s

    def retarget(self, poses, start=None) -> Trajectory:
        """A time-scaled, collision-checked arm trajectory for (T, 24) ``poses``.

        ``start``: the robot's current arm configuration (see :meth:`start_vector`),
        assumed at rest; the trajectory then begins there and blends into frame 0.
        """
        return self.retarget_with_info(poses, start).trajectory

    def retarget_with_info(self, poses, start=None) -> RetargetResult:
        """:meth:`retarget`'s trajectory and what was done to make it (:class:`RetargetResult`)."""
        poses = validate_poses(poses)
        cfg = self.config
        q, repaired, pairs, near = self.frames.solve(human_bones(poses))
        bounds = (self.lower, self.upper)
        h, v, scale_info = time_scale(q, cfg.frame_dt, self.max_velocity, self.max_acceleration, cfg.time_scaling,
                                      bounds=bounds)
        stops = np.zeros(len(q), dtype=bool)
        for _ in range(4):  # new stops change the neighbouring segments' curves: check again
            hit = self.paths.curve_hits(q, v, h, cfg.curve_deviation_check, near, stops)
            if not hit.any():
                break
            stops[:-1] |= hit
            stops[1:] |= hit
            h, v, scale_info = time_scale(q, cfg.frame_dt, self.max_velocity, self.max_acceleration, cfg.time_scaling,
                                          stops=stops, bounds=bounds)
        times = np.concatenate([[0.0], np.cumsum(h)])
        nominal = cfg.frame_dt * (len(q) - 1)
        res = dict(slowdown=float(times[-1] / nominal) if nominal > 0 else 1.0,
                   uniform_factor=scale_info["uniform_factor"], repaired_frames=repaired, collision_pairs=pairs,
                   rest_knots=np.flatnonzero(stops).tolist())
        if start is not None:
            s = self.start_vector(start)
            sc = np.clip(s, self.lower, self.upper)
            bt, bq, bv, route = self.blend.plan(sc, q[0])
            res.update(blend_route=route, blend_duration=float(bt[-1]), frame_offset=len(bt) - 1,
                       start_clamped=float(np.abs(sc - s).max()))
            times = np.concatenate([bt[:-1], bt[-1] + times])
            q = np.concatenate([bq[:-1], q])
            v = np.concatenate([bv[:-1], v])
        return RetargetResult(Trajectory(self.joint_names, q, v, times), **res)
