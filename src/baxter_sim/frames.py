"""Joint angles for each pose frame, collision-free (no ROS, no torch): step 3 of :mod:`baxter_sim.retarget`.

:class:`FrameSolver` solves the IK of every frame (:class:`~baxter_sim.ik.BoneIK`, with its
self-collision term: sphere pairs within ``IKConfig.clearance`` push apart, so an arm slides along
the body instead of entering it), smooths the solutions over the clip for tempo (with the same
collision term), and then verifies every frame and the straight path to it from the previous frame
with coal's mesh check (:class:`~baxter_sim.pathcheck.PathChecker`). A frame that fails is solved
again from the previous frame (the IK and its collision term, warm-started there: the arm slides
from where it is); if that still fails, the one fallback moves it back along the path toward the
previous frame, as little as needed (bisection before the path's first colliding point). The
previous frame is collision-free by construction (the rest posture for the first), so the fallback
cannot fail: every frame of the result and every path between them is collision-free. Units: rad, m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .collision import DEFAULT_MARGIN
from .ik import BoneIK
from .pathcheck import PathChecker, bisect


#: the whole-clip smoothing keeps the swing of an arm held at a joint limit or by the collision term: a bone whose
#: per-frame solutions swing less than :data:`HELD` times the person's bone (:func:`bone_swing`), and which the
#: smoothing leaves less than :data:`SWING_KEEP` of that, has its arm smoothed again with the tempo weights times
#: :data:`TEMPO_RELIEF`. Why: there the little swing left costs much joint motion for little bone motion, which the
#: tempo terms take out first (data_1139, data_2167: the person 30-31 deg, per frame 14 and 11, smoothed 8 and 7);
#: elsewhere the smoothing is as before (4 of every 10th dataset clip are smoothed again)
HELD = 0.5
SWING_KEEP = 0.8
TEMPO_RELIEF = 0.1


def bone_swing(d: np.ndarray) -> np.ndarray:
    """(2 arms, 2 bones) deg: how far each direction of (T, 2, 2, 3) swings over the clip, twice its largest
    angle from the mean direction (as bench/measure_retarget_dataset.py's frozen check measures it)."""
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    m = d.mean(0)
    m = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12)
    return 2.0 * np.degrees(np.arccos(np.clip((d * m).sum(-1), -1.0, 1.0))).max(0)


@dataclass
class RepairConfig:
    """The mesh check's settings and its one fallback (:class:`FrameSolver`), units in each comment."""

    #: m: the mesh check's clearance of a frame and its path (within it, the paths between frames are checked
    #: more finely; :class:`~baxter_sim.pathcheck.PathChecker`'s ``near_margin``)
    repair_margin: float = 2 * DEFAULT_MARGIN
    repair_bisections: int = 5  #: steps of the line search that moves a frame back along its path
    #: rad: a frame that fails the mesh check is solved again from the previous frame with IK steps of at
    #: most this (its path stays short, so that the collision term, not the straight path, decides where it goes)
    resolve_step: float = 0.05
    #: m: the collision term's clearance in that re-solve (above ``IKConfig.clearance``: a frame pressed
    #: against the body moves away from it first, so that its path to the next frame does not graze it)
    resolve_clearance: float = 0.05


