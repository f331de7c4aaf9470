"""Zero-shot table on Fetch Reach / Fetch Push: one JSON line per (library, goal) + a summary.

    python -m bench.science.fetch_eval --task reach runs/fetch/reach-cic-s0 runs/fetch/reach-cic-s1 ...
    python -m bench.science.fetch_eval --task push runs/fetch/push-cic-s0 ...
    python -m bench.science.fetch_eval --summarize eval-s0.jsonl eval-s1.jsonl ...   # lines -> summary

Evaluation goals (the default, ``--goals eval``) were fixed before any library was trained and
are never used to choose anything; ``--goals dev`` runs 4 other goals per task, the only ones
design choices (the metric a library recommends) were made on. Reach: the paper's 4 reference
goals clipped to the workspace box of ``fetch_reach`` (what the arm reaches above the table)
plus 4 of ours inside it. Push: 4 block goals on the table. Both sets are the protocol's
(``trainer.evaluation.goals``: ``FETCH_REACH_*_GOALS``, ``FETCH_PUSH_*_GOALS``).
The summary is mean ± standard error over libraries (pretraining seeds) of each library's mean
normalised score (over goals and selection seeds), and the env steps each method used.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import time

import torch

from bench.support import FETCH_METHODS as METHODS
from bench.support import mean_se, read_lines
from trainer.evaluation.goals import (
    FETCH_PUSH_DEV_GOALS,
    FETCH_PUSH_HELD_OUT_GOALS,
    FETCH_REACH_DEV_GOALS,
    FETCH_REACH_HELD_OUT_GOALS,
)
from trainer.evaluation.harness import TrajectoryCache, evaluate_task
from trainer.library.format import load_library
from trainer.spec import compile_task, parse_task

TASKS = {"reach": ("grip", "fetch_reach"), "push": ("block_xy", "fetch_push")}
GOALS = {
    ("reach", "eval"): FETCH_REACH_HELD_OUT_GOALS,
    ("reach", "dev"): FETCH_REACH_DEV_GOALS,
    ("push", "eval"): FETCH_PUSH_HELD_OUT_GOALS,
    ("push", "dev"): FETCH_PUSH_DEV_GOALS,
}


def summarize(lines: list[dict]) -> dict:
    """The summary of per-(library, goal) lines: mean ± SE over libraries of per-library means."""
    methods = [m for m in METHODS if m in lines[0]["normalized"]]
    by_lib: dict[str, list[dict]] = {}
    for line in lines:
        by_lib.setdefault(line["library"], []).append(line)
    per_lib = {
        m: [statistics.mean(x["normalized"][m] for x in ls) for ls in by_lib.values()]
        for m in methods
    }
    return {
        "bench": "fetch_eval",
        "libraries": list(by_lib),
        "goals": [x["goal"] for x in lines if x["library"] == lines[0]["library"]],
        "algo": sorted({x["algo"] for x in lines}),
        "normalized": {m: [round(v, 1) for v in mean_se(per_lib[m])] for m in methods},
        "per_library": {m: [round(v, 1) for v in per_lib[m]] for m in methods},
        "return_mean": {
            m: round(statistics.mean(x["return_mean"][m] for x in lines), 3) for m in methods
        },
        "env_steps": {m: max(x["env_steps"][m] for x in lines) for m in methods},
        "spearman_mean": round(statistics.mean(x["spearman"] for x in lines), 3),
        "spearman_imagined_mean": _mean_or_none([x.get("spearman_imagined") for x in lines]),
        "gap_median": round(statistics.median(x["gap"] for x in lines), 3),
    }


def _mean_or_none(xs: list[float | None]) -> float | None:
    got = [x for x in xs if x is not None]
    return round(statistics.mean(got), 3) if got else None


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="*")
    ap.add_argument(
        "--summarize",
        nargs="+",
        default=None,
        metavar="JSONL",
        help="summarise per-goal lines written by earlier runs instead",
    )
    ap.add_argument("--task", choices=sorted(TASKS))
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--goals", choices=["dev", "eval"], default="eval")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if args.summarize:
        lines = [x for x in read_lines(args.summarize, '"normalized"') if "bench" not in x]
        print(json.dumps(summarize(lines)))
        return
    if not args.task or not args.libraries:
        ap.error("give --task and libraries (or --summarize)")
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    feature, env_name = TASKS[args.task]
    lines: list[dict] = []
    t0 = time.perf_counter()
    for path in args.libraries:
        lib = load_library(path)
        if lib.env.name != env_name:
            raise SystemExit(f"{path} is a {lib.env.name} library, not {env_name}")
        goals = [list(g) for g in GOALS[args.task, args.goals]]
        cache = TrajectoryCache(lib)
        for goal in goals:
            task = compile_task(
                parse_task({"goal": {"feature": feature, "target": goal}}), lib.env.matching_schema
            )
            res = evaluate_task(lib, task, methods, seeds=args.seeds, cache=cache)
            line = {
                "library": path,
                "algo": lib.algo,
                "task": args.task,
                "goal": goal,
                "gap": round(res["gap"], 4),
                "spearman": round(res["spearman"], 3),
                "spearman_imagined": None
                if res["spearman_imagined"] is None
                else round(res["spearman_imagined"], 3),
                "default_metric": res["default_metric"]["metric"],
                "rollouts_so_far": cache.rollouts,
                "normalized": {m: round(res["methods"][m]["normalized"], 2) for m in methods},
                "return_mean": {m: round(res["methods"][m]["return_mean"], 4) for m in methods},
                "env_steps": {m: res["methods"][m]["env_steps"] for m in methods},
                "skills": {m: res["methods"][m]["skills"] for m in methods},
            }
            lines.append(line)
            print(json.dumps(line), flush=True)
    print(
        json.dumps(
            {
                **summarize(lines),
                "task": args.task,
                "seeds": args.seeds,
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
