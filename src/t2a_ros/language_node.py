"""t2a_language: the Text2Action GAN on every sentence published on /t2a/sentence.

    python -m t2a_ros.language_node [--ros-args -p model:=gan -p seed:=-1 -p num_samples:=1]
    t2a_language [--ros-args ...]  (the same, as a console script; ros2 run t2a_baxter t2a_language under colcon)

Subscribes ``/t2a/sentence`` (std_msgs/String); publishes the generated action on
``/t2a/pose_sequence`` (std_msgs/Float32MultiArray, 32 x 24, 10 fps), the skeleton on
``/t2a/skeleton`` (visualization_msgs/MarkerArray, animated at 10 fps, frame ``base``) and
request states on ``/t2a/status``.

Requests: every sentence received gets a request id ``<start>-<k>`` (the node's start time in
Unix ms, hexadecimal, and a counter from 1; :mod:`t2a_ros.interface`), carried in each of its
statuses and in its pose sequence (third ``layout.dim``, label ``request:<id>``).

Load: the generation runs on a thread of its own (:class:`t2a_ros.run.LatestWork`), so the
executor takes every sentence at once even while a generation runs (its reader,
:data:`t2a_ros.interface.REQUEST_READER_QOS`, keeps all, so DDS holds a burst back instead of
dropping it); the node keeps one pending sentence and a newer one replaces it (the older is
reported ``superseded``, in batches when many are: :class:`t2a_ros.status.SupersededReports`),
so a flood never builds a backlog of robot motion: the newest sentence wins, and every sentence
received ends with exactly one final status.

With the generated ``t2a_interfaces`` (``t2a-build-interfaces``) it also serves ``/t2a/perform``
(t2a_interfaces/action/Perform, :mod:`t2a_ros.perform_action`): a goal's sentence becomes a request like a
message on the topic, with the goal's seed; its feedback follows the request's stages, canceling it stops
the robot. Without it the node logs that it runs on topics only.

A missing downstream node: right after ``generated``, when no ``t2a_retarget`` subscribes to
``/t2a/pose_sequence`` the request is reported ``failed`` ("no t2a_retarget node is running");
when one does but sends no status for the request within
:data:`t2a_ros.interface.DOWNSTREAM_TIMEOUT_S` s, ``failed`` too.
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import Point
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from std_msgs.msg import ColorRGBA, Float32MultiArray, String
from visualization_msgs.msg import Marker, MarkerArray

from t2a_model import DEFAULT_MODEL
from t2a_model.pose import BONES, pose_to_joints
from t2a_model.request import mostly_unfamiliar
from t2a_ros.actions import action_type
from t2a_ros.convert import pose_sequence_to_msg
from t2a_ros.interface import (BRIDGE_NODE, DOWNSTREAM_TIMEOUT_S, HANDED_KEY, LANGUAGE_NODE, MODEL_KEY, PERFORM_ACTION,
                               POSE_TOPIC, RECEIVED_KEY, RELIABLE_QOS, REQUEST_READER_QOS, RETARGET_NODE, SENTENCE_TOPIC, SKELETON_TOPIC,
                               STATUS_READER_QOS, STATUS_TOPIC, status_requests)
from t2a_ros.run import LatestWork, spin_node, subscribes
from t2a_ros.status import StatusReporter, SupersededReports, status_values

FPS = 10.0
SKELETON_SCALE = 0.3  #: metres per dataset unit for the RViz skeleton (bone 0.9 -> 0.27 m)
SKELETON_OFFSET = (0.0, 1.2, 0.3)  #: where the skeleton stands beside Baxter, metres in ``base``


def skeleton_markers(joints: np.ndarray, stamp, frame_id: str = "base", spacing: float = 1.0) -> MarkerArray:
    """One LINE_LIST (bones) and one SPHERE_LIST (joints) marker per sample; joints (S, 8, 3)."""
    arr = MarkerArray()
    for s, j in enumerate(joints):
        pts = [Point(x=float(p[0]) * SKELETON_SCALE + SKELETON_OFFSET[0],
                     y=float(p[1]) * SKELETON_SCALE + SKELETON_OFFSET[1] + s * spacing,
                     z=float(p[2]) * SKELETON_SCALE + SKELETON_OFFSET[2]) for p in j]
        bones = Marker(type=Marker.LINE_LIST, action=Marker.ADD, ns="t2a_skeleton", id=2 * s)
        bones.points = [pts[i] for a, b in BONES for i in (a, b)]
        bones.scale.x = 0.02
        joints_m = Marker(type=Marker.SPHERE_LIST, action=Marker.ADD, ns="t2a_skeleton", id=2 * s + 1)
        joints_m.points = pts
        joints_m.scale.x = joints_m.scale.y = joints_m.scale.z = 0.05
        for m, color in ((bones, (0.2, 0.6, 1.0, 1.0)), (joints_m, (1.0, 0.5, 0.1, 1.0))):
            m.header.frame_id = frame_id
            m.header.stamp = stamp
            m.pose.orientation.w = 1.0
            m.color = ColorRGBA(r=color[0], g=color[1], b=color[2], a=color[3])
            m.lifetime = Duration(sec=0)
            arr.markers.append(m)
    return arr


#: most samples a request draws: each is a skeleton 1 m beside the last in RViz, so 16 span 16 m
#: (t2a_model.request.MAX_SAMPLES, the model's own bound, is far above what can be looked at)
MAX_NUM_SAMPLES = 16
MAX_SEED = 2**31 - 1


def _int_param(description: str, lo: int, hi: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=f"{description} ({lo} to {hi})",
                               integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])


class LanguageNode(Node):
    def __init__(self):
        super().__init__(LANGUAGE_NODE)
        # all three take effect at run time (``ros2 param set``), from the next sentence on; a
        # value out of range, or a model that does not load, is refused with the reason (the
        # current model stays), and at start-up ends the node with exit code 2
        try:
            self.declare_parameter("model", DEFAULT_MODEL, ParameterDescriptor(
                description=f"'{DEFAULT_MODEL}' (the retrieval-augmented GAN where $T2A_DATA holds the dataset, else "
                            "the paper's GAN, with a warning), 'retrieval' (the retrieval-augmented GAN, needs $T2A_DATA), "
                            "'gan' (the paper's), 'baseline', 'nearest' (the caption lookup, needs $T2A_DATA) or a "
                            "model folder"))
            self.declare_parameter("seed", -1, _int_param(
                "-1: a fresh z every request; else request k uses seed + k", -1, MAX_SEED))
            self.declare_parameter("num_samples", 1, _int_param(
                f"samples per sentence: sample 0 is executed, all are drawn on {SKELETON_TOPIC}", 1, MAX_NUM_SAMPLES))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            self.get_logger().fatal(f"bad parameter: {exc}")
            raise SystemExit(2)
        self.status = StatusReporter(self)
        model = self.get_parameter("model").value
        try:
            self.model = self._load(model)
        except ValueError as exc:
            self.get_logger().fatal(str(exc))
            raise SystemExit(2)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.pose_pub = self.create_publisher(Float32MultiArray, POSE_TOPIC, RELIABLE_QOS)
        self.skeleton_pub = self.create_publisher(MarkerArray, SKELETON_TOPIC, RELIABLE_QOS)
        # the generation runs on a thread of its own: the executor goes on reading sentences and
        # statuses and drawing the skeleton meanwhile
        self._lock = threading.Lock()
        self._start_id = f"{time.time_ns() // 1_000_000:x}"
        self._received = 0
        #: request id -> (time.monotonic() of 'generated', sentence): waiting for t2a_retarget's answer
        self.awaiting: dict[str, tuple[float, str]] = {}
        self.requests = 0
        self.animation: np.ndarray | None = None  # (T, S, 8, 3) joints being drawn
        self.frame = 0
        self.work = LatestWork(self.process, self.get_logger(), name="generation")
        self.superseded = SupersededReports(self.status, before="generated")
        self.create_subscription(String, SENTENCE_TOPIC, self.on_sentence, REQUEST_READER_QOS)
        self.create_subscription(DiagnosticStatus, STATUS_TOPIC, self.on_status, STATUS_READER_QOS)
        self.create_timer(0.5, self.check_downstream)
        self.create_timer(1.0 / FPS, self.animate)
        # t2a_interfaces/action/Perform (t2a_ros.perform_action): a goal is a sentence, made a request by submit()
        self.perform = None
        perform_type, why = action_type(PERFORM_ACTION)
        if perform_type is None:
            self.get_logger().warning(f"topics only, no {PERFORM_ACTION} action: {why}")
        else:
            from t2a_ros.perform_action import PerformServer

            self.perform = PerformServer(self, perform_type, MAX_SEED)

    def _load(self, model: str):
        """The loaded, warmed-up model; ValueError saying why it cannot be loaded."""
        # imported before the try: a Ctrl-C during this import must not meet an unbound name below
        from t2a_model import Text2Action
        from t2a_model.checkpoint import ModelFileError

        try:
            t0 = time.perf_counter()
            loaded = Text2Action.load(model)
            loaded.generate("a person waves qzx", 1, seed=0)  # warm-up, with an unknown word
        except (ModelFileError, ValueError, OSError, RuntimeError) as exc:
            raise ValueError(f"cannot load the text-to-action model {model!r}: {exc}") from None
        self.get_logger().info(f"loaded {loaded.kind} model from {loaded.path} in {time.perf_counter() - t0:.1f} s")
        if getattr(loaded, "fallback", None):
            self.get_logger().warning(f"model {model!r}: {loaded.fallback}")
        return loaded

    def on_set_parameters(self, params) -> SetParametersResult:
        """Ranges are checked by rclpy before this; a new model is loaded here (the old one kept if that fails)."""
        for p in params:
            if p.name == "model":
                try:
                    self.model = self._load(p.value)
                except ValueError as exc:
                    self.get_logger().error(f"parameter change refused: {exc}")
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def on_sentence(self, msg: String) -> None:
        self.submit(msg.data)

    def submit(self, sentence: str, seed: int | None = None) -> str:
        """Make ``sentence`` a request (a message on the sentence topic, or a Perform goal with its own
        ``seed``, None: the ``seed`` parameter's rule); returns its id. Kept short: in a burst the executor
        takes sentences one after another; the superseded ones are reported in batches, off the executor."""
        with self._lock:
            self._received += 1
            request = f"{self._start_id}-{self._received}"
        old = self.work.put((request, sentence, seed, time.monotonic()))
        if old is not None:
            self.superseded.add(old[0], old[1], request)
        return request

    def on_status(self, msg: DiagnosticStatus) -> None:
        """Any status of a downstream node (t2a_retarget, or the bridge) about a request is its answer."""
        if msg.name not in (RETARGET_NODE, BRIDGE_NODE):
            return
        requests = status_requests(status_values(msg))
        with self._lock:
            for request in requests:
                self.awaiting.pop(request, None)

    def check_downstream(self) -> None:
        now = time.monotonic()
        with self._lock:
            late = [(r, s) for r, (t, s) in self.awaiting.items() if now - t > DOWNSTREAM_TIMEOUT_S]
            for r, _ in late:
                del self.awaiting[r]
        for request, sentence in late:
            why = f"no answer from {RETARGET_NODE} within {DOWNSTREAM_TIMEOUT_S:g} s (is it running?)"
            self.status.report("failed", f"request failed: {why}", request=request, sentence=sentence, reason=why)

    def retarget_running(self) -> bool:
        """A t2a_retarget node subscribes to the pose topic (by name, in the ROS graph)."""
        return subscribes(self, RETARGET_NODE, POSE_TOPIC)

    def close(self) -> None:
        for part in ("perform", "work", "superseded"):
            if getattr(self, part, None) is not None:
                getattr(self, part).close()

    def process(self, item: tuple[str, str, int | None]) -> None:
        """Generate the action of one request (the work thread): (request id, sentence, a Perform goal's
        seed or None, time.monotonic() when it came)."""
        request, sentence, goal_seed, received = item
        self.requests += 1
        seed = int(self.get_parameter("seed").value)
        n = int(self.get_parameter("num_samples").value)
        try:
            self.model.encode(sentence)  # validation only: names the problem before any work
        except ValueError as exc:
            self.status.report("rejected", f"sentence rejected: {exc}", request=request, sentence=sentence,
                               reason=str(exc))
            return
        self.status.report("accepted", "generating an action", request=request, sentence=sentence)
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            z_seed = goal_seed if goal_seed is not None else None if seed < 0 else seed + self.requests
            res = self.model.generate_with_info(sentence, n, seed=z_seed)
        except Exception as exc:  # not the sentence's fault: the request ends, the node goes on
            why = f"generation failed: {type(exc).__name__}: {exc}"
            self.status.report("failed", why, request=request, sentence=sentence, reason=why)
            return
        ms, cpu_ms = (time.perf_counter() - t0) * 1000, (time.thread_time() - c0) * 1000
        with self._lock:
            self.awaiting[request] = (time.monotonic(), sentence)
        self.pose_pub.publish(pose_sequence_to_msg(res.actions[0], request=request))
        handed = time.monotonic()
        with self._lock:
            self.animation, self.frame = pose_to_joints(res.actions).transpose(1, 0, 2, 3), 0
        self.animate()
        extra = {"oov": ",".join(res.oov[0]), "generation_ms": f"{ms:.1f}", "generation_cpu_ms": f"{cpu_ms:.1f}",
                 "samples": n, MODEL_KEY: self.model.kind, RECEIVED_KEY: f"{received:.6f}", HANDED_KEY: f"{handed:.6f}"}
        unknown = res.oov[0]
        note = f"; words in no vocabulary, left out: {', '.join(unknown)}" if unknown else ""
        foreign = mostly_unfamiliar(res.tokens[0], res.unfamiliar[0])
        if foreign:
            note += (f"; the model was trained on English captions and most of these words are in none of them "
                     f"({', '.join(res.unfamiliar[0][:8])}): the action may not follow the sentence")
        self.status.report("generated", f"generated {res.actions.shape[1]} frames in {ms:.1f} ms{note}",
                           request=request, sentence=sentence,
                           level=DiagnosticStatus.WARN if unknown or foreign else DiagnosticStatus.OK, **extra)
        if not self.retarget_running():
            with self._lock:
                self.awaiting.pop(request, None)
            why = f"no {RETARGET_NODE} node is running (nothing of that name subscribes to {POSE_TOPIC})"
            self.status.report("failed", f"request failed: {why}", request=request, sentence=sentence, reason=why)

    def animate(self) -> None:
        with self._lock:  # the executor's timer and the work thread both draw
            if self.animation is None:
                return
            i = min(self.frame, len(self.animation) - 1)
            joints = self.animation[i]
            self.frame += 1
            if self.frame >= len(self.animation):
                self.animation = None  # hold the last frame in RViz; stop publishing
        self.skeleton_pub.publish(skeleton_markers(joints, self.get_clock().now().to_msg()))


def main(args=None) -> int:
    return spin_node(LanguageNode, args, name=LANGUAGE_NODE)


if __name__ == "__main__":
    sys.exit(main())