class FrameSolver:
    """Per-frame IK, whole-clip smoothing and the mesh check of a clip's frames.

    ``config``: a :class:`RepairConfig`; ``paths``: the retargeter's
    :class:`~baxter_sim.pathcheck.PathChecker`; ``rest_posture`` (14,) rad,
    collision-free; ``smooth_weights``: (acceleration, velocity) weights of
    :meth:`~baxter_sim.ik.BoneIK.smooth_path`, None for no smoothing.
    """

    def __init__(self, ik: BoneIK, paths: PathChecker, config: RepairConfig, rest_posture: np.ndarray,
                 smooth_weights: tuple[np.ndarray, np.ndarray] | None):
        self.ik, self.paths, self.config = ik, paths, config
        self.rest_posture, self.smooth_weights = rest_posture, smooth_weights

    def solve(self, bones: np.ndarray):
        """(joint angles (T, 14) rad, one collision-checked IK solution per frame of ``bones``
        (T, 2, 2, 3) (:func:`~baxter_sim.retarget.human_bones`); the frames that failed the mesh check
        after the smoothing; one colliding pair named at the first frame of each run of them;
        (T - 1,) bool: segments whose checked path came within ``repair_margin`` of a contact)."""
        q = self.ik.solve_clip(bones)
        if self.smooth_weights is not None:
            q = self.smooth(q, bones)
        return self.verify(q, bones)

    def smooth(self, q: np.ndarray, bones: np.ndarray) -> np.ndarray:
        """The whole-clip smoothing (:meth:`~baxter_sim.ik.BoneIK.smooth_path`) of the per-frame solutions ``q``
        (T, 14) rad, keeping the swing of an arm held at a limit or by the body (:data:`SWING_KEEP`)."""
        wa, wv = self.smooth_weights
        out = self.ik.smooth_path(q, wa, wv)
        per_frame = bone_swing(self.ik.bone_vectors(q))
        held = per_frame < HELD * bone_swing(bones)
        if not held.any():
            return out
        weak = (held & (bone_swing(self.ik.bone_vectors(out)) < SWING_KEEP * per_frame)).any(axis=1)  # per arm
        if weak.any():
            scale = np.repeat(np.where(weak, TEMPO_RELIEF, 1.0), 7)
            out = self.ik.smooth_path(q, wa * scale, wv * scale)
        return out

    def verify(self, frames: np.ndarray, bones: np.ndarray):
        """``frames`` (T, 14) rad with every frame, and the straight path to it from the previous one,
        checked by coal at ``repair_margin`` / ``collision_margin`` (:meth:`PathChecker.scan`); a frame
        that fails is re-solved from the previous frame, else moved back along the path (the module
        docstring). The legs that the certificate of the mesh check passes as a whole (one batch for the clip:
        :meth:`PathChecker.clear_legs`) need no coal and give the same answer. Returns what :meth:`solve`
        returns."""
        out = frames.copy()
        near = np.zeros(max(len(frames) - 1, 0), dtype=bool)
        safe = self.rest_posture
        safe_near = None  # whether safe is within repair_margin, where known
        repaired, pairs = [], set()
        col, full_q, margin = self.paths.collision, self.ik.full_q, self.config.repair_margin
        clear = self.paths.clear_legs(frames)  # legs the certificate passes need no coal (as they are)
        for k, q in enumerate(frames):
            if clear[k] and (k == 0 or not repaired or repaired[-1] != k - 1):
                safe, safe_near = q, False
                out[k] = q
                continue
            hit, q_near = self._check(safe if k else None, q, safe_near, near, k)
            if hit is not None:
                if not repaired or repaired[-1] != k - 1:  # name the pair once per run of frames
                    pairs.update(col.colliding_pairs(full_q(safe + hit * (q - safe) if k else q), first_only=True))
                # solved again from the previous frame, in short steps: the collision term slides the arm
                # from where it is; the first frame, which no path leads to, from itself
                q = (self.ik.solve(bones[k], safe, max_step=self.config.resolve_step,
                                   clearance=self.config.resolve_clearance) if k else
                     self.ik.solve(bones[k], q, max_iters=self.ik.config.first_frame_iters))
                hit, q_near = self._check(safe if k else None, q, safe_near, near, k)
                if hit is not None:
                    q = self._move_back(safe, q, hit)  # the first frame: toward the rest posture
                    q_near = False  # the fallback keeps repair_margin
                repaired.append(k)
            safe, safe_near = q, q_near
            out[k] = q
        return out, repaired, sorted(pairs), near

    def _check(self, safe, q, safe_near, near, k):
        """(None, whether ``q`` is within ``repair_margin``) when frame ``q`` and its path from ``safe``
        (None: the first frame, no path) are free, else (the fraction of the path at its first
        colliding point, 1.0 without a path, False)."""
        col, full_q, margin = self.paths.collision, self.ik.full_q, self.config.repair_margin
        q_near = col.in_collision(full_q(q), margin=margin)
        if q_near and col.in_collision(full_q(q)):
            if k:
                near[k - 1] = True
                return self.paths.scan(safe, q, safe_near, True)[0] or 1.0, False
            return 1.0, False
        if safe is None:
            return None, q_near
        hit, seg_near, q_near = self.paths.scan(safe, q, safe_near, q_near)
        near[k - 1] |= seg_near
        return hit, q_near

    def _move_back(self, safe: np.ndarray, bad: np.ndarray, hit: float) -> np.ndarray:
        """The point nearest ``bad`` on the segment safe -> bad before its first colliding point ``hit``
        (a fraction of the way) that keeps ``repair_margin`` (bisection, ``repair_bisections`` steps).

        ``safe`` is collision-free by construction: the rest posture (checked by the retargeter), a
        frame that passed the check, or a moved-back frame, which passed it with the larger repair
        margin. The path from ``safe`` up to ``hit`` passed the check. So this cannot fail; at worst it
        returns ``safe``."""
        lo = bisect(lambda s: not self.paths.collides(safe + s * (bad - safe)), 0.0, hit,
                    self.config.repair_bisections)
        return safe + lo * (bad - safe)
