"""Retargeting on the real Baxter model: IK, limits, blend, self-collision (no mocks)."""

from __future__ import annotations

import numpy as np
import pytest

from baxter_sim.ik import BoneIK
from baxter_sim.retarget import BlendRoute, RetargetConfig, Retargeter, human_bones
from baxter_sim.robot import ARM_JOINTS
from baxter_sim.timescale import hermite_sample, segment_peaks
from t2a_model.pose import joints_to_pose


@pytest.fixture(scope="module")
def rt() -> Retargeter:
    return Retargeter()


def random_sequence(rng, t=32, smooth=True) -> np.ndarray:
    """A (T, 24) pose sequence of random bone directions: a random walk, or pure noise."""
    v = rng.normal(size=(7, 3))
    frames = []
    for _ in range(t):
        v = v + (rng.normal(scale=0.3, size=(7, 3)) if smooth else rng.normal(scale=5.0, size=(7, 3)))
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        frames.append(np.concatenate([rng.normal(scale=0.1, size=3), u.ravel()]))
    return np.array(frames)


def assert_within_limits(rt: Retargeter, traj, tol=1e-6):
    t, q, v = traj.times, traj.positions, traj.velocities
    assert traj.joint_names == ARM_JOINTS
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(t))
    assert t[0] == 0.0 and np.all(np.diff(t) > 0), "times must start at 0 and strictly increase"
    # exact Hermite peaks
    vp, ap = segment_peaks(q, v, np.diff(t))
    assert np.all(vp <= rt.max_velocity * (1 + tol)), (vp / rt.max_velocity).max()
    assert np.all(ap <= rt.max_acceleration * (1 + tol)), (ap / rt.max_acceleration).max()
    # independent check on dense samples: positions, and finite-difference velocity/acceleration
    ts, qs, _, _ = hermite_sample(t, q, v, per_segment=40)
    assert np.all(qs >= rt.lower - tol) and np.all(qs <= rt.upper + tol)
    dt = np.diff(ts)[:, None]
    vel = np.diff(qs, axis=0) / dt
    assert np.all(np.abs(vel) <= rt.max_velocity * (1 + 1e-3))
    acc = np.diff(vel, axis=0) / ((dt[1:] + dt[:-1]) / 2)
    assert np.all(np.abs(acc) <= rt.max_acceleration * (1 + 2e-2))
    # the URDF's own limit with the 0.9 safety factor
    assert np.all(np.abs(v) <= 0.9 * rt.robot.limits.subset(ARM_JOINTS).velocity + 1e-9)


def test_ik_round_trip(rt):
    """Link directions of a reachable configuration are recovered by the IK."""
    rng = np.random.default_rng(3)
    ik = BoneIK(rt.robot)
    for _ in range(10):
        q = rng.uniform(rt.lower * 0.6, rt.upper * 0.6)
        q[[3, 10]] = rng.uniform(0.4, 2.0, size=2)  # e1 bent: away from the straight-arm singularity
        target = ik.link_directions(q)
        sol = ik.solve(target, seed=None, max_iters=300)
        cos = (ik.link_directions(sol) * target).sum(-1)
        assert cos.min() > 0.995, cos
        assert np.all(sol >= ik.lower) and np.all(sol <= ik.upper)


@pytest.mark.parametrize("smooth", [True, False])
def test_limits_random_sequences(rt, smooth):
    rng = np.random.default_rng(11 if smooth else 12)
    for _ in range(12):
        poses = random_sequence(rng, t=int(rng.integers(2, 40)), smooth=smooth)
        start = rng.uniform(rt.lower, rt.upper) if rng.random() < 0.5 else None
        res = rt.retarget_with_info(poses, start=start)
        assert_within_limits(rt, res.trajectory)
        assert res.slowdown >= 1.0
        assert (res.blend_route is BlendRoute.NONE) == (start is None)


def test_limits_real_clips(rt, real_data):
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    rng = np.random.default_rng(5)
    cos = []
    for i in rng.choice(len(clips), 25, replace=False):
        poses = clips[i].action
        res = rt.retarget_with_info(poses)
        traj = res.trajectory
        assert_within_limits(rt, traj)
        assert len(traj) == 32
        b = human_bones(poses)
        for k in range(32):
            cos.append((rt.ik.link_directions(traj.positions[k]) * b[k]).sum(-1))
    assert np.mean(cos) >= 0.9


def test_blend_from_arbitrary_start(rt):
    rng = np.random.default_rng(7)
    poses = random_sequence(rng, t=20)
    plain = rt.retarget(poses)
    for _ in range(5):
        start = rng.uniform(rt.lower, rt.upper)
        res = rt.retarget_with_info(poses, start=dict(zip(ARM_JOINTS, start), head_pan=0.3))
        traj = res.trajectory
        assert_within_limits(rt, traj)
        np.testing.assert_allclose(traj.positions[0], start)
        np.testing.assert_allclose(traj.velocities[0], 0.0)
        k = res.frame_offset
        assert k >= 1 and res.blend_duration == pytest.approx(traj.times[k])
        # after the blend the motion is the plain one, shifted in time
        np.testing.assert_allclose(traj.positions[k:], plain.positions, atol=1e-12)
        np.testing.assert_allclose(traj.times[k:] - traj.times[k], plain.times, atol=1e-12)
    # a far start takes longer than a near one
    near = rt.retarget_with_info(poses, start=plain.positions[0] + 0.01)
    far = rt.retarget_with_info(poses, start=np.clip(plain.positions[0] + 1.0, rt.lower, rt.upper))
    assert far.blend_duration > near.blend_duration
    # a start outside the limits is clamped into them, and says so
    out = rt.retarget_with_info(poses, start=rt.upper + 0.2)
    assert out.start_clamped == pytest.approx(0.2)
    assert_within_limits(rt, out.trajectory)


