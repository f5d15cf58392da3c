"""Latency from a sentence to the robot's first motion, and each node's resident memory.

    python bench/bench_latency.py [-n 50] [--model gan] [--domain-id N] [--csv out.csv]

Starts the suite (:class:`t2a_ros.bringup.Suite`: three processes, localhost discovery,
a domain of its own), then for each of ``n`` sentences, with the robot at rest: publishes
it on ``/t2a/sentence`` and measures the time until the first ``/baxter/joint_states``
message whose positions differ from the rest pose by more than
:data:`t2a_ros.say.MOTION_EPS` (1e-4 rad; at rest the simulated joints stay put to 1e-20).
Both times are taken in this process (``time.monotonic()`` on publishing and on arrival),
so the figure includes DDS delivery both ways. The stages in between are timed by the
arrival of each node's ``/t2a/status``.

Between sentences the benchmark stops the robot by sending a hold trajectory (the current
arm positions, reached in 0.4 s) on ``/baxter/joint_trajectory`` and waits until it is at
rest, so that every sentence starts from rest without waiting for a whole action.

Prints every sentence's latency, then p50 / p95 / max and the median of each stage, and
the VmRSS (and peak VmHWM) of each node process from /proc after warm-up and at the end.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from t2a_ros.bringup import Suite, print_sink, suite_env, suite_specs

SENTENCES = (
    "a man is waving his hand",
    "a woman drinks a coffee",
    "a person raises both arms",
    "a man is throwing a ball",
    "a woman is clapping her hands",
    "a man points to the left",
    "a person stretches his arms",
    "a woman is brushing her hair",
    "a man is boxing",
    "a person is waving goodbye",
)
TARGET_P95_MS = 100.0


def proc_mem_mb(pid: int) -> dict[str, float]:
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key = line.split(":")[0]
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(line.split()[1]) / 1024
    return out


def hold_trajectory(names, positions, seconds: float = 0.4):
    """A one-point JointTrajectory: stay at ``positions`` (reached in ``seconds`` s)."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory()
    msg.joint_names = list(names)
    pt = JointTrajectoryPoint()
    pt.positions = [float(x) for x in positions]
    pt.velocities = [0.0] * len(names)
    pt.time_from_start = Duration(sec=int(seconds), nanosec=int(round((seconds % 1) * 1e9)))
    msg.points = [pt]
    return msg


