"""Zero-shot table on Fetch Reach / Fetch Push: one JSON line per (library, goal) + a summary.

    python bench/fetch_eval.py --task reach runs/fetch/reach-cic-s0 runs/fetch/reach-cic-s1 ...
    python bench/fetch_eval.py --task push runs/fetch/push-cic-s0 ...
    python bench/fetch_eval.py --summarize eval-s0.jsonl eval-s1.jsonl ...   # lines -> summary

Evaluation goals (the default, ``--goals eval``) were fixed before any library was trained and
are never used to choose anything; ``--goals dev`` runs 4 other goals per task, the only ones
design choices (the metric a library recommends) were made on. Reach: the paper's 4 reference goals clipped to the workspace box of ``fetch_reach`` (what the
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
from pathlib import Path

import torch

from trainer.evaluation.harness import TrajectoryCache, evaluate_task
from trainer.library.format import load_library
from trainer.spec import compile_task, parse_task

REACH_REFERENCE = [(1.0, 1.2, 1.0), (0.0, 0.0, 0.5), (1.5, 0.3, 0.45), (1.0, 1.0, 0.5)]
REACH_OURS = [(1.2, 0.6, 0.6), (1.5, 0.9, 0.8), (1.1, 1.0, 0.45), (1.6, 0.5, 0.7)]
PUSH_GOALS = [(1.2, 0.55), (1.4, 0.55), (1.2, 0.9), (1.42, 0.88)]
# Dev goals, for design choices (the recommended metric per env family): fixed before the
# format-2 libraries were trained, inside the same boxes, none equal to an evaluation goal.
REACH_DEV = [(1.3, 0.75, 0.55), (1.05, 0.45, 0.8), (1.55, 1.05, 0.6), (1.25, 0.95, 0.95)]
PUSH_DEV = [(1.3, 0.7), (1.25, 0.8), (1.38, 0.65), (1.32, 0.95)]
TASKS = {"reach": ("grip", "fetch_reach"), "push": ("block_xy", "fetch_push")}
METHODS = (
    "default",
    "irm_cem",
    "irm_gd",
    "irm_random",
    "imagined",
    "epic+imagined",
    "env_rollout",
    "env_cem",
    "grid",
    "relabel",
    "random",
)


def goals_for(
    task: str, low: torch.Tensor, high: torch.Tensor, dev: bool = False
) -> list[list[float]]:
    if dev:
        return [list(g) for g in (PUSH_DEV if task == "push" else REACH_DEV)]
    if task == "push":
        return [list(g) for g in PUSH_GOALS]
    clipped = [
        torch.maximum(torch.minimum(torch.tensor(g), high), low).tolist() for g in REACH_REFERENCE
    ]
    return [[round(x, 3) for x in g] for g in clipped] + [list(g) for g in REACH_OURS]


def mean_se(xs: list[float]) -> tuple[float, float]:
    if len(xs) < 2:
        return xs[0], 0.0
    return statistics.mean(xs), statistics.stdev(xs) / math.sqrt(len(xs))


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


def read_lines(files: list[str], marker: str) -> list[dict]:
    """The JSON lines of earlier runs' outputs that contain ``marker`` (per-goal lines)."""
    return [json.loads(x) for f in files for x in Path(f).read_text().splitlines() if marker in x]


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
        goals = goals_for(args.task, *lib.env.disc_bounds(), dev=args.goals == "dev")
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