def _crossed_arms_pose() -> np.ndarray:
    """Both hands reaching across to the other side at chest height: the forearms cross."""
    j = np.zeros((8, 3))
    j[1] = [0, 0, 0]  # neck
    j[0] = [0, 0, 0.6]
    j[2], j[5] = [0, -0.7, 0], [0, 0.7, 0]  # shoulders
    j[3], j[6] = [0.6, -0.7, -0.3], [0.6, 0.7, -0.3]  # elbows forward, a bit down
    j[4], j[7] = [0.7, 0.3, -0.3], [0.7, -0.3, -0.3]  # wrists across to the other side
    return joints_to_pose(j)


def test_collision_repair_on_crossed_arms(rt):
    """Crossed arms: the IK without the collision term puts one arm through the other; the retargeter's frames
    (the collision term, then the mesh check) are collision-free."""
    pose = _crossed_arms_pose()
    raw = BoneIK(rt.robot).solve(human_bones(pose[None])[0], seed=None)
    col = rt.collision
    assert col.in_collision_exhaustive(rt.ik.full_q(raw)), "the constructed pose should collide without the term"
    poses = np.repeat(pose[None], 5, axis=0)
    res = rt.retarget_with_info(poses)
    traj = res.trajectory
    for q in traj.positions:
        assert not col.in_collision_exhaustive(rt.ik.full_q(q))
    assert_within_limits(rt, traj)


def _near_contact_configurations(rt, n: int, seed: int, margin=None) -> list[np.ndarray]:
    """Pinocchio configurations within a few mm of the collision margin's boundary: bisection
    between the rest posture and random colliding configurations, then a step either side."""
    rng = np.random.default_rng(seed)
    col, free, out = rt.collision, rt.rest_posture, []
    while len(out) < n:
        qa = rng.uniform(rt.lower, rt.upper)
        if not col.in_collision_exhaustive(rt.ik.full_q(qa), margin):
            continue
        lo, hi = 0.0, 1.0
        for _ in range(12):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if col.in_collision_exhaustive(rt.ik.full_q(free + mid * (qa - free)), margin) else (mid, hi)
        out += [rt.ik.full_q(free + s * (qa - free)) for s in (lo - 0.002, lo, hi, hi + 0.002)]
    return out


def _path_points(rt, a, b, resolution):
    n = max(1, int(np.ceil(np.abs(b - a).max() / resolution)))
    return [a + (i / n) * (b - a) for i in range(1, n + 1)]


def test_paths_between_frames_are_collision_free(rt, real_data):
    """Knots and the straight paths between consecutive frames, checked at half the
    retargeter's own resolution (so at points it did not check), by coal on every pair."""
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    rng = np.random.default_rng(21)
    col, res = rt.collision, rt.config.path_resolution / 2
    checked = repaired = 0
    # 12 random clips, and two whose frames fail the mesh check after the smoothing (re-solved or moved back)
    hard = [k for k, c in enumerate(clips) if c.clip_id in ("1822", "1830")]
    for i in [*rng.choice(len(clips), 12, replace=False), *hard]:
        out = rt.retarget_with_info(clips[i].action)
        traj = out.trajectory
        repaired += len(out.repaired_frames)
        q = traj.positions
        assert not col.in_collision_exhaustive(rt.ik.full_q(q[0]))
        for k in range(1, len(q)):
            for x in _path_points(rt, q[k - 1], q[k], res):
                checked += 1
                assert not col.in_collision_exhaustive(rt.ik.full_q(x)), f"clip {i}, between frames {k - 1} and {k}"
    assert repaired > 0 and checked > 12 * 31


#: dataset clips (load order) whose timed curve touched the body between two collision-free
#: frames, with collision-free straight paths, without the curve check (found by full scans):
#: with the per-frame retargeter (before issue 11), and with the smoothed paths, the collision-aware IK and
#: the default (near time-optimal) timing, whose spline curves leave the straight paths more than PCHIP's
#: did (the first three of each in load order)
CURVE_CONTACT_CLIPS = {"per-frame": (93, 112, 177), "smoothed": (154, 1051, 1385)}


@pytest.mark.parametrize("paths", list(CURVE_CONTACT_CLIPS))
def test_timed_curve_is_contact_free_where_it_leaves_the_straight_path(rt, real_data, paths):
    from baxter_sim.retarget import RetargetConfig, Retargeter
    from baxter_sim.timescale import hermite_sample
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    config = RetargetConfig.per_frame if paths == "per-frame" else RetargetConfig
    unchecked = Retargeter(robot=rt.robot, config=config(curve_deviation_check=1e9))
    checked = Retargeter(robot=rt.robot, config=config())

    def contacts(traj):
        _, qs, _, _ = hermite_sample(traj.times, traj.positions, traj.velocities, per_segment=10)
        return sum(rt.collision.in_collision_exhaustive(rt.ik.full_q(x), margin=0.0) for x in qs)

    for i in CURVE_CONTACT_CLIPS[paths]:
        before = unchecked.retarget_with_info(clips[i].action)
        assert contacts(before.trajectory) > 0 and before.rest_knots == [], f"clip {i} no longer needs the curve check"
        res = checked.retarget_with_info(clips[i].action)
        traj = res.trajectory
        assert contacts(traj) == 0, f"clip {i}"
        assert res.rest_knots, f"clip {i}"
        assert np.all(traj.velocities[res.rest_knots] == 0.0)
        assert_within_limits(rt, traj)


