"""Build the suite's ROS 2 interface packages into the active virtual environment.

    t2a-build-interfaces [--prefix DIR] [--force] [--check] [--jobs N]
    python -m t2a_ros.build_interfaces (the same)

rclpy has no run-time typed actions: an action needs its generated type support. The registry's
ROS 2 wheels have every rosidl generator but no ``control_msgs``, so the two packages under
``interfaces/`` in the repository (installed as ``share/t2a_baxter/interfaces``) are generated here,
with cmake and a C/C++ compiler, into ``--prefix`` (default: this interpreter's venv):

* ``control_msgs``: the part of upstream control_msgs 5.8.0 that
  ``control_msgs/action/FollowJointTrajectory`` needs (unchanged files, the same type hash);
* ``t2a_interfaces``: ``t2a_interfaces/action/Perform``.

Idempotent: a package whose sources, interpreter and prefix are those of its last build (a stamp
in ``share/<package>/``) is skipped. Without cmake, a compiler or a build tool it says so and exits 0:
the suite then runs on its topics alone (and says so once at start-up). A failed build exits 1
with the end of its log. Each build runs in a fresh temporary folder; the two run side by side.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
from pathlib import Path

#: the interface packages, in build order
PACKAGES = ("control_msgs", "t2a_interfaces")
STAMP = "t2a_build.sha256"  #: in share/<package>/ of the prefix
EXIT_OK, EXIT_FAILED = 0, 1


def sources_dir() -> Path:
    """The folder holding the interface packages: the repository's ``interfaces/`` (an editable
    install, a checkout) or the installed copy under ``<prefix>/share/t2a_baxter/interfaces``."""
    here = Path(__file__).resolve().parents[2] / "interfaces"
    if (here / PACKAGES[0] / "package.xml").is_file():
        return here
    for base in (sys.prefix, sysconfig.get_paths()["data"]):
        p = Path(base) / "share" / "t2a_baxter" / "interfaces"
        if (p / PACKAGES[0] / "package.xml").is_file():
            return p
    raise FileNotFoundError("no interface sources: neither the repository's interfaces/ nor "
                            "share/t2a_baxter/interfaces of this environment has them")


def missing_tools() -> list[str]:
    """What the build needs from the machine and does not find (cmake, a C and a C++ compiler, make or ninja)."""
    missing = []
    if shutil.which("cmake") is None:
        missing.append("cmake")
    if not any(shutil.which(c) for c in ("c++", "g++", "clang++")):
        missing.append("a C++ compiler (g++ or clang++)")
    if not any(shutil.which(c) for c in ("cc", "gcc", "clang")):
        missing.append("a C compiler (gcc or clang)")
    if not any(shutil.which(c) for c in ("ninja", "make")):
        missing.append("make or ninja")
    return missing


def source_hash(pkg_dir: Path, prefix: Path) -> str:
    """What a build depends on: every file of the package, the interpreter (its version and environment:
    ``python`` and ``python3.11`` of one venv are one interpreter) and the prefix."""
    h = hashlib.sha256()
    h.update(f"{sys.version}|{sys.prefix}|{prefix}".encode())
    for f in sorted(p for p in pkg_dir.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(pkg_dir)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def is_built(pkg: str, prefix: Path, digest: str) -> bool:
    stamp = prefix / "share" / pkg / STAMP
    return stamp.is_file() and stamp.read_text().strip() == digest


def _env(prefix: Path) -> dict[str, str]:
    env = dict(os.environ)
    # the generators find the type supports (and the packages their dependencies) through the ament index
    # (the prefix, then this environment, where the ROS wheels are, then what the caller had)
    first = list(dict.fromkeys([str(prefix), sys.prefix]))
    for key in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[key] = os.pathsep.join(first + [p for p in env.get(key, "").split(os.pathsep) if p and p not in first])
    env["PYTHONNOUSERSITE"] = "1"
    return env


def build(pkg: str, src: Path, prefix: Path, jobs: int, log: Path) -> None:
    """Configure, build and install one package; RuntimeError with the end of the log when a step fails."""
    env = _env(prefix)
    gen = ["-G", "Ninja"] if shutil.which("ninja") else []
    with tempfile.TemporaryDirectory(prefix=f"t2a_build_{pkg}_") as tmp, open(log, "w") as out:
        steps = [
            ["cmake", str(src), *gen, f"-DCMAKE_PREFIX_PATH={env['CMAKE_PREFIX_PATH'].replace(os.pathsep, ';')}",
             f"-DCMAKE_INSTALL_PREFIX={prefix}",
             f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"],
            ["cmake", "--build", ".", "--parallel", str(jobs)],
            ["cmake", "--install", "."],
        ]
        for cmd in steps:
            out.write(f"$ {' '.join(cmd)}\n")
            out.flush()
            rc = subprocess.call(cmd, cwd=tmp, env=env, stdout=out, stderr=subprocess.STDOUT)
            if rc != 0:
                out.flush()
                tail = "\n".join(log.read_text(errors="replace").splitlines()[-25:])
                raise RuntimeError(f"{pkg}: `{' '.join(cmd[:2])}` failed (exit {rc}); the end of {log}:\n{tail}")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="t2a-build-interfaces", description=__doc__.split("\n\n")[0])
    ap.add_argument("--prefix", type=Path, default=None,
                    help="install prefix (default: the active virtual environment, sys.prefix)")
    ap.add_argument("--force", action="store_true", help="rebuild even when nothing changed")
    ap.add_argument("--check", action="store_true",
                    help="build nothing: exit 0 when every package is up to date, 1 when one needs a build")
    ap.add_argument("--jobs", type=int, default=max(1, (os.cpu_count() or 2) // 2),
                    help="compile jobs per package (default: half the CPUs; the two packages build side by side)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    say = lambda text: print(f"t2a-build-interfaces: {text}", flush=True)  # noqa: E731
    prefix = (args.prefix or Path(sys.prefix)).resolve()
    if args.prefix is None and sys.prefix == sys.base_prefix:
        say(f"not in a virtual environment: give --prefix (this would install into {prefix})")
        return EXIT_FAILED
    src = sources_dir()
    todo = []
    for pkg in PACKAGES:
        digest = source_hash(src / pkg, prefix)
        if not args.force and is_built(pkg, prefix, digest):
            say(f"{pkg}: up to date in {prefix}")
        else:
            todo.append((pkg, digest))
    if not todo:
        return EXIT_OK
    if args.check:
        say(f"{', '.join(p for p, _ in todo)}: not built from these sources in {prefix}")
        return EXIT_FAILED
    missing = missing_tools()
    if missing:
        say(f"cannot build {', '.join(p for p, _ in todo)}: no {', '.join(missing)} on this machine. The suite "
            "runs on its topics alone (no FollowJointTrajectory or Perform action); install them and run "
            "t2a-build-interfaces again for the actions")
        return EXIT_OK
    logs = prefix / "var" / "log" / "t2a_build_interfaces"
    logs.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    errors: dict[str, str] = {}

    def one(pkg: str, digest: str) -> None:
        t = time.monotonic()
        try:
            build(pkg, src / pkg, prefix, args.jobs, logs / f"{pkg}.log")
        except (RuntimeError, OSError) as exc:
            errors[pkg] = str(exc)
            return
        (prefix / "share" / pkg / STAMP).write_text(digest + "\n")
        say(f"{pkg}: built and installed in {time.monotonic() - t:.0f} s")

    say(f"building {', '.join(p for p, _ in todo)} into {prefix} (logs in {logs})")
    threads = [threading.Thread(target=one, args=item) for item in todo]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for pkg, err in errors.items():
        print(f"t2a-build-interfaces: {err}", file=sys.stderr)
    if errors:
        return EXIT_FAILED
    say(f"done in {time.monotonic() - t0:.0f} s")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
