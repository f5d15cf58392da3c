"""baxter_bridge's safety layer and parameters over real ROS topics (issue 12): the node runs
as ``python -m t2a_ros.bridge_node`` with real pybullet, the real URDF and the retargeter's
mesh collision checker; the test talks to it through an rclpy node and the node's own
parameter services."""

from __future__ import annotations

import math
import re
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from baxter_sim.safety import DEFAULT_TOLERANCES, JUMP_TOLERANCE  # noqa: E402
from conftest import spin_until  # noqa: E402
from t2a_ros.bridge_node import SCHEDULE_HORIZON  # noqa: E402
from test_bridge_node import Probe, start  # noqa: E402

RIGHT = ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2"]
#: from neutral in a straight line, the right gripper reaches the head (mesh check: at 2.37 s of 3)
HAND_INTO_HEAD = [-0.75, -0.6, 2.94, 2.52, 1.38, 0.41, -1.36]
#: the right hand down by the pedestal: pybullet's convex hulls touch, the meshes do not
HAND_BY_PEDESTAL = {"right_s1": 0.8, "right_e1": 0.3}


def wait_exit(proc, timeout=25.0) -> int:
    deadline = time.monotonic() + timeout
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not proc.alive(), "the bridge did not exit:\n" + proc.output()
    return proc.proc.returncode


def set_params(node, **values) -> list:
    """SetParameters on /baxter_bridge/set_parameters; one result (successful, reason) per value."""
    cli = node.create_client(SetParameters, "/baxter_bridge/set_parameters")
    assert cli.wait_for_service(timeout_sec=10.0)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                           for k, v in values.items()]))
    assert spin_until(node, fut.done, 10.0), "no answer from set_parameters"
    node.destroy_client(cli)
    return fut.result().results


