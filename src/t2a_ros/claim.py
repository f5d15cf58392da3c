"""One node of each of the suite's names per ROS domain on this machine, decided by a lock that cannot race.

A node (and the bring-up) takes an exclusive ``flock`` on a file named after the network namespace, the ROS
domain and its own name before it builds anything (:func:`claim`); the kernel lets one process hold it, and
frees it when that process ends however it ends (SIGKILL included), so no stale lock stays behind. A second
one fails at once with :class:`DomainTaken`, naming the process that holds it, and exits with code
:data:`EXIT_DOMAIN_TAKEN`. Two bring-ups started at the same moment: one gets the lock, the other starts
nothing.

With localhost-only discovery (the default) a domain is this machine's network namespace, so the lock
covers it. With ``--open-discovery`` nodes on other machines share the domain; the bring-up's look at the
ROS graph (:func:`t2a_ros.bringup.running_suite_nodes`) still finds those.
"""

from __future__ import annotations

import errno
import fcntl
import os
import tempfile
from pathlib import Path

EXIT_DOMAIN_TAKEN = 3
#: the folder of the lock files (``T2A_LOCK_DIR``, else the system's temporary folder)
LOCK_DIR_ENV = "T2A_LOCK_DIR"
_held: list[int] = []  # the descriptors of this process's locks: open for its lifetime


class DomainTaken(RuntimeError):
    """Another process holds the name on this domain; the message says which and what to do."""


def _network_namespace() -> str:
    try:
        return "".join(ch for ch in os.readlink("/proc/self/ns/net") if ch.isdigit()) or "host"
    except OSError:
        return "host"


def lock_path(name: str, domain_id: int) -> Path:
    folder = Path(os.environ.get(LOCK_DIR_ENV) or tempfile.gettempdir())
    return folder / f"t2a_baxter.net{_network_namespace()}.domain{int(domain_id)}.{name}.lock"


def claim(name: str, domain_id: int) -> Path:
    """Hold ``name`` on ``domain_id`` for the rest of this process; DomainTaken when another process holds it."""
    path = lock_path(name, domain_id)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise DomainTaken(f"cannot open the lock file {path} of {name} on ROS_DOMAIN_ID={domain_id}: {exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise DomainTaken(f"cannot lock {path}: {exc}") from None
        other = (int(domain_id) + 1) % 233
        raise DomainTaken(
            f"{name} already runs on ROS_DOMAIN_ID={domain_id} on this machine (pid {holder}): two of them would "
            f"both act on every message. Starting nothing. Stop it, or pick another domain: --domain-id {other} "
            f"for the bring-up, or export ROS_DOMAIN_ID={other}") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _held.append(fd)
    return path
