"""Self-collision along joint-space paths, with the URDF meshes (:class:`~baxter_sim.collision.SelfCollision`).

One :class:`PathChecker` serves both users: the bridge's safety layer (:mod:`baxter_sim.safety`:
the path as it will run, margin 0, points :data:`PATH_RESOLUTION` rad apart) and the retargeter
(straight legs between frames and the blend's legs, with a finer look where a path runs near the
body, and the timed curve between frames). :func:`bisect` is the one line search along a path. Its points
go to the checker in batches (:meth:`~baxter_sim.collision.SelfCollision.collisions`): the certificate
clears most of them in one call, coal tests the rest in order.

Units: rad, m, s.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import pinocchio as pin

from .robot import JointLimits, load_baxter
from .timescale import hermite, hermite_positions, segment_peaks
from .validate import TrajectoryError

#: rad: the bridge checks the path for self-collision at points at most this far apart (largest joint change)
PATH_RESOLUTION = 0.02
#: m: closer than this is a self-collision on the bridge (contact); the retargeter plans with
#: collision.DEFAULT_MARGIN (1 cm) of clearance, so its trajectories pass
PATH_COLLISION_MARGIN = 0.0
#: most points a path check may take (~20 us each); a retargeted action of 10 s takes a few hundred
MAX_PATH_POINTS = 20_000


def bisect(ok: Callable[[float], bool], good: float, bad: float, steps: int) -> float:
    """``steps`` halvings of the interval between ``good`` (``ok``) and ``bad`` (not ``ok``, either side
    of ``good``): the last fraction found ``ok``."""
    for _ in range(steps):
        mid = 0.5 * (good + bad)
        if ok(mid):
            good = mid
        else:
            bad = mid
    return good


def curve_steps(q: np.ndarray, v: np.ndarray | None, h: np.ndarray, resolution: float) -> np.ndarray:
    """(K-1,) float: into how many equal steps of time to cut each segment of the curve through knots
    ``q`` (K, J) with Hermite velocities ``v`` (None: straight lines) and durations ``h`` (K-1,) s so that
    no joint moves more than ``resolution`` rad in a step (bounded by the segment's exact peak speed), at
    least 1. The one spacing rule of the checked points of a timed path."""
    with np.errstate(over="ignore", invalid="ignore"):
        travel = (np.abs(np.diff(q, axis=0)) if v is None else segment_peaks(q, v, h)[0] * h[:, None]).max(axis=1)
    return np.maximum(1, np.ceil(travel / resolution))


class PathChecker:
    """Self-collision of configurations and paths.

    ``collision``: the mesh checker; ``index``: the indices in Pinocchio's q of a path's joints (the others
    at neutral: :meth:`to_q`);
    ``resolution`` (rad): the largest joint change between checked points; ``margin`` (m): what
    counts as a collision; ``near_margin`` (m): where a straight path comes this close, its
    intervals are checked :attr:`NEAR_SUBDIVISIONS` times finer (:meth:`scan`).
    :attr:`points_checked` counts the collision tests of :meth:`scan` (the blend search's budget).
    """

    #: points checked between two path points that come within ``near_margin`` of a contact
    NEAR_SUBDIVISIONS = 4
    #: s of a timed segment at which :meth:`curve_hits` measures how far the curve leaves the straight path
    CURVE_S = np.array([0.25, 0.5, 0.75])

    def __init__(self, collision, index: np.ndarray, resolution: float, margin: float,
                 near_margin: float | None = None):
        self.collision = collision
        self.index, self._neutral = np.asarray(index, dtype=int), pin.neutral(collision.model)
        self.resolution, self.margin = float(resolution), float(margin)  #: rad, m
        self.near_margin = self.margin if near_margin is None else float(near_margin)  #: m
        self.points_checked = 0

    @classmethod
    def for_joints(cls, limits: JointLimits, resolution: float = PATH_RESOLUTION,
                   margin: float = PATH_COLLISION_MARGIN) -> "PathChecker":
        """The bridge's checker, for joint vectors of the joints ``limits.names`` (the others at neutral)."""
        from .collision import SelfCollision

        robot = load_baxter(with_collision=True)
        return cls(SelfCollision(robot), [robot.q_index(n) for n in limits.names], resolution, margin)

    def to_q(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's q (..., nq) for joint vectors ``q`` (..., J), the other joints at neutral."""
        q = np.asarray(q, dtype=float)
        out = np.empty(q.shape[:-1] + self._neutral.shape)
        out[...] = self._neutral
        out[..., self.index] = q
        return out

    # -- the bridge: a trajectory as it will run ---------------------------------------------
    def samples(self, t: np.ndarray, q: np.ndarray, v: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(times (S,), positions (S, J)) along the curve through knots ``t`` (K,), ``q`` (K, J)
        with Hermite velocities ``v`` (K, J) (None: straight lines): each segment's end knot
        and points between, at most :attr:`resolution` rad apart; knot 0 excluded. Raises
        :class:`TrajectoryError` for more than :data:`MAX_PATH_POINTS` points."""
        h = np.diff(t)
        n = curve_steps(q, v, h, self.resolution)
        if n.sum() > MAX_PATH_POINTS:
            raise TrajectoryError(f"the path is too long to check for self-collision: {n.sum():.0f} points "
                                  f"{self.resolution:g} rad apart; the limit is {MAX_PATH_POINTS}")
        n = n.astype(int)
        ts, qs = [], [np.zeros((0, q.shape[1]))]
        for m in np.unique(n):  # the segments split into m steps each
            seg = np.flatnonzero(n == m)
            s = np.arange(1, m + 1) / m
            if v is None:
                pos = q[seg][None] + s[:, None, None] * (q[seg + 1] - q[seg])[None]
            else:
                # the segments of this step count only (hermite_positions would evaluate every segment)
                pos = hermite(q[seg][None], q[seg + 1][None], v[seg][None], v[seg + 1][None], h[seg][None, :, None],
                              s[:, None, None])
            ts.append((t[seg][None] + s[:, None] * h[seg][None]).T.reshape(-1))
            qs.append(pos.transpose(1, 0, 2).reshape(-1, q.shape[1]))
        ts, qs = np.concatenate([np.zeros(0)] + ts), np.concatenate(qs)
        order = np.argsort(ts, kind="stable")
        return ts[order], qs[order]

    def in_collision(self, q: np.ndarray) -> list[tuple[str, str]]:
        """[] or one colliding pair of object names at the joint vector ``q``."""
        return self.collision.first_collision(self.to_q(q), self.margin)

    def first_collision(self, t, q, v) -> tuple[tuple[float, tuple[str, str]] | None, int]:
        """((time s, object pair) of the first colliding point of the path (see :meth:`samples`)
        or None when it is collision-free, points checked)."""
        ts, qs = self.samples(t, q, v)
        hits = np.flatnonzero(self.collision.collisions(self.to_q(qs), self.margin, first=True))
        if len(hits):
            i = int(hits[0])
            return (float(ts[i]), self.in_collision(qs[i])[0]), i + 1
        return None, len(ts)

    # -- the retargeter: straight legs and timed segments -----------------------------------
    def collides(self, q: np.ndarray, margin: float | None = None) -> bool:
        """Whether ``q`` is within ``margin`` (default :attr:`margin`) m of a self-collision."""
        return self.collision.in_collision(self.to_q(q), margin=self.margin if margin is None else margin)

    def first_hit(self, a: np.ndarray, b: np.ndarray, a_near: bool | None = None,
                  b_near: bool | None = None, margin: float | None = None) -> float | None:
        """The fraction s in (0, 1] of the first colliding point of the straight path a -> b
        (points at most :attr:`resolution` rad apart, ``a`` itself excluded, ``b``
        included), or None when none collides (see :meth:`scan`)."""
        return self.scan(a, b, a_near, b_near, margin)[0]

    def scan(self, a: np.ndarray, b: np.ndarray, a_near: bool | None = None,
             b_near: bool | None = None, margin: float | None = None) -> tuple[float | None, bool, bool]:
        """(:meth:`first_hit`, whether a checked point came within :attr:`near_margin`, whether
        ``b`` is within it (False after a hit)).

        ``a_near``, ``b_near``: whether ``a`` and ``b`` are within :attr:`near_margin`, where the
        caller knows it (None: checked here). ``margin`` (m, at most :attr:`near_margin`): what counts
        as a collision, default :attr:`margin`.

        Where the path runs close to the body (a point, ``a`` included, within
        :attr:`near_margin`), the interval on either side of it is also checked at
        :attr:`NEAR_SUBDIVISIONS` times the resolution: at 0.05 rad alone, paths that slid
        along the body from one repaired frame to the next touched it between two checked
        points (3 of 2,337 clips)."""
        col, near_margin = self.collision, self.near_margin
        margin = self.margin if margin is None else margin
        n = max(1, int(np.ceil(np.abs(b - a).max() / self.resolution)))
        sub = self.NEAR_SUBDIVISIONS
        # whether each point (a, then i / n for i = 1 .. n) is within near_margin: one batch of points for the
        # certificate (SelfCollision.collisions); counted below as the points the line search reaches
        s_pts = np.arange(n + 1) / n
        known = np.zeros(n + 1, dtype=bool)
        flags = np.zeros(n + 1, dtype=bool)
        if a_near is not None:
            known[0], flags[0] = True, a_near
        if b_near is not None:
            known[n], flags[n] = True, b_near
        todo = np.flatnonzero(~known)
        if len(todo):
            flags[todo] = col.collisions(self.to_q(a + s_pts[todo, None] * (b - a)), near_margin)
        if a_near is None:
            self.points_checked += 1  # a repaired frame often is near
        prev_near = any_near = bool(flags[0])
        for i in range(1, n + 1):
            near = bool(flags[i])
            if not known[i]:
                self.points_checked += 1
            any_near |= near
            if near or prev_near:
                # the interval's end point itself only where it is near: a point not within
                # near_margin is not within the smaller collision margin either
                s = (i - 1 + np.arange(1, sub + 1 if near else sub) / sub) / n
                hits = np.flatnonzero(col.collisions(self.to_q(a + s[:, None] * (b - a)), margin, first=True))
                self.points_checked += (int(hits[0]) + 1) if len(hits) else len(s)
                if len(hits):
                    return float(s[hits[0]]), True, False
            prev_near = near
        return None, any_near, near

    def clear_legs(self, frames: np.ndarray) -> np.ndarray:
        """(T,) bool: for k >= 1, whether the certificate alone shows every point that :meth:`scan` checks on
        the straight path ``frames[k-1]`` -> ``frames[k]`` (``frames[k]`` included) to be farther than
        :attr:`near_margin` from a collision, so that the scan would find no hit and nothing near; for k = 0,
        ``frames[0]`` itself. One batch for the whole clip (:meth:`SelfCollision.certified_clear`)."""
        frames = np.asarray(frames, dtype=float)
        T = len(frames)
        if T == 0:
            return np.zeros(0, dtype=bool)
        d = np.diff(frames, axis=0)
        n = np.maximum(1, np.ceil(np.abs(d).max(axis=1, initial=0.0) / self.resolution)).astype(int)
        leg = np.repeat(np.arange(T - 1), n)
        i = np.arange(len(leg)) - np.repeat(np.cumsum(n) - n, n) + 1
        pts = np.concatenate([frames[:1], frames[leg] + (i / n[leg])[:, None] * d[leg]])
        clear = self.collision.certified_clear(self.to_q(pts), self.near_margin)
        if T == 1:
            return clear
        return np.concatenate([clear[:1], np.logical_and.reduceat(clear[1:], np.cumsum(n) - n)])

    def curve_hits(self, q: np.ndarray, v: np.ndarray, h: np.ndarray, deviation: float,
                   near: np.ndarray | None = None, stops: np.ndarray | None = None) -> np.ndarray:
        """(N-1,) bool: segments whose Hermite curve leaves the straight path between its
        knots by more than ``deviation`` rad (measured at :attr:`CURVE_S`), or by a tenth of
        that where the straight path came near the body (``near`` (N-1,) bool), and collides
        at one of the points checked along it, at most :attr:`resolution` rad apart
        (:func:`curve_steps`, at least 3 points between the knots; 3 at s = 1/4, 1/2, 3/4 alone were
        too few once the tempo smoothing made the curves rounder: a contact between s = 0.3 and
        0.45 went unseen; and a curve 0.006 rad off a path that slid along the body touched it). A segment between two ``stops`` is
        the straight path (checked with the frames) and is not checked."""
        if len(q) < 2:
            return np.zeros(max(len(q) - 1, 0), dtype=bool)
        s = self.CURVE_S[:, None, None]
        curve = hermite_positions(q, v, h, self.CURVE_S)  # (3, N-1, J)
        dev = np.abs(curve - (q[None, :-1] + s * np.diff(q, axis=0)[None])).max(axis=(0, 2))
        hits = np.zeros(len(h), dtype=bool)
        steps = curve_steps(q, v, h, self.resolution)
        limit = np.full(len(h), deviation)
        if near is not None:
            limit[near] *= 0.1
        check = dev > limit
        if stops is not None:
            check &= ~(stops[:-1] & stops[1:])
        todo = np.flatnonzero(check)
        if len(todo) == 0:
            return hits
        pts = []
        for k in todo:
            seg, m = slice(k, k + 2), max(4, int(steps[k]))
            pts.append(hermite_positions(q[seg], v[seg], h[k:k + 1], np.arange(1, m) / m)[:, 0])  # between the knots
        # the certificate for all segments' points in one batch; coal for the points it leaves
        clear = np.split(self.collision.certified_clear(self.to_q(np.concatenate(pts)), self.margin),
                         np.cumsum([len(p) for p in pts])[:-1])
        for k, p, c in zip(todo, pts, clear):
            hits[k] = any(self.collides(x) for x in p[~c])
        return hits
