"""The ``t2a_retarget`` node: generated pose sequences to Baxter joint trajectories.

Subscribes ``/t2a/pose_sequence`` (std_msgs/Float32MultiArray, layout in
../shared/INTERFACES.md) and ``/baxter/joint_states`` (sensor_msgs/JointState); publishes
``/baxter/joint_trajectory`` (trajectory_msgs/JointTrajectory, URDF joint names, zero
header stamp = start now) starting from the latest joint state, and a ``/t2a/status``
message per request: stage ``retargeted``, or ``rejected`` with the reason when the
input is bad (nothing is published then). All logic lives in
:class:`baxter_sim.retarget.Retargeter`; this node only converts messages.

``python -m t2a_ros.retarget_node``
"""

from __future__ import annotations

import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray
from trajectory_msgs.msg import JointTrajectory

from baxter_sim.retarget import RetargetConfig, Retargeter
from t2a_ros.convert import msg_to_pose_sequence, trajectory_to_msg
from t2a_ros.run import spin_node
from t2a_ros.status import StatusReporter

POSE_TOPIC = "/t2a/pose_sequence"
JOINT_STATE_TOPIC = "/baxter/joint_states"
TRAJECTORY_TOPIC = "/baxter/joint_trajectory"
RELIABLE_10 = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: best effort accepts both reliable and best-effort joint-state publishers
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)


class RetargetNode(Node):
    def __init__(self):
        super().__init__("t2a_retarget")
        self.declare_parameter("velocity_safety", 0.9)
        self.declare_parameter("acceleration_limit", 4.0)  # rad/s^2
        cfg = RetargetConfig(
            velocity_safety=float(self.get_parameter("velocity_safety").value),
            acceleration_limit=float(self.get_parameter("acceleration_limit").value),
        )
        self.retargeter = Retargeter(config=cfg)
        self.status = StatusReporter(self)
        self.latest_state: dict[str, float] | None = None
        self.pub = self.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, RELIABLE_10)
        self.create_subscription(JointState, JOINT_STATE_TOPIC, self.on_joint_state, STATE_QOS)
        self.create_subscription(Float32MultiArray, POSE_TOPIC, self.on_pose_sequence, RELIABLE_10)
        self.get_logger().info(f"ready: {POSE_TOPIC} -> {TRAJECTORY_TOPIC}")

    def on_joint_state(self, msg: JointState) -> None:
        if len(msg.position) == len(msg.name):
            self.latest_state = dict(zip(msg.name, msg.position))

    def _start(self):
        state = self.latest_state
        if state is None or any(n not in state for n in self.retargeter.joint_names):
            return None
        return state

    def on_pose_sequence(self, msg: Float32MultiArray) -> None:
        try:
            poses = msg_to_pose_sequence(msg)
            start = self._start()
            t0 = time.perf_counter()
            traj = self.retargeter.retarget(poses, start=start)
            ms = (time.perf_counter() - t0) * 1e3
        except ValueError as exc:
            self.get_logger().error(f"rejected pose sequence: {exc}")
            self.status.report("rejected", f"bad pose sequence: {exc}", reason=str(exc))
            return
        self.pub.publish(trajectory_to_msg(traj))
        info = traj.info
        note = "" if start is not None else " (no joint state yet: starts at the first frame)"
        if info["blend_route"] not in ("direct", "direct, in collision"):
            note += f" (blend {info['blend_route']}: the straight path from the start collides)"
        elif info["blend_route"] == "direct, in collision":
            note += " (WARNING: the blend from the current pose passes within the collision margin)"
        self.status.report(
            "retargeted",
            f"{len(poses)} frames -> {len(traj)} points, {traj.duration:.2f} s "
            f"(slow-down x{info['slowdown']:.2f}) in {ms:.1f} ms{note}",
            level=DiagnosticStatus.WARN if info["blend_route"] == "direct, in collision" else None,
            frames=len(poses), points=len(traj), duration_s=f"{traj.duration:.3f}",
            slowdown=f"{info['slowdown']:.3f}", repaired_frames=len(info["repaired_frames"]),
            unrepaired_frames=len(info["unrepaired_frames"]), blend_route=info["blend_route"],
        )


def main(args=None):
    return spin_node(RetargetNode, args)


if __name__ == "__main__":
    sys.exit(main())
