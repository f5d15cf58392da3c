"""Bring-up: the suite's three nodes, each in its own process, with one command.

    python -m t2a_ros.bringup [--gui] [--real-time | --no-real-time] [--domain-id N]
                              [--open-discovery] [--model gan|baseline|retrieval|nearest|FOLDER] [--seed N]
                              [--viewer [PORT]]

Starts ``python -m t2a_ros.bridge_node``, ``python -m t2a_ros.retarget_node`` and
``python -m t2a_ros.language_node`` as child processes. They are ordinary ROS 2 nodes that
find each other through DDS discovery, so any of them could as well run on another
machine; this launcher only starts and stops them (there is no ``launch``/``launch_ros``
on PyPI).

* ``--viewer`` also starts the browser view (``python -m t2a_ros.viewer --port PORT``, default
  8080, on 127.0.0.1) after the three nodes; it is not one of the suite's nodes.
* Discovery is localhost-only by default (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``);
  ``--open-discovery`` sets ``SUBNET`` so nodes and tools on other machines take part.
  ``--domain-id`` sets ``ROS_DOMAIN_ID`` (else the inherited one, or 0).
* Every line a node writes (stdout and stderr) is printed prefixed with its name,
  ``[t2a_language] ...``; the launcher's own lines start with ``[bringup]``.
* Ctrl-C or SIGTERM stops the suite: SIGINT to every node, SIGTERM to those still running
  after ``--stop-timeout`` s, SIGKILL to their process groups after 3 s more; the launcher
  waits for every child, so no process is left behind. Each child also gets SIGTERM from
  the kernel if the launcher itself is killed (``PR_SET_PDEATHSIG``).
* A node that exits on its own (a crash, a missing model) is reported with its exit code
  and the last lines it wrote, the others are stopped and the launcher exits non-zero
  (the node's exit code, or 1): a suite with a missing node would swallow sentences
  silently. Exit code 0 means it was stopped by a signal and every node exited cleanly
  (code 0, or by that signal when it came while the node was still importing); 1 when a
  node had to be killed; 3 when suite nodes already run on the domain (nothing started).

One suite per domain: the launcher first claims the domain on this machine with a lock
(:mod:`t2a_ros.claim`; each node claims its own name too), so of two bring-ups started together one
starts nothing and exits 3. Then it looks at the domain's ROS graph
for :data:`t2a_ros.interface.NAME_CHECK_S` s (:func:`running_suite_nodes`); when a node of the
suite's names (``t2a_language``, ``t2a_retarget``, ``baxter_bridge``) is already there, it
starts nothing and exits with code 3 and a message saying how to pick another domain
(``--domain-id N`` or ``ROS_DOMAIN_ID=N``): two suites on one domain would both execute
every trajectory.

The launcher says "suite ready" once the ROS graph shows every node with the publishers and
subscriptions :data:`t2a_ros.interface.NODE_INTERFACES` lists for it and the bridge's joint
states arrive (:class:`GraphWatch`, a node ``t2a_bringup_<pid>`` in its own rclpy context on the
children's domain); it reads no node's log text.

:class:`Suite` is the reusable part (the demo and the latency benchmark start the suite
with it); it starts no rclpy context of its own (only :meth:`Suite.wait_ready` does, through
:class:`GraphWatch`).
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Sequence

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from t2a_ros.claim import DomainTaken, claim
from t2a_ros.interface import (BRIDGE_NODE, LANGUAGE_NODE, NAME_CHECK_S, NODE_INTERFACES, RETARGET_NODE, SUITE_NODES,
                               TOPIC_TYPES, VIEWER_NODE)

#: The order nodes start in (the robot first, so a joint state exists when the rest are up).
NODES = SUITE_NODES
MODULES = {
    BRIDGE_NODE: "t2a_ros.bridge_node",
    RETARGET_NODE: "t2a_ros.retarget_node",
    LANGUAGE_NODE: "t2a_ros.language_node",
    VIEWER_NODE: "t2a_ros.viewer",  #: only with --viewer; not one of the suite's nodes
}
#: the readers of the ``serves`` topics: best effort hears reliable and best-effort writers; the last only
HEARD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
#: the environment variables that decide which ROS graph a process sees
GRAPH_ENV = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "ROS_LOCALHOST_ONLY")
PR_SET_PDEATHSIG = 1
EXIT_DOMAIN_TAKEN = 3  #: t2a_ros.claim's code: a node that finds its name taken exits with it too
#: the name the bring-up claims on its domain (t2a_ros.claim)
BRINGUP = "t2a_bringup"
KILL_GRACE_S = 3.0


@dataclass
class NodeSpec:
    name: str
    module: str
    args: list[str] = field(default_factory=list)  #: e.g. ["--ros-args", "-p", "gui:=true"]


def suite_specs(*, gui: bool = False, real_time: bool = True, model: str | None = None,
                seed: int | None = None, viewer_port: int | None = None) -> list[NodeSpec]:
    """The three nodes with their parameters, and the browser viewer after them when ``viewer_port`` is given."""
    params = {
        BRIDGE_NODE: {"gui": "true" if gui else "false", "real_time": "true" if real_time else "false"},
        RETARGET_NODE: {},
        LANGUAGE_NODE: ({"model": model} if model else {}) | ({"seed": str(seed)} if seed is not None else {}),
    }
    specs = []
    for name in NODES:
        args = []
        if params[name]:
            args = ["--ros-args"] + [a for k, v in params[name].items() for a in ("-p", f"{k}:={v}")]
        specs.append(NodeSpec(name, MODULES[name], args))
    if viewer_port is not None:
        specs.append(NodeSpec(VIEWER_NODE, MODULES[VIEWER_NODE], ["--port", str(viewer_port)]))
    return specs


def suite_env(*, domain_id: int | None = None, open_discovery: bool = False, base: dict | None = None) -> dict:
    """The children's environment: discovery range, domain id, unbuffered Python output."""
    env = dict(os.environ if base is None else base)
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range below replaces it
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET" if open_discovery else "LOCALHOST"
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 232:
            raise ValueError(f"ROS domain id must be 0 to 232, got {domain_id}")
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _pdeathsig_preexec(parent_pid: int) -> Callable[[], None] | None:
    """A preexec_fn that makes the kernel send SIGTERM to the child when the launcher dies."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None

    def preexec():  # runs in the forked child before exec: keep it tiny
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:  # the launcher died before prctl took effect
            os._exit(1)

    return preexec


def print_sink(stream=None) -> Callable[[str, str], None]:
    """A line sink that prints ``[name] line`` to ``stream`` (default stdout), thread-safe."""
    lock = threading.Lock()

    def sink(name: str, line: str) -> None:
        with lock:
            out = stream or sys.stdout
            out.write(f"[{name}] {line}\n")
            out.flush()

    return sink


class Child:
    """One node process and the thread that forwards its output."""

    def __init__(self, spec: NodeSpec, proc: subprocess.Popen):
        self.spec = spec
        self.proc = proc
        self.tail: collections.deque[str] = collections.deque(maxlen=20)
        self.expected_exit = False
        self.thread: threading.Thread | None = None

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None


class Suite:
    """Starts node processes, forwards their output, and stops all of them.

    ``with Suite(suite_specs(), suite_env()) as s: ...`` -- on leaving the block every
    child is stopped (SIGINT, then SIGTERM, then SIGKILL) and reaped.
    """

    def __init__(self, specs: Sequence[NodeSpec], env: dict | None = None,
                 sink: Callable[[str, str], None] | None = None, stop_timeout: float = 10.0):
        self.specs = list(specs)
        self.env = dict(os.environ if env is None else env)
        self.sink = sink or print_sink()
        self.stop_timeout = stop_timeout
        self.children: list[Child] = []
        self._lock = threading.Lock()

    # -- start
    def start(self) -> "Suite":
        preexec = _pdeathsig_preexec(os.getpid())
        try:
            for spec in self.specs:
                proc = subprocess.Popen(
                    [sys.executable, "-m", spec.module, *spec.args], stdin=subprocess.DEVNULL,
                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=self.env,
                    start_new_session=True, preexec_fn=preexec,
                )
                self.children.append(Child(spec, proc))
        except BaseException:
            self.stop()
            raise
        # output threads only after every fork: preexec_fn and threads do not mix well
        for child in self.children:
            child.thread = threading.Thread(target=self._pump, args=(child,), name=f"out-{child.name}", daemon=True)
            child.thread.start()
        return self

    def _pump(self, child: Child) -> None:
        for raw in iter(child.proc.stdout.readline, b""):
            line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
            child.tail.append(line)
            try:
                self.sink(child.name, line)
            except Exception:  # a broken sink must not block the child's pipe
                pass
        child.proc.stdout.close()

    def pids(self) -> dict[str, int]:
        return {c.name: c.pid for c in self.children}

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def wait_ready(self, timeout: float, graph: "GraphWatch | None" = None) -> bool:
        """True once the ROS graph shows every child node up (:meth:`GraphWatch.missing`);
        False on timeout or a dead node. Without ``graph``, one on the children's environment."""
        own = graph is None
        if own:
            graph = GraphWatch(self.env)
        try:
            names = [c.name for c in self.children]
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if not graph.missing(names):
                    return True
                if self.exited():
                    return False
                time.sleep(0.05)
            return not graph.missing(names)
        finally:
            if own:
                graph.close()

    def exited(self) -> list[Child]:
        """Children that have exited without being asked to."""
        return [c for c in self.children if not c.alive() and not c.expected_exit]

    # -- stop
    def stop(self, timeout: float | None = None) -> dict[str, int]:
        """Stop every child (SIGINT, SIGTERM after ``timeout``, SIGKILL 3 s later); exit codes by name."""
        timeout = self.stop_timeout if timeout is None else timeout
        with self._lock:
            for c in self.children:
                c.expected_exit = True
            self._signal_all(signal.SIGINT)
            if not self._wait_all(timeout):
                self._say("some nodes ignored SIGINT for %.0f s: SIGTERM" % timeout)
                self._signal_all(signal.SIGTERM)
                if not self._wait_all(KILL_GRACE_S):
                    self._say("SIGKILL to " + ", ".join(c.name for c in self.children if c.alive()))
                    for c in self.children:
                        if c.alive():
                            self._killpg(c, signal.SIGKILL)
                    self._wait_all(KILL_GRACE_S)
            for c in self.children:
                if c.thread is not None:
                    c.thread.join(2.0)
            return {c.name: c.proc.returncode for c in self.children}

    def _signal_all(self, sig) -> None:
        for c in self.children:
            if c.alive():
                try:
                    c.proc.send_signal(sig)
                except ProcessLookupError:
                    pass

    @staticmethod
    def _killpg(c: Child, sig) -> None:
        try:
            os.killpg(c.pid, sig)  # the child leads its own process group
        except (ProcessLookupError, PermissionError):
            pass

    def _wait_all(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        for c in self.children:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def _say(self, text: str) -> None:
        self.sink("bringup", text)

    def __enter__(self) -> "Suite":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def _message_class(type_name: str):
    """The message class of a ``pkg/msg/Name`` type name."""
    import importlib

    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class GraphWatch:
    """This process's view of the ROS graph that ``env`` (the children's environment) selects.

    Its own rclpy context (no signal handlers: the launcher keeps its own) and a node
    ``t2a_bringup_<pid>``, spun by :meth:`missing`. A node is up once the graph lists it
    with every publisher and subscription of its :data:`t2a_ros.interface.NODE_INTERFACES`
    entry (each node creates them only after its model, retargeter or simulation is loaded)
    and, where the entry names a topic it ``serves``, a message on it has been heard: the
    bridge's writers exist before its physics thread runs, and on a slow machine the graph
    showed them over a second before the first joint state.
    Start it after the children (it starts DDS threads; forking with threads is fragile).
    """

    def __init__(self, env: dict):
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        # rcl reads the domain id and discovery range from the environment when the context
        # is initialised: set the children's for that moment, then restore this process's
        saved = {k: os.environ.get(k) for k in GRAPH_ENV}
        try:
            for k in GRAPH_ENV:
                if env.get(k) is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = env[k]
            self.context = Context()
            rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        self.node = Node(f"t2a_bringup_{os.getpid()}", context=self.context, enable_rosout=False,
                         start_parameter_services=False)
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.heard: set[str] = set()  # the NODE_INTERFACES ``serves`` topics a message was heard on
        for topic in sorted({i.serves for i in NODE_INTERFACES.values() if i.serves}):
            self.node.create_subscription(_message_class(TOPIC_TYPES[topic]), topic,
                                          lambda _msg, topic=topic: self.heard.add(topic), HEARD_QOS)

    def missing(self, names: Iterable[str], namespace: str = "/") -> list[str]:
        """Those of ``names`` that the graph does not show up (yet), in the order given."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        for _ in range(3):  # take what has arrived on the ``serves`` topics (returns at once when nothing has)
            self.executor.spin_once(timeout_sec=0.0)
        present = set(self.node.get_node_names_and_namespaces())
        out = []
        for name in names:
            if (name, namespace) not in present:
                out.append(name)
                continue
            want = NODE_INTERFACES.get(name)
            if want is None:
                continue
            try:
                pubs = {t for t, _ in self.node.get_publisher_names_and_types_by_node(name, namespace)}
                subs = {t for t, _ in self.node.get_subscriber_names_and_types_by_node(name, namespace)}
            except _rclpy.NodeNameNonExistentError:  # it left the graph since the listing
                out.append(name)
                continue
            if not (set(want.publishes) <= pubs and set(want.subscribes) <= subs):
                out.append(name)
            elif want.serves and want.serves not in self.heard:
                out.append(name)
        return out

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def running_suite_nodes(env: dict, wait: float = NAME_CHECK_S, names: Sequence[str] = NODES,
                        stop: threading.Event | None = None) -> list[str]:
    """Those of ``names`` that the ROS graph of ``env`` already shows, looking up to ``wait`` s
    (discovery takes a moment; ``stop`` set ends the look early); the graph's context is closed again
    before this returns, so the children are forked without its DDS threads."""
    graph = GraphWatch(env)
    try:
        deadline = time.monotonic() + wait
        while True:
            present = {n for n, ns in graph.node.get_node_names_and_namespaces() if ns == "/"}
            found = [n for n in names if n in present]
            if found or time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                return found
            time.sleep(0.05)
    finally:
        graph.close()


def domain_taken_message(found: Sequence[str], env: dict) -> str:
    domain = env.get("ROS_DOMAIN_ID", "0")
    other = (int(domain) + 1) % 233 if domain.isdigit() else 1
    return (f"{', '.join(found)} already running on ROS_DOMAIN_ID={domain}: another suite is up on this domain, "
            f"and two suites would both execute every trajectory. Starting nothing. Stop the other suite, or "
            f"pick another domain: python -m t2a_ros.bringup --domain-id {other} (or export ROS_DOMAIN_ID={other}), "
            f"and run say with the same ROS_DOMAIN_ID (a suite killed in the last ~20 s may still be listed "
            f"until DDS notices: then try again shortly)")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m t2a_ros.bringup", description=__doc__.split("\n\n")[0])
    ap.add_argument("--gui", action="store_true", help="open pybullet's window (needs a display)")
    ap.add_argument("--real-time", dest="real_time", action=argparse.BooleanOptionalAction, default=True,
                    help="pace the simulation to the wall clock (default); --no-real-time: as fast as it goes")
    ap.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for the nodes (default: inherited)")
    ap.add_argument("--open-discovery", action="store_true",
                    help="discover peers on the subnet (default: this machine only)")
    ap.add_argument("--model", default=None, help="language model: default (the retrieval-augmented GAN where $T2A_DATA holds the dataset, else the paper's GAN), retrieval (needs $T2A_DATA), gan, baseline, "
                    "nearest (the caption lookup; needs $T2A_DATA) or a model folder")
    ap.add_argument("--seed", type=int, default=None, help="language node seed (default -1: fresh noise)")
    ap.add_argument("--viewer", nargs="?", type=int, const=8080, default=None, metavar="PORT",
                    help="also start the browser view (t2a_ros.viewer) on 127.0.0.1:PORT (default 8080)")
    ap.add_argument("--stop-timeout", type=float, default=10.0,
                    help="seconds a node gets to exit on SIGINT before SIGTERM/SIGKILL (default 10)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        env = suite_env(domain_id=args.domain_id, open_discovery=args.open_discovery)
    except ValueError as exc:
        print(f"[bringup] {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    received: list[int] = []

    def on_signal(signum, frame):  # from here on a Ctrl-C stops the bring-up cleanly, whatever phase it is in
        received.append(signum)
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:  # one bring-up per domain on this machine, decided by a lock (two started together: one goes on)
        claim(BRINGUP, int(env.get("ROS_DOMAIN_ID") or 0))
    except DomainTaken as exc:
        print(f"[bringup] {exc}", file=sys.stderr, flush=True)
        return EXIT_DOMAIN_TAKEN
    found = running_suite_nodes(env, stop=stop)  # nodes started by hand, or on other machines
    if found:
        print(f"[bringup] {domain_taken_message(found, env)}", file=sys.stderr, flush=True)
        return EXIT_DOMAIN_TAKEN
    if stop.is_set():
        print(f"[bringup] {signal.Signals(received[0]).name}: stopped before anything started", flush=True)
        return 0
    suite = Suite(suite_specs(gui=args.gui, real_time=args.real_time, model=args.model, seed=args.seed,
                              viewer_port=args.viewer),
                  env, stop_timeout=args.stop_timeout)
    say = suite._say
    say(f"ROS_DOMAIN_ID={env.get('ROS_DOMAIN_ID', '0 (default)')}, discovery "
        f"{env['ROS_AUTOMATIC_DISCOVERY_RANGE']}, simulation {'real time' if args.real_time else 'unpaced'}"
        f"{', GUI' if args.gui else ''}")
    suite.start()
    say("started " + ", ".join(f"{c.name} (pid {c.pid})" for c in suite.children))
    names = [c.name for c in suite.children]
    announced = False
    failed: list[Child] = []
    graph = None
    try:
        graph = GraphWatch(env)
        while not stop.is_set():
            failed = suite.exited()
            if failed:
                break
            if not announced and not graph.missing(names):
                announced = True
                say('suite ready: python -m t2a_ros.say "a man is waving his hand"')
            stop.wait(0.1)
    except BaseException:
        suite.stop()
        raise
    finally:
        if graph is not None:
            graph.close()
    if failed:
        for c in failed:
            say(f"{c.name} exited unexpectedly with code {c.proc.returncode}; stopping the suite")
    else:
        say(f"{signal.Signals(received[0]).name if received else 'stop'}: stopping the suite")
    codes = suite.stop()
    say("stopped: " + ", ".join(f"{n} exit {code}" for n, code in codes.items()))
    if failed:
        return next((c.proc.returncode for c in failed if c.proc.returncode and c.proc.returncode > 0), 1)
    return 0 if all(stopped_cleanly(code) for code in codes.values()) else 1


def stopped_cleanly(code: int | None) -> bool:
    """Exit code 0, or death by the SIGINT/SIGTERM we sent (a node still importing has no handler yet)."""
    return code in (0, -signal.SIGINT, -signal.SIGTERM, 128 + signal.SIGINT, 128 + signal.SIGTERM)


if __name__ == "__main__":
    sys.exit(main())
