"""The t2a_retarget node over real ROS topics, started with ``python -m``."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import spin_until

from baxter_sim.robot import ARM_JOINTS, load_baxter
from baxter_sim.timescale import segment_peaks
from baxter_sim.trajectory import Trajectory
from baxter_sim.validate import validate_trajectory
from t2a_ros.convert import msg_to_pose_sequence, pose_sequence_to_msg, trajectory_arrays, trajectory_to_msg


def msg_to_trajectory(msg):
    """A received JointTrajectory checked and converted as the bridge does it."""
    return validate_trajectory(*trajectory_arrays(msg))


def _poses(seed=0, t=32):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(7, 3))
    out = []
    for _ in range(t):
        v = v + rng.normal(scale=0.2, size=(7, 3))
        out.append(np.concatenate([np.zeros(3), (v / np.linalg.norm(v, axis=1, keepdims=True)).ravel()]))
    return np.array(out)


def test_convert_round_trip_and_errors():
    p = _poses()
    msg = pose_sequence_to_msg(p)
    np.testing.assert_allclose(msg_to_pose_sequence(msg), p, atol=1e-6)
    bad = pose_sequence_to_msg(p)
    bad.data = list(bad.data)[:-1]
    with pytest.raises(ValueError, match="data has 767"):
        msg_to_pose_sequence(bad)
    bad = pose_sequence_to_msg(p)
    bad.layout.dim[1].label = "x"
    with pytest.raises(ValueError, match="labels"):
        msg_to_pose_sequence(bad)
    traj = Trajectory(("right_s0", "right_s1"), 0.1 * np.arange(6.0).reshape(3, 2), np.zeros((3, 2)),
                      np.array([0.0, 0.5, 1.25]))
    back = msg_to_trajectory(trajectory_to_msg(traj))
    assert back.joint_names == ("right_s0", "right_s1")
    np.testing.assert_allclose(back.positions, traj.positions)
    np.testing.assert_allclose(back.times, traj.times)


@pytest.fixture
def node_io(ros_node, launch):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float32MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from t2a_ros.status import STATUS_QOS, status_values

    proc = launch("t2a_ros.retarget_node")
    # no baxter_bridge runs here: each trajectory is then reported failed, kept apart
    got = {"traj": [], "status": [], "failed": []}
    rel = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    ros_node.create_subscription(JointTrajectory, "/baxter/joint_trajectory", got["traj"].append, rel)

    def on_status(m):
        v = status_values(m) | {"_name": m.name, "_msg": m.message}
        got["failed" if v["stage"] == "failed" else "status"].append(v)

    ros_node.create_subscription(DiagnosticStatus, "/t2a/status", on_status, STATUS_QOS)
    pose_pub = ros_node.create_publisher(Float32MultiArray, "/t2a/pose_sequence", rel)
    state_pub = ros_node.create_publisher(JointState, "/baxter/joint_states", rel)
    ok = spin_until(ros_node, lambda: pose_pub.get_subscription_count() > 0 and state_pub.get_subscription_count() > 0, 30)
    assert ok, "retarget node did not come up:\n" + proc.output()
    return ros_node, proc, pose_pub, state_pub, got


def test_node_retargets_from_joint_state(node_io):
    from sensor_msgs.msg import JointState

    node, proc, pose_pub, state_pub, got = node_io
    lim = load_baxter(with_collision=False).limits.subset(ARM_JOINTS)
    start = np.clip(np.linspace(-0.5, 0.5, 14), lim.lower, lim.upper)
    js = JointState(name=["head_pan", *ARM_JOINTS], position=[0.0, *start.tolist()], velocity=[0.0] * 15, effort=[0.0] * 15)
    # the node keeps the latest state; send a few so one surely arrives before the poses
    for _ in range(5):
        state_pub.publish(js)
        spin_until(node, lambda: False, 0.05)
    pose_pub.publish(pose_sequence_to_msg(_poses(1)))
    assert spin_until(node, lambda: got["traj"] and got["status"], 20), proc.output()
    msg = got["traj"][0]
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0
    assert list(msg.joint_names) == list(ARM_JOINTS)
    assert all(len(p.positions) == 14 and len(p.velocities) == 14 for p in msg.points)
    traj = msg_to_trajectory(msg)
    np.testing.assert_allclose(traj.positions[0], start, atol=1e-9)  # starts at the robot's state
    vp, _ = segment_peaks(traj.positions, traj.velocities, np.diff(traj.times))
    assert np.all(vp <= 0.9 * lim.velocity * (1 + 1e-6))
    st = got["status"][-1]
    assert st["_name"] == "t2a_retarget" and st["stage"] == "retargeted", st
    assert proc.alive()


def test_node_rejects_bad_input_and_stays_alive(node_io):
    node, proc, pose_pub, _, got = node_io
    wrong_size = pose_sequence_to_msg(_poses(2))
    wrong_size.data = list(wrong_size.data)[:100]
    nan = pose_sequence_to_msg(_poses(3))
    d = list(nan.data)
    d[30] = math.nan
    nan.data = d
    empty = pose_sequence_to_msg(np.zeros((0, 24)))
    wrong_layout = pose_sequence_to_msg(_poses(4))
    wrong_layout.layout.dim = wrong_layout.layout.dim[:1]
    cases = [(wrong_size, "data has 100"), (nan, "non-finite"), (empty, "empty"), (wrong_layout, "2 dimensions")]
    for k, (msg, words) in enumerate(cases):
        pose_pub.publish(msg)
        assert spin_until(node, lambda: len(got["status"]) > k, 15), proc.output()
        st = got["status"][k]
        assert st["stage"] == "rejected" and words in st["reason"], st
    spin_until(node, lambda: False, 0.5)
    assert got["traj"] == [], "nothing is published for bad input"
    assert proc.alive()
    assert "non-finite" in proc.output() and "data has 100" in proc.output()
    # and it still works afterwards
    pose_pub.publish(pose_sequence_to_msg(_poses(5)))
    assert spin_until(node, lambda: got["traj"] and len(got["status"]) > len(cases), 20), proc.output()
    assert got["status"][-1]["stage"] == "retargeted"


@pytest.mark.parametrize("param, words", [
    ("velocity_safety:=10.0", "velocity_safety out of range"), ("velocity_safety:=nan", "velocity_safety out of range"),
    ("velocity_safety:=0.0", "velocity_safety out of range"), ("acceleration_limit:=-1.0", "acceleration_limit out of range"),
    ("acceleration_limit:=1000.0", "acceleration_limit out of range"), ("use_sim_time:=true", "keeps no time"),
])
def test_out_of_range_parameters_stop_the_node_with_a_message(launch, param, words):
    proc = launch("t2a_ros.retarget_node", "--ros-args", "-p", param)
    assert proc.proc.wait(60) == 2
    out = proc.output()
    assert "bad parameter" in out and words in out and "Traceback" not in out, out


def test_parameters_set_at_run_time_take_effect_or_are_refused(node_io):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    node, proc, pose_pub, state_pub, got = node_io
    client = AsyncParameterClient(node, "t2a_retarget")
    assert client.wait_for_services(10.0)

    def set_(name, value):
        fut = client.set_parameters([Parameter(name, value=value)])
        assert spin_until(node, fut.done, 10)
        return fut.result().results[0]

    def call(fut):
        assert spin_until(node, fut.done, 10)
        return fut.result()

    # every parameter of the node (but rclpy's own) is described, with a range
    names = [n for n in call(client.list_parameters()).result.names
             if n not in ("use_sim_time", "start_type_description_service")]
    assert sorted(names) == ["acceleration_limit", "velocity_safety"], names
    for d in call(client.describe_parameters(names)).descriptors:
        assert d.description and (d.floating_point_range or d.integer_range or d.read_only), d
    for name, value in (("velocity_safety", 10.0), ("velocity_safety", math.nan), ("acceleration_limit", 1000.0),
                        ("velocity_safety", -1.0)):
        res = set_(name, value)
        assert not res.successful and "out of range" in res.reason, (name, value, res.reason)
    res = set_("collision_margin", 0.5)  # not a parameter: refused, not silently stored, and named
    assert not res.successful and "collision_margin (not a parameter of t2a_retarget" in res.reason, res
    res = set_("use_sim_time", True)  # it would change nothing here: refused, saying why
    assert not res.successful and "keeps no time" in res.reason, res
    assert set_("velocity_safety", 0.5).successful
    assert set_("acceleration_limit", 2.0).successful
    pose_pub.publish(pose_sequence_to_msg(_poses(6)))
    assert spin_until(node, lambda: got["traj"], 20), proc.output()
    traj = msg_to_trajectory(got["traj"][-1])
    lim = load_baxter(with_collision=False).limits.subset(ARM_JOINTS)
    vp, ap = segment_peaks(traj.positions, traj.velocities, np.diff(traj.times))
    assert np.all(vp <= 0.5 * lim.velocity * (1 + 1e-6)), (vp.max(0) / lim.velocity).max()
    assert np.all(ap <= 2.0 * (1 + 1e-6))
    assert proc.alive() and "time scaling now uses velocity_safety 0.5" in proc.output()


def test_too_long_pose_sequence_is_rejected_quickly(node_io):
    import time as _time

    node, proc, pose_pub, _, got = node_io
    t0 = _time.monotonic()
    pose_pub.publish(pose_sequence_to_msg(np.tile(_poses(7), (313, 1))[:10_000]))
    assert spin_until(node, lambda: got["status"], 20), proc.output()
    st = got["status"][-1]
    assert st["stage"] == "rejected" and "10000 frames; the limit is 320" in st["reason"], st
    assert _time.monotonic() - t0 < 3.0
    assert got["traj"] == [] and proc.alive()


def test_request_id_travels_to_the_trajectory_and_every_request_ends(node_io):
    """Items 7 and 9: the pose sequence's request id is in the trajectory's frame_id and every
    status; with no baxter_bridge the request fails naming it; of a burst of pose sequences each
    is retargeted or superseded (none vanishes); an old two-dim layout still works, with no id."""
    from t2a_ros.convert import trajectory_request
    from t2a_ros.interface import status_requests

    node, proc, pose_pub, _, got = node_io
    msg = pose_sequence_to_msg(_poses(1), request="abc-1")
    assert [d.label for d in msg.layout.dim] == ["frame", "pose", "request:abc-1"]
    np.testing.assert_allclose(msg_to_pose_sequence(msg), _poses(1), atol=1e-6)
    pose_pub.publish(msg)
    assert spin_until(node, lambda: got["traj"] and got["failed"], 20), proc.output()
    assert trajectory_request(got["traj"][0]) == "abc-1" and got["traj"][0].header.frame_id == "request:abc-1"
    assert got["status"][-1]["stage"] == "retargeted" and got["status"][-1]["request"] == "abc-1"
    assert got["failed"][-1]["request"] == "abc-1"
    assert "no baxter_bridge node is running" in got["failed"][-1]["reason"], got["failed"]
    burst = [f"burst-{k}" for k in range(8)]
    for r in burst:
        pose_pub.publish(pose_sequence_to_msg(_poses(2), request=r))

    def ended(r):  # superseded ones may be reported together, in a batch status
        return any(r in status_requests(st) and st["stage"] in ("retargeted", "superseded") for st in got["status"])
    assert spin_until(node, lambda: all(ended(r) for r in burst), 30), [(st["request"], st["stage"]) for st in got["status"]]
    assert ended(burst[-1]) and any(st["stage"] == "retargeted" and st["request"] == burst[-1] for st in got["status"])
    n = len(got["traj"])
    pose_pub.publish(pose_sequence_to_msg(_poses(3)))  # no request id: the old layout
    assert spin_until(node, lambda: len(got["traj"]) > n, 20)
    assert got["traj"][-1].header.frame_id == "" and proc.alive()


def _retargeted(node, proc, pose_pub, got, poses):
    n = len(got["status"])
    pose_pub.publish(pose_sequence_to_msg(poses))
    assert spin_until(node, lambda: len(got["status"]) > n, 20), proc.output()
    return got["status"][-1]


def test_status_names_the_blend_only_when_there_is_a_start(node_io):
    """No joint state: no blend note; a start with a free straight path: none either; a start
    whose straight path collides: the detour is named (the route as the retargeter chose it)."""
    from sensor_msgs.msg import JointState

    from baxter_sim.retarget import BlendRoute, Retargeter

    node, proc, pose_pub, state_pub, got = node_io
    poses = _poses(8)
    st = _retargeted(node, proc, pose_pub, got, poses)
    assert st["stage"] == "retargeted" and st["blend_route"] == "none", st
    assert "no joint state yet" in st["_msg"] and "blend" not in st["_msg"] and "collides" not in st["_msg"], st
    rt, rng = Retargeter(), np.random.default_rng(0)
    starts = {}
    for _ in range(500):  # about one random start in 15 needs the detour
        s = rng.uniform(rt.lower, rt.upper)
        starts.setdefault(rt.retarget_with_info(poses, start=s).blend_route, s)
        if BlendRoute.DIRECT in starts and BlendRoute.PLANNED in starts:
            break
    else:
        pytest.fail(f"no start found for both routes: {set(starts)}")
    for route, words in ((BlendRoute.DIRECT, None), (BlendRoute.PLANNED, "blend via planned waypoints: the straight path")):
        js = JointState(name=list(ARM_JOINTS), position=starts[route].tolist())
        for _ in range(5):
            state_pub.publish(js)
            spin_until(node, lambda: False, 0.05)
        st = _retargeted(node, proc, pose_pub, got, poses)
        assert st["stage"] == "retargeted" and st["blend_route"] == route.value, (route, st)
        assert "no joint state" not in st["_msg"], st
        assert (words in st["_msg"]) if words else ("blend" not in st["_msg"] and "collides" not in st["_msg"]), st
    assert proc.alive()


def test_every_blend_route_has_a_status_note():
    from baxter_sim.retarget import BlendRoute
    from t2a_ros.retarget_node import BLEND_NOTES

    assert set(BLEND_NOTES) == set(BlendRoute)


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s (/proc/<pid>/stat, fields 14 and 15)."""
    import os

    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def test_idle_node_beside_100_hz_joint_states_uses_little_cpu(node_io):
    """Waiting for work while 100 Hz joint states arrive, the node takes a few percent of a core
    (1% measured; 7% with the 5 ms polling timer of the previous release). The retargeting runs on
    a thread of its own: under load, a timer that was due while its own callback ran kept the
    two-thread executor spinning on a whole core, and requests waited about a second for it
    (bench/bench_latency.py: first motion p50 ~1 s against 51 ms now)."""
    from sensor_msgs.msg import JointState

    node, proc, _, state_pub, _ = node_io
    js = JointState(name=list(ARM_JOINTS), position=[0.0] * 14, velocity=[0.0] * 14, effort=[0.0] * 14)
    spin_until(node, lambda: False, 1.0)  # start-up done
    c0, t0 = _cpu_seconds(proc.pid), time.monotonic()
    while time.monotonic() - t0 < 3.0:
        state_pub.publish(js)
        spin_until(node, lambda: False, 0.01)
    share = (_cpu_seconds(proc.pid) - c0) / (time.monotonic() - t0)
    assert share < 0.3, f"the idle retarget node used {share:.0%} of a core"


