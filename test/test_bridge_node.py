"""baxter_bridge over real ROS topics: the node runs as ``python -m t2a_ros.bridge_node``
with real pybullet and the real URDF; the test talks to it through an rclpy node."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Duration  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint  # noqa: E402

from baxter_sim.robot import joint_limits  # noqa: E402
from conftest import spin_until  # noqa: E402
from t2a_ros.status import STATUS_QOS, status_values  # noqa: E402

MODULE = "t2a_ros.bridge_node"
LIMITS = joint_limits()


class Probe:
    """Records /baxter/joint_states and /t2a/status; publishes /baxter/joint_trajectory."""

    def __init__(self, node):
        self.node = node
        self.states: list[tuple[float, JointState]] = []
        self.status: list[dict] = []
        node.create_subscription(JointState, "/baxter/joint_states", self._on_state, 100)
        node.create_subscription(DiagnosticStatus, "/t2a/status", self._on_status, STATUS_QOS)
        self.pub = node.create_publisher(JointTrajectory, "/baxter/joint_trajectory", 10)

    def _on_state(self, msg):
        self.states.append((time.monotonic(), msg))

    def _on_status(self, msg):
        if msg.name == "baxter_bridge":
            self.status.append(status_values(msg) | {"message": msg.message, "level": msg.level})

    def wait_ready(self, proc, timeout=25.0):
        self.proc = proc  # its output goes into a failed wait's message
        ok = spin_until(self.node, lambda: len(self.states) >= 5 and self.pub.get_subscription_count() > 0
                        or not proc.alive(), timeout)
        assert ok and proc.alive(), "bridge did not come up:\n" + proc.output()

    def position(self, name: str) -> float:
        msg = self.states[-1][1]
        return msg.position[list(msg.name).index(name)]

    def positions(self) -> dict[str, float]:
        msg = self.states[-1][1]
        return dict(zip(msg.name, msg.position))

    def send(self, names, points, stamp=None):
        """points: list of (time_from_start s, positions, velocities or [])."""
        msg = JointTrajectory()
        msg.joint_names = list(names)
        if stamp is not None:
            msg.header.stamp = stamp
        for t, q, v in points:
            pt = JointTrajectoryPoint()
            pt.positions = [float(x) for x in q]
            pt.velocities = [float(x) for x in v]
            ns = int(round(t * 1e9)) if math.isfinite(t) else 0
            pt.time_from_start = Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            msg.points.append(pt)
        self.pub.publish(msg)

    def wait_stage(self, stage: str, count: int = 1, timeout: float = 10.0) -> dict:
        ok = spin_until(self.node, lambda: sum(s["stage"] == stage for s in self.status) >= count, timeout)
        out = self.proc.output()[-4000:] if getattr(self, "proc", None) is not None else ""
        assert ok, f"no status {stage!r} (got {self.status})\nbridge output:\n{out}"
        return [s for s in self.status if s["stage"] == stage][count - 1]

    def spin_for(self, seconds: float) -> None:
        spin_until(self.node, lambda: False, seconds)


def start(launch, *params: str):
    args = ["--ros-args", "-p", "start_pose:=neutral"]
    for prm in params:
        args += ["-p", prm]
    return launch(MODULE, *args)


def test_publishes_every_joint_at_100_hz(ros_node, launch):
    proc = start(launch, "rate:=100.0")
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    probe.states.clear()
    probe.spin_for(2.5)
    recv = np.array([t for t, _ in probe.states])
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in probe.states])
    assert len(recv) >= 200, f"{len(recv)} joint states in 2.5 s"
    rate_recv = 1.0 / np.median(np.diff(recv))
    rate_stamp = 1.0 / np.median(np.diff(stamps))
    assert rate_recv >= 90.0, f"median receive rate {rate_recv:.1f} Hz"
    assert 95.0 <= rate_stamp <= 105.0, f"median stamp rate {rate_stamp:.1f} Hz"
    assert abs(stamps[-1] - time.time()) < 1.0, "stamps are not wall-clock ROS time"
    msg = probe.states[-1][1]
    assert tuple(msg.name) == LIMITS.names
    assert len(msg.position) == len(msg.velocity) == len(msg.effort) == 19
    # the arm holds against gravity: s1 carries most of the arm's weight
    assert abs(msg.effort[list(msg.name).index("left_s1")]) > 10.0
    assert probe.position("right_s1") == pytest.approx(-0.55, abs=0.01)


def test_trajectory_reaches_goal_and_reports(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    names = ["right_s0", "right_e1", "left_w1", "head_pan"]
    q0 = np.array([probe.positions()[n] for n in names])
    goal = np.array([-0.6, 1.6, 0.4, 0.5])
    mid = (q0 + goal) / 2
    vmid = (goal - q0) / 1.5 * 0.75
    probe.send(names, [(0.75, mid, vmid), (1.5, goal, [0, 0, 0, 0])])
    ex = probe.wait_stage("executing", timeout=15)
    done = probe.wait_stage("done", timeout=8)
    assert done["outcome"] == "succeeded" and done["trajectory"] == ex["trajectory"]
    assert float(done["rms_error"]) < 0.02
    probe.spin_for(0.2)
    got = np.array([probe.positions()[n] for n in names])
    np.testing.assert_allclose(got, goal, atol=0.01)
    # joints not in the trajectory held their start pose
    assert probe.position("left_s1") == pytest.approx(-0.55, abs=0.01)


def test_preemption_continues_without_a_jump(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    # right_w0 may move at 4 rad/s: a jump in the setpoint would show as a burst at that speed
    probe.send(["right_w0"], [(4.0, [1.0], [])])  # linear, 0.25 rad/s
    probe.wait_stage("executing", timeout=15)
    probe.spin_for(1.0)
    probe.states.clear()
    q_at = probe.position("right_w0") if probe.states else None
    probe.send(["right_w0"], [(1.0, [-0.5], [0.0])])  # back the other way, cubic from the current state
    probe.wait_stage("executing", count=2, timeout=15)
    first = probe.wait_stage("done", timeout=15)
    assert first["outcome"] == "preempted"
    second = probe.wait_stage("done", count=2, timeout=15)
    assert second["outcome"] == "succeeded"
    probe.spin_for(0.1)
    q = np.array([m.position[list(m.name).index("right_w0")] for _, m in probe.states])
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for _, m in probe.states])
    assert q_at is None or q[0] == pytest.approx(q_at, abs=0.05)
    assert q[0] > 0.15, f"first trajectory should have moved w0 to about 0.25, at {q[0]:.3f}"
    speed = np.abs(np.diff(q)) / np.diff(stamps)
    # the cubic from (0.25 rad, 0.25 rad/s) to -0.5 in 1 s peaks at about 1.2 rad/s
    assert speed.max() < 1.8, f"joint jumped: {speed.max():.2f} rad/s"
    assert q[-1] == pytest.approx(-0.5, abs=0.01)


REJECTIONS = [
    ("unknown joint", ["right_s0", "right_elbow"], [(1.0, [0.1, 0.2], [])], "unknown joint"),
    ("duplicate", ["right_s0", "right_s0"], [(1.0, [0.1, 0.1], [])], "duplicate"),
    ("positions length", ["right_s0", "right_e1"], [(1.0, [0.1], [])], "positions of point 0 has 1 values"),
    ("velocities length", ["right_s0"], [(0.5, [0.1], [0.0]), (1.0, [0.2], [0.0, 0.0])], "velocities of point 1"),
    ("time not increasing", ["right_s0"], [(1.0, [0.1], []), (1.0, [0.2], [])], "strictly increasing"),
    ("time going back", ["right_s0"], [(1.0, [0.1], []), (0.5, [0.2], [])], "strictly increasing"),
    ("nan position", ["right_s0"], [(1.0, [float("nan")], [])], "NaN or inf"),
    ("inf velocity", ["right_s0"], [(1.0, [0.1], [float("inf")])], "NaN or inf"),
    ("over the limit", ["right_s0", "right_e1"], [(1.0, [0.1, 2.8], [])], "right_e1"),
    ("under the limit", ["left_s1"], [(1.0, [-2.5], [])], "outside its URDF limits"),
    ("no points", ["right_s0"], [], "no points"),
    # finite but absurd: 1e308 rad/s overflowed the Hermite evaluation into NaN joint states
    ("huge velocity", ["right_w2"], [(0.5, [0.1], [0.0]), (1.0, [0.2], [1e308]), (1.5, [0.3], [0.0])],
     "velocity of right_w2 at point 1 is 1e+308, above its URDF limit 4"),
    ("velocity over the limit", ["right_s0"], [(1.0, [0.1], [0.0]), (2.0, [0.2], [1e6]), (3.0, [0.3], [0.0])],
     "above its URDF limit 1.5"),
    ("timing too fast", ["right_s0"], [(0.5, [0.1], []), (0.51, [1.0], [])], "moves right_s0 at up to 90"),
]


def test_every_invalid_trajectory_is_rejected_and_robot_holds(ros_node, launch):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    before = probe.positions()
    for i, (case, names, points, words) in enumerate(REJECTIONS, start=1):
        probe.send(names, points)
        st = probe.wait_stage("rejected", count=i, timeout=15)
        assert words in st["reason"], f"{case}: reason {st['reason']!r} does not say {words!r}"
        assert st["level"] == DiagnosticStatus.ERROR
    probe.spin_for(0.3)
    assert proc.alive(), proc.output()
    assert not any(s["stage"] in ("executing", "done") for s in probe.status), probe.status
    after = probe.positions()
    assert all(math.isfinite(x) for _, m in probe.states for x in (*m.position, *m.velocity, *m.effort))
    drift = max(abs(after[n] - before[n]) for n in before)
    assert drift < 1e-3, f"robot moved by {drift:.4f} after rejected trajectories"
    assert "trajectory rejected" in proc.output()
    # and it still executes a valid one afterwards
    probe.send(["right_s0"], [(0.5, [before["right_s0"] + 0.2], [])])
    assert probe.wait_stage("done", timeout=15)["outcome"] == "succeeded"


def test_sim_time_publishes_clock_unpaced(ros_node, launch):
    proc = start(launch, "sim_time:=true", "real_time:=false")
    probe = Probe(ros_node)
    clocks = []
    ros_node.create_subscription(Clock, "/clock", lambda m: clocks.append(m.clock.sec + 1e-9 * m.clock.nanosec), 100)
    probe.wait_ready(proc)
    assert spin_until(ros_node, lambda: len(clocks) > 0, 5.0), "no /clock"
    t0, c0 = time.monotonic(), clocks[-1]
    probe.spin_for(1.0)
    wall, simulated = time.monotonic() - t0, clocks[-1] - c0
    assert simulated > 1.5 * wall, f"unpaced sim ran {simulated:.2f} s in {wall:.2f} s of wall time"
    stamp = probe.states[-1][1].header.stamp
    assert stamp.sec + 1e-9 * stamp.nanosec < 1e6, "joint states are not stamped with sim time"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_clean_exit_on_signal(ros_node, launch, sig):
    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    code = proc.stop(sig, timeout=10)
    assert code == 0, proc.output()
    assert proc.proc.poll() is not None
    with pytest.raises(ProcessLookupError):  # nothing left in its process group
        os.killpg(proc.pid, 0)


def test_bad_start_pose_fails_with_message(launch):
    proc = launch(MODULE, "--ros-args", "-p", "start_pose:=sitting")
    deadline = time.monotonic() + 20
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not proc.alive()
    assert proc.proc.returncode == 2
    assert "unknown pose 'sitting'" in proc.output()


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


_SEND_RAW = """
import sys, time, rclpy
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory
rclpy.init()
node = Node("t2a_test_big_sender")
pub = node.create_publisher(JointTrajectory, "/baxter/joint_trajectory", 10)
data = open(sys.argv[1], "rb").read()
while pub.get_subscription_count() == 0:
    time.sleep(0.05)
