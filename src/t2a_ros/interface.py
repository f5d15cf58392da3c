"""The suite's ROS 2 interface, defined once: node names, topics, QoS profiles, status vocabulary.

Every node and tool takes these names from here; no other module of ``t2a_ros`` spells a
topic. This module imports only ``rclpy.qos`` (no pybullet, no torch, no message packages),
so a tool can import it cheaply.

Data flow (message types in :data:`TOPIC_TYPES`)::

    SENTENCE_TOPIC -> LANGUAGE_NODE -> POSE_TOPIC (+ SKELETON_TOPIC) -> RETARGET_NODE
        -> TRAJECTORY_TOPIC -> BRIDGE_NODE -> JOINT_STATES_TOPIC (+ CLOCK_TOPIC with sim time)
    every node -> STATUS_TOPIC

Statuses (diagnostic_msgs/DiagnosticStatus on :data:`STATUS_TOPIC`): ``name`` the node,
``level`` OK/WARN/ERROR, ``message`` for a person, ``values`` with at least
:data:`REQUEST_KEY`, :data:`SENTENCE_KEY`, :data:`STAGE_KEY` (one of :class:`Stage`) and
:data:`REASON_KEY` when rejected, superseded or failed; the bridge adds :data:`TRAJECTORY_KEY`
and, when done, :data:`OUTCOME_KEY` (one of :class:`Outcome`).

Request ids. The language node gives every sentence it receives an id, ``<start>-<k>``:
``<start>`` the node's start time in Unix milliseconds, hexadecimal, ``<k>`` a counter from 1
(unique across restarts of the node, readable, sortable within one run). The id travels

* in every ``/t2a/status`` message about that sentence, of every node (:data:`REQUEST_KEY`);
* in the pose sequence as a third ``layout.dim``, label ``request:<id>`` (:data:`REQUEST_PREFIX`),
  size 1, stride 1: the data is a (T, 24, 1) array, laid out exactly as the (T, 24) one, and a
  message with only the two dims ``frame``, ``pose`` is still accepted (no request id);
* in the trajectory's ``header.frame_id`` as ``request:<id>`` (a joint-space trajectory has no
  reference frame; JTC ignores the field). An empty frame_id is a trajectory of no request.

Downstream nodes learn a request's sentence from the language node's statuses
(:class:`t2a_ros.status.SentenceBook`), so their statuses carry it too.

Actions (:data:`ACTION_TYPES`): the bridge serves :data:`FOLLOW_JOINT_TRAJECTORY_ACTION`, the language
node :data:`PERFORM_ACTION` (a goal is a sentence; its request id is in its feedback and result).

Every request ends with exactly one of :data:`FINAL_STAGES`: ``done`` (the bridge, with an outcome),
``rejected`` (bad input, any node), ``superseded`` (a newer request replaced it in a node's
one-slot queue before it was worked on) or ``failed`` (a node the request needs is missing:
no subscriber on the next topic, or no answer within :data:`DOWNSTREAM_TIMEOUT_S`). Requests that a node's
one-slot queue drops in a burst are reported together, in batch statuses (stage ``superseded``, their ids in
:data:`REQUESTS_KEY`, :func:`status_requests`), so that a flood of sentences does not flood the status topic.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# -- node names ------------------------------------------------------------------------------

LANGUAGE_NODE = "t2a_language"
RETARGET_NODE = "t2a_retarget"
BRIDGE_NODE = "baxter_bridge"
RECORD_NODE = "t2a_record"
VIEWER_NODE = "t2a_viewer"  #: the browser view (t2a_ros.viewer)
#: the suite's nodes, in the order the bring-up starts them (the robot first, so a joint
#: state exists when the rest are up)
SUITE_NODES = (BRIDGE_NODE, RETARGET_NODE, LANGUAGE_NODE)

# -- topics ----------------------------------------------------------------------------------

SENTENCE_TOPIC = "/t2a/sentence"
POSE_TOPIC = "/t2a/pose_sequence"
SKELETON_TOPIC = "/t2a/skeleton"
STATUS_TOPIC = "/t2a/status"
TRAJECTORY_TOPIC = "/baxter/joint_trajectory"
JOINT_STATES_TOPIC = "/baxter/joint_states"
CLOCK_TOPIC = "/clock"  #: only while the bridge runs on simulated time

#: topic -> message type, as ``ros2 topic`` names it
TOPIC_TYPES = {
    SENTENCE_TOPIC: "std_msgs/msg/String",
    POSE_TOPIC: "std_msgs/msg/Float32MultiArray",
    SKELETON_TOPIC: "visualization_msgs/msg/MarkerArray",
    STATUS_TOPIC: "diagnostic_msgs/msg/DiagnosticStatus",
    TRAJECTORY_TOPIC: "trajectory_msgs/msg/JointTrajectory",
    JOINT_STATES_TOPIC: "sensor_msgs/msg/JointState",
    CLOCK_TOPIC: "rosgraph_msgs/msg/Clock",
}

# -- actions -----------------------------------------------------------------------------------

#: the bridge's control_msgs/action/FollowJointTrajectory (joint_trajectory_controller's action)
FOLLOW_JOINT_TRAJECTORY_ACTION = "/baxter/follow_joint_trajectory"
#: the language node's t2a_interfaces/action/Perform: a sentence, acted out
PERFORM_ACTION = "/t2a/perform"

#: action -> action type, as ``ros2 action`` names it. The packages are generated into the venv at
#: install by ``t2a-build-interfaces`` (:mod:`t2a_ros.build_interfaces`); without them the suite runs on
#: its topics alone (:func:`t2a_ros.actions.action_type` says why)
ACTION_TYPES = {
    FOLLOW_JOINT_TRAJECTORY_ACTION: "control_msgs/action/FollowJointTrajectory",
    PERFORM_ACTION: "t2a_interfaces/action/Perform",
}

# -- QoS -------------------------------------------------------------------------------------

#: the data topics (sentence, pose sequence, skeleton, trajectory) and the bridge's joint-state
#: and clock writers: reliable, keep the last 10 (rclpy's default profile)
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: the readers of requests (the language node's sentences, the retarget node's pose sequences, the bridge's
#: trajectories): reliable, keep all. A reader that keeps all never drops a message it has not taken: when its
#: queue is full DDS holds the writer back (the samples are resent), so a burst of any size reaches the node and
#: every sentence gets an id. The work runs off the executor (t2a_ros.run.LatestWork), so each reader takes a
#: message at once. (100 deep, keep last: 114 of a burst of 2,000 sentences got an id, the others vanished)
REQUEST_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
#: statuses: reliable, a deeper queue (several nodes report per request), volatile
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: the nodes' own status readers (answers from downstream, sentences of requests): reliable, 1,000 deep, so a
#: burst of statuses does not push out the one answer a node waits for (50 deep, the language node missed
#: t2a_retarget's answer in a flood and reported a request failed that had already ended)
STATUS_READER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.VOLATILE)
#: a reader of the latest joint state (the retarget node); best effort accepts both reliable
#: and best-effort joint-state writers
JOINT_STATES_LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                                     reliability=ReliabilityPolicy.BEST_EFFORT)
#: a reader that follows every joint state (say, the demo): best effort, 100 deep
JOINT_STATES_FOLLOW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                     reliability=ReliabilityPolicy.BEST_EFFORT)
#: the recorder's readers: reliable (the suite's writers are), 200 deep, volatile
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)

#: topic -> the profile the suite's writers use on it
TOPIC_QOS = {
    SENTENCE_TOPIC: RELIABLE_QOS,
    POSE_TOPIC: RELIABLE_QOS,
    SKELETON_TOPIC: RELIABLE_QOS,
    STATUS_TOPIC: STATUS_QOS,
    TRAJECTORY_TOPIC: RELIABLE_QOS,
    JOINT_STATES_TOPIC: RELIABLE_QOS,
    CLOCK_TOPIC: RELIABLE_QOS,
}


# -- what each node publishes and subscribes (the bring-up's readiness check) ----------------

@dataclass(frozen=True)
class NodeInterface:
    """The topics a node has once it is up (optional ones, like ``/clock``, left out), and ``serves``:
    a topic it publishes on unasked once it works, so that it is up only when a message on it has been
    heard (the bridge creates its writers before its physics thread runs; its joint states show that
    the robot is simulated)."""

    publishes: tuple[str, ...]
    subscribes: tuple[str, ...]
    serves: str = ""


NODE_INTERFACES = {
    LANGUAGE_NODE: NodeInterface(publishes=(STATUS_TOPIC, POSE_TOPIC, SKELETON_TOPIC), subscribes=(SENTENCE_TOPIC,)),
    RETARGET_NODE: NodeInterface(publishes=(STATUS_TOPIC, TRAJECTORY_TOPIC),
                                 subscribes=(JOINT_STATES_TOPIC, POSE_TOPIC)),
    BRIDGE_NODE: NodeInterface(publishes=(STATUS_TOPIC, JOINT_STATES_TOPIC), subscribes=(TRAJECTORY_TOPIC,),
                               serves=JOINT_STATES_TOPIC),
    #: not one of SUITE_NODES: started by ``bringup --viewer`` or by hand
    VIEWER_NODE: NodeInterface(publishes=(SENTENCE_TOPIC,), subscribes=(JOINT_STATES_TOPIC, POSE_TOPIC, STATUS_TOPIC)),
}

# -- status vocabulary -----------------------------------------------------------------------


class Stage(StrEnum):
    """A request's stages, in pipeline order (``rejected``, ``superseded`` and ``failed`` can end any of them)."""

    ACCEPTED = "accepted"
    GENERATED = "generated"
    RETARGETED = "retargeted"
    EXECUTING = "executing"
    DONE = "done"
    REJECTED = "rejected"
    SUPERSEDED = "superseded"  #: replaced by a newer request before a node worked on it
    FAILED = "failed"  #: a node it needs is missing (the reason names it)


