"""A live view of the suite in the browser: ``python -m t2a_ros.viewer`` (node ``t2a_viewer``).

Serves a page (viser: a three.js client over a websocket) at ``http://127.0.0.1:8080`` by
default (``--host``, ``--port``; the URL is printed) that shows

* Baxter's URDF (the file the bridge simulates), moving with ``/baxter/joint_states``;
* the generated skeleton beside it, from ``/t2a/pose_sequence``, animated at 10 fps as line
  segments (looping; it restarts when the bridge starts executing that request);
* a text box and a button that publish the sentence to ``/t2a/sentence``;
* the last few requests and their stages, from ``/t2a/status``.

The ROS callbacks only store the latest message (a joint state is two tuples); a page thread
applies it at most ``--fps`` times a second (default 30) and only when the robot moved, so the
viewer keeps up with 100 Hz joint states and never holds up the bridge (its joint-state reader
is best effort, keep last 5). Every 5 s the node logs the rates it sees: joint states received,
robot updates sent to the page.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from t2a_model.pose import BONES, pose_to_joints
from t2a_ros.interface import (FINAL_STAGES, JOINT_STATES_LATEST_QOS, JOINT_STATES_TOPIC, OUTCOME_KEY, POSE_TOPIC,
                               REASON_KEY, RELIABLE_QOS, REQUEST_KEY, REQUESTS_KEY, SENTENCE_KEY, SENTENCE_SHOWN,
                               SENTENCE_TOPIC, STAGE_KEY, STATUS_QOS, STATUS_TOPIC, VIEWER_NODE, Stage,
                               status_requests)

DEFAULT_HOST = "127.0.0.1"  #: localhost only unless asked otherwise
DEFAULT_PORT = 8080
PAGE_FPS = 30.0  #: most robot updates a second sent to the page
SKELETON_FPS = 10.0  #: the generated action's frame rate
SKELETON_SCALE = 0.45  #: metres per dataset unit (upper arm 0.9 -> 0.41 m, Baxter's is 0.37 m)
SKELETON_OFFSET = (0.0, 1.6, 0.25)  #: where the skeleton's origin stands beside Baxter, metres in ``base``
REQUESTS_SHOWN = 5
STATS_PERIOD_S = 5.0
MOVED_RAD = 1e-5  #: a joint state closer than this to the one shown is not sent again
DEFAULT_SENTENCE = "a man is waving his hand"  #: the text box's initial value
BUTTON_LABEL = "Act it out"
BONE_COLOR = (40, 120, 230)
JOINT_COLOR = (240, 120, 20)


# -- plain logic, no ROS and no viser ------------------------------------------------------------


def skeleton_segments(poses: np.ndarray) -> np.ndarray:
    """The bones of every frame as line segments in metres beside the robot: (T, 7, 2, 3)."""
    joints = pose_to_joints(np.asarray(poses, dtype=np.float64)) * SKELETON_SCALE + np.asarray(SKELETON_OFFSET)
    return np.stack([joints[:, [a for a, _ in BONES]], joints[:, [b for _, b in BONES]]], axis=2)


def animation_frame(elapsed_s: float, frames: int, fps: float = SKELETON_FPS) -> int:
    """The frame of a looping animation of ``frames`` frames ``elapsed_s`` after it started."""
    return int(max(elapsed_s, 0.0) * fps) % max(frames, 1)


def joint_index(state_names, model_names) -> tuple[np.ndarray, np.ndarray]:
    """(indices into the state, indices into the model) of the joints both name."""
    pos = {n: i for i, n in enumerate(state_names)}
    pairs = [(pos[n], j) for j, n in enumerate(model_names) if n in pos]
    return (np.array([p for p, _ in pairs], dtype=int), np.array([j for _, j in pairs], dtype=int))


@dataclass
class RequestEntry:
    request: str
    sentence: str = ""
    stages: list[str] = field(default_factory=list)
    detail: str = ""  #: the outcome of ``done`` or the reason of a rejection, a supersession, a failure


class RequestLog:
    """The last ``keep`` requests and their stages, in the order the statuses came."""

    def __init__(self, keep: int = REQUESTS_SHOWN):
        self.keep = keep
        self.entries: OrderedDict[str, RequestEntry] = OrderedDict()

    def add(self, values: dict[str, str]) -> RequestEntry | None:
        if values.get(REQUESTS_KEY) and not values.get(REQUEST_KEY):  # a batch status: each of its requests
            last = None
            for r in status_requests(values):
                last = self.add({**values, REQUEST_KEY: r, REQUESTS_KEY: ""})
            return last
        stage = values.get(STAGE_KEY, "")
        request = values.get(REQUEST_KEY, "") or (f"(no id) {values.get(SENTENCE_KEY, '')}" if stage else "")
        if not request:
            return None
        e = self.entries.get(request)
        if e is None:
            e = self.entries[request] = RequestEntry(request)
            while len(self.entries) > self.keep:
                self.entries.popitem(last=False)
        e.sentence = values.get(SENTENCE_KEY) or e.sentence
        if stage and stage not in e.stages:
            e.stages.append(stage)
        if stage in FINAL_STAGES:
            e.detail = values.get(OUTCOME_KEY) or values.get(REASON_KEY) or e.detail
        return e

    def markdown(self) -> str:
        if not self.entries:
            return "*No request yet: type a sentence above.*"
        lines = []
        for e in reversed(self.entries.values()):
            sentence = e.sentence[:SENTENCE_SHOWN].replace("*", "\\*").replace("_", "\\_")
            stages = " → ".join(e.stages)
            if e.detail:
                stages += f" ({e.detail[:120]})"
            lines.append(f"**{sentence or '?'}**  \n`{e.request}`: {stages}")
        return "\n\n".join(lines)


class RateMeter:
    """Events per second over the last period."""

    def __init__(self):
        self.count = 0
        self._last_count = 0
        self._last_t = time.monotonic()

    def tick(self, n: int = 1) -> None:
        self.count += n

    def rate(self) -> float:
        now = time.monotonic()
        r = (self.count - self._last_count) / max(now - self._last_t, 1e-9)
        self._last_count, self._last_t = self.count, now
        return r


# -- the page ------------------------------------------------------------------------------------


class Page:
    """The viser server and what it shows; every method may be called from any thread."""

    def __init__(self, host: str, port: int, on_sentence):
        import viser
        from viser.extras import ViserUrdf

        from baxter_sim.urdf import resolved_urdf_path

        self.server = viser.ViserServer(host=host, port=port, label="text2action Baxter", verbose=False)
        s = self.server
        s.scene.set_up_direction("+z")
        s.initial_camera.position = (2.3, -1.35, 0.75)
        s.initial_camera.look_at = (0.0, 0.8, -0.05)
        self.urdf = ViserUrdf(s, resolved_urdf_path(), root_node_name="/baxter")
        self.model_names = self.urdf.get_actuated_joint_names()
        model = self.urdf._urdf  # yourdfpy.URDF, pinned viser 1.1.1
        floor = float(model.scene.bounds[0][2]) if model.scene is not None else -0.93
        s.scene.add_grid("/floor", width=4.0, height=4.0, position=(0.0, 0.8, floor), plane_opacity=0.15)
        # only the frames of moving joints change; ViserUrdf.update_cfg would send all 56
        frames = getattr(self.urdf, "_joint_frames", None)
        joints = getattr(self.urdf, "_joint_map_values", None)
        self._moving = ([(j, f) for j, f in zip(joints, frames) if j.type != "fixed"]
                        if frames is not None and joints is not None else None)
        self.cfg = np.zeros(len(self.model_names))
        self._set_robot(self.cfg)

        self._bones = s.scene.add_line_segments("/skeleton/bones", np.zeros((len(BONES), 2, 3)), BONE_COLOR,
                                                thickness=0.035, visible=False)
        self._joints = s.scene.add_point_cloud("/skeleton/joints", np.zeros((8, 3)), JOINT_COLOR,
                                               point_size=0.07, point_shape="circle", visible=False)

        with s.gui.add_folder("Say"):
            self.text = s.gui.add_text("Sentence", DEFAULT_SENTENCE)
            self.button = s.gui.add_button(BUTTON_LABEL)
        self.said = s.gui.add_markdown("")
        with s.gui.add_folder("Requests"):
            self.requests = s.gui.add_markdown(RequestLog().markdown())
        self.stats = s.gui.add_markdown("")

        @self.button.on_click
        def _(_event) -> None:
            sentence = self.text.value.strip()
            if sentence:
                on_sentence(sentence)
                self.said.content = f"sent: *{sentence[:SENTENCE_SHOWN]}*"

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def _set_robot(self, cfg: np.ndarray) -> None:
        if self._moving is None:
            self.urdf.update_cfg(cfg)
            return
        from viser import transforms as tf

        model = self.urdf._urdf
        model.update_cfg(cfg)
        with self.server.atomic():
            for joint, frame in self._moving:
                T = model.get_transform(joint.child, joint.parent)
                frame.wxyz = tf.SO3.from_matrix(T[:3, :3]).wxyz
                frame.position = T[:3, 3]

    def show_robot(self, names, positions) -> bool:
        """Pose the robot from a joint state (names, positions); False when it did not move."""
        si, mi = joint_index(names, self.model_names)
        cfg = self.cfg.copy()
        cfg[mi] = np.asarray(positions, dtype=float)[si]
        if np.all(np.abs(cfg - self.cfg) < MOVED_RAD):
            return False
        self.cfg = cfg
        self._set_robot(cfg)
        return True

    def show_skeleton(self, segments: np.ndarray | None) -> None:
        """One frame's (7, 2, 3) bones, or None to hide the skeleton."""
        if segments is None:
            self._bones.visible = self._joints.visible = False
            return
        with self.server.atomic():
            self._bones.points = segments.astype(np.float32)
            ends = segments.reshape(-1, 3)
            self._joints.points = ends.astype(np.float32)
            self._bones.visible = self._joints.visible = True

    def stop(self) -> None:
        self.server.stop()


