"""baxter_sim.sim (with its validate, safety, poses and runner modules) and baxter_sim.render
without ROS: real pybullet, the real URDF."""

from __future__ import annotations

import time

import numpy as np
import pytest

from baxter_sim.render import SIDE, render, save_gif, save_png
from baxter_sim.robot import ARM_JOINTS, joint_limits
from baxter_sim.poses import resolve_pose
from baxter_sim.runner import RealTimeRunner
from baxter_sim.safety import DEFAULT_TOLERANCES, PATH_RESOLUTION
from baxter_sim.executor import Plan
from baxter_sim.sim import BaxterSim
from baxter_sim.trajectory import Trajectory
from baxter_sim.validate import TrajectoryError, validate_trajectory
from motions import random_trajectory

LIMITS = joint_limits()


@pytest.fixture(scope="module")
def sim():
    s = BaxterSim()
    yield s
    s.close()


@pytest.fixture
def fresh(sim):
    sim.reset("neutral")
    sim.take_events()
    return sim


def traj(names, q, t, v=None):
    q = np.asarray(q, float).reshape(len(t), len(names))
    v = np.zeros((0, len(names))) if v is None else np.asarray(v, float).reshape(len(t), len(names))
    return Trajectory(tuple(names), q, v, np.asarray(t, float))


# ------------------------------------------------------------------ validation (no physics)

@pytest.mark.parametrize("names,pos,vel,times,words", [
    (["right_s0", "nose"], [[0, 0]], None, [1.0], "unknown joint name(s) ['nose']"),
    (["left_e1", "left_e1"], [[1, 1]], None, [1.0], "duplicate joint name(s) ['left_e1']"),
    (["right_s0"], [[0.0], [0.1]], None, [1.0], "positions has 2 points but time_from_start has 1"),
    (["right_s0", "right_s1"], [[0.0, 0.0, 0.0]], None, [1.0], "positions of point 0 has 3 values for 2"),
    (["right_s0"], [[0.0], [0.1]], [[0.0], []], [1.0, 2.0], "velocities of point 1 has 0 values"),
    (["right_s0"], [[0.0], [0.1]], None, [1.0, 1.0], "point 1 at 1 s does not come after point 0"),
    (["right_s0"], [[0.0], [0.1]], None, [2.0, 1.0], "strictly increasing"),
    (["right_s0"], [[0.0]], None, [-0.5], "must be >= 0"),
    (["right_s0"], [[np.nan]], None, [1.0], "positions has NaN or inf (point 0, joint right_s0)"),
    (["right_s0"], [[0.0]], [[np.inf]], [1.0], "velocities has NaN or inf"),
    (["right_s0"], [[0.0]], None, [np.inf], "time_from_start has NaN or inf"),
    (["right_e1"], [[-0.2]], None, [1.0], "position of right_e1 at point 0 is -0.2, outside its URDF limits [-0.05, 2.618]"),
    (["r_gripper_l_finger_joint"], [[0.05]], None, [1.0], "r_gripper_l_finger_joint"),
    (["right_s0"], [], None, [], "no points"),
    ([], [[]], None, [1.0], "names no joints"),
    (["right_w2"], [[0.1], [0.2], [0.3]], [[0.0], [1e308], [0.0]], [0.5, 1.0, 1.5],
     "velocity of right_w2 at point 1 is 1e+308, above its URDF limit 4 (rad/s)"),
    (["right_s0"], [[0.1], [0.2]], [[0.0], [-1.6]], [1.0, 2.0], "right_s0 at point 1 is -1.6, above its URDF limit 1.5"),
    (["right_s0"], [[0.1], [1.0]], None, [0.5, 0.51], "from point 0 (0.5 s) to point 1 (0.51 s) moves right_s0 at up to 90"),
    # within the limit at both knots, but the cubic between them overshoots it (peak 3.75 rad/s)
    (["right_s0"], [[0.0], [1.5]], [[1.5], [1.5]], [0.0, 0.5], "moves right_s0 at up to"),
    (["r_gripper_l_finger_joint"], [[0.0], [0.02]], None, [0.0, 0.001], "above its URDF limit 5 (m/s)"),
    # head_pan's URDF limit (10000 rad/s) is not what its motor can do: 1.3 rad in 10 ms is refused
    (["head_pan"], [[0.0], [1.3]], None, [0.0, 0.01], "above its velocity limit 2 (rad/s; the motor's cap, the URDF says 10000)"),
])
def test_validation_rejects_with_a_clear_message(names, pos, vel, times, words):
    with pytest.raises(TrajectoryError) as exc:
        validate_trajectory(names, pos, vel, times)
    assert words in str(exc.value)
    assert isinstance(exc.value, ValueError)


