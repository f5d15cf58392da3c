"""Across machines: the suite in one network namespace, ``say`` in another (issue 12, item 14).

Two network namespaces of this test only, ``t2a-<pid>-<hex>-a`` (the "robot" host, running
``python -m t2a_ros.bringup``) and ``...-b`` (the "operator" host, running
``python -m t2a_ros.say``), joined by a veth pair on a private /30 (10.231.X.0/30, X chosen at
random among those that no route or address of the host overlaps). The set-up that works
(root; iproute2)::

    ip netns add A ; ip netns add B
    ip link add t2a-veth-a netns A type veth peer name t2a-veth-b netns B   # never in the host's namespace
    ip -n A addr add 10.231.X.1/30 dev t2a-veth-a ; ip -n B addr add 10.231.X.2/30 dev t2a-veth-b
    ip -n A link set lo up ; ip -n A link set t2a-veth-a up   # and the same in B
    ip netns exec A python -m t2a_ros.bringup --open-discovery --domain-id N
    ip netns exec B python -m t2a_ros.say --open-discovery --domain-id N "a man is waving his hand"
    ip netns del A ; ip netns del B   # deleting a namespace deletes its veth end (and so the pair)

Multicast: no route is needed. Fast DDS (Jazzy, ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``)
joins the SPDP group 239.255.0.1 on every interface (``ip -n A maddr show`` lists it on the
veth) and sends its announcements out of each interface by address, so a namespace with only
``lo`` and the veth, and no default or ``224.0.0.0/4`` route, discovers its peer; nor is
``ROS_STATIC_PEERS`` needed (the test removes it from the environment, so what it shows is
multicast discovery). Both processes run with ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: the
namespaces share ``/dev/shm``, and Fast DDS's shared-memory transport could otherwise carry
the data past the veth; the veth's receive counters are checked to have grown.

Cases: with ``--open-discovery`` on both sides the sentence that ``say`` sends from B moves
the robot in A (exit 0, "done", joints moved); with the bring-up's default (``LOCALHOST``)
``say --open-discovery`` from B sees no suite node (exit 4 within its ``--wait``), while a
``say`` inside A, also on the default, reaches the same suite at once (the control: its
rejected sentence exits 1).

Skipped, saying why, unless the test runs as root and ``ip netns add`` works (CI runs as
root). Only the test's own namespaces are ever addressed (``ip -n NAME``, ``ip netns exec
NAME``); both are deleted in the fixture's teardown, after the processes in them are stopped.
"""

from __future__ import annotations

import ipaddress
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GAN = Path(os.environ.get("T2A_MODELS") or REPO / "models") / "t2a_gan"
VETH_A, VETH_B = "t2a-veth-a", "t2a-veth-b"  # they only ever exist inside the test's namespaces
SENTENCE = "a man is waving his hand"
SUITE_READY_S = 60.0
NO_SUITE_WAIT_S = 6.0  # say's --wait in the negative case: the suite is already up by then


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and p.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: exit {p.returncode}: {p.stderr.strip()}")
    return p


def _host_networks() -> list[ipaddress.IPv4Network]:
    """Every IPv4 network the host's namespace routes or has an address in."""
    nets = []
    for cmd in (("-4", "-o", "route", "show", "table", "all"), ("-4", "-o", "addr", "show")):
        for line in _ip(*cmd, check=False).stdout.splitlines():
            for word in line.split():
                if word[:1].isdigit() and any(c in word for c in "./"):
                    try:
                        nets.append(ipaddress.ip_network(word, strict=False))
                    except ValueError:
                        pass
    return [n for n in nets if n.version == 4 and n.prefixlen > 0]  # a default route overlaps nothing here


def _free_subnet() -> ipaddress.IPv4Network:
    taken = _host_networks()
    rng = random.Random()
    for x in rng.sample(range(256), 256):
        net = ipaddress.ip_network(f"10.231.{x}.{4 * rng.randrange(64)}/30")
        if not any(net.overlaps(t) for t in taken):
            return net
    raise RuntimeError("no free 10.231.x.y/30 on this host")


class NetnsPair:
    """Two namespaces of this test, a veth pair between them, addresses on a private /30."""

    def __init__(self):
        tag = f"t2a-{os.getpid()}-{random.randrange(16 ** 4):04x}"
        self.a, self.b = f"{tag}-a", f"{tag}-b"
        self.created: list[str] = []
        self.net = _free_subnet()
        self.addr_a, self.addr_b = (str(h) for h in self.net.hosts())

    def add_namespaces(self) -> str | None:
        """Create both namespaces; the reason when ``ip netns add`` does not work here."""
        for ns in (self.a, self.b):
            p = _ip("netns", "add", ns, check=False)
            if p.returncode != 0:
                return f"ip netns add {ns} failed: {p.stderr.strip() or p.returncode}"
            self.created.append(ns)
        return None

    def connect(self) -> None:
        _ip("link", "add", VETH_A, "netns", self.a, "type", "veth", "peer", "name", VETH_B, "netns", self.b)
        for ns, dev, addr in ((self.a, VETH_A, self.addr_a), (self.b, VETH_B, self.addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/{self.net.prefixlen}", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")

    def rx_bytes(self, ns: str, dev: str) -> int:
        info = json.loads(_ip("-n", ns, "-j", "-s", "link", "show", "dev", dev).stdout)
        return int(info[0]["stats64"]["rx"]["bytes"])

    def delete(self) -> None:
        for ns in reversed(self.created):  # only those this test made
            _ip("netns", "del", ns, check=False)
        self.created.clear()


def _env() -> dict:
    env = dict(os.environ)
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"  # over the veth, not through the shared /dev/shm
    env.pop("ROS_STATIC_PEERS", None)  # discovery by multicast alone
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Bringup:
    """``ip netns exec NS python -m t2a_ros.bringup ...``, its output in a log file."""

    def __init__(self, ns: str, args: list[str], log_path: Path):
        self.log_path = log_path
        self._log = open(log_path, "wb")
        # ip netns exec execs the command: the pid is the launcher's, and SIGINT reaches it
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "t2a_ros.bringup", *args],
                                     stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                     env=_env(), cwd=str(REPO), start_new_session=True)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_ready(self, timeout: float = SUITE_READY_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if "suite ready" in self.output():
                return
            assert self.proc.poll() is None, f"bringup exited {self.proc.returncode}:\n{self.output()}"
            time.sleep(0.1)
        raise AssertionError(f"the suite was not ready within {timeout:g} s:\n{self.output()}")

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # the launcher stops its nodes and waits for them
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)  # its nodes get SIGTERM (PR_SET_PDEATHSIG)
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


