"""A local Ray cluster on loopback (``ray start --head``), for tests, benches and trying the Ray
executor on one machine. Production clusters are started by their operators (docs/deployment.md);
nothing in the service starts one.

Ray 2.5x enables token authentication by default: the head gets a fresh token in its own
temporary directory, and ``env`` carries ``RAY_AUTH_TOKEN_PATH`` and ``RAY_ADDRESS`` for
every process that should join it (a ``skillmatch worker``, a driver).
"""

from __future__ import annotations

import logging
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from service.devserver import free_port

log = logging.getLogger(__name__)


def _ray_cli() -> str:
    beside = Path(sys.executable).with_name("ray")  # the venv's, so workers import our code
    return str(beside) if beside.exists() else "ray"


@dataclass
class LocalRayCluster:
    address: str
    temp_dir: Path
    env: dict[str, str]

    def stop(self) -> None:
        subprocess.run(
            [_ray_cli(), "stop", "--force"],
            env={**os.environ, **self.env},
            capture_output=True,
            timeout=120,
            check=False,
        )
        shutil.rmtree(self.temp_dir, ignore_errors=True)


def start_local_cluster(num_cpus: int = 2, timeout: float = 180.0) -> LocalRayCluster:
    """``ray start --head`` on 127.0.0.1 with ``num_cpus`` CPUs and no dashboard."""
    # Short: Ray's unix sockets live under it, and their paths are limited to ~107 bytes.
    temp_dir = Path(tempfile.mkdtemp(prefix="smray-", dir="/tmp"))
    token = temp_dir / "auth_token"
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    port = free_port()
    env = {
        "RAY_AUTH_TOKEN_PATH": str(token),
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_ADDRESS": f"127.0.0.1:{port}",
    }
    cmd = [
        _ray_cli(),
        "start",
        "--head",
        "--node-ip-address=127.0.0.1",
        f"--port={port}",
        f"--num-cpus={num_cpus}",
        "--num-gpus=0",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--temp-dir={temp_dir / 'r'}",
    ]
    start_env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    done = subprocess.run(
        cmd,
        env={**start_env, **env, "RAY_ADDRESS": ""},
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    if done.returncode != 0:
        shutil.rmtree(temp_dir, ignore_errors=True)
        raise RuntimeError(f"ray start failed ({done.returncode}): {done.stderr[-2000:]}")
    log.info("local Ray cluster at %s", env["RAY_ADDRESS"])
    return LocalRayCluster(env["RAY_ADDRESS"], temp_dir, env)
