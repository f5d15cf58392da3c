"""Latency from a sentence to the robot's first motion, this code beside a reference commit in one run.

    python bench/bench_latency.py [-n 30] [--ref 2cc7bb7 | --ref none] [--rounds 3] [--model gan]
                                  [--domain-id N] [--csv out.csv]

Starts the suite (:class:`t2a_ros.bringup.Suite`: three processes, localhost discovery, one
domain) of this checkout and of ``--ref`` (a ``git worktree`` of that commit at
``/tmp/ref_<commit>``, made when absent; its nodes run with ``PYTHONPATH`` at its ``src``), one
after the other, ``--rounds`` times each, alternating (this, ref; ref, this; ...), ``n`` sentences
per side in all. For each sentence, with the robot at rest: publishes it (a Perform goal where the
language node serves the action) and measures the time until the first ``/baxter/joint_states``
message whose positions differ from the rest pose by more than :data:`t2a_ros.say.MOTION_EPS`.
Both times are taken in this process, so the figure includes DDS delivery both ways. The
stages in between are timed by the arrival of each node's ``/t2a/status``.

Retargeting inside the node against alone: the pose sequence of each request (heard on
``/t2a/pose_sequence``) is retargeted again from the same start by a worker process of the same
side (``--alone-worker``: the same code, no ROS), once the robot rests after the sentence, with
the suite still up (the bridge simulating), so both see the same machine load.

Between sentences the benchmark stops the robot by sending a hold trajectory (the current arm
positions, reached in 0.4 s) on ``/baxter/joint_trajectory`` and waits until it is at rest.

Prints every sentence's latency, then per side p50 / p95 / max, the median of each stage, the
retargeting inside the node and alone, the ratios this / ref, the CPU (``lscpu``) and the load
average, and the VmRSS (and peak VmHWM) of each node process of the last round.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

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
#: the path's segments (from the nodes' RECEIVED_KEY / HANDED_KEY status values, time.monotonic() of every
#: process): name -> (node and value it starts at, node and value it ends at); "sent" is the bench's publish
SEGMENTS = {
    "to_language": (("sent", ""), ("t2a_language", "received_mono")),
    "language": (("t2a_language", "received_mono"), ("t2a_language", "handed_mono")),
    "to_retarget": (("t2a_language", "handed_mono"), ("t2a_retarget", "received_mono")),
    "retarget_node": (("t2a_retarget", "received_mono"), ("t2a_retarget", "handed_mono")),
    "to_bridge": (("t2a_retarget", "handed_mono"), ("baxter_bridge", "received_mono")),
    "bridge_check": (("baxter_bridge", "received_mono"), ("baxter_bridge", "handed_mono")),
    "bridge_queue": (("baxter_bridge", "received_mono"), ("baxter_bridge", "picked_mono")),  # of bridge_check
    "bridge_work": (("baxter_bridge", "picked_mono"), ("baxter_bridge", "handed_mono")),  # of bridge_check
    "to_motion": (("baxter_bridge", "handed_mono"), ("motion", "")),
}
SEED = 1000  #: sentence k of a side is generated with seed SEED + k (a Perform goal's seed)
TARGET_RATIO = 0.6  #: p50 and p95 of this code / the reference's (issue 23)
REPO = Path(__file__).resolve().parents[1]


def alone_worker() -> int:
    """``--alone-worker``: retarget JSON lines {"poses", "start"} from stdin with the side's own
    Retargeter (default config, as the node's), answering {"ms", "cpu_ms"} lines; the first request is
    retargeted twice and the second timed (the node is warm by then too)."""
    from baxter_sim.retarget import Retargeter

    rt = Retargeter()
    first = True
    for line in sys.stdin:
        req = json.loads(line)
        poses = np.asarray(req["poses"], float)
        if first:
            rt.retarget_with_info(poses, start=req["start"])
            first = False
        c0, t0 = time.thread_time(), time.perf_counter()
        rt.retarget_with_info(poses, start=req["start"])
        ms, cpu = (time.perf_counter() - t0) * 1e3, (time.thread_time() - c0) * 1e3
        print(json.dumps({"ms": ms, "cpu_ms": cpu}), flush=True)
    return 0


class AloneWorker:
    def __init__(self, src: Path):
        env = dict(os.environ, PYTHONPATH=str(src))
        self.proc = subprocess.Popen([sys.executable, __file__, "--alone-worker"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, env=env, text=True)

    def retarget(self, poses: np.ndarray, start: dict) -> dict:
        self.proc.stdin.write(json.dumps({"poses": poses.tolist(), "start": start}) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(10)


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        return next(l.split(":", 1)[1].strip() for l in out.splitlines() if l.startswith("Model name"))
    except (OSError, StopIteration):
        return "unknown CPU"


def ref_tree(commit: str) -> Path:
    """A worktree of ``commit`` at /tmp/ref_<commit> (added when absent)."""
    path = Path(tempfile.gettempdir()) / f"ref_{commit}"
    if not (path / "src").is_dir():
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(path), commit], check=True,
                       stdout=subprocess.DEVNULL)
    return path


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


def nanmedian(x) -> float:
    x = [v for v in x if np.isfinite(v)]
    return float(np.median(x)) if x else float("nan")


def percentile(x, q) -> float:
    x = [v for v in x if np.isfinite(v)]
    return float(np.percentile(np.asarray(x, float), q)) if len(x) else float("nan")


def run_round(side: str, src: Path, n: int, offset: int, args, domain: int, worker: AloneWorker, log) -> tuple:
    """Bring the suite of ``src`` up, send ``n`` sentences, bring it down; (rows, memory, error or None)."""
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float32MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from baxter_sim.robot import ARM_JOINTS
    from t2a_ros.bringup import Suite, print_sink, suite_env, suite_specs
    from t2a_ros.convert import msg_to_pose_sequence, pose_sequence_request
    from t2a_ros.interface import POSE_TOPIC, RELIABLE_QOS
    from t2a_ros.say import SentenceFollower

    env = suite_env(domain_id=domain)
    env["PYTHONPATH"] = str(src)
    suite = Suite(suite_specs(real_time=True, model=args.model), env, sink=print_sink(log))
    suite.start()
    follower, rows, mem, error = None, [], {}, None
    poses: dict[str, np.ndarray] = {}
    try:
        follower = SentenceFollower(f"t2a_bench_latency_{os.getpid()}")
        follower.node.create_subscription(
            Float32MultiArray, POSE_TOPIC,
            lambda m: poses.__setitem__(pose_sequence_request(m), msg_to_pose_sequence(m)), RELIABLE_QOS)
        hold_pub = follower.node.create_publisher(JointTrajectory, "/baxter/joint_trajectory", QoSProfile(depth=10))
        problem = follower.wait_ready(120.0)
        if problem:
            return rows, mem, problem
        follower.spin_until(lambda: hold_pub.get_subscription_count() > 0, 10.0)
        for i in range(n):
            if suite.exited():
                return rows, mem, f"{suite.exited()[0].name} died"
            if not follower.wait_still(10.0, window=0.15):
                return rows, mem, "the robot did not come to rest"
            sentence = SENTENCES[(offset + i) % len(SENTENCES)]
            start = dict(zip(follower.joint_names, follower.last.tolist()))
            o = follower.send(sentence, seed=SEED + offset + i)  # the same draws on both sides (with the action)
            follower.follow(o, args.timeout, until="motion")
            gen = next((e for e in o.events if e.stage == "generated"), None)
            ret = next((e for e in o.events if e.stage == "retargeted"), None)
            ret_ms = next((float(m.group(1)) for m in [re.search(r"in ([0-9.]+) ms", ret.message if ret else "")] if m),
                          float("nan"))
            marks = {"sent": o.t_sent, "motion": o.t_sent + (o.first_motion or float("nan"))}
            for e in o.events:
                for key in ("received_mono", "picked_mono", "handed_mono"):
                    if key in e.values:
                        marks.setdefault(f"{e.node}/{key}", float(e.values[key]))
            seg = {f"{name}_ms": (marks.get(f"{b[0]}/{b[1]}" if b[1] else b[0], float("nan"))
                                  - marks.get(f"{a[0]}/{a[1]}" if a[1] else a[0], float("nan"))) * 1e3
                   for name, (a, b) in SEGMENTS.items()}
            check = next((e.values.get("check_ms") for e in o.events if e.stage == "executing"), None)
            row = {"side": side, "sentence": sentence, "ok": o.first_motion is not None,
                   "motion_ms": (o.first_motion or float("nan")) * 1e3,
                   **{f"{k}_ms": o.stages.get(k, float("nan")) * 1e3
                      for k in ("accepted", "generated", "retargeted", "executing")},
                   **{f"generation{k}_ms": float(gen.values.get(f"generation{k}_ms", "nan")) if gen else float("nan")
                      for k in ("", "_cpu")},
                   "retarget_ms": ret_ms,
                   "retarget_cpu_ms": float(ret.values.get("retarget_cpu_ms", "nan")) if ret else float("nan"),
                   "alone_ms": float("nan"), "alone_cpu_ms": float("nan"), **seg,
                   "check_ms": float(check) if check else float("nan")}
            # stop the robot where it is, so the next sentence starts from rest
            if follower.last is not None:
                idx = [follower.joint_names.index(j) for j in ARM_JOINTS]
                follower.spin_until(lambda: False, 0.02)
                hold_pub.publish(hold_trajectory(ARM_JOINTS, follower.last[idx]))
            if o.request in poses and follower.wait_still(10.0, window=0.15):
                alone = worker.retarget(poses.pop(o.request), start)
                row["alone_ms"], row["alone_cpu_ms"] = alone["ms"], alone["cpu_ms"]
            rows.append(row)
            print(f"{side:>8} {len(rows):3d} {row['motion_ms']:7.1f} ms  (accepted {row['accepted_ms']:5.1f}, generated "
                  f"{row['generated_ms']:5.1f}, retargeted {row['retargeted_ms']:6.1f}, executing "
                  f"{row['executing_ms']:6.1f}; retarget in node {row['retarget_ms']:5.1f} ms, alone "
                  f"{row['alone_ms']:5.1f})  {sentence}" + ("" if row["ok"] else f"  FAILED: {o.reason}"), flush=True)
        mem = {c.name: proc_mem_mb(c.pid) for c in suite.children}
    finally:
        if follower is not None:
            follower.close()
        suite.stop()
    return rows, mem, error


def summary(side: str, rows: list[dict]) -> dict:
    ok = [r for r in rows if r["ok"]]
    lat = [r["motion_ms"] for r in ok]
    med = {k: nanmedian([r[f"{k}_ms"] for r in ok])
           for k in ("accepted", "generated", "retargeted", "executing", "generation", "generation_cpu", "retarget",
                     "retarget_cpu", "alone", "alone_cpu")}
    ratios = [r["retarget_ms"] / r["alone_ms"] for r in ok if np.isfinite(r["retarget_ms"] / r["alone_ms"])]
    s = dict(side=side, ok=len(ok), n=len(rows), p50=percentile(lat, 50), p95=percentile(lat, 95),
             max=max(lat, default=float("nan")), node_alone=float(np.median(ratios)) if ratios else float("nan"), **med)
    print(f"\n{side}: sentence -> first JointState showing motion, {len(ok)}/{len(rows)} sentences:")
    print(f"  p50 {s['p50']:.1f} ms   p95 {s['p95']:.1f} ms   max {s['max']:.1f} ms")
    print("  median stage arrival after publishing: " + ", ".join(
        f"{k} {med[k]:.1f} ms" for k in ("accepted", "generated", "retargeted", "executing")) + f", first motion {s['p50']:.1f} ms")
    print(f"  median work: generation {med['generation']:.1f} ms (thread CPU {med['generation_cpu']:.1f}); "
          f"retargeting inside the node {med['retarget']:.1f} ms (thread CPU {med['retarget_cpu']:.1f}), alone {med['alone']:.1f} ms (CPU {med['alone_cpu']:.1f}); "
          f"inside / alone, median per request: {s['node_alone']:.2f}")
    if ok and np.isfinite([r["language_ms"] for r in ok]).any():
        print("  median segments (nodes' timestamps): " + ", ".join(
            f"{k} {nanmedian([r[f'{k}_ms'] for r in ok]):.1f}" for k in SEGMENTS)
            + f" ms; the bridge's path check {nanmedian([r['check_ms'] for r in ok]):.1f} ms")
    return s


def main(argv=None) -> int:
    if argv is None and sys.argv[1:2] == ["--alone-worker"]:
        return alone_worker()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=30, help="sentences per side (default 30)")
    ap.add_argument("--ref", default="2cc7bb7", help="reference commit run beside this code ('none': only this)")
    ap.add_argument("--rounds", type=int, default=3, help="bring-ups per side, alternating (default 3)")
    ap.add_argument("--model", default=None, help="gan (default), baseline or a model folder")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a random one of its own)")
    ap.add_argument("--timeout", type=float, default=10.0, help="s to wait for motion per sentence (default 10)")
    ap.add_argument("--csv", type=Path, default=None, help="write per-sentence figures here")
    args = ap.parse_args(argv)

    domain = args.domain_id if args.domain_id is not None else random.SystemRandom().randint(1, 101)
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    sides = {"this": REPO / "src"}
    if args.ref.lower() != "none":
        sides[args.ref] = ref_tree(args.ref) / "src"
    log_path = Path(tempfile.gettempdir()) / f"bench_latency_{os.getpid()}.log"
    load0 = os.getloadavg()
    print(f"bench: {cpu_model()}, {os.cpu_count()} CPUs, load average {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f}; "
          f"ROS_DOMAIN_ID={domain}; sides {', '.join(f'{k} ({v})' for k, v in sides.items())} (logs {log_path})",
          flush=True)
    import rclpy

    rclpy.init()
    workers = {side: AloneWorker(src) for side, src in sides.items()}
    rows: dict[str, list] = {side: [] for side in sides}
    mem: dict[str, dict] = {}
    rounds = max(1, args.rounds)
    error = None
    try:
        with open(log_path, "w") as log:
            for r in range(rounds):
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for side in order:
                    n = args.n // rounds + (1 if r < args.n % rounds else 0)
                    got, mem[side], error = run_round(side, sides[side], n, len(rows[side]), args, domain,
                                                      workers[side], log)
                    rows[side] += got
                    if error:
                        print(f"bench: {side}: {error}", file=sys.stderr)
                        return 1
    finally:
        for w in workers.values():
            w.close()
        rclpy.try_shutdown()

    stats = {side: summary(side, rows[side]) for side in sides}
    load1 = os.getloadavg()
    print(f"\nCPU: {cpu_model()}; load average at the start {load0[0]:.2f}, at the end {load1[0]:.2f} "
          f"(1 min), {load1[2]:.2f} (15 min)")
    if len(sides) == 2:
        this, ref = stats["this"], stats[args.ref]
        for k in ("p50", "p95"):
            ratio = this[k] / ref[k]
            print(f"  {k} this / {args.ref}: {this[k]:.1f} / {ref[k]:.1f} ms = {ratio:.2f} "
                  f"(target <= {TARGET_RATIO}: {'met' if ratio <= TARGET_RATIO else 'NOT met'})")
        print(f"  retargeting inside the node / alone: this {this['node_alone']:.2f}, {args.ref} {ref['node_alone']:.2f}"
              f" (target <= 1.3)")
    print("resident memory (MB) of the last round: node, VmRSS at the end, peak VmHWM")
    for side in mem:
        for name, m in mem[side].items():
            print(f"  {side:>8} {name:<14} {m['VmRSS']:7.1f}   peak {m['VmHWM']:7.1f}")
    if args.csv:
        import csv

        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(next(iter(rows.values()))[0]))
            w.writeheader()
            for side in rows:
                w.writerows(rows[side])
    return 0 if all(s["ok"] == s["n"] for s in stats.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
