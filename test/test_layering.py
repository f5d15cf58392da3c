"""The three packages' dependencies point one way (STYLE.md): the model imports no ROS and
no robot code, the robot code imports no torch and no ROS."""

import subprocess
import sys

import pytest


def _imported(modules: str) -> set[str]:
    code = f"import sys\nimport {modules}\nprint(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("modules", ["baxter_sim.retarget, baxter_sim.sim, baxter_sim.render, baxter_sim.collision"])
def test_robot_code_imports_no_torch_and_no_ros(modules):
    mods = _imported(modules)
    assert "torch" not in mods
    assert "rclpy" not in mods and "t2a_ros" not in mods


def test_model_imports_no_ros_and_no_robot():
    mods = _imported("t2a_model.sample, t2a_model.train, t2a_model.model, t2a_model.evaluate")
    assert "torch" in mods  # the check itself can see an import
    for forbidden in ("rclpy", "t2a_ros", "baxter_sim", "pybullet", "pinocchio"):
        assert forbidden not in mods, forbidden
