"""The start blend: from the robot's configuration to a clip's first frame, collision-free (no ROS, no torch).

:class:`BlendPlanner` is one planner, RRT-connect in joint space (Kuffner and LaValle, 2000): two trees,
rooted at the start and at the first frame, grown toward samples by straight legs of at most
:attr:`BlendPlanner.STEP` rad whose points are all collision-free (:class:`~baxter_sim.pathcheck.PathChecker`,
as the frames' paths are checked) until they meet, then shortcut. Its first samples are the routes that
usually work: the first frame itself (the straight path), then, quickest first, the rest posture, the start
with the elbows bent, and postures in which each arm is at its start, first-frame, rest, elbow-bent or
opened-sideways posture (one arm moves while the other holds). Then seeded random samples about those and,
one in four, anywhere within the joint limits, which makes it find a route whenever one exists, given
enough samples. The budget counts collision checks, not seconds, so that the route is the same on any
machine. Each leg is timed as a rest-to-rest cubic (:func:`~baxter_sim.timescale.rest_to_rest`), which
stays on the checked straight leg. Units: rad, s.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from .pathcheck import PathChecker
from .timescale import rest_to_rest

#: rad (largest joint): a start this close to the first frame is the first frame: no blend. Far below the
#: bridge's goal tolerance (0.02 rad) and what a first point may lie from the robot (safety.JUMP_TOLERANCE)
AT_FIRST_FRAME = 1e-4


class BlendRoute(Enum):
    """How a trajectory gets from its start configuration to the first pose frame."""

    NONE = "none"  #: no start given: the trajectory begins at the first frame
    AT_FIRST_FRAME = "at the first frame"  #: the start is the first frame (:data:`AT_FIRST_FRAME`): no blend
    DIRECT = "direct"  #: the straight joint-space path
    PLANNED = "via planned waypoints"  #: the straight path collides: through via-points of :class:`BlendPlanner`
    #: no free route within the budget (a start in contact has none): the straight path anyway, which the
    #: bridge's check rejects where it collides
    IN_COLLISION = "direct, in collision"


class BlendPlanner:
    """Start blends of the retargeter.

    ``budget``: collision checks one blend may make; ``rest_posture`` (14,) rad, collision-free;
    ``lower``, ``upper`` (14,) rad: the joint limits; ``elbows``: the indices of the e1 joints.
    :meth:`set_limits` sets the velocity and acceleration limits (rad/s, rad/s^2, (14,)) of the legs.
    """

    STEP = 0.4  #: rad (largest joint): the longest leg a tree grows by at once
    SPREAD = 0.6  #: rad: the spread of the random samples about the seed postures
    OPEN_S0 = 0.8  #: rad: an opened-sideways arm posture turns s0 this far outward from the rest posture
    UNIFORM_EVERY = 4  #: one in this many random postures is uniform within the joint limits
    SEED = 0  #: of the random postures

    def __init__(self, paths: PathChecker, budget: int, rest_posture: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray, elbows: list[int]):
        self.paths, self.budget = paths, int(budget)
        self.rest_posture, self.lower, self.upper, self._elbows = rest_posture, lower, upper, elbows
        self.n_joints = len(rest_posture)

    def set_limits(self, max_velocity: np.ndarray, max_acceleration: np.ndarray) -> None:
        self.max_velocity, self.max_acceleration = max_velocity, max_acceleration

    def plan(self, start: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, BlendRoute]:
        """(times (M,) s from 0, positions (M, 14), velocities (M, 14), route) of the blend from ``start``
        (within the joint limits, at rest) to ``first``, at rest at every via-point; one point (``start``)
        where the start is the first frame."""
        if np.abs(first - start).max() <= AT_FIRST_FRAME:
            return np.zeros(1), start[None].copy(), np.zeros((1, len(start))), BlendRoute.AT_FIRST_FRAME
        points = self.route(start, first)
        if points is None:
            points, route = [start, first], BlendRoute.IN_COLLISION
        else:
            route = BlendRoute.DIRECT if len(points) == 2 else BlendRoute.PLANNED
        T, Q, V = [np.zeros(1)], [points[0][None]], [np.zeros((1, len(start)))]
        for a, b in zip(points[:-1], points[1:]):
            t, q, v = rest_to_rest(a, b, self.max_velocity, self.max_acceleration, sample_dt=0.1)
            T.append(T[-1][-1] + t[1:])
            Q.append(q[1:])
            V.append(v[1:])
        return np.concatenate(T), np.concatenate(Q), np.concatenate(V), route

    def route(self, start: np.ndarray, first: np.ndarray) -> list[np.ndarray] | None:
        """The via-points [start, ..., first] of a chain of collision-free straight legs, or None when the
        budget runs out first. A start within the collision margin (not in contact) may leave it: the legs
        out of it are checked for contact only (margin 0) and must end outside the margin."""
        legs = _Legs(self.paths, self.budget, start)
        trees = [_Tree(start), _Tree(first)]
        for x in self._samples(start, first):
            if legs.spent:
                return None
            if x is not first:  # a sample within the margin is no via-point (the trees grow toward free ones)
                legs.charge(1)
                if self.paths.collides(x):
                    continue
            a, b = trees
            ka = a.connect(x, legs, np.inf if x is first else self.STEP)  # the straight path: one leg
            if ka is None:  # blocked at once: the other tree's turn
                trees.reverse()
                continue
            kb = b.connect(a.points[ka], legs, self.STEP)
            if kb is not None and b.points[kb] is a.points[ka]:
                path = a.chain(ka)[::-1] + b.chain(kb)[1:]
                if path[0] is not start:
                    path = path[::-1]
                return self._shortcut(_collinear_merged(path), legs)
            trees.reverse()
        return None

    def _samples(self, start: np.ndarray, first: np.ndarray):
        """The samples, fixed ones first: the first frame (the straight path); then the rest posture, the
        start with the elbows at the rest posture's, and the postures made of one :meth:`_arm_postures`
        candidate per arm, quickest first (rest-to-rest time from the start plus to the first frame); then
        seeded random ones (:meth:`_random`)."""
        yield first
        arms = self._arm_postures(start, first)
        bent = start.copy()
        bent[self._elbows] = self.rest_posture[self._elbows]
        fixed = np.array([self.rest_posture, bent] + [np.concatenate([r, lf]) for r in arms[0] for lf in arms[1]])
        for k in np.argsort(self._leg_time(start, fixed) + self._leg_time(fixed, first), kind="stable"):
            if not any(np.array_equal(fixed[k], y) for y in (start, first)):
                yield fixed[k]
        rng = np.random.default_rng(self.SEED)
        while True:
            yield self._random(rng, arms)

    def _random(self, rng, arms: list[list[np.ndarray]]) -> np.ndarray:
        """A seeded random sample: each arm on the segment between two of its :meth:`_arm_postures`,
        spread by :attr:`SPREAD`; or, one in :attr:`UNIFORM_EVERY`, anywhere within the joint limits."""
        if rng.integers(self.UNIFORM_EVERY) == 0:
            return rng.uniform(self.lower, self.upper)
        x = np.concatenate([_between(c, rng) for c in arms])
        return np.clip(x + rng.normal(scale=self.SPREAD, size=len(x)), self.lower, self.upper)

    def _arm_postures(self, start: np.ndarray, first: np.ndarray) -> list[list[np.ndarray]]:
        """Candidate postures (7,) rad of each arm [right, left]: the arm's start, first-frame and rest
        postures; start and first frame with the elbow (e1) at the rest posture's; and start, first frame
        and rest opened sideways (s0 turned :attr:`OPEN_S0` outward, e0 and e1 at the rest posture's:
        the hand away from the body and the other arm)."""
        rest, n = self.rest_posture, self.n_joints // 2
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
                o[0] = r[0] + outward * self.OPEN_S0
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

    def _shortcut(self, path: list[np.ndarray], legs: "_Legs") -> list[np.ndarray]:
        """``path`` with via-points dropped where a later point is reachable by a free leg
        (greedy, farthest first, within the remaining budget)."""
        out, i = [path[0]], 0
        while i < len(path) - 1:
            for j in range(len(path) - 1, i, -1):
                if j == i + 1 or legs.first_hit(path[i], path[j]) is None:
                    break
            out.append(path[j])
            i = j
        return out


def _between(cands: list[np.ndarray], rng) -> np.ndarray:
    """A random point on the segment between two random ``cands``."""
    c, d = cands[rng.integers(len(cands))], cands[rng.integers(len(cands))]
    return c + rng.random() * (d - c)


def _collinear_merged(path: list[np.ndarray]) -> list[np.ndarray]:
    """``path`` without the via-points that lie on the straight leg between their neighbours (a tree grows
    toward a sample in several legs): the merged leg is the union of free legs, free as they are."""
    out = [path[0]]
    for k in range(1, len(path) - 1):
        a, x, b = out[-1], path[k], path[k + 1]
        if np.array_equal(x, a) or np.array_equal(x, b):
            continue
        d = b - a
        s = float(np.dot(x - a, d) / np.dot(d, d)) if np.dot(d, d) > 0 else -1.0
        if not (0.0 < s < 1.0 and np.abs(a + s * d - x).max() <= 1e-9):
            out.append(x)
    out.append(path[-1])
    return out


class _Tree:
    """One RRT tree: points and parent indices (-1 at the root)."""

    def __init__(self, root: np.ndarray):
        self.points, self.parents = [root], [-1]

    def connect(self, x: np.ndarray, legs: "_Legs", step: float) -> int | None:
        """Grow from the nearest point (largest joint) toward ``x`` by legs of at most ``step`` rad until
        it reaches ``x`` (then the last point added *is* ``x``) or a leg collides: the index of the last
        point added, None when none was (or the budget is spent)."""
        i = int(np.abs(np.array(self.points) - x).max(axis=1).argmin())
        if np.abs(self.points[i] - x).max() == 0.0:
            self.points.append(x)  # the same point: it joins the tree as x itself, reached
            self.parents.append(i)
            return len(self.points) - 1
        last = None
        while True:
            d = x - self.points[i]
            dist = np.abs(d).max()
            y = x if dist <= step else self.points[i] + d * (step / dist)
            if legs.first_hit(self.points[i], y) is not None:
                return last
            self.points.append(y)
            self.parents.append(i)
            i = last = len(self.points) - 1
            if y is x:
                return last

    def chain(self, k: int) -> list[np.ndarray]:
        """The points from node ``k`` back to the root."""
        out = []
        while k >= 0:
            out.append(self.points[k])
            k = self.parents[k]
        return out


class _Legs:
    """Straight-leg checks (:meth:`~baxter_sim.pathcheck.PathChecker.first_hit`) for one blend: each leg
    checked once, within a budget of collision checks. Where ``start`` is within the collision margin, a
    leg from it is checked for contact only (margin 0) and must end outside the margin. Legs run from the
    start side (a reached posture) to the posture to reach."""

    def __init__(self, paths: PathChecker, budget: int, start: np.ndarray):
        self.paths, self.left = paths, int(budget)
        self._known: dict[tuple[bytes, bytes], bool] = {}
        self._start = start.tobytes() if paths.collides(start) else None
        self.charge(1)

    @property
    def spent(self) -> bool:
        return self.left <= 0

    def charge(self, checks: int) -> None:
        self.left -= checks

    def first_hit(self, a: np.ndarray, b: np.ndarray) -> float | None:
        """:meth:`~baxter_sim.pathcheck.PathChecker.first_hit` of the straight leg a -> b (1.0 too when the
        budget is spent, or for a leg out of a start within the margin that ends within it)."""
        key = (a.tobytes(), b.tobytes())
        if key not in self._known:
            if self.spent:
                return 1.0
            before = self.paths.points_checked
            if key[0] == self._start:
                self.charge(1)
                hit = 1.0 if self.paths.collides(b) else self.paths.first_hit(a, b, margin=0.0)
            else:
                hit = self.paths.first_hit(a, b)
            self._known[key] = hit
            self.charge(self.paths.points_checked - before)
        return self._known[key]