def _start_say(ns: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "t2a_ros.say", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=str(REPO))


def _finish_say(proc: subprocess.Popen, t0: float, timeout: float) -> tuple[subprocess.CompletedProcess, float]:
    """Wait for a ``say`` started at ``t0`` (monotonic); its result and how long it ran."""
    try:
        out, err = proc.communicate(timeout=max(timeout - (time.monotonic() - t0), 0.1))
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    took = time.monotonic() - t0
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), took


def _say(ns: str, *args: str, timeout: float) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    return _finish_say(_start_say(ns, *args), t0, timeout)


@pytest.fixture(scope="module")
def netns():
    if os.geteuid() != 0:
        pytest.skip(f"network namespaces need root (uid {os.geteuid()}); CI runs as root")
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) on this machine")
    if not (GAN / "model.safetensors").is_file():
        pytest.skip(f"the shipped model {GAN} is not there")
    pair = NetnsPair()
    try:
        reason = pair.add_namespaces()
        if reason:
            pytest.skip(reason)
        pair.connect()
        yield pair
    finally:
        pair.delete()


@pytest.fixture
def domain() -> int:
    """A domain of this test's own (the session's plus 150): the namespaces are isolated anyway."""
    return (int(os.environ["ROS_DOMAIN_ID"]) + 150) % 233


def test_open_discovery_sentence_from_other_host_moves_robot(netns, domain, tmp_path):
    suite = Bringup(netns.a, ["--open-discovery", "--domain-id", str(domain), "--seed", "1"],
                    tmp_path / "bringup_a.log")
    try:
        suite.wait_ready()
        assert "discovery SUBNET" in suite.output()
        rx0 = netns.rx_bytes(netns.b, VETH_B)
        p, took = _say(netns.b, SENTENCE, "--open-discovery", "--domain-id", str(domain),
                       "--wait", "20", "--timeout", "40", timeout=90)
        out = p.stdout + p.stderr
        assert p.returncode == 0, f"say exit {p.returncode} after {took:.1f} s:\n{out}\n--- suite:\n{suite.output()}"
        for stage in ("accepted", "generated", "retargeted", "executing", "moving", "done"):
            assert stage in p.stdout, f"no {stage} line:\n{out}"
        assert "joints moved" in p.stdout, out
        received = netns.rx_bytes(netns.b, VETH_B) - rx0
        assert received > 10_000, f"only {received} bytes came over the veth: the data went another way"
        assert suite.proc.poll() is None, suite.output()
    finally:
        code = suite.stop()
    assert code == 0, f"bringup exit {code}:\n{suite.output()}"


def test_default_localhost_discovery_hides_suite_from_other_host(netns, domain, tmp_path):
    suite = Bringup(netns.a, ["--domain-id", str(domain)], tmp_path / "bringup_a.log")
    try:
        suite.wait_ready()
        assert "discovery LOCALHOST" in suite.output()
        t0 = time.monotonic()
        far = _start_say(netns.b, SENTENCE, "--open-discovery", "--domain-id", str(domain),
                         "--wait", str(NO_SUITE_WAIT_S), "--timeout", "10")
        # the control, run while the other host's say waits its --wait out: on the suite's own host the same
        # suite is there (a rejected sentence: exit 1)
        near = _start_say(netns.a, "!!! ???", "--domain-id", str(domain), "--wait", "20", "--timeout", "10")
        c, _ = _finish_say(near, t0, 60)
        assert c.returncode == 1 and "rejected by t2a_language" in c.stdout, c.stdout + c.stderr
        p, took = _finish_say(far, t0, 60)
        out = p.stdout + p.stderr
        assert p.returncode == 4, f"say exit {p.returncode} (4: no suite):\n{out}"
        assert "nothing subscribes to /t2a/sentence" in p.stderr and "/baxter/joint_states" in p.stderr, out
        assert took < NO_SUITE_WAIT_S + 15, f"say took {took:.1f} s to give up"
        assert suite.proc.poll() is None, suite.output()
    finally:
        code = suite.stop()
    assert code == 0, f"bringup exit {code}:\n{suite.output()}"
