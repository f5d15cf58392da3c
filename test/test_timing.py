"""The retargeter's timing on the curve the robot executes: limits every 1 ms, and the shortest segments.

The executed curve is what the simulator's executor interpolates (``baxter_sim.executor.Plan.sample``:
cubic Hermite through the points and their velocities), sampled here every 1 ms from start to end, on real
dataset clips (the named hard ones among them), on generated-like random pose walks, and with a start
blend. Real Pinocchio, coal and URDF; no stand-ins.
"""

from __future__ import annotations

import numpy as np
import pytest

from baxter_sim.executor import Plan
from baxter_sim.retarget import RetargetConfig, Retargeter
from baxter_sim.timeopt import _segment_hmin, optimal_segments
from baxter_sim.timescale import hermite_rates, segment_peaks

TOL = 1e-6
STEP = 1e-3  #: s between samples of the executed curve
HARD = ("0003", "1139", "1822", "1830", "2167")


@pytest.fixture(scope="module")
def rt() -> Retargeter:
    return Retargeter()


def pose_walk(rng, t: int = 32) -> np.ndarray:
    """A generated-like action: (t, 24) poses whose 7 bone directions drift smoothly (as bench_retarget.py's)."""
    v = rng.normal(size=(7, 3))
    seq = []
    for _ in range(t):
        v = v + rng.normal(scale=0.2, size=(7, 3))
        seq.append(np.concatenate([np.zeros(3), (v / np.linalg.norm(v, axis=1, keepdims=True)).ravel()]))
    return np.array(seq)


def sampled_every_ms(traj) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities (from the executor's interpolation) and accelerations (the same segments'
    second derivative) every :data:`STEP` s of the trajectory, its last point included."""
    plan = Plan(0, traj, np.arange(len(traj.joint_names)), traj.times, traj.positions, traj.velocities)
    ts = np.append(np.arange(0.0, traj.duration, STEP), traj.duration)
    q, v = map(np.array, zip(*(plan.sample(t) for t in ts)))
    t, Q, V = traj.times, traj.positions, traj.velocities
    k = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    h = (t[k + 1] - t[k])[:, None]
    _, a = hermite_rates(Q[k], Q[k + 1], V[k], V[k + 1], h, ((ts - t[k]) / h[:, 0])[:, None])
    return q, v, a


def assert_limits_every_ms(rt: Retargeter, traj) -> float:
    """The executed curve within the position, velocity and acceleration limits at every sample; returns
    the largest fraction of a velocity or acceleration limit used."""
    q, v, a = sampled_every_ms(traj)
    assert np.all(q >= rt.lower - TOL) and np.all(q <= rt.upper + TOL)
    vr, ar = np.abs(v) / rt.max_velocity, np.abs(a) / rt.max_acceleration
    assert vr.max() <= 1 + TOL, vr.max()
    assert ar.max() <= 1 + TOL, ar.max()
    # the velocity change between samples, as a controller stepping at 1 kHz sees it
    assert np.all(np.abs(np.diff(v, axis=0)) / STEP <= rt.max_acceleration * (1 + 1e-3))
    return float(max(vr.max(), ar.max()))


def check(rt: Retargeter, poses, start=None) -> None:
    res = rt.retarget_with_info(poses, start=start)
    used = assert_limits_every_ms(rt, res.trajectory)
    if res.slowdown > 1.001:  # slowed down for the limits: then the timing takes them up somewhere
        assert used > 0.999, f"slow-down {res.slowdown:.3f} uses only {used:.3f} of the limits"


def test_real_clips_hold_the_limits_every_ms(rt, real_data):
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    by_id = {c.clip_id: c for c in clips}
    rng = np.random.default_rng(23)
    chosen = [by_id[i] for i in HARD] + [clips[i] for i in rng.choice(len(clips), 12, replace=False)]
    for c in chosen:
        check(rt, c.action)
    # with a start blend from the rest posture and from the previous clip's end
    check(rt, chosen[0].action, start=rt.rest_posture)
    check(rt, chosen[2].action, start=rt.retarget(chosen[1].action).positions[-1])


def test_generated_like_actions_hold_the_limits_every_ms(rt):
    rng = np.random.default_rng(7)
    for _ in range(10):
        check(rt, pose_walk(rng))


def test_stricter_limits_hold_every_ms(rt):
    """A user's limits (velocity_safety, acceleration_limit) hold the same way."""
    strict = Retargeter(robot=rt.robot, config=RetargetConfig(velocity_safety=0.3, acceleration_limit=1.0))
    rng = np.random.default_rng(11)
    for _ in range(3):
        check(strict, pose_walk(rng))


def test_segment_durations_are_the_shortest_within_the_limits():
    """Each segment's duration (fixed end velocities) is within the limits and no shorter one is: the exact
    peaks at h hold, at h (1 - 1e-6) one is exceeded (unless h is the frame time floor)."""
    rng = np.random.default_rng(3)
    vmax, amax = np.full(7, 1.5), np.full(7, 4.0)
    gaps = np.empty((28, 2))
    floor, tight = 1e-3, 0
    for _ in range(500):
        dq = rng.normal(scale=0.15, size=7)
        w0, w1 = (rng.uniform(-1, 1, size=(2, 7)) * vmax * (1 - 1e-8))
        h = _segment_hmin(dq, w0, w1, vmax, amax, floor, gaps)
        q, w = np.vstack([np.zeros(7), dq]), np.vstack([w0, w1])

        def within(x):
            vp, ap = segment_peaks(q, w, np.array([x]))
            return bool(np.all(vp <= vmax * (1 + 1e-9)) and np.all(ap <= amax * (1 + 1e-9)))

        assert within(h)
        if h > floor * 1.01:
            assert not within(h * (1 - 1e-6))
            tight += 1
    assert tight > 400


def test_never_faster_than_the_person_and_rests_at_stops(rt, real_data):
    from t2a_model.data import load_dataset

    q = rt.solve_frames(load_dataset(real_data).clips[5].action)[0]
    stops = np.zeros(len(q), dtype=bool)
    stops[[10, 11, 20]] = True
    h, v, _ = optimal_segments(q, 0.1, rt.max_velocity, rt.max_acceleration, stops=stops, bounds=(rt.lower, rt.upper))
    assert np.all(h >= 0.1 * (1 - 1e-12))
    assert np.all(v[stops] == 0.0) and np.all(v[[0, -1]] == 0.0)
    # a segment between two stops is the straight line between its frames
    s = np.linspace(0, 1, 11)[:, None]
    from baxter_sim.timescale import hermite

    seg = hermite(q[10], q[11], v[10], v[11], h[10], s)
    line = q[10] + (q[11] - q[10]) * (3 * s**2 - 2 * s**3)
    np.testing.assert_allclose(seg, line, atol=1e-12)
