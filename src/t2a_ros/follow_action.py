"""The bridge's ``control_msgs/action/FollowJointTrajectory`` server, with joint_trajectory_controller's semantics.

Served at :data:`t2a_ros.interface.FOLLOW_JOINT_TRAJECTORY_ACTION` by ``baxter_bridge`` when the type is
built (``t2a-build-interfaces``). A goal runs on the same simulator, through the same checks, as a
``/baxter/joint_trajectory`` message; the newest of either replaces what runs.

* Every goal is accepted, then checked on a thread of its own (the newest first: a goal still
  waiting for its check when a newer one comes ends aborted, "superseded"). A failed check ends
  it aborted with ``error_code`` INVALID_JOINTS (no, unknown or duplicate joint names, multi-DOF
  joints), OLD_HEADER_TIMESTAMP (stamped so far back that it would have ended already) or
  INVALID_GOAL (anything else the topic refuses: limits, speeds, timing, a jump from where the
  robot is, a path into self-collision, a stamp past the horizon; bad tolerances), and
  ``error_string`` naming the problem. (ROS 2's goal response carries no reason, so a goal is not
  refused at that step.)
* Tolerances: the goal's ``path_tolerance`` and ``goal_tolerance`` per joint (position and
  velocity; 0 keeps the bridge's default, -1 removes it; acceleration is not checked: the robot
  reports none) and ``goal_time_tolerance`` (0: the default) over the bridge's defaults
  (:data:`baxter_sim.safety.DEFAULT_TOLERANCES`). The result is SUCCESSFUL, PATH_TOLERANCE_VIOLATED
  or GOAL_TOLERANCE_VIOLATED (aborted; the robot holds where it is), the error_string naming the joint.
* Feedback: desired (the setpoint), actual (measured) and error (desired - actual) of the goal's
  joints, every other physics tick (50 Hz at the default rate), from the start to the end.
* Cancel: the robot holds where it is (its setpoint); the goal ends canceled.
* Preemption: a newer goal, or a trajectory on the topic, that starts replaces the running goal,
  which ends aborted (INVALID_GOAL, as joint_trajectory_controller reports it), saying by what.

Threads: the executor runs the goal's coroutine, which only waits for its end; the check thread
validates and starts it; the bridge's reporter thread hands the simulator's events in
(:meth:`FollowJointTrajectoryServer.on_event`); a feedback thread publishes feedback.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.task import Future
from trajectory_msgs.msg import JointTrajectoryPoint

from baxter_sim.safety import DEFAULT_TOLERANCES, JointTolerance, Tolerances
from baxter_sim.sim import TrajectoryEvent
from baxter_sim.validate import MAX_POINTS, JointNamesError, TrajectoryError

from .convert import trajectory_arrays, trajectory_request
from .interface import FOLLOW_JOINT_TRAJECTORY_ACTION, TRAJECTORY_TOPIC
from .rostime import duration_msg, seconds
from .run import LatestWork

#: physics ticks between two feedback messages (at the default 100 Hz joint states: 50 Hz)
FEEDBACK_EVERY_TICKS = 2
CANCELED_REASON = "canceled by its action client"


class GoalError(ValueError):
    """A goal that cannot run: ``code`` is its FollowJointTrajectory result's error_code."""

    def __init__(self, code: int, text: str):
        super().__init__(text)
        self.code = code


def goal_tolerances(goal, result_cls, default: Tolerances = DEFAULT_TOLERANCES,
                    joints: tuple[str, ...] = ()) -> Tolerances:
    """The tolerances of a FollowJointTrajectory goal over ``default``, JTC's way: per joint, 0 keeps the
    default, -1 removes it, a positive value replaces it; ``goal_time_tolerance`` 0 keeps the default.
    GoalError (INVALID_GOAL) for a negative value other than -1, a non-finite one, or a joint not in ``joints``
    (the robot's; a tolerance of a joint the trajectory leaves out has no effect, as in the controller)."""
    def one(kind: str, value: float, name: str) -> float:
        if not math.isfinite(value) or (value < 0 and value != -1.0):
            raise GoalError(result_cls.INVALID_GOAL, f"{kind} of {name} is {value:g}: a tolerance is > 0, "
                            "0 (the default) or -1 (none)")
        return math.inf if value == -1.0 else value

    def table(kind: str, items, default_position: float) -> tuple[tuple[str, JointTolerance], ...]:
        out = {}
        for t in items:
            if t.name not in joints:
                raise GoalError(result_cls.INVALID_GOAL, f"{kind} names joint {t.name!r}, which is not one of "
                                f"Baxter's joints {list(joints)}")
            pos = one(f"{kind}.position", t.position, t.name)
            vel = one(f"{kind}.velocity", t.velocity, t.name)
            one(f"{kind}.acceleration", t.acceleration, t.name)  # checked for sense; the robot measures none
            out[t.name] = JointTolerance(position=pos if pos != 0 else default_position,
                                         velocity=vel if vel != 0 else math.inf)
        return tuple(out.items())

    gt = seconds(goal.goal_time_tolerance)
    if not math.isfinite(gt) or gt < 0:
        raise GoalError(result_cls.INVALID_GOAL, f"goal_time_tolerance is {gt:g} s; it must be >= 0 (0: the default)")
    return Tolerances(path=default.path, goal=default.goal, goal_time=gt if gt > 0 else default.goal_time,
                      path_joints=table("path_tolerance", goal.path_tolerance, default.path),
                      goal_joints=table("goal_tolerance", goal.goal_tolerance, default.goal))


