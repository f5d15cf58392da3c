"""``baxter_bridge``: the simulated Baxter on the wire, like a robot behind ros2_control's
joint_trajectory_controller.

Subscribes ``/baxter/joint_trajectory`` (trajectory_msgs/JointTrajectory), executes it in
:class:`baxter_sim.sim.BaxterSim` and publishes ``/baxter/joint_states``
(sensor_msgs/JointState, every Baxter joint by its URDF name) at ``rate`` Hz, plus
``/clock`` (rosgraph_msgs/Clock) when ``sim_time`` is on. Status on ``/t2a/status``:
executing when a trajectory starts, done when it ends (or is preempted), rejected with the
reason when it is invalid (the robot keeps holding).

Parameters:
  rate (double, 100.0)       JointState publish rate, Hz (in sim time)
  real_time (bool, true)     pace the physics to the wall clock; false: as fast as it goes
  sim_time (bool, false)     stamp messages with the sim time and publish /clock
  gui (bool, false)          open pybullet's window
  start_pose (string "neutral" | double[19] URDF order | double[14] right then left arm)
  time_step (double, 0.001)  physics step, s
  gravity_compensation (bool, true)

Physics runs in its own thread (:class:`baxter_sim.sim.RealTimeRunner`), which also
publishes the joint states between steps; the executor only handles incoming messages.
A trajectory whose ``header.stamp`` is zero starts now; a stamp in the future (in the clock
in use) delays the start; a stamp in the past starts it now.
"""

from __future__ import annotations

import sys
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus

from baxter_sim.robot import ARM_JOINTS
from baxter_sim.sim import MAX_POINTS, BaxterSim, RealTimeRunner, TrajectoryError, TrajectoryEvent

from .run import spin_node
from .status import StatusReporter