# -- the node ------------------------------------------------------------------------------------


def _make_node_class():
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float32MultiArray, String

    from t2a_ros.convert import msg_to_pose_sequence, pose_sequence_request
    from t2a_ros.status import status_values

    class ViewerNode(Node):
        """Subscribes to joint states, pose sequences and statuses; publishes sentences; runs the page."""

        def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, fps: float = PAGE_FPS):
            super().__init__(VIEWER_NODE)
            self.sentence_pub = self.create_publisher(String, SENTENCE_TOPIC, RELIABLE_QOS)
            self.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, JOINT_STATES_LATEST_QOS)
            self.create_subscription(Float32MultiArray, POSE_TOPIC, self._on_pose, RELIABLE_QOS)
            self.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._on_status, STATUS_QOS)

            self._state = None  # (names, positions) of the latest joint state: the callback only stores it
            self._action = None  # (request, (T, 7, 2, 3) segments, animation start, monotonic s)
            self._log = RequestLog()
            self._log_lock = threading.Lock()
            self._log_dirty = True
            self.states_in = RateMeter()
            self.robot_updates = RateMeter()
            self.skeleton_updates = RateMeter()

            self.page = Page(host, port, self.say)
            self.url = self.page.url
            self.fps = fps
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._page_loop, name="viewer-page", daemon=True)
            self._thread.start()
            self.create_timer(STATS_PERIOD_S, self._report)
            self.get_logger().info(f"serving {self.url}")

        # callbacks: store and return
        def _on_state(self, msg) -> None:
            self._state = (tuple(msg.name), tuple(msg.position))
            self.states_in.tick()

        def _on_pose(self, msg) -> None:
            try:
                segments = skeleton_segments(msg_to_pose_sequence(msg))
            except ValueError as exc:
                self.get_logger().warn(f"pose sequence not shown: {exc}")
                return
            self._action = (pose_sequence_request(msg), segments, time.monotonic())

        def _on_status(self, msg) -> None:
            values = status_values(msg)
            with self._log_lock:
                self._log.add(values)
                self._log_dirty = True
            action = self._action
            if (action is not None and values.get(STAGE_KEY) == Stage.EXECUTING.value
                    and values.get(REQUEST_KEY) == action[0]):
                self._action = (action[0], action[1], time.monotonic())  # in step with the robot

        def say(self, sentence: str) -> None:
            self.sentence_pub.publish(String(data=sentence))
            self.get_logger().info(f"said: {sentence[:SENTENCE_SHOWN]!r}")

        # the page thread
        def _page_loop(self) -> None:
            period = 1.0 / self.fps
            shown_state, shown_frame = None, None
            next_t = time.monotonic()
            while not self._stop.is_set():
                try:
                    state = self._state
                    if state is not None and state is not shown_state:
                        shown_state = state
                        if self.page.show_robot(*state):
                            self.robot_updates.tick()
                    action = self._action
                    if action is not None:
                        request, segments, t0 = action
                        frame = (id(segments), animation_frame(time.monotonic() - t0, len(segments)))
                        if frame != shown_frame:
                            shown_frame = frame
                            self.page.show_skeleton(segments[frame[1]])
                            self.skeleton_updates.tick()
                    if self._log_dirty:
                        with self._log_lock:
                            self._log_dirty = False
                            text = self._log.markdown()
                        self.page.requests.content = text
                except Exception as exc:  # a page error must not end the view
                    self.get_logger().error(f"page update failed: {exc!r}")
                next_t += period
                delay = next_t - time.monotonic()
                if delay < 0:
                    next_t = time.monotonic()
                else:
                    self._stop.wait(delay)

        def _report(self) -> None:
            states, robot, skeleton = (m.rate() for m in (self.states_in, self.robot_updates, self.skeleton_updates))
            clients = len(self.page.server.get_clients())
            line = (f"joint states in {states:.1f}/s, robot updates to the page {robot:.1f}/s, "
                    f"skeleton updates {skeleton:.1f}/s, {clients} page(s) open")
            self.page.stats.content = f"<small>{line}</small>"
            self.get_logger().info(f"rates: {line}")

        def close(self) -> None:
            self._stop.set()
            self._thread.join(timeout=2.0)
            self.page.stop()

    return ViewerNode


