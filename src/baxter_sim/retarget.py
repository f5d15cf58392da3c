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
3. **Self-collision** (:mod:`baxter_sim.collision`): a frame whose solution, or the
   straight joint-space path to it from the previous frame (checked at points
   ``path_resolution`` apart), brings an arm within the margin of the other arm or the
   body is first re-solved with the bones of the arms in contact bent away from the body
   (outward, forward, or both, by ``clear_bends`` fractions: elbow out, hand in front),
   taking the collision-free candidate that follows the person's bones best
   (``Retargeter._keep_clear``). In a run of frames kept clear by the same bend, every frame
   gets at least ``clear_hold`` of the run's largest bend, so that the arm's motion within
   the run is shifted clear of the body instead of flattened against it
   (``Retargeter._held_bends``); the repaired path is then smoothed once more and checked
   again. Only when none keeps clear is it moved back along that path toward the previous
   frame, as little as needed (bisection, before the path's first colliding point). A start blend
   whose straight path collides goes through the rest posture instead (bending the
   elbows first if that path collides too), else arm by arm through a few postures of each
   arm, else through via-points found by a small seeded search (``Retargeter._blend``);
   a start within the margin first moves out of it. The previous frame is collision-free by construction,
   so a repair cannot fail: every frame of the result is collision-free.
4. **Time scaling** (:mod:`baxter_sim.timescale`): the nominal timing is 10 frames/s;
   segments are stretched (never below the nominal frame time) until no joint exceeds
   its URDF velocity limit times ``velocity_safety`` nor ``acceleration_limit``
   (``time_scaling``: "rebalanced", each segment as slow as it needs; "segments", the
   stretch-only passes used before issue 11; "uniform", one factor). With a ``start``
   configuration (the robot's current state, at rest) a rest-to-rest cubic within the
   same limits leads into the first frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Mapping, Sequence

import numpy as np

from t2a_model.pose import MAX_FRAMES, POSE_DIM, normalize_pose

from .collision import DEFAULT_MARGIN, SelfCollision
from .ik import BoneIK, IKConfig
from .robot import ARM_JOINTS, Baxter, load_baxter
from .timescale import DEFAULT_ACCELERATION, hermite_positions, rest_to_rest, scale_segments
from .trajectory import Trajectory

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
    frame_dt: float = NOMINAL_FRAME_DT  #: s between pose frames at nominal speed
    velocity_safety: float = DEFAULT_VELOCITY_SAFETY  #: fraction of the URDF velocity limit used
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
    collision_margin: float = DEFAULT_MARGIN  #: m, what counts as a collision
    repair_margin: float = 2 * DEFAULT_MARGIN  #: m, clearance a repaired frame gets
    repair_bisections: int = 5  #: steps of the collision repair line search
    #: rad: the straight joint-space path between consecutive frames, and the blend from a
    #: start, are checked at points at most this far apart (largest joint change)
    path_resolution: float = 0.05
    #: rad: a segment whose timed (Hermite) curve leaves the straight path by more than this
    #: is checked at 3 points; if one collides, the robot comes to rest at both its knots,
    #: which makes the segment the straight path (checked when the frames were)
    curve_deviation_check: float = 0.01
    check_collisions: bool = True
    #: the blend's search when the direct and rest-posture routes collide (issue 11): at most
    #: this many path points (collision tests, ~25 us each on this CPU) are checked, a count
    #: rather than a clock so that the route is the same on any machine; ``blend_seed`` seeds
    #: the sampling
    blend_search_points: int = 1500
    blend_seed: int = 0
    #: a frame that would collide is first re-solved with the colliding arm's bones bent away from
    #: the body by these fractions (elbow out, hand out or in front: see ``Retargeter._keep_clear``);
    #: the collision-free candidate closest to the person's bones is taken over moving the frame back
    #: toward the last safe one. () turns it off: colliding frames are only moved back
    clear_bends: tuple[float, ...] = (0.4, 1.0)
    clear_iters: int = 8  #: IK iterations of each such candidate (warm-started at the colliding solution)
    clear_candidates: int = 18  #: the best-ranked bends tried per frame (bounds the work of a frame that none clears)
    #: a frame no bend keeps clear: one arm may go on to it while only the other moves back (False:
    #: both arms move back together, as before this release)
    repair_one_arm: bool = True
    #: a repair that moves no joint by this much (rad) while the frame is farther than twice that
    #: is stuck: the frame steps toward the rest posture instead, by at most retreat_step rad (0: never)
    stuck_step: float = 0.02
    retreat_step: float = 0.2
    resmooth: bool = True  #: smooth a repaired path once more and repair what that brought into contact
    #: rad: the second repair takes the first's frame as a hint only where it is this close (every joint) to
    #: the frame it would replace: the second smoothing can move an arm far along motions that move no bone
    #: (wrist roll w0, s0 against e0), and a hint from before it left a one-frame spike (data_1830: left w0
    #: 2.0 -> 0.15 -> 2.3 rad, executed 16.2 s instead of 12.9 s)
    hint_distance: float = 0.5
    clear_shrink: float = 0.5  #: the previous frame's bend times this is tried first, then that bend
    #: bisection steps toward a smaller bend, below the coarse bend that keeps clear (3 against 2: cosine
    #: p10 0.949 -> 0.951 on generated actions, 0.967 -> 0.969 on every 10th clip, +0.3 ms a generated action)
    clear_refine: int = 3
    #: every frame of a run kept clear by the same bend gets at least this fraction of the run's largest
    #: bend (``Retargeter._held_bends``; 0: each frame its own smallest bend, as before this release)
    clear_hold: float = 0.75
    #: m^2: the tempo terms of the whole-clip smoothing of the IK solutions
    #: (:meth:`~baxter_sim.ik.BoneIK.smooth_path`): a joint changing by its acceleration limit
    #: x frame_dt^2 between frames (second difference), or by its velocity limit x frame_dt
    #: (first difference), costs as much as this squared bone-endpoint error. 0 and 0: no
    #: smoothing, the per-frame IK alone (the retargeter before issue 11)
    acceleration_cost: float = 3e-4
    velocity_cost: float = 3e-4
    #: "rebalanced" (stretch and shrink segments toward their limit, never below frame_dt),
    #: "segments" (stretch only; the retargeter before issue 11) or "uniform" (one factor):
    #: see :func:`~baxter_sim.timescale.scale_segments`
    time_scaling: str = "rebalanced"
    ik: IKConfig = field(default_factory=IKConfig)

    @classmethod
    def per_frame(cls, **kw) -> "RetargetConfig":
        """The retargeter before issue 11: per-frame IK only, repairs by moving back only, stretch-only time scaling."""
        return cls(**{"acceleration_cost": 0.0, "velocity_cost": 0.0, "time_scaling": "segments", "clear_bends": (),
                      "repair_one_arm": False, "stuck_step": 0.0, **kw})


TIME_SCALINGS = ("rebalanced", "segments", "uniform")  #: the values of ``RetargetConfig.time_scaling``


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


class BlendRoute(Enum):
    """How a trajectory gets from its start configuration to the first pose frame."""

    NONE = "none"  #: no start given: the trajectory begins at the first frame
    DIRECT = "direct"  #: the straight joint-space path
    VIA_REST = "via rest posture"  #: the straight path collides; through the rest posture
    ELBOWS_BENT_VIA_REST = "elbows bent, via rest posture"  #: that collides too; elbows first
    #: those collide too: the shortest route through arm-by-arm postures (one arm at a time to
    #: its start, rest, first-frame, elbows-bent or opened-sideways posture while the other holds)
    VIA_ARM_POSTURES = "via arm-by-arm postures"
    SEARCHED = "via searched waypoints"  #: those collide too: a seeded RRT-connect search
    #: the start is within the collision margin: first straight out of it (contact-free), then a route
    OUT_OF_CONTACT_FIRST = "out of contact first"
    IN_COLLISION = "direct, in collision"  #: every route collides; the straight path anyway


@dataclass
class RetargetResult:
    """What :meth:`Retargeter.retarget_with_info` returns: the trajectory and how it was made."""

    trajectory: Trajectory
    slowdown: float  #: duration / nominal duration of the pose frames (>= 1)
    uniform_factor: float  #: the time scaling's uniform stretch (baxter_sim.timescale)
    repaired_frames: list[int]  #: pose frames moved back to clear a self-collision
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
        self.config = config or RetargetConfig()
        self.robot = robot or load_baxter(with_collision=self.config.check_collisions)
        self.ik = BoneIK(self.robot, self.config.ik)
        self.collision = SelfCollision(self.robot, self.config.collision_margin) if self.config.check_collisions else None
        lim = self.robot.limits.subset(self.joint_names)
        self.lower, self.upper = lim.lower, lim.upper  #: rad
        self._urdf_velocity = lim.velocity
        self.set_limits(self.config.velocity_safety, self.config.acceleration_limit)
        self.rest_posture = self.ik.posture.copy()  #: the IK seed for a first frame (rad)
        self._elbows = [self.joint_names.index("right_e1"), self.joint_names.index("left_e1")]
        if self.config.time_scaling not in TIME_SCALINGS:
            raise ValueError(f"time_scaling must be one of {TIME_SCALINGS}, got {self.config.time_scaling!r}")
        if not (self.config.acceleration_cost >= 0 and self.config.velocity_cost >= 0):
            raise ValueError("acceleration_cost and velocity_cost must be >= 0 (m^2)")
        if not self.config.hint_distance >= 0.0:
            raise ValueError(f"hint_distance must be >= 0 rad, got {self.config.hint_distance}")
        if not 0.0 <= self.config.clear_hold <= 1.0:
            raise ValueError(f"clear_hold must be from 0 to 1, got {self.config.clear_hold}")
        if self.config.repair_margin < self.config.collision_margin:
            raise ValueError(f"repair_margin ({self.config.repair_margin} m) must not be below "
                             f"collision_margin ({self.config.collision_margin} m)")
        if self.collision is not None and self.collision.in_collision(self.ik.full_q(self.rest_posture)):
            raise RuntimeError("the IK rest posture is in self-collision; the repair has no safe fallback")

    def set_limits(self, velocity_safety: float, acceleration_limit) -> None:
        """Change the time-scaling limits (also between requests); ValueError, and no change, when out of range."""
        vs, acc = check_limits(velocity_safety, acceleration_limit)
        self.config = replace(self.config, velocity_safety=vs, acceleration_limit=acceleration_limit)
        self.max_velocity = self._urdf_velocity * vs  #: rad/s used
        self.max_acceleration = acc  #: rad/s^2

    # -- steps ----------------------------------------------------------------------------
    def solve_frames(self, poses: np.ndarray) -> tuple[np.ndarray, list[int], list[tuple[str, str]]]:
        """Joint angles (T, 14) rad, one collision-checked IK solution per pose frame; the
        repaired frames; one colliding pair named at the first frame of each run of them.

        Per frame IK, warm-started from the previous frame's solution; then, with a tempo
        cost (``acceleration_cost``, ``velocity_cost``), the whole-clip smoothing of those
        solutions (:meth:`~baxter_sim.ik.BoneIK.smooth_path`); then the collision repair
        (step 3 of the module docstring).
        """
        return self._solve_frames(poses)[:3]

    def _solve_frames(self, poses: np.ndarray):
        """:meth:`solve_frames` and (T - 1,) bool: segments whose checked path came within
        ``repair_margin`` of a contact."""
        bones = human_bones(poses)
        cfg = self.config
        q = np.empty((len(bones), len(self.joint_names)))
        seed = None
        for k, b in enumerate(bones):
            # warm start: the previous frame's IK solution (the repair comes later; a repaired
            # frame would be far from the next solution)
            q[k] = seed = self.ik.solve(b, seed)
        smooth = cfg.acceleration_cost > 0 or cfg.velocity_cost > 0
        if smooth:
            # by the default limits, not the ones in use: those scale time only
            wa = np.full(len(self.joint_names), cfg.acceleration_cost / (DEFAULT_ACCELERATION * cfg.frame_dt**2) ** 2)
            wv = cfg.velocity_cost / (self._urdf_velocity * DEFAULT_VELOCITY_SAFETY * cfg.frame_dt) ** 2
            raw, q = q, self.ik.smooth_path(q, wa, wv)
        bends = {}
        q, repaired, pairs, near = self._repair_frames(q, bones, bends=bends)
        if smooth and repaired and cfg.clear_bends and cfg.resmooth:
            # frames re-solved to keep clear can sit apart from their neighbours: smooth again, the
            # per-frame solutions with the repaired frames in place of theirs (the other frames are
            # smoothed once, not twice), and repair what that brought into contact
            if cfg.clear_hold > 0:
                q = self._held_bends(q, bones, bends)
            target = raw.copy()
            target[repaired] = q[repaired]
            q, again, more, near = self._repair_frames(self.ik.smooth_path(target, wa, wv), bones, hints=q,
                                                       hinted=set(repaired))
            repaired, pairs = sorted(set(repaired) | set(again)), sorted(set(pairs) | set(more))
        return q, repaired, pairs, near

    #: the directions :meth:`_keep_clear` bends toward: out, forward, out and forward (ways x arms
    #: [right, left] x 3; +y is the robot's left, so out is -y for the right arm)
    _BEND_DIRECTIONS = np.array([[[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]],
                                 [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
                                 [[1.0, -1.0, 0.0], [1.0, 1.0, 0.0]]]) / np.array([1.0, 1.0, np.sqrt(2)])[:, None, None]

    def _bent(self, bones: np.ndarray, mask, w: int, f) -> np.ndarray:
        """(n, 2, 2, 3): ``bones`` (2, 2, 3) with the arms of ``mask`` bent toward way ``w`` by each of
        the fractions ``f`` (n,)."""
        b = bones + (np.asarray(f, float)[:, None, None, None] * np.asarray(mask, float)[None, :, None, None]
                     * self._BEND_DIRECTIONS[w][None, :, None, :])
        return b / np.linalg.norm(b, axis=-1, keepdims=True)

    def _held_bends(self, q: np.ndarray, bones: np.ndarray, bends: dict) -> np.ndarray:
        """``q`` with each frame of a run kept clear by the same bend (consecutive frames, same arms
        and way) whose bend is below ``clear_hold`` x the run's largest re-solved with that bend,
        where that keeps ``repair_margin``. The smallest bend of each frame alone puts the arm on the
        same boundary in every frame of the run (data_2167, a forearm across the belly: the elbow
        held where the forearm just clears the torso however the person's elbow swings, 6 deg of the
        person's 31); one bend for the run shifts the motion instead of flattening it (33 deg), and
        three quarters of it keeps most of the motion (23 deg) for less of the cosine (generated
        actions 0.982 -> 0.979, against 0.977 with the whole bend). ``bends``: {frame: (arm mask,
        way, bend)} of :meth:`_keep_clear`."""
        out, cfg = q.copy(), self.config
        runs, run = [], []
        for k in sorted(bends):
            if run and (k != run[-1] + 1 or bends[k][:2] != bends[run[-1]][:2]):
                runs.append(run)
                run = []
            run.append(k)
        runs += [run] if run else []
        for run in runs:
            top = cfg.clear_hold * max(bends[k][2] for k in run)
            mask, w = bends[run[0]][:2]
            for k in run:
                if bends[k][2] < top:
                    qc = self.ik.solve(self._bent(bones[k], mask, w, [top])[0], q[k], max_iters=cfg.clear_iters)
                    if not self.collision.in_collision(self.ik.full_q(qc), margin=cfg.repair_margin):
                        out[k] = qc
        return out

    def _keep_clear(self, safe: np.ndarray | None, bad: np.ndarray, bones: np.ndarray,
                    safe_near: bool | None = None, last: list | None = None) -> np.ndarray | None:
        """A collision-free alternative to frame ``bad`` whose straight path from ``safe`` is free
        (``safe`` None: the first frame of a clip, which no path leads to; a start is reached by the blend):
        the IK re-solved with the bones of the arms near the body bent outward, forward or both by the
        ``clear_bends`` fractions (elbow out, hand in front), one arm at a time or both. The bent bones
        are ranked by how well they follow ``bones`` (their mean cosine, known before any IK); the
        first of the ``clear_candidates`` best whose IK solution keeps clear by ``repair_margin`` wins,
        and ``clear_refine`` bisection steps look for a smaller bend of its arms and direction that
        still keeps clear. None if none of them does. ``last`` ([arm mask, way, bend], updated) is
        the previous frame's winning bend, tried first (``clear_shrink`` times it, then itself):
        a run of frames in contact usually needs about the same. ``safe_near``: whether ``safe``
        is within ``repair_margin``, where the caller knows it."""
        col, full_q, cfg = self.collision, self.ik.full_q, self.config
        if safe is not None and safe_near is None:  # once for every candidate's path
            safe_near = col.in_collision(full_q(safe), margin=cfg.repair_margin)

        def pose(b: np.ndarray) -> np.ndarray | None:  # the IK solution, if it keeps clear by the repair margin
            qc = self.ik.solve(b, bad, max_iters=cfg.clear_iters)
            return None if col.in_collision(full_q(qc), margin=cfg.repair_margin) else qc

        def reachable(qc: np.ndarray | None) -> bool:  # its straight path from ``safe`` is free
            return qc is not None and (safe is None or self._first_hit(safe, qc, safe_near, False) is None)

        if not cfg.clear_bends or cfg.clear_candidates < 1:
            return None
        if last:  # the previous frame's bend first: a run of frames in contact usually needs about the same
            mask, w, f_last = last
            for f in (cfg.clear_shrink * f_last, f_last):  # a little less first, so that the bend can shrink
                qc = pose(self._bent(bones, mask, w, [f])[0])
                if reachable(qc):
                    last[2] = f
                    return qc
        # the arms within the margin the candidate must keep (an arm only near the body, not in
        # contact, would otherwise fail every candidate that bends the other one)
        arms = col.arms_in_collision(full_q(bad), margin=cfg.repair_margin)
        if not arms:
            return None
        groups = [[a == 0, a == 1] for a in arms] + ([[True, True]] if len(arms) > 1 else [])
        coarse = np.asarray(cfg.clear_bends, float)

        # every (group, way, coarse bend), best first by the mean cosine of the bent bones to ``bones``:
        # all of them at once, (groups, ways, bends, 2 arms, 2 bones, 3)
        masks = np.asarray(groups, float)
        cand = (bones + coarse[None, None, :, None, None, None] * masks[:, None, None, :, None, None]
                * self._BEND_DIRECTIONS[None, :, None, :, None, :])
        cand /= np.linalg.norm(cand, axis=-1, keepdims=True)
        score = (cand * bones).sum(-1).mean((-2, -1)).ravel()
        for c in np.argsort(-score, kind="stable")[:cfg.clear_candidates]:
            g, w, k = np.unravel_index(c, cand.shape[:3])
            best = pose(cand[g, w, k])
            if not reachable(best):
                continue
            # the smallest bend of this group and way that keeps clear: bisection below the coarse one
            # on the poses alone, then the smallest one whose path is free
            lo, hi, smaller = (coarse[k - 1] if k else 0.0), coarse[k], []
            for _ in range(cfg.clear_refine):
                mid = 0.5 * (lo + hi)
                qc = pose(self._bent(bones, groups[g], w, [mid])[0])
                if qc is None:
                    lo = mid
                else:
                    hi = mid
                    smaller.append((mid, qc))
            f, qc = next(((f, qc) for f, qc in reversed(smaller) if reachable(qc)), (coarse[k], best))
            if last is not None:
                last[:] = [groups[g], w, f]
            return qc
        return None

    def _repair_frames(self, frames: np.ndarray, bones: np.ndarray | None = None, hints: np.ndarray | None = None,
                       hinted: Sequence[int] = (), bends: dict | None = None):
        """``frames`` (T, 14) rad with the self-collisions repaired (step 3 of the module
        docstring): (frames, repaired frame indices, one colliding pair per run of them,
        (T - 1,) bool: segments whose path came within ``repair_margin`` of a contact).
        ``hints`` (T, 14): a frame to take first where one must be repaired, if it keeps the
        repair margin and its path is free (the first pass's result, when a repaired path
        that was smoothed once more is repaired again); ``hinted``: the hints known to keep the
        repair margin (the frames the first pass repaired)."""
        out = frames.copy()
        near = np.zeros(max(len(frames) - 1, 0), dtype=bool)
        if self.collision is None:
            return out, [], [], near
        safe = self.rest_posture
        safe_near = None  # whether safe is within repair_margin, where known
        repaired, pairs, last_bend = [], set(), []
        col, full_q, margin = self.collision, self.ik.full_q, self.config.repair_margin
        for k, q in enumerate(frames):
            # frame 0: the frame itself; later frames: the straight path from the last
            # collision-free frame to this one, which ends at this frame. A frame that itself
            # collides needs no scan to know that it must be repaired (only the fallback
            # below needs where its path first collides)
            q_near = col.in_collision(full_q(q), margin=margin)
            if q_near and col.in_collision(full_q(q)):
                hit = 1.0
                if k:
                    near[k - 1] = True
            elif k:
                hit, near[k - 1], q_near = self._scan(safe, q, safe_near, q_near)
            else:
                hit = None
            if hit is not None:
                if not repaired or repaired[-1] != k - 1:  # name the pair once per run of frames
                    pairs.update(col.colliding_pairs(full_q(safe + hit * (q - safe)), first_only=True))
                clear = None
                if hints is not None and np.abs(hints[k] - q).max() <= self.config.hint_distance \
                        and (k in hinted or not col.in_collision(full_q(hints[k]), margin=margin)) \
                        and (k == 0 or self._first_hit(safe, hints[k], safe_near, False) is None):
                    clear = hints[k]
                elif bones is not None:
                    clear = self._keep_clear(safe if k else None, q, bones[k], safe_near, last_bend)
                    if clear is not None and bends is not None:
                        bends[k] = (tuple(last_bend[0]), last_bend[1], last_bend[2])
                if clear is None and k:
                    hit = self._scan(safe, q, safe_near, True)[0] or 1.0  # where its path first collides
                q = clear if clear is not None else self._repair(safe, q, hit, bones[k] if bones is not None else None)
                repaired.append(k)
                q_near = False  # every repair keeps repair_margin
            safe, safe_near = q, q_near
            out[k] = q
        return out, repaired, sorted(pairs), near

    #: points checked between two path points that come within ``repair_margin`` of a contact
    _NEAR_SUBDIVISIONS = 4
    #: collision tests made by :meth:`_scan` so far (the blend search's budget counts them)
    points_checked = 0

    def _first_hit(self, a: np.ndarray, b: np.ndarray, a_near: bool | None = None, b_near: bool | None = None) -> float | None:
        """The fraction s in (0, 1] of the first colliding point of the straight path a -> b
        (points at most ``path_resolution`` rad apart, ``a`` itself excluded, ``b``
        included), or None when none collides (see :meth:`_scan`)."""
        return self._scan(a, b, a_near, b_near)[0]

    def _scan(self, a: np.ndarray, b: np.ndarray, a_near: bool | None = None,
              b_near: bool | None = None) -> tuple[float | None, bool, bool]:
        """(:meth:`_first_hit`, whether a checked point came within ``repair_margin``, whether
        ``b`` is within it (False after a hit)).

        ``a_near``, ``b_near``: whether ``a`` and ``b`` are within ``repair_margin``, where the
        caller knows it (None: checked here).

        Where the path runs close to the body (a point, ``a`` included, within
        ``repair_margin``), the interval on either side of it is also checked at
        ``_NEAR_SUBDIVISIONS`` times the resolution: at 0.05 rad alone, paths that slid
        along the body from one repaired frame to the next touched it between two checked
        points (3 of 2,337 clips)."""
        col, full_q, near_margin = self.collision, self.ik.full_q, self.config.repair_margin
        n = max(1, int(np.ceil(np.abs(b - a).max() / self.config.path_resolution)))
        sub = self._NEAR_SUBDIVISIONS
        if a_near is None:
            a_near = col.in_collision(full_q(a), margin=near_margin)  # a repaired frame often is
            self.points_checked += 1
        prev_near = any_near = a_near
        for i in range(1, n + 1):
            if i == n and b_near is not None:
                near = b_near
            else:
                near = col.in_collision(full_q(a + (i / n) * (b - a)), margin=near_margin)
                self.points_checked += 1
            any_near |= near
            if near or prev_near:
                # the interval's end point itself only where it is near: a point not within
                # repair_margin is not within the smaller collision margin either
                for j in range(1, sub + 1 if near else sub):
                    s = (i - 1 + j / sub) / n
                    self.points_checked += 1
                    if col.in_collision(full_q(a + s * (b - a))):
                        return s, True, False
            prev_near = near
        return None, any_near, near

    def _repair(self, safe: np.ndarray, bad: np.ndarray, hit: float = 1.0, bones: np.ndarray | None = None) -> np.ndarray:
        """The point nearest ``bad`` on the segment safe -> bad before its first colliding
        point ``hit`` (a fraction of the way) that is collision-free; or, where it follows
        ``bones`` better, one arm at ``bad`` and only the other moved back (:meth:`_repair_one_arm`),
        so that an arm clear of the contact is not held back with the one in it.

        ``safe`` is collision-free by construction: the rest posture (checked in
        ``__init__``), a frame that passed the check, or a repaired frame, which passed it
        with the larger repair margin (a pair within the checker's margin is within the
        repair margin too). The path from ``safe`` up to ``hit`` passed the check. So the
        repair cannot fail; at worst it returns ``safe``.
        """
        col, margin = self.collision, self.config.repair_margin
        lo = self._last_free(lambda s: not col.in_collision(self.ik.full_q(safe + s * (bad - safe)), margin=margin), hit)
        best = safe + lo * (bad - safe)
        if bones is not None and self.config.repair_one_arm:
            best = self._repair_arms(safe, bad, best, bones)
        if np.abs(best - safe).max() < self.config.stuck_step and np.abs(bad - safe).max() > 2 * self.config.stuck_step:
            best = self._retreat(safe, best)
        return best

    def _retreat(self, safe: np.ndarray, stuck: np.ndarray) -> np.ndarray:
        """A step from ``safe`` toward the rest posture (at most ``retreat_step`` rad for any joint):
        both arms, else the right or the left arm alone (the other held), as far along it as keeps
        ``repair_margin`` on a free straight path; ``stuck`` if none moves. For a frame whose repair
        could not move the robot: from a pose wedged against the body the straight path to every
        later frame may be blocked, and the rest posture is clear of it."""
        col, margin, n = self.collision, self.config.repair_margin, len(safe) // 2

        def free(q: np.ndarray) -> bool:
            return not col.in_collision(self.ik.full_q(q), margin=margin) and self._first_hit(safe, q) is None

        for arms in (slice(0, 2 * n), slice(0, n), slice(n, 2 * n)):
            d = np.zeros_like(safe)
            d[arms] = self.rest_posture[arms] - safe[arms]
            span = np.abs(d).max()
            if span < 1e-9:
                continue
            top = min(1.0, self.config.retreat_step / span)
            if free(safe + top * d):
                return safe + top * d
            lo = self._last_free(lambda s: free(safe + s * d), top)
            if lo * span >= self.config.stuck_step:
                return safe + lo * d
        return stuck

    def _repair_arms(self, safe: np.ndarray, bad: np.ndarray, best: np.ndarray, bones: np.ndarray) -> np.ndarray:
        """``best``, or one arm at ``bad`` and the other moved back where that follows ``bones`` better."""
        score = float((self.ik.link_directions(best) * bones).sum(-1).mean())
        for arm in (0, 1):
            q1 = self._repair_one_arm(safe, bad, arm)
            if q1 is not None:
                s1 = float((self.ik.link_directions(q1) * bones).sum(-1).mean())
                if s1 > score:
                    best, score = q1, s1
        return best

    def _repair_one_arm(self, safe: np.ndarray, bad: np.ndarray, arm: int) -> np.ndarray | None:
        """Arm ``arm`` moved back along safe -> bad (bisection) while the other arm goes all the
        way to ``bad``: the frame nearest ``bad`` so made that keeps ``repair_margin`` and whose
        straight path from ``safe`` is free; None if even the arm held at ``safe`` collides."""
        n = len(bad) // 2
        sl = slice(arm * n, (arm + 1) * n)
        col, margin = self.collision, self.config.repair_margin

        def frame(s: float) -> np.ndarray:
            out = bad.copy()
            out[sl] = safe[sl] + s * (bad[sl] - safe[sl])
            return out

        def free(q: np.ndarray) -> bool:
            return not col.in_collision(self.ik.full_q(q), margin=margin) and self._first_hit(safe, q) is None

        if not free(frame(0.0)):
            return None
        return frame(self._last_free(lambda s: free(frame(s)), 1.0))  # 1.0 is not free, else the frame would be

    def _last_free(self, free, hi: float) -> float:
        """Bisection (``repair_bisections`` steps) on [0, ``hi``], 0 free and ``hi`` not: the last
        fraction found free."""
        lo = 0.0
        for _ in range(self.config.repair_bisections):
            mid = 0.5 * (lo + hi)
            if free(mid):
                lo = mid
            else:
                hi = mid
        return lo

    _CURVE_S = np.array([0.25, 0.5, 0.75])

    def _curve_hits(self, q: np.ndarray, v: np.ndarray, h: np.ndarray, near: np.ndarray | None = None,
                    stops: np.ndarray | None = None) -> np.ndarray:
        """(N-1,) bool: segments whose Hermite curve leaves the straight path between its
        knots by more than ``curve_deviation_check`` rad (measured at s = 1/4, 1/2, 3/4), or
        by a tenth of that where the straight path came near the body (``near`` (N-1,) bool),
        and collides at one of the points checked along it, at most ``path_resolution`` rad
        apart (the straight path's spacing; 3 points were too few once the tempo smoothing
        made the curves rounder: a contact between s = 0.3 and 0.45 went unseen; and a
        curve 0.006 rad off a path that slid along the body touched it). A segment between
        two ``stops`` is the straight path (checked with the frames) and is not checked."""
        if self.collision is None or len(q) < 2:
            return np.zeros(max(len(q) - 1, 0), dtype=bool)
        s = self._CURVE_S[:, None, None]
        curve = hermite_positions(q, v, h, self._CURVE_S)  # (3, N-1, J)
        dev = np.abs(curve - (q[None, :-1] + s * np.diff(q, axis=0)[None])).max(axis=(0, 2))
        hits = np.zeros(len(h), dtype=bool)
        fine = np.linspace(0.0, 1.0, 9)
        limit = np.full(len(h), self.config.curve_deviation_check)
        if near is not None:
            limit[near] *= 0.1
        check = dev > limit
        if stops is not None:
            check &= ~(stops[:-1] & stops[1:])
        for k in np.flatnonzero(check):
            seg = slice(k, k + 2)
            pts = hermite_positions(q[seg], v[seg], h[k:k + 1], fine)[:, 0]  # (9, J)
            length = np.abs(np.diff(pts, axis=0)).max(axis=1).sum()  # rad, largest joint, along the curve
            m = max(4, int(np.ceil(length / self.config.path_resolution)))
            pts = hermite_positions(q[seg], v[seg], h[k:k + 1], np.arange(1, m) / m)[:, 0]
            hits[k] = any(self.collision.in_collision(self.ik.full_q(x)) for x in pts)
        return hits

    def _blend(self, start: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, BlendRoute]:
        """Rest-to-rest move(s) from ``start`` to the first frame, along straight legs that are
        all collision-free (checked as :meth:`_first_hit` checks them), through the first
        route found of:

        1. direct; through the rest posture; bending the elbows to the rest posture's first
           (the hands come up from the body), then through the rest posture;
        2. :attr:`BlendRoute.VIA_ARM_POSTURES`: the quickest chain of postures in which each
           arm is at one of its own start, first-frame, rest, elbow-bent or opened-sideways
           postures (:meth:`_arm_postures`), so that one arm can move while the other holds;
        3. :attr:`BlendRoute.SEARCHED`: a seeded RRT-connect search (:meth:`_rrt_connect`).

        2 and 3 share ``blend_search_points`` checked path points, so the search is bounded
        and deterministic. A start within the collision margin first moves straight out of
        it (:meth:`_out_of_contact`; :attr:`BlendRoute.OUT_OF_CONTACT_FIRST`). (times,
        positions, velocities, route); :attr:`BlendRoute.IN_COLLISION` (the direct path)
        when no route is found."""
        cfg = self.config
        points, route = [start, first], BlendRoute.DIRECT
        if self.collision is not None:
            legs = _Legs(self, cfg.blend_search_points)
            pre = []
            if self.collision.in_collision(self.ik.full_q(start)):
                out = self._out_of_contact(start, first, legs, max_points=legs.left // 3)
                if out is not None:
                    pre, start = [start], out
            found = self._blend_route(start, first, legs)
            if found is None:
                route = BlendRoute.IN_COLLISION  # the direct path from the start as given
            else:
                route, via = found
                points = [*pre, *via]
                if pre:
                    route = BlendRoute.OUT_OF_CONTACT_FIRST
        T, Q, V = [np.zeros(1)], [points[0][None]], [np.zeros((1, len(start)))]
        for a, b in zip(points[:-1], points[1:]):
            t, q, v = rest_to_rest(a, b, self.max_velocity, self.max_acceleration, sample_dt=cfg.frame_dt)
            T.append(T[-1][-1] + t[1:])
            Q.append(q[1:])
            V.append(v[1:])
        return np.concatenate(T), np.concatenate(Q), np.concatenate(V), route

    def _blend_route(self, start, first, legs: "_Legs"):
        """(route, points from ``start`` to ``first``) of :meth:`_blend`'s steps 1 to 3, or None."""
        rest = self.rest_posture
        bent = start.copy()
        bent[self._elbows] = rest[self._elbows]
        for r, pts in ((BlendRoute.DIRECT, [start, first]), (BlendRoute.VIA_REST, [start, rest, first]),
                       (BlendRoute.ELBOWS_BENT_VIA_REST, [start, bent, rest, first])):
            if legs.route_free(pts):
                return r, pts
        pts = self._via_arm_postures(start, first, legs, max_points=legs.left // 3)
        if pts is not None:
            return BlendRoute.VIA_ARM_POSTURES, pts
        pts = self._rrt_connect(start, first, legs)
        if pts is not None:
            return BlendRoute.SEARCHED, pts
        return None

    #: rad: the opened-sideways arm posture turns s0 this far outward from the rest posture
    _OPEN_S0 = 0.8

    def _arm_postures(self, start: np.ndarray, first: np.ndarray) -> list[np.ndarray]:
        """Candidate postures (7,) rad of each arm [right, left] for the blend's via-points:
        the arm's start, first-frame and rest postures; start and first frame with the elbow
        (e1) at the rest posture's; and start, first frame and rest opened sideways (s0 turned
        ``_OPEN_S0`` outward, e0 and e1 at the rest posture's: the hand away from the body
        and the other arm)."""
        rest, n = self.rest_posture, len(self.joint_names) // 2
        out = []
        for arm, outward in ((0, -1.0), (1, 1.0)):  # right s0 < 0 and left s0 > 0 turn outward
            sl = slice(arm * n, (arm + 1) * n)
            s, f, r = start[sl], first[sl], rest[sl]
            cands = [s, f, r]
            for x in (s, f):
                b = x.copy()
                b[3] = r[3]  # e1
                cands.append(b)
            for x in (s, f, r):
                o = x.copy()
                o[0] = r[0] + outward * self._OPEN_S0
                o[2:4] = r[2:4]  # e0, e1
                cands.append(o)
            lo, hi = self.lower[sl], self.upper[sl]
            uniq = []
            for c in cands:
                c = np.clip(c, lo, hi)
                if not any(np.array_equal(c, u) for u in uniq):
                    uniq.append(c)
            out.append(uniq)
        return out

    def _leg_time(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """s: the duration of the rest-to-rest cubic between rows of ``a`` and ``b`` (..., 14)
        (as :func:`~baxter_sim.timescale.rest_to_rest` computes it, without its minimum)."""
        d = np.abs(b - a)
        return np.maximum(1.5 * d / self.max_velocity, np.sqrt(6.0 * d / self.max_acceleration)).max(axis=-1)

    def _via_arm_postures(self, start, first, legs: "_Legs", max_points: int) -> list[np.ndarray] | None:
        """The quickest chain start -> ... -> first (in rest-to-rest time) through the postures
        made of one :meth:`_arm_postures` candidate per arm whose straight legs are free;
        the legs are checked lazily, along the quickest chain not yet known to collide; None
        after ``max_points`` checked points (of 117 blends whose first three routes collide,
        on the dataset, 90% found one within 390 points, and the rest is better left to
        :meth:`_rrt_connect`)."""
        right, left = self._arm_postures(start, first)
        nodes = [start, first] + [np.concatenate([r, lf]) for r in right for lf in left]
        nodes = [x for k, x in enumerate(nodes) if k < 2 or not any(np.array_equal(x, y) for y in nodes[:2])]
        X = np.array(nodes)
        n = len(X)
        cost = self._leg_time(X[:, None], X[None]) + 0.05  # a stop costs a little more than its move
        np.fill_diagonal(cost, np.inf)
        # via-points themselves within the margin are no use
        for k in range(2, n):
            if self.collision.in_collision(self.ik.full_q(X[k])):
                cost[k, :] = cost[:, k] = np.inf
        legs.charge(n - 2)
        known = np.zeros((n, n), dtype=bool)
        stop = legs.left - max_points
        while legs.left > stop:
            path = _shortest_path(cost, 0, 1)
            if path is None:
                return None
            for a, b in zip(path[:-1], path[1:]):
                if known[a, b]:
                    continue
                free = legs.free(X[a], X[b])
                if free is None:  # out of budget
                    return None
                known[a, b] = known[b, a] = True
                if not free:
                    cost[a, b] = cost[b, a] = np.inf
                    break
            else:
                return [X[k] for k in path]
        return None

    #: rad (largest joint): the RRT-connect step, and the spread of its samples about the key postures
    _RRT_STEP = 0.4
    _RRT_SPREAD = 0.6

    def _rrt_connect(self, start, first, legs: "_Legs") -> list[np.ndarray] | None:
        """A collision-free chain of straight legs start -> first found by RRT-connect in joint
        space (two trees, each step at most ``_RRT_STEP`` rad, samples about the
        :meth:`_arm_postures` of each arm, seeded by ``blend_seed``), shortened by dropping
        via-points whose neighbours see each other; None when ``legs`` runs out first."""
        rng = np.random.default_rng(self.config.blend_seed)
        arms = self._arm_postures(start, first)
        n = len(self.joint_names) // 2
        trees = [([start], [-1]), ([first], [-1])]

        def sample():
            x = np.concatenate([
                (lambda c, d, s: c + s * (d - c))(cands[rng.integers(len(cands))], cands[rng.integers(len(cands))],
                                                  rng.random())
                for cands in arms])
            x = x + rng.normal(scale=self._RRT_SPREAD, size=2 * n)
            return np.clip(x, self.lower, self.upper)

        def extend(tree, x):
            """Grow ``tree`` toward ``x`` by steps until it reaches it or a leg collides: the
            index of the last node added, whether it is ``x``, or None when out of budget."""
            pts, par = tree
            P = np.array(pts)
            i = int(np.abs(P - x).max(axis=1).argmin())
            last = None
            while True:
                d = x - pts[i]
                dist = np.abs(d).max()
                y = x if dist <= self._RRT_STEP else pts[i] + d * (self._RRT_STEP / dist)
                free = legs.free(pts[i], y)
                if free is None:
                    return None
                if not free:
                    return last, False
                pts.append(y)
                par.append(i)
                i = last = len(pts) - 1
                if y is x:
                    return last, True

        while not legs.spent:
            x = sample()
            if self.collision.in_collision(self.ik.full_q(x)):
                legs.charge(1)
                continue
            a, b = trees
            got = extend(a, x)
            if got is None:
                return None
            k, _ = got
            if k is None:
                trees.reverse()
                continue
            got = extend(b, a[0][k])
            if got is None:
                return None
            j, reached = got
            if reached:
                chain_a, chain_b = _chain(a, k), _chain(b, j)
                path = chain_a[::-1] + chain_b[1:]
                if a[0][0] is not start:
                    path = path[::-1]
                return self._shortcut(path, legs)
            trees.reverse()
        return None

    def _shortcut(self, path: list[np.ndarray], legs: "_Legs") -> list[np.ndarray]:
        """``path`` with via-points dropped where a later point is reachable by a free leg
        (greedy, farthest first, within the remaining budget)."""
        out, i = [path[0]], 0
        while i < len(path) - 1:
            for j in range(len(path) - 1, i, -1):
                if j == i + 1 or legs.free(path[i], path[j]):
                    break
            out.append(path[j])
            i = j
        return out

    def _out_of_contact(self, start, first, legs: "_Legs", max_points: int) -> np.ndarray | None:
        """The nearest point (largest joint change) outside the collision margin on the
        straight lines from ``start`` toward the blend's candidate postures
        (:meth:`_arm_postures`, moving both arms or one) and along seeded random directions,
        reached by a leg whose points after ``start`` are contact-free (margin 0); None when
        none is found within 1 rad, or within ``max_points`` checked points."""
        col, full_q, res = self.collision, self.ik.full_q, self.config.path_resolution
        rng = np.random.default_rng(self.config.blend_seed)
        right, left = self._arm_postures(start, first)
        n = len(self.joint_names) // 2
        targets = [np.concatenate([r, lf]) for r in right for lf in left]
        targets += [np.concatenate([r, start[n:]]) for r in right] + [np.concatenate([start[:n], lf]) for lf in left]
        dirs = [t - start for t in targets if np.abs(t - start).max() > 1e-9]
        dirs += list(rng.normal(size=(32, 2 * n)))
        best, best_d = None, 1.0 + 1e-9
        stop = legs.left - max_points
        for d in dirs:
            if legs.left <= stop:
                break
            d = d / np.abs(d).max()  # unit step in the largest joint
            k = 1
            while k * res < best_d:
                x = np.clip(start + (k * res) * d, self.lower, self.upper)
                legs.charge(1)
                if col.in_collision(full_q(x), margin=0.0):
                    break
                if not col.in_collision(full_q(x)):
                    # the leg between the checked points, at the fine resolution, contact-free
                    fine = [start + s * (x - start) for s in np.linspace(0, 1, 4 * k + 1)[1:]]
                    legs.charge(len(fine))
                    if not any(col.in_collision(full_q(p), margin=0.0) for p in fine):
                        best, best_d = x, k * res
                    break
                k += 1
        return best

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
        q, repaired, pairs, near = self._solve_frames(poses)
        h, v, scale_info = scale_segments(q, cfg.frame_dt, self.max_velocity, self.max_acceleration,
                                          method=cfg.time_scaling)
        stops = np.zeros(len(q), dtype=bool)
        for _ in range(4):  # new stops change the neighbouring segments' curves: check again
            hit = self._curve_hits(q, v, h, near, stops)
            if not hit.any():
                break
            stops[:-1] |= hit
            stops[1:] |= hit
            h, v, scale_info = scale_segments(q, cfg.frame_dt, self.max_velocity, self.max_acceleration, stops=stops,
                                              method=cfg.time_scaling)
        times = np.concatenate([[0.0], np.cumsum(h)])
        nominal = cfg.frame_dt * (len(q) - 1)
        res = dict(slowdown=float(times[-1] / nominal) if nominal > 0 else 1.0,
                   uniform_factor=scale_info["uniform_factor"], repaired_frames=repaired, collision_pairs=pairs,
                   rest_knots=np.flatnonzero(stops).tolist())
        if start is not None:
            s = self.start_vector(start)
            sc = np.clip(s, self.lower, self.upper)
            bt, bq, bv, route = self._blend(sc, q[0])
            res.update(blend_route=route, blend_duration=float(bt[-1]), frame_offset=len(bt) - 1,
                       start_clamped=float(np.abs(sc - s).max()))
            times = np.concatenate([bt[:-1], bt[-1] + times])
            q = np.concatenate([bq[:-1], q])
            v = np.concatenate([bv[:-1], v])
        return RetargetResult(Trajectory(self.joint_names, q, v, times), **res)


def _shortest_path(cost: np.ndarray, src: int, dst: int) -> list[int] | None:
    """Node indices of the cheapest path src -> dst in the dense graph ``cost`` (n, n)
    (np.inf: no edge), Dijkstra; None when there is none."""
    n = len(cost)
    dist = np.full(n, np.inf)
    prev = np.full(n, -1)
    done = np.zeros(n, dtype=bool)
    dist[src] = 0.0
    while True:
        u = int(np.where(done, np.inf, dist).argmin())
        if done[u] or not np.isfinite(dist[u]):
            return None
        if u == dst:
            break
        done[u] = True
        alt = dist[u] + cost[u]
        better = (alt < dist) & ~done
        dist[better] = alt[better]
        prev[better] = u
    path = [dst]
    while path[-1] != src:
        path.append(int(prev[path[-1]]))
    return path[::-1]


def _chain(tree, k: int) -> list[np.ndarray]:
    """The points of an RRT ``tree`` (points, parent indices) from node ``k`` back to its root."""
    pts, par = tree
    out = []
    while k >= 0:
        out.append(pts[k])
        k = par[k]
    return out


class _Legs:
    """Straight-leg checks (:meth:`Retargeter._first_hit`) for one blend: each leg checked
    once, and a budget of path points shared by the searches."""

    def __init__(self, rt: Retargeter, budget_points: int):
        self.rt, self.left = rt, int(budget_points)
        self._known: dict[tuple[bytes, bytes], bool] = {}

    @property
    def spent(self) -> bool:
        return self.left <= 0

    def charge(self, points: int) -> None:
        self.left -= points

    def free(self, a: np.ndarray, b: np.ndarray) -> bool | None:
        """Whether the straight leg a -> b is collision-free; None when the budget is spent."""
        key = (a.tobytes(), b.tobytes())
        if key not in self._known:
            if self.spent:
                return None
            before = self.rt.points_checked
            self._known[key] = self._known[key[::-1]] = self.rt._first_hit(a, b) is None
            self.left -= self.rt.points_checked - before
        return self._known[key]

    def route_free(self, pts) -> bool:
        """Whether every leg of ``pts`` is free (the first three routes: not charged to the budget)."""
        for a, b in zip(pts[:-1], pts[1:]):
            key = (a.tobytes(), b.tobytes())
            if key not in self._known:
                self._known[key] = self._known[key[::-1]] = self.rt._first_hit(a, b) is None
            if not self._known[key]:
                return False
        return True
