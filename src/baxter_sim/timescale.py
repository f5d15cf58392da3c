"""Time scaling of a joint-space path so that velocity and acceleration limits hold.

The trajectory between knots is the piecewise cubic Hermite curve through the knot
positions (rad) and velocities (rad/s): that is what a ``JointTrajectory`` with positions
and velocities means, and what the simulator interpolates. Here the knot velocities are the
monotone PCHIP slopes (Fritsch-Carlson, harmonic mean; zero at local extrema and at both
ends), so between two knots a joint never leaves the interval spanned by them: position
limits that hold at the knots hold everywhere.

For a Hermite segment the peaks are exact and cheap (:func:`segment_peaks`): the
acceleration is linear in time (extremes at the ends), the velocity quadratic (extremes
at the ends or at the vertex). Scaling all segment durations by ``f`` divides PCHIP
velocities by ``f`` and accelerations by ``f**2`` (the slopes are homogeneous), which
gives the guarantee at the end of :func:`scale_segments`.

These heuristics only ever slow down: no segment is shorter than the nominal frame
time, and the knot velocities are PCHIP's. The retargeter's default is the near
time-optimal timing of :mod:`baxter_sim.timeopt` (knot velocities along the spline
through the knots, path speeds chosen by dynamic programming), which uses
:func:`segment_peaks` and :func:`hermite` from here. Slow-down p50 of the three below and
of TOPP-RA on the same paths: ``bench/measure_retarget_dataset.py --compare-time-scaling``.

* ``"uniform"``: every segment stretched by one factor, the rhythm kept exactly; the
  slowest moment of the clip sets the tempo of all of it.
* ``"segments"`` (the retargeter before issue 11): passes that stretch each segment
  breaking a limit by its own ratio; a stretched segment is never shortened again,
  although stretching its neighbours lowers its knot velocities.
* ``"rebalanced"``: passes that move every segment's duration toward the one at which
  it just meets its limits (damped: by the square root of its ratio), stretching or
  shrinking, never below the nominal frame time; the best pass is kept. Where the clip
  is slow it stays at 10 frames/s, and the fast moments are slowed only as much as they
  need.

Each ends with one uniform factor over the whole path, which makes the limits hold
exactly (PCHIP slopes are homogeneous in the durations).
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-300
#: the methods of :func:`scale_segments`
TIME_SCALINGS = ("rebalanced", "segments", "uniform")
#: rad/s^2: the joint acceleration limit of the retargeter's time scaling by default, and the bound of the
#: simulator's hand-over from a running trajectory to a new one (Rethink publishes none for Baxter; the
#: retargeter's documentation says why 4)
DEFAULT_ACCELERATION = 4.0


def pchip_velocities(q: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Knot velocities (N, J) rad/s of the monotone cubic through ``q`` (N, J) rad.

    ``h`` (N-1,) are the segment durations in seconds. End velocities are zero (the
    trajectory starts and ends at rest).
    """
    n = len(q)
    v = np.zeros_like(q)
    if n < 3:
        return v
    delta = np.diff(q, axis=0) / h[:, None]  # (N-1, J)
    d0, d1 = delta[:-1], delta[1:]
    h0, h1 = h[:-1, None], h[1:, None]
    w1 = 2.0 * h1 + h0
    w2 = h1 + 2.0 * h0
    same = (d0 * d1) > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        hm = (w1 + w2) / (w1 / np.where(same, d0, 1.0) + w2 / np.where(same, d1, 1.0))
    v[1:-1] = np.where(same, hm, 0.0)
    return v


