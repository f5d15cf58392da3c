"""pybullet, a way to keep what its C library prints out of a program's standard output, and the check that
its window can open (:func:`display_problem`).

pybullet writes ``b3Warning`` lines straight to file descriptor 1 while it loads a URDF, bypassing Python's
``sys.stdout`` and its buffering, so they land in the middle of a program's output. Inside
:func:`captured_stdout` they are collected instead (:class:`baxter_sim.sim.BaxterSim` keeps them in
``native_output``, for the caller to log: the bridge logs them at DEBUG level). pybullet's build-time line
goes to standard error when the process exits, after everything else; it is left alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import socket
import sys
import tempfile

import pybullet

_libc = ctypes.CDLL(None)


@contextlib.contextmanager
def captured_stdout(lines: list[str]):
    """Everything written to file descriptor 1 inside the block, appended to ``lines`` (one string
    a non-blank line) instead of reaching the terminal."""
    sys.stdout.flush()
    _libc.fflush(None)
    saved = os.dup(1)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        try:
            yield lines
        finally:
            _libc.fflush(None)
            os.dup2(saved, 1)
            os.close(saved)
            sink.seek(0)
            lines.extend(s.strip() for s in sink.read().decode(errors="replace").splitlines() if s.strip())

def display_problem(env=None) -> str | None:
    """Why pybullet's window (X11) cannot open here, or None. Asked before connecting: pybullet's GUI ends the
    whole process (exit 1, "cannot connect to X server") when there is no display."""
    display = (os.environ if env is None else env).get("DISPLAY", "")
    if not display:
        return "no display: DISPLAY is not set (pybullet's window needs an X server; run without gui)"
    m = re.fullmatch(r"(?P<host>[^:]*):(?P<num>\d+)(\.\d+)?", display)
    if not m:
        return f"DISPLAY={display!r} is not a display name like ':0' or 'host:0'"
    host, num = m["host"], int(m["num"])
    try:
        if host in ("", "unix"):
            with socket.socket(socket.AF_UNIX) as s:
                s.settimeout(2.0)
                s.connect(f"/tmp/.X11-unix/X{num}")
        else:
            socket.create_connection((host, 6000 + num), timeout=2.0).close()
    except OSError as exc:
        return f"cannot connect to the X server of DISPLAY={display!r} ({exc.strerror or exc})"
    return None


__all__ = ["captured_stdout", "display_problem", "pybullet"]