def test_validation_accepts_and_normalises():
    t = validate_trajectory(["right_s0", "head_pan"], [[0.1, 0.2], [0.3, 0.4]], [[], []], [0.0, 0.5])
    assert t.joint_names == ("right_s0", "head_pan")
    assert t.positions.shape == (2, 2) and t.velocities.size == 0
    t = validate_trajectory(["right_s0"], [[LIMITS.upper[LIMITS.index("right_s0")]]], [[0.0]], [0.2])
    assert t.velocities.shape == (1, 1)
    # exactly at the velocity limit, at a knot and as a straight segment's speed: accepted
    validate_trajectory(["right_s0"], [[0.0], [0.75]], [[0.0], [1.5]], [0.0, 1.0])
    validate_trajectory(["right_s0"], [[0.0], [1.5]], None, [0.0, 1.0])


def test_invalid_trajectory_changes_nothing(fresh):
    before = fresh.setpoint()[0]
    with pytest.raises(TrajectoryError):
        fresh.execute(traj(["right_s0", "right_s0"], [0.1, 0.1], [1.0]))
    fresh.run(0.2)
    assert not fresh.active and fresh.take_events() == []
    np.testing.assert_array_equal(fresh.setpoint()[0], before)


# ------------------------------------------------------------------ interpolation

def test_cubic_hermite_hits_knots_and_velocities():
    q = np.array([[0.0], [1.0], [0.5]])
    v = np.array([[0.0], [2.0], [0.0]])
    pl = Plan(1, None, np.array([0]), np.array([0.0, 1.0, 2.0]), q, v)
    for t, qq, vv in [(0.0, 0.0, 0.0), (1.0, 1.0, 2.0), (2.0, 0.5, 0.0)]:
        a, b = pl.sample(t)
        assert a[0] == pytest.approx(qq) and b[0] == pytest.approx(vv)
    # the velocity is the derivative of the position
    eps = 1e-6
    for t in (0.3, 1.4):
        num = (pl.sample(t + eps)[0] - pl.sample(t - eps)[0]) / (2 * eps)
        assert pl.sample(t)[1][0] == pytest.approx(num[0], rel=1e-5)
    linear = Plan(1, None, np.array([0]), np.array([0.0, 2.0]), np.array([[0.0], [1.0]]), None)
    assert linear.sample(0.5)[0][0] == pytest.approx(0.25) and linear.sample(0.5)[1][0] == pytest.approx(0.5)
    assert linear.sample(5.0)[1][0] == 0.0  # held at the end


# ------------------------------------------------------------------ physics

def test_loads_every_joint_and_holds_start_pose_under_gravity(fresh):
    st = fresh.state()
    assert st.names == LIMITS.names and len(st.names) == 19
    fresh.run(1.0)
    st = fresh.state()
    np.testing.assert_allclose(st.position, resolve_pose("neutral"), atol=2e-3)
    assert np.abs(st.velocity).max() < 1e-2
    assert abs(st.effort[LIMITS.index("right_s1")]) > 10  # holding the arm's weight


def test_tracks_random_trajectories_within_target(fresh):
    rng = np.random.default_rng(3)
    for _ in range(3):
        tr = random_trajectory(rng, start=fresh.positions(ARM_JOINTS), knots=4)
        tid = fresh.execute(tr)
        fresh.run_until_idle()
        ev = {e.kind: e for e in fresh.take_events() if e.id == tid}
        assert set(ev) == {"started", "done"}
        assert ev["done"].info["rms_error"] <= 0.02
        assert ev["done"].info["max_error"] <= 0.1
        np.testing.assert_allclose(fresh.positions(ARM_JOINTS), tr.positions[-1], atol=0.01)


def test_goal_held_after_the_end(fresh):
    goal = [0.4, -0.2, 1.2]
    fresh.execute(traj(["left_s0", "left_s1", "left_e1"], goal, [1.0]))
    fresh.run(1.0 + 1.0)
    np.testing.assert_allclose(fresh.positions(["left_s0", "left_s1", "left_e1"]), goal, atol=5e-3)
    assert not fresh.active


