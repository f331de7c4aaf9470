"""The service's processes started on this machine, for the tests and the benchmarks: the HTTP
API under uvicorn (``uvicorn service.app:create_app --factory``, what ``skillmatch serve``
runs) on a free loopback port, and ``skillmatch worker`` processes, each writing its output
to a log file; and the hyperparameters of a pretrain job that runs in seconds. The service
itself never imports this module.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import httpx

HOST = "127.0.0.1"
# The directory that holds the ``service`` package: the children run from it, so they import
# the same code as the process that starts them.
SOURCE_ROOT = Path(__file__).resolve().parents[1]

# A planar CIC pretraining that takes a few seconds (progress every 20 updates).
TINY_PRETRAIN_HP = {
    "n_envs": 32,
    "batch_size": 128,
    "learning_starts": 1024,
    "buffer_size": 20000,
    "hidden": 64,
    "log_every": 20,
    "dynamics_steps": 50,
}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((HOST, 0))
        return int(sock.getsockname()[1])


def environment(
    data_dir: Path, settings: Mapping[str, str], unset: Iterable[str] = ()
) -> dict[str, str]:
    """This process's environment without the variables in ``unset`` (so that an outer
    database, artifact store or token list does not leak in), with the service's data under
    ``data_dir`` and ``settings`` on top."""
    env = dict(os.environ)
    for name in unset:
        env.pop(name, None)
    return {**env, "SKILLMATCH_DATA_DIR": str(data_dir), **settings}


@dataclass
class Process:
    """A child process whose stdout and stderr go to ``log_path``."""

    proc: subprocess.Popen[bytes]
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill(self) -> None:
        """SIGKILL: no shutdown handlers, no flushing (a worker's lease just goes stale)."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self, timeout: float = 60.0) -> int:
        """SIGTERM, then SIGKILL if it has not exited within ``timeout`` s; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return int(self.proc.returncode)


def spawn(args: Sequence[str], env: Mapping[str, str], log_path: Path) -> Process:
    """``python args...`` from ``SOURCE_ROOT`` with the environment ``env``."""
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, *args],
            env=dict(env),
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=SOURCE_ROOT,
        )
    return Process(proc, log_path)


class ServerNotReady(RuntimeError):
    """The server exited, or did not answer in time (it has been stopped then)."""

    def __init__(self, reason: str, log: str) -> None:
        super().__init__(f"{reason}:\n{log}")
        self.reason = reason
        self.log = log


@dataclass
class Server(Process):
    url: str

    def wait_ready(self, path: str = "/healthz", timeout: float = 90.0) -> None:
        """Return once ``GET path`` answers 200. Raises ServerNotReady when the process exits
        first, or when ``timeout`` s pass (after stopping it)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise ServerNotReady(f"server exited with {self.proc.returncode}", self.log())
            try:
                if httpx.get(self.url + path, timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.stop(timeout=15)
        raise ServerNotReady(f"server did not come up in {timeout} s", self.log())


def start_server(
    env: Mapping[str, str], log_path: Path, uvicorn_args: Sequence[str] = (), workers: int = 1
) -> Server:
    """The API on a free loopback port; returns at once (``Server.wait_ready`` waits). More
    than one worker runs ``skillmatch serve --workers`` (a socket per process,
    service.multiserve), which takes no ``uvicorn_args``."""
    port = free_port()
    if workers > 1:
        args = ["-m", "service.cli", "serve", "--host", HOST, "--port", str(port)]
        p = spawn([*args, "--workers", str(workers)], env, log_path)
        return Server(p.proc, p.log_path, f"http://{HOST}:{port}")
    args = ["-m", "uvicorn", "service.app:create_app", "--factory", "--host", HOST]
    args += ["--port", str(port), *uvicorn_args, "--log-level", "warning", "--no-access-log"]
    p = spawn(args, env, log_path)
    return Server(p.proc, p.log_path, f"http://{HOST}:{port}")


def start_worker(
    env: Mapping[str, str], log_path: Path, worker_id: str, poll_interval: float = 0.2
) -> Process:
    """A job worker process (``skillmatch worker``) named ``worker_id``."""
    args = ["-m", "service.cli", "worker", "--poll-interval", str(poll_interval)]
    return spawn([*args, "--worker-id", worker_id], env, log_path)
