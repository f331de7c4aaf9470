"""bench/'s layout (bench/__init__.py): scripts in groups, run from the root as modules
(``python -m bench.<group>.<name>``), importing no other script (what they share is
``bench.support``), and the science benches reading their goal sets from the protocol
(``trainer.evaluation.goals``) rather than defining their own.

Static: the scripts are not imported (that loads torch, the server's dependencies, MuJoCo)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BENCH = ROOT / "bench"
GROUPS = ("science", "serving", "robustness")
SCRIPTS = sorted(p for g in GROUPS for p in (BENCH / g).glob("*.py") if p.name != "__init__.py")
# The benches that evaluate on a dev or held-out goal set.
GOAL_SET_BENCHES = (
    "fetch_eval",
    "imagined_eval",
    "kitchen_eval",
    "planar_eval",
    "planar_waypoints",
)


def _imports(path: Path) -> list[str]:
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                names.append("." * node.level + (node.module or ""))
            elif node.module == "bench":  # from bench import support
                names += [f"bench.{a.name}" for a in node.names]
            elif node.module:
                names.append(node.module)
    return names


def test_bench_is_only_groups_and_support() -> None:
    top = {p.name for p in BENCH.iterdir() if not p.name.startswith(("__pycache__", "."))}
    assert top == {"__init__.py", "support.py", *GROUPS}
    assert all((BENCH / g / "__init__.py").is_file() for g in GROUPS)


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: f"{p.parent.name}.{p.stem}")
def test_a_script_imports_no_other_script(path: Path) -> None:
    stems = {p.stem for p in SCRIPTS}
    wrong = [
        n
        for n in _imports(path)
        if n.startswith(".")  # relative: another script or the group
        or (n.split(".")[0] == "bench" and n not in ("bench", "bench.support"))
        or n.split(".")[0] in stems | {"_support", "support"}  # the old flat sys.path imports
    ]
    assert wrong == []


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: f"{p.parent.name}.{p.stem}")
def test_a_script_runs_as_a_module(path: Path) -> None:
    tree = ast.parse(path.read_text())
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    guards = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
    assert "main" in functions and guards
    assert "sys.path" not in path.read_text()  # python -m from the root needs no path hacks
    module = f"bench.{path.parent.name}.{path.stem}"
    doc = ast.get_docstring(tree) or ""
    assert "python bench/" not in doc and ("python -m" not in doc or module in doc)


def test_support_imports_no_script() -> None:
    assert [n for n in _imports(BENCH / "support.py") if n.startswith(("bench", "."))] == []


@pytest.mark.parametrize("stem", GOAL_SET_BENCHES)
def test_goal_set_benches_read_the_protocols_sets(stem: str) -> None:
    (path,) = [p for p in SCRIPTS if p.stem == stem]
    assert "trainer.evaluation.goals" in _imports(path)