@dataclass(eq=False)
class _Run:
    """One goal, from its acceptance to its result."""

    handle: object  #: rclpy ServerGoalHandle
    done: Future = field(default_factory=Future)  #: set to (state, error_code, error_string)
    tid: int | None = None  #: the simulator's trajectory id, once started
    started: bool = False  #: the trajectory is executing (feedback flows)
    idx: np.ndarray | None = None  #: the goal's joints in the simulator's order
    names: tuple[str, ...] = ()
    cancel_requested: bool = False
    preempted_by: str = ""


class FollowJointTrajectoryServer:
    """FollowJointTrajectory on a :class:`t2a_ros.bridge_node.BridgeNode` (its simulator, clock, statuses)."""

    def __init__(self, node, action_cls, horizon: float):
        self.node, self.sim, self.F = node, node.sim, action_cls
        self.R = action_cls.Result
        self.horizon = horizon  #: s: the farthest a stamp may lie ahead
        self._lock = threading.Lock()
        self._by_tid: dict[int, _Run] = {}
        self._by_goal: dict[bytes, _Run] = {}
        self._ticks = 0
        # wakes the executor when another thread ends a goal (rclpy re-polls a waiting coroutine on a wake)
        self._wake = node.create_guard_condition(lambda: None)
        self.work = LatestWork(self._check_and_start, node.get_logger(), name="goal check")
        self.server = ActionServer(node, action_cls, FOLLOW_JOINT_TRAJECTORY_ACTION, execute_callback=self._execute,
                                   goal_callback=lambda goal: GoalResponse.ACCEPT, cancel_callback=self._on_cancel)

    # -- executor thread
    async def _execute(self, handle):
        run = _Run(handle)
        with self._lock:
            self._by_goal[bytes(handle.goal_id.uuid)] = run
        old = self.work.put(run)
        if old is not None:
            self._end(old, "abort", self.R.INVALID_GOAL, "superseded by a newer goal before it was checked")
        state, code, text = await run.done
        with self._lock:
            self._by_goal.pop(bytes(handle.goal_id.uuid), None)
        if state == "succeed":
            handle.succeed()
        elif state == "canceled" and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return self.R(error_code=code, error_string=text)

    def _on_cancel(self, handle) -> CancelResponse:
        with self._lock:
            run = self._by_goal.get(bytes(handle.goal_id.uuid))
            if run is None or run.done.done():
                return CancelResponse.REJECT
            run.cancel_requested = True
            tid = run.tid
        if tid is not None:  # running or waiting: hold where it is (its end comes as an event)
            self.sim.cancel(CANCELED_REASON, only=tid)
        # else: the check thread sees the flag before it starts the goal
        return CancelResponse.ACCEPT

    # -- any thread
    def _end(self, run: _Run, state: str, code: int, text: str) -> None:
        with self._lock:
            if run.done.done():
                return
            run.done.set_result((state, code, text))
            if run.tid is not None:
                self._by_tid.pop(run.tid, None)
        self._wake.trigger()

    # -- the check thread
    def check(self, goal) -> tuple:
        """(trajectory, start sim time or None, tolerances, request id) of a goal, the topic's checks;
        GoalError with the result's error_code."""
        R = self.R
        msg = goal.trajectory
        if goal.multi_dof_trajectory.joint_names or goal.multi_dof_trajectory.points:
            raise GoalError(R.INVALID_JOINTS, "multi_dof_trajectory is not empty: Baxter has no multi-DOF joints")
        if goal.component_path_tolerance or goal.component_goal_tolerance:
            raise GoalError(R.INVALID_GOAL, "component tolerances apply to multi-DOF joints, which Baxter has none of")
        if len(msg.points) > MAX_POINTS:
            raise GoalError(R.INVALID_GOAL, f"trajectory has {len(msg.points)} points; the limit is {MAX_POINTS}")
        try:
            traj = self.sim.validate(*trajectory_arrays(msg))
        except JointNamesError as exc:
            raise GoalError(R.INVALID_JOINTS, str(exc)) from None
        except TrajectoryError as exc:
            raise GoalError(R.INVALID_GOAL, str(exc)) from None
        tol = goal_tolerances(goal, R, joints=self.sim.joint_names)
        now = self.node._now()
        stamp = seconds(msg.header.stamp)
        ahead = stamp - now if stamp > 0 else 0.0
        if stamp > 0 and stamp + traj.duration < now:
            raise GoalError(R.OLD_HEADER_TIMESTAMP, f"the trajectory ended before it arrived: stamped t={stamp:.3f} s, "
                            f"{traj.duration:.3f} s long, now t={now:.3f} s")
        if not ahead <= self.horizon:
            raise GoalError(R.INVALID_GOAL, f"stamped {ahead:.3f} s ahead (t={stamp:.3f} s); the horizon is "
                            f"{self.horizon:g} s")
        try:
            self.sim.check_motion(traj, check_collisions=self.node.check_collisions)
        except TrajectoryError as exc:
            raise GoalError(R.INVALID_GOAL, str(exc)) from None
        return traj, (self.sim.time + ahead if ahead > 0 else None), tol, trajectory_request(msg)

    def _check_and_start(self, run: _Run) -> None:
        request = trajectory_request(run.handle.request.trajectory)
        try:
            traj, start, tol, request = self.check(run.handle.request)
        except GoalError as exc:
            self._end(run, "abort", exc.code, str(exc))
            self.node.status.report("rejected", f"goal rejected: {exc}", reason=str(exc),
                                    **self.node._request(request))
            return
        except Exception as exc:  # a bad goal never takes the node down
            self._end(run, "abort", self.R.INVALID_GOAL, f"{type(exc).__name__}: {exc}")
            return
        with self._lock:
            if run.cancel_requested:
                canceled = True
            else:
                canceled = False
                for other in self._by_tid.values():  # the goal it replaces learns by what
                    other.preempted_by = other.preempted_by or "preempted by a newer goal"
        if canceled:
            self._end(run, "canceled", self.R.SUCCESSFUL, CANCELED_REASON + " before it started")
            return
        names = traj.joint_names
        run.names, run.idx = names, np.array([self.sim.limits.index(n) for n in names])
        with self.node._req_lock, self._lock:  # before the physics thread reports the start
            tid = self.sim.execute(traj, start_time=start, tolerances=tol, from_setpoint=True)
            run.tid = tid
            self._by_tid[tid] = run
            self.node._requests[tid] = request
            cancel = run.cancel_requested  # a cancel that came while it was being started
        if cancel:
            self.sim.cancel(CANCELED_REASON, only=tid)

    # -- the reporter thread
    def on_event(self, ev: TrajectoryEvent) -> None:
        """A trajectory event of the simulator (every one; those of no goal are ignored)."""
        with self._lock:
            run = self._by_tid.get(ev.id)
            if run is not None and ev.kind == "started":
                run.started = True
        if run is None or ev.kind == "started":
            return
        R, reason = self.R, ev.info.get("reason", "")
        if ev.kind == "done":
            self._end(run, "succeed", R.SUCCESSFUL, "")
        elif ev.kind == "aborted":
            code = R.GOAL_TOLERANCE_VIOLATED if ev.info.get("tolerance") == "goal" else R.PATH_TOLERANCE_VIOLATED
            self._end(run, "abort", code, reason)
        elif run.cancel_requested:
            self._end(run, "canceled", R.SUCCESSFUL, CANCELED_REASON + "; the robot holds where it is")
        else:
            why = run.preempted_by or f"preempted by a trajectory on {TRAJECTORY_TOPIC}"
            self._end(run, "abort", R.INVALID_GOAL, why)

    # -- the physics thread, between steps
    def on_tick(self, sim, stamp) -> None:
        """Feedback of the running goal, every :data:`FEEDBACK_EVERY_TICKS` ticks."""
        self._ticks += 1
        if self._ticks % FEEDBACK_EVERY_TICKS:
            return
        with self._lock:
            runs = [r for r in self._by_tid.values() if r.started and not r.done.done()]
        if not runs:
            return
        q_des, v_des = sim.setpoint()
        st = sim.state()
        for run in runs:
            i = run.idx
            fb = self.F.Feedback()
            fb.header.stamp = stamp
            fb.joint_names = list(run.names)
            t = duration_msg(0.0)
            fb.desired = JointTrajectoryPoint(positions=q_des[i].tolist(), velocities=v_des[i].tolist(),
                                              time_from_start=t)
            fb.actual = JointTrajectoryPoint(positions=st.position[i].tolist(), velocities=st.velocity[i].tolist(),
                                             time_from_start=t)
            fb.error = JointTrajectoryPoint(positions=(q_des[i] - st.position[i]).tolist(),
                                            velocities=(v_des[i] - st.velocity[i]).tolist(), time_from_start=t)
            run.handle.publish_feedback(fb)

    def close(self) -> None:
        self.work.close()
        self.server.destroy()
