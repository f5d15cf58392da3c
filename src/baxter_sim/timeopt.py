"""Near time-optimal timing of a joint-space path, one trajectory point per pose frame.

The executed curve is the cubic Hermite curve through the knots (:mod:`baxter_sim.timescale`:
what a ``JointTrajectory`` with positions and velocities means, and what the simulator
interpolates). Here the knot velocities are not the PCHIP slopes of the timing but
``v_k = sigma_k m_k``: the tangent ``m_k`` (rad per nominal second) of the C2 cubic spline
through the knots at the nominal frame spacing, times a path speed ``sigma_k`` >= 0 (1: the
person's own speed). With the knot velocities fixed, each segment's limits depend on its own
duration only, so:

* :func:`_segment_hmin` gives the shortest duration of one segment for given end speeds, from the
  exact conditions: the acceleration is linear along a segment, so ``|a| <= amax`` at both ends
  is ``|6 dq u^2 - b u| <= amax`` with ``u = 1/h`` (closed-form roots; the feasible ``u`` are up to
  two intervals per joint), and the velocity's bound is where a ratio of quadratics in the
  fraction s of the segment is least (:func:`_velocity_bound`, closed form);
* :func:`_speeds` chooses the path speeds by dynamic programming over ``levels`` speeds per knot
  (then once more on a finer range around the choice), minimising the total duration: TOPP's
  problem, posed on the Hermite segments that are executed rather than on a grid.

Afterwards the exact segment peaks (:func:`~baxter_sim.timescale.segment_peaks`) are checked;
a segment over a limit (rounding) is lengthened alone until it holds, and a last uniform factor
(homogeneous: ``h f``, ``v / f``, the same curve in space) is a safety net, so the limits hold
exactly on the executed curve. Tangents whose curve would leave the position limits (the
spline overshoots a knot at a limit) are set to 0 for that joint and the speeds chosen again:
a segment with zero end velocities stays between its knots.

Not toppra (the reference in bench/measure_retarget_dataset.py): its path is the spline itself
with the limits held at grid points only (its own output exceeds them by about 10% between
them), and it takes 8-12 ms a clip. Speeds are capped by ``max_speedup`` (1: never faster
than the person, segments at least the frame time).
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.linalg import solve_banded

from .timescale import TIME_SCALINGS as _HEURISTIC, hermite, scale_segments, segment_peaks

#: the values of ``RetargetConfig.time_scaling``: "optimal" (:func:`optimal_segments`) or a method of
#: :func:`~baxter_sim.timescale.scale_segments`
TIME_SCALINGS = ("optimal", *_HEURISTIC)


def spline_tangents(q: np.ndarray, dt: float) -> np.ndarray:
    """(N, J) rad/s: knot velocities of the C2 cubic spline through ``q`` (N, J) rad at spacing ``dt`` s,
    at rest at both ends."""
    n = len(q)
    m = np.zeros_like(q)
    if n < 3:
        return m
    ab = np.zeros((3, n - 2))
    ab[0, 1:] = 1.0
    ab[1] = 4.0
    ab[2, :-1] = 1.0
    m[1:-1] = solve_banded((1, 1), ab, 3.0 * (q[2:] - q[:-2]) / dt)
    return m


@numba.njit(cache=True, nogil=True)
def _accel_roots(p, b, a, gaps, ng):
    """The largest u >= 0 with |p u^2 - b u| <= a on [0, u] and beyond its gaps: returns that
    bound; a gap (u1, u2) where p u^2 - b u < -a is appended to ``gaps``."""
    if p < 0.0:
        p, b = -p, -b
    if p > 1e-12:
        top = (b + np.sqrt(b * b + 4.0 * p * a)) / (2.0 * p)
        disc = b * b - 4.0 * p * a
        if b > 0.0 and disc > 0.0:
            r = np.sqrt(disc)
            gaps[ng, 0] = (b - r) / (2.0 * p)
            gaps[ng, 1] = (b + r) / (2.0 * p)
            ng += 1
        return top, ng
    if abs(b) > 1e-300:
        return a / abs(b), ng
    return np.inf, ng


@numba.njit(cache=True, nogil=True)
def _velocity_bound(d, w0, w1, vmax):
    """The largest u = 1/h with |velocity| <= vmax all along the segment over ``d`` rad with end velocities
    ``w0``, ``w1`` (|w| < vmax, so that g below grows without bound at both ends). The velocity at s is
    6 s (1 - s) d u + c(s), c quadratic, so the bound is the least over s of
    g(s) = (vmax - sign(d) c(s)) / (6 s (1 - s) |d|): where g' = 0, a quadratic in s."""
    if abs(d) < 1e-15:
        return np.inf
    sg = 1.0 if d > 0 else -1.0
    al, be, ga = -3.0 * sg * (w0 + w1), sg * (4.0 * w0 + 2.0 * w1), vmax - sg * w0
    a2, a1, a0 = al + be, 2.0 * ga, -ga  # (al + be) s^2 + 2 ga s - ga = 0
    best = np.inf
    if abs(a2) < 1e-15:
        roots = (-a0 / a1 if abs(a1) > 1e-300 else 0.5, -1.0)
    else:
        disc = a1 * a1 - 4.0 * a2 * a0
        r = np.sqrt(disc) if disc > 0.0 else 0.0
        roots = ((-a1 + r) / (2.0 * a2), (-a1 - r) / (2.0 * a2))
    for s in roots:
        if 0.0 < s < 1.0:
            best = min(best, (al * s * s + be * s + ga) / (6.0 * s * (1.0 - s) * abs(d)))
    return best


