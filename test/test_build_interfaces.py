"""t2a-build-interfaces (t2a_ros.build_interfaces): the generated control_msgs has upstream's type hash, a second
run builds nothing, a machine without cmake gets a message and exit 0, and a node without the generated types
runs on its topics, saying so once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO

#: control_msgs/action/FollowJointTrajectory of the real control_msgs 5.8.0 (interfaces/control_msgs/README.md)
UPSTREAM_HASH = "RIHS01_738ebcb7a2d7cfa42f9f1001cc99ce3a4383d1cfe508015d9be8485e4b1c66f6"


def _build(*args, env=None, timeout=60):
    return subprocess.run([sys.executable, "-m", "t2a_ros.build_interfaces", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env=env)


def test_the_built_follow_joint_trajectory_hashes_as_upstream_control_msgs():
    desc = Path(sys.prefix) / "share" / "control_msgs" / "action" / "FollowJointTrajectory.json"
    if not desc.is_file():
        pytest.skip(f"control_msgs is not built in {sys.prefix}: run t2a-build-interfaces")
    hashes = {h["type_name"]: h["hash_string"] for h in json.loads(desc.read_text())["type_hashes"]}
    assert hashes["control_msgs/action/FollowJointTrajectory"] == UPSTREAM_HASH


def test_a_second_run_builds_nothing():
    if not (Path(sys.prefix) / "share" / "control_msgs").is_dir():
        pytest.skip(f"control_msgs is not built in {sys.prefix}: run t2a-build-interfaces")
    t0 = time.monotonic()
    out = _build("--check")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "control_msgs: up to date" in out.stdout and "t2a_interfaces: up to date" in out.stdout, out.stdout
    assert time.monotonic() - t0 < 10


def test_a_prefix_without_the_packages_needs_a_build_and_without_cmake_it_says_so_and_exits_0(tmp_path):
    out = _build("--check", "--prefix", str(tmp_path))
    assert out.returncode == 1 and "not built from these sources" in out.stdout, out.stdout + out.stderr
    env = {**os.environ, "PATH": str(tmp_path / "no-tools")}  # no cmake, no compiler
    out = _build("--prefix", str(tmp_path), env=env)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "no cmake" in out.stdout and "topics alone" in out.stdout, out.stdout
    assert not (tmp_path / "share" / "control_msgs").exists()


def test_the_readme_test_command_is_the_one_ci_runs_and_it_builds_the_interfaces():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    cmds = [line for line in readme.splitlines() if line.startswith("python3.11 -m venv .venv")]
    assert len(cmds) == 2 and all("t2a-build-interfaces" in c for c in cmds), cmds
    test_cmd = next(c for c in cmds if "pytest" in c)
    assert test_cmd in ci.splitlines(), "the README's test command is not in .ci/run verbatim"


@pytest.mark.ros
def test_a_bridge_without_control_msgs_runs_on_topics_and_says_so_once(tmp_path, ros_domain):
    # the real node, with control_msgs made unimportable in its interpreter (as on a machine where it was never built)
    code = ("import sys; sys.modules['control_msgs'] = None; sys.argv[0] = 'baxter_bridge'; "
            "from t2a_ros.bridge_node import main; sys.exit(main())")
    log = tmp_path / "bridge.log"
    with open(log, "wb") as f:
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=f, stderr=subprocess.STDOUT, cwd=REPO,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and "simulating Baxter" not in log.read_text() and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(0.5)
        text = log.read_text()
        assert proc.poll() is None, text
        assert text.count("topics only") == 1 and "t2a-build-interfaces" in text, text
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0, log.read_text()