def test_self_colliding_path_is_rejected_and_a_clean_run_is_ok(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    before = probe.positions()
    # the right hand into the head, then the forearms into each other (both arms swung in)
    probe.send(RIGHT, [(3.0, HAND_INTO_HEAD, [])])
    st = probe.wait_stage("rejected", timeout=15)
    assert "the path collides: collision_head_link_1_0 with right_gripper_base_link_0 at t=2.3" in st["reason"], st
    probe.send(["right_s0", "left_s0"], [(1.5, [0.75, -0.75], [0, 0]), (3.0, [1.5, -1.5], [0, 0])])
    st = probe.wait_stage("rejected", count=2, timeout=15)
    assert re.search(r"the path collides: left_\w+ with right_\w+ at t=2\.\d+ s", st["reason"]), st
    assert st["level"] == DiagnosticStatus.ERROR
    probe.spin_for(0.3)
    drift = max(abs(probe.positions()[n] - before[n]) for n in before)
    assert drift < 1e-3 and not any(s["stage"] == "executing" for s in probe.status), probe.status
    # a clean run ends done at OK: the convex hulls of hand and pedestal touch, the meshes do not
    probe.send(list(HAND_BY_PEDESTAL), [(3.0, list(HAND_BY_PEDESTAL.values()), [])])
    done = probe.wait_stage("done", timeout=8)
    assert done["outcome"] == "succeeded" and done["level"] == DiagnosticStatus.OK, done
    assert "contact" not in done["message"], done
    # check_collisions takes effect at run time: off, the arms may swing into each other
    assert all(r.successful for r in set_params(ros_node, check_collisions=False))
    probe.send(["right_s0", "left_s0"], [(3.0, [1.5, -1.5], [])])
    assert probe.wait_stage("executing", count=2, timeout=15)


def test_retargeted_actions_pass_the_collision_check_in_a_few_ms(real_data):
    """No ROS: the check the bridge adds to each trajectory, on actions of the dataset
    retargeted from the robot's start pose as the retarget node does."""
    from baxter_sim.retarget import Retargeter
    from baxter_sim.robot import ARM_JOINTS
    from baxter_sim.sim import BaxterSim
    from t2a_model.data import read_pose_file

    rt = Retargeter()
    files = sorted((real_data / "pose").glob("*.mat"))[::300][:6]
    with BaxterSim(visuals=False) as sim:  # as the bridge makes it
        sim.path_checker
        start = dict(zip(ARM_JOINTS, sim.positions(ARM_JOINTS)))
        got = []
        for f in files:
            tr = rt.retarget(read_pose_file(f)[:32], start=start)
            info = sim.check_motion(tr)  # raises when rejected
            got.append((tr.duration, info["path_points"], info["check_ms"]))
    print("collision check (duration s, points, ms):", [(round(d, 1), n, round(ms, 1)) for d, n, ms in got])
    assert max(ms for *_, ms in got) < 50.0


def test_a_jump_from_a_spoofed_state_is_rejected_and_a_plan_from_a_recent_state_is_not(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    q0 = probe.position("right_s0")
    # a plan from a spoofed joint state: its first point (t = 0) is 1.5 rad from the arm
    probe.send(["right_s0"], [(0.0, [q0 + 1.5], [0.0]), (2.0, [q0 + 1.6], [0.0])])
    st = probe.wait_stage("rejected", timeout=15)
    assert ("the first point is a jump: right_s0 at 1.5 is 1.5 rad from where it is (0)" in st["reason"]
            and f"plus {JUMP_TOLERANCE:g} rad (limit {JUMP_TOLERANCE:g} rad)" in st["reason"]), st
    # later but still too soon: 1.5 rad in 0.5 s at 1.5 rad/s
    probe.send(["right_s0"], [(0.5, [q0 + 1.5], [])])
    st = probe.wait_stage("rejected", count=2, timeout=15)
    assert "covers in 0.5 s plus 0.05 rad (limit 0.8 rad)" in st["reason"], st
    # within the tolerance of where it is: accepted
    probe.send(["right_s0"], [(0.0, [q0 + 0.03], [0.0]), (0.5, [q0 + 0.1], [0.0])])
    assert probe.wait_stage("done", timeout=15)["outcome"] == "succeeded"
    # preemption: a plan from a joint state 0.2 s old while the arm moves at 1 rad/s (the
    # retarget node's case) is no jump, and the arm does not go back to that state
    probe.send(["right_w0"], [(2.0, [2.0], [])])
    probe.wait_stage("executing", count=2, timeout=15)
    probe.spin_for(1.0)
    t_old = probe.states[-1][0] - 0.2
    stale = next(m for t, m in reversed(probe.states) if t <= t_old)
    w_stale = stale.position[list(stale.name).index("right_w0")]
    assert 0.4 < w_stale < 1.0 and probe.position("right_w0") - w_stale > 0.1
    probe.states.clear()
    probe.send(["right_w0"], [(0.0, [w_stale], [0.0]), (1.5, [-0.5], [0.0])])
    probe.wait_stage("executing", count=3, timeout=15)
    second = probe.wait_stage("done", count=3, timeout=15)
    assert second["outcome"] == "succeeded" and second["level"] == DiagnosticStatus.OK, second
    assert float(second["max_error"]) < DEFAULT_TOLERANCES.path / 2
    q = np.array([m.position[list(m.name).index("right_w0")] for _, m in probe.states])
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in probe.states])
    assert np.abs(np.diff(q) / np.diff(stamps)).max() < 3.0, "the arm jumped back to the stale state"


