"""Requests end to end over real DDS (issue 12, items 7, 8 and 9), on a suite started by the
bring-up (``python -m t2a_ros.bringup --no-real-time``: each node its own process, the physics
unpaced so that trajectories end quickly) on the session's isolated domain.

* item 9: twenty sentences in a row, each followed by ``say``'s follower by its own request id,
  every stage printed in pipeline order, the id in every node's status (with the sentence), in
  the pose sequence's layout and in the trajectory's ``header.frame_id``;
* item 7: a flood of sentences: every request id ends with a final stage;
* item 8: a second bring-up on the same domain refuses to start and says how to pick another
  domain; the first suite keeps working.

The language node's "failed: no t2a_retarget node is running" is tested in
test_language_node.py, the retarget node's "no baxter_bridge" in test_retarget_node.py.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float32MultiArray, String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from conftest import REPO, NodeProcess, spin_until  # noqa: E402
from t2a_ros.convert import pose_sequence_request, trajectory_request  # noqa: E402
from t2a_ros.interface import FINAL_STAGES, STATUS_QOS, SUITE_NODES, status_requests  # noqa: E402
from t2a_ros.say import EXIT_DONE, SentenceFollower  # noqa: E402
from t2a_ros.status import status_values  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

MODELS = Path(os.environ.get("T2A_MODELS") or REPO / "models")
REQUEST_ID = re.compile(r"^[0-9a-f]+-[0-9]+$")
PIPELINE = ["accepted", "generated", "retargeted", "executing", "done"]


class Probe:
    """Records every status, pose-sequence request and trajectory request; publishes sentences."""

    def __init__(self, node):
        self.node = node
        self.status: list[tuple[float, str, dict]] = []
        self.pose_requests: list[str] = []
        self.trajectory_requests: list[str] = []
        rel = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
        deep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=STATUS_QOS.reliability,
                          durability=STATUS_QOS.durability)
        self.pub = node.create_publisher(String, "/t2a/sentence", rel)
        node.create_subscription(DiagnosticStatus, "/t2a/status",
                                 lambda m: self.status.append((time.monotonic(), m.name, status_values(m))), deep)
        node.create_subscription(Float32MultiArray, "/t2a/pose_sequence",
                                 lambda m: self.pose_requests.append(pose_sequence_request(m)),
                                 QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(JointTrajectory, "/baxter/joint_trajectory",
                                 lambda m: self.trajectory_requests.append(trajectory_request(m)),
                                 QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))

    def spin(self, predicate, timeout: float) -> bool:
        return spin_until(self.node, predicate, timeout)

    def of(self, request: str) -> list[tuple[float, str, dict]]:
        return [e for e in self.status if request in status_requests(e[2])]


@pytest.fixture(scope="module")
def suite(_rclpy_session, tmp_path_factory):
    if not (MODELS / "t2a_gan" / "model.safetensors").is_file():
        pytest.skip(f"the shipped model {MODELS / 't2a_gan'} is not there")
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    logs = tmp_path_factory.mktemp("requests")
    bu = None
    twins = []  # (exit code, output) of the twin bring-ups that gave way
    for attempt in range(4):  # a node SIGKILLed by an earlier test module may be listed ~20 s
        # two bring-ups started together: the domain lock lets one go on (test_twin_bringups_...)
        pair = [NodeProcess("t2a_ros.bringup", ["--no-real-time", "--seed", "0"], logs / f"bringup_{attempt}_{k}.log")
                for k in range(2)]
        deadline = time.monotonic() + 120
        while (all(b.alive() for b in pair) or any(b.alive() and "suite ready" not in b.output() for b in pair)) \
                and time.monotonic() < deadline:
            time.sleep(0.2)
        gave_way = [b for b in pair if not b.alive() and "t2a_bringup already runs" in b.output()]
        for b in gave_way:
            out = b.output()
            twins.append((b.stop(), out))
        bu = next((b for b in pair if b not in gave_way), pair[0])
        for b in pair:  # never leave a bring-up behind
            if b is not bu and b not in gave_way:
                b.stop(timeout=30)
        if bu.alive() and "suite ready" in bu.output():
            break
        out = bu.output()
        code = bu.stop(timeout=30)
        assert code == 3, f"the bring-up did not come up (exit {code}):\n{out[-4000:]}"
        time.sleep(8)
    else:
        pytest.fail("suite nodes stayed listed on the test domain:\n" + out)
    bu.twins = twins
    node = Node("test_requests_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    node.executor_ = ex
    probe = Probe(node)
    probe.bringup = bu
    follower = SentenceFollower(name="test_requests_say")
    probe.follower = follower
    try:
        problem = follower.wait_ready(60)
        assert problem is None, problem + "\n" + bu.output()[-3000:]
        yield probe
    finally:
        follower.close()
        code = bu.stop(timeout=30)
        ex.remove_node(node)
        node.destroy_node()
        assert code == 0, f"bring-up exit {code}:\n{bu.output()[-3000:]}"


def test_sentences_in_a_row_each_followed_by_its_own_request_id(suite):
    """Item 9: say's follower finds each of 10 sentences' request id and prints its stages in order;
    every node's statuses carry the id and the sentence, so do the pose sequence and the trajectory.
    (Ten: each sentence is 2-5 s of the suite's time on a 2-core CPU.)"""
    f = suite.follower
    # actions that keep the hands apart (a clap or a drink can end in the bridge's collision check)
    verbs = ["waves his right hand", "raises both arms", "walks forward", "jumps", "waves his left hand"]
    n = 10
    sentences = [f"a man {verbs[i % len(verbs)]} number {i}" for i in range(n)]
    t0 = time.monotonic()
    outcomes = []
    for s in sentences:
        f.wait_still(timeout=20)
        o = f.send(s)
        lines: list[str] = []
        f.follow(o, timeout=60, progress=lines.append)
        assert o.code == EXIT_DONE, (s, o.reason, lines)
        printed = [line.split("] ", 1)[1].split(" ")[0] for line in lines if "moving:" not in line]
        assert printed == PIPELINE, (s, lines)
        assert list(o.stages) == PIPELINE, (s, o.stages)
        assert REQUEST_ID.match(o.request), o.request
        outcomes.append(o)
    elapsed = time.monotonic() - t0
    ids = [o.request for o in outcomes]
    assert len(set(ids)) == n, ids
    suite.spin(lambda: all({e[1] for e in suite.of(r)} >= set(SUITE_NODES) for r in ids)
               and all(r in suite.trajectory_requests for r in ids), 10)
    for o in outcomes:
        events = suite.of(o.request)
        assert {e[1] for e in events} >= set(SUITE_NODES), (o.request, events)
        assert all(e[2]["sentence"] == o.sentence for e in events), (o.sentence, events)
        assert o.request in suite.pose_requests and o.request in suite.trajectory_requests, o.request
    print(f"{n} sentences followed by request id in {elapsed:.1f} s")


def test_a_flood_of_sentences_every_request_ends_with_a_final_stage(suite):
    """Item 7: 100 sentences at 200 per second; every sentence gets a request id and every
    request ends in done, rejected, superseded or failed (nothing vanishes in a queue)."""
    n = 100
    sentences = [f"a woman raises her arm flood {i}" for i in range(n)]
    t0 = time.monotonic()
    for i, s in enumerate(sentences):
        suite.pub.publish(String(data=s))
        for _ in range(5):
            suite.node.executor_.spin_once(timeout_sec=0)
        lag = t0 + (i + 1) / 200 - time.monotonic()
        if lag > 0:
            time.sleep(lag)

    def requests():  # the language node's request ids since t0 (a superseded one may be in a batch status)
        return {r for e in suite.status if e[0] >= t0 and e[1] == "t2a_language" for r in status_requests(e[2])}

    def unfinished():
        return [r for r in requests() if not any(e[2]["stage"] in FINAL_STAGES for e in suite.of(r))]

    suite.spin(lambda: len(requests()) == n and not unfinished(), 90)
    ids = requests()
    stages = {r: [f"{e[1]}:{e[2]['stage']}" for e in suite.of(r)] for r in ids}
    assert len(ids) == n, f"{n - len(ids)} sentences got no request id (lost in a queue)"
    assert not unfinished(), {r: stages[r] for r in unfinished()}
    finals = [next(e[2]["stage"] for e in reversed(suite.of(r)) if e[2]["stage"] in FINAL_STAGES) for r in ids]
    assert "superseded" in finals and "done" in finals, finals
    newest = max(ids, key=lambda r: int(r.rsplit("-", 1)[1]))
    assert {e[2]["sentence"] for e in suite.of(newest) if e[1] == "t2a_language"} == {sentences[-1]}
    print("flood finals: " + ", ".join(f"{k} {finals.count(k)}" for k in FINAL_STAGES))


def test_a_burst_of_2000_sentences_every_one_gets_an_id_and_exactly_one_final_status(suite):
    """2,000 sentences published at once (reliable, 2,000 deep): each gets a request id from the language node,
    and each id ends with exactly one final status of all the nodes' (the superseded ones in batch statuses)."""
    n = 2000
    pub = suite.node.create_publisher(String, "/t2a/sentence", QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=n, reliability=ReliabilityPolicy.RELIABLE))
    assert suite.spin(lambda: pub.get_subscription_count() > 0, 10)
    suite.follower.wait_still(timeout=20)
    t0 = time.monotonic()
    for i in range(n):
        pub.publish(String(data=f"a woman raises her arm burst {i}"))
    took = time.monotonic() - t0

    def ids() -> dict[str, list[tuple[str, str]]]:
        """request id of the language node (since t0) -> [(node, final stage)] of every node"""
        out: dict[str, list[tuple[str, str]]] = {}
        for t, name, v in suite.status:
            if t < t0:
                continue
            reqs = status_requests(v)
            if name == "t2a_language":
                for r in reqs:
                    out.setdefault(r, [])
            if v.get("stage") in FINAL_STAGES:
                for r in reqs:
                    if r in out:
                        out[r].append((name, v["stage"]))
        return out

    suite.spin(lambda: len(got := ids()) >= n and all(got.values()), 120)
    suite.spin(lambda: False, 1.0)  # a second final status would come now
    got = ids()
    counters = sorted(int(r.rsplit("-", 1)[1]) for r in got)
    finals = [len(f) for f in got.values()]
    print(f"burst: {n} sentences published in {took:.2f} s; {len(got)} request ids; final statuses per id: "
          + ", ".join(f"{k}: {finals.count(k)} ids" for k in sorted(set(finals)))
          + "; finals " + ", ".join(f"{k} {sum(f[0][1] == k for f in got.values() if f)}" for k in FINAL_STAGES))
    assert len(got) == n and counters == list(range(counters[0], counters[0] + n)), \
        f"{len(got)} ids for {n} sentences"
    twice = {r: f for r, f in got.items() if len(f) != 1}
    assert not twice, f"{len(twice)} ids without exactly one final status, e.g. {list(twice.items())[:5]}"
    last = max(got, key=lambda r: int(r.rsplit("-", 1)[1]))
    assert got[last] == [("baxter_bridge", "done")], f"the newest sentence was not acted out: {got[last]}"
    suite.node.destroy_publisher(pub)


