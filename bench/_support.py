"""What the bench scripts share: a skillmatch server of their own on a free loopback port.

The scripts run as ``python bench/<name>.py``, so this directory is ``sys.path[0]`` and they
``import _support``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def server_env(workdir: Path, settings: Mapping[str, str], unset: Iterable[str]) -> dict[str, str]:
    """This process's environment with the server's data under ``workdir``, ``settings`` set
    and the variables in ``unset`` removed (so that an outer database, artifact store or token
    list does not leak into the bench)."""
    env = {**os.environ, "SKILLMATCH_DATA_DIR": str(workdir), **settings}
    for name in unset:
        env.pop(name, None)
    return env


def start_server(
    env: Mapping[str, str],
    workdir: Path,
    *,
    ready_path: str = "/readyz",
    uvicorn_args: Sequence[str] = (),
) -> tuple[subprocess.Popen[bytes], str]:
    """``uvicorn service.app:create_app`` on a free port, logging to ``workdir/server.log``;
    returns once ``ready_path`` answers 200 (exits if the server dies or takes over 120 s)."""
    port = free_port()
    log_path = workdir / "server.log"
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                "service.app:create_app",
                "--factory",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                *uvicorn_args,
                "--log-level",
                "warning",
                "--no-access-log",
            ],
            env=dict(env),
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"server exited: {log_path.read_text()[-2000:]}")
        try:
            if httpx.get(url + ready_path, timeout=1).status_code == 200:
                return proc, url
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise SystemExit("server did not come up")
