"""Helpers for the job tests: tiny job bodies, worker subprocesses, polling."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from tests.service.support import ROOT

# A CIC pretraining that takes a few seconds (progress every 20 updates).
TINY_HP = {
    "n_envs": 32,
    "batch_size": 128,
    "learning_starts": 1024,
    "buffer_size": 20000,
    "hidden": 64,
    "log_every": 20,
}
# Finetune hyperparameters for tiny budgets.
FAST_FT = {
    "n_envs": 16,
    "batch_size": 128,
    "lr": 1e-3,
    "hidden": 64,
    "learning_starts": 1024,
    "critic_warmup": 50,
    "eval_every": 1000,
}
GOAL = {"goal": {"feature": "pos", "target": [60, 60]}}
TERMINAL = {"succeeded", "failed", "canceled"}
LEASE_S = 4.0


def pretrain_body(steps: int, library: str, seed: int = 0, **extra: Any) -> dict[str, Any]:
    return {
        "kind": "pretrain",
        "params": {
            "env": "planar",
            "skill_dim": 4,
            "steps": steps,
            "seed": seed,
            "library": library,
            "hyperparameters": TINY_HP,
        },
        **extra,
    }


@dataclass
class WorkerProc:
    proc: subprocess.Popen[bytes]
    log_path: Path
    name: str

    def kill(self) -> None:
        """kill -9: no handlers, no release, the lease just goes stale."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=30)

    def stop(self, timeout: float = 60) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return int(self.proc.returncode)

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def start_worker(
    data_dir: Path, database_url: str, name: str, lease_seconds: float = LEASE_S, **env: str
) -> WorkerProc:
    """``skillmatch worker`` in a subprocess sharing the server's data dir (artifact store)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    log_path = data_dir / f"worker-{name}-{int(time.time() * 1000)}.log"
    full_env = {
        **os.environ,
        "SKILLMATCH_DATA_DIR": str(data_dir),
        "SKILLMATCH_DATABASE_URL": database_url,
        "SKILLMATCH_LEASE_SECONDS": str(lease_seconds),
        "OMP_NUM_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
        **env,
    }
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "service.cli",
                "worker",
                "--poll-interval",
                "0.2",
                "--worker-id",
                name,
            ],
            env=full_env,
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
        )
    return WorkerProc(proc, log_path, name)


def wait_for(
    fn: Callable[[], Any], timeout: float, interval: float = 0.05, what: str = "condition"
) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = fn()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(interval)


def wait_terminal(c: httpx.Client, job_id: str, timeout: float = 120) -> dict[str, Any]:
    def done() -> dict[str, Any] | None:
        job = c.get(f"/jobs/{job_id}").json()
        return job if job["status"] in TERMINAL else None

    return wait_for(done, timeout, 0.1, f"job {job_id} to finish")  # type: ignore[no-any-return]


def all_events(c: httpx.Client, job_id: str, **params: Any) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    after = None
    while True:
        q = {"limit": 1000, **params, **({"after": after} if after is not None else {})}
        page = c.get(f"/jobs/{job_id}/events", params=q).json()
        out += page["items"]
        after = page["next_after"]
        if not page["has_more"]:
            return out


def versions_of(c: httpx.Client, library: str) -> list[dict[str, Any]]:
    r = c.get(f"/libraries/{library}/versions", params={"limit": 200})
    return r.json()["items"] if r.status_code == 200 else []
