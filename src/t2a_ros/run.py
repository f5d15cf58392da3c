"""What the suite's nodes share: their ``main()`` (init, spin, clean exit on SIGINT/SIGTERM), the
thread that does a node's work on the newest message (:class:`LatestWork`) and a look-up in the
ROS graph (:func:`subscribes`)."""

from __future__ import annotations

import ctypes
import signal
import threading
from typing import Callable

import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException


def release_freed_memory() -> None:
    """Give the heap memory freed by the process back to the system (glibc's ``malloc_trim``; nothing elsewhere):
    glibc keeps the freed buffers of a large message (raising its mmap threshold to their size), so a node
    that refused a 4.8 MB message stayed 19 MB larger."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def name_undeclared_parameters(node) -> None:
    """Make a set of an undeclared parameter fail with a reason that names it and the node's parameters
    (rclpy's own check says "Invalid access to undeclared parameter(s): []": it reads its list of names
    after having used it up)."""
    from rclpy.exceptions import ParameterNotDeclaredException

    def check(params):
        unknown = [p.name for p in params if not node.has_parameter(p.name)]
        if unknown:
            known = ", ".join(sorted(node.get_parameters_by_prefix("")))
            raise ParameterNotDeclaredException(f"{', '.join(unknown)} (not a parameter of {node.get_name()}; "
                                                f"its parameters: {known})")
        return params

    node.add_pre_set_parameters_callback(check)


class ReadOnDemand(CallbackGroup):
    """A callback group no executor waits on or runs: its subscriptions keep their newest messages in the
    reader's history (its QoS depth) until :func:`take_all` reads them. The retarget node reads the 100 Hz
    joint states so, once a request: taken by the executor, each message woke the executor thread, which then
    took the GIL from the retargeting thread (about 10% of its time, bench/bench_latency.py)."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def take_all(subscription) -> list:
    """The messages waiting in ``subscription``'s reader (of a :class:`ReadOnDemand` group), oldest first."""
    out = []
    with subscription.handle:
        while (taken := subscription.handle.take_message(subscription.msg_type, subscription.raw)) is not None:
            out.append(taken[0])
    return out


def subscribes(node, name: str, topic: str) -> bool:
    """Whether a node named ``name`` subscribes to ``topic``, in the ROS graph ``node`` sees."""
    return any(i.node_name == name for i in node.get_subscriptions_info_by_topic(topic))


def spin_node(factory: Callable[[], "rclpy.node.Node"], args=None, name: str | None = None) -> int:
    """Create the node with ``factory`` after ``rclpy.init`` and spin it (one thread) until shut down.

    ``name``: the node's name, claimed on the domain first (:func:`t2a_ros.claim.claim`): when a node of that
    name already runs on the domain on this machine, nothing is built and the exit code is 3, with the reason.

    A node's long work (a generation, a retargeting, a trajectory check) runs on a
    :class:`LatestWork` thread of its own, so the executor only reads messages; NumPy's BLAS runs on
    one thread in the whole process (:func:`t2a_model.blas.program_one_blas_thread`).

    SIGTERM is treated like Ctrl-C, so a parent (the bring-up, a test) can stop a node
    and it exits with code 0, destroying its node and leaving nothing behind -- also
    when the signal comes while the node is still being built.
    """
    # Order matters. rclpy.init installs rclpy's own SIGINT/SIGTERM handlers, which shut
    # the context down, wake the executor's wait set and then call the handler that was
    # there before. Installed after rclpy.init, a Python SIGTERM handler would replace
    # rclpy's and never run while the main thread waits in rcl_wait (an idle node with no
    # timer and no message would not exit); left to rclpy alone, SIGTERM kills the process
    # without cleanup (exit -15). Installed before, it runs after rclpy's has woken spin().
    # While the node is being built (imports, a model loading) a stop is only noted and acted on
    # once it is built: a KeyboardInterrupt raised inside a native call that checks for signals
    # (torch, pybind11) aborted the process (exit -6, "terminate called after throwing
    # pybind11::error_already_set") instead of stopping it.
    building, stop = [True], [False]

    def _term(signum, frame):
        if building[0]:
            stop[0] = True
            return
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    signal.signal(signal.SIGINT, _term)
    # one BLAS thread for the node's small matrices, set here in the main thread (OpenBLAS ignores a
    # worker thread's setting once the main thread has made one, see t2a_model.blas); restored on return
    from t2a_model.blas import program_one_blas_thread

    with program_one_blas_thread():
        return _spin(factory, args, name, building, stop)


def _spin(factory, args, name, building, stop) -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        if name is not None:
            from t2a_ros.claim import EXIT_DOMAIN_TAKEN, DomainTaken, claim

            try:
                claim(name, rclpy.get_default_context().get_domain_id())
            except DomainTaken as exc:
                rclpy.logging.get_logger(name).fatal(f"cannot start: {exc}")
                return EXIT_DOMAIN_TAKEN
        node = factory()
        name_undeclared_parameters(node)
        building[0] = False
        if stop[0]:
            raise KeyboardInterrupt
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        code = int(exc.code or 0)
    except Exception:
        if rclpy.ok():
            raise
        # a signal shut the context down while the node was being built (its next
        # create_publisher raised RCLError "context is invalid"): a clean stop, not a crash
    finally:
        building[0] = False
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code


class LatestWork:
    """The newest item handed in, handled on a thread of its own, outside the executor.

    A long handler (a generation, a retargeting) then runs while the node's executor goes on
    reading messages, with no polling timer (a 5 ms timer beside 100 Hz joint states kept
    rclpy's executor busy on a whole core, and the requests waited for it). :meth:`put`
    replaces an item that is still waiting and returns it (the caller reports it superseded),
    else None. An exception in the handler is logged on ``logger`` ("<name> failed: ...") and
    the thread goes on.
    """

    def __init__(self, handler: Callable[[object], None], logger, name: str = "work"):
        self._handler, self._logger, self._name = handler, logger, name
        self._cond = threading.Condition()
        self._item, self._waiting, self._stop = None, False, False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def put(self, item):
        with self._cond:
            old = self._item if self._waiting else None
            self._item, self._waiting = item, True
            self._cond.notify()
        return old

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._waiting or self._stop)
                if self._stop:
                    return
                item, self._item, self._waiting = self._item, None, False
            try:
                self._handler(item)
            except Exception as exc:  # a bad message never takes the node down
                self._logger.error(f"{self._name} failed: {type(exc).__name__}: {exc}")

    def close(self, timeout: float = 10.0) -> None:
        """Stop after the item being handled (a waiting one is dropped)."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