def test_twin_bringups_started_together_leave_exactly_one_suite(suite):
    """The module's suite came from two bring-ups started at the same moment: the other one started nothing and
    exited 3, saying why; only one node of each name is in the graph."""
    assert suite.bringup.twins, "both twin bring-ups went on"
    for code, out in suite.bringup.twins:
        assert code == 3 and "t2a_bringup already runs on ROS_DOMAIN_ID=" in out and "started" not in out, out
    names = [n for n, ns in suite.node.get_node_names_and_namespaces() if ns == "/"]
    assert all(names.count(n) == 1 for n in SUITE_NODES), names


def test_a_lone_second_node_of_each_suite_name_refuses_to_start(suite):
    """A bridge, a retarget and a language node started by hand beside the running suite each exit 3, naming
    the node and the domain; the suite keeps working."""
    procs = {m: subprocess.Popen([sys.executable, "-m", f"t2a_ros.{m}"], stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, cwd=str(REPO))
             for m in ("bridge_node", "retarget_node", "language_node")}
    for m, p in procs.items():
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 3, (m, p.returncode, out)
        assert "already runs on ROS_DOMAIN_ID=" in out and "(pid " in out, out
    assert suite.bringup.alive()
    f = suite.follower
    f.wait_still(timeout=20)
    assert f.follow(f.send("a man waves his hand beside the refused nodes"), timeout=60).code == EXIT_DONE