def _time_msg(seconds: float) -> Time:
    ns = int(round(seconds * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _seconds(t) -> float:
    return t.sec + t.nanosec * 1e-9


def trajectory_arrays(msg: JointTrajectory) -> tuple[list[str], list, list, list]:
    """JointTrajectory -> (joint names, positions per point, velocities per point, times s)."""
    pts = msg.points
    return (list(msg.joint_names), [list(pt.positions) for pt in pts], [list(pt.velocities) for pt in pts],
            [_seconds(pt.time_from_start) for pt in pts])


class BridgeNode(Node):
    TRAJECTORY_TOPIC = "/baxter/joint_trajectory"
    JOINT_STATES_TOPIC = "/baxter/joint_states"
    CLOCK_TOPIC = "/clock"
    CONTACT_CHECK_PERIOD = 0.1  # s, self-contact check while a trajectory runs

    def __init__(self):
        super().__init__("baxter_bridge")
        self.declare_parameter("rate", 100.0)
        self.declare_parameter("real_time", True)
        self.declare_parameter("sim_time", False)
        self.declare_parameter("gui", False)
        self.declare_parameter("start_pose", "neutral", ParameterDescriptor(dynamic_typing=True))
        self.declare_parameter("time_step", 0.001)
        self.declare_parameter("gravity_compensation", True)
        rate = float(self.get_parameter("rate").value)
        self.sim_time = bool(self.get_parameter("sim_time").value)
        try:
            if not rate > 0:
                raise ValueError(f"parameter rate must be > 0 Hz, got {rate}")
            start_pose = self._start_pose(self.get_parameter("start_pose").value)
            self.sim = BaxterSim(gui=bool(self.get_parameter("gui").value), start_pose=start_pose,
                                 time_step=float(self.get_parameter("time_step").value),
                                 gravity_compensation=bool(self.get_parameter("gravity_compensation").value))
        except (ValueError, RuntimeError) as exc:
            self.get_logger().fatal(f"cannot start: {exc}")
            raise SystemExit(2) from None
        self.status = StatusReporter(self)
        self.pub_states = self.create_publisher(JointState, self.JOINT_STATES_TOPIC, QoSProfile(depth=10))
        self.pub_clock = self.create_publisher(Clock, self.CLOCK_TOPIC, QoSProfile(depth=10)) if self.sim_time else None
        self.create_subscription(JointTrajectory, self.TRAJECTORY_TOPIC, self._on_trajectory, QoSProfile(depth=10))
        self._contact_every = max(1, int(round(self.CONTACT_CHECK_PERIOD * rate)))
        self._ticks = 0
        self._contacts: dict[int, set[str]] = {}
        self.runner = RealTimeRunner(self.sim, real_time=bool(self.get_parameter("real_time").value),
                                     tick_period=1.0 / rate, on_tick=self._on_tick)
        self.runner.start()
        self.create_timer(0.5, self._watchdog)
        self.get_logger().info(
            f"simulating Baxter: {len(self.sim.joint_names)} joints, step {self.sim.time_step * 1e3:g} ms, "
            f"joint states at {rate:g} Hz, {'real time' if self.runner.real_time else 'unpaced'}"
            f"{', sim time on /clock' if self.sim_time else ''}")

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
    def _on_trajectory(self, msg: JointTrajectory) -> None:
        try:
            if len(msg.points) > MAX_POINTS:  # before converting it: the conversion is the costly part
                raise TrajectoryError(f"trajectory has {len(msg.points)} points; the limit is {MAX_POINTS}")
            names, pos, vel, times = trajectory_arrays(msg)
            traj = self.sim.validate(names, pos, vel, times)
            stamp = _seconds(msg.header.stamp)
            start = None
            if stamp > 0:
                ahead = stamp - self._now()
                start = self.sim.time + ahead if ahead > 0 else None
            self.sim.execute(traj, start_time=start)
        except TrajectoryError as exc:
            self.status.report("rejected", f"trajectory rejected: {exc}", reason=str(exc))
        except Exception as exc:  # a bad message never takes the node down
            self.status.report("rejected", f"trajectory rejected: {type(exc).__name__}: {exc}",
                               reason=f"{type(exc).__name__}: {exc}")

    # -- physics thread, between steps
    def _on_tick(self, sim: BaxterSim) -> None:
        st = sim.state()
        if self.sim_time:
            stamp = _time_msg(st.time)
        else:  # the ROS time at which this state was due: a steady grid despite thread jitter
            late = max(0.0, time.monotonic() - self.runner.due(st.time)) if self.runner.real_time else 0.0
            stamp = _time_msg(self.get_clock().now().nanoseconds * 1e-9 - late)
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        js = JointState()
        js.header.stamp = stamp
        js.name = list(st.names)
        js.position = st.position.tolist()
        js.velocity = st.velocity.tolist()
        js.effort = st.effort.tolist()
        self.pub_states.publish(js)
        self._ticks += 1
        for ev in sim.take_events():
            try:
                self._report(ev)
            except Exception as exc:  # a reporting problem must not stop the physics
                self.get_logger().error(f"could not report {ev.kind} of trajectory {ev.id}: {exc!r}")
        if self._contacts and self._ticks % self._contact_every == 0:
            pairs = {f"{c.link_a}/{c.link_b}" for c in sim.self_contacts()}
            for tid, seen in self._contacts.items():
                new = pairs - seen
                if new:
                    self.get_logger().warning(f"trajectory {tid}: self-contact {sorted(new)}")
                seen |= pairs

    def _report(self, ev: TrajectoryEvent) -> None:
        if ev.kind == "started":
            self._contacts[ev.id] = set()
            self.status.report("executing", f"executing trajectory {ev.id}: {ev.info['points']} points, "
                                             f"{ev.info['duration']:.2f} s", trajectory=ev.id)
            return
        contacts = sorted(self._contacts.pop(ev.id, set()))
        if ev.info.get("before_start"):
            self.status.report("done", f"trajectory {ev.id} replaced before it started", trajectory=ev.id,
                               outcome="preempted", level=DiagnosticStatus.WARN)
            return
        msg = (f"trajectory {ev.id} {'done' if ev.kind == 'done' else 'preempted'}: tracking error rms "
               f"{ev.info['rms_error']:.4f} rad, max {ev.info['max_error']:.4f} rad")
        if contacts:
            msg += f"; self-contacts {contacts}"
        self.status.report("done", msg, trajectory=ev.id, outcome="succeeded" if ev.kind == "done" else "preempted",
                           rms_error=f"{ev.info['rms_error']:.6f}", max_error=f"{ev.info['max_error']:.6f}",
                           goal_error=f"{ev.info['goal_error']:.6f}", self_contacts=";".join(contacts),
                           level=DiagnosticStatus.OK if ev.kind == "done" and not contacts else DiagnosticStatus.WARN)

    def _watchdog(self) -> None:
        if self.runner.error is not None:
            self.get_logger().fatal(f"physics thread failed: {self.runner.error!r}")
            raise SystemExit(1)

    def close(self) -> None:
        runner = getattr(self, "runner", None)
        if runner is not None:
            runner.stop()
        sim = getattr(self, "sim", None)
        if sim is not None:
            sim.close()


def main(args=None):
    return spin_node(BridgeNode, args)


if __name__ == "__main__":
    sys.exit(main())