def test_a_non_finite_joint_state_is_not_planned_from_the_last_good_one_is(node_io):
    """A spoofed joint state with a NaN: the next request is planned from the last good state (the node reads the
    states once a request, from its reader's history of the newest 5), and the status says so (it used to be
    rejected as "bad pose sequence: start configuration has non-finite values")."""
    from sensor_msgs.msg import JointState

    node, proc, pose_pub, state_pub, got = node_io
    lim = load_baxter(with_collision=False).limits.subset(ARM_JOINTS)
    good = np.clip(np.linspace(-0.3, 0.3, 14), lim.lower, lim.upper)
    bad = good.copy()
    bad[ARM_JOINTS.index("right_e1")] = math.nan
    for q in (good, bad):
        for _ in range(3):
            state_pub.publish(JointState(name=list(ARM_JOINTS), position=q.tolist()))
            spin_until(node, lambda: False, 0.05)
    t_sent = time.monotonic()
    pose_pub.publish(pose_sequence_to_msg(_poses(8)))
    assert spin_until(node, lambda: got["traj"] and got["status"], 20), proc.output()
    st = got["status"][-1]
    assert st["stage"] == "retargeted", st
    assert "non-finite positions (right_e1): planned from the last good one" in st["_msg"], st
    np.testing.assert_allclose(msg_to_trajectory(got["traj"][-1]).positions[0], good, atol=1e-9)
    # the latency path's timestamps: this process's clock is the node's (CLOCK_MONOTONIC)
    from t2a_ros.interface import HANDED_KEY, RECEIVED_KEY

    assert t_sent < float(st[RECEIVED_KEY]) <= float(st[HANDED_KEY]) < time.monotonic(), st
