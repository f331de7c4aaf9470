"""Chaos test of the job queue: kill -9 the worker in the middle of a pretrain job, N times.

    python -m bench.robustness.chaos_worker                        # 20 rounds, temporary SQLite
    python -m bench.robustness.chaos_worker --database-url postgresql+psycopg://postgres@127.0.0.1/db

One server (no in-process worker) and a chain of ``skillmatch worker`` processes. Each round
submits a small pretrain job, lets the current worker run it to a random point, kill -9's the
worker, starts the next one and waits for the job to end. Most kill points are a random
fraction of the training (by the progress the API shows); every fourth round waits for 90 %
and then a random 0-1.5 s more, so the kill lands at the end of training, in the registration
window, or after the job already finished. A job is lost if it does not end succeeded, or its
library version is missing or registered twice. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

from bench import support
from service import devserver

LIBRARY = "chaos"


def base_env(workdir: Path, database_url: str | None, lease: float) -> dict[str, str]:
    env = devserver.environment(
        workdir,
        {
            "SKILLMATCH_WORKER": "false",
            "SKILLMATCH_REGISTER_DEFAULT": "false",
            "SKILLMATCH_LEASE_SECONDS": str(lease),
            "OMP_NUM_THREADS": "1",
            "PYTHONUNBUFFERED": "1",
        },
        unset=("SKILLMATCH_ARTIFACT_DIR", "SKILLMATCH_TOKENS", "SKILLMATCH_DATABASE_URL"),
    )
    if database_url:
        env["SKILLMATCH_DATABASE_URL"] = database_url
    return env


def start_worker(env: dict[str, str], workdir: Path, name: str) -> devserver.Process:
    return devserver.start_worker(env, workdir / f"worker-{name}.log", name)


def job(c: httpx.Client, job_id: str) -> dict[str, Any]:
    return c.get(f"/jobs/{job_id}").json()  # type: ignore[no-any-return]


def run(args: argparse.Namespace, url: str, env: dict[str, str], workdir: Path) -> dict[str, Any]:
    rng = random.Random(args.seed)
    c = httpx.Client(base_url=url, timeout=60)
    rounds: list[dict[str, Any]] = []
    n_worker = 0
    worker = start_worker(env, workdir, f"w{n_worker}")
    t_start = time.monotonic()
    try:
        for i in range(args.rounds):
            late = i % 4 == 3
            frac = 0.9 if late else rng.uniform(0.05, 0.95)
            body = {
                "kind": "pretrain",
                "params": {
                    "env": "planar",
                    "steps": args.steps,
                    "seed": i,
                    "library": LIBRARY,
                    "hyperparameters": devserver.TINY_PRETRAIN_HP,
                },
            }
            job_id = c.post("/jobs", json=body).json()["id"]
            t0 = time.monotonic()
            killed_at = None
            while time.monotonic() - t0 < args.timeout:
                j = job(c, job_id)
                p = j["progress"] or {}
                if j["status"] in ("succeeded", "failed", "canceled"):
                    break
                if (
                    j["status"] == "running"
                    and p.get("total")
                    and p.get("step", 0) >= frac * p["total"]
                    and p.get("step", 0) > 0
                ):
                    killed_at = p["step"] / p["total"]
                    if late:  # somewhere in the end of training, registration, or after
                        time.sleep(rng.uniform(0.0, 1.5))
                    break
                time.sleep(0.02)
            worker.kill()
            n_worker += 1
            worker = start_worker(env, workdir, f"w{n_worker}")
            while time.monotonic() - t0 < args.timeout:
                j = job(c, job_id)
                if j["status"] in ("succeeded", "failed", "canceled"):
                    break
                time.sleep(0.1)
            versions = [
                v
                for v in c.get(f"/libraries/{LIBRARY}/versions", params={"limit": 200})
                .json()
                .get("items", [])
                if (v.get("lineage") or {}).get("job_id") == job_id
            ]
            ok = (
                j["status"] == "succeeded"
                and len(versions) == 1
                and j["result"]["version"] == versions[0]["version"]
            )
            rounds.append(
                {
                    "job": job_id,
                    "status": j["status"],
                    "attempt": j["attempt"],
                    "killed_at": killed_at,
                    "late": late,
                    "versions": len(versions),
                    "ok": ok,
                    "wall_s": round(time.monotonic() - t0, 2),
                }
            )
            print(json.dumps(rounds[-1]), file=sys.stderr)
    finally:
        worker.kill()
    lost = sum(not r["ok"] for r in rounds)
    killed = [r for r in rounds if r["killed_at"] is not None and r["attempt"] >= 2]
    return {
        "bench": "chaos_worker",
        "backend": "postgresql" if args.database_url else "sqlite",
        "rounds": len(rounds),
        "jobs_lost": lost,
        "duplicate_registrations": sum(r["versions"] > 1 for r in rounds),
        "killed_mid_run": len(killed),
        "finished_before_kill": sum(r["attempt"] == 1 for r in rounds),
        "attempts": {
            str(a): sum(r["attempt"] == a for r in rounds)
            for a in sorted({r["attempt"] for r in rounds})
        },
        "recovery_s_median": round(statistics.median([r["wall_s"] for r in rounds]), 2)
        if rounds
        else None,
        "lease_s": args.lease,
        "steps_per_job": args.steps,
        "wall_s": round(time.monotonic() - t_start, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--steps", type=int, default=12_800, help="env steps per pretrain job")
    ap.add_argument("--lease", type=float, default=3.0, help="SKILLMATCH_LEASE_SECONDS")
    ap.add_argument(
        "--database-url",
        default=None,
        help="default: a temporary SQLite file "
        "(a PostgreSQL URL must name an empty, existing database)",
    )
    ap.add_argument("--timeout", type=float, default=180.0, help="per round")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    # SIGTERM: unwind through the finally blocks, so the server and workers are stopped too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    with tempfile.TemporaryDirectory(prefix="chaos-") as tmp:
        workdir = Path(tmp)
        env = base_env(workdir, args.database_url, args.lease)
        server_env = {**env, "SKILLMATCH_AUTO_MIGRATE": "true"}  # the server migrates, not workers
        server = support.start_server(server_env, workdir)
        try:
            out = run(args, server.url, env, workdir)
        finally:
            server.stop(timeout=30)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