def _chain_time(rt, *pts) -> float:
    """s: rest-to-rest cubics along the straight legs through ``pts``."""
    from baxter_sim.timescale import rest_to_rest

    return sum(rest_to_rest(a, b, rt.max_velocity, rt.max_acceleration)[0][-1] for a, b in zip(pts[:-1], pts[1:]))


def test_blend_leaves_the_straight_path_when_it_collides(rt, loaded_meshes):
    """A start whose straight path to the first frame crosses the body or the other arm, while the
    path through the rest posture is free: the planner's route is contact-free, and no slower than
    that one (the rest posture is in its roadmap, and it takes the quickest free chain)."""
    rng = np.random.default_rng(3)
    col, res = rt.collision, rt.config.path_resolution

    def free(*pts):
        return not any(col.in_collision(rt.ik.full_q(x)) for a, b in zip(pts[:-1], pts[1:])
                       for x in _path_points(rt, a, b, res))

    poses = random_sequence(rng, t=8)
    first = rt.solve_frames(poses)[0][0]
    rest = rt.rest_posture
    for _ in range(5000):
        start = rng.uniform(rt.lower, rt.upper)
        if not col.in_collision(rt.ik.full_q(start)) and not free(start, first) and free(start, rest, first):
            break
    else:
        pytest.fail("no start found whose straight path collides and whose path via the rest posture is free")
    out = rt.retarget_with_info(poses, start=start)
    traj = out.trajectory
    assert out.blend_route is BlendRoute.PLANNED
    blend = traj.positions[: out.frame_offset + 1]
    _assert_contact_free(rt, loaded_meshes, blend)
    assert out.blend_duration <= _chain_time(rt, start, rest, first) + 1e-9
    assert_within_limits(rt, traj)
    assert rt.retarget_with_info(poses, start=rest).blend_route is BlendRoute.DIRECT


def test_a_start_at_the_first_frame_takes_no_time(rt):
    """The robot stands at the clip's first frame (or within 0.1 mrad of it): no blend, the trajectory
    is the clip's own from t = 0; a start 1 mrad away blends in a fraction of a second."""
    rng = np.random.default_rng(9)
    poses = random_sequence(rng, t=12)
    plain = rt.retarget(poses)
    for start in (plain.positions[0], plain.positions[0] + 5e-5):
        res = rt.retarget_with_info(poses, start=start)
        assert res.blend_route is BlendRoute.AT_FIRST_FRAME
        assert res.blend_duration == 0.0 and res.frame_offset == 0
        np.testing.assert_array_equal(res.trajectory.positions, plain.positions)
        np.testing.assert_array_equal(res.trajectory.times, plain.times)
    near = rt.retarget_with_info(poses, start=plain.positions[0] + 1e-3)
    assert near.blend_route is BlendRoute.DIRECT and 0.0 < near.blend_duration <= 0.1 + 1e-9


#: clips (dataset ids) whose frames touch the body or the other arm (issue 23); each one's first frame is
#: planned to from the bridge's start poses and from the end of the clip before it (load order)
NAMED_HARD_CLIPS = ("0003", "1822", "1830", "2167", "1139")


@pytest.mark.parametrize("clip_id", NAMED_HARD_CLIPS)
def test_blend_planner_on_the_named_hard_starts(rt, loaded_meshes, real_data, clip_id):
    """From the "neutral" and "zero" start poses and from the previous clip's last frame to the first frame:
    a route (never the in-collision fallback), contact-free by coal on the loaded meshes at 0.005 rad
    (margin 0, as the bridge checks), within the limits, and the same on every call and on a fresh
    retargeter (the budget counts collision checks)."""
    from baxter_sim.poses import NAMED_POSES
    from baxter_sim.trajectory import Trajectory
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    k = next(i for i, c in enumerate(clips) if c.clip_id == clip_id)
    first = rt.solve_frames(clips[k].action)[0][0]
    starts = {n: np.array(NAMED_POSES[n]["right"] + NAMED_POSES[n]["left"]) for n in ("neutral", "zero")}
    starts["previous clip"] = rt.solve_frames(clips[k - 1].action)[0][-1]
    fresh = Retargeter(rt.robot)
    for name, start in starts.items():
        t, q, v, route = rt.blend.plan(start, first)
        assert route in (BlendRoute.DIRECT, BlendRoute.PLANNED), (name, route)
        np.testing.assert_array_equal(q[0], start)
        np.testing.assert_allclose(q[-1], first, atol=1e-12)
        _assert_contact_free(rt, loaded_meshes, q)
        assert_within_limits(rt, Trajectory(ARM_JOINTS, q, v, t))
        for other in (rt, fresh):
            t2, q2, _, route2 = other.blend.plan(start, first)
            assert route2 is route
            np.testing.assert_array_equal(q2, q)
            np.testing.assert_array_equal(t2, t)


