"""Shared test fixtures.

* ``real_data``: the authors' dataset folder from ``T2A_DATA``; tests skip, saying so,
  when it is absent.
* ROS: the whole test session runs on its own ``ROS_DOMAIN_ID`` with localhost-only
  discovery, set in ``os.environ`` before anything starts, so every node process a test
  launches (``python -m ...``) inherits it and parallel runs never hear each other.
  ``ros_node`` is an rclpy node inside the test process; ``launch`` starts a node
  module as a real child process and stops it (SIGINT, then SIGKILL) afterwards.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# -- isolation: decided at import time, before any rclpy context exists ------------------
# Under pytest-xdist (pyproject.toml runs two workers) the workers of one run share a random block of
# domains, one each (PYTEST_XDIST_TESTRUNUID is the run's, PYTEST_XDIST_WORKER is "gw<k>"), so that
# they never hear each other; a test's own further domains are offsets from its session's.


def _session_domain() -> str:
    if os.environ.get("T2A_TEST_DOMAIN_ID"):
        return os.environ["T2A_TEST_DOMAIN_ID"]
    run, worker = os.environ.get("PYTEST_XDIST_TESTRUNUID"), os.environ.get("PYTEST_XDIST_WORKER", "")
    if run and worker.startswith("gw") and worker[2:].isdigit():
        workers = max(1, int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
        base = 1 + random.Random(run).randrange(max(1, 100 // workers)) * workers
        return str(base + int(worker[2:]) % workers)
    return str(random.Random(os.getpid() ^ int(time.time())).randint(1, 100))


_DOMAIN = _session_domain()
os.environ["ROS_DOMAIN_ID"] = _DOMAIN
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above replaces it
# Fast DDS over UDP only: its shared-memory transport leaves segments in /dev/shm behind every
# process a test kills, and a later participant that lands on a stale port misses data
# (seen here as a `say` that heard one node's status and not the others').
os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", "UDPv4")
os.environ.setdefault("PYTHONUNBUFFERED", "1")


@pytest.fixture(scope="session")
def real_data() -> Path:
    d = os.environ.get("T2A_DATA")
    if not d:
        pytest.skip("T2A_DATA is not set: the authors' Text2Action dataset is not on this machine")
    p = Path(d)
    if not (p / "pose").is_dir():
        pytest.skip(f"T2A_DATA={d} has no pose/ folder")
    return p


@pytest.fixture(scope="session")
def ros_domain() -> int:
    return int(os.environ["ROS_DOMAIN_ID"])


@pytest.fixture(scope="session")
def _rclpy_session(ros_domain):
    import rclpy

    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def ros_node(_rclpy_session, request):
    """An rclpy node in the test process, with its own single-threaded executor."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    name = "test_" + "".join(ch if ch.isalnum() else "_" for ch in request.node.name)[:50]
    node = Node(name)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    node.executor_ = ex
    yield node
    ex.remove_node(node)
    node.destroy_node()


def spin_until(node, predicate, timeout: float) -> bool:
    """Spin ``node``'s executor until ``predicate()`` is true or ``timeout`` seconds pass."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        node.executor_.spin_once(timeout_sec=0.02)
    return bool(predicate())


class NodeProcess:
    """A ``python -m module`` child process with its output in a log file."""

    def __init__(self, module: str, args: list[str], log_path: Path, env: dict | None = None):
        self.module = module
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *args], stdout=self._log, stderr=subprocess.STDOUT,
            env={**os.environ, **(env or {})}, cwd=str(REPO), start_new_session=True,
        )
        self._signalled = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    def output(self) -> str:
        if not self._log.closed:  # also after stop()
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def interrupt(self, sig=signal.SIGINT) -> None:
        """Send ``sig`` once, without waiting (:func:`stop_all` stops several processes at once)."""
        if self.proc.poll() is None and not self._signalled:
            self.proc.send_signal(sig)
            self._signalled = True

    def stop(self, sig=signal.SIGINT, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.interrupt(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


def stop_all(procs) -> None:
    """Stop ``procs`` (NodeProcess) together: each gets its SIGINT before any is waited for."""
    procs = list(procs)
    for p in procs:
        p.interrupt()
    for p in procs:
        p.stop()


@pytest.fixture
def launch(tmp_path):
    """``launch("t2a_ros.bridge_node", "--ros-args", ...)`` starts a node process."""
    started: list[NodeProcess] = []

    def _launch(module: str, *args: str, env: dict | None = None) -> NodeProcess:
        p = NodeProcess(module, list(args), tmp_path / f"{module.replace('.', '_')}_{len(started)}.log", env)
        started.append(p)
        return p

    yield _launch
    stop_all(started)


#: the test modules that start nodes, a real-time simulation or the suite: under pytest-xdist (``--dist loadgroup``)
#: they are one group, run one after another on one worker, beside the other modules (one group each: the model,
#: the retargeter, the data) on the other. Two of them at once on a 2-core CPU missed real time: with one file a
#: worker, a CI run failed three tracking tests (test_e2e's, two of test_follow_action's) that pass alone.
#: (The language node's, the BLAS threads', the console scripts' and the domain isolation's modules start nodes but
#: no simulation, and time nothing: they run on the other worker.)
ROBOT_MODULES = frozenset({
    "test_bridge_node", "test_bridge_safety", "test_e2e", "test_follow_action", "test_netns", "test_perform_action",
    "test_record", "test_render", "test_requests", "test_retarget_node", "test_say", "test_sim", "test_viewer",
})


def pytest_collection_modifyitems(config, items):
    for item in items:
        module = item.path.stem
        item.add_marker(pytest.mark.xdist_group("robot" if module in ROBOT_MODULES else module))
