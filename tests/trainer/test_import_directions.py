"""Which trainer package may import which, and no import circles anywhere.

Each package's docstring (``trainer/<package>/__init__.py``) ends with a line
``May import: trainer.a, trainer.b.`` (or ``nothing else from trainer``): that is the table.
Every import statement counts, wherever it stands (lazy, under TYPE_CHECKING). The packages'
table must be a layering (no two packages allowed to import each other, directly or not), and
docs/architecture.md's package table is the docstrings' (regenerate it from the message).
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOP_MODULES_MAY_IMPORT_ALL = ("cli",)  # trainer/cli.py: the commands, over every package
SOURCES = ("trainer", "service", "clients/python/skillmatch_client")
DOC_BEGIN, DOC_END = "<!-- trainer-packages:begin -->", "<!-- trainer-packages:end -->"


def allowed_imports(package_dir: Path) -> set[str]:
    """The packages the docstring of ``package_dir`` allows it to import."""
    doc = ast.get_docstring(ast.parse((package_dir / "__init__.py").read_text())) or ""
    found = re.search(r"^May import: (.+)", doc, re.MULTILINE | re.DOTALL)  # its last paragraph
    if found is None:
        raise AssertionError(f"{package_dir.name}: its docstring has no 'May import:' line")
    text = " ".join(found.group(1).split()).rstrip(".")
    if text.startswith("nothing"):
        return set()
    return {name.strip().removeprefix("trainer.") for name in text.split(",")}


def packages(trainer: Path) -> list[Path]:
    return sorted(p.parent for p in trainer.glob("*/__init__.py"))


def imported_modules(path: Path, module: str) -> Iterator[tuple[str, int]]:
    """Every module ``path`` imports (absolute dotted names; relative ones resolved)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            yield base, node.lineno
            for alias in node.names:
                yield f"{base}.{alias.name}", node.lineno


def forbidden_imports(trainer: Path) -> list[str]:
    """``file:line imports trainer.x`` for each import its package's docstring does not allow."""
    problems = []
    for pkg in packages(trainer):
        allowed = allowed_imports(pkg) | {pkg.name}
        for path in sorted(pkg.rglob("*.py")):
            rel = path.relative_to(trainer.parent)
            module = ".".join(rel.with_suffix("").parts).removesuffix(".__init__")
            for name, line in imported_modules(path, module):
                parts = name.split(".")
                if parts[0] == "service":
                    problems.append(f"{rel}:{line} imports {name} (trainer never imports service)")
                elif parts[0] == "trainer" and len(parts) > 1 and parts[1] != "__version__":
                    target = parts[1]
                    if (trainer / target).is_dir() and target not in allowed:
                        problems.append(
                            f"{rel}:{line} imports trainer.{target} ({pkg.name} may not)"
                        )
                    elif (trainer / f"{target}.py").is_file() and target != "__init__":
                        problems.append(f"{rel}:{line} imports trainer.{target} (a command module)")
    return sorted(set(problems))


def module_graph(root: Path, sources: tuple[str, ...]) -> dict[str, set[str]]:
    """module -> the project modules it imports, over every .py file under ``sources``."""
    files: dict[str, Path] = {}
    for source in sources:
        base = root / source
        for path in base.rglob("*.py"):  # named from the package's own folder (skillmatch_client)
            name = ".".join(path.relative_to(base.parent).with_suffix("").parts)
            files[name.removesuffix(".__init__")] = path
    edges: dict[str, set[str]] = {m: set() for m in files}
    for module, path in files.items():
        for name, _ in imported_modules(path, module):
            while name and name not in files:
                name = name.rpartition(".")[0]
            if name and name != module and not module.startswith(name + "."):
                edges[module].add(name)
    return edges


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(edges):
        if start in index:
            continue
        work = [(start, iter(sorted(edges[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(edges[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    top = stack.pop()
                    on_stack.discard(top)
                    component.append(top)
                    if top == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def package_table(trainer: Path) -> str:
    """docs/architecture.md's table of trainer packages, from their docstrings."""
    rows = ["| package | what it owns | may import |", "|---|---|---|"]
    for pkg in packages(trainer):
        doc = ast.get_docstring(ast.parse((pkg / "__init__.py").read_text())) or ""
        first = " ".join(doc.split("\n\n")[0].split()).replace("``", "`")
        allowed = sorted(allowed_imports(pkg))
        shown = ", ".join(f"`{a}`" for a in allowed) if allowed else "nothing"
        rows.append(f"| `trainer/{pkg.name}/` | {first} | {shown} |")
    return "\n".join(rows)


def test_every_import_follows_its_packages_docstring() -> None:
    assert forbidden_imports(ROOT / "trainer") == []


def test_the_allowed_imports_are_a_layering() -> None:
    trainer = ROOT / "trainer"
    allowed = {p.name: allowed_imports(p) for p in packages(trainer)}
    unknown = {p: sorted(a - set(allowed)) for p, a in allowed.items() if a - set(allowed)}
    assert unknown == {}, "docstrings name packages that do not exist"
    assert circles(allowed) == []
    assert "runtime" not in set().union(*allowed.values()), "the runtime wraps the math"


def test_no_import_circles_in_trainer_service_or_clients() -> None:
    assert circles(module_graph(ROOT, SOURCES)) == []


def test_the_architecture_docs_list_the_packages_as_their_docstrings_say() -> None:
    text = (ROOT / "docs/architecture.md").read_text()
    assert DOC_BEGIN in text and DOC_END in text
    shown = text.split(DOC_BEGIN)[1].split(DOC_END)[0].strip()
    expected = package_table(ROOT / "trainer")
    assert shown == expected, f"regenerate docs/architecture.md's table:\n{expected}"


def test_the_architecture_docs_name_only_paths_that_exist() -> None:
    text = (ROOT / "docs/architecture.md").read_text()
    named = set(re.findall(r"`((?:trainer|service|clients|bench|tests|scripts)/[\w/.*-]+)`", text))
    missing = sorted(p for p in named if "*" not in p and not (ROOT / p.split(":")[0]).exists())
    assert missing == []


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    return tmp_path / "trainer"


@pytest.mark.parametrize(
    ("statement", "where"),
    [
        ("from trainer.runtime.batching import Hub\n", "top"),
        ("def f():\n    import trainer.runtime\n", "lazy"),
        (
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from trainer import runtime\n",
            "typing",
        ),
        ("from ..runtime import batching\n", "relative"),
    ],
)
def test_the_check_fails_on_a_forbidden_import(tmp_path: Path, statement: str, where: str) -> None:
    trainer = _tree(
        tmp_path,
        {
            "trainer/__init__.py": "",
            "trainer/epic/__init__.py": '"""Math.\n\nMay import: trainer.common.\n"""\n',
            "trainer/epic/cic.py": "from trainer.common import cancel\n" + statement,
            "trainer/common/__init__.py": '"""Seams.\n\nMay import: nothing else from trainer.\n"""\n',
            "trainer/runtime/__init__.py": '"""Runtime.\n\nMay import: trainer.epic.\n"""\n',
        },
    )
    assert [p.split(" ", 1)[1] for p in forbidden_imports(trainer)] == [
        "imports trainer.runtime (epic may not)"
    ], where


def test_the_check_finds_a_circle(tmp_path: Path) -> None:
    _tree(
        tmp_path,
        {
            "trainer/__init__.py": "",
            "trainer/a.py": "def f():\n    from trainer import b\n",
            "trainer/b.py": "from trainer.a import f\n",
        },
    )
    assert circles(module_graph(tmp_path, ("trainer",))) == [["trainer.a", "trainer.b"]]