def __getattr__(name):
    if name == "ViewerNode":  # built on first use: importing this module needs no rclpy
        cls = _make_node_class()
        globals()["ViewerNode"] = cls
        return cls
    raise AttributeError(name)


def main(args=None) -> int:
    from rclpy.utilities import remove_ros_args

    from t2a_ros.run import spin_node

    argv = sys.argv if args is None else ["t2a_viewer", *args]
    parser = argparse.ArgumentParser(
        prog="python -m t2a_ros.viewer",
        description="Serve a live view of the suite in the browser: Baxter moving with the joint states, the "
                    "generated skeleton, a box to type a sentence into, each request's stages.")
    parser.add_argument("--host", default=DEFAULT_HOST,
                        help=f"address to serve on (default {DEFAULT_HOST}: this machine only; 0.0.0.0 for all)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; the next free one if taken, 0 for any)")
    parser.add_argument("--fps", type=float, default=PAGE_FPS,
                        help=f"most robot updates a second sent to the page (default {PAGE_FPS:g})")
    opts = parser.parse_args(remove_ros_args(argv)[1:])
    if not 0 < opts.fps <= 240:
        parser.error(f"--fps must be in (0, 240], got {opts.fps}")

    def factory():
        node = _make_node_class()(opts.host, opts.port, opts.fps)
        print(f"{VIEWER_NODE}: open {node.url} in a browser", flush=True)
        return node

    return spin_node(factory, args=argv)


if __name__ == "__main__":
    sys.exit(main())
