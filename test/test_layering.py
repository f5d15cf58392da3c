"""The three packages' dependencies point one way: the model imports no ROS and
no robot code, the robot code imports no torch and no ROS."""

import subprocess
import sys

import pytest


def _imported(modules: str) -> set[str]:
    code = f"import sys\nimport {modules}\nprint(' '.join(sorted(m.split('.')[0] for m in sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("modules", ["baxter_sim.retarget, baxter_sim.sim, baxter_sim.render, baxter_sim.collision, "
                                     "baxter_sim.validate, baxter_sim.safety, baxter_sim.poses, baxter_sim.runner"])
def test_robot_code_imports_no_torch_and_no_ros(modules):
    mods = _imported(modules)
    assert "torch" not in mods
    assert "rclpy" not in mods and "t2a_ros" not in mods


def test_validation_imports_without_pybullet():
    """What a trajectory must satisfy, the safety limits, the poses and the pacing thread import
    without the physics engine, so that message conversion can share them."""
    mods = _imported("baxter_sim.validate, baxter_sim.safety, baxter_sim.poses, baxter_sim.runner")
    assert "baxter_sim" in mods and "numpy" in mods  # the check itself can see an import
    assert "pybullet" not in mods


def test_model_imports_no_ros_and_no_robot():
    mods = _imported("t2a_model.sample, t2a_model.train, t2a_model.model, t2a_model.evaluate")
    assert "torch" in mods  # the check itself can see an import
    for forbidden in ("rclpy", "t2a_ros", "baxter_sim", "pybullet", "pinocchio"):
        assert forbidden not in mods, forbidden


def _import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports anywhere in its source (inside functions too)."""
    import ast
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "src"
    files = {".".join(p.relative_to(src).with_suffix("").parts).removesuffix(".__init__"): p
             for pkg in ("t2a_model", "t2a_ros", "baxter_sim") for p in (src / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parts = package.split(".")[:len(package.split(".")) - node.level + 1]
                    base = ".".join(parts + ([base] if base else []))
                names = [base] + [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            deps |= {n for n in names if n in files and n != mod}
        graph[mod] = deps
    return graph


def test_import_graph_has_no_cycle():
    graph = _import_graph()
    assert "t2a_model.metrics" in graph["t2a_model.evaluate"]  # the graph sees relative imports
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(d):] + [d]))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def _strings_outside_docstrings(tree) -> list:
    """The string constants of a module (f-string parts too), its docstrings left out."""
    import ast

    docs = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                docs.add(id(first.value))
    return [n for n in ast.walk(tree)
            if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs]


def test_topic_names_are_spelled_only_in_the_interface_module():
    """Topics are defined once, in t2a_ros.interface: no other module of t2a_ros has a string
    that spells one (docstrings and comments may name them)."""
    import ast
    import re
    from pathlib import Path

    topic = re.compile(r"/(t2a|baxter)/|(?<![\w/.])/clock\b")
    pkg = Path(__file__).resolve().parents[1] / "src" / "t2a_ros"
    assert (pkg / "interface.py").is_file()
    found = []
    for path in sorted(pkg.rglob("*.py")):
        if path.name == "interface.py":
            continue
        for node in _strings_outside_docstrings(ast.parse(path.read_text())):
            if topic.search(node.value):
                found.append(f"{path.name}:{node.lineno}: {node.value!r}")
    assert not found, "topic names spelled outside t2a_ros/interface.py:\n" + "\n".join(found)
    # the check itself sees a topic in interface.py
    assert any(topic.search(n.value) for n in _strings_outside_docstrings(ast.parse((pkg / "interface.py").read_text())))


def test_interface_module_is_cheap_to_import():
    mods = _imported("t2a_ros.interface")
    for forbidden in ("torch", "pybullet", "pinocchio", "numpy", "t2a_model", "baxter_sim"):
        assert forbidden not in mods, forbidden


def test_message_conversion_imports_no_robot_model():
    """t2a_ros.convert (imported by the language node, the viewer and say) checks a pose sequence's size
    against t2a_model.pose.MAX_FRAMES, so it brings in neither the retargeter nor the robot model."""
    mods = _imported("t2a_ros.convert")
    assert "rclpy" in mods and "baxter_sim" in mods  # the check itself can see an import (the trajectory type)
    for forbidden in ("torch", "pybullet", "pinocchio", "coal", "numba"):
        assert forbidden not in mods, forbidden
