"""The paper's Table 3 on our libraries: long-horizon Fetch tasks (trainer.evaluation.long_horizon).

    python -m bench.science.fetch_seq_eval --tasks reach_seq_easy,reach_seq_hard LIB [LIB ...]
    python -m bench.science.fetch_seq_eval --tasks barrier_easy,barrier_hard,tunnel_easy,tunnel_hard LIB
    python -m bench.science.fetch_seq_eval --summarize results/*.jsonl

One JSON line per (library, task): every method's mean return over --seeds selection seeds,
its normalised score 100 (R - R_random) / (R_oracle - R_random), env steps per selection, and
the random floor and the oracle (a greedy env search with --oracle candidates per segment).
``--summarize`` prints the Markdown table: per task and method, the mean ± standard error
over libraries (pretraining seeds).
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
from collections import defaultdict
from pathlib import Path

import torch

from trainer.evaluation.long_horizon import SEQUENCE_METHODS, evaluate_sequence_task
from trainer.evaluation.seq_tasks import TASKS
from trainer.library.format import load_library

METHODS = SEQUENCE_METHODS


def summarize(paths: list[str]) -> None:
    rows: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    steps: dict[tuple[str, str], int] = {}
    libraries: dict[str, set[str]] = defaultdict(set)
    for path in paths:  # lines of one (library, task) in several files add their methods
        for line in Path(path).read_text().splitlines():
            r = json.loads(line)
            libraries[r["task"]].add(r["library"])
            for m, v in r["methods"].items():
                rows[r["task"]][m].append(v["normalized"])
                steps[r["task"], m] = v["env_steps"]
    print("| task | " + " | ".join(METHODS) + " | libraries |")
    print("| --- | " + " | ".join("---" for _ in METHODS) + " | --- |")
    for task in TASKS:
        if task not in rows:
            continue
        cells = []
        for m in METHODS:
            xs = rows[task][m]
            if not xs:
                cells.append("—")
                continue
            se = statistics.stdev(xs) / len(xs) ** 0.5 if len(xs) > 1 else 0.0
            cells.append(f"{statistics.mean(xs):.1f} ± {se:.1f} ({steps[task, m]})")
        print(f"| {task} | " + " | ".join(cells) + f" | {len(libraries[task])} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("libraries", nargs="*")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--random", type=int, default=20, help="random sequences for the floor")
    ap.add_argument("--oracle", type=int, default=20, help="candidates per segment (oracle)")
    ap.add_argument("--hrl-episodes", type=int, default=40, help="the HRL manager's budget")
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument(
        "--floor-from",
        default=None,
        help="a JSONL of an earlier run of these libraries: its random floor and oracle are "
        "reused (both deterministic), so only --methods run",
    )
    ap.add_argument("--summarize", nargs="+")
    args = ap.parse_args()
    if args.summarize:
        summarize(args.summarize)
        return
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    methods = tuple(args.methods.split(","))
    floors = {}
    if args.floor_from:
        for line in Path(args.floor_from).read_text().splitlines():
            r = json.loads(line)
            floors[r["library"], r["task"]] = (r["random_return"], r["oracle_return"])
    for path in args.libraries:
        lib = load_library(path)
        for name in args.tasks.split(","):
            task = TASKS[name]
            if task.env != lib.env.name:
                raise SystemExit(f"{name} needs a {task.env} library, {path} is {lib.env.name}")
            res = evaluate_sequence_task(
                lib,
                task,
                seeds=args.seeds,
                random_sequences=args.random,
                oracle_per_segment=args.oracle,
                methods=methods,
                hrl_episodes=args.hrl_episodes,
                floor=floors[path, name] if args.floor_from else None,
            )
            print(json.dumps({"bench": "fetch_seq_eval", "library": path, **res}), flush=True)


if __name__ == "__main__":
    main()