def test_preemption_starts_from_the_current_setpoint(fresh):
    fresh.execute(traj(["right_e1"], [2.0], [2.0], v=[0.0]))
    fresh.run(1.0)
    q_sp, v_sp = fresh.setpoint()
    j = LIMITS.index("right_e1")
    assert 1.0 < q_sp[j] < 1.8 and v_sp[j] > 0.3
    fresh.execute(traj(["right_e1"], [0.3], [1.5], v=[0.0]))
    q_prev = q_sp[j]
    v_prev = v_sp[j]
    dt = fresh.time_step
    for _ in range(50):  # setpoint continuous in position and velocity across the switch
        fresh.step()
        q, v = (a[j] for a in fresh.setpoint())
        assert abs(q - q_prev) < 2 * abs(v_prev) * dt + 1e-4
        assert abs(v - v_prev) < 0.05
        q_prev, v_prev = q, v
    kinds = [(e.id, e.kind) for e in fresh.take_events()]
    assert kinds[:3] == [(kinds[0][0], "started"), (kinds[0][0], "preempted"), (kinds[0][0] + 1, "started")]
    fresh.run_until_idle()
    assert fresh.positions(["right_e1"])[0] == pytest.approx(0.3, abs=0.01)


def test_twenty_preemptions_at_random_moments_hand_over_within_the_limits(fresh):
    """Each new trajectory is planned as the retarget node plans: from a measured state 30-150 ms old, starting at
    rest there, while the robot moves; it replaces the running one 0.3-1.5 s in. The hand-over starts from the
    current setpoint and velocity and stays within the limits: none aborts, tracking stays within 0.05 rad (without
    the lengthened first segment: up to 0.14 rad)."""
    from baxter_sim.executor import HANDOVER_ACCELERATION

    rng = np.random.default_rng(0)
    idx = [LIMITS.index(n) for n in ARM_JOINTS]
    hist, worst, peak_acc = [], 0.0, 0.0
    dt = fresh.time_step
    for _ in range(21):  # the first is not a preemption
        back = int(rng.uniform(0.03, 0.15) / dt)
        start = hist[-back] if len(hist) > back else fresh.positions(ARM_JOINTS)
        tr = random_trajectory(rng, start=start, speed_fraction=0.8, knots=4, knot_spacing=0.8)
        fresh.check_motion(tr, check_collisions=False)
        fresh.execute(tr, tolerances=DEFAULT_TOLERANCES, from_setpoint=True)
        v_prev = fresh.setpoint()[1][idx]
        for _ in range(int(rng.uniform(0.3, 1.5) / dt)):
            fresh.step()
            hist.append(fresh.positions(ARM_JOINTS))
            q_sp, v_sp = fresh.setpoint()
            worst = max(worst, float(np.abs(fresh.positions()[idx] - q_sp[idx]).max()))
            peak_acc = max(peak_acc, float(np.abs(v_sp[idx] - v_prev).max()) / dt)
            v_prev = v_sp[idx]
    ends = [e for e in fresh.take_events() if e.kind != "started"]
    print(f"20 preemptions: tracking error max {worst:.4f} rad; setpoint acceleration max {peak_acc:.2f} rad/s^2")
    assert [e.kind for e in ends] == ["preempted"] * 20, [(e.kind, e.info.get("reason")) for e in ends]
    assert worst < 0.05 and max(e.info["max_error"] for e in ends) < 0.05
    assert peak_acc < 1.5 * HANDOVER_ACCELERATION + 1.0  # the random trajectories' own peaks are below 4 rad/s^2


def test_a_trajectory_from_rest_keeps_its_timing(fresh):
    """The hand-over lengthens only what the current velocity adds: from rest, a trajectory that asks for more
    than the hand-over's 4 rad/s^2 (0.2 rad in 0.3 s, rest to rest: 13 rad/s^2) runs on its own times."""
    from baxter_sim.executor import HANDOVER_ACCELERATION

    q0 = fresh.positions(["right_e1"])[0]
    assert 6 * 0.2 / 0.3**2 > 3 * HANDOVER_ACCELERATION  # a rest-to-rest cubic's peak acceleration, 6 d / h^2
    for from_setpoint, t, q in ((False, [0.3], [q0 + 0.2]), (True, [0.0, 0.3], [q0, q0 + 0.2])):
        tr = traj(["right_e1"], q, t, v=[0.0] * len(t))
        fresh.execute(tr, from_setpoint=from_setpoint)
        plan = fresh.executor.plan
        assert plan.t[-1] - plan.t[0] == pytest.approx(0.3, abs=1e-12)
        fresh.run_until_idle()
        fresh.execute(traj(["right_e1"], [q0], [1.0], v=[0.0]))
        fresh.run_until_idle()


