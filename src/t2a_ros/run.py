"""The shared ``main()`` for the suite's nodes: init, spin, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import signal
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException


def spin_node(factory: Callable[[], "rclpy.node.Node"], args=None) -> int:
    """Create the node with ``factory`` after ``rclpy.init`` and spin it until shut down.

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
    def _term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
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
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code