def percentile(x, q) -> float:
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=50, help="sentences (default 50)")
    ap.add_argument("--model", default=None, help="gan (default), baseline or a model folder")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a random one of its own)")
    ap.add_argument("--timeout", type=float, default=10.0, help="s to wait for motion per sentence (default 10)")
    ap.add_argument("--csv", type=Path, default=None, help="write per-sentence figures here")
    args = ap.parse_args(argv)

    domain = args.domain_id if args.domain_id is not None else random.SystemRandom().randint(1, 101)
    env = suite_env(domain_id=domain)
    os.environ.update(ROS_DOMAIN_ID=env["ROS_DOMAIN_ID"], ROS_AUTOMATIC_DISCOVERY_RANGE=env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
    log_path = Path(tempfile.gettempdir()) / f"bench_latency_{os.getpid()}.log"
    log = open(log_path, "w")
    suite = Suite(suite_specs(real_time=True, model=args.model), env, sink=print_sink(log))
    print(f"bench: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; suite on ROS_DOMAIN_ID={domain} "
          f"(logs {log_path})", flush=True)
    suite.start()
    import rclpy
    from rclpy.qos import QoSProfile
    from trajectory_msgs.msg import JointTrajectory

    from baxter_sim.robot import ARM_JOINTS
    from t2a_ros.say import SentenceFollower

    rclpy.init()
    follower = None
    rows = []
    try:
        follower = SentenceFollower("t2a_bench_latency")
        hold_pub = follower.node.create_publisher(JointTrajectory, "/baxter/joint_trajectory", QoSProfile(depth=10))
        problem = follower.wait_ready(120.0)
        if problem:
            print(f"bench: {problem}", file=sys.stderr)
            return 1
        follower.spin_until(lambda: hold_pub.get_subscription_count() > 0, 10.0)
        mem0 = {c.name: proc_mem_mb(c.pid) for c in suite.children}
        for i in range(args.n):
            if suite.exited():
                print(f"bench: {suite.exited()[0].name} died", file=sys.stderr)
                return 1
            if not follower.wait_still(10.0, window=0.15):
                print("bench: the robot did not come to rest", file=sys.stderr)
                return 1
            sentence = SENTENCES[i % len(SENTENCES)]
            o = follower.send(sentence)
            follower.follow(o, args.timeout, until="motion")
            gen_ms = next((float(e.values["generation_ms"]) for e in o.events
                           if e.stage == "generated" and "generation_ms" in e.values), float("nan"))
            ret_ms = next((float(m.group(1)) for e in o.events if e.stage == "retargeted"
                           for m in [re.search(r"in ([0-9.]+) ms", e.message)] if m), float("nan"))
            row = {"sentence": sentence, "ok": o.first_motion is not None,
                   "motion_ms": (o.first_motion or float("nan")) * 1e3,
                   **{f"{k}_ms": o.stages.get(k, float("nan")) * 1e3 for k in ("accepted", "generated", "retargeted", "executing")},
                   "generation_ms": gen_ms, "retarget_ms": ret_ms}
            rows.append(row)
            print(f"{i + 1:3d} {row['motion_ms']:7.1f} ms  (accepted {row['accepted_ms']:5.1f}, generated "
                  f"{row['generated_ms']:5.1f}, executing {row['executing_ms']:6.1f})  {sentence}"
                  + ("" if row["ok"] else f"  FAILED: {o.reason}"), flush=True)
            # stop the robot where it is, so the next sentence starts from rest
            if follower.last is not None:
                idx = [follower.joint_names.index(n) for n in ARM_JOINTS]
                follower.spin_until(lambda: False, 0.02)
                hold_pub.publish(hold_trajectory(ARM_JOINTS, follower.last[idx]))
        mem1 = {c.name: proc_mem_mb(c.pid) for c in suite.children}
    finally:
        if follower is not None:
            follower.close()
        rclpy.try_shutdown()
        suite.stop()
        log.close()

    ok = [r for r in rows if r["ok"]]
    lat = [r["motion_ms"] for r in ok]
    print(f"\nsentence -> first JointState showing motion, {len(ok)}/{len(rows)} sentences:")
    print(f"  p50 {percentile(lat, 50):.1f} ms   p95 {percentile(lat, 95):.1f} ms   max {max(lat, default=float('nan')):.1f} ms"
          f"   (target p95 <= {TARGET_P95_MS:.0f} ms: {'met' if percentile(lat, 95) <= TARGET_P95_MS else 'NOT met'})")
    print("  median stage arrival after publishing: " + ", ".join(
        f"{k} {np.nanmedian([r[f'{k}_ms'] for r in ok]):.1f} ms" for k in ("accepted", "generated", "retargeted", "executing"))
        + f", first motion {np.nanmedian(lat):.1f} ms")
    print(f"  median work inside the nodes: generation {np.nanmedian([r['generation_ms'] for r in ok]):.1f} ms, "
          f"retargeting {np.nanmedian([r['retarget_ms'] for r in ok]):.1f} ms")
    print("resident memory (MB): node, VmRSS after warm-up -> at the end, peak VmHWM")
    for name in mem0:
        print(f"  {name:<14} {mem0[name]['VmRSS']:7.1f} -> {mem1[name]['VmRSS']:7.1f}   peak {mem1[name]['VmHWM']:7.1f}")
    if args.csv:
        import csv

        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0 if len(ok) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