class Outcome(StrEnum):
    """How the bridge's ``done`` ended (the :data:`OUTCOME_KEY` value)."""

    SUCCEEDED = "succeeded"
    PREEMPTED = "preempted"  #: replaced by a newer trajectory
    ABORTED = "aborted"  #: a tracking tolerance exceeded


STAGES = tuple(s.value for s in Stage)
#: the stages that end a request: every request gets one of these from some node
FINAL_STAGES = (Stage.DONE.value, Stage.REJECTED.value, Stage.SUPERSEDED.value, Stage.FAILED.value)
OUTCOMES = tuple(o.value for o in Outcome)

#: status value keys
REQUEST_KEY = "request"  #: the request id (see the module docstring)
SENTENCE_KEY = "sentence"
STAGE_KEY = "stage"
REASON_KEY = "reason"
TRAJECTORY_KEY = "trajectory"  #: the bridge's id of the trajectory
MODEL_KEY = "model"  #: the language node's generated status: the kind of model that generated the action
#: a batch status (several requests superseded at once, :func:`status_requests`): their ids, comma-separated;
#: its ``request`` and ``sentence`` are empty
REQUESTS_KEY = "requests"
OUTCOME_KEY = "outcome"
#: the latency path's hand-overs (bench/bench_latency.py): ``time.monotonic()`` (s; CLOCK_MONOTONIC, one clock for
#: every process of the machine) when the node got the request's message and when it handed its result on (the
#: language node: pose sequence published; the retarget node: trajectory published; the bridge: trajectory checked
#: and given to the simulator)
RECEIVED_KEY = "received_mono"
HANDED_KEY = "handed_mono"
#: the bridge only: when its work thread took the trajectory up (after the queue from the subscription's thread)
PICKED_KEY = "picked_mono"
#: statuses and log lines carry the first this many characters of a sentence
SENTENCE_SHOWN = 200
#: the prefix of the request id in the pose sequence's third dim label and the trajectory's frame_id
REQUEST_PREFIX = "request:"
#: s: a generated request that no retarget node has answered (by a status of that request)
#: within this is reported ``failed`` by the language node; with no subscriber on the pose
#: topic at all it fails at once
DOWNSTREAM_TIMEOUT_S = 10.0
#: s: how long a downstream node waits for a request's sentence (from the language node's
#: statuses) before it handles the request's message without it
SENTENCE_WAIT_S = 0.3
#: s: how long the bring-up looks for suite nodes already on the domain before it starts its own
#: (2 s missed a running suite once in a loaded CI run: discovery of its participants took longer)
NAME_CHECK_S = 4.0


def status_requests(values: dict) -> list[str]:
    """The request ids a status is about: its ``request``, or the ids of a batch status (:data:`REQUESTS_KEY`)."""
    if values.get(REQUEST_KEY):
        return [values[REQUEST_KEY]]
    batch = values.get(REQUESTS_KEY, "")
    return [r for r in batch.split(",") if r]


def request_tag(request: str) -> str:
    """``request:<id>`` (empty for no request)."""
    return f"{REQUEST_PREFIX}{request}" if request else ""


def request_of_tag(tag: str) -> str:
    """The id in a ``request:<id>`` tag; empty when the tag is not one."""
    return tag[len(REQUEST_PREFIX):] if tag.startswith(REQUEST_PREFIX) else ""