@pytest.mark.parametrize("margin", [None, 0.02], ids=["checker margin", "repair margin"])
def test_broad_phase_agrees_with_exhaustive_near_contact(rt, margin):
    col = rt.collision
    qs = _near_contact_configurations(rt, 60, seed=4, margin=margin)
    fast = [col.in_collision(q, margin=margin) for q in qs]
    assert fast == [col.in_collision_exhaustive(q, margin=margin) for q in qs]
    assert 0 < sum(fast) < len(qs)
    # the named pairs (sphere broad phase + coal) agree with both
    assert [bool(col.first_collision(q, margin=margin)) for q in qs] == fast
    assert [bool(col.colliding_pairs(q, margin=margin)) for q in qs] == fast


def test_obb_meshes_give_the_loaded_meshes_answers(rt):
    """The torso and pedestal meshes rebuilt as OBB hierarchies answer as the loaded OBBRSS
    ones, on configurations met while retargeting (IK solutions, repair bisection points)."""
    from baxter_sim.collision import SelfCollision

    loaded = SelfCollision(rt.robot, rt.collision.margin, obb_meshes=False, certify=False)
    assert type(loaded.geom_model.geometryObjects[loaded.geom_model.getGeometryId("torso_0")].geometry).__name__ == "BVHModelOBBRSS"
    assert type(rt.collision.geom_model.geometryObjects[rt.collision.geom_model.getGeometryId("torso_0")].geometry).__name__ == "BVHModelOBB"
    seen = []
    check = rt.collision.in_collision

    def recording(q, margin=None):
        seen.append((q.copy(), margin))
        return check(q, margin)

    rt.collision.in_collision = recording
    try:
        rng = np.random.default_rng(8)
        for _ in range(6):
            rt.retarget(random_sequence(rng, t=32))
        rt.retarget(np.repeat(_crossed_arms_pose()[None], 4, axis=0))
    finally:
        del rt.collision.in_collision
    seen += [(q, None) for q in _near_contact_configurations(rt, 20, seed=2)]
    answers = [rt.collision.in_collision_exhaustive(q, m) for q, m in seen]
    assert answers == [loaded.in_collision_exhaustive(q, m) for q, m in seen]
    assert 0 < sum(answers) < len(answers)


def test_bone_jacobians_equal_pinocchios_joint_jacobians(rt):
    """The IK's compiled kinematics (``baxter_sim.ik._arm_kinematics``, what every IK iteration
    and the whole-clip smoothing use) against Pinocchio's: joint placements and
    ``getJointJacobian(..., LOCAL_WORLD_ALIGNED)`` at random configurations within the limits."""
    import pinocchio as pin

    ik, m = rt.ik, rt.robot.model
    rng = np.random.default_rng(5)
    for _ in range(20):
        qa = rng.uniform(rt.lower, rt.upper)
        d = m.createData()
        pin.computeJointJacobians(m, d, ik.full_q(qa))
        cur, J = ik.bone_jacobians(qa)
        for a, side in enumerate(("right", "left")):
            s, e, w = ik.joint_ids[side]
            lo, hi = ik._v_slices[a]
            jac = {j: pin.getJointJacobian(m, d, j, pin.LOCAL_WORLD_ALIGNED)[:3, lo:hi] for j in (s, e, w)}
            pos = {j: d.oMi[j].translation for j in (s, e, w)}
            np.testing.assert_allclose(cur[a], np.concatenate([pos[e] - pos[s], pos[w] - pos[e]]), atol=1e-12)
            np.testing.assert_allclose(J[a], np.vstack([jac[e] - jac[s], jac[w] - jac[e]]), atol=1e-12)


def test_broad_phase_agrees_with_exhaustive(rt):
    rng = np.random.default_rng(9)
    col = rt.collision
    hits = 0
    for _ in range(150):
        q = rt.ik.full_q(rng.uniform(rt.lower, rt.upper))
        fast = col.in_collision(q)
        assert fast == col.in_collision_exhaustive(q)
        hits += fast
    assert 0 < hits < 150
    assert not col.in_collision(rt.ik.full_q(rt.rest_posture))


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((0, 24)), "empty"),
        (np.zeros((32, 23)), "shape"),
        (np.zeros(24), "shape"),
        (np.full((4, 24), np.nan), "non-finite"),
        (np.where(np.eye(4, 24) > 0, np.inf, 0.0), "non-finite"),
    ],
)
def test_bad_input_is_rejected(rt, bad, words):
    with pytest.raises(ValueError, match=words):
        rt.retarget(bad)


def test_bad_start_is_rejected(rt):
    poses = random_sequence(np.random.default_rng(1), t=4)
    with pytest.raises(ValueError, match="lacks joints"):
        rt.retarget(poses, start={"right_s0": 0.0})
    with pytest.raises(ValueError, match="14 values"):
        rt.retarget(poses, start=np.zeros(7))
    with pytest.raises(ValueError, match="non-finite"):
        rt.retarget(poses, start=np.full(14, np.nan))


# -- tempo (issue 11, item 2) ------------------------------------------------------------

