"""``baxter_bridge``: the simulated Baxter on the wire, like a robot behind ros2_control's
joint_trajectory_controller.

Subscribes ``/baxter/joint_trajectory`` (trajectory_msgs/JointTrajectory), executes it in
:class:`baxter_sim.sim.BaxterSim` and publishes ``/baxter/joint_states``
(sensor_msgs/JointState, every Baxter joint by its URDF name) at ``rate`` Hz, plus
``/clock`` (rosgraph_msgs/Clock) when ``sim_time`` is on.

Before anything moves, a trajectory is validated (joints, limits, speeds:
:func:`baxter_sim.validate.validate_trajectory`) and checked against the robot's state
(:meth:`baxter_sim.sim.BaxterSim.check_motion`): a first point farther than its joint's
velocity limit allows in its ``time_from_start`` (plus ``JUMP_TOLERANCE``) is a jump, and a
path into self-collision (arm against arm, torso, head; the URDF meshes) is refused. While
it runs, ``baxter_sim.safety.DEFAULT_TOLERANCES`` (path and goal tolerances, rad) apply.

Status on ``/t2a/status``, values ``request`` (the request id from the trajectory's
``header.frame_id`` ``request:<id>``; empty for a trajectory of no request), ``sentence``
(learnt from the language node's statuses, :class:`t2a_ros.status.SentenceBook`; a trajectory
of a request whose sentence is not known yet waits at most :data:`t2a_ros.interface.SENTENCE_WAIT_S`
s for it, on the check thread), ``trajectory`` (the bridge's own id) and ``outcome``; every
trajectory received ends with ``done``, ``rejected`` or ``superseded``:

* ``accepted`` (OK) for a trajectory stamped in the future: "scheduled for t=..." with
  ``start_time`` (s, the clock in use); stamps more than :data:`SCHEDULE_HORIZON` s ahead
  are rejected;
* ``executing`` (OK) when it starts;
* ``done``: outcome ``succeeded`` (OK), ``preempted`` (WARN: replaced by a newer one) or
  ``aborted`` (ERROR: a tracking tolerance exceeded, ``reason`` says which; the robot holds
  where it is);
* ``rejected`` (ERROR) with the ``reason`` when it is invalid (the robot keeps holding);
* ``superseded`` (WARN) when a newer trajectory arrived before it was checked (trajectories are
  checked one at a time, on a thread of their own, the newest first).

Parameters (a set at run time takes effect at once or is refused with a reason; out of
range at start-up: exit code 2):
  rate (double, 100.0, 1 to 1000)   JointState publish rate, Hz (in sim time; whole physics steps); run time
  check_collisions (bool, true)     refuse trajectories whose path self-collides; run time
  gravity_compensation (bool, true) run time
  real_time (bool, true)            pace the physics to the wall clock; false: as fast as it goes; read-only
  sim_time (bool, false)            stamp messages with the sim time and publish /clock; read-only
  use_sim_time (bool, false)        ROS's own: true only with sim_time:=true (else exit 2); refused at run time
  gui (bool, false)                 open pybullet's window; read-only
  start_pose (string "neutral" | double[19] URDF order | double[14] right then left arm); read-only
  time_step (double, 0.001, 0.0001 to 0.05)  physics step, s; read-only

With the generated ``control_msgs`` (``t2a-build-interfaces``) it also serves
``/baxter/follow_joint_trajectory`` (control_msgs/action/FollowJointTrajectory, :mod:`t2a_ros.follow_action`):
goals run on the same simulator after the same checks, and the newest goal or topic trajectory replaces
what runs. Without it the node logs that it runs on topics only.

Physics runs in its own thread (:class:`baxter_sim.runner.RealTimeRunner`), which also
publishes the joint states between steps; a reporter thread turns its trajectory events into
statuses (so that reporting never delays a physics step); trajectories are checked on a thread
of their own; the executor only handles incoming messages.
A trajectory whose ``header.stamp`` is zero starts now; a stamp in the future (in the clock
in use) delays the start; a stamp in the past starts it now, and one more than
:data:`STALE_STAMP_S` s old is named in its ``executing`` status (WARN), as a stale stamp. The start is fixed on the
simulation's own clock when the trajectory arrives, so nothing that happens to a ROS clock
later can hold it back; the clock in use cannot change while the node runs.
"""

from __future__ import annotations

import queue
import sys
import threading
import time

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from diagnostic_msgs.msg import DiagnosticStatus

