"""Zero-shot evaluation of planar libraries on goal sets: one JSON line per library + a summary.

    python -m bench.science.planar_eval --goals dev runs/step-s0 runs/step-s1 ...
    python -m bench.science.planar_eval --goals eval trainer/assets/libraries/planar-cic-*

``dev`` goals are for design decisions (pair mode, sampling); ``eval`` goals (the 4 corners and
the 4 edge midpoints at ±100) are the acceptance set and are never used to choose anything. Both
are the protocol's (``trainer.evaluation.goals``: ``PLANAR_DEV_GOALS``, ``PLANAR_HELD_OUT_GOALS``).
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics

import torch

from trainer.evaluation.goals import PLANAR_DEV_GOALS, PLANAR_HELD_OUT_GOALS
from trainer.evaluation.harness import DEFAULT_METHODS, evaluate_task
from trainer.library.format import load_library
from trainer.spec import compile_task, parse_task

GOALS = {"eval": PLANAR_HELD_OUT_GOALS, "dev": PLANAR_DEV_GOALS}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("libraries", nargs="+")
    ap.add_argument("--goals", choices=sorted(GOALS), default="dev")
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--sampling", default=None, help="JSON overrides of the library's sampling")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(args.threads)
    methods = args.methods.split(",")
    sampling = json.loads(args.sampling) if args.sampling else None
    table: dict[str, list[float]] = {m: [] for m in methods}
    spear: list[float] = []
    spear_imagined: list[float] = []
    gaps: list[float] = []
    for path in args.libraries:
        lib = load_library(path)
        for gx, gy in GOALS[args.goals]:
            task = compile_task(
                parse_task({"goal": {"feature": "pos", "target": [gx, gy]}}),
                lib.env.matching_schema,
            )
            res = evaluate_task(lib, task, methods, seeds=args.seeds, sampling=sampling)
            for m in methods:
                table[m].append(res["methods"][m]["normalized"])
            spear.append(res["spearman"])
            gaps.append(res["gap"])
            # Libraries with a dynamics model also rank skills by their imagined return.
            imagined = res.get("spearman_imagined")
            extra = {} if imagined is None else {"spearman_imagined": round(imagined, 3)}
            if imagined is not None:
                spear_imagined.append(imagined)
            print(
                json.dumps(
                    {
                        "library": path,
                        "goal": [gx, gy],
                        "gap": round(res["gap"], 1),
                        "spearman": round(res["spearman"], 3),
                        **extra,
                        **{m: round(res["methods"][m]["normalized"], 1) for m in methods},
                    }
                ),
                flush=True,
            )
    summary = {
        "bench": "planar_eval",
        "goals": args.goals,
        "libraries": args.libraries,
        "sampling": sampling,
        "seeds": args.seeds,
        "normalized_mean": {m: round(statistics.mean(v), 1) for m, v in table.items()},
        "spearman_mean": round(statistics.mean(spear), 3),
        "gap_median": round(statistics.median(gaps), 1),
    }
    if spear_imagined:
        summary["spearman_imagined_mean"] = round(statistics.mean(spear_imagined), 3)
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