def _hanging_arms(t=32, sway=0.05, jitter=0.02, seed=0) -> np.ndarray:
    """Both arms hanging nearly straight down (a little forward and out, clear of the body),
    swaying 3 degrees, bone directions jittering about 1 degree: a person who barely moves,
    near the robot's straight-arm singularity."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(t):
        j = np.zeros((8, 3))
        j[0] = [0, 0, 0.6]
        j[2], j[5] = [0, -0.7, 0], [0, 0.7, 0]
        for sh, el, wr, side in ((2, 3, 4, -1), (5, 6, 7, 1)):
            base = np.array([0.15, side * 0.35, -1.0])
            u = base + [sway * np.sin(np.pi * k / 10), 0, 0] + rng.normal(scale=jitter, size=3)
            f = base + [sway * np.sin(np.pi * k / 10 + 0.5), 0, 0] + rng.normal(scale=jitter, size=3)
            j[el] = j[sh] + 0.9 * u / np.linalg.norm(u)
            j[wr] = j[el] + 0.9 * f / np.linalg.norm(f)
        out.append(joints_to_pose(j))
    return np.array(out)


def _cosines(rt, poses, q) -> np.ndarray:
    b = human_bones(poses)
    return np.array([(rt.ik.link_directions(x) * bk).sum(-1) for x, bk in zip(q, b)])


def test_hanging_arms_do_not_swing_the_shoulder(rt):
    """Near the hanging-arm singularity the per-frame IK turns s0 and e0 by up to 0.9 rad/s at
    10 frames/s for bone changes of about a degree, which the time scaling then has to
    slow down 2.5 times; the smoothed paths keep the joints slow and the tempo, and follow
    the bones as well."""
    poses = _hanging_arms()
    before = Retargeter(robot=rt.robot, config=RetargetConfig.per_frame())
    speeds = {}
    for name, r in (("per-frame", before), ("new", rt)):
        res = r.retarget_with_info(poses)
        assert res.repaired_frames == [], "the action is meant to be clear of the body"
        assert_within_limits(r, res.trajectory)
        q = res.trajectory.positions
        speeds[name] = (np.abs(np.diff(q, axis=0)).max() / 0.1, res.slowdown, _cosines(r, poses, q).mean())
    (v0, s0, c0), (v1, s1, c1) = speeds["per-frame"], speeds["new"]
    assert v0 > 0.8 and s0 > 2.0, speeds  # what the per-frame IK did
    assert v1 < 0.45 and s1 < 1.3, speeds
    assert c1 > c0 - 0.005 and c1 > 0.98, speeds


#: every 100th dataset clip: the tempo test's sample
TEMPO_CLIPS = tuple(range(0, 2337, 100))


def test_tempo_on_real_clips(rt, real_data):
    """Slow-down (duration / 3.1 s) on real clips: p50 at most 2 on these 24 (1.83 measured;
    over every 10th clip 1.70, the issue's target 1.8 is for the whole dataset: see
    bench/measure_retarget_dataset.py) and under 3/4 of the per-frame retargeter's (2.8),
    the limits exactly respected, the bones followed as well."""
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    before = Retargeter(robot=rt.robot, config=RetargetConfig.per_frame())
    slow, slow_before, cos, cos_before = [], [], [], []
    for i in TEMPO_CLIPS:
        poses = clips[i].action
        res, old = rt.retarget_with_info(poses), before.retarget_with_info(poses)
        assert_within_limits(rt, res.trajectory)
        slow.append(res.slowdown)
        slow_before.append(old.slowdown)
        cos.append(_cosines(rt, poses, res.trajectory.positions))
        cos_before.append(_cosines(rt, poses, old.trajectory.positions))
    assert np.median(slow) <= 2.0, np.median(slow)
    assert np.median(slow) < 0.75 * np.median(slow_before), (np.median(slow), np.median(slow_before))
    assert np.mean(cos) > np.mean(cos_before) - 0.005, (np.mean(cos), np.mean(cos_before))


@pytest.mark.parametrize("method", ["uniform", "segments", "rebalanced"])
def test_time_scalings_respect_the_limits(rt, method):
    """Every time scaling meets the limits exactly and never runs a segment faster than
    the nominal frame time; uniform keeps the rhythm (one factor); rebalanced is not
    slower than the stretch-only segments on these paths (it keeps its best pass, but
    that is no proof for every path)."""
    from baxter_sim.timescale import scale_segments

    rng = np.random.default_rng(4)
    for _ in range(8):
        q = np.cumsum(rng.normal(scale=0.08, size=(32, 14)), axis=0)
        h, v, _ = scale_segments(q, 0.1, rt.max_velocity, rt.max_acceleration, method=method)
        assert np.all(h >= 0.1 * (1 - 1e-12))
        vp, ap = segment_peaks(q, v, h)
        assert np.all(vp <= rt.max_velocity * (1 + 1e-9)) and np.all(ap <= rt.max_acceleration * (1 + 1e-9))
        if method == "uniform":
            np.testing.assert_allclose(h, h[0])
        if method == "rebalanced":
            hs, _, _ = scale_segments(q, 0.1, rt.max_velocity, rt.max_acceleration, method="segments")
            assert h.sum() <= hs.sum() * (1 + 1e-9)
    with pytest.raises(ValueError, match="time_scaling"):
        Retargeter(robot=rt.robot, config=RetargetConfig(time_scaling="fast"))


def test_speed_limits_stretch_the_time_and_leave_the_path_alone(rt):
    """velocity_safety and acceleration_limit change how fast the robot moves, not what it does: the
    shipped GAN's "a man is waving his hand" (seed 0) retargeted under stricter limits gives the same
    joint positions at every point, only later (a smoothing weighed by the limits in use once made a
    stricter limit move the arms less, and faster: 3.82 rad of joint path at 0.9, 1.77 at 0.1)."""
    from t2a_model import Text2Action

    action = Text2Action.load("gan").generate("a man is waving his hand", 1, seed=0)[0]
    ref = rt.retarget(action)
    for vs, acc in ((0.3, 4.0), (0.1, 4.0), (0.9, 1.0)):
        tr = Retargeter(robot=rt.robot, config=RetargetConfig(velocity_safety=vs, acceleration_limit=acc)).retarget(action)
        np.testing.assert_allclose(tr.positions, ref.positions, atol=1e-6, err_msg=f"velocity_safety {vs}, {acc} rad/s^2")
        assert tr.times[-1] >= ref.times[-1] * (1 - 1e-9), (vs, acc, tr.times[-1], ref.times[-1])
        vp, ap = segment_peaks(tr.positions, tr.velocities, np.diff(tr.times))
        assert vp.max(0).max() > 0 and np.all(ap <= acc * (1 + 1e-6))
    slow = Retargeter(robot=rt.robot, config=RetargetConfig(velocity_safety=0.1)).retarget(action)
    assert slow.times[-1] > 1.5 * ref.times[-1], "a velocity limit a ninth of the default did not slow the motion"


def test_acceleration_limit_is_within_the_effort_limits(rt):
    """The source of the default acceleration limit (RetargetConfig.acceleration_limit):
    with gravity compensated, any accelerations within it, at any velocities within
    0.9 x the URDF limits, need joint torques |M(q) a + C(q, v) v| within the URDF effort
    limits (worst signs of a; random configurations and velocity signs)."""
    import pinocchio as pin

    m = rt.robot.model.copy()
    m.gravity.linear[:] = 0.0  # the robot's controllers (and the simulator) compensate gravity
    d = m.createData()
    ik, lim = rt.ik, rt.robot.limits.subset(ARM_JOINTS)
    amax = RetargetConfig().acceleration_limit
    rng = np.random.default_rng(0)
    for _ in range(300):
        qf = ik.full_q(rng.uniform(rt.lower, rt.upper))
        v = np.zeros(m.nv)
        v[ik.arm_v] = 0.9 * lim.velocity * rng.choice([-1.0, 1.0], 14)
        c = pin.rnea(m, d, qf, v, np.zeros(m.nv))[ik.arm_v]
        M = pin.crba(m, d, qf)
        M = np.triu(M) + np.triu(M, 1).T
        Ma = np.abs(M[np.ix_(ik.arm_v, ik.arm_v)])
        arm = np.add.outer(np.arange(14) // 7, -(np.arange(14) // 7)) == 0  # no coupling between the arms
        torque = (Ma * arm) @ np.full(14, amax) + np.abs(c)
        assert np.all(torque <= lim.effort), (torque / lim.effort).max()


# -- blends whose direct and rest-posture routes all collide (issue 11, item 3) -----------
#: (start, first frame) rad in ARM_JOINTS order, from the dataset with the default retargeter:
#: the end of a clip and the first frame of the next one (4 decimals; the old three routes
#: still collide). 0 -> 1: the hands close together, in front; 670 -> 671: both arms
#: swung far out and forward, the hands near each other.
_HARD_BLENDS = {
    "clip 0 -> 1": ([-0.8343, 0.4937, 0.4444, 1.9943, 0.0994, 0.6, 0.0, 0.6161, 0.4937, -0.4076, 1.8877, -0.0417, 0.6, 0.0],
                    [-0.8296, 1.046, 0.8967, 2.2968, 0.1205, 0.6, 0.0, 1.0773, 1.046, -1.048, 2.3915, -0.1943, 0.6, 0.0]),
    "clip 670 -> 671": ([-1.2873, 1.046, 0.1751, 1.271, 0.0181, 0.6, 0.0, 1.3577, 1.046, -0.2467, 1.4665, -0.0316, 0.6, 0.0],
                        [-1.2347, 1.0427, 0.2015, 1.2852, 0.023, 0.6, 0.0, 1.3729, 1.0005, -0.1481, 1.2483, -0.0175, 0.6,
                         0.0]),
}


@pytest.fixture(scope="module")
def loaded_meshes(rt):
    """An independent checker: the meshes as Pinocchio loads them (OBBRSS), every pair, coal alone (no certificate)."""
    from baxter_sim.collision import SelfCollision

    return SelfCollision(rt.robot, rt.collision.margin, obb_meshes=False, certify=False)


def _assert_contact_free(rt, checker, q, resolution=0.005, skip_first=False):
    """Every point of the straight pieces between consecutive rows of ``q`` (the blend's
    samples lie on its straight legs), ``resolution`` rad apart, clear of contact (margin 0,
    what the bridge checks)."""
    pts = [] if skip_first else [q[0]]
    for a, b in zip(q[:-1], q[1:]):
        pts += _path_points(rt, a, b, resolution)
    hit = [k for k, x in enumerate(pts) if checker.in_collision_exhaustive(rt.ik.full_q(x), margin=0.0)]
    assert not hit, f"{len(hit)} of {len(pts)} points in contact, first at {hit[0]}"


def _old_routes_collide(rt, start, first) -> bool:
    rest = rt.rest_posture
    bent = start.copy()
    bent[[3, 10]] = rest[[3, 10]]  # right_e1, left_e1
    return all(any(rt.paths.first_hit(a, b) is not None for a, b in zip(p[:-1], p[1:]))
               for p in ([start, first], [start, rest, first], [start, bent, rest, first]))


@pytest.mark.parametrize("case", list(_HARD_BLENDS))
def test_blend_finds_a_free_route_where_the_old_routes_collide(rt, loaded_meshes, case):
    """Direct, via rest and elbows-bent-via-rest all collide (these blends once had no route and the
    bridge rejected them): the planner's route is contact-free at 0.005 rad, within the limits, and
    the same on every call."""
    from baxter_sim.trajectory import Trajectory

    start, first = (np.array(x) for x in _HARD_BLENDS[case])
    assert _old_routes_collide(rt, start, first)
    t, q, v, route = rt.blend.plan(start, first)
    assert route is BlendRoute.PLANNED
    np.testing.assert_array_equal(q[0], start)
    np.testing.assert_allclose(q[-1], first, atol=1e-12)
    _assert_contact_free(rt, loaded_meshes, q)
    assert_within_limits(rt, Trajectory(ARM_JOINTS, q, v, t))
    # deterministic: again, and on a fresh retargeter
    for other in (rt, Retargeter(rt.robot)):
        t2, q2, _, route2 = other.blend.plan(start, first)
        assert route2 is route
        np.testing.assert_array_equal(q2, q)
        np.testing.assert_array_equal(t2, t)


def test_blend_between_dataset_clips_that_had_no_free_route(rt, loaded_meshes, real_data):
    """The end of clip 146 into clip 147 through ``retarget_with_info`` (the first such pair, load order, with
    the collision-term frames): a free route, and the trajectory after the blend is the clip's own."""
    from t2a_model.data import load_dataset

    clips = load_dataset(real_data).clips
    start = rt.solve_frames(clips[146].action)[0][-1]
    poses = clips[147].action
    res = rt.retarget_with_info(poses, start=start)
    assert _old_routes_collide(rt, start, rt.solve_frames(poses)[0][0])
    assert res.blend_route is BlendRoute.PLANNED
    traj = res.trajectory
    _assert_contact_free(rt, loaded_meshes, traj.positions[: res.frame_offset + 1])
    assert_within_limits(rt, traj)
    np.testing.assert_allclose(traj.positions[res.frame_offset:], rt.retarget(poses).positions, atol=1e-12)


