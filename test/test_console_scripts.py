"""The console scripts (setup.cfg ``[options.entry_points]``), run from the venv's ``bin`` as a
user runs them: each is the module's ``main`` (the ``python -m`` form runs the same function),
the helpers print their usage, and a node started with a bad parameter exits 2 saying why.
Under colcon (an ament_python install) the scripts are where ``ros2 run t2a_baxter <node>``
looks for them, and the installed nodes find the shipped models."""

from __future__ import annotations

import importlib
import os
import shutil
import signal
import subprocess
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path

import pytest

SCRIPTS = {
    "t2a-bringup": "t2a_ros.bringup", "t2a-say": "t2a_ros.say", "t2a-demo": "t2a_ros.demo", "t2a-record": "t2a_ros.record",
    "t2a-build-interfaces": "t2a_ros.build_interfaces",
    "t2a_language": "t2a_ros.language_node", "t2a_retarget": "t2a_ros.retarget_node",
    "baxter_bridge": "t2a_ros.bridge_node", "t2a_viewer": "t2a_ros.viewer",
}
#: the nodes, by their node names (t2a_ros.interface), as ``ros2 run`` runs them
NODES = ("t2a_language", "t2a_retarget", "baxter_bridge", "t2a_viewer")
REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the venv's bin, where pip puts the scripts


def _run(script: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / script), *args], capture_output=True, text=True, timeout=timeout)


def test_each_script_is_installed_and_is_the_modules_main():
    eps = {ep.name: ep for ep in entry_points(group="console_scripts")}
    for script, module in SCRIPTS.items():
        assert (BIN / script).is_file(), f"{script} is not in {BIN}: reinstall with pip install -e ."
        assert eps[script].value == f"{module}:main", eps[script]
        assert eps[script].load() is importlib.import_module(module).main


@pytest.mark.parametrize("script, option", [("t2a-say", "--timeout"), ("t2a-bringup", "--model"), ("t2a-demo", "--model"),
                                            ("t2a-build-interfaces", "--check")])
def test_helpers_print_their_usage(script, option):
    r = _run(script, "--help")
    assert r.returncode == 0 and r.stdout.startswith("usage:") and option in r.stdout, r


@pytest.mark.parametrize("script, param, words", [
    ("t2a_language", "num_samples:=0", "num_samples out of range"),
    ("t2a_retarget", "velocity_safety:=10.0", "velocity_safety out of range"),
    ("baxter_bridge", "rate:=-1.0", "rate"),
])
def test_nodes_refuse_a_bad_parameter_with_exit_2(script, param, words):
    r = _run(script, "--ros-args", "-p", param)
    out = r.stdout + r.stderr
    assert r.returncode == 2 and words in out and "Traceback" not in out, out


def test_nodes_are_named_as_the_suite_names_them():
    from t2a_ros.interface import BRIDGE_NODE, LANGUAGE_NODE, RETARGET_NODE

    assert {LANGUAGE_NODE, RETARGET_NODE, BRIDGE_NODE, "t2a_viewer"} == set(NODES)


def test_ros2_run_finds_the_nodes_of_a_colcon_install(tmp_path):
    """The install colcon's ament_python build makes (``setup.py ... install --prefix P
    --single-version-externally-managed``, from a copy of the sources): the ament index marks the
    package, the nodes are in ``P/lib/t2a_baxter`` (where ``ros2 run`` looks: its lookup is
    ament_index_python's package prefix + lib/<package>), the baxter_bridge found so refuses a bad
    parameter with exit 2, and t2a_language, run from outside the repository, loads the shipped GAN
    from ``P/share/t2a_baxter/models``."""
    src, prefix = tmp_path / "src", tmp_path / "install"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(".git", ".venv", "runs", "docs", "test", "bench",
                                                             "*.egg-info", "build", "__pycache__"))
    build = subprocess.run([sys.executable, "setup.py", "egg_info", "--egg-base", str(tmp_path), "build",
                            "--build-base", str(tmp_path / "build"), "install", "--prefix", str(prefix),
                            "--record", str(tmp_path / "install.log"), "--single-version-externally-managed"],
                           cwd=src, capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr[-3000:]
    site = next(prefix.glob("lib/python3*/site-packages"))
    env = {**os.environ, "AMENT_PREFIX_PATH": str(prefix), "PYTHONPATH": str(site)}
    env.pop("T2A_MODELS", None)
    env.pop("T2A_DATA", None)  # without the dataset the default model is the paper's GAN, with a warning
    where = subprocess.run([sys.executable, "-c", "from ament_index_python.packages import get_package_prefix as g; "
                            "print(g('t2a_baxter'))"], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert where.returncode == 0 and Path(where.stdout.strip()) == prefix, where
    for node in NODES:
        assert os.access(prefix / "lib" / "t2a_baxter" / node, os.X_OK), node
    r = subprocess.run([str(prefix / "lib" / "t2a_baxter" / "baxter_bridge"), "--ros-args", "-p", "rate:=-1.0"],
                       env=env, capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert r.returncode == 2 and "cannot start" in r.stdout + r.stderr, r
    proc = subprocess.Popen([str(prefix / "lib" / "t2a_baxter" / "t2a_language")], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, deadline = "", time.monotonic() + 60
        while "loaded gan model" not in out and proc.poll() is None and time.monotonic() < deadline:
            out += proc.stdout.readline()
        assert "loaded gan model from " + str(prefix / "share" / "t2a_baxter" / "models" / "t2a_gan") in out, out
        out += proc.stdout.readline()
        assert "not the default retrieval-augmented GAN" in out and "T2A_DATA" in out, out
        import t2a_model

        assert str(site) in subprocess.run([sys.executable, "-c", "import t2a_model; print(t2a_model.__file__)"],
                                           env=env, capture_output=True, text=True, cwd=tmp_path).stdout
        assert Path(t2a_model.__file__).is_relative_to(REPO)  # this test's own import is the repository's
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