def test_delayed_start_waits(fresh):
    q0 = fresh.positions(["head_pan"])[0]
    fresh.execute(traj(["head_pan"], [0.5], [0.5]), start_time=fresh.time + 0.3)
    fresh.run(0.25)
    assert fresh.positions(["head_pan"])[0] == pytest.approx(q0, abs=1e-3)
    assert fresh.take_events() == []
    fresh.run(0.7)
    assert [e.kind for e in fresh.take_events()] == ["started", "done"]
    assert fresh.positions(["head_pan"])[0] == pytest.approx(0.5, abs=5e-3)


def test_motor_respects_velocity_limit(fresh):
    # a first point at time 0 is taken as is (a step): the motor may not exceed 1.5 rad/s
    fresh.execute(traj(["left_s0"], [1.0], [0.0]))
    peak = 0.0
    for _ in range(200):
        fresh.step()
        peak = max(peak, abs(fresh.state().velocity[LIMITS.index("left_s0")]))
    assert 1.0 < peak <= 1.5 + 1e-3


def test_self_contacts_reported(fresh):
    assert fresh.self_contacts() == []  # none at rest
    fresh.reset({"right_s0": 1.5, "left_s0": -1.5})  # both arms swung in across the front
    pairs = {(c.link_a, c.link_b) for c in fresh.self_contacts()}
    assert any("right" in a and "left" in b for a, b in pairs), pairs
    assert all(c.distance <= 0 for c in fresh.self_contacts())


def test_without_visuals_the_physics_and_contacts_are_the_same_and_render_refuses(fresh):
    """The bridge's sim loads no visual meshes: every link's dynamics and collision shapes and every joint are
    pybullet's same, so are the self-contacts, and render() says why it cannot draw. (Two new sims, with and
    without, also step bit-identically; the module's sim has a history, so its states are not compared.)"""
    import pybullet as pb

    with BaxterSim(visuals=False) as bare:
        assert not bare.visuals and fresh.visuals
        links = range(-1, pb.getNumJoints(fresh.robot, physicsClientId=fresh.client))
        assert pb.getNumJoints(bare.robot, physicsClientId=bare.client) == len(links) - 1

        def model(s):
            c = s.client
            return ([pb.getDynamicsInfo(s.robot, k, physicsClientId=c) for k in links],
                    [pb.getCollisionShapeData(s.robot, k, physicsClientId=c) for k in links],
                    [pb.getJointInfo(s.robot, k, physicsClientId=c) for k in links if k >= 0])

        assert model(bare) == model(fresh)
        def meshes(s):  # the visual shapes' mesh files (without visuals pybullet shows the collision shapes)
            return {v[4].rsplit(b"/", 1)[-1] for v in pb.getVisualShapeData(s.robot, physicsClientId=s.client)}

        assert b"PEDESTAL.DAE" in meshes(fresh) and b"PEDESTAL.DAE" not in meshes(bare)  # the pedestal's visual mesh
        crossed = {"right_s0": 1.5, "left_s0": -1.5}
        for s in (fresh, bare):
            s.reset(crossed)
        pairs = {(c.link_a, c.link_b) for c in bare.self_contacts()}
        assert pairs and pairs == {(c.link_a, c.link_b) for c in fresh.self_contacts()}
        tr = traj(["right_s0", "right_e1"], [[0.3, 1.0], [0.6, 1.6]], [0.4, 0.8])
        bare.reset("neutral")
        bare.execute(tr)
        bare.run(1.0)
        np.testing.assert_allclose(bare.positions(["right_s0", "right_e1"]), [0.6, 1.6], atol=0.01)
        with pytest.raises(ValueError, match="visuals=False"):
            render(bare, 16, 12)


def test_start_pose_forms():
    assert resolve_pose("tucked")[LIMITS.index("left_e0")] == 3.0
    q = resolve_pose({"right_s0": 0.3})
    assert q[LIMITS.index("right_s0")] == 0.3 and np.count_nonzero(q) == 1
    with pytest.raises(ValueError, match="unknown pose"):
        resolve_pose("sitting")
    with pytest.raises(ValueError, match="needs 19 values"):
        resolve_pose([0.0] * 7)
    with pytest.raises(ValueError, match="outside"):
        resolve_pose({"right_e1": -1.0})


