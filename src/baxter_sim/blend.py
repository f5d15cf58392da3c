"""The start blend: from the robot's configuration to a clip's first frame, collision-free (no ROS, no torch).

:class:`BlendPlanner` finds a chain of straight joint-space legs whose checked points are all
collision-free (:class:`~baxter_sim.pathcheck.PathChecker`) and times each leg as a rest-to-rest
cubic (:func:`~baxter_sim.timescale.rest_to_rest`); :class:`BlendRoute` says which route it took.
Units: rad, s.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from .ik import BoneIK
from .pathcheck import PathChecker
from .timescale import rest_to_rest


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


class BlendPlanner:
    """Start blends of the retargeter (``config``: the :class:`~baxter_sim.retarget.RetargetConfig`;
    ``paths`` None: no collision check, the direct path). :meth:`set_limits` sets the velocity and
    acceleration limits (rad/s, rad/s^2, (14,)) the legs are timed with."""

    def __init__(self, ik: BoneIK, paths: PathChecker | None, config, rest_posture: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, elbows: list[int]):
        self.ik, self.paths, self.config = ik, paths, config
        self.rest_posture, self.lower, self.upper, self._elbows = rest_posture, lower, upper, elbows
        self.n_joints = len(rest_posture)

    def set_limits(self, max_velocity: np.ndarray, max_acceleration: np.ndarray) -> None:
        self.max_velocity, self.max_acceleration = max_velocity, max_acceleration

    def plan(self, start: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, BlendRoute]:
        """Rest-to-rest move(s) from ``start`` to the first frame, along straight legs that are
        all collision-free (checked as :meth:`~baxter_sim.pathcheck.PathChecker.first_hit` checks them), through the first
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
        if self.paths is not None:
            legs = _Legs(self.paths, cfg.blend_search_points)
            pre = []
            if self.paths.collides(start):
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
        """(route, points from ``start`` to ``first``) of :meth:`plan`'s steps 1 to 3, or None."""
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
            if self.paths.collides(X[k]):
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
        n = self.n_joints // 2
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
            if self.paths.collides(x):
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
        col, full_q, res = self.paths.collision, self.ik.full_q, self.config.path_resolution
        rng = np.random.default_rng(self.config.blend_seed)
        right, left = self._arm_postures(start, first)
        n = self.n_joints // 2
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
    """Straight-leg checks (:meth:`~baxter_sim.pathcheck.PathChecker.first_hit`) for one blend: each
    leg checked once, and a budget of path points shared by the searches."""

    def __init__(self, paths: PathChecker, budget_points: int):
        self.paths, self.left = paths, int(budget_points)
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
            before = self.paths.points_checked
            self._known[key] = self._known[key[::-1]] = self.paths.first_hit(a, b) is None
            self.left -= self.paths.points_checked - before
        return self._known[key]

    def route_free(self, pts) -> bool:
        """Whether every leg of ``pts`` is free (the first three routes: not charged to the budget)."""
        for a, b in zip(pts[:-1], pts[1:]):
            key = (a.tobytes(), b.tobytes())
            if key not in self._known:
                self._known[key] = self._known[key[::-1]] = self.paths.first_hit(a, b) is None
            if not self._known[key]:
                return False
        return True