time.sleep(float(sys.argv[2]))
pub.publish(data)
print("published", flush=True)
time.sleep(3.0)
"""


def test_a_100000_point_trajectory_is_refused_before_conversion_joint_states_and_memory_unaffected(ros_node, launch,
                                                                                                   tmp_path):
    """The bridge reads the point count from the serialized message and refuses it before rclpy converts it: the
    joint states go on (no gap over 30 ms on a quiet machine), and the bridge's memory is back within 20 MB. (Converted, it
    took 3 s, with 121-151 ms gaps, and the bridge grew by 200 MB.) Another process publishes it, serialized
    beforehand, so that neither the conversion nor the sending stalls the test's reader."""
    from rclpy.serialization import serialize_message

    proc = start(launch)
    probe = Probe(ros_node)
    probe.wait_ready(proc)
    n = 100_000
    q0 = probe.position("right_s0")
    msg = JointTrajectory()
    msg.header.frame_id = "request:big-1"
    msg.joint_names = ["right_s0"]
    msg.points = [JointTrajectoryPoint(positions=[q0], time_from_start=Duration(sec=k // 100, nanosec=(k % 100 + 1) * 10_000_000 - 1))
                  for k in range(n)]
    data = serialize_message(msg)
    del msg
    (tmp_path / "big.cdr").write_bytes(data)
    sender = subprocess.Popen([sys.executable, "-c", _SEND_RAW, str(tmp_path / "big.cdr"), "3.0"],
                              stdout=subprocess.PIPE, text=True)
    probe.spin_for(1.0)
    rss0 = _rss_mb(proc.pid)
    probe.states.clear()
    st = probe.wait_stage("rejected", timeout=30)
    t_rej = time.monotonic()
    assert f"{n} points; the limit is 10000" in st["reason"] and st["request"] == "big-1", st
    probe.spin_for(0.5)
    recv = np.array([t for t, _ in probe.states])
    gaps = np.diff(recv[recv >= t_rej - 0.5])  # from before it arrived (it is refused in a few ms) to 0.5 s after
    before = np.diff(recv[recv < t_rej - 0.5])  # the loaded machine's own gaps, for comparison
    probe.spin_for(1.0)
    rss1 = _rss_mb(proc.pid)
    sender.kill()
    sender.wait()
    print(f"100,000-point trajectory ({len(data) / 1e6:.1f} MB) refused; joint-state gaps 0.5 s before to 0.5 s "
          f"after: max {gaps.max() * 1e3:.1f} ms, {int((gaps > 0.03).sum())} over 30 ms (the {len(before) / 100:.1f} s "
          f"before: max {before.max() * 1e3:.1f} ms); bridge VmRSS {rss0:.0f} -> {rss1:.0f} MB")
    assert len(before) > 50, "the sender published too soon for a comparison"
    # converted, it stalled them 121-151 ms, 4-7 times. Refused raw, on a quiet machine no gap is over 30 ms; on
    # this loaded 2-core one the physics thread can lose one tick of 30-60 ms while the 4.8 MB arrive
    assert len(gaps) > 50 and (gaps > 0.03).sum() <= 1 and gaps.max() < 0.1, \
        f"joint states stalled {gaps.max() * 1e3:.0f} ms, {(gaps > 0.03).sum()} times over 30 ms"
    assert rss1 - rss0 < 20, f"the bridge grew by {rss1 - rss0:.0f} MB"
    assert proc.alive()
