"""Trajectory validation: what a joint trajectory must satisfy before anything moves, and the
velocity limits it is checked against. No pybullet and no ROS, so the simulator and the
message conversion (``t2a_ros``) check the same things.

* :func:`validate_trajectory` checks joint names, shapes, times, finiteness, the URDF
  position limits and the velocity limits (:func:`velocity_limits`: the URDF's, head_pan
  capped at :data:`HEAD_PAN_MAX_VELOCITY`), and returns a :class:`Trajectory`; it raises
  :class:`TrajectoryError` (a ``ValueError``) naming the problem.
* :data:`MAX_POINTS` bounds a trajectory's size.

Units: rad, rad/s for the revolute joints; m, m/s for the fingers; seconds.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .robot import JointLimits, joint_limits
from .timescale import segment_peaks
from .trajectory import Trajectory

#: head_pan's URDF velocity limit is 10000 rad/s; the motor is capped at this instead.
HEAD_PAN_MAX_VELOCITY = 2.0  # rad/s


def velocity_limits(limits: JointLimits) -> np.ndarray:
    """The velocity each joint may be commanded (rad/s or m/s): the URDF limits, head_pan capped."""
    v = limits.velocity.astype(float).copy()
    if "head_pan" in limits.names:
        k = limits.index("head_pan")
        v[k] = min(v[k], HEAD_PAN_MAX_VELOCITY)
    return v


class TrajectoryError(ValueError):
    """A trajectory that cannot be executed; the message names the problem."""


class JointNamesError(TrajectoryError):
    """A trajectory whose joint names are wrong (none, unknown or duplicate ones): what a
    FollowJointTrajectory result calls INVALID_JOINTS."""


#: relative slack on the URDF velocity limits in :func:`validate_trajectory` (rounding in messages)
VELOCITY_TOLERANCE = 1e-6
#: most points a trajectory may have (a retargeted 3.2 s action has about 40)
MAX_POINTS = 10_000


def validate_trajectory(joint_names: Sequence[str], positions, velocities, times,
                        limits: JointLimits | None = None, info: dict | None = None) -> Trajectory:
    """Check a trajectory against Baxter's joints and limits; return it as a :class:`Trajectory`.

    ``positions``: N points of J values (rad or m), ``velocities``: N points of J values or
    empty / None (not given: linear interpolation), ``times``: N ``time_from_start`` values
    in seconds, strictly increasing and >= 0. Raises :class:`TrajectoryError` on unknown or
    duplicate joint names, arrays of mismatched length, non-increasing or negative times,
    NaN or inf, positions outside the URDF limits, given velocities above the URDF velocity
    limits, and timing that makes a joint move faster than its limit between two points (the
    exact peak of the cubic Hermite through the given velocities, or of the straight line
    without them), like a controller's safety layer.
    """
    limits = limits or joint_limits()
    names = tuple(str(n) for n in joint_names)
    if not names:
        raise JointNamesError("trajectory names no joints")
    unknown = [n for n in names if n not in limits.names]
    if unknown:
        raise JointNamesError(f"unknown joint name(s) {unknown}; Baxter's joints are {list(limits.names)}")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise JointNamesError(f"duplicate joint name(s) {dup}")
    J = len(names)

    times_a = _float_array(times, "time_from_start")
    if times_a.ndim != 1:
        raise TrajectoryError(f"time_from_start must be one value per point, got shape {times_a.shape}")
    N = len(times_a)
    if N == 0:
        raise TrajectoryError("trajectory has no points")
    if N > MAX_POINTS:
        raise TrajectoryError(f"trajectory has {N} points; the limit is {MAX_POINTS}")
    pos = _points(positions, N, J, "positions")
    if pos is None:
        raise TrajectoryError("every point needs positions")
    vel = _points(velocities, N, J, "velocities")

    if not np.all(np.isfinite(times_a)):
        raise TrajectoryError(f"time_from_start has NaN or inf at point(s) {np.flatnonzero(~np.isfinite(times_a)).tolist()}")
    for what, arr in (("positions", pos), ("velocities", vel)):
        if arr is not None and not np.all(np.isfinite(arr)):
            k, j = np.argwhere(~np.isfinite(arr))[0]
            raise TrajectoryError(f"{what} has NaN or inf (point {k}, joint {names[j]})")
    if times_a[0] < 0:
        raise TrajectoryError(f"time_from_start must be >= 0, point 0 has {times_a[0]:.6g} s")
    bad = np.flatnonzero(np.diff(times_a) <= 0)
    if len(bad):
        k = int(bad[0]) + 1
        raise TrajectoryError(
            f"time_from_start must be strictly increasing: point {k} at {times_a[k]:.6g} s "
            f"does not come after point {k - 1} at {times_a[k - 1]:.6g} s"
        )
    sub = limits.subset(names)
    tol = 1e-9
    below = pos < sub.lower - tol
    above = pos > sub.upper + tol
    if below.any() or above.any():
        k, j = np.argwhere(below | above)[0]
        raise TrajectoryError(
            f"position of {names[j]} at point {k} is {pos[k, j]:.6g}, outside its URDF limits "
            f"[{sub.lower[j]:.6g}, {sub.upper[j]:.6g}]"
        )
    vlim = velocity_limits(sub)

    def _limit(j: int) -> str:
        unit = "m/s" if "finger" in names[j] else "rad/s"
        if vlim[j] < sub.velocity[j]:
            return f"its velocity limit {vlim[j]:.6g} ({unit}; the motor's cap, the URDF says {sub.velocity[j]:.6g})"
        return f"its URDF limit {vlim[j]:.6g} ({unit})"

    vmax = vlim * (1.0 + VELOCITY_TOLERANCE)
    if vel is not None and np.any(np.abs(vel) > vmax):
        k, j = np.argwhere(np.abs(vel) > vmax)[0]
        raise TrajectoryError(f"velocity of {names[j]} at point {k} is {vel[k, j]:.6g}, above {_limit(j)}")
    if N >= 2:
        h = np.diff(times_a)
        with np.errstate(over="ignore", invalid="ignore"):
            peak = (segment_peaks(pos, vel, h)[0] if vel is not None else np.abs(np.diff(pos, axis=0)) / h[:, None])
        fast = ~(peak <= vmax)  # NaN (an overflow) counts as too fast
        if fast.any():
            k, j = np.argwhere(fast)[0]
            raise TrajectoryError(
                f"the timing from point {k} ({times_a[k]:.6g} s) to point {k + 1} ({times_a[k + 1]:.6g} s) moves "
                f"{names[j]} at up to {peak[k, j]:.6g}, above {_limit(j)}"
            )
    return Trajectory(names, pos, vel if vel is not None else np.zeros((0, J)), times_a, dict(info or {}))


def _float_array(x, what: str) -> np.ndarray:
    try:
        return np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what} must be numbers ({exc})") from None


def _points(x, N: int, J: int, what: str) -> np.ndarray | None:
    """(N, J) array from N rows of J values; None when no row has values ("not given")."""
    if x is None:
        return None
    rows = [np.asarray(r, dtype=float).reshape(-1) for r in x] if not isinstance(x, np.ndarray) else None
    if rows is None:
        arr = _float_array(x, what)
        if arr.size == 0:
            return None
        if arr.ndim != 2:
            raise TrajectoryError(f"{what} must be N points x J joints, got shape {arr.shape}")
        rows = list(arr)
    sizes = [len(r) for r in rows]
    if len(rows) == 0 or all(s == 0 for s in sizes):
        return None
    if len(rows) != N:
        raise TrajectoryError(f"{what} has {len(rows)} points but time_from_start has {N}")
    for k, s in enumerate(sizes):
        if s != J:
            raise TrajectoryError(f"{what} of point {k} has {s} values for {J} joint names")
    return np.stack(rows)


def has_velocities(traj: Trajectory) -> bool:
    return traj.velocities is not None and np.size(traj.velocities) > 0

