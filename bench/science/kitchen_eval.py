"""Zero-shot table on Franka Kitchen: one JSON line per (library, task) + a summary line.

    python -m bench.science.kitchen_eval runs/kitchen/obj-s0 runs/kitchen/obj-s1 runs/kitchen/obj-s2
    python -m bench.science.kitchen_eval --tasks dev runs/kitchen/obj-s0 ...   # the dev tasks
    python -m bench.science.kitchen_eval --summarize eval-s0.jsonl ...          # lines -> summary

The evaluation tasks are the paper's four (``trainer.evaluation.goals.KITCHEN_HELD_OUT_TASKS``,
FrankaKitchen's own sparse completion rewards); a return is the number of the episode's 100
steps spent with the task done. The dev tasks (``KITCHEN_DEV_TASKS``: other targets over the
same features, fixed before any library was trained) are the only ones design choices may look
at.

The summary is, per task and method, mean ± standard error over libraries (pretraining seeds)
of each library's mean return over selection seeds, and the env steps each method used; the
normalised score (100 × (R - R_random) / (R_oracle - R_random)) beside it where the oracle sweep
found any return at all.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from typing import Any

import torch

from bench.support import FETCH_METHODS, mean_se, read_lines
from trainer.evaluation.goals import KITCHEN_DEV_TASKS, KITCHEN_HELD_OUT_TASKS
from trainer.evaluation.harness import TrajectoryCache, evaluate_task
from trainer.library.format import load_library
from trainer.spec import compile_task, parse_task

# Fetch's columns without random search (CEM and GD are the paper's Kitchen rows), and the
# pessimistic imagined metric tried on Kitchen (docs/decisions.md).
METHODS = (*(m for m in FETCH_METHODS if m != "irm_random"), "imagined_min")
# The candidates for "best zero-sample". Not imagined_min: it lost on the dev tasks, so it is
# reported beside them and never picked as the best after the evaluation tasks are seen.
ZERO_SAMPLE = ("default", "irm_cem", "irm_gd", "imagined", "epic+imagined", "relabel")


def summarize(lines: list[dict]) -> dict:
    """Per task: mean ± SE over libraries of per-library mean returns (and normalised scores)."""
    out: dict[str, Any] = {"bench": "kitchen_eval", "tasks": {}}
    libraries = sorted({x["library"] for x in lines})
    for task in dict.fromkeys(x["task"] for x in lines):
        rows = [x for x in lines if x["task"] == task]
        methods = [m for m in METHODS if m in rows[0]["return_mean"]]
        ret = {m: mean_se([x["return_mean"][m] for x in rows]) for m in methods}
        norm_rows = [x for x in rows if x["gap"] > 0]
        norm = {
            m: mean_se([x["normalized"][m] for x in norm_rows]) if norm_rows else None
            for m in methods
        }
        zero = [m for m in methods if m in ZERO_SAMPLE]
        best = max(zero, key=lambda m: ret[m][0]) if zero else None
        out["tasks"][task] = {
            "return": {m: [round(v, 1) for v in ret[m]] for m in methods},
            "normalized": {
                m: None if v is None else [round(x, 1) for x in v] for m, v in norm.items()
            },
            "oracle_return": mean_se([x["oracle_return"] for x in rows])[0],
            # What the Random column estimates from 3 picks a library: a uniform skill's expected
            # return, here the mean of the 200-skill sweep.
            "random_expected": [round(v, 2) for v in mean_se([x["random_return"] for x in rows])],
            "env_steps": {m: max(x["env_steps"][m] for x in rows) for m in methods},
            "best_zero_sample": best,
            # Ties at 0 are not wins: where no method solved the task, the answer is None.
            "best_zero_sample_ge_env_rollout": None
            if best is None or "env_rollout" not in ret or max(ret[m][0] for m in methods) == 0
            else ret[best][0] >= ret["env_rollout"][0],
            "solved_by": [m for m in methods if ret[m][0] > 0],
        }
    out["libraries"] = libraries
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="*")
    ap.add_argument("--summarize", nargs="+", default=None, metavar="JSONL")
    ap.add_argument("--tasks", choices=["dev", "eval"], default="eval")
    ap.add_argument("--only", default=None, help="comma-separated task names")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.summarize:
        lines = read_lines(args.summarize, '"return_mean"')
        print(json.dumps(summarize(lines)))
        return
    if not args.libraries:
        ap.error("give libraries (or --summarize)")
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    tasks = KITCHEN_HELD_OUT_TASKS if args.tasks == "eval" else KITCHEN_DEV_TASKS
    if args.only:
        tasks = {k: tasks[k] for k in args.only.split(",")}
    lines: list[dict] = []
    t0 = time.perf_counter()
    for path in args.libraries:
        lib = load_library(path)
        if lib.env.name != "franka_kitchen":
            raise SystemExit(f"{path} is a {lib.env.name} library, not franka_kitchen")
        cache = TrajectoryCache(lib)  # rollouts shared by the tasks of one library
        for name, spec in tasks.items():
            task = compile_task(parse_task(spec), lib.env.matching_schema)
            res = evaluate_task(lib, task, methods, seeds=args.seeds, cache=cache)
            per = res["methods"]
            line = {
                "library": path,
                "task": name,
                "oracle_return": res["oracle"]["return"],
                "random_return": round(res["random_return"], 3),
                "gap": round(res["gap"], 4),
                "spearman": None if math.isnan(res["spearman"]) else round(res["spearman"], 3),
                "default_metric": res["default_metric"]["metric"],
                "rollouts_so_far": cache.rollouts,
                "return_mean": {m: round(per[m]["return_mean"], 3) for m in methods},
                "returns": {m: per[m]["returns"] for m in methods},
                "normalized": {m: round(per[m]["normalized"], 2) for m in methods},
                "env_steps": {m: per[m]["env_steps"] for m in methods},
                "skills": {m: per[m]["skills"] for m in methods},
                "elapsed_s": round(time.perf_counter() - t0, 1),
            }
            lines.append(line)
            print(json.dumps(line), flush=True)
    summary = summarize(lines)
    summary.update(seeds=args.seeds, wall_s=round(time.perf_counter() - t0, 1))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