def test_real_time_runner_paces_to_wall_clock(fresh):
    ticks = []
    runner = RealTimeRunner(fresh, real_time=True, tick_period=0.01, on_tick=lambda s: ticks.append(s.time))
    t0, s0 = time.monotonic(), fresh.time
    runner.start()
    time.sleep(0.5)
    runner.stop()
    wall, simulated = time.monotonic() - t0, fresh.time - s0
    assert runner.error is None
    assert simulated == pytest.approx(wall, abs=0.1)
    assert np.allclose(np.diff(ticks), 0.01)


def test_render_returns_an_image_of_the_robot(fresh, tmp_path):
    img = render(fresh, 160, 120, background=(255, 255, 255))
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    robot = np.any(img != 255, axis=2)
    assert 0.05 < robot.mean() < 0.9  # the robot fills part of the frame
    side = render(fresh, 160, 120, view=SIDE, background=(255, 255, 255))
    assert not np.array_equal(img, side)
    fresh.reset({"right_s0": -1.0, "right_s1": -1.0})
    moved = render(fresh, 160, 120, background=(255, 255, 255))
    assert np.any(moved != img)
    assert save_png(img, tmp_path / "a.png").stat().st_size > 0
    assert save_gif([img, moved], tmp_path / "a.gif").stat().st_size > 0


# ------------------------------------------------------------------ the bridge's safety layer

def test_path_samples_are_at_most_the_resolution_apart(fresh):
    pc = fresh.path_checker
    t = np.array([0.0, 1.0, 1.5])
    q = np.array([[0.0, 0.0], [1.0, -0.3], [0.2, 0.1]])
    v = np.array([[0.0, 0.0], [1.2, 0.0], [0.0, 0.0]])
    for vel in (None, v):
        ts, qs = pc.samples(t, q, vel)
        pts = np.vstack([q[:1], qs])
        assert np.all(np.diff(ts) > 0) and ts[-1] == pytest.approx(1.5)
        assert np.abs(np.diff(pts, axis=0)).max() <= PATH_RESOLUTION + 1e-9
        assert any(np.allclose(x, q[1]) for x in qs)  # the knots are among the samples


def test_check_motion_rejects_a_jump_and_a_colliding_path(fresh):
    with pytest.raises(TrajectoryError, match=r"first point is a jump: left_s0 at 1 is 1 rad .* \(limit 0.05 rad\)"):
        fresh.check_motion(traj(["left_s0"], [1.0], [0.0]))
    assert fresh.check_motion(traj(["left_s0"], [1.0], [1.0]))["path_points"] >= 50
    with pytest.raises(TrajectoryError, match=r"the path collides: left_\w+ with right_\w+ at t="):
        fresh.check_motion(traj(["right_s0", "left_s0"], [1.5, -1.5], [3.0]))
    fresh.check_motion(traj(["right_s0", "left_s0"], [1.5, -1.5], [3.0]), check_collisions=False)


def test_tracking_tolerance_aborts_and_holds(fresh):
    # reversing at the velocity limit every 0.3 s: the arm's inertia lags by more than the path tolerance
    q0 = fresh.positions(["right_s0"])[0]
    t = 0.3 * np.arange(1, 10)
    tid = fresh.execute(traj(["right_s0"], q0 + 0.449 * (np.arange(9) % 2 == 0), t), tolerances=DEFAULT_TOLERANCES)
    fresh.run_until_idle()
    ev = [e for e in fresh.take_events() if e.id == tid]
    assert [e.kind for e in ev] == ["started", "aborted"] and ev[1].time - ev[0].time < t[-1]
    assert "path tolerance exceeded: right_s0" in ev[1].info["reason"]
    q_abort = fresh.setpoint()[0][LIMITS.index("right_s0")]
    fresh.run(2.0)
    assert fresh.positions(["right_s0"])[0] == pytest.approx(q_abort, abs=0.01)
    # the same within the tolerances: done
    tid = fresh.execute(traj(["right_s0"], [q0], [1.0]), tolerances=DEFAULT_TOLERANCES)
    fresh.run_until_idle()
    assert [e.kind for e in fresh.take_events() if e.id == tid] == ["started", "done"]


def test_pybullet_native_output_stays_off_stdout():
    """pybullet's C-level b3Warning lines while loading the URDF are captured (for a DEBUG log), not
    printed into the program's standard output."""
    import subprocess
    import sys

    code = ("from baxter_sim.sim import BaxterSim\n"
            "s = BaxterSim()\nprint('lines', len(s.native_output), any('b3Warning' in x for x in s.native_output))\ns.close()")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines() == [out.stdout.strip()] and out.stdout.startswith("lines ") and out.stdout.strip().endswith("True"), out.stdout