@numba.njit(cache=True, nogil=True)
def _segment_hmin(dq, w0, w1, vmax, amax, hfloor, gaps, hstop=np.inf):
    """Shortest duration (s), at least ``hfloor``, of the Hermite segment over ``dq`` (J,) rad with end
    velocities ``w0``, ``w1`` (J,) rad/s (below ``vmax``) within ``vmax`` and ``amax`` (exact). With the end
    velocities fixed a longer segment is not always within them (the acceleration's gaps). Returns inf as
    soon as it is known to be longer than ``hstop``."""
    u = 1.0 / hfloor
    ng = 0
    for j in range(dq.shape[0]):
        d = dq[j]
        u = min(u, _velocity_bound(d, w0[j], w1[j], vmax[j]))
        t, ng = _accel_roots(6 * d, 4 * w0[j] + 2 * w1[j], amax[j], gaps, ng)
        u = min(u, t)
        t, ng = _accel_roots(6 * d, 2 * w0[j] + 4 * w1[j], amax[j], gaps, ng)
        u = min(u, t)
        if u * hstop < 1.0:
            return np.inf
    moved = True
    while moved and u > 0.0:  # step below every gap that holds u (each step lowers u to a gap's start)
        moved = False
        for g in range(ng):
            if gaps[g, 0] < u < gaps[g, 1]:
                u = gaps[g, 0]
                moved = True
    return 1.0 / u if u > 0.0 else np.inf


@numba.njit(cache=True, nogil=True)
def _speeds(q, m, lo, hi, hfloor, levels, vmax, amax):
    """Path speeds (N,) from ``lo`` to ``hi`` at each knot and segment durations (N-1,) minimising the
    total duration (dynamic programming over ``levels`` speeds a knot)."""
    n, J = q.shape
    gaps = np.empty((4 * J, 2))
    cnt = np.empty(n, np.int64)
    lev = np.empty((n, levels))
    for k in range(n):
        cnt[k] = 1 if hi[k] - lo[k] < 1e-12 else levels
        for g in range(cnt[k]):
            lev[k, g] = lo[k] + (hi[k] - lo[k]) * g / max(cnt[k] - 1, 1)
    W = np.empty((n, levels, J))  # the knot velocities of every level
    for k in range(n):
        for g in range(cnt[k]):
            for j in range(J):
                W[k, g, j] = lev[k, g] * m[k, j]
    cost = np.zeros(levels)
    nxt = np.empty(levels)
    arg = np.zeros((n - 1, levels), np.int64)
    for k in range(n - 1):
        dq = q[k + 1] - q[k]
        for b in range(cnt[k + 1]):
            nxt[b] = np.inf
            for a in range(cnt[k] - 1, -1, -1):  # the fast speeds first: they set the bound that prunes
                h = _segment_hmin(dq, W[k, a], W[k + 1, b], vmax, amax, hfloor, gaps, nxt[b] - cost[a])
                if cost[a] + h < nxt[b]:
                    nxt[b] = cost[a] + h
                    arg[k, b] = a
        for b in range(cnt[k + 1]):
            cost[b] = nxt[b]
    best = 0
    for b in range(cnt[n - 1]):
        if cost[b] < cost[best]:
            best = b
    idx = np.empty(n, np.int64)
    idx[n - 1] = best
    for k in range(n - 2, -1, -1):
        idx[k] = arg[k, idx[k + 1]]
    sig = np.empty(n)
    for k in range(n):
        sig[k] = lev[k, idx[k]]
    h = np.empty(n - 1)
    for k in range(n - 1):
        h[k] = _segment_hmin(q[k + 1] - q[k], sig[k] * m[k], sig[k + 1] * m[k + 1], vmax, amax, hfloor, gaps)
    return sig, h


