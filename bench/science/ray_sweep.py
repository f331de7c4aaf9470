"""A pretraining sweep on the in-process executor vs on a local Ray cluster, side by side.

    python -m bench.science.ray_sweep [--seeds 3] [--steps 20000] [--rounds 1] [--cpus 2]

Each round submits the same sweep (planar CIC, ``--seeds`` seeds, ``--steps`` env steps each,
the env's default hyperparameters, one torch thread per run as the worker runs by default)
to a worker on a fresh SQLite DB and artifact store, first with ``SKILLMATCH_EXECUTOR``
``inprocess`` (the runs one after another), then ``ray`` on a local cluster of ``--cpus`` CPUs
(``ray start --head``, started once, not timed in the sweep) with one CPU per run. Reported
per mode: the job's wall time (claim to result), each run's own time (training, dynamics fit, writing the
library) where it ran, and for Ray where the rest goes: from the job's start to each task's
first report (Ray worker start and imports); the rest is registration and transfer. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from service.config import Settings
from service.db import migrate
from service.jobs import queue
from service.jobs.reads import get_job
from service.jobs.worker import Worker
from service.raycluster import start_local_cluster
from service.state import ServiceState


def run_sweep(executor: str, seeds: int, steps: int, workdir: Path) -> dict[str, Any]:
    settings = Settings(
        data_dir=workdir, register_default=False, warm_contexts=False, executor=executor
    )
    state = ServiceState.create(settings)
    migrate.upgrade(state.engine)
    params = {
        "env": "planar",
        "steps": steps,
        "seeds": list(range(seeds)),
        "library": "bench-sweep",
        "resources": {"num_cpus": 1},
    }
    with state.sessions() as s:
        job, _ = queue.submit(
            s, kind="pretrain", params=params, max_attempts=1, body_hash="b", scope="b", key=None
        )
        job_id = job.id
    t0, t0_unix = time.perf_counter(), time.time()
    outcome = Worker(state, f"bench-{executor}").run_once()
    wall = time.perf_counter() - t0
    with state.sessions() as s:
        row = get_job(s, job_id)
        result = row.result or {}
    state.close()
    if outcome != "succeeded":
        raise SystemExit(f"{executor}: the sweep ended {outcome}: {result}")
    train = [float(m["run_s"]) for m in result["members"]]
    out: dict[str, Any] = {
        "wall_s": round(wall, 1),
        "run_s": [round(t, 1) for t in train],
        "run_s_sum": round(sum(train), 1),
    }
    if executor == "inprocess":
        out["outside_runs_s"] = round(wall - sum(train), 1)  # claim, registration
    else:
        starts = sorted(float(m["node"]["started_unix"]) - t0_unix for m in result["members"])
        ends = [
            float(m["node"]["started_unix"]) - t0_unix + t
            for m, t in zip(result["members"], train, strict=True)
        ]
        out["task_start_s"] = [round(t, 1) for t in starts]  # since the claim: worker start-up
        out["after_last_run_s"] = round(wall - max(ends), 1)  # transfer, registration
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--cpus", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    t0 = time.perf_counter()
    cluster = start_local_cluster(num_cpus=args.cpus)
    cluster_start = time.perf_counter() - t0
    os.environ.update(cluster.env)
    rounds: dict[str, list[dict[str, Any]]] = {"inprocess": [], "ray": []}
    try:
        for _ in range(args.rounds):
            for executor in rounds:
                with tempfile.TemporaryDirectory(prefix=f"sweep-{executor}-") as d:
                    rounds[executor].append(run_sweep(executor, args.seeds, args.steps, Path(d)))
    finally:
        import ray

        ray.shutdown()  # this process was the Ray executor's driver
        cluster.stop()
    walls = {k: statistics.median(r["wall_s"] for r in v) for k, v in rounds.items()}
    print(
        json.dumps(
            {
                "bench": "ray_sweep",
                "seeds": args.seeds,
                "steps": args.steps,
                "ray_cpus": args.cpus,
                "cpu_count": os.cpu_count(),
                "ray_cluster_start_s": round(cluster_start, 1),
                "rounds": rounds,
                "wall_s_median": walls,
                "speedup_ray_vs_inprocess": round(walls["inprocess"] / walls["ray"], 2),
                "loadavg_1m": round(os.getloadavg()[0], 2),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
