"""``python -m t2a_ros.record``: a real run recorded as MCAP and read back as a user would,
with the ``mcap`` reader and ``mcap_ros2``'s decoder (what Foxglove and rosbag2 read)."""

from __future__ import annotations

import collections
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float32MultiArray, String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from conftest import REPO, spin_until  # noqa: E402
from t2a_ros.status import STATUS_QOS, status_values  # noqa: E402
from test_e2e import need_model  # noqa: E402

#: the suite's interface (t2a_ros.interface) as a user sees it
TYPES = {
    "/t2a/sentence": "std_msgs/msg/String",
    "/t2a/pose_sequence": "std_msgs/msg/Float32MultiArray",
    "/t2a/skeleton": "visualization_msgs/msg/MarkerArray",
    "/t2a/status": "diagnostic_msgs/msg/DiagnosticStatus",
    "/baxter/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
    "/baxter/joint_states": "sensor_msgs/msg/JointState",
}
SENTENCE = "a man is waving his hand"
SAID = "a man raises both arms"  #: sent by say, in a process of its own


def read_mcap(path):
    """(header, summary, {topic: [(mcap Message, decoded message)]})."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header, summary = reader.get_header(), reader.get_summary()
        msgs = collections.defaultdict(list)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            msgs[channel.topic].append((message, decoded))
    return header, summary, msgs


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class Listener:
    """What the test itself hears of the run, to compare with the recording."""

    def __init__(self, node):
        self.node = node
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = node.create_publisher(String, "/t2a/sentence", reliable)
        self.got = collections.defaultdict(list)
        for topic, cls, qos in (("/t2a/pose_sequence", Float32MultiArray, reliable),
                                ("/t2a/skeleton", MarkerArray, reliable),
                                ("/t2a/status", DiagnosticStatus, STATUS_QOS),
                                ("/baxter/joint_trajectory", JointTrajectory, reliable),
                                ("/baxter/joint_states", JointState,
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT))):
            node.create_subscription(cls, topic, lambda m, t=topic: self.got[t].append(m), qos)

    def stage(self, node_name: str, stage: str) -> bool:
        return any(m.name == node_name and status_values(m).get("stage") == stage for m in self.got["/t2a/status"])

    def recorder_subscribed(self) -> bool:
        return all(any(i.node_name == "t2a_record" for i in self.node.get_subscriptions_info_by_topic(t))
                   for t in TYPES)


@pytest.mark.ros
@pytest.mark.slow
def test_record_a_real_run_and_read_it_back(launch, ros_node, tmp_path):
    need_model()
    from baxter_sim.robot import joint_limits

    t_start = time.monotonic()
    out = tmp_path / "run.mcap"
    nodes = {m: launch(f"t2a_ros.{m}") for m in ("bridge_node", "retarget_node", "language_node")}
    rec = launch("t2a_ros.record", str(out))
    probe = Listener(ros_node)

    def up():
        return (len(probe.got["/baxter/joint_states"]) > 10 and probe.pub.get_subscription_count() >= 2
                and ros_node.count_publishers("/t2a/status") >= 3 and "loaded" in nodes["language_node"].output()
                and "recording 6 topics" in rec.output() and probe.recorder_subscribed()
                # downstream too (retarget and recorder; bridge and recorder), as the test hears the graph
                and ros_node.count_subscribers("/t2a/pose_sequence") >= 2
                and ros_node.count_subscribers("/baxter/joint_trajectory") >= 2)

    ok = spin_until(ros_node, lambda: up() or not all(p.alive() for p in (*nodes.values(), rec)), 45)
    assert ok and rec.alive() and all(p.alive() for p in nodes.values()), "\n".join(
        f"--- {p.module}:\n{p.output()[-2000:]}" for p in (*nodes.values(), rec))
    spin_until(ros_node, lambda: False, 0.5)  # the recorder's readers matched to every writer
    wall0 = time.time_ns()

    def no_retarget() -> int:  # the language node's graph had not seen the retarget node yet (a young suite)
        return sum(m.name == "t2a_language" and "no t2a_retarget node is running" in status_values(m).get("reason", "")
                   for m in probe.got["/t2a/status"])

    sent = 0
    while sent < 5:  # sent again (each after a second) only while the language node says there is no retarget node
        probe.pub.publish(String(data=SENTENCE))
        sent += 1
        assert spin_until(ros_node, lambda: probe.stage("baxter_bridge", "done") or probe.stage("t2a_language", "rejected")
                          or no_retarget() >= sent, 40), \
            "no done status from the bridge:\n" + nodes["bridge_node"].output()[-2000:]
        if no_retarget() < sent:
            break
        spin_until(ros_node, lambda: False, 1.0)
    assert probe.stage("baxter_bridge", "done"), [status_values(m) for m in probe.got["/t2a/status"]]
    # say, a new process, publishes once every subscriber the graph lists is matched (the recorder too: the topic
    # is volatile, and say used to publish once the language node alone had matched: 1 of 2 sentences was lost)
    said = subprocess.run([sys.executable, "-m", "t2a_ros.say", SAID, "--timeout", "30", "-q"], capture_output=True,
                          text=True, timeout=60, cwd=str(REPO))
    assert said.returncode == 0, said.stdout + said.stderr
    spin_until(ros_node, lambda: False, 0.5)  # the last statuses and the robot at rest
    code = rec.stop(signal.SIGINT, timeout=15)
    wall1 = time.time_ns()
    printed = rec.log_path.read_text()
    assert code == 0, printed
    assert f"record: wrote {out}" in printed and "Traceback" not in printed, printed

    header, summary, msgs = read_mcap(out)
    assert header.profile == "ros2"
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(TYPES)
    for topic, type_name in TYPES.items():
        schema = summary.schemas[channels[topic].schema_id]
        assert (schema.name, schema.encoding, channels[topic].message_encoding) == (type_name, "ros2msg", "cdr")
        assert msgs[topic], f"nothing recorded on {topic}"
        assert summary.statistics.channel_message_counts[channels[topic].id] == len(msgs[topic])
        assert f"{topic}" in printed  # the summary names every topic

    # the values that were published
    # say's sentence: on the topic (after every listed subscriber, the recorder too, matched), or as a Perform goal
    # where the language node serves the action, whose request the recorded statuses carry
    recorded = [d.data for _, d in msgs["/t2a/sentence"]]
    assert recorded in ([SENTENCE] * sent + [SAID], [SENTENCE] * sent), recorded
    assert SAID in recorded or any(d.name == "t2a_language" and {kv.key: kv.value for kv in d.values}.get("sentence")
                                   == SAID for _, d in msgs["/t2a/status"]), recorded
    poses = next(d for _, d in msgs["/t2a/pose_sequence"])
    dims = [(d.label, d.size, d.stride) for d in poses.layout.dim]
    assert dims[:2] == [("frame", 32, 32 * 24), ("pose", 24, 24)], dims
    assert len(dims) == 3 and dims[2][0].startswith("request:") and dims[2][1:] == (1, 1), dims  # the request id
    assert len(poses.data) == 32 * 24
    heard = probe.got["/t2a/pose_sequence"][0]
    np.testing.assert_array_equal(np.asarray(poses.data, np.float32), np.asarray(heard.data, np.float32))
    def points(markers):  # the skeleton animates at 10 fps: frames by the stamp of their markers
        return [[(p.x, p.y, p.z) for p in m.points] for m in markers.markers]
    skeletons = {stamp_ns(d.markers[0].header.stamp): points(d) for _, d in msgs["/t2a/skeleton"]}
    heard = [(stamp_ns(m.markers[0].header.stamp), points(m)) for m in probe.got["/t2a/skeleton"]]
    assert heard and all(skeletons.get(s) == p for s, p in heard[:-2])  # the last ones may come after the stop
    traj = msgs["/baxter/joint_trajectory"][-1][1]
    heard = probe.got["/baxter/joint_trajectory"][-1]
    assert list(traj.joint_names) == list(heard.joint_names)
    assert len(traj.points) == len(heard.points)
    assert list(traj.points[-1].positions) == list(heard.points[-1].positions)
    statuses = collections.Counter((d.name, d.message, tuple((kv.key, kv.value) for kv in d.values))
                                   for _, d in msgs["/t2a/status"])
    assert statuses == collections.Counter((m.name, m.message, tuple((kv.key, kv.value) for kv in m.values))
                                           for m in probe.got["/t2a/status"])
    stages = {(d.name, {kv.key: kv.value for kv in d.values}["stage"]) for _, d in msgs["/t2a/status"]}
    assert {("t2a_language", "accepted"), ("t2a_language", "generated"), ("t2a_retarget", "retargeted"),
            ("baxter_bridge", "executing"), ("baxter_bridge", "done")} <= stages, stages

    # joint states: every one with baxter_sim's joint names, at 100 Hz, publish_time = header stamp
    states = msgs["/baxter/joint_states"]
    names = tuple(joint_limits().names)
    assert all(tuple(d.name) == names for _, d in states)
    assert all(m.publish_time == stamp_ns(d.header.stamp) for m, d in states)
    log_t = np.array([m.log_time for m, _ in states], dtype=np.int64)
    assert wall0 - 60e9 < log_t[0] and log_t[-1] < wall1  # receive times, ns since the epoch
    dt_log = float(np.median(np.diff(log_t))) / 1e6
    dt_stamp = float(np.median(np.diff([m.publish_time for m, _ in states]))) / 1e6
    span = (log_t[-1] - log_t[0]) / 1e9
    rate = (len(states) - 1) / span
    assert abs(dt_log - 10.0) < 2.0 and abs(dt_stamp - 10.0) < 1.0, (dt_log, dt_stamp)
    assert rate > 90.0, f"{len(states)} joint states in {span:.1f} s: {rate:.1f} Hz"
    by_stamp = {m.publish_time: np.asarray(d.position) for m, d in states}
    heard = [(stamp_ns(m.header.stamp), np.asarray(m.position)) for m in probe.got["/baxter/joint_states"]
             if log_t[0] <= stamp_ns(m.header.stamp) <= log_t[-1] - 100_000_000]
    found = [np.array_equal(by_stamp[s], q) for s, q in heard if s in by_stamp]
    assert len(found) > 0.95 * len(heard) and all(found), (len(found), len(heard))
    size = out.stat().st_size
    print(f"recorded {sum(len(v) for v in msgs.values())} messages, {len(states)} joint states over {span:.1f} s "
          f"({rate:.1f} Hz, median interval {dt_log:.2f} ms received, {dt_stamp:.2f} ms stamped), "
          f"{size / 1e6:.2f} MB; test {time.monotonic() - t_start:.0f} s")


@pytest.mark.ros
def _record(*args, timeout=30):
    return subprocess.run([sys.executable, "-m", "t2a_ros.record", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=str(REPO))


@pytest.mark.ros
def test_record_duration_stops_by_itself_and_finishes_the_file(tmp_path):
    out = tmp_path / "sub" / "empty.mcap"
    t = time.monotonic()
    r = _record(out, "--duration", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    assert time.monotonic() - t < 15
    header, summary, msgs = read_mcap(out)  # a complete file: summary, statistics, index
    assert {c.topic for c in summary.channels.values()} == set(TYPES)
    assert sorted(s.name for s in summary.schemas.values()) == sorted(TYPES.values())
    assert summary.statistics.message_count == sum(len(v) for v in msgs.values())


def test_record_refuses_an_unwritable_path_with_exit_2(tmp_path):
    afile = tmp_path / "afile"
    afile.write_text("x")
    for path, reason in ((afile / "x.mcap", "Not a directory"), (tmp_path, "Is a directory")):
        r = _record(path)
        assert r.returncode == 2, r.stdout + r.stderr
        assert f"cannot write {path}" in r.stderr and reason in r.stderr, r.stderr
        assert "Traceback" not in r.stderr


def test_schemas_are_rosbag2s_concatenated_msg_definitions():
    from mcap_ros2._dynamic import generate_dynamic

    from t2a_ros.record import msg_text, ros2msg_schema

    text = ros2msg_schema("sensor_msgs/msg/JointState")
    assert text.startswith(msg_text("sensor_msgs/msg/JointState"))
    sep = "\n" + "=" * 80 + "\n"
    assert text.count(sep + "MSG: std_msgs/Header\n") == 1 and text.count(sep + "MSG: builtin_interfaces/Time\n") == 1
    for name in TYPES.values():
        assert name in generate_dynamic(name, ros2msg_schema(name))  # mcap_ros2 parses each schema