def segment_peaks(q: np.ndarray, v: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact peak |velocity| (rad/s) and |acceleration| (rad/s^2) on each Hermite segment.

    ``q``, ``v`` (N, J); ``h`` (N-1,) s. Returns two (N-1, J) arrays.
    """
    ends = (q[:-1], q[1:], v[:-1], v[1:], h[:, None])
    # the acceleration is linear in s, so its peak is at an end; the velocity's vertex is where it is 0
    a0, a1 = hermite_rates(*ends, 0.0)[1], hermite_rates(*ends, 1.0)[1]
    apeak = np.maximum(np.abs(a0), np.abs(a1))
    denom = a0 - a1
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(np.abs(denom) > _TINY, a0 / denom, 0.0)
    vmid = hermite_rates(*ends, np.clip(s, 0.0, 1.0))[0]
    vpeak = np.maximum(np.maximum(np.abs(v[:-1]), np.abs(v[1:])), np.abs(vmid))
    return vpeak, apeak


def _ratios(q, v, h, vmax, amax) -> np.ndarray:
    """Per segment: the factor by which its duration must grow (<= 1 when within limits)."""
    vpeak, apeak = segment_peaks(q, v, h)
    return np.maximum(vpeak / vmax, np.sqrt(apeak / amax)).max(axis=1)


def scale_segments(q: np.ndarray, dt: float, vmax: np.ndarray, amax: np.ndarray,
                   iterations: int = 12, stops: np.ndarray | None = None,
                   method: str = "segments") -> tuple[np.ndarray, np.ndarray, dict]:
    """Segment durations (N-1,) s and knot velocities (N, J) rad/s within the limits.

    ``q`` (N, J) rad are the knots at the nominal spacing ``dt`` s; ``vmax`` and ``amax``
    (J,) are the limits to respect (rad/s, rad/s^2; any safety factor already applied).
    ``method`` (see the module docstring): "segments" (each pass stretches the segments
    that break a limit by their own factor), "rebalanced" (each pass moves every segment
    toward its own limit, never below ``dt``) or "uniform"; because changing one segment
    changes its neighbours' slopes, a last uniform factor over the whole path makes the
    result hold exactly. ``stops`` (N,) bool
    marks knots where the robot is to be at rest (velocity 0): a segment between two of
    them is the straight joint-space line between its knots.
    """
    n = len(q)
    h = np.full(max(n - 1, 0), float(dt))
    if n < 2:
        return h, np.zeros_like(q), {"passes": 0, "uniform_factor": 1.0}

    def velocities(h):
        v = pchip_velocities(q, h)
        if stops is not None:
            v[stops] = 0.0
        return v

    passes = 0
    if method == "segments":
        for passes in range(1, iterations + 1):
            v = velocities(h)
            r = _ratios(q, v, h, vmax, amax)
            if r.max() <= 1.0:
                break
            h = h * np.maximum(r, 1.0) * 1.001
    elif method == "rebalanced":
        best, best_h = np.inf, h
        for passes in range(1, iterations + 1):
            v = velocities(h)
            r = _ratios(q, v, h, vmax, amax)
            rm = r.max()
            total = h.sum() * max(1.0, rm)
            if total < best:
                best, best_h = total, h
            if rm <= 1.0 and np.all((r > 0.98) | (h <= dt)):
                break
            h = np.maximum(dt, h * np.sqrt(r) * 1.001)  # damped: sqrt of the ratio each pass
        h = best_h
    elif method not in TIME_SCALINGS:
        raise ValueError(f"unknown time-scaling method {method!r}")
    v = velocities(h)
    f = float(max(1.0, _ratios(q, v, h, vmax, amax).max()))
    if f > 1.0:
        f *= 1.0 + 1e-9
        h = h * f
        v = v / f
    return h, v, {"passes": passes, "uniform_factor": f}


def rest_to_rest(q0: np.ndarray, q1: np.ndarray, vmax: np.ndarray, amax: np.ndarray,
                 sample_dt: float = 0.1, min_duration: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A cubic move from ``q0`` to ``q1`` (J,) rad, at rest at both ends, within the limits.

    q(s) = q0 + (q1 - q0)(3 s^2 - 2 s^3): peak velocity 1.5 |dq| / T, peak acceleration
    6 |dq| / T^2, so T is the smallest duration (s) meeting both for every joint.
    Returns sample times (M,) s from 0 to T, positions (M, J) and velocities (M, J),
    spaced at most ``sample_dt`` s; the Hermite curve through them is the cubic itself.
    """
    dq = np.asarray(q1, float) - np.asarray(q0, float)
    a = np.abs(dq)
    T = float(max(min_duration, np.max(1.5 * a / vmax), np.max(np.sqrt(6.0 * a / amax))))
    T *= 1.0 + 1e-9
    m = int(np.ceil(T / sample_dt - 1e-9))
    s = np.linspace(0.0, 1.0, m + 1)
    t = s * T
    pos = q0 + dq * (3.0 * s**2 - 2.0 * s**3)[:, None]
    vel = dq * (6.0 * s * (1.0 - s) / T)[:, None]
    return t, pos, vel


def hermite(q0, q1, v0, v1, h, s):
    """Positions of the cubic Hermite segment from (q0, v0) to (q1, v1), h seconds long, at the fractions
    ``s`` in [0, 1] of it (numpy broadcasting over all arguments). The one definition of the curve that the
    retargeter checks and the simulator executes; :func:`hermite_rates` gives its derivatives."""
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * q0 + (s3 - 2 * s2 + s) * h * v0 + (-2 * s3 + 3 * s2) * q1 + (s3 - s2) * h * v1


def hermite_rates(q0, q1, v0, v1, h, s):
    """(velocity rad/s, acceleration rad/s^2) of :func:`hermite`'s segment at the fractions ``s``."""
    d = (q1 - q0) / h
    return (6 * s * (1 - s) * d + (3 * s * s - 4 * s + 1) * v0 + (3 * s * s - 2 * s) * v1,
            (6 * (1 - 2 * s) * d + (6 * s - 4) * v0 + (6 * s - 2) * v1) / h)


def hermite_positions(q: np.ndarray, v: np.ndarray, h: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Positions (len(s), N-1, J) of every Hermite segment at the fractions ``s`` (in [0, 1]).

    ``q``, ``v`` (N, J) knot positions and velocities; ``h`` (N-1,) segment durations (s).
    """
    s = np.asarray(s, dtype=float)[:, None, None]
    return hermite(q[None, :-1], q[None, 1:], v[None, :-1], v[None, 1:], h[None, :, None], s)


def hermite_sample(times: np.ndarray, q: np.ndarray, v: np.ndarray, per_segment: int = 20):
    """Dense samples (t, q, qdot, qddot) of the Hermite curve, for checking (not for speed)."""
    s = np.linspace(0.0, 1.0, per_segment, endpoint=False)[:, None, None]
    h = np.diff(times)[None, :, None]
    ends = (q[None, :-1], q[None, 1:], v[None, :-1], v[None, 1:], h, s)
    pos = hermite(*ends).transpose(1, 0, 2)  # (N-1, per_segment, J)
    vel, acc = (x.transpose(1, 0, 2) for x in hermite_rates(*ends))
    out_t = list(times[:-1, None] + s[None, :, 0, 0] * h[0])
    out_q, out_v, out_a = list(pos), list(vel), list(acc)
    out_t.append(times[-1:])
    out_q.append(q[-1:])
    out_v.append(v[-1:])
    out_a.append(out_a[-1][-1:] if len(out_a) else np.zeros_like(q[-1:]))
    return np.concatenate(out_t), np.concatenate(out_q), np.concatenate(out_v), np.concatenate(out_a)
