"""t2a_interfaces/action/Perform on t2a_language: a real rclpy ActionClient against the three suite nodes
run as ``python -m`` processes (the shipped GAN, real pybullet, real DDS), one suite for the module; and
``say`` sending its sentence as a Perform goal."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
Perform = pytest.importorskip("t2a_interfaces.action", reason="t2a_interfaces is not built: run t2a-build-interfaces"
                              ).Perform
from action_msgs.msg import GoalStatus  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from conftest import REPO, NodeProcess, stop_all  # noqa: E402
from t2a_ros.interface import JOINT_STATES_TOPIC, PERFORM_ACTION  # noqa: E402

pytestmark = pytest.mark.ros
NODES = ("t2a_ros.bridge_node", "t2a_ros.retarget_node", "t2a_ros.language_node")
PIPELINE = ["accepted", "generated", "retargeted", "executing", "done"]


class Client:
    def __init__(self):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("test_perform_client")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.client = ActionClient(self.node, Perform, PERFORM_ACTION)
        self.states: list[tuple[float, np.ndarray]] = []
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, 100)

    def _on_state(self, msg):
        self.states.append((time.monotonic(), np.array(msg.position)))
        del self.states[:-500]

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def send(self, sentence: str, seed: int = -1):
        feedback = []
        fut = self.client.send_goal_async(Perform.Goal(sentence=sentence, seed=seed),
                                          feedback_callback=lambda m: feedback.append((time.monotonic(), m.feedback)))
        assert self.spin_until(fut.done, 10.0) and fut.result().accepted
        return fut.result(), feedback

    def result(self, handle, timeout: float = 60.0):
        fut = handle.get_result_async()
        assert self.spin_until(fut.done, timeout), "no result"
        return fut.result().status, fut.result().result

    def still(self, seconds: float = 0.5) -> float:
        """The largest joint motion over the next ``seconds`` s, rad."""
        t0 = time.monotonic()
        self.spin_until(lambda: False, seconds)
        q = np.array([q for t, q in self.states if t >= t0])
        return float(np.max(np.ptp(q, axis=0)))


@pytest.fixture(scope="module")
def suite(tmp_path_factory, _rclpy_session):
    logs = tmp_path_factory.mktemp("perform")
    procs = [NodeProcess(m, [], logs / f"{m.split('.')[1]}.log") for m in NODES]
    c = Client()
    try:
        ok = c.spin_until(lambda: (c.client.server_is_ready() and len(c.states) > 10
                                   and c.node.count_subscribers("/t2a/pose_sequence") >= 1
                                   and c.node.count_subscribers("/baxter/joint_trajectory") >= 1)
                          or not all(p.alive() for p in procs), 90.0)
        assert ok and all(p.alive() for p in procs), "suite did not come up:\n" + "\n".join(
            p.output()[-3000:] for p in procs)
        # the retarget and bridge nodes are matched once the language node has seen them: a first
        # request goes end to end (it also warms the caches)
        handle, _ = c.send("a man is waving his hand", seed=1)
        status, res = c.result(handle, 90.0)
        assert status == GoalStatus.STATUS_SUCCEEDED, (res, [p.output()[-2000:] for p in procs])
        yield c
    finally:
        c.node.destroy_node()
        stop_all(procs)


def test_a_sentence_goal_goes_through_the_stages_in_order_and_succeeds(suite):
    c = suite
    suite.spin_until(lambda: False, 0.5)
    handle, feedback = c.send("a woman drinks a coffee", seed=0)
    status, res = c.result(handle)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.success, res
    assert res.request and res.duration > 1.0 and res.slowdown >= 1.0, res
    stages = [fb.stage for _, fb in feedback]
    seen = [s for i, s in enumerate(stages) if i == 0 or s != stages[i - 1]]
    assert seen == sorted(seen, key=PIPELINE.index) and {"executing", "done"} <= set(seen), seen
    assert all(fb.request == res.request for _, fb in feedback)
    progress = [fb.progress for _, fb in feedback]
    assert progress == sorted(progress) and progress[-1] == pytest.approx(1.0), progress
    executing = [fb.progress for _, fb in feedback if fb.stage == "executing"]
    assert len(executing) >= 5 and executing[-1] > 0.8, executing  # progress while the robot moves


def test_a_canceled_goal_stops_the_robot_where_it_is(suite):
    c = suite
    c.spin_until(lambda: False, 0.5)
    handle, feedback = c.send("a girl is dancing to the hip hop beat", seed=2)
    assert c.spin_until(lambda: any(fb.stage == "executing" for _, fb in feedback), 30.0), feedback
    moving = c.still(0.4)
    q_cancel = c.states[-1][1]
    cancel = handle.cancel_goal_async()
    assert c.spin_until(cancel.done, 5.0) and cancel.result().goals_canceling
    status, res = c.result(handle, 10.0)
    assert status == GoalStatus.STATUS_CANCELED and not res.success, res
    assert "holds" in res.message, res.message
    # the hold's 0.1 s stop, then the joints settle on it (in sim time: on a loaded machine the sim runs
    # behind the wall clock); a trajectory that went on would keep the dance moving through all 3 s
    t_end = time.monotonic() + 3.0
    held = c.still(0.5)
    while held >= 2e-3 and time.monotonic() < t_end:
        held = c.still(0.5)
    q_held = c.states[-1][1]
    away = float(np.abs(q_held - q_cancel).max())  # where it stopped, from where it was at the cancel
    print(f"\nmoved {moving:.3f} rad in 0.4 s before the cancel; then {held:.1e} rad in 0.5 s, {away:.3f} rad from "
          f"where it was at the cancel")
    assert moving > 0.02 and held < 2e-3 and away < 0.5, (moving, held, away)


def test_say_sends_its_sentence_as_a_perform_goal(suite):
    out = subprocess.run([sys.executable, "-m", "t2a_ros.say", "a man is waving his hand", "--seed", "3",
                          "--timeout", "60"], capture_output=True, text=True, timeout=120, cwd=str(REPO))
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"sent as a goal of {PERFORM_ACTION}" in out.stdout and "done" in out.stdout, out.stdout
