"""The task ⇄ backend boundary of DESIGN.md, checked on the source: no task imports the simulator or a
robot package, and none branches on a backend's name."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = (
    "dlrobo_sapien",
    "dlrobo_pr2",
    "dlrobo_baxter",
    "dlrobo_airrobot",
    "dlrobo_neurochip",
    "sapien",
    "pymavlink",
)
BACKEND_NAMES = {"pr2", "baxter", "airrobot", "neurochip", "tabletop-lab", "outdoor-lab"}
MODULES = sorted((ROOT / "plugins").rglob("*.py"))


def imported(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
            "import_module",
            "__import__",
        ):
            found += [(node.lineno, a.value) for a in node.args if isinstance(a, ast.Constant)]
    return found


def test_the_plugins_are_there():
    assert len(MODULES) > 30 and {m.parent.name for m in MODULES} >= {"grasp", "cut", "avoid"}


@pytest.mark.parametrize("module", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_task_imports_the_simulator_or_a_robot_package(module):
    tree = ast.parse(module.read_text(), str(module))
    bad = [(line, name) for line, name in imported(tree) if name.split(".")[0] in FORBIDDEN]
    assert not bad, f"{module.relative_to(ROOT)} imports {bad}: go through a backend's capabilities instead"


@pytest.mark.parametrize("module", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_task_branches_on_a_backend_name(module):
    tree = ast.parse(module.read_text(), str(module))
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            values = [node.left, *node.comparators]
            names = {v.value for v in values if isinstance(v, ast.Constant) and isinstance(v.value, str)}
            if names & BACKEND_NAMES:
                bad.append(node.lineno)
    assert not bad, f"{module.relative_to(ROOT)} compares with a backend's name on line(s) {bad}"


def test_the_check_catches_an_import():
    tree = ast.parse(
        "from dlrobo_sapien.grasping import GraspWorld\nimport importlib\nimportlib.import_module('dlrobo_pr2')"
    )
    assert [n for _, n in imported(tree)] == ["dlrobo_sapien.grasping", "importlib", "dlrobo_pr2"]
