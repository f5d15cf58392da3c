"""The ``t2a_retarget`` node: generated pose sequences to Baxter joint trajectories.

Subscribes ``/t2a/pose_sequence`` (std_msgs/Float32MultiArray, layout in
:mod:`t2a_ros.convert`) and ``/baxter/joint_states`` (sensor_msgs/JointState; read once a request, from the reader's history, not
by the executor: :class:`t2a_ros.run.ReadOnDemand`); publishes
``/baxter/joint_trajectory`` (trajectory_msgs/JointTrajectory, URDF joint names, zero
header stamp = start now) starting from the latest joint state, and a ``/t2a/status``
message per request: stage ``retargeted``, or ``rejected`` with the reason when the
input is bad (nothing is published then). All logic lives in
:class:`baxter_sim.retarget.Retargeter`; this node only converts messages.

Requests: the request id comes with the pose sequence (third ``layout.dim``, label
``request:<id>``) and leaves in the trajectory's ``header.frame_id`` (``request:<id>``); every
status carries it and the sentence (learnt from the language node's statuses,
:class:`t2a_ros.status.SentenceBook`). The retargeting runs on a thread of its own (:class:`t2a_ros.run.LatestWork`), so the pose
reader (:data:`t2a_ros.interface.REQUEST_READER_QOS`) takes every pose sequence at once while a
retargeting runs; the node keeps one pending pose sequence and a newer one replaces it (the older is
reported ``superseded``). With no ``baxter_bridge`` subscribed to the trajectory topic, a
published trajectory is reported ``failed`` ("no baxter_bridge node is running").

``python -m t2a_ros.retarget_node`` (or the console script ``t2a_retarget``)
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32MultiArray
from trajectory_msgs.msg import JointTrajectory

from baxter_sim.retarget import (ACCELERATION_LIMIT_RANGE, VELOCITY_SAFETY_RANGE, BlendRoute, RetargetConfig,
                                 Retargeter, check_limits)
from t2a_model.pose import NUM_BONES, NUM_FRAMES
from t2a_ros.convert import msg_to_pose_sequence, pose_sequence_request, trajectory_to_msg
from t2a_ros.interface import (BRIDGE_NODE, HANDED_KEY, JOINT_STATES_LATEST_QOS, JOINT_STATES_TOPIC, POSE_TOPIC, RELIABLE_QOS,
                               RECEIVED_KEY, REQUEST_READER_QOS, RETARGET_NODE, SENTENCE_WAIT_S, TRAJECTORY_TOPIC)
from t2a_ros.run import LatestWork, ReadOnDemand, spin_node, subscribes, take_all
from t2a_ros.status import SentenceBook, StatusReporter, SupersededReports

_DETOUR = ": the straight path from the start collides)"
#: the "retargeted" status message's note on how the trajectory leaves the robot's state
BLEND_NOTES = {
    BlendRoute.NONE: " (no joint state yet: starts at the first frame)",
    BlendRoute.AT_FIRST_FRAME: " (the robot stands at the first frame: no blend)",
    BlendRoute.DIRECT: "",
    BlendRoute.PLANNED: f" (blend {BlendRoute.PLANNED.value}{_DETOUR}",
    BlendRoute.IN_COLLISION: " (WARNING: no free blend from the current pose was found: the straight path passes "
                             "within the collision margin)",
}


#: why the node refuses ``use_sim_time`` true (at start-up: exit 2; at run time: refused)
USE_SIM_TIME_REASON = ("t2a_retarget keeps no time: its trajectories carry a zero stamp (start on arrival) and "
                       "times from their start, so a simulated clock would change nothing; the bridge's "
                       "sim_time:=true runs the suite on simulated time")


def _float_param(description: str, bounds: tuple[float, float]) -> ParameterDescriptor:
    lo, hi = bounds
    return ParameterDescriptor(description=f"{description} ({lo} to {hi})",
                               floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


class RetargetNode(Node):
    def __init__(self):
        super().__init__(RETARGET_NODE)
        # both take effect from the next request on when set at run time (``ros2 param set``);
        # a value outside its range, or NaN, is refused with a reason, at start-up with exit code 2
        try:
            self.declare_parameter("velocity_safety", 0.9, _float_param(
                "fraction of each joint's URDF velocity limit the time scaling may use", VELOCITY_SAFETY_RANGE))
            self.declare_parameter("acceleration_limit", 4.0, _float_param(
                "joint acceleration limit of the time scaling, rad/s^2", ACCELERATION_LIMIT_RANGE))
            vs, acc = self.get_parameter("velocity_safety").value, self.get_parameter("acceleration_limit").value
            check_limits(vs, acc)
            if self.get_parameter("use_sim_time").value:
                raise ValueError(f"use_sim_time:=true: {USE_SIM_TIME_REASON}")
            cfg = RetargetConfig(velocity_safety=float(vs), acceleration_limit=float(acc))
        except (InvalidParameterValueException, InvalidParameterTypeException, ValueError) as exc:
            self.get_logger().fatal(f"bad parameter: {exc}")
            raise SystemExit(2)
        self.retargeter = Retargeter(config=cfg)
        self._warm_up()
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.status = StatusReporter(self)
        self.latest_state: dict[str, float] | None = None  #: the latest joint state with finite positions
        #: the joints of the latest joint state that were not finite ("" when it was good): planned from the last good
        self.bad_state = ""
        self.pub = self.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, RELIABLE_QOS)
        # the retargeting runs on a thread of its own: the executor goes on reading joint states,
        # statuses and newer pose sequences meanwhile
        self.work = LatestWork(self.on_pose_sequence, self.get_logger(), name="retargeting")
        self.superseded = SupersededReports(self.status, before="retargeted")
        self.sentences = SentenceBook(self)
        # said before the readers exist, which make the bring-up count the node as up: its log shows it by then
        self.get_logger().info(f"ready: {POSE_TOPIC} -> {TRAJECTORY_TOPIC}")
        # read once a request, on the retargeting thread (the newest JOINT_STATES_LATEST_QOS.depth states)
        self.joint_states = self.create_subscription(JointState, JOINT_STATES_TOPIC, self.on_joint_state,
                                                     JOINT_STATES_LATEST_QOS, callback_group=ReadOnDemand())
        self.create_subscription(Float32MultiArray, POSE_TOPIC, self.on_pose_message, REQUEST_READER_QOS)

    def _warm_up(self) -> None:
        """One retargeting at start-up, of a random walk of the bones from the rest posture: the first call of
        each compiled function loads it from numba's cache, and the first request of a bring-up took 2-3x as
        long as the next ones (bench/bench_latency.py)."""
        rng = np.random.default_rng(0)
        v, poses = rng.normal(size=(NUM_BONES, 3)), []
        for _ in range(NUM_FRAMES):
            v = v + rng.normal(scale=0.2, size=v.shape)
            poses.append(np.concatenate([np.zeros(3), (v / np.linalg.norm(v, axis=1, keepdims=True)).ravel()]))
        t0 = time.perf_counter()
        self.retargeter.retarget_with_info(np.array(poses), start=self.retargeter.rest_posture)
        self.get_logger().debug(f"warm-up retargeting in {(time.perf_counter() - t0) * 1e3:.1f} ms")

    def on_set_parameters(self, params) -> SetParametersResult:
        values = {p.name: p.value for p in params}
        if values.get("use_sim_time"):
            return SetParametersResult(successful=False, reason=f"use_sim_time:=true refused: {USE_SIM_TIME_REASON}")
        vs = values.get("velocity_safety", self.retargeter.config.velocity_safety)
        acc = values.get("acceleration_limit", self.retargeter.config.acceleration_limit)
        if not set(values) & {"velocity_safety", "acceleration_limit"}:
            return SetParametersResult(successful=True)
        try:
            self.retargeter.set_limits(vs, acc)
        except (ValueError, TypeError) as exc:
            self.get_logger().error(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self.get_logger().info(f"time scaling now uses velocity_safety {vs}, acceleration_limit {acc} rad/s^2")
        return SetParametersResult(successful=True)

    def on_joint_state(self, msg: JointState) -> None:
        if len(msg.position) != len(msg.name):
            return
        bad = [n for n, q in zip(msg.name, msg.position) if not math.isfinite(q)]
        if bad:  # a broken (or spoofed) state is not planned from: the last good one is, and the status says so
            self.bad_state = ", ".join(bad[:3]) + (f" and {len(bad) - 3} more" if len(bad) > 3 else "")
            return
        self.latest_state, self.bad_state = dict(zip(msg.name, msg.position)), ""

    def _start(self):
        for msg in take_all(self.joint_states):
            self.on_joint_state(msg)
        state = self.latest_state
        if state is None or any(n not in state for n in self.retargeter.joint_names):
            return None
        return state

    def on_pose_message(self, msg: Float32MultiArray) -> None:
        old = self.work.put((msg, time.monotonic()))
        if old is not None:
            request = pose_sequence_request(old[0])
            self.superseded.add(request, self.sentences.sentence(request), pose_sequence_request(msg))

    def close(self) -> None:
        for part in ("work", "superseded"):
            if getattr(self, part, None) is not None:
                getattr(self, part).close()

    def bridge_running(self) -> bool:
        """A baxter_bridge subscribes to the trajectory topic (by name, in the ROS graph)."""
        return subscribes(self, BRIDGE_NODE, TRAJECTORY_TOPIC)

    def on_pose_sequence(self, item: tuple[Float32MultiArray, float]) -> None:
        """Retarget one pose sequence (the work thread): (message, time.monotonic() when it came)."""
        msg, received = item
        request = pose_sequence_request(msg)
        sentence = self.sentences.sentence(request, wait=SENTENCE_WAIT_S)
        try:
            poses = msg_to_pose_sequence(msg)
            start = self._start()
            bad_state = self.bad_state
            c0, t0 = time.thread_time(), time.perf_counter()
            res = self.retargeter.retarget_with_info(poses, start=start)
            ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        except ValueError as exc:
            self.get_logger().error(f"rejected pose sequence: {exc}")
            self.status.report("rejected", f"bad pose sequence: {exc}", reason=str(exc), request=request,
                               sentence=sentence)
            return
        except Exception as exc:  # not the message's fault: the request ends, the node goes on
            why = f"retargeting failed: {type(exc).__name__}: {exc}"
            self.status.report("failed", why, reason=why, request=request, sentence=sentence)
            return
        traj, route = res.trajectory, res.blend_route
        self.pub.publish(trajectory_to_msg(traj, request=request))
        handed = time.monotonic()
        state_note = ""
        if bad_state:
            state_note = (f"; the latest joint state had non-finite positions ({bad_state}): planned from the last "
                          f"good one" if start is not None else f"; the joint states had non-finite positions "
                          f"({bad_state}) and none was good: planned from the first frame")
        self.status.report(
            "retargeted",
            f"{len(poses)} frames -> {len(traj)} points, {traj.duration:.2f} s "
            f"(slow-down x{res.slowdown:.2f}) in {ms:.1f} ms{BLEND_NOTES[route]}{state_note}",
            level=DiagnosticStatus.WARN if route is BlendRoute.IN_COLLISION or bad_state else None, request=request,
            sentence=sentence,
            frames=len(poses), points=len(traj), duration_s=f"{traj.duration:.3f}",
            slowdown=f"{res.slowdown:.3f}", repaired_frames=len(res.repaired_frames),
            blend_route=route.value, retarget_ms=f"{ms:.2f}", retarget_cpu_ms=f"{cpu_ms:.2f}",
            **{RECEIVED_KEY: f"{received:.6f}", HANDED_KEY: f"{handed:.6f}"},
        )
        if not self.bridge_running():
            why = f"no {BRIDGE_NODE} node is running (nothing of that name subscribes to {TRAJECTORY_TOPIC})"
            self.status.report("failed", f"request failed: {why}", request=request, sentence=sentence, reason=why)


def main(args=None) -> int:
    return spin_node(RetargetNode, args, name=RETARGET_NODE)


if __name__ == "__main__":
    sys.exit(main())