def test_blend_from_a_start_within_the_margin_moves_out_of_contact_first(rt, loaded_meshes):
    """A start within the collision margin (not touching): the blend's first leg is contact-free and ends
    outside the margin, the rest keep the margin; no point after the start touches."""
    from baxter_sim.trajectory import Trajectory

    start, first = (np.array(x) for x in _HARD_BLENDS["clip 0 -> 1"])
    col, fq = rt.collision, rt.ik.full_q
    inside = [x for x in _path_points(rt, start, first, 0.005)
              if col.in_collision(fq(x)) and not col.in_collision(fq(x), margin=0.0)]
    assert inside
    s = inside[0]
    t, q, v, route = rt.blend.plan(s, first)
    assert route in (BlendRoute.DIRECT, BlendRoute.PLANNED)
    stops = q[np.flatnonzero(np.abs(v).max(axis=1) == 0)]
    assert all(not col.in_collision(fq(x)) for x in stops[1:])
    _assert_contact_free(rt, loaded_meshes, q, skip_first=True)
    assert_within_limits(rt, Trajectory(ARM_JOINTS, q, v, t))
    np.testing.assert_array_equal(rt.blend.plan(s, first)[1], q)


def test_a_clip_that_froze_now_moves(rt, real_data):
    """data_0003 touches the torso with both forearms from its first frame: repaired by moving back
    only (issue 11's first release) the robot stayed at the rest posture (every arm joint within 0.04 rad)
    while the person's forearms swing. With the collision term the arms slide along the body: it acts the
    clip out, collision-free, with no frame failing the mesh check, following the bones (cosine 0.991)."""
    from t2a_model.data import load_dataset

    clip = next(c for c in load_dataset(real_data).clips if c.clip_id == "0003")
    bones = human_bones(clip.action)
    q_new, rep_new, _ = rt.solve_frames(clip.action)
    assert np.ptp(q_new, axis=0).max() > 0.5  # moves
    assert not any(rt.collision.in_collision(rt.ik.full_q(q)) for q in q_new)
    assert len(rep_new) <= 2
    assert np.mean([(rt.ik.link_directions(x) * b).sum(-1).mean() for x, b in zip(q_new, bones)]) > 0.98


