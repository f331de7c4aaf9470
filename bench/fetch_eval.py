"""Zero-shot table on Fetch Reach / Fetch Push: one JSON line per (library, goal) + a summary.

    python bench/fetch_eval.py --task reach runs/fetch/reach-cic-s0 runs/fetch/reach-cic-s1 ...
    python bench/fetch_eval.py --task push runs/fetch/push-cic-s0 ...

Goals were fixed before any library was trained and are never used to choose anything.
Reach: the paper's 4 reference goals clipped to the workspace box of ``fetch_reach`` (what the
arm reaches above the table) plus 4 of ours inside it. Push: 4 block goals on the table.
The summary is mean ± standard error over libraries (pretraining seeds) of each library's mean
normalised score (over goals and selection seeds), and the env steps each method used.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import time

import torch

from trainer.evaluate import TrajectoryCache, evaluate_task
from trainer.library import load_library
from trainer.spec import compile_task, parse_task

REACH_REFERENCE = [(1.0, 1.2, 1.0), (0.0, 0.0, 0.5), (1.5, 0.3, 0.45), (1.0, 1.0, 0.5)]
REACH_OURS = [(1.2, 0.6, 0.6), (1.5, 0.9, 0.8), (1.1, 1.0, 0.45), (1.6, 0.5, 0.7)]
PUSH_GOALS = [(1.2, 0.55), (1.4, 0.55), (1.2, 0.9), (1.42, 0.88)]
TASKS = {"reach": ("grip", "fetch_reach"), "push": ("block_xy", "fetch_push")}
METHODS = ("irm_cem", "irm_gd", "irm_random", "env_rollout", "env_cem", "grid", "relabel",
           "random")


def goals_for(task: str, low: torch.Tensor, high: torch.Tensor) -> list[list[float]]:
    if task == "push":
        return [list(g) for g in PUSH_GOALS]
    clipped = [torch.maximum(torch.minimum(torch.tensor(g), high), low).tolist()
               for g in REACH_REFERENCE]
    return [[round(x, 3) for x in g] for g in clipped] + [list(g) for g in REACH_OURS]


def mean_se(xs: list[float]) -> tuple[float, float]:
    if len(xs) < 2:
        return xs[0], 0.0
    return statistics.mean(xs), statistics.stdev(xs) / math.sqrt(len(xs))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="+")
    ap.add_argument("--task", choices=sorted(TASKS), required=True)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    feature, env_name = TASKS[args.task]
    per_lib: dict[str, list[float]] = {m: [] for m in methods}
    raw: dict[str, list[float]] = {m: [] for m in methods}
    env_steps: dict[str, int] = {}
    spear: list[float] = []
    gaps: list[float] = []
    goals: list[list[float]] = []
    t0 = time.perf_counter()
    for path in args.libraries:
        lib = load_library(path)
        if lib.env.name != env_name:
            raise SystemExit(f"{path} is a {lib.env.name} library, not {env_name}")
        goals = goals_for(args.task, *lib.env.disc_bounds())
        cache = TrajectoryCache(lib)
        scores: dict[str, list[float]] = {m: [] for m in methods}
        for goal in goals:
            task = compile_task(parse_task({"goal": {"feature": feature, "target": goal}}),
                                lib.env.matching_schema)
            res = evaluate_task(lib, task, methods, seeds=args.seeds, cache=cache)
            for m in methods:
                scores[m].append(res["methods"][m]["normalized"])
                raw[m].append(res["methods"][m]["return_mean"])
                env_steps[m] = max(env_steps.get(m, 0), res["methods"][m]["env_steps"])
            spear.append(res["spearman"])
            gaps.append(res["gap"])
            print(json.dumps({"library": path, "algo": lib.algo, "goal": goal,
                              "gap": round(res["gap"], 3), "spearman": round(res["spearman"], 3),
                              "rollouts_so_far": cache.rollouts,
                              **{m: round(res["methods"][m]["normalized"], 1) for m in methods}}),
                  flush=True)
        for m in methods:
            per_lib[m].append(statistics.mean(scores[m]))
    summary = {
        "bench": "fetch_eval", "task": args.task, "libraries": args.libraries, "goals": goals,
        "seeds": args.seeds,
        "normalized": {m: [round(x, 1) for x in mean_se(v)] for m, v in per_lib.items()},
        "per_library": {m: [round(x, 1) for x in v] for m, v in per_lib.items()},
        "return_mean": {m: round(statistics.mean(v), 3) for m, v in raw.items()},
        "env_steps": env_steps,
        "spearman_mean": round(statistics.mean(spear), 3),
        "gap_median": round(statistics.median(gaps), 3),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
