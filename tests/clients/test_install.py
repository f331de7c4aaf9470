"""``pip install clients/python`` in a fresh venv: works without torch, imports fast."""

from __future__ import annotations

import shutil
import subprocess
import sys
import venv
from pathlib import Path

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


@pytest.mark.slow
def test_fresh_venv_install_without_torch(tmp_path: Path) -> None:
    src = tmp_path / "src"  # build from a copy: pip would write build/ into the checkout
    shutil.copytree(
        SDK, src, ignore=shutil.ignore_patterns("build", "dist", "*.egg-info", "__pycache__")
    )
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True, clear=True).create(env_dir)
    py = env_dir / "bin" / "python"
    r = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "--disable-pip-version-check", str(src)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    # no torch, no server, no trainer in that venv
    r = subprocess.run([str(py), "-c", "import torch"], capture_output=True, text=True, check=False)
    assert r.returncode != 0 and "No module named 'torch'" in r.stderr
    for mod in ("service", "trainer"):
        r = subprocess.run(
            [str(py), "-c", f"import {mod}"], capture_output=True, cwd=tmp_path, check=False
        )
        assert r.returncode != 0, mod
    r = subprocess.run(
        [str(py), "-c", SMOKE],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [str(env_dir / "bin" / "skillmatch-remote"), "jobs", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert r.returncode == 0 and "create" in r.stdout
    # `python -c "import skillmatch_client"` (the whole process) in under 0.5 s: best of 3
    # (the first run also writes the .pyc files)
    import time

    walls, splits = [], []
    for _ in range(3):
        t0 = time.perf_counter()
        r = subprocess.run(
            [str(py), "-c", "import skillmatch_client"],
            cwd=tmp_path,
            capture_output=True,
            timeout=60,
            check=False,
        )
        walls.append(time.perf_counter() - t0)
        assert r.returncode == 0
        out = subprocess.run(
            [str(py), "-c", TIMING],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        ).stdout.split()
        splits.append((float(out[0]), float(out[1])))
    sys.stderr.write(
        f"fresh venv: python -c 'import skillmatch_client' wall {min(walls):.3f} s;"
        f" import {min(s[0] for s in splits):.4f} s, + Client/models "
        f"{min(s[1] for s in splits):.3f} s\n"
    )
    assert min(walls) < 0.5, walls
    assert min(s[0] for s in splits) < 0.05
