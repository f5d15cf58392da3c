"""The language node's ``t2a_interfaces/action/Perform`` server: a sentence, acted out by the suite.

Served at :data:`t2a_ros.interface.PERFORM_ACTION` by ``t2a_language`` when the type is built
(``t2a-build-interfaces``). A goal is a sentence (and a seed, -1 for a fresh z); it becomes a request
exactly like a message on ``/t2a/sentence`` (:meth:`t2a_ros.language_node.LanguageNode.submit`), and the
goal follows that request's ``/t2a/status`` messages, of every node:

* feedback: the request id, the furthest stage reached (accepted, generated, retargeted, executing,
  done) and a progress from 0 to 1 (the stages, then the share of the trajectory's duration executed,
  10 times a second while it runs);
* result: ``success`` when the bridge reports ``done`` with outcome ``succeeded``; otherwise the
  ``message`` says what ended it (rejected, superseded, failed, a trajectory preempted or aborted).
  ``duration`` and ``slowdown`` are the retarget node's (the trajectory's duration, s, and its
  slow-down against the generated 3.2 s);
* cancel: when the request's trajectory runs (or as soon as it starts) the node publishes a hold on
  ``/baxter/joint_trajectory``: every joint at its latest ``/baxter/joint_states`` position (within its
  URDF limits),
  :data:`HOLD_S` s ahead, which replaces the running trajectory, so the robot stops where it is; the goal
  ends canceled once the request has ended (its trajectory preempted by the hold).

All of it runs on the node's executor thread (statuses, timer, the goal's coroutine).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.task import Future
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from .interface import (BRIDGE_NODE, FINAL_STAGES, JOINT_STATES_LATEST_QOS, JOINT_STATES_TOPIC, OUTCOME_KEY,
                        PERFORM_ACTION, REASON_KEY, RELIABLE_QOS, RETARGET_NODE, STAGE_KEY, STATUS_READER_QOS,
                        STATUS_TOPIC, TRAJECTORY_TOPIC, Outcome, Stage, status_requests)
from .rostime import duration_msg
from .run import ReadOnDemand, take_all
from .status import status_values

#: s: how far ahead the hold of a cancel lies (a stop from the current setpoint over this time)
HOLD_S = 0.1
#: the pipeline's stages in order, and the progress each stands for once reached
PROGRESS = {Stage.ACCEPTED.value: 0.05, Stage.GENERATED.value: 0.15, Stage.RETARGETED.value: 0.3,
            Stage.EXECUTING.value: 0.3, Stage.DONE.value: 1.0}
ORDER = tuple(PROGRESS)
FEEDBACK_PERIOD_S = 0.1  #: while the trajectory runs


@dataclass(eq=False)
class _Goal:
    handle: object  #: rclpy ServerGoalHandle
    request: str = ""
    stage: str = ""
    progress: float = 0.0
    duration: float = 0.0  #: s, the retarget node's
    slowdown: float = 0.0
    t_executing: float | None = None  #: time.monotonic() of the bridge's 'executing'
    cancel_requested: bool = False
    held: bool = False
    done: Future = field(default_factory=Future)  #: set to (success, message, canceled)


class PerformServer:
    """Perform on a :class:`t2a_ros.language_node.LanguageNode`."""

    def __init__(self, node, action_cls, max_seed: int):
        self.node, self.P, self.max_seed = node, action_cls, max_seed
        self._goals: dict[str, _Goal] = {}  #: request id -> goal
        self._by_goal: dict[bytes, _Goal] = {}
        self._state: JointState | None = None
        # a hold lies within the URDF limits: a joint resting at a limit (a gripper finger) reads a hair outside it
        from baxter_sim.robot import joint_limits

        limits = joint_limits()
        self._range = {n: (lo, hi) for n, lo, hi in zip(limits.names, limits.lower, limits.upper)}
        node.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._on_status, STATUS_READER_QOS)
        # read on demand (a hold only): taken by the executor, the 100 Hz states cost the idle node 14% of a core
        # and took the GIL from the generation thread
        self._states = node.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_state,
                                                JOINT_STATES_LATEST_QOS, callback_group=ReadOnDemand())
        self._hold_pub = node.create_publisher(JointTrajectory, TRAJECTORY_TOPIC, RELIABLE_QOS)
        node.create_timer(FEEDBACK_PERIOD_S, self._on_timer)
        self.server = ActionServer(node, action_cls, PERFORM_ACTION, execute_callback=self._execute,
                                   goal_callback=lambda goal: GoalResponse.ACCEPT, cancel_callback=self._on_cancel)

    async def _execute(self, handle):
        g = _Goal(handle)
        sentence, seed = handle.request.sentence, int(handle.request.seed)
        if not -1 <= seed <= self.max_seed:
            handle.abort()
            return self.P.Result(success=False, message=f"seed {seed} is out of range: -1 (a fresh z) "
                                                       f"or 0 to {self.max_seed}")
        g.request = self.node.submit(sentence, seed=None if seed < 0 else seed)
        self._goals[g.request] = g
        self._by_goal[bytes(handle.goal_id.uuid)] = g
        success, message, canceled = await g.done
        self._goals.pop(g.request, None)
        self._by_goal.pop(bytes(handle.goal_id.uuid), None)
        if success:
            handle.succeed()
        elif canceled and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return self.P.Result(success=success, message=message, request=g.request, duration=g.duration,
                             slowdown=g.slowdown)

    def _feedback(self, g: _Goal) -> None:
        g.handle.publish_feedback(self.P.Feedback(request=g.request, stage=g.stage, progress=float(g.progress)))

    def _on_state(self, msg: JointState) -> None:
        self._state = msg

    def _on_status(self, msg: DiagnosticStatus) -> None:
        v = status_values(msg)
        for request in status_requests(v):  # its own, or the requests of a batch status (superseded together)
            self._on_request_status(msg, self._goals.get(request), v)

    def _on_request_status(self, msg: DiagnosticStatus, g: "_Goal | None", v: dict) -> None:
        if g is None or g.done.done():
            return
        stage = v.get(STAGE_KEY, "")
        if msg.name == RETARGET_NODE and stage == Stage.RETARGETED:
            g.duration, g.slowdown = float(v.get("duration_s", 0.0)), float(v.get("slowdown", 0.0))
        if msg.name == BRIDGE_NODE and stage == Stage.EXECUTING:
            g.t_executing = time.monotonic()
            if g.cancel_requested:
                self._hold(g)
        if stage in FINAL_STAGES and (stage != Stage.DONE or msg.name == BRIDGE_NODE):
            self._finish(g, msg.name, stage, v, msg.message)
            return
        if stage in ORDER and not (msg.name == BRIDGE_NODE and stage == Stage.ACCEPTED):  # that one: scheduled
            if not g.stage or ORDER.index(stage) > ORDER.index(g.stage):
                g.stage, g.progress = stage, PROGRESS[stage]
                self._feedback(g)

    def _finish(self, g: _Goal, node: str, stage: str, v: dict, message: str) -> None:
        ok = stage == Stage.DONE and v.get(OUTCOME_KEY) == Outcome.SUCCEEDED
        if ok:
            g.stage, g.progress = Stage.DONE.value, 1.0
            self._feedback(g)
            text = f"done: {message}"
        elif g.cancel_requested:
            text = "canceled" + ("; the robot holds where it is" if g.held else " before the robot moved")
        elif stage == Stage.DONE:
            text = f"{v.get(OUTCOME_KEY, '')} by {node}: {v.get(REASON_KEY) or message}"
        else:
            text = f"{stage} by {node}: {v.get(REASON_KEY) or message}"
        g.done.set_result((ok, text, g.cancel_requested and not ok))

    def _on_timer(self) -> None:
        now = time.monotonic()
        for g in list(self._goals.values()):
            if g.stage == Stage.EXECUTING and g.t_executing is not None and not g.done.done():
                share = min(1.0, (now - g.t_executing) / g.duration) if g.duration > 0 else 0.0
                g.progress = PROGRESS[Stage.EXECUTING.value] + (1.0 - PROGRESS[Stage.EXECUTING.value]) * share
                self._feedback(g)

    def _on_cancel(self, handle) -> CancelResponse:
        g = self._by_goal.get(bytes(handle.goal_id.uuid))
        if g is None or g.done.done():
            return CancelResponse.REJECT
        g.cancel_requested = True
        if g.t_executing is not None:
            self._hold(g)
        return CancelResponse.ACCEPT

    def _hold(self, g: _Goal) -> None:
        """Stop the robot where it is: a one-point trajectory at the latest joint state (no request id)."""
        for msg in take_all(self._states):
            self._on_state(msg)
        st = self._state
        if st is None or len(st.position) != len(st.name):
            self.node.get_logger().error(f"cannot stop the robot for canceled request {g.request}: no joint state "
                                         f"on {JOINT_STATES_TOPIC}")
            return
        names = [n for n in st.name if n in self._range]
        q = [min(max(float(x), self._range[n][0]), self._range[n][1]) for n, x in zip(st.name, st.position)
             if n in self._range]
        msg = JointTrajectory(joint_names=names)
        msg.points = [JointTrajectoryPoint(positions=q, velocities=[0.0] * len(names),
                                           time_from_start=duration_msg(HOLD_S))]
        self._hold_pub.publish(msg)
        g.held = True
        self.node.get_logger().info(f"request {g.request} canceled by its action client: holding the robot")

    def close(self) -> None:
        self.server.destroy()
