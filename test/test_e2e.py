"""The whole suite end to end: every node started by its ``python -m`` entry point in its
own process, on the session's isolated ROS domain, with the shipped model (models/t2a_gan,
or ``$T2A_MODELS``), talking over real DDS. One running suite is shared by the tests of
this module (module-scoped fixture); the bring-up and model-file tests start their own
processes."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from conftest import REPO, NodeProcess, spin_until, stop_all  # noqa: E402
from t2a_ros.status import STATUS_QOS, status_values  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

MODELS = Path(os.environ.get("T2A_MODELS") or REPO / "models")
GAN = MODELS / "t2a_gan"
NODES = {"bridge": "t2a_ros.bridge_node", "retarget": "t2a_ros.retarget_node", "language": "t2a_ros.language_node"}


def reliable_qos() -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def need_model():
    if not (GAN / "model.safetensors").is_file():
        pytest.skip(f"the shipped model {GAN} is not there yet (models/t2a_gan is committed after training)")


def log(p: NodeProcess) -> str:
    """A process's output so far (also after ``stop()``, which closes the file)."""
    return p.log_path.read_text(errors="replace")


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def suite_processes(domain: int) -> list[tuple[int, str]]:
    """(pid, command line) of every live process of ours running a t2a_ros module on ``domain``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if "t2a_ros." not in cmd:
                continue
            env = (d / "environ").read_bytes().split(b"\0")
            state = next(l for l in (d / "status").read_text().splitlines() if l.startswith("State:"))
        except (OSError, StopIteration):
            continue
        if f"ROS_DOMAIN_ID={domain}".encode() in env and "zombie" not in state:
            found.append((int(d.name), cmd))
    return found


class Probe:
    """The test's view of the suite: publishes sentences, records everything else."""

    def __init__(self, node):
        self.node = node
        self.status: list[tuple[float, str, dict, str]] = []  # (time, node name, values, message)
        self.states: list[tuple[float, np.ndarray]] = []
        self.names: list[str] = []
        self.trajectories: list[tuple[float, JointTrajectory]] = []
        reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = node.create_publisher(String, "/t2a/sentence", reliable)
        # a deep reader queue: the flood test counts statuses, and a KEEP_LAST reader that
        # falls behind replaces the oldest (the suite's own readers need no such depth)
        status_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=STATUS_QOS.reliability,
                                durability=STATUS_QOS.durability)
        self.status_sub = node.create_subscription(DiagnosticStatus, "/t2a/status", self._on_status, status_qos)
        node.create_subscription(JointState, "/baxter/joint_states", self._on_state,
                                 QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.traj_sub = node.create_subscription(JointTrajectory, "/baxter/joint_trajectory", self._on_traj, reliable)

    def _on_status(self, msg):
        self.status.append((time.monotonic(), msg.name, status_values(msg), msg.message))

    def _on_state(self, msg):
        self.names = list(msg.name)
        self.states.append((time.monotonic(), np.asarray(msg.position, float)))
        if len(self.states) > 20000:
            del self.states[:10000]

    def _on_traj(self, msg):
        self.trajectories.append((time.monotonic(), msg))

    def spin(self, seconds: float) -> None:
        spin_until(self.node, lambda: False, seconds)

    def wait(self, predicate, timeout: float, what: str) -> None:
        assert spin_until(self.node, predicate, timeout), f"timed out after {timeout} s waiting for {what}"

    def events(self, since: float, node: str | None = None, stage: str | None = None) -> list[tuple]:
        return [e for e in self.status if e[0] >= since and (node is None or e[1] == node)
                and (stage is None or e[2].get("stage") == stage)]

    def say(self, sentence: str) -> float:
        t = time.monotonic()
        self.pub.publish(String(data=sentence))
        return t

    def wait_still(self, timeout: float = 60.0) -> np.ndarray:
        """Wait until the robot has not moved for 0.3 s; its positions then."""
        def still():
            recent = [q for t, q in self.states[-60:] if t > time.monotonic() - 0.3]
            return len(recent) >= 20 and float(np.ptp(np.array(recent), axis=0).max()) < 1e-5
        self.wait(still, timeout, "the robot to come to rest")
        return self.states[-1][1].copy()

    def language_event(self, since: float, sentence: str, stages=("rejected", "generated")):
        for e in self.events(since, "t2a_language"):
            if e[2].get("sentence") == sentence[:200] and e[2].get("stage") in stages:
                return e
        return None


@pytest.fixture(scope="module")
def suite(_rclpy_session, tmp_path_factory):
    """bridge, retarget and language node processes plus a probe node in this process."""
    need_model()
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    logs = tmp_path_factory.mktemp("e2e_logs")
    procs: dict[str, NodeProcess] = {}
    node = Node("test_e2e_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    node.executor_ = ex
    try:
        for key in ("bridge", "retarget", "language"):
            procs[key] = NodeProcess(NODES[key], [], logs / f"{key}.log")
        probe = Probe(node)
        probe.procs = procs
        probe.logs = logs

        def up():  # matched at the DDS level (a graph count can come first; a volatile writer's
            # statuses published before the match never reach this reader)
            return (len(probe.states) > 10 and probe.pub.get_subscription_count() > 0
                    and probe.status_sub.get_publisher_count() >= 3 and probe.traj_sub.get_publisher_count() >= 1
                    and node.count_subscribers("/t2a/pose_sequence") >= 1 and "loaded" in procs["language"].output())
        ok = spin_until(node, lambda: up() or not all(p.alive() for p in procs.values()), 60)
        assert ok and all(p.alive() for p in procs.values()), "suite did not come up:\n" + "\n".join(
            f"--- {k}:\n{p.output()[-3000:]}" for k, p in procs.items())
        # matched counts can include the writers of an earlier test's nodes that discovery has not
        # dropped yet: hear each node's own status first (a rejected empty sentence, a rejected
        # malformed pose sequence), sent again each second until it arrives
        from std_msgs.msg import Float32MultiArray

        poses = node.create_publisher(Float32MultiArray, "/t2a/pose_sequence", reliable_qos())
        for who, send in (("t2a_language", lambda: probe.pub.publish(String(data=""))),
                          ("t2a_retarget", lambda: poses.publish(Float32MultiArray(data=[1.0])))):
            t0 = time.monotonic()
            for _ in range(20):
                send()
                if spin_until(node, lambda: probe.events(t0, who, "rejected"), 1.0):
                    break
            assert probe.events(t0, who, "rejected"), f"no status heard from {who}:\n{procs[who.split('_')[1]].output()}"
        node.destroy_publisher(poses)
        yield probe
    finally:
        stop_all(procs.values())
        ex.remove_node(node)
        node.destroy_node()


def _interp_reference(traj: JointTrajectory, names: list[str], t: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Trajectory positions at times ``t`` (s from start), piecewise linear; (state indices, (len t, J))."""
    times = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in traj.points])
    q = np.array([p.positions for p in traj.points])
    ref = np.stack([np.interp(t, times, q[:, j]) for j in range(q.shape[1])], axis=1)
    return [names.index(n) for n in traj.joint_names], ref


def assert_follows(suite: Probe, t_exec: float, traj: JointTrajectory, window: float) -> None:
    """The joint states received in ``window`` s after 'executing' track ``traj`` (same receive clock)."""
    sel = [(t - t_exec, q) for t, q in suite.states if t_exec + 0.05 < t < t_exec + window]
    assert len(sel) > 50 * window, f"only {len(sel)} joint states in {window:.1f} s"
    ts = np.array([t for t, _ in sel])
    idx, ref = _interp_reference(traj, suite.names, ts)
    err = np.array([q for _, q in sel])[:, idx] - ref
    rms = float(np.sqrt(np.mean(err ** 2)))
    assert rms < 0.05, f"tracking error rms {rms:.4f} rad over {window:.1f} s"


# ----------------------------------------------------------------------------- model files


def test_language_node_exits_nonzero_on_missing_or_corrupt_model(tmp_path):
    corrupt = tmp_path / "corrupt_model"
    corrupt.mkdir()
    (corrupt / "config.json").write_text((GAN / "config.json").read_text() if (GAN / "config.json").is_file() else "{}")
    (corrupt / "model.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00not a safetensors file")
    cases = {"missing": (tmp_path / "no_such_model", "does not exist"),
             "corrupt": (corrupt, "not a" if (GAN / "config.json").is_file() else "not a valid model config")}
    # each on a domain of its own: one language node per domain (t2a_ros.claim), and the module's suite may be up
    domains = {k: str((int(os.environ["ROS_DOMAIN_ID"]) + 140 + i) % 233 or 1) for i, k in enumerate(cases)}
    procs = {k: NodeProcess(NODES["language"], ["--ros-args", "-p", f"model:={path}"], tmp_path / f"{k}.log",
                            env={"ROS_DOMAIN_ID": domains[k]})
             for k, (path, _) in cases.items()}
    try:
        for k, p in procs.items():
            p.proc.wait(60)
    finally:
        codes = {k: p.stop() for k, p in procs.items()}
    for k, (path, text) in cases.items():
        out = log(procs[k])
        assert codes[k] != 0, f"{k} model: exit code 0\n{out}"
        assert "cannot load the text-to-action model" in out and text in out, out
        assert "Traceback" not in out, f"{k} model: a traceback instead of a clear error\n{out}"


# ----------------------------------------------------------------------------- bring-up


def _bringup_domain() -> int:
    return (int(os.environ["ROS_DOMAIN_ID"]) + 100) % 233


def _started_pids(proc: NodeProcess, timeout: float = 20.0) -> dict[str, int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(r"\[bringup\] started (.*)", proc.output())
        if m:
            return {name: int(pid) for name, pid in re.findall(r"(\w+) \(pid (\d+)\)", m.group(1))}
        assert proc.alive(), proc.output()
        time.sleep(0.1)
    raise AssertionError("bringup did not start its nodes:\n" + proc.output())


@pytest.fixture
def busy_cpus():
    """A busy loop on every core while the test runs (each ends by itself after 3 min): a slow machine."""
    loop = "import time\nt = time.monotonic() + 180\nwhile time.monotonic() < t: pass"
    procs = [subprocess.Popen([sys.executable, "-c", loop]) for _ in range(os.cpu_count() or 1)]
    yield len(procs)
    for p in procs:
        p.kill()
        p.wait(5)


# "ready" is tested on a loaded CPU only: the same checks as on an idle one, where the race shows
@pytest.mark.parametrize("sig,when", [(signal.SIGINT, "ready on a loaded CPU"), (signal.SIGTERM, "starting")])
def test_bringup_stops_every_node_and_leaves_no_process(launch, request, sig, when):
    """Ready means working: when bring-up says "suite ready", every node has said it is up (its log
    lines come prefixed with its name) and the bridge's physics runs (the line it writes before its
    first joint state is there), also with every core busy, where "ready" used to come over a second
    before the bridge had started its physics."""
    need_model()
    if "loaded" in when:
        request.getfixturevalue("busy_cpus")
    domain = _bringup_domain()
    bu = launch("t2a_ros.bringup", "--domain-id", str(domain))
    pids = _started_pids(bu)
    assert set(pids) == {"baxter_bridge", "t2a_retarget", "t2a_language"}
    assert {p for p, _ in suite_processes(domain)} >= set(pids.values())
    if when.startswith("ready"):
        deadline = time.monotonic() + 120
        while "suite ready" not in bu.output() and time.monotonic() < deadline:
            assert bu.alive(), bu.output()
            time.sleep(0.02)
        out = bu.output()
        assert "suite ready" in out, out
        out = out[:out.index("suite ready")]  # what was said before "ready"
        for name in pids:  # every node's log lines come prefixed with its name
            assert re.search(rf"^\[{name}\] .*\[{name}\]", out, re.M), f"no prefixed line from {name} by ready:\n{out}"
        assert re.search(r"^\[baxter_bridge\] .*simulating Baxter", out, re.M), f"ready before the physics:\n{out}"
    else:
        time.sleep(1.0)  # the nodes are importing: no signal handler of their own yet
    code = bu.stop(sig, timeout=30)
    out = log(bu)
    assert code == 0, f"bringup exit {code} after {sig.name}:\n{out}"
    assert f"{sig.name}: stopping the suite" in out
    for name, pid in pids.items():
        assert not Path(f"/proc/{pid}").exists(), f"{name} (pid {pid}) still exists after {sig.name}"
    assert suite_processes(domain) == []


def test_bringup_reports_a_node_that_dies_and_exits_nonzero(launch):
    need_model()
    domain = _bringup_domain()
    bu = launch("t2a_ros.bringup", "--domain-id", str(domain))
    pids = _started_pids(bu)
    time.sleep(1.5)
    os.kill(pids["t2a_retarget"], signal.SIGKILL)
    bu.proc.wait(30)
    code = bu.stop()
    out = log(bu)
    assert code != 0, out
    assert "t2a_retarget exited unexpectedly with code -9" in out, out
    assert suite_processes(domain) == []


# ----------------------------------------------------------------------------- the running suite


def test_sentence_moves_robot_along_its_trajectory(suite):
    q0 = suite.wait_still()
    n_traj = len(suite.trajectories)
    t0 = suite.say("a man is waving his hand")
    suite.wait(lambda: suite.events(t0, "baxter_bridge", "executing"), 20, "the bridge to execute")
    # DDS orders the messages of each writer, not across the three nodes: the language and
    # retarget statuses and the trajectory itself may arrive after the bridge's status
    suite.wait(lambda: suite.events(t0, "t2a_language", "generated") and suite.events(t0, "t2a_retarget", "retargeted")
               and len(suite.trajectories) > n_traj, 5, "the upstream statuses and the trajectory")
    stages = [e[2]["stage"] for e in suite.events(t0, "t2a_language")]
    assert stages[:2] == ["accepted", "generated"], stages
    assert suite.events(t0, "t2a_retarget", "retargeted")
    t_exec = suite.events(t0, "baxter_bridge", "executing")[0][0]
    assert len(suite.trajectories) == n_traj + 1
    traj = suite.trajectories[-1][1]
    duration = traj.points[-1].time_from_start.sec + traj.points[-1].time_from_start.nanosec * 1e-9
    window = min(duration, 6.0)
    suite.spin(window + 0.3)
    # it left the start pose ...
    moved = [q for t, q in suite.states if t > t_exec]
    dev = np.max(np.abs(np.array(moved) - q0), axis=0)
    assert dev.max() > 0.05, f"the robot barely moved: max deviation {dev.max():.4f} rad"
    assert_follows(suite, t_exec, traj, window)
    if duration <= 6.0:  # a short trajectory: it must also end at its last point
        suite.wait(lambda: suite.events(t0, "baxter_bridge", "done"), 5, "done")
        idx = [suite.names.index(n) for n in traj.joint_names]
        final = suite.states[-1][1][idx]
        assert np.max(np.abs(final - np.array(traj.points[-1].positions))) < 0.02


BAD_INPUTS = {
    "empty": ("", "empty or blank"),
    "blank": (" \t \n  ", "empty or blank"),
    "too long": ("wave your hand " * 70, "the limit is 1000"),
    "control characters": ("wave\x07 your\x1b[2J hand", "control characters"),
    "no English word": ("!!! ... ???", "no English word"),
    "no known word": ("qzxwv zzkvtq", "no known word"),
}


def test_bad_inputs_are_rejected_and_the_node_stays_up(suite):
    lang = suite.procs["language"]
    for label, (text, reason) in BAD_INPUTS.items():
        t0 = suite.say(text)
        suite.wait(lambda: suite.language_event(t0, text), 10, f"a status for the {label} sentence")
        ev = suite.language_event(t0, text)
        assert ev[2]["stage"] == "rejected", f"{label}: {ev}"
        assert reason in ev[2]["reason"], f"{label}: reason {ev[2]['reason']!r}"
        assert lang.alive(), lang.output()
    # the status is published just before the log line is written: give the log a moment
    suite.wait(lambda: lang.output().count("sentence rejected") >= len(BAD_INPUTS), 3, "a log line per rejection")
    t0 = suite.say("a person raises both arms")
    suite.wait(lambda: suite.language_event(t0, "a person raises both arms"), 10, "a good sentence after the bad ones")
    assert suite.language_event(t0, "a person raises both arms")[2]["stage"] == "generated"
    # leave the pipeline quiet for the next test: this sentence's trajectory runs to its end
    suite.wait(lambda: suite.events(t0, "baxter_bridge", "done"), 60, "the good sentence's trajectory to finish")


def _say(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "t2a_ros.say", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=str(REPO))


def test_say_exits_0_when_done_and_nonzero_when_rejected(suite):
    # quiet: no trajectory still to start or finish (stillness alone can fall in the gap
    # between a sentence's generation and the start of its trajectory)
    suite.wait(lambda: time.monotonic() - max([e[0] for e in suite.events(0.0)] + [0.0]) > 1.5, 60, "a quiet pipeline")
    suite.wait_still()
    good = _say("a woman drinks a coffee", "--timeout", "90")
    assert good.returncode == 0, good.stdout + good.stderr
    for stage in ("accepted", "generated", "retargeted", "executing", "moving", "done"):
        assert stage in good.stdout, f"no {stage} line:\n{good.stdout}"
    assert "slow-down x" in good.stdout and "joints moved" in good.stdout, good.stdout
    bad = _say("!!! ???", "--timeout", "10")
    assert bad.returncode == 1, bad.stdout + bad.stderr
    assert "rejected by t2a_language" in bad.stdout and "no English word" in bad.stdout, bad.stdout


def test_flood_of_200_sentences_newest_wins_bounded_memory_flat(suite):
    lang, bridge = suite.procs["language"], suite.procs["bridge"]
    rss0 = rss_kb(lang.pid)
    logs0 = len(lang.output()), len(bridge.output())
    sentences = [f"a man waves his hand {i}" for i in range(200)]
    t0 = time.monotonic()
    for i, s in enumerate(sentences):
        suite.pub.publish(String(data=s))
        for _ in range(5):  # take what has arrived (one callback per call)
            suite.node.executor_.spin_once(timeout_sec=0)
        lag = t0 + (i + 1) / 200 - time.monotonic()
        if lag > 0:
            time.sleep(lag)
    t_end = time.monotonic()
    # a flood: 200 sentences at 200 Hz, paced by this process (on a loaded 2-core CI machine it took 1.8 s;
    # 3.05 s with another test file running beside it); at 50 a second or more it is still a flood, a hundred
    # times what the suite performs
    assert t_end - t0 < 4.0, f"publishing the flood took {t_end - t0:.2f} s"
    # settle: wait until the language node has answered the newest sentence and the pipeline is quiet
    suite.wait(lambda: suite.language_event(t0, sentences[-1]) is not None, 15, "the newest sentence's status")
    suite.wait(lambda: time.monotonic() - max(e[0] for e in suite.status) > 2.0, 30, "the suite to go quiet")
    t_quiet = max(e[0] for e in suite.events(t0))
    generated = [e for e in suite.events(t0, "t2a_language", "generated")]
    executing = suite.events(t0, "baxter_bridge", "executing")
    superseded = suite.events(t0, "t2a_language", "superseded")
    assert generated and generated[-1][2]["sentence"] == sentences[-1], "the newest sentence did not win"
    # the bound: the language node and the retarget node each keep one pending request (a newer
    # one supersedes it); each trajectory replaces the running one (no backlog):
    # at most one trajectory per generated action, each executed once, quiet soon after
    ids = [e[2].get("trajectory") for e in executing]
    assert len(ids) == len(set(ids)), f"a trajectory executed twice: {ids}"
    # counted in the nodes' own logs (every status is logged), which lose nothing under the flood
    n_generated = lang.output()[logs0[0]:].count("[generated]")
    n_executed = bridge.output()[logs0[1]:].count("[executing]")
    assert 1 <= n_executed <= n_generated, f"{n_executed} trajectories for {n_generated} actions"
    # each flood sentence the node received has one request id and ends there in exactly one of
    # generated, rejected, superseded
    per_request: dict[str, list[str]] = {}
    for e in suite.events(t0, "t2a_language"):
        if e[2].get("sentence") in sentences and e[2].get("stage") in ("generated", "rejected", "superseded"):
            per_request.setdefault(e[2]["request"], []).append(e[2]["stage"])
    assert len(per_request) <= 200 and all(len(v) == 1 for v in per_request.values()), {
        r: v for r, v in per_request.items() if len(v) != 1}
    assert t_quiet - t_end < 10.0, f"the suite was still busy {t_quiet - t_end:.1f} s after the flood"
    # still responsive
    t1 = suite.say("a person claps")
    suite.wait(lambda: suite.language_event(t1, "a person claps"), 5, "a sentence after the flood")
    assert lang.alive()
    growth_mb = (rss_kb(lang.pid) - rss0) / 1024
    assert growth_mb < 40, f"language node RSS grew {growth_mb:.1f} MB over the flood"
    print(f"flood: {n_generated} generated, {len(superseded)} superseded, {n_executed} executed, "
          f"quiet {t_quiet - t_end:.1f} s after, RSS {rss0 / 1024:.0f} -> {rss_kb(lang.pid) / 1024:.0f} MB")


def test_language_node_killed_and_restarted_while_bridge_publishes(suite):
    old = suite.procs["language"]
    os.kill(old.pid, signal.SIGKILL)
    old.proc.wait(10)
    old.stop()
    t_kill = time.monotonic()
    suite.spin(1.0)
    during = [t for t, _ in suite.states if t > t_kill]
    assert len(during) >= 50, f"only {len(during)} joint states in the second after the kill"
    assert suite.procs["bridge"].alive() and suite.procs["retarget"].alive()
    new = NodeProcess(NODES["language"], [], suite.logs / "language_restarted.log")
    suite.procs["language"] = new
    suite.wait(lambda: "loaded" in new.output() or not new.alive(), 60, "the restarted language node")
    assert new.alive(), new.output()
    sentence = "a man is jumping"
    # from rest: a trajectory that preempts a running one starts later by its hand-over (baxter_sim.executor),
    # and the tracking below is measured against the message's own times
    suite.wait_still()
    n_traj = len(suite.trajectories)
    for attempt in range(10):  # the new node's subscription may take a moment to match
        t0 = suite.say(sentence)
        if spin_until(suite.node, lambda: suite.language_event(t0, sentence), 1.5):
            break
    assert suite.language_event(t0, sentence)[2]["stage"] == "generated", new.output()
    suite.wait(lambda: suite.events(t0, "baxter_bridge", "executing"), 15, "the bridge to execute")
    t_exec = suite.events(t0, "baxter_bridge", "executing")[0][0]
    suite.wait(lambda: len(suite.trajectories) > n_traj, 5, "the trajectory (another writer than the status)")
    assert len(suite.trajectories) > n_traj
    traj = suite.trajectories[-1][1]
    suite.spin(2.0)
    assert_follows(suite, t_exec, traj, 1.8)  # the robot follows the new node's action
