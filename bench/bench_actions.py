"""Round-trip latency of the bridge's FollowJointTrajectory action over real DDS.

    python bench/bench_actions.py [-n 20] [--duration 1.0] [--domain-id N]

Starts ``python -m t2a_ros.bridge_node`` (real pybullet, real time) on a domain of its own, then sends
``-n`` goals of a ``--duration`` s trajectory (right_w0 there and back, 0.4 rad) from an rclpy
ActionClient, one after the other, and prints the medians (and p95, max) of: goal sent -> goal
accepted, -> first feedback, -> result; and the feedback rate during each goal. Needs the generated
control_msgs (``t2a-build-interfaces``).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

import numpy as np


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name"))
    except (OSError, StopIteration):
        return "unknown CPU"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=20, help="goals (default 20)")
    ap.add_argument("--duration", type=float, default=1.0, help="s, each goal's trajectory (default 1.0)")
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "77")))
    args = ap.parse_args(argv)
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    import rclpy
    from action_msgs.msg import GoalStatus
    from builtin_interfaces.msg import Duration
    from rclpy.action import ActionClient
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from t2a_ros.actions import action_type
    from t2a_ros.interface import FOLLOW_JOINT_TRAJECTORY_ACTION, JOINT_STATES_TOPIC

    FJT, why = action_type(FOLLOW_JOINT_TRAJECTORY_ACTION)
    if FJT is None:
        print(f"bench_actions: {why}", file=sys.stderr)
        return 1
    bridge = subprocess.Popen([sys.executable, "-m", "t2a_ros.bridge_node"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.STDOUT, start_new_session=True)
    rclpy.init()
    node = Node("bench_actions")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    client = ActionClient(node, FJT, FOLLOW_JOINT_TRAJECTORY_ACTION)
    last: list = []  #: the latest joint state

    def on_state(msg):
        last[:] = [msg]

    node.create_subscription(JointState, JOINT_STATES_TOPIC, on_state, 10)

    def spin_until(pred, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end and not pred():
            ex.spin_once(timeout_sec=0.001)
        return pred()

    try:
        if not spin_until(lambda: client.server_is_ready() and last, 60.0):
            print("bench_actions: the bridge did not come up", file=sys.stderr)
            return 1
        q0 = last[-1].position[list(last[-1].name).index("right_w0")]
        acc, first, res, rates = [], [], [], []
        for k in range(args.n):
            target = q0 + (0.4 if k % 2 == 0 else 0.0)
            ns = int(args.duration * 1e9)
            traj = JointTrajectory(joint_names=["right_w0"], points=[JointTrajectoryPoint(
                positions=[target], velocities=[0.0], time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9))])
            fb_times: list[float] = []
            t0 = time.monotonic()
            fut = client.send_goal_async(FJT.Goal(trajectory=traj), feedback_callback=lambda m: fb_times.append(
                time.monotonic()))
            spin_until(fut.done, 10.0)
            acc.append(time.monotonic() - t0)
            rfut = fut.result().get_result_async()
            spin_until(rfut.done, args.duration + 10.0)
            res.append(time.monotonic() - t0)
            if rfut.result().status != GoalStatus.STATUS_SUCCEEDED:
                print(f"goal {k}: status {rfut.result().status}: {rfut.result().result.error_string}", file=sys.stderr)
            if fb_times:
                first.append(fb_times[0] - t0)
                if len(fb_times) > 2:
                    rates.append((len(fb_times) - 1) / (fb_times[-1] - fb_times[0]))
            spin_until(lambda: False, 0.2)

        def line(name, xs, unit="ms", scale=1e3):
            a = np.array(xs) * scale
            return (f"{name:<32} median {np.median(a):8.1f} {unit}  p95 {np.percentile(a, 95):8.1f}  "
                    f"max {a.max():8.1f}  (n={len(a)})")

        print(f"FollowJointTrajectory round trip, {args.n} goals of a {args.duration:g} s trajectory, {cpu_model()}")
        print(line("goal sent -> accepted", acc))
        print(line("goal sent -> first feedback", first))
        print(line("goal sent -> result", res))
        print(line("feedback rate during a goal", rates, "Hz", 1.0))
        return 0
    finally:
        client.destroy()
        node.destroy_node()
        rclpy.try_shutdown()
        bridge.send_signal(signal.SIGINT)
        try:
            bridge.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(bridge.pid, signal.SIGKILL)


if __name__ == "__main__":
    sys.exit(main())
