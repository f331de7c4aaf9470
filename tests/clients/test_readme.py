"""The SDK README's examples, run in order in one namespace against a live server, and the
doctests of the SDK modules."""

from __future__ import annotations

import doctest
import re
from pathlib import Path
from typing import Any

import pytest

from tests.service.support import LiveServer

README = Path(__file__).resolve().parents[2] / "clients" / "python" / "README.md"
FENCE = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def python_blocks() -> list[str]:
    return FENCE.findall(README.read_text())


def test_readme_has_examples() -> None:
    blocks = python_blocks()
    assert len(blocks) >= 8
    text = "\n".join(blocks)
    for needle in (
        "client.select(",
        "Waypoints(",
        "libraries.list()",
        "set_alias(",
        "jobs.create(",
        "jobs.wait(",
        "jobs.cancel(",
        "SpecError",
        "AsyncClient",
    ):
        assert needle in text, needle


def test_readme_examples_run(server_env: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    namespace: dict[str, Any] = {"__name__": "readme"}
    for i, block in enumerate(python_blocks()):
        code = compile(block, f"{README.name}[python block {i}]", "exec")
        exec(code, namespace)  # noqa: S102 - our own README, the point of the test
    out = capsys.readouterr().out
    assert "planar-default" in out and "poss" in out


def test_module_doctests() -> None:
    import skillmatch_client.tasks as tasks

    result = doctest.testmod(tasks, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 3 and result.failed == 0