from baxter_sim.robot import ARM_JOINTS
from baxter_sim.runner import RealTimeRunner
from baxter_sim.safety import DEFAULT_TOLERANCES
from baxter_sim.sim import BaxterSim, TrajectoryEvent
from baxter_sim.validate import MAX_POINTS, TrajectoryError

from rclpy.serialization import deserialize_message

from .actions import action_type
from .convert import MAX_TRAJECTORY_BYTES, trajectory_arrays, trajectory_header, trajectory_request
from .interface import (BRIDGE_NODE, CLOCK_TOPIC, FOLLOW_JOINT_TRAJECTORY_ACTION, HANDED_KEY, JOINT_STATES_TOPIC,
                        PICKED_KEY, RECEIVED_KEY,
                        REQUEST_READER_QOS, SENTENCE_WAIT_S, TOPIC_QOS, TRAJECTORY_TOPIC, Outcome)
from .rostime import seconds, time_msg
from .run import LatestWork, release_freed_memory, spin_node
from .status import SentenceBook, StatusReporter, SupersededReports

#: s: a trajectory stamped farther ahead than this is rejected
SCHEDULE_HORIZON = 60.0
#: s: a trajectory stamped longer ago than this starts on arrival, and its executing status says the stamp was stale
STALE_STAMP_S = 0.5
#: why the bridge refuses ``use_sim_time`` other than through ``sim_time`` (at start-up: exit 2; at run time: refused)
USE_SIM_TIME_REASON = ("the bridge is the simulation and its clock: start it with sim_time:=true to stamp "
                       f"messages with the sim time and publish {CLOCK_TOPIC} (use_sim_time:=true alone would "
                       "follow a clock nobody publishes)")
RATE_RANGE = (1.0, 1000.0)  #: Hz
TIME_STEP_RANGE = (0.0001, 0.05)  #: s


def _param(description: str, bounds: tuple[float, float] | None = None, read_only: bool = False,
           **kw) -> ParameterDescriptor:
    ranges = {}
    if bounds is not None:
        lo, hi = bounds
        description += f" ({lo:g} to {hi:g})"
        ranges["floating_point_range"] = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    if read_only:
        description += "; read-only: restart the node to change it"
    return ParameterDescriptor(description=description, read_only=read_only, **ranges, **kw)


