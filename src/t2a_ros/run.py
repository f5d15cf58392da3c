"""The shared ``main()`` for the suite's nodes: init, spin, clean exit on SIGINT/SIGTERM."""

from __future__ import annotations

import signal
import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException


def spin_node(factory: Callable[[], "rclpy.node.Node"], args=None) -> int:
    """Create the node with ``factory`` after ``rclpy.init`` and spin it until shut down.

    SIGTERM is treated like Ctrl-C, so a parent (the bring-up, a test) can stop a node
    and it exits with code 0, destroying its node and leaving nothing behind.
    """
    rclpy.init(args=args)

    def _term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    node = None
    code = 0
    try:
        node = factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SystemExit as exc:
        code = int(exc.code or 0)
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if callable(close):
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return code


def exit_with(code: int) -> None:
    sys.exit(code)
