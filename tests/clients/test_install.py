"""``pip install clients/python`` in a fresh venv: works without torch, imports fast."""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
from pathlib import Path
from subprocess import CompletedProcess

import pytest

SDK = Path(__file__).resolve().parents[2] / "clients" / "python"

SMOKE = """
import sys, httpx
import skillmatch_client as sm
c = sm.Client("http://sm.test", http_client=httpx.Client(transport=httpx.MockTransport(
    lambda r: httpx.Response(200, json={"status": "ok", "version": "x"}))))
assert c.health()["status"] == "ok"
assert sm.Goal("pos", [1, 2]).to_dict() == {"goal": {"feature": "pos", "target": [1.0, 2.0]}}
from skillmatch_client.cli import build_parser
build_parser()
assert "torch" not in sys.modules
"""

TIMING = """
import sys, time
t0 = time.perf_counter()
import skillmatch_client
t1 = time.perf_counter()
from skillmatch_client import Client, Selection
t2 = time.perf_counter()
print(f"{t1 - t0:.4f} {t2 - t1:.4f}")
"""


def sh(*cmd: str | Path, cwd: Path | None = None, timeout: float = 120) -> CompletedProcess[str]:
    """Run ``cmd`` (its exit status is the caller's to check), stdout and stderr as text."""
    argv = [str(c) for c in cmd]
    return subprocess.run(
        argv, capture_output=True, text=True, cwd=cwd, timeout=timeout, check=False
    )


@pytest.mark.slow
def test_fresh_venv_install_without_torch(tmp_path: Path) -> None:
    src = tmp_path / "src"  # build from a copy: pip would write build/ into the checkout
    shutil.copytree(
        SDK, src, ignore=shutil.ignore_patterns("build", "dist", "*.egg-info", "__pycache__")
    )
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    r = sh(py, "-m", "pip", "install", "-q", "--disable-pip-version-check", src, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    # no torch, no server, no trainer in that venv
    r = sh(py, "-c", "import torch")
    assert r.returncode != 0 and "No module named 'torch'" in r.stderr
    for mod in ("service", "trainer"):
        assert sh(py, "-c", f"import {mod}", cwd=tmp_path).returncode != 0, mod
    r = sh(py, "-c", SMOKE, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = sh(env_dir / "bin" / "skillmatch-remote", "jobs", "--help", timeout=60)
    assert r.returncode == 0 and "create" in r.stdout
    # The import time of `python -c "import skillmatch_client"`, best of 3 (the first run also
    # writes the .pyc files): reported, not asserted (a busy machine is slower; speed is bench's)
    import time

    walls, splits = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        r = sh(py, "-c", "import skillmatch_client", cwd=tmp_path, timeout=60)
        walls.append(time.perf_counter() - t0)
        assert r.returncode == 0
        r = sh(py, "-c", TIMING, cwd=tmp_path, timeout=60)
        r.check_returncode()
        out = r.stdout.split()
        splits.append((float(out[0]), float(out[1])))
    sys.stderr.write(
        f"fresh venv: python -c 'import skillmatch_client' wall {min(walls):.3f} s;"
        f" import {min(s[0] for s in splits):.4f} s, + Client/models "
        f"{min(s[1] for s in splits):.3f} s\n"
    )