def _within(q0, q1, w0, w1, h, vmax, amax) -> bool:
    vp, ap = segment_peaks(np.vstack([q0, q1]), np.vstack([w0, w1]), np.array([h]))
    return bool(np.all(vp <= vmax) and np.all(ap <= amax))


def _lengthen(q, v, h, vmax, amax) -> np.ndarray:
    """``h`` with each segment over a limit (exact peaks) lengthened alone until it holds (the knot
    velocities stay: a segment's peaks depend on its own duration only)."""
    vp, ap = segment_peaks(q, v, h)
    h = h.copy()
    for k in np.flatnonzero(np.any((vp > vmax) | (ap > amax), axis=1)):
        args = (q[k], q[k + 1], v[k], v[k + 1])
        lo, hi = h[k], h[k] * 1.001
        for _ in range(60):  # fine steps first: the durations within the limits can be short intervals
            if _within(*args, hi, vmax, amax):
                break
            lo, hi = hi, h[k] + (hi - h[k]) * 1.5
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if _within(*args, mid, vmax, amax) else (mid, hi)
        h[k] = hi
    return h


_hermite = numba.njit(cache=True, nogil=True, inline="always")(hermite)  #: the one curve, compiled for scalars


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _overshoot_kernel(q, v, h, lower, upper, out):
    """:func:`_overshoot` into ``out`` (N-1, J), element by element in the same arithmetic as the array form it
    replaces (which took ~0.4 ms a call in NumPy's small-array overhead)."""
    for k in range(len(h)):
        hh = h[k]
        for j in range(q.shape[1]):
            q0, q1, v0, v1 = q[k, j], q[k + 1, j], v[k, j], v[k + 1, j]
            d = q1 - q0
            # velocity * h = A s^2 + B s + C
            A = -6 * d + 3 * hh * (v0 + v1)
            B = 6 * d - hh * (4 * v0 + 2 * v1)
            C = hh * v0
            disc = np.sqrt(max(B * B - 4 * A * C, 0.0))
            bad = False
            for r in range(3):
                if r == 0:
                    s = (-B + disc) / (2 * A)
                elif r == 1:
                    s = (-B - disc) / (2 * A)
                else:
                    s = -C / B if abs(B) > 0 else -1.0
                if not (np.isfinite(s) and s > 0 and s < 1):
                    s = 0.0
                p = _hermite(q0, q1, v0, v1, hh, s)
                bad |= (p < lower[j] - 1e-9) or (p > upper[j] + 1e-9)
            out[k, j] = bad


def _overshoot(q, v, h, lower, upper) -> np.ndarray:
    """(N-1, J) bool: segments whose Hermite curve leaves [lower, upper] (exact: the position's
    extrema are where the velocity, a quadratic in s, is zero)."""
    out = np.zeros((len(h), q.shape[1]), dtype=bool)
    _overshoot_kernel(np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v, dtype=float),
                      np.ascontiguousarray(h, dtype=float), np.ascontiguousarray(np.broadcast_to(lower, q.shape[1:]), dtype=float),
                      np.ascontiguousarray(np.broadcast_to(upper, q.shape[1:]), dtype=float), out)
    return out


