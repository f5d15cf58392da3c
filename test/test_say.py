"""``t2a_ros.say``'s follower over real DDS, with the three suite nodes' status writers
played by nodes of this process (same names, same StatusReporter), so that the order in
which their statuses arrive can be chosen: DDS orders the messages of one writer only."""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from t2a_ros.interface import BRIDGE_NODE, LANGUAGE_NODE, RETARGET_NODE  # noqa: E402
from t2a_ros.say import EXIT_DONE, EXIT_UNFINISHED, SentenceFollower  # noqa: E402
from t2a_ros.status import StatusReporter  # noqa: E402

pytestmark = pytest.mark.ros

JOINTS = ["left_s0", "left_s1", "right_s0", "right_s1"]


class Writers:
    """t2a_language, t2a_retarget and baxter_bridge status writers plus joint states."""

    def __init__(self, names=(LANGUAGE_NODE, RETARGET_NODE, BRIDGE_NODE)):
        self.nodes = {n: Node(n) for n in names}
        self.status = {n: StatusReporter(node) for n, node in self.nodes.items()}
        self.sentences = self.nodes["t2a_language"].create_subscription(String, "/t2a/sentence", lambda m: None, 10)
        self.states = self.nodes["baxter_bridge"].create_publisher(JointState, "/baxter/joint_states", 10)
        self.ex = SingleThreadedExecutor()
        for node in self.nodes.values():
            self.ex.add_node(node)

    def joint_state(self, q) -> None:
        self.states.publish(JointState(name=JOINTS, position=[float(x) for x in q], velocity=[0.0] * len(JOINTS)))

    def report(self, node: str, stage: str, message: str, **values) -> None:
        self.status[node].report(stage, message, **values)
        time.sleep(0.05)  # arrive in this order (one reader, several writers)

    def close(self) -> None:
        for node in self.nodes.values():
            self.ex.remove_node(node)
            node.destroy_node()


@pytest.fixture
def writers(_rclpy_session):
    w = Writers()
    yield w
    w.close()


def _ready(follower: SentenceFollower, writers: Writers) -> None:
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        writers.joint_state(np.zeros(len(JOINTS)))
        if follower.spin_until(lambda: follower.wait_ready(0.0) is None, 0.1):
            return
    raise AssertionError(f"the follower is not ready: {follower.wait_ready(0.0)}")


def _play(writers: Writers, sentence: str, downstream_first: bool, request: str = "r1") -> None:
    """One sentence's statuses, the retarget and bridge ones before or after the language node's;
    statuses of another request (another sentence in flight) in between are ignored."""
    language = [("accepted", "generating an action"), ("generated", "generated 32 frames")]
    downstream = [("t2a_retarget", "retargeted", "32 frames -> 41 points, 4.00 s (slow-down x1.25)",
                   {"frames": 32, "duration_s": "4.000", "slowdown": "1.250"}),
                  ("baxter_bridge", "executing", "executing trajectory 7: 41 points, 4.00 s", {"trajectory": "7"})]
    other = dict(request="r0", sentence="another sentence")
    writers.report("t2a_retarget", "retargeted", "of another request", **other)
    writers.report("baxter_bridge", "executing", "executing trajectory 6", trajectory="6", **other)
    if not downstream_first:
        for stage, msg in language:
            writers.report("t2a_language", stage, msg, sentence=sentence, request=request)
    for node, stage, msg, values in downstream:
        writers.report(node, stage, msg, request=request, sentence=sentence, **values)
    writers.report("baxter_bridge", "done", "trajectory 6 done", trajectory="6", outcome="succeeded", **other)
    for k in range(5):  # the robot moves
        writers.joint_state([0.1 * (k + 1), 0.0, -0.05 * (k + 1), 0.0])
    if downstream_first:
        for stage, msg in language:
            writers.report("t2a_language", stage, msg, sentence=sentence, request=request)
    writers.report("baxter_bridge", "done", "trajectory 7 done", trajectory="7", outcome="succeeded",
                   rms_error="0.001", max_error="0.002", request=request, sentence=sentence)


@pytest.mark.parametrize("downstream_first", [False, True], ids=["in order", "language statuses late"])
def test_follower_attributes_statuses_whatever_their_arrival_order(writers, downstream_first):
    follower = SentenceFollower(name=f"test_say_follower_{int(downstream_first)}")
    try:
        _ready(follower, writers)
        o = follower.send("a man waves his hand")
        _play(writers, "a man waves his hand", downstream_first)
        lines = []
        follower.follow(o, timeout=5.0, progress=lines.append)
        assert o.code == EXIT_DONE, (o.reason, [(e.node, e.stage) for e in o.events])
        assert list(o.stages) == ["accepted", "generated", "retargeted", "executing", "done"], o.stages
        printed = [line.split("] ", 1)[1].split(" ")[0] for line in lines if "moving:" not in line]
        assert printed == ["accepted", "generated", "retargeted", "executing", "done"], lines
        assert o.request == "r1" and o.trajectory_id == "7" and o.retarget["slowdown"] == "1.250"
        assert [n for n, _ in o.moved()] == ["left_s0", "right_s0"]
        assert "slow-down x1.25" in o.summary() and "joints moved (2" in o.summary()
    finally:
        follower.close()


def test_follower_ignores_a_bridge_done_of_another_request(writers):
    follower = SentenceFollower(name="test_say_follower_other")
    try:
        _ready(follower, writers)
        o = follower.send("a man waves his hand")
        ours = dict(request="r8", sentence="a man waves his hand")
        writers.report("t2a_language", "accepted", "generating", **ours)
        writers.report("t2a_language", "generated", "generated", **ours)
        writers.report("t2a_retarget", "retargeted", "retargeted", **ours)
        writers.report("baxter_bridge", "executing", "executing trajectory 8", trajectory="8", **ours)
        writers.joint_state([0.2, 0.0, 0.0, 0.0])
        writers.report("baxter_bridge", "done", "trajectory 3 done", trajectory="3", outcome="succeeded",
                       request="r3", sentence="a man waves his hand")
        follower.follow(o, timeout=1.5)
        assert o.code == EXIT_UNFINISHED and "done" not in o.stages, (o.code, o.reason, o.stages)
    finally:
        follower.close()


def test_follower_waits_for_each_suite_node_by_name_not_for_a_count(_rclpy_session):
    """Three status writers are not the suite when one is another tool and t2a_retarget is missing."""
    writers = Writers((LANGUAGE_NODE, "t2a_some_tool", BRIDGE_NODE))
    follower = SentenceFollower(name="test_say_follower_names")
    late = None
    try:
        deadline = time.monotonic() + 20
        while not (follower.pub.get_subscription_count() > 0 and follower.last is not None
                   and follower.status_sub.get_publisher_count() >= 3) and time.monotonic() < deadline:
            writers.joint_state(np.zeros(len(JOINTS)))
            follower.spin_until(lambda: False, 0.1)
        assert follower.status_sub.get_publisher_count() >= 3  # what counting writers took for a suite
        problem = follower.wait_ready(0.0)
        assert problem is not None and RETARGET_NODE in problem, problem
        late = Node(RETARGET_NODE)
        StatusReporter(late)
        _ready(follower, writers)
    finally:
        follower.close()
        writers.close()
        if late is not None:
            late.destroy_node()
