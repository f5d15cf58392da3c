"""Keeping a frame clear of the body by bending the person's bones away from it (no ROS, no torch).

A frame whose IK solution, or whose straight path from the previous frame, comes within the repair
margin of a self-collision is re-solved with the bones of the arms near the body bent outward,
forward or both (:class:`BendClear`, used by :class:`~baxter_sim.frames.FrameRepair`). Units: rad, m.
"""

from __future__ import annotations

import numpy as np

from .ik import BoneIK
from .pathcheck import PathChecker, bisect


class BendClear:
    """Bent-bone re-solves of frames in contact (``config``: the
    :class:`~baxter_sim.frames.RepairConfig` fields ``clear_*`` and ``repair_margin``)."""

    def __init__(self, ik: BoneIK, paths: PathChecker, config):
        self.ik, self.paths, self.config = ik, paths, config

    #: the directions :meth:`keep_clear` bends toward: out, forward, out and forward (ways x arms
    #: [right, left] x 3; +y is the robot's left, so out is -y for the right arm)
    _BEND_DIRECTIONS = np.array([[[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]],
                                 [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]],
                                 [[1.0, -1.0, 0.0], [1.0, 1.0, 0.0]]]) / np.array([1.0, 1.0, np.sqrt(2)])[:, None, None]

    def bent(self, bones: np.ndarray, mask, w: int, f) -> np.ndarray:
        """(n, 2, 2, 3): ``bones`` (2, 2, 3) with the arms of ``mask`` bent toward way ``w`` by each of
        the fractions ``f`` (n,)."""
        b = bones + (np.asarray(f, float)[:, None, None, None] * np.asarray(mask, float)[None, :, None, None]
                     * self._BEND_DIRECTIONS[w][None, :, None, :])
        return b / np.linalg.norm(b, axis=-1, keepdims=True)

    def held_bends(self, q: np.ndarray, bones: np.ndarray, bends: dict) -> np.ndarray:
        """``q`` with each frame of a run kept clear by the same bend (consecutive frames, same arms
        and way) whose bend is below ``clear_hold`` x the run's largest re-solved with that bend,
        where that keeps ``repair_margin``. The smallest bend of each frame alone puts the arm on the
        same boundary in every frame of the run (data_2167, a forearm across the belly: the elbow
        held where the forearm just clears the torso however the person's elbow swings, 6 deg of the
        person's 31); one bend for the run shifts the motion instead of flattening it (33 deg), and
        three quarters of it keeps most of the motion (23 deg) for less of the cosine (generated
        actions 0.982 -> 0.979, against 0.977 with the whole bend). ``bends``: {frame: (arm mask,
        way, bend)} of :meth:`keep_clear`."""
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
                    qc = self.ik.solve(self.bent(bones[k], mask, w, [top])[0], q[k], max_iters=cfg.clear_iters)
                    if not self.paths.collides(qc, cfg.repair_margin):
                        out[k] = qc
        return out

    def keep_clear(self, safe: np.ndarray | None, bad: np.ndarray, bones: np.ndarray,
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
        col, full_q, cfg = self.paths.collision, self.ik.full_q, self.config
        if safe is not None and safe_near is None:  # once for every candidate's path
            safe_near = col.in_collision(full_q(safe), margin=cfg.repair_margin)

        def pose(b: np.ndarray) -> np.ndarray | None:  # the IK solution, if it keeps clear by the repair margin
            qc = self.ik.solve(b, bad, max_iters=cfg.clear_iters)
            return None if col.in_collision(full_q(qc), margin=cfg.repair_margin) else qc

        def reachable(qc: np.ndarray | None) -> bool:  # its straight path from ``safe`` is free
            return qc is not None and (safe is None or self.paths.first_hit(safe, qc, safe_near, False) is None)

        if not cfg.clear_bends or cfg.clear_candidates < 1:
            return None
        if last:  # the previous frame's bend first: a run of frames in contact usually needs about the same
            mask, w, f_last = last
            for f in (cfg.clear_shrink * f_last, f_last):  # a little less first, so that the bend can shrink
                qc = pose(self.bent(bones, mask, w, [f])[0])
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
            smaller = []

            def clears(f: float) -> bool:
                qc = pose(self.bent(bones, groups[g], w, [f])[0])
                if qc is not None:
                    smaller.append((f, qc))
                return qc is not None

            bisect(clears, coarse[k], coarse[k - 1] if k else 0.0, cfg.clear_refine)
            f, qc = next(((f, qc) for f, qc in reversed(smaller) if reachable(qc)), (coarse[k], best))
            if last is not None:
                last[:] = [groups[g], w, f]
            return qc
        return None