def optimal_segments(q: np.ndarray, dt: float, vmax: np.ndarray, amax: np.ndarray,
                     stops: np.ndarray | None = None, bounds: tuple[np.ndarray, np.ndarray] | None = None,
                     max_speedup: float = 1.0, levels: int = 6, refine: int = 1) -> tuple[np.ndarray, np.ndarray, dict]:
    """Segment durations (N-1,) s and knot velocities (N, J) rad/s, near time-optimal, within the limits.

    ``q`` (N, J) rad at the nominal spacing ``dt`` s; ``vmax``, ``amax`` (J,) rad/s, rad/s^2;
    ``stops`` (N,) bool: knots at rest; ``bounds`` (lower, upper) (J,) rad: position limits the
    curve must keep between knots (the knots are within them); ``max_speedup``: no segment shorter
    than ``dt / max_speedup`` and no knot faster than that times the person's speed.
    Same return as :func:`~baxter_sim.timescale.scale_segments`.
    """
    if not max_speedup > 0:
        raise ValueError(f"max_speedup must be > 0, got {max_speedup}")
    q = np.ascontiguousarray(q, dtype=float)
    n = len(q)
    if n < 2:
        return np.full(max(n - 1, 0), float(dt)), np.zeros_like(q), {"passes": 0, "uniform_factor": 1.0}
    vmax = np.ascontiguousarray(np.broadcast_to(vmax, q.shape[1:]), dtype=float)
    amax = np.ascontiguousarray(np.broadcast_to(amax, q.shape[1:]), dtype=float)
    m = spline_tangents(q, dt)
    if bounds is not None:  # the spline at the person's speed overshoots a limit: no tangent there
        bad = _overshoot(q, m, np.full(n - 1, dt), *bounds)
        m[:-1][bad] = 0.0
        m[1:][bad] = 0.0
    passes = 0
    for passes in range(1, n * q.shape[1] + 2):  # each pass zeroes a tangent, and zero tangents cannot overshoot
        top = np.full(n, float(max_speedup))
        with np.errstate(divide="ignore"):  # knots strictly below the limit (see _velocity_bound)
            top = np.minimum(top, np.min(vmax * (1.0 - 1e-8) / np.abs(m), axis=1))
        top[[0, -1]] = 0.0
        if stops is not None:
            top[stops] = 0.0
        vb, ab = vmax * (1.0 - 1e-9), amax * (1.0 - 1e-9)  # the exact bounds, held after rounding
        lo, hi = np.zeros(n), top
        for _ in range(1 + refine):  # then finer choices around the last
            sig, h = _speeds(q, m, lo, hi, dt / max_speedup, levels, vb, ab)
            step = (hi - lo) / (levels - 1)
            lo, hi = np.maximum(0.0, sig - step), np.minimum(top, sig + step)
        v = sig[:, None] * m
        h = _lengthen(q, v, h, vmax, amax)
        if bounds is None:
            break
        bad = _overshoot(q, v, h, *bounds)
        if not bad.any():
            break
        m[:-1][bad] = 0.0
        m[1:][bad] = 0.0
    vp, ap = segment_peaks(q, v, h)
    f = float(max(1.0, np.max(vp / vmax), np.sqrt(np.max(ap / amax))))
    if f > 1.0:
        f *= 1.0 + 1e-9
        h, v = h * f, v / f
    return h, v, {"passes": passes, "uniform_factor": f}


def time_scale(q: np.ndarray, dt: float, vmax: np.ndarray, amax: np.ndarray, method: str = "optimal",
               stops: np.ndarray | None = None, bounds: tuple[np.ndarray, np.ndarray] | None = None):
    """(durations, knot velocities, info) of the path ``q`` by ``method`` (one of :data:`TIME_SCALINGS`);
    ``bounds`` (the position limits) matter to "optimal" only (the others stay between the knots)."""
    if method == "optimal":
        return optimal_segments(q, dt, vmax, amax, stops=stops, bounds=bounds)
    return scale_segments(q, dt, vmax, amax, stops=stops, method=method)


__all__ = ["TIME_SCALINGS", "optimal_segments", "spline_tangents", "time_scale"]