def test_a_wedged_arm_steps_out_and_acts_the_clip_out(rt, real_data):
    """data_1822: both arms reach across the body from the first frame. Moving frames back
    only, the right arm wedged against the body and every later straight path was blocked: it
    swung 5 deg (upper arm and forearm) while the person's swing 78 and 113, and the clip's
    bone cosine was 0.37. A frame that fails the mesh check is solved again from the previous one
    with a larger clearance (``resolve_clearance``), so the arm leaves the body before it goes on:
    it swings 48 and 60 deg, cosine 0.75."""
    from t2a_model.data import load_dataset

    clip = next(c for c in load_dataset(real_data).clips if c.clip_id == "1822")
    res = rt.retarget_with_info(clip.action)

    def swing(q):  # deg, per arm and bone: how far the robot's link directions turn over the clip
        d = np.stack([rt.ik.link_directions(x) for x in q])
        m = d.mean(0) / np.linalg.norm(d.mean(0), axis=-1, keepdims=True)
        return 2 * np.degrees(np.arccos(np.clip((d * m).sum(-1), -1, 1))).max(0)

    assert swing(res.trajectory.positions)[0].min() > 30
    assert _cosines(rt, clip.action, res.trajectory.positions).mean() > 0.6
    assert not any(rt.collision.in_collision(rt.ik.full_q(q)) for q in res.trajectory.positions)
    assert_within_limits(rt, res.trajectory)


