"""Finetune the IRM-selected skill vs a random skill, through the jobs API: one JSON line.

    python -m bench.science.finetune_irm_vs_random --library-path runs/step-s0 --steps 50000

Starts a server with its in-process worker (temporary SQLite + artifact store) and the given
library registered as ``planar-default``. For every goal and seed it submits two finetune jobs
with the same budget: ``method: cem`` (IRM picks z*, no env samples) and ``skill: <uniform
random z>`` (seeded). Reports each job's zero-shot return and its return after ``--steps``
finetune env steps (deterministic evaluation episodes), and the means per arm.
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


def start_server(library: Path, workdir: Path) -> devserver.Server:
    env = devserver.environment(
        workdir,
        {
            "SKILLMATCH_AUTO_MIGRATE": "true",
            "SKILLMATCH_WORKER": "true",
            "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(library),
            "OMP_NUM_THREADS": "1",
        },
        unset=("SKILLMATCH_DATABASE_URL", "SKILLMATCH_ARTIFACT_DIR", "SKILLMATCH_TOKENS"),
    )
    return support.start_server(env, workdir)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--library-path", type=Path, default=None, help="default: the shipped planar library"
    )
    ap.add_argument("--goals", default="60,60;-80,40", help="x,y;x,y;...")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--hyperparameters", default="{}", help="JSON FinetuneConfig overrides")
    args = ap.parse_args()
    # SIGTERM: unwind through the finally blocks, so the server and workers are stopped too.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    lib = args.library_path
    if lib is None:
        from trainer.assets import default_library_path

        lib = default_library_path("planar")
    goals = [[float(v) for v in g.split(",")] for g in args.goals.split(";")]
    hp = json.loads(args.hyperparameters)
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="ft-bench-") as tmp:
        server = start_server(lib, Path(tmp))
        try:
            c = httpx.Client(base_url=server.url, timeout=60)
            skill_dim = c.get("/libraries/planar-default/versions/1").json()["skill_dim"]
            jobs = []
            for goal in goals:
                task = {"goal": {"feature": "pos", "target": goal}}
                for seed in range(args.seeds):
                    rng = random.Random(1000 + seed)
                    arms = {
                        "irm_cem": {"method": "cem"},
                        "random": {"skill": [rng.random() for _ in range(skill_dim)]},
                    }
                    for arm, extra in arms.items():
                        body = {
                            "kind": "finetune",
                            "params": {
                                "library": "planar-default",
                                "task": task,
                                "steps": args.steps,
                                "seed": seed,
                                "hyperparameters": hp,
                                **extra,
                            },
                        }
                        r = c.post("/jobs", json=body)
                        r.raise_for_status()
                        jobs.append((goal, seed, arm, r.json()["id"]))
            for goal, seed, arm, job_id in jobs:
                while (j := c.get(f"/jobs/{job_id}").json())["status"] in ("queued", "running"):
                    time.sleep(1.0)
                if j["status"] != "succeeded":
                    raise SystemExit(f"job {job_id} {j['status']}: {j['error']}")
                res = j["result"]
                rows.append(
                    {
                        "goal": goal,
                        "seed": seed,
                        "arm": arm,
                        "skill": [round(x, 3) for x in res["skill"]],
                        "zero_shot": round(res["zero_shot_return"], 1),
                        "final": round(res["final_return"], 1),
                        "curve": [round(p["eval_return"], 1) for p in res["curve"]],
                        "wall_s": res["wall_s"],
                    }
                )
                print(json.dumps(rows[-1]), file=sys.stderr)
        finally:
            server.stop(timeout=120)
    summary: dict[str, Any] = {}
    for arm in ("irm_cem", "random"):
        mine = [r for r in rows if r["arm"] == arm]
        summary[arm] = {
            "zero_shot_mean": round(statistics.mean(r["zero_shot"] for r in mine), 1),
            "final_mean": round(statistics.mean(r["final"] for r in mine), 1),
        }
    per_goal = {}
    for goal in goals:
        key = f"{goal[0]:g},{goal[1]:g}"
        per_goal[key] = {
            arm: {
                "zero_shot": [
                    r["zero_shot"] for r in rows if r["goal"] == goal and r["arm"] == arm
                ],
                "final": [r["final"] for r in rows if r["goal"] == goal and r["arm"] == arm],
            }
            for arm in ("irm_cem", "random")
        }
    print(
        json.dumps(
            {
                "bench": "finetune_irm_vs_random",
                "library": str(lib),
                "steps": args.steps,
                "seeds": args.seeds,
                "hyperparameters": hp,
                "summary": summary,
                "per_goal": per_goal,
                "wall_s": round(time.monotonic() - t0, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
