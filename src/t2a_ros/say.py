"""Publish one sentence and follow it through the suite until Baxter has acted it out.

    python -m t2a_ros.say "a man is waving his hand" [--timeout S] [--wait S] [--domain-id N]
                          [--open-discovery] [--seed N]

Waits (``--wait`` s) for the language node to subscribe to ``/t2a/sentence``, for a
joint state on ``/baxter/joint_states`` and for a ``/t2a/status`` writer of each suite node,
found by name in the ROS graph (the names in :mod:`t2a_ros.interface`), publishes the
sentence once (as a ``t2a_interfaces/action/Perform`` goal where the language node serves that
action, so that Ctrl-C cancels it and the robot stops; else on the topic, after every subscriber of
``/t2a/sentence`` the graph lists, a recorder too, is matched: the topic is volatile), then follows ``/t2a/status`` (accepted -> generated -> retargeted ->
executing -> done) and the joint states, printing each step and a summary: time to the
first motion, the trajectory's duration and slow-down factor (from the retarget node's
status), the tracking error (from the bridge's) and every joint that moved, by how much.

Statuses are matched to the sentence by request id: the first status of the language node
whose sentence is ours (received after publishing) names the request id, and from then on
only statuses with that id (``request`` value) count, of every node. The stages are printed
in pipeline order: DDS orders the messages of one writer only, so a retarget status is held
until the language node's ``generated`` of the request has been printed and a bridge status
until the retarget node's ``retargeted`` (at most :data:`HOLD_S` s, for a lost status).

Exit codes: 0 done and the robot moved; 1 rejected, superseded or failed (by any node) or its
trajectory was replaced by a newer one; 2 nothing moved within ``--timeout``; 3 still moving at the
timeout; 4 the suite is not running (no subscriber or no joint state within ``--wait``).

The same thing with a ROS 2 install: ``ros2 topic pub --once /t2a/sentence
std_msgs/msg/String "{data: 'a man is waving his hand'}"`` and ``ros2 topic echo
/baxter/joint_states``. Like the bring-up (and with its rule, :func:`t2a_ros.bringup.suite_env`),
discovery is localhost-only unless ``--open-discovery`` is given (``ROS_AUTOMATIC_DISCOVERY_RANGE``
``SUBNET``; ``ROS_STATIC_PEERS`` is passed through), and ``--domain-id N`` sets ``ROS_DOMAIN_ID``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from t2a_ros.interface import (BRIDGE_NODE, FINAL_STAGES, JOINT_STATES_FOLLOW_QOS, JOINT_STATES_TOPIC, LANGUAGE_NODE,
                               OUTCOME_KEY, PERFORM_ACTION, POSE_TOPIC, REASON_KEY, RELIABLE_QOS, REQUEST_KEY, RETARGET_NODE,
                               SENTENCE_KEY, SENTENCE_SHOWN, SENTENCE_TOPIC, STAGE_KEY, STATUS_QOS, STATUS_TOPIC,
                               SUITE_NODES, TRAJECTORY_KEY, TRAJECTORY_TOPIC, status_requests)
from t2a_ros.interface import Outcome as BridgeOutcome  # this module's Outcome is a sentence's
from t2a_ros.bringup import GRAPH_ENV, suite_env
from t2a_ros.rostime import seconds

LANGUAGE, RETARGET, BRIDGE = LANGUAGE_NODE, RETARGET_NODE, BRIDGE_NODE
#: a joint state "shows motion" when a joint is this far from where it was at publishing, rad
#: (at rest the simulated joints stay put to 1e-20 rad)
MOTION_EPS = 1e-4
#: joints whose range of motion is below this are not listed as moved, rad
MOVED_EPS = 0.01
#: the robot is at rest when no joint is faster than this, rad/s
REST_VELOCITY = 0.01
EXIT_DONE, EXIT_REJECTED, EXIT_NO_MOTION, EXIT_UNFINISHED, EXIT_NO_SUITE = 0, 1, 2, 3, 4
#: a status of a downstream node is shown after its upstream node's hand-over status
#: (statuses of different writers may arrive in any order)
_HANDOVER = {RETARGET: (LANGUAGE, "generated"), BRIDGE: (RETARGET, "retargeted")}
#: s: how long such a status waits for its hand-over before it is shown anyway (a lost status)
HOLD_S = 1.0
#: s: how long, once the suite's topics are up, to wait for the Perform action server to be discovered
PERFORM_DISCOVERY_S = 1.0
#: s: how long :meth:`SentenceFollower.send` waits for every subscriber of the sentence topic in the graph to be
#: matched to its writer (the topic is volatile: a recorder listed but not matched yet would miss the sentence)
SUBSCRIBERS_WAIT_S = 2.0
#: the stages that end a request other than the bridge's done
ENDING_STAGES = tuple(st for st in FINAL_STAGES if st != "done")


@dataclass
class Event:
    t: float  #: time.monotonic() on arrival
    node: str
    stage: str
    message: str
    values: dict


@dataclass
class Outcome:
    """What happened to one sentence."""

    sentence: str
    code: int = EXIT_NO_MOTION
    reason: str = ""
    t_sent: float = 0.0  #: time.monotonic() at publishing; the other times are relative to it, s
    stages: dict[str, float] = field(default_factory=dict)  #: stage -> s after publishing
    first_motion: float | None = None  #: s after publishing
    retarget: dict = field(default_factory=dict)  #: the retarget node's status values
    done: dict = field(default_factory=dict)  #: the bridge's done status values
    trajectory_id: str = ""
    request: str = ""  #: the request id the language node gave the sentence
    joint_names: tuple[str, ...] = ()
    start: np.ndarray | None = None  #: positions at publishing
    lo: np.ndarray | None = None  #: min / max position of each joint since publishing
    hi: np.ndarray | None = None
    events: list[Event] = field(default_factory=list)
    #: the robot was moving at publishing: motion is counted from our 'executing' status on
    track_from_executing: bool = False
    goal: object = None  #: the Perform goal's send future, when sent as a goal

    @property
    def ok(self) -> bool:
        return self.code == EXIT_DONE

    def moved(self, eps: float = MOVED_EPS) -> list[tuple[str, float]]:
        """(joint, range of motion in rad) for every joint that moved, largest first."""
        if self.lo is None:
            return []
        rng = self.hi - self.lo
        return sorted(((n, float(r)) for n, r in zip(self.joint_names, rng) if r > eps), key=lambda x: -x[1])

    def summary(self) -> str:
        lines = []
        if self.ok:
            lines.append(f"done {self.stages.get('done', 0.0):.2f} s after publishing"
                         + (f", first motion after {self.first_motion * 1e3:.0f} ms" if self.first_motion is not None else ""))
        else:
            lines.append(f"failed (exit {self.code}): {self.reason}")
        r = self.retarget
        if r:
            lines.append(f"trajectory: {float(r.get('duration_s', 'nan')):.2f} s planned for "
                         f"{r.get('frames', '?')} frames, slow-down x{float(r.get('slowdown', 'nan')):.2f}")
        if "executing" in self.stages and "done" in self.stages:
            lines.append(f"executed in {self.stages['done'] - self.stages['executing']:.2f} s"
                         + (f", tracking error rms {float(self.done['rms_error']):.4f} rad, max "
                            f"{float(self.done['max_error']):.4f} rad" if "rms_error" in self.done else ""))
        moved = self.moved() if "executing" in self.stages else []
        if moved:
            lines.append(f"joints moved ({len(moved)}; range of motion):")
            lines += [f"  {n:<10} {r:6.3f} rad ({np.degrees(r):5.1f} deg)" for n, r in moved]
        elif "executing" in self.stages:
            lines.append("no joint moved")
        return "\n".join(lines)


def _sentence_matches(value: str, sentence: str) -> bool:
    # statuses carry a sentence's first SENTENCE_SHOWN characters
    return value == sentence or (len(value) == SENTENCE_SHOWN and sentence.startswith(value))


class SentenceFollower:
    """An rclpy node that publishes sentences and follows them (used by say, the demo and the benchmark).

    ``rclpy.init()`` must have been called. ``record=True`` keeps every joint state
    ``(monotonic time, positions)`` in :attr:`states`, every pose sequence in :attr:`poses`
    and the point times of every trajectory in :attr:`trajectories`.
    """

    def __init__(self, name: str | None = None, record: bool = False):
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float32MultiArray, String

        from t2a_ros.status import status_values

        self._String = String
        self._status_values = status_values
        self.node = Node(name or f"t2a_say_{os.getpid()}")
        reliable = RELIABLE_QOS
        self.pub = self.node.create_publisher(String, SENTENCE_TOPIC, reliable)
        self.status_sub = self.node.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._on_status, STATUS_QOS)
        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state, JOINT_STATES_FOLLOW_QOS)
        self.record = record
        self.states: list[tuple[float, np.ndarray]] = []
        self.poses: list[tuple[float, np.ndarray]] = []
        self.trajectories: list[tuple[float, np.ndarray]] = []  #: (arrival, time_from_start of each point, s)
        if record:
            from trajectory_msgs.msg import JointTrajectory

            from t2a_ros.convert import msg_to_pose_sequence

            self._to_poses = msg_to_pose_sequence
            self.node.create_subscription(Float32MultiArray, POSE_TOPIC, self._on_poses, reliable)
            self.node.create_subscription(JointTrajectory, TRAJECTORY_TOPIC, self._on_trajectory, reliable)
        self.events: list[Event] = []
        self.joint_names: tuple[str, ...] = ()
        self.last: np.ndarray | None = None
        self.last_v: np.ndarray | None = None
        self.last_t = 0.0
        self._watch: Outcome | None = None
        # the Perform action where the language node serves it (and this environment has its type):
        # a goal instead of a message, which a Ctrl-C can cancel (the robot stops)
        from t2a_ros.actions import action_type

        self._perform_type, _ = action_type(PERFORM_ACTION)
        self.perform = None
        if self._perform_type is not None:
            from rclpy.action import ActionClient

            self.perform = ActionClient(self.node, self._perform_type, PERFORM_ACTION)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    # -- callbacks
    def _on_status(self, msg) -> None:
        v = self._status_values(msg)
        self.events.append(Event(time.monotonic(), msg.name, v.get(STAGE_KEY, ""), msg.message, v))

    def _on_state(self, msg) -> None:
        if len(msg.position) != len(msg.name):
            return
        t = time.monotonic()
        q = np.asarray(msg.position, float)
        if tuple(msg.name) != self.joint_names:
            self.joint_names = tuple(msg.name)
        self.last, self.last_t = q, t
        self.last_v = np.asarray(msg.velocity, float) if len(msg.velocity) == len(msg.name) else None
        if self.record:
            self.states.append((t, q))
        o = self._watch
        if o is not None and o.start is None and o.track_from_executing and "executing" in o.stages:
            o.start, o.lo, o.hi = q.copy(), q.copy(), q.copy()  # the robot was moving: count from here
        if o is not None and o.start is not None and len(q) == len(o.start):
            np.minimum(o.lo, q, out=o.lo)
            np.maximum(o.hi, q, out=o.hi)
            if o.first_motion is None and np.max(np.abs(q - o.start)) > MOTION_EPS:
                o.first_motion = t - o.t_sent

    def _on_poses(self, msg) -> None:
        try:
            self.poses.append((time.monotonic(), self._to_poses(msg)))
        except ValueError:
            pass

    def _on_trajectory(self, msg) -> None:
        times = np.array([seconds(p.time_from_start) for p in msg.points])
        self.trajectories.append((time.monotonic(), times))

    # -- spinning
    def spin_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=min(0.01, max(0.0, deadline - time.monotonic())))
        return bool(predicate())

    def status_writers_problem(self, nodes: tuple[str, ...] = SUITE_NODES) -> str | None:
        """None once a status writer of each of ``nodes`` (by name) is matched to our reader."""
        # by name in the ROS graph, and matched, not just discovered: a status sent before our
        # reader is matched to a node's writer is lost. Once at least as many writers are
        # matched as the graph lists for these nodes, theirs are among them (the count leaves
        # room for other tools that publish statuses)
        writers = [i for i in self.node.get_publishers_info_by_topic(STATUS_TOPIC) if i.node_name in nodes]
        named = {i.node_name for i in writers}
        absent = [n for n in nodes if n not in named]
        if absent:
            return f"no {', '.join(absent)} publishes {STATUS_TOPIC} (is it running?)"
        matched = self.status_sub.get_publisher_count()
        if matched < len(writers):
            return f"{matched} of {len(writers)} {STATUS_TOPIC} writers of {', '.join(nodes)} matched so far"
        return None

    def wait_ready(self, timeout: float) -> str | None:
        """None once the language node listens, joint states arrive and a status writer of every
        suite node (:data:`t2a_ros.interface.SUITE_NODES`, by name) is matched; else what is missing."""
        since = []

        def ready():
            up = (self.pub.get_subscription_count() > 0 and self.last is not None
                  and self.status_writers_problem() is None)
            if up and not since:
                since.append(time.monotonic())
            # the action server is discovered a moment after the topics, if the language node serves it at all
            return up and (self.perform is None or self.perform.server_is_ready()
                           or time.monotonic() - since[0] > PERFORM_DISCOVERY_S)

        self.spin_until(ready, timeout)
        missing = []
        if self.pub.get_subscription_count() == 0:
            missing.append(f"nothing subscribes to {SENTENCE_TOPIC} (is {LANGUAGE_NODE} running?)")
        if self.last is None:
            missing.append(f"no message on {JOINT_STATES_TOPIC} (is {BRIDGE_NODE} running?)")
        problem = None if missing else self.status_writers_problem()
        if problem:
            missing.append(problem)
        if missing:
            return "; ".join(missing) + f" after {timeout:g} s, ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}"
        return None

    def wait_still(self, timeout: float = 5.0, window: float = 0.2, eps: float = 1e-4) -> bool:
        """Wait until no joint moved more than ``eps`` rad over ``window`` s (the robot at rest)."""
        hist: list[tuple[float, np.ndarray]] = []

        def still():
            if self.last is None:
                return False
            if not hist or hist[-1][0] != self.last_t:
                hist.append((self.last_t, self.last))
            while hist and hist[0][0] < self.last_t - window:
                hist.pop(0)
            if len(hist) < 5 or hist[-1][0] - hist[0][0] < window * 0.8:
                return False
            arr = np.array([q for _, q in hist])
            return float(np.max(arr.max(0) - arr.min(0))) < eps

        return self.spin_until(still, timeout)

    # -- one sentence
    @property
    def uses_action(self) -> bool:
        """:meth:`send` sends a Perform goal (the language node serves the action), not a topic message."""
        return self.perform is not None and self.perform.server_is_ready()

    def subscribers_matched(self, timeout: float = SUBSCRIBERS_WAIT_S) -> bool:
        """Wait (at most ``timeout`` s) until every subscriber of the sentence topic that the ROS graph lists is
        matched to our writer (a recorder, a viewer, the language node)."""
        return self.spin_until(lambda: self.pub.get_subscription_count() >= self.node.count_subscribers(SENTENCE_TOPIC),
                               timeout)

    def send(self, sentence: str, seed: int = -1) -> Outcome:
        """Send ``sentence`` (a Perform goal where the action is served, else a message on the sentence topic, once
        every listed subscriber is matched: :meth:`subscribers_matched`; ``seed`` only with the action) and start
        watching the joint states; follow it with :meth:`follow`."""
        if not self.uses_action:
            self.subscribers_matched()
        o = Outcome(sentence=sentence, joint_names=self.joint_names)
        moving = self.last_v is not None and float(np.max(np.abs(self.last_v))) > REST_VELOCITY
        if moving:  # an earlier trajectory is still running: its motion is not ours
            o.track_from_executing = True
        elif self.last is not None:
            o.start = self.last.copy()
            o.lo, o.hi = o.start.copy(), o.start.copy()
        self.events.clear()
        o.t_sent = time.monotonic()
        self._watch = o
        if self.uses_action:
            o.goal = self.perform.send_goal_async(self._perform_type.Goal(sentence=sentence, seed=seed))
        else:
            self.pub.publish(self._String(data=sentence))
        return o

    def cancel(self, o: Outcome, timeout: float = 2.0) -> bool:
        """Cancel ``o``'s Perform goal (the robot stops where it is); True when the server took the cancel."""
        if o.goal is None:
            return False
        if not self.spin_until(o.goal.done, timeout) or not o.goal.result().accepted:
            return False
        fut = o.goal.result().cancel_goal_async()
        return self.spin_until(fut.done, timeout) and len(fut.result().goals_canceling) > 0

    def follow(self, o: Outcome, timeout: float, progress: Callable[[str], None] | None = None,
               until: str = "done") -> Outcome:
        """Follow ``o`` until it ends (done, rejected, superseded, failed) or ``timeout`` s after publishing.

        ``until="motion"`` stops at the first joint state that shows motion.
        """
        say = progress or (lambda text: None)
        deadline = o.t_sent + timeout
        seen = 0  # self.events taken into o.events
        taken = 0  # o.events sorted into ours or not (once our request id is known)
        held: list[Event] = []  # ours, waiting for their upstream hand-over
        handed: set[tuple[str, str]] = set()  # (node, stage) taken
        phase = "sent"
        announced_motion = False
        finished = False

        def at(t):
            return t - o.t_sent

        def ready(ev: Event, now: float) -> bool:
            need = _HANDOVER.get(ev.node)
            return need is None or need in handed or now - ev.t > HOLD_S

        def take(ev: Event) -> bool:
            """Take one of our statuses; True when it ends the request."""
            nonlocal phase
            say(f"[{at(ev.t):6.3f} s] {ev.stage} ({ev.node}): {ev.message}")
            handed.add((ev.node, ev.stage))
            key = "scheduled" if (ev.node, ev.stage) == (BRIDGE, "accepted") else ev.stage
            o.stages.setdefault(key, at(ev.t))
            phase = ev.stage
            if ev.stage in ENDING_STAGES:
                o.code = EXIT_REJECTED
                o.reason = f"{ev.stage} by {ev.node}: {ev.values.get(REASON_KEY, ev.message)}"
                return True
            if ev.node == RETARGET and ev.stage == "retargeted":
                o.retarget = dict(ev.values)
            elif ev.node == BRIDGE and ev.stage == "executing":
                o.trajectory_id = ev.values.get(TRAJECTORY_KEY, "")
            elif ev.node == BRIDGE and ev.stage == "done":
                o.done = dict(ev.values)
                if ev.values.get(OUTCOME_KEY) == BridgeOutcome.PREEMPTED:
                    o.code, o.reason = EXIT_REJECTED, "its trajectory was replaced by a newer one"
                elif ev.values.get(OUTCOME_KEY) == BridgeOutcome.ABORTED:
                    o.code, o.reason = EXIT_REJECTED, f"aborted by {ev.node}: {ev.values.get(REASON_KEY, ev.message)}"
                elif o.first_motion is None or not o.moved():
                    o.code, o.reason = EXIT_NO_MOTION, "the trajectory ended but no joint moved"
                else:
                    o.code, o.reason = EXIT_DONE, ""
                return True
            return False

        while not finished:
            now = time.monotonic()
            if now > deadline:
                if o.first_motion is None:
                    o.code, o.reason = EXIT_NO_MOTION, f"nothing moved within {timeout:g} s (last stage: {phase})"
                elif until == "motion":
                    o.code = EXIT_DONE
                else:
                    o.code, o.reason = EXIT_UNFINISHED, f"still moving after {timeout:g} s (last stage: {phase})"
                break
            self.executor.spin_once(timeout_sec=0.005)
            while seen < len(self.events):
                ev = self.events[seen]
                seen += 1
                o.events.append(ev)
                # our request: the first status of the language node about our sentence names it
                if (not o.request and ev.node == LANGUAGE and ev.values.get(REQUEST_KEY)
                        and _sentence_matches(ev.values.get(SENTENCE_KEY, ""), o.sentence)):
                    o.request = ev.values[REQUEST_KEY]
            if o.request:
                for ev in o.events[taken:]:
                    if o.request in status_requests(ev.values):  # its own status, or a batch naming it
                        held.append(ev)
                taken = len(o.events)
            now = time.monotonic()
            progressed = True
            while progressed and not finished:  # in pipeline order: each after its hand-over
                progressed = False
                for ev in held:
                    if ready(ev, now):
                        held.remove(ev)
                        finished = take(ev)
                        progressed = True
                        break
            if (o.first_motion is not None and not announced_motion and not finished
                    and "executing" in o.stages):
                announced_motion = True
                say(f"[{o.first_motion:6.3f} s] moving: the first joint state off the start pose")
                if until == "motion":
                    o.code = EXIT_DONE
                    break
        self._watch = None
        return o

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m t2a_ros.say", description=__doc__.split("\n\n")[0])
    ap.add_argument("sentence", help="an English sentence describing an action")
    ap.add_argument("--timeout", type=float, default=30.0,
                    help="seconds from publishing until the robot must have finished (default 30)")
    ap.add_argument("--wait", type=float, default=20.0, help="seconds to wait for the suite to be up (default 20)")
    ap.add_argument("--domain-id", type=int, default=None,
                    help="ROS_DOMAIN_ID to look for the suite on (default: inherited), as the bring-up's")
    ap.add_argument("--open-discovery", action="store_true",
                    help="discover peers on the subnet (default: this machine only), as the bring-up's")
    ap.add_argument("--seed", type=int, default=-1,
                    help="z's seed, for a repeatable action (default -1: a fresh one); needs the Perform action")
    ap.add_argument("-q", "--quiet", action="store_true", help="print only the summary")
    args = ap.parse_args(argv)
    try:  # the bring-up's rule for the graph environment (discovery range, domain id), in one place
        args.env = suite_env(domain_id=args.domain_id, open_discovery=args.open_discovery)
    except ValueError as exc:  # a domain id outside 0..232: a usage error (exit 2, as argparse's)
        ap.error(str(exc))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    for key in GRAPH_ENV:  # rcl reads them when rclpy is initialised
        if key in args.env:
            os.environ[key] = args.env[key]
        else:
            os.environ.pop(key, None)
    import rclpy

    rclpy.init()
    follower = None
    try:
        follower = SentenceFollower()
        problem = follower.wait_ready(args.wait)
        if problem:
            print(f"say: {problem}", file=sys.stderr)
            return EXIT_NO_SUITE
        progress = None if args.quiet else (lambda text: print(text, flush=True))
        if args.seed >= 0 and not follower.uses_action:
            print(f"say: --seed needs the {PERFORM_ACTION} action, which no language node serves here "
                  "(run t2a-build-interfaces where the suite runs)", file=sys.stderr)
            return EXIT_NO_SUITE
        o = follower.send(args.sentence, seed=args.seed)
        if progress:
            shown = args.sentence if len(args.sentence) <= 80 else args.sentence[:77] + "..."
            how = f"as a goal of {PERFORM_ACTION}" if o.goal is not None else f"on {SENTENCE_TOPIC}"
            progress(f"[ 0.000 s] sent {how}: {shown!r}")
        try:
            follower.follow(o, args.timeout, progress)
        except KeyboardInterrupt:
            if follower.cancel(o):
                print("canceled: the robot holds where it is", flush=True)
            return 130
        print(o.summary(), flush=True)
        return o.code
    except KeyboardInterrupt:
        return 130
    finally:
        if follower is not None:
            follower.close()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