def test_clips_held_at_a_limit_or_the_body_keep_their_swing(rt, real_data):
    """data_1139 (left arm: s0 and s1 at their limits) and data_2167 (right arm: s1 at its limit, the forearm held
    off the torso by the collision term): the person's upper arm swings 30-31 deg, the per-frame IK's 14 and 11,
    and the tempo smoothing took the robot's down to 8 and 7 (frozen: bone > 30 deg, link < 10 deg, as in
    bench/measure_retarget_dataset.py). The smoothing now keeps the person's swing (baxter_sim.frames.SWING_KEEP):
    neither clip is frozen (10.7 and 10.5 deg measured), and the smoothing still acts (the result is not the
    per-frame solution)."""
    from t2a_model.data import load_dataset

    from baxter_sim.frames import bone_swing

    clips = {c.clip_id: c for c in load_dataset(real_data).clips}
    for cid in ("1139", "2167"):
        bones = human_bones(clips[cid].action)
        res = rt.retarget_with_info(clips[cid].action)
        q = res.trajectory.positions[res.frame_offset:]
        links = np.stack([rt.ik.link_directions(x) for x in q])
        person, robot = bone_swing(bones), bone_swing(links)
        assert (person > 30).any(), f"{cid}: the person was expected to swing a bone > 30 deg"
        assert not np.any((person > 30) & (robot < 10)), f"{cid}: frozen, person {person}, robot {robot}"
        assert not any(rt.collision.in_collision(rt.ik.full_q(x)) for x in q)
        assert_within_limits(rt, res.trajectory)
        seed, per_frame = None, []
        for b in bones:
            per_frame.append(seed := rt.ik.solve(b, seed))
        assert np.abs(q - np.array(per_frame)).max() > 0.01  # smoothed, not the per-frame solutions


def test_repaired_frames_follow_the_bones(rt, real_data):
    """Every 25th dataset clip (94 clips): with the collision term, few frames fail the mesh check after the
    smoothing (53 frames in 9 clips measured; the bent-bone repair it replaces re-solved frames in most of
    them), all frames are collision-free, and the clips follow the bones (cosine mean 0.989 measured)."""
    from t2a_model.data import load_dataset

    cos, repaired = [], 0
    for c in load_dataset(real_data).clips[::25]:
        res = rt.retarget_with_info(c.action)
        q = res.trajectory.positions
        cos.append(_cosines(rt, c.action, q).mean())
        repaired += len(res.repaired_frames)
        assert not any(rt.collision.in_collision(rt.ik.full_q(x)) for x in q)
    assert len(cos) >= 90
    assert repaired < 150, repaired
    assert np.mean(cos) >= 0.985, np.mean(cos)


def test_frames_near_the_body_follow_the_bones_better_than_bends(rt, real_data):
    """data_2167: the right forearm lies across the belly while the upper arm swings 31 deg back and forth.
    The bent-bone repair (fixed bends, held over the run) followed the bones with cosine 0.916; sliding
    along the body with the collision term follows them better (0.94 measured), collision-free, within
    the limits. (Its upper arm swings less than the person's: it is held where the forearm clears the
    belly.)"""
    from t2a_model.data import load_dataset

    clip = next(c for c in load_dataset(real_data).clips if c.clip_id == "2167")
    res = rt.retarget_with_info(clip.action)
    assert _cosines(rt, clip.action, res.trajectory.positions).mean() > 0.925
    assert not any(rt.collision.in_collision(rt.ik.full_q(q)) for q in res.trajectory.positions)
    assert_within_limits(rt, res.trajectory)


def test_no_one_frame_spike(rt, real_data):
    """data_1830: a second smoothing and repair once left the left wrist roll (w0, which moves none of the
    IK's points) a 1.9 rad spike for one frame, which the time scaling had to slow down (16.2 s). With one
    smoothing and the collision term, no joint of the clip jumps that far between frames."""
    from t2a_model.data import load_dataset

    clip = next(c for c in load_dataset(real_data).clips if c.clip_id == "1830")
    res = rt.retarget_with_info(clip.action).trajectory
    w0 = rt.joint_names.index("left_w0")
    assert np.abs(np.diff(res.positions[:, w0])).max() < 1.5
    assert res.times[-1] < 16.0
    assert not any(rt.collision.in_collision(rt.ik.full_q(q)) for q in res.positions)
    assert_within_limits(rt, res)


