"""control_msgs/action/FollowJointTrajectory on baxter_bridge: a real rclpy ActionClient against the node
run as ``python -m t2a_ros.bridge_node`` (real pybullet, real DDS), one bridge for the whole module."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
FJT = pytest.importorskip("control_msgs.action", reason="control_msgs is not built: run t2a-build-interfaces"
                          ).FollowJointTrajectory
from action_msgs.msg import GoalStatus  # noqa: E402
from builtin_interfaces.msg import Duration  # noqa: E402
from control_msgs.msg import JointTolerance  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from conftest import NodeProcess  # noqa: E402
from t2a_ros.interface import FOLLOW_JOINT_TRAJECTORY_ACTION, JOINT_STATES_TOPIC, TRAJECTORY_TOPIC  # noqa: E402

R = FJT.Result


def _dur(t: float) -> Duration:
    ns = int(round(t * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class Client:
    """An rclpy node with a FollowJointTrajectory client, a joint-state reader and a trajectory writer."""

    def __init__(self):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self.node = Node("test_follow_action_client")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.client = ActionClient(self.node, FJT, FOLLOW_JOINT_TRAJECTORY_ACTION)
        self.pub = self.node.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, 10)
        self.state: JointState | None = None
        self.states: list[tuple[float, JointState]] = []
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, 100)

    def _on_state(self, msg):
        self.state = msg
        self.states.append((time.monotonic(), msg))
        del self.states[:-300]

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.ex.spin_once(timeout_sec=0.01)
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def positions(self, names) -> np.ndarray:
        m = self.state
        return np.array([m.position[list(m.name).index(n)] for n in names])

    @staticmethod
    def trajectory(names, points, stamp=None) -> JointTrajectory:
        """points: (time_from_start s, positions, velocities or [])."""
        msg = JointTrajectory(joint_names=list(names))
        if stamp is not None:
            msg.header.stamp = stamp
        msg.points = [JointTrajectoryPoint(positions=[float(x) for x in q], velocities=[float(x) for x in v],
                                           time_from_start=_dur(t)) for t, q, v in points]
        return msg

    def send(self, traj: JointTrajectory, **goal_fields) -> "Goal":
        goal = FJT.Goal(trajectory=traj, **goal_fields)
        g = Goal(time.monotonic())
        fut = self.client.send_goal_async(goal, feedback_callback=g.on_feedback)
        assert self.spin_until(fut.done, 10.0), "no goal response"
        g.handle = fut.result()
        assert g.handle.accepted
        g.result_future = g.handle.get_result_async()
        return g

    def result(self, g: "Goal", timeout: float = 10.0):
        assert self.spin_until(g.result_future.done, timeout), "no result"
        g.t_result = time.monotonic()
        res = g.result_future.result()
        return res.status, res.result


class Goal:
    def __init__(self, t_sent: float):
        self.t_sent = t_sent
        self.feedback: list[tuple[float, object]] = []
        self.handle = self.result_future = None
        self.t_result = None

    def on_feedback(self, msg):
        self.feedback.append((time.monotonic(), msg.feedback))


@pytest.fixture(scope="module")
def bridge(tmp_path_factory, _rclpy_session):
    log = tmp_path_factory.mktemp("follow") / "bridge.log"
    proc = NodeProcess("t2a_ros.bridge_node", ["--ros-args", "-p", "start_pose:=neutral"], log)
    c = Client()
    ok = c.spin_until(lambda: (c.state is not None and c.client.server_is_ready()) or not proc.alive(), 30.0)
    assert ok and proc.alive(), "bridge did not come up with its action:\n" + proc.output()
    yield c, proc
    c.node.destroy_node()
    assert proc.stop() == 0, proc.output()


def test_a_goal_gives_feedback_then_succeeds_at_its_goal(bridge):
    c, proc = bridge
    names = ["right_s0", "right_e1"]
    q0 = c.positions(names)
    goal = q0 + np.array([-0.3, 0.3])
    g = c.send(c.trajectory(names, [(0.5, (q0 + goal) / 2, []), (1.0, goal, [])]))
    status, res = c.result(g)
    assert status == GoalStatus.STATUS_SUCCEEDED and res.error_code == R.SUCCESSFUL, res.error_string
    times = np.array([t for t, _ in g.feedback])
    assert len(times) >= 18, f"{len(times)} feedback messages in a 1 s goal"
    assert 1.0 / np.median(np.diff(times)) >= 20.0
    fb = g.feedback[len(g.feedback) // 2][1]
    assert list(fb.joint_names) == names
    des, act, err = (np.array(p.positions) for p in (fb.desired, fb.actual, fb.error))
    np.testing.assert_allclose(err, des - act, atol=1e-12)
    assert np.all(np.abs(err) < 0.02) and np.any(np.abs(des - q0) > 0.05)  # moving, and tracked
    c.spin_for(0.1)
    np.testing.assert_allclose(c.positions(names), goal, atol=0.01)


def test_invalid_goals_end_with_their_error_codes_and_the_robot_holds(bridge):
    c, proc = bridge
    before = c.positions(["right_s0", "left_s1"])
    s0 = float(before[0])
    now = c.node.get_clock().now().nanoseconds * 1e-9
    old = rclpy.time.Time(seconds=now - 100.0).to_msg()
    cases = [
        (c.trajectory(["right_s0", "right_elbow"], [(1.0, [s0, 0.2], [])]), {}, R.INVALID_JOINTS, "unknown joint"),
        (c.trajectory(["right_s0", "right_s0"], [(1.0, [s0, s0], [])]), {}, R.INVALID_JOINTS, "duplicate"),
        (c.trajectory(["left_s1"], [(1.0, [-2.5], [])]), {}, R.INVALID_GOAL, "outside its URDF limits"),
        (c.trajectory(["right_s0"], [(0.05, [s0 + 1.0], [])]), {}, R.INVALID_GOAL, "the first point is a jump"),
        (c.trajectory(["right_s0"], [(1.0, [s0], [])], stamp=old), {}, R.OLD_HEADER_TIMESTAMP, "ended before"),
        (c.trajectory(["right_s0"], [(1.0, [s0], [])]),
         {"path_tolerance": [JointTolerance(name="right_s0", position=-2.0)]}, R.INVALID_GOAL, "-2"),
        (c.trajectory(["right_s0"], [(1.0, [s0], [])]),
         {"goal_tolerance": [JointTolerance(name="left_elbow", position=0.1)]}, R.INVALID_GOAL, "left_elbow"),
    ]
    for traj, extra, code, words in cases:
        status, res = c.result(c.send(traj, **extra))
        assert status == GoalStatus.STATUS_ABORTED and res.error_code == code, (words, res)
        assert words in res.error_string, (words, res.error_string)
    assert proc.alive(), proc.output()
    np.testing.assert_allclose(c.positions(["right_s0", "left_s1"]), before, atol=1e-3)


def test_a_cancel_mid_motion_holds_the_robot_where_it_is(bridge):
    c, proc = bridge
    names = ["right_w0"]
    q0 = c.positions(names)
    g = c.send(c.trajectory(names, [(2.0, q0 + 1.0, [])]))
    c.spin_until(lambda: len(g.feedback) > 0, 5.0)
    c.spin_for(0.5)
    cancel = g.handle.cancel_goal_async()
    assert c.spin_until(cancel.done, 5.0)
    at_cancel = c.positions(names)
    status, res = c.result(g)
    assert status == GoalStatus.STATUS_CANCELED, res
    assert 0.1 < abs(at_cancel[0] - q0[0]) < 0.9, "canceled mid-motion"
    c.spin_for(0.5)
    held = np.array([m.position[list(m.name).index("right_w0")] for t, m in c.states[-40:]])
    assert np.ptp(held) < 1e-3 and abs(held[-1] - at_cancel[0]) < 0.02, (held[-1], at_cancel)


def test_a_newer_goal_or_a_topic_trajectory_preempts_the_running_goal(bridge):
    c, proc = bridge
    names = ["left_w0"]
    q0 = c.positions(names)
    first = c.send(c.trajectory(names, [(2.0, q0 + 0.8, [])]))
    c.spin_until(lambda: len(first.feedback) > 5, 5.0)
    second = c.send(c.trajectory(names, [(0.5, q0, [])]))
    status, res = c.result(first)
    assert status == GoalStatus.STATUS_ABORTED and "newer goal" in res.error_string, res
    status, res = c.result(second)
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    third = c.send(c.trajectory(names, [(2.0, q0 + 0.8, [])]))
    c.spin_until(lambda: len(third.feedback) > 5, 5.0)
    c.pub.publish(c.trajectory(names, [(0.5, q0, [])]))
    status, res = c.result(third)
    assert status == GoalStatus.STATUS_ABORTED and TRAJECTORY_TOPIC in res.error_string, res
    c.spin_for(0.8)
    np.testing.assert_allclose(c.positions(names), q0, atol=0.01)


def test_tracking_outside_the_goals_tolerances_violates_them(bridge):
    c, proc = bridge
    names = ["right_e0"]
    q0 = c.positions(names)
    # the simulated motor tracks to about 1e-4 rad: a 1e-6 rad path tolerance fails, 0 keeps the default elsewhere
    g = c.send(c.trajectory(names, [(1.0, q0 + 0.3, [])]),
               path_tolerance=[JointTolerance(name="right_e0", position=1e-6)])
    status, res = c.result(g)
    assert status == GoalStatus.STATUS_ABORTED and res.error_code == R.PATH_TOLERANCE_VIOLATED, res
    assert "right_e0" in res.error_string and "path tolerance" in res.error_string
    c.spin_for(0.3)
    q1 = c.positions(names)
    g = c.send(c.trajectory(names, [(0.3, q1 + 0.05, [])]), goal_time_tolerance=_dur(0.05),
               goal_tolerance=[JointTolerance(name="right_e0", position=1e-9)])
    status, res = c.result(g)
    assert status == GoalStatus.STATUS_ABORTED and res.error_code == R.GOAL_TOLERANCE_VIOLATED, res
    assert "right_e0" in res.error_string and "goal tolerance" in res.error_string
    # -1 removes a tolerance: the same goal succeeds
    g = c.send(c.trajectory(names, [(0.3, q1, [])]), goal_tolerance=[JointTolerance(name="right_e0", position=-1.0)])
    status, res = c.result(g)
    assert status == GoalStatus.STATUS_SUCCEEDED, res
    assert math.isfinite(c.positions(names)[0])