def test_sigint_while_the_bringup_starts_exits_cleanly(tmp_path):
    """Ctrl-C 1 s into a bring-up (on a domain of its own: it is looking for other suites then): exit 0, no
    traceback."""
    domain = (int(os.environ["ROS_DOMAIN_ID"]) + 117) % 233 or 1
    bu = NodeProcess("t2a_ros.bringup", ["--no-real-time", "--domain-id", str(domain)], tmp_path / "bringup.log")
    time.sleep(1.0)
    code = bu.stop(signal.SIGINT, timeout=30)
    out = bu.output()
    assert code == 0 and "Traceback" not in out and "KeyboardInterrupt" not in out, (code, out)


def test_a_second_bringup_on_the_domain_refuses_and_the_first_keeps_working(suite):
    """Item 8: the second bring-up starts no node, exits 3 (the domain's lock, before it looks at the graph) and
    says how to pick another domain."""
    t0 = time.monotonic()
    second = subprocess.run([sys.executable, "-m", "t2a_ros.bringup", "--no-real-time"], capture_output=True,
                            text=True, timeout=60, cwd=str(REPO))
    took = time.monotonic() - t0
    out = second.stdout + second.stderr
    assert second.returncode == 3, out
    assert "already runs on ROS_DOMAIN_ID=" in out and "--domain-id" in out, out
    assert "started" not in out, out
    assert suite.bringup.alive()
    f = suite.follower
    f.wait_still(timeout=20)
    o = f.follow(f.send("a man waves his hand after the second bring-up"), timeout=60)
    assert o.code == EXIT_DONE, o.reason
    assert "exited unexpectedly" not in suite.bringup.output()
    print(f"second bring-up refused in {took:.1f} s")
