"""Helpers for the job tests: tiny job bodies, worker subprocesses, polling."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from service import devserver

TINY_HP = devserver.TINY_PRETRAIN_HP  # a CIC pretraining that takes a few seconds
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


def start_worker(
    data_dir: Path, database_url: str, name: str, lease_seconds: float = LEASE_S, **env: str
) -> devserver.Process:
    """``skillmatch worker`` in a subprocess sharing the server's data dir (artifact store)."""
    data_dir.mkdir(parents=True, exist_ok=True)
    settings = {
        "SKILLMATCH_DATABASE_URL": database_url,
        "SKILLMATCH_LEASE_SECONDS": str(lease_seconds),
        "OMP_NUM_THREADS": "1",
        "PYTHONUNBUFFERED": "1",
        **env,
    }
    log_path = data_dir / f"worker-{name}-{int(time.time() * 1000)}.log"
    return devserver.start_worker(devserver.environment(data_dir, settings), log_path, name)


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