class BridgeNode(Node):
    TRAJECTORY_TOPIC = TRAJECTORY_TOPIC
    JOINT_STATES_TOPIC = JOINT_STATES_TOPIC
    CLOCK_TOPIC = CLOCK_TOPIC

    def __init__(self):
        super().__init__(BRIDGE_NODE)
        try:
            self.declare_parameter("rate", 100.0, _param("JointState publish rate, Hz", RATE_RANGE))
            self.declare_parameter("check_collisions", True, _param(
                "refuse trajectories whose path brings the arms into self-collision"))
            self.declare_parameter("gravity_compensation", True, _param(
                "add the gravity torque to the joint motors, as Baxter's controllers do"))
            self.declare_parameter("real_time", True, _param(
                "pace the physics to the wall clock (false: as fast as it goes)", read_only=True))
            self.declare_parameter("sim_time", False, _param(
                f"stamp messages with the sim time and publish {CLOCK_TOPIC}", read_only=True))
            self.declare_parameter("gui", False, _param("open pybullet's window", read_only=True))
            self.declare_parameter("start_pose", "neutral", _param(
                'start pose: "neutral", "zero", "tucked", 19 values (URDF order) or 14 (right then left arm)',
                read_only=True, dynamic_typing=True))
            self.declare_parameter("time_step", 0.001, _param("physics step, s", TIME_STEP_RANGE, read_only=True))
            rate = float(self.get_parameter("rate").value)
            time_step = float(self.get_parameter("time_step").value)
            self._check_rate(rate, time_step)
            self.check_collisions = bool(self.get_parameter("check_collisions").value)
            self.sim_time = bool(self.get_parameter("sim_time").value)
            if self.get_parameter("use_sim_time").value and not self.sim_time:
                raise ValueError(USE_SIM_TIME_REASON)
            start_pose = self._start_pose(self.get_parameter("start_pose").value)
            # the bridge renders nothing: the visual meshes only for pybullet's window
            self.sim = BaxterSim(gui=bool(self.get_parameter("gui").value), start_pose=start_pose, time_step=time_step,
                                 gravity_compensation=bool(self.get_parameter("gravity_compensation").value),
                                 visuals=False)
            if self.check_collisions:
                self.sim.load_path_checker()
        except (InvalidParameterValueException, InvalidParameterTypeException, ValueError, RuntimeError) as exc:
            self.get_logger().fatal(f"cannot start: {exc}")
            raise SystemExit(2) from None
        self.add_on_set_parameters_callback(self._on_set_parameters)
        for line in self.sim.native_output:  # pybullet's own output while it loaded the URDF
            self.get_logger().debug(f"pybullet: {line}")
        self.status = StatusReporter(self)
        # the status reader: the check thread waits on it for a trajectory's sentence
        self.sentences = SentenceBook(self)
        # trajectory id -> request id; the check thread writes it under this lock around
        # sim.execute, so the physics thread's report of the start finds it
        self._req_lock = threading.Lock()
        self._requests: dict[int, str] = {}
        self._notes: dict[int, str] = {}  #: trajectory id -> what its executing status adds (a stale stamp)
        #: trajectory id -> its executing status's latency values (RECEIVED_KEY, PICKED_KEY, HANDED_KEY, check_ms)
        self._times: dict[int, dict] = {}
        self.pub_states = self.create_publisher(JointState, self.JOINT_STATES_TOPIC, TOPIC_QOS[JOINT_STATES_TOPIC])
        self.pub_clock = (self.create_publisher(Clock, self.CLOCK_TOPIC, TOPIC_QOS[CLOCK_TOPIC])
                          if self.sim_time else None)
        # trajectories are checked on a thread of their own, the newest first: one that is still waiting
        # when a newer one arrives is superseded (a flood never builds a backlog of checks)
        self.traj_work = LatestWork(self._check_and_execute, self.get_logger(), name="trajectory check")
        self.superseded = SupersededReports(self.status, before="checked")
        # raw: the size is checked on the serialized message, before rclpy converts it (a 100,000-point trajectory
        # took 3 s to convert, holding the GIL, and the joint states stalled)
        self.create_subscription(JointTrajectory, self.TRAJECTORY_TOPIC, self._on_trajectory, REQUEST_READER_QOS,
                                 raw=True)
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._reporter = threading.Thread(target=self._report_events, name="reporter", daemon=True)
        self._reporter.start()
        # FollowJointTrajectory (t2a_ros.follow_action): goals run on the same simulator, after the same checks
        self.follow = None
        follow_type, why = action_type(FOLLOW_JOINT_TRAJECTORY_ACTION)
        if follow_type is None:
            self.get_logger().warning(f"topics only, no {FOLLOW_JOINT_TRAJECTORY_ACTION} action: {why}")
        else:
            from .follow_action import FollowJointTrajectoryServer

            self.follow = FollowJointTrajectoryServer(self, follow_type, SCHEDULE_HORIZON)
        self.runner = RealTimeRunner(self.sim, real_time=bool(self.get_parameter("real_time").value),
                                     tick_period=1.0 / rate, on_tick=self._on_tick)
        # said before the physics starts: the first joint state (which makes the bring-up say "ready") follows it
        self.get_logger().info(
            f"simulating Baxter: {len(self.sim.joint_names)} joints, step {self.sim.time_step * 1e3:g} ms, "
            f"joint states at {rate:g} Hz, {'real time' if self.runner.real_time else 'unpaced'}"
            f"{f', sim time on {CLOCK_TOPIC}' if self.sim_time else ''}")
        self.runner.start()
        self.create_timer(0.5, self._watchdog)

    @staticmethod
    def _check_rate(rate: float, time_step: float) -> None:
        if rate * time_step > 1.0 + 1e-9:
            raise ValueError(f"rate {rate:g} Hz is faster than the physics step ({time_step:g} s)")

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Run-time changes (ranges, types and read-only parameters are refused before this)."""
        values = {p.name: p.value for p in params}
        if "use_sim_time" in values:  # the node's clock must not jump under scheduled trajectories and stamps
            return SetParametersResult(successful=False, reason="use_sim_time cannot change at run time: "
                                       + USE_SIM_TIME_REASON)
        try:
            if "rate" in values:
                self._check_rate(float(values["rate"]), self.sim.time_step)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if "rate" in values:
            self.runner.set_tick_period(1.0 / float(values["rate"]))
        if "check_collisions" in values:
            self.check_collisions = bool(values["check_collisions"])
        if "gravity_compensation" in values:
            with self.sim.lock:
                self.sim.gravity_compensation = bool(values["gravity_compensation"])
        if values:
            self.get_logger().info(f"parameters set: {values}")
        return SetParametersResult(successful=True)

    def _start_pose(self, value):
        if isinstance(value, str):
            return value
        vals = list(value)
        if len(vals) == len(ARM_JOINTS):
            return dict(zip(ARM_JOINTS, vals))
        return vals  # resolve_pose checks the length

    # -- the clock in use
    def _now(self) -> float:
        return self.sim.time if self.sim_time else self.get_clock().now().nanoseconds * 1e-9

    # -- incoming trajectories (executor thread)
    def _request(self, request: str, wait: float = 0.0) -> dict:
        """The request values of a status: ``request`` and ``sentence``."""
        return {"request": request, "sentence": self.sentences.sentence(request, wait=wait)}

    def _on_trajectory(self, data: bytes) -> None:
        received = time.monotonic()
        request = ""
        try:
            request, _, points = trajectory_header(data)
            if len(data) > MAX_TRAJECTORY_BYTES:
                raise TrajectoryError(f"trajectory is {len(data)} bytes serialized; the limit is "
                                      f"{MAX_TRAJECTORY_BYTES}")
            if points > MAX_POINTS:
                raise TrajectoryError(f"trajectory has {points} points; the limit is {MAX_POINTS}")
            msg = deserialize_message(data, JointTrajectory)
        except Exception as exc:  # refused before it is converted; a bad message never takes the node down
            why = str(exc) if isinstance(exc, TrajectoryError) else f"malformed trajectory: {exc}"
            self.status.report("rejected", f"trajectory rejected: {why}", reason=why, **self._request(request))
            if len(data) > 1_000_000:
                del data
                release_freed_memory()  # the message's buffers: glibc kept 19 MB of a 4.8 MB message's copies
            return
        old = self.traj_work.put((msg, received))
        if old is not None:
            request = trajectory_request(old[0])
            self.superseded.add(request, self.sentences.sentence(request), trajectory_request(msg))

    def _check_and_execute(self, item: tuple[JointTrajectory, float]) -> None:
        msg, received = item
        picked = time.monotonic()
        # learn the sentence now (waiting at most SENTENCE_WAIT_S): the physics thread's reports only look it up
        req = self._request(trajectory_request(msg), wait=SENTENCE_WAIT_S)
        try:
            names, pos, vel, times = trajectory_arrays(msg)
            traj = self.sim.validate(names, pos, vel, times)
            stamp = seconds(msg.header.stamp)
            ahead = stamp - self._now() if stamp > 0 else 0.0
            if not ahead <= SCHEDULE_HORIZON:
                raise TrajectoryError(f"stamped {ahead:.3f} s ahead (t={stamp:.3f} s); the horizon is "
                                      f"{SCHEDULE_HORIZON:g} s")
            check = self.sim.check_motion(traj, check_collisions=self.check_collisions)
            start = self.sim.time + ahead if ahead > 0 else None
            note = (f" (stamped {-ahead:.3f} s in the past, t={stamp:.3f} s: a stale stamp, started on arrival)"
                    if ahead < -STALE_STAMP_S else "")
            with self._req_lock:
                tid = self.sim.execute(traj, start_time=start, tolerances=DEFAULT_TOLERANCES, from_setpoint=True)
                self._times[tid] = {RECEIVED_KEY: f"{received:.6f}", PICKED_KEY: f"{picked:.6f}",
                                    HANDED_KEY: f"{time.monotonic():.6f}",
                                    "check_ms": f"{check['check_ms']:.2f}"}
                self._requests[tid] = req["request"]
                if note:
                    self._notes[tid] = note
                while len(self._requests) > 100:  # ended ones are removed; this bounds the rest
                    del self._requests[next(iter(self._requests))]
                while len(self._times) > 100:
                    del self._times[next(iter(self._times))]
            self.get_logger().debug(f"trajectory {tid}: checked {check['path_points']} path points "
                                    f"in {check['check_ms']:.1f} ms")
            if start is not None:
                self.status.report("accepted", f"trajectory {tid} scheduled for t={stamp:.3f} s ({ahead:.2f} s ahead)",
                                   trajectory=tid, start_time=f"{stamp:.6f}", **req)
        except TrajectoryError as exc:
            self.status.report("rejected", f"trajectory rejected: {exc}", reason=str(exc), **req)
        except Exception as exc:  # a bad message never takes the node down
            self.status.report("rejected", f"trajectory rejected: {type(exc).__name__}: {exc}",
                               reason=f"{type(exc).__name__}: {exc}", **req)

    # -- physics thread, between steps
    def _on_tick(self, sim: BaxterSim) -> None:
        st = sim.state()
        if self.sim_time:
            stamp = time_msg(st.time)
        else:  # the ROS time at which this state was due: a steady grid despite thread jitter
            late = max(0.0, time.monotonic() - self.runner.due(st.time)) if self.runner.real_time else 0.0
            stamp = time_msg(self.get_clock().now().nanoseconds * 1e-9 - late)
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        js = JointState()
        js.header.stamp = stamp
        js.name = list(st.names)
        js.position = st.position.tolist()
        js.velocity = st.velocity.tolist()
        js.effort = st.effort.tolist()
        self.pub_states.publish(js)
        if self.follow is not None:
            self.follow.on_tick(sim, stamp)
        for ev in sim.take_events():  # reported by the reporter thread: publishing statuses stays
            self._events.put(ev)       # off the physics thread

    def _report_events(self) -> None:
        """The reporter thread: the trajectories' events as statuses, in order; None stops it."""
        while (ev := self._events.get()) is not None:
            try:
                self._report(ev)
            except Exception as exc:  # a reporting problem must not stop the reports
                self.get_logger().error(f"could not report {ev.kind} of trajectory {ev.id}: {exc!r}")

    #: the simulator's end event -> the status outcome and level
    _OUTCOME = {"done": (Outcome.SUCCEEDED, DiagnosticStatus.OK),
                "preempted": (Outcome.PREEMPTED, DiagnosticStatus.WARN),
                "aborted": (Outcome.ABORTED, DiagnosticStatus.ERROR)}

    def _report(self, ev: TrajectoryEvent) -> None:
        if self.follow is not None:  # an action goal's end is its result
            self.follow.on_event(ev)
        with self._req_lock:
            request = self._requests.get(ev.id, "") if ev.kind == "started" else self._requests.pop(ev.id, "")
            note = self._notes.pop(ev.id, "") if ev.kind == "started" else ""
            times = self._times.pop(ev.id, {}) if ev.kind == "started" else {}
        req = self._request(request)
        if ev.kind == "started":
            self.status.report("executing", f"executing trajectory {ev.id}: {ev.info['points']} points, "
                                             f"{ev.info['duration']:.2f} s{note}", trajectory=ev.id,
                               level=DiagnosticStatus.WARN if note else None, **times, **req)
            return
        if ev.info.get("before_start"):
            self.status.report("done", f"trajectory {ev.id} replaced before it started", trajectory=ev.id,
                               outcome=Outcome.PREEMPTED, level=DiagnosticStatus.WARN, **req)
            return
        outcome, level = self._OUTCOME[ev.kind]
        msg = (f"trajectory {ev.id} {outcome}: tracking error rms {ev.info['rms_error']:.4f} rad, "
               f"max {ev.info['max_error']:.4f} rad")
        reason = ev.info.get("reason", "")
        if reason:
            msg += f"; {reason}"
        self.status.report("done", msg, trajectory=ev.id, outcome=outcome, reason=reason,
                           rms_error=f"{ev.info['rms_error']:.6f}", max_error=f"{ev.info['max_error']:.6f}",
                           goal_error=f"{ev.info['goal_error']:.6f}", level=level, **req)

    def _watchdog(self) -> None:
        if self.runner.error is not None:
            self.get_logger().fatal(f"physics thread failed: {self.runner.error!r}")
            raise SystemExit(1)

    def close(self) -> None:
        for part in ("traj_work", "superseded"):
            if getattr(self, part, None) is not None:
                getattr(self, part).close()
        runner = getattr(self, "runner", None)
        if runner is not None:
            runner.stop()
        reporter = getattr(self, "_reporter", None)
        if reporter is not None:
            self._events.put(None)
            reporter.join(timeout=5.0)
        follow = getattr(self, "follow", None)  # after the physics and reporter threads that feed it
        if follow is not None:
            follow.close()
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()


def main(args=None):
    return spin_node(BridgeNode, args, name=BRIDGE_NODE)


if __name__ == "__main__":
    sys.exit(main())
