"""Joint angles for each pose frame, collision-free (no ROS, no torch): step 3 of :mod:`baxter_sim.retarget`.

:class:`FrameRepair` solves the IK of every frame (:class:`~baxter_sim.ik.BoneIK`), smooths the
solutions over the clip for tempo, and repairs the frames whose solution, or whose straight path
from the previous frame, comes within the margin of a self-collision: first re-solved with bent
bones (:class:`~baxter_sim.bends.BendClear`), else moved back along the path toward the previous
frame, one arm or both, else stepped toward the rest posture. The previous frame is collision-free
by construction, so a repair cannot fail. Units: rad, m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .bends import BendClear
from .ik import BoneIK
from .collision import DEFAULT_MARGIN
from .pathcheck import PathChecker, bisect


@dataclass
class RepairConfig:
    """The frame repair's settings (:class:`FrameRepair`, :class:`~baxter_sim.bends.BendClear`), units in each comment."""

    repair_margin: float = 2 * DEFAULT_MARGIN  #: m, clearance a repaired frame gets
    repair_bisections: int = 5  #: steps of the line search that moves a frame back along its path
    #: fractions (of a unit bone): a frame that would collide is first re-solved with the colliding arm's
    #: bones bent away from the body by these (elbow out, hand out or in front: see
    #: :meth:`baxter_sim.bends.BendClear.keep_clear`); the collision-free candidate closest to the person's
    #: bones is taken over moving the frame back toward the last safe one. () turns it off: colliding
    #: frames are only moved back
    clear_bends: tuple[float, ...] = (0.4, 1.0)
    clear_iters: int = 8  #: IK iterations of each such candidate (warm-started at the colliding solution)
    clear_candidates: int = 18  #: the best-ranked bends tried per frame (bounds the work of a frame that none clears)
    #: a frame no bend keeps clear: one arm may go on to it while only the other moves back (False:
    #: both arms move back together)
    repair_one_arm: bool = True
    #: rad: a repair that moves no joint by this much while the frame is farther than twice that
    #: is stuck: the frame steps toward the rest posture instead, by at most retreat_step (0: never)
    stuck_step: float = 0.02
    retreat_step: float = 0.2  #: rad, largest joint
    resmooth: bool = True  #: smooth a repaired path once more and repair what that brought into contact
    #: rad: the second repair takes the first's frame as a hint only where it is this close (every joint) to
    #: the frame it would replace: the second smoothing can move an arm far along motions that move no bone
    #: (wrist roll w0, s0 against e0), and a hint from before it left a one-frame spike (data_1830: left w0
    #: 2.0 -> 0.15 -> 2.3 rad, executed 16.2 s instead of 12.9 s)
    hint_distance: float = 0.5
    clear_shrink: float = 0.5  #: fraction: the previous frame's bend times this is tried first, then that bend
    #: bisection steps toward a smaller bend, below the coarse bend that keeps clear (3 against 2: cosine
    #: p10 0.949 -> 0.951 on generated actions, 0.967 -> 0.969 on every 10th clip, +0.3 ms a generated action)
    clear_refine: int = 3
    #: fraction: every frame of a run kept clear by the same bend gets at least this fraction of the run's
    #: largest bend (:meth:`baxter_sim.bends.BendClear.held_bends`; 0: each frame its own smallest bend)
    clear_hold: float = 0.75