def test_tracking_error_past_the_path_tolerance_aborts_and_the_robot_holds(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    q0 = probe.position("right_s0")
    # within the velocity limit (1.5 rad/s) but reversing every 0.3 s: the arm's inertia lags 0.4 rad
    points = [(0.3 * (k + 1), [q0 + (0.449 if k % 2 == 0 else 0.0)], []) for k in range(9)]
    probe.send(["right_s0"], points)
    probe.wait_stage("executing", timeout=15)
    done = probe.wait_stage("done", timeout=15)
    t_abort = time.monotonic()
    assert done["outcome"] == "aborted" and done["level"] == DiagnosticStatus.ERROR, done
    assert "path tolerance exceeded: right_s0 is" in done["reason"], done
    assert f"(tolerance {DEFAULT_TOLERANCES.path:g})" in done["reason"]
    q_abort = probe.position("right_s0")
    probe.spin_for(2.5)
    # it holds where it was (the setpoint is the position at the abort): no jump, no going on
    late = [m.position[list(m.name).index("right_s0")] for t, m in probe.states if t > t_abort + 1.5]
    print(f"abort at right_s0 = {q_abort:.4f}; 1.5-2.5 s later {min(late):.4f} to {max(late):.4f}")
    assert late and np.ptp(late) < 2e-3, "the robot does not hold after the abort"
    assert abs(late[-1] - q_abort) < 0.05
    # the next trajectory works
    probe.send(["right_s0"], [(1.0, [q0], [])])
    ok = probe.wait_stage("done", count=2, timeout=15)
    assert ok["outcome"] == "succeeded" and ok["level"] == DiagnosticStatus.OK, ok


def _stamp(seconds: float) -> Time:
    ns = int(seconds * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def test_a_far_future_stamp_is_scheduled_or_beyond_the_horizon_rejected(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    q0 = probe.position("right_s0")
    now = ros_node.get_clock().now().nanoseconds * 1e-9
    probe.send(["right_s0"], [(0.5, [q0 + 0.2], [])], stamp=_stamp(now + SCHEDULE_HORIZON + 60.0))
    st = probe.wait_stage("rejected", timeout=15)
    m = re.search(r"stamped (\d+\.\d+) s ahead \(t=(\d+\.\d+) s\); the horizon is (\d+) s", st["reason"])
    assert m, st
    assert float(m[1]) > 119 and abs(float(m[2]) - (now + SCHEDULE_HORIZON + 60)) < 0.01 and int(m[3]) == 60
    t_sent = time.monotonic()
    probe.send(["right_s0"], [(0.5, [q0 + 0.2], [])], stamp=_stamp(now + 2.5))
    acc = probe.wait_stage("accepted", timeout=15)
    assert re.search(r"scheduled for t=\d+\.\d+ s \(2\.\d\d s ahead\)", acc["message"]), acc
    assert abs(float(acc["start_time"]) - (now + 2.5)) < 1e-3
    ex = probe.wait_stage("executing", timeout=15)
    assert ex["trajectory"] == acc["trajectory"]
    assert time.monotonic() - t_sent > 1.5, "a scheduled trajectory started early"
    assert probe.wait_stage("done", timeout=15)["outcome"] == "succeeded"


def test_sim_time_stamps_schedule_on_the_sim_clock_and_use_sim_time_cannot_change(ros_node, launch):
    """With sim_time:=true the stamps are sim time: one 2 s ahead of the sim clock is scheduled and runs;
    a wall-clock stamp (1.7e9 s: taken while the sender's clock was not the sim clock) is past the
    horizon, rejected with the reason; switching use_sim_time at run time is refused, so the clock in
    use cannot jump under a scheduled trajectory."""
    proc = start(launch, "sim_time:=true")
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    st = probe.states[-1][1].header.stamp
    sim_now = st.sec + 1e-9 * st.nanosec
    assert sim_now < 1e6, "joint states are not stamped with sim time"
    q0 = probe.position("right_s0")
    wall = ros_node.get_clock().now().nanoseconds * 1e-9
    probe.send(["right_s0"], [(0.5, [q0 + 0.2], [])], stamp=_stamp(wall))
    rej = probe.wait_stage("rejected", timeout=15)
    assert re.search(r"stamped \d+\.\d+ s ahead \(t=\d+\.\d+ s\); the horizon is 60 s", rej["reason"]), rej
    (res,) = set_params(ros_node, use_sim_time=True)
    assert not res.successful and "cannot change at run time" in res.reason and "sim_time:=true" in res.reason, \
        res.reason
    probe.send(["right_s0"], [(0.5, [q0 + 0.2], [])], stamp=_stamp(sim_now + 2.0))
    acc = probe.wait_stage("accepted", timeout=15)
    assert re.search(r"scheduled for t=\d+\.\d+ s \(1\.\d\d s ahead\)", acc["message"]), acc
    ex = probe.wait_stage("executing", timeout=15)
    t_ex = probe.states[-1][1].header.stamp
    assert t_ex.sec + 1e-9 * t_ex.nanosec >= sim_now + 1.9, "started before its sim-time stamp"
    assert ex["trajectory"] == acc["trajectory"]
    assert probe.wait_stage("done", timeout=15)["outcome"] == "succeeded"
    assert abs(probe.position("right_s0") - (q0 + 0.2)) < 0.02


@pytest.mark.parametrize("param,words", [
    ("rate:=0.5", "rate"), ("rate:=5000.0", "rate"), ("time_step:=0.5", "time_step"),
    ("check_collisions:=3.0", "check_collisions"), ("use_sim_time:=true", "sim_time:=true"),
])
def test_out_of_range_parameters_at_start_up_exit_2(launch, param, words):
    proc = start(launch, param)
    assert wait_exit(proc) == 2, proc.output()
    out = proc.output()
    assert "cannot start" in out and words in out, out


@pytest.mark.parametrize("display, words", [("", "no display: DISPLAY is not set"),
                                            (":97", "cannot connect to the X server of DISPLAY=':97'")])
def test_gui_without_a_display_exits_2_with_the_reason(launch, display, words):
    proc = launch("t2a_ros.bridge_node", "--ros-args", "-p", "gui:=true", env={"DISPLAY": display})
    assert wait_exit(proc) == 2, proc.output()
    out = proc.output()
    assert "cannot start: gui: " in out and words in out and "Traceback" not in out, out


def test_parameters_take_effect_at_run_time_or_are_refused(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    # every parameter is described; numbers have a range
    cli = ros_node.create_client(DescribeParameters, "/baxter_bridge/describe_parameters")
    assert cli.wait_for_service(timeout_sec=10.0)
    names = ["rate", "check_collisions", "gravity_compensation", "real_time", "sim_time", "gui", "start_pose",
             "time_step"]
    fut = cli.call_async(DescribeParameters.Request(names=names))
    assert spin_until(ros_node, fut.done, 10.0)
    for d in fut.result().descriptors:
        assert d.description, d
        if d.type == ParameterType.PARAMETER_DOUBLE:
            assert d.floating_point_range, d
    read_only = {d.name for d in fut.result().descriptors if d.read_only}
    assert read_only == {"real_time", "sim_time", "gui", "start_pose", "time_step"}
    # refused with a reason: read-only, out of range, NaN, wrong type
    for name, value, words in [("gui", True, "read-only"), ("time_step", 0.002, "read-only"),
                               ("real_time", False, "read-only"), ("start_pose", "tucked", "read-only"),
                               ("rate", 5000.0, "out of range"), ("rate", math.nan, "out of range"),
                               ("use_sim_time", True, "cannot change at run time"),
                               ("rate", "fast", ""), ("rates", 10.0, "rates (not a parameter of baxter_bridge")]:
        (res,) = set_params(ros_node, **{name: value})
        assert not res.successful and words in res.reason, (name, value, res.reason)
    probe.states.clear()
    probe.spin_for(1.0)
    assert len(probe.states) > 80, "a refused set changed the rate"
    # rate takes effect at once
    (res,) = set_params(ros_node, rate=20.0)
    assert res.successful, res.reason
    probe.spin_for(0.3)
    probe.states.clear()
    probe.spin_for(2.0)
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in probe.states])
    rate = 1.0 / np.median(np.diff(stamps))
    assert 18.0 <= rate <= 22.0, f"joint states at {rate:.1f} Hz after rate:=20"
    # gravity compensation off at run time: the arm that held against gravity sags
    s1 = probe.position("right_s1")
    (res,) = set_params(ros_node, gravity_compensation=False)
    assert res.successful, res.reason
    probe.spin_for(1.0)
    assert probe.position("right_s1") - s1 > 0.01, "gravity_compensation:=false changed nothing"
    assert proc.alive()


def test_twenty_preemptions_at_random_moments_none_aborts_tracking_within_0_05_rad(ros_node, launch):
    """As the retarget node does: each trajectory is planned from the latest joint state received, at rest there
    (first point at t=0, velocity 0), and replaces the running one 0.2-1.2 s after the last; the bridge hands over
    from its setpoint and velocity. Every done status says preempted (the last succeeded), max error < 0.05 rad."""
    import sys

    from baxter_sim.robot import ARM_JOINTS

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
    from motions import random_trajectory

    proc = start(launch, "check_collisions:=false")  # tracking under test, not the random paths' collisions
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    rng = np.random.default_rng(1)
    n = 20
    for k in range(n + 1):
        pos = probe.positions()
        tr = random_trajectory(rng, start=np.array([pos[j] for j in ARM_JOINTS]), speed_fraction=0.8, knots=4,
                               knot_spacing=0.8)
        probe.send(ARM_JOINTS, [(float(t), q, v) for t, q, v in zip(tr.times, tr.positions, tr.velocities)])
        probe.wait_stage("executing", count=k + 1, timeout=15)
        if k < n:
            probe.spin_for(float(rng.uniform(0.2, 1.2)))
    probe.wait_stage("done", count=n + 1, timeout=30)
    done = [s for s in probe.status if s["stage"] == "done"]
    errors = [float(s["max_error"]) for s in done]
    print(f"{n} preemptions over DDS: max tracking error per trajectory {min(errors):.4f}-{max(errors):.4f} rad, "
          f"median {np.median(errors):.4f}")
    assert [s["outcome"] for s in done] == ["preempted"] * n + ["succeeded"], [(s["outcome"], s["reason"]) for s in done]
    assert max(errors) < 0.05, errors
    assert not any(s["stage"] == "rejected" for s in probe.status), probe.status


def test_a_stale_stamp_is_named_and_unknown_request_ids_are_not_waited_for(ros_node, launch):
    """A trajectory stamped an hour ago starts on arrival and its executing status says the stamp was stale.
    Then 50 trajectories with request ids no language node gave, 20 ms apart: the bridge does not wait
    SENTENCE_WAIT_S for each one's sentence (it did: 917 of 1,000 were superseded before they were checked),
    so nearly all are checked and run."""
    from t2a_ros.interface import SENTENCE_WAIT_S, status_requests

    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    q0 = probe.position("right_w2")
    now = ros_node.get_clock().now().nanoseconds * 1e-9
    probe.send(["right_w2"], [(0.5, [q0 + 0.1], [])], stamp=_stamp(now - 3600.0))
    ex = probe.wait_stage("executing", timeout=15)
    assert re.search(r"stamped 360\d\.\d+ s in the past, t=\d+\.\d+ s: a stale stamp, started on arrival",
                     ex["message"]), ex
    assert ex["level"] == DiagnosticStatus.WARN
    assert probe.wait_stage("done", timeout=15)["outcome"] == "succeeded"
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    n = 50
    probe.status.clear()
    t0 = time.monotonic()
    for k in range(n):
        msg = JointTrajectory(joint_names=["right_w2"], points=[JointTrajectoryPoint(
            positions=[q0 + 0.002 * (k + 1)], time_from_start=Duration(nanosec=200_000_000))])
        msg.header.frame_id = f"request:f00d{k:02d}-{k + 1}"
        probe.pub.publish(msg)
        probe.spin_for(0.02)
    ids = {f"f00d{k:02d}-{k + 1}" for k in range(n)}

    def ended():
        return {r for s in probe.status if s["stage"] in ("done", "superseded", "rejected")
                for r in status_requests(s)} & ids

    assert spin_until(ros_node, lambda: ended() == ids, 20), probe.status[-5:]
    took = time.monotonic() - t0
    superseded = {r for s in probe.status if s["stage"] == "superseded" for r in status_requests(s)} & ids
    executed = {s["request"] for s in probe.status if s["stage"] == "executing"} & ids
    print(f"{n} trajectories of unknown request ids, 20 ms apart: {len(executed)} executed, {len(superseded)} "
          f"superseded, all ended {took:.1f} s after the first")
    assert len(executed) >= n - 10 and took < n * 0.02 + 5 * SENTENCE_WAIT_S, (len(executed), len(superseded), took)
