"""trainer/ is pure science: it must never import service/ (docs/architecture.md, "The layers")."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_no_module_in_trainer_imports_service() -> None:
    offenders = []
    for path in (ROOT / "trainer").rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "import_module":
                names = [
                    a.value
                    for a in node.args
                    if isinstance(a, ast.Constant) and isinstance(a.value, str)
                ]
            offenders += [
                f"{path.relative_to(ROOT)}: {n}"
                for n in names
                if n == "service" or n.startswith("service.")
            ]
    assert offenders == []


def test_importing_trainer_does_not_load_service() -> None:
    code = (
        "import sys, trainer.cli, trainer.evaluation.harness, trainer.selection.matching, trainer.library.format; "
        "sys.exit(any(m == 'service' or m.startswith('service.') for m in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0