class FrameRepair:
    """Per-frame IK, whole-clip smoothing and collision repair of a clip's frames.

    ``config``: a :class:`RepairConfig`; ``paths``: the retargeter's
    :class:`~baxter_sim.pathcheck.PathChecker`; ``rest_posture`` (14,) rad,
    collision-free; ``smooth_weights``: (acceleration, velocity) weights of
    :meth:`~baxter_sim.ik.BoneIK.smooth_path`, None for no smoothing.
    """

    def __init__(self, ik: BoneIK, paths: PathChecker, config: RepairConfig, rest_posture: np.ndarray,
                 smooth_weights: tuple[np.ndarray, np.ndarray] | None):
        self.ik, self.paths, self.config = ik, paths, config
        self.rest_posture, self.smooth_weights = rest_posture, smooth_weights
        self.bends = BendClear(ik, paths, config)

    def solve(self, bones: np.ndarray):
        """(joint angles (T, 14) rad, one collision-checked IK solution per frame of ``bones``
        (T, 2, 2, 3) (:func:`~baxter_sim.retarget.human_bones`); the repaired frames; one colliding pair
        named at the first frame of each run of them; (T - 1,) bool: segments whose checked path
        came within ``repair_margin`` of a contact)."""
        cfg = self.config
        q = np.empty((len(bones), len(self.rest_posture)))
        seed = None
        for k, b in enumerate(bones):
            # warm start: the previous frame's IK solution (the repair comes later; a repaired
            # frame would be far from the next solution)
            q[k] = seed = self.ik.solve(b, seed)
        smooth = self.smooth_weights is not None
        if smooth:
            wa, wv = self.smooth_weights
            raw, q = q, self.ik.smooth_path(q, wa, wv)
        bends = {}
        q, repaired, pairs, near = self.repair_frames(q, bones, bends=bends)
        if smooth and repaired and cfg.clear_bends and cfg.resmooth:
            # frames re-solved to keep clear can sit apart from their neighbours: smooth again, the
            # per-frame solutions with the repaired frames in place of theirs (the other frames are
            # smoothed once, not twice), and repair what that brought into contact
            if cfg.clear_hold > 0:
                q = self.bends.held_bends(q, bones, bends)
            target = raw.copy()
            target[repaired] = q[repaired]
            q, again, more, near = self.repair_frames(self.ik.smooth_path(target, wa, wv), bones, hints=q,
                                                       hinted=set(repaired))
            repaired, pairs = sorted(set(repaired) | set(again)), sorted(set(pairs) | set(more))
        return q, repaired, pairs, near

    def repair_frames(self, frames: np.ndarray, bones: np.ndarray | None = None, hints: np.ndarray | None = None,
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
        safe = self.rest_posture
        safe_near = None  # whether safe is within repair_margin, where known
        repaired, pairs, last_bend = [], set(), []
        col, full_q, margin = self.paths.collision, self.ik.full_q, self.config.repair_margin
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
                hit, near[k - 1], q_near = self.paths.scan(safe, q, safe_near, q_near)
            else:
                hit = None
            if hit is not None:
                if not repaired or repaired[-1] != k - 1:  # name the pair once per run of frames
                    pairs.update(col.colliding_pairs(full_q(safe + hit * (q - safe)), first_only=True))
                clear = None
                if hints is not None and np.abs(hints[k] - q).max() <= self.config.hint_distance \
                        and (k in hinted or not col.in_collision(full_q(hints[k]), margin=margin)) \
                        and (k == 0 or self.paths.first_hit(safe, hints[k], safe_near, False) is None):
                    clear = hints[k]
                elif bones is not None:
                    clear = self.bends.keep_clear(safe if k else None, q, bones[k], safe_near, last_bend)
                    if clear is not None and bends is not None:
                        bends[k] = (tuple(last_bend[0]), last_bend[1], last_bend[2])
                if clear is None and k:
                    hit = self.paths.scan(safe, q, safe_near, True)[0] or 1.0  # where its path first collides
                q = clear if clear is not None else self._repair(safe, q, hit, bones[k] if bones is not None else None)
                repaired.append(k)
                q_near = False  # every repair keeps repair_margin
            safe, safe_near = q, q_near
            out[k] = q
        return out, repaired, sorted(pairs), near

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
        margin = self.config.repair_margin
        lo = self._last_free(lambda s: not self.paths.collides(safe + s * (bad - safe), margin), hit)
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
        n = len(safe) // 2
        free = self._reachable(safe)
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
        free = self._reachable(safe)

        def frame(s: float) -> np.ndarray:
            out = bad.copy()
            out[sl] = safe[sl] + s * (bad[sl] - safe[sl])
            return out

        if not free(frame(0.0)):
            return None
        return frame(self._last_free(lambda s: free(frame(s)), 1.0))  # 1.0 is not free, else the frame would be

    def _reachable(self, safe: np.ndarray):
        """A test of a frame q: it keeps ``repair_margin`` and its straight path from ``safe`` is free."""
        margin = self.config.repair_margin
        return lambda q: not self.paths.collides(q, margin) and self.paths.first_hit(safe, q) is None

    def _last_free(self, free, hi: float) -> float:
        """Bisection (``repair_bisections`` steps) on [0, ``hi``], 0 free and ``hi`` not: the last
        fraction found free."""
        return bisect(free, 0.0, hi, self.config.repair_bisections)
