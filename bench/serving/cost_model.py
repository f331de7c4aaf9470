"""How well the selection cost model (trainer.runtime.cost) predicts what a selection costs.

    python -m bench.serving.cost_model                 # the shipped planar and Fetch Reach libraries
    python -m bench.serving.cost_model --envs planar

In-process, one torch thread. For a fixed list of request shapes (methods, metrics, budgets,
waypoints, the rollout variant, a new sampling seed that needs a context build), estimates the
cost, then runs the selection and times it. Prints one JSON line: per case the estimate, the
measured seconds and their ratio, and the median and range of the ratios. A budget needs the
estimate within a few x; the deadline (trainer.common.cancel) bounds what the estimate misses.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import torch

from trainer.assets import default_library_path
from trainer.epic import SamplingConfig
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import merge_sampling
from trainer.runtime.cost import estimate_selection
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.methods import get_method
from trainer.spec import compile_task
from trainer.spec.ast import node_count

# (name, method, metric, budget, waypoints (0: a goal task), variant, new sampling seed)
CASES: tuple[tuple[str, str, str, dict[str, Any], int, str, bool], ...] = (
    ("cem epic", "cem", "epic", {}, 0, "offline", False),
    ("cem epic 10x5000", "cem", "epic", {"iterations": 10, "samples": 5000}, 0, "offline", False),
    ("random epic 100k", "random", "epic", {"n_candidates": 100_000}, 0, "offline", False),
    ("gd epic 500x8", "gd", "epic", {"steps": 500, "restarts": 8}, 0, "offline", False),
    ("cem imagined", "cem", "imagined", {}, 0, "offline", False),
    ("cem imagined 6x100", "cem", "imagined", {"iterations": 6, "samples": 100}, 0, "", False),
    ("cem epic+imagined", "cem", "epic+imagined", {}, 0, "offline", False),
    ("waypoints 4 epic", "cem", "epic", {}, 4, "offline", False),
    ("waypoints 4 imagined", "cem", "imagined", {}, 4, "offline", False),
    ("waypoints 3 rollout", "cem", "epic", {}, 3, "rollout", False),
    ("new sampling seed", "cem", "epic", {}, 0, "offline", True),
)


def _task(lib: SkillLibrary, waypoints: int) -> dict[str, Any]:
    feature, dim = next(iter(lib.env.matching_schema.items()))
    low, high = lib.env.disc_bounds()
    mid = ((low + high) / 2)[:dim].tolist()

    def goal(i: int) -> dict[str, Any]:
        return {"goal": {"feature": feature, "target": [m * (0.2 + 0.1 * i) for m in mid]}}

    if waypoints == 0:
        return goal(0)
    steps = lib.env.horizon // 2
    return {"waypoints": [{**goal(i), "steps": steps} for i in range(waypoints)]}


def run_case(lib: SkillLibrary, base: Matching, case: tuple[Any, ...]) -> dict[str, Any]:
    name, method, metric, budget, waypoints, variant, new_seed = case
    sampling = base.sampling
    if new_seed:
        sampling = SamplingConfig.from_dict(
            merge_sampling(lib.manifest.get("matching", {}), {"seed": 12345})
        )
    task = compile_task(_task(lib, waypoints), lib.env.matching_schema)
    full = get_method(method).full_budget(metric, budget)
    est = estimate_selection(
        lib,
        method=method,
        metric=metric,
        budget=full,
        segments=[(node_count(s.reward.ast), s.steps) for s in task.segments],
        variant=variant if task.is_sequence else None,
        n_pearson=sampling.n_pearson,
        n_canonical=sampling.n_canonical,
        context_cached=not new_seed,
    )
    t0 = time.perf_counter()
    matching = Matching.build(lib, sampling) if new_seed else base
    select_for_task(matching, task, method, 0, metric, variant or "offline", **budget)
    took = time.perf_counter() - t0
    return {
        "case": name,
        "estimate_s": round(est.seconds, 3),
        "measured_s": round(took, 3),
        "ratio": round(est.seconds / took, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", default="planar,fetch_reach")
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    for env in args.envs.split(","):
        lib = load_library(default_library_path(env))
        sampling = SamplingConfig.from_dict(merge_sampling(lib.manifest.get("matching", {}), {}))
        base = Matching.build(lib, sampling)
        for case in CASES:
            rows.append({"env": env, **run_case(lib, base, case)})
    ratios = [r["ratio"] for r in rows]
    print(
        json.dumps(
            {
                "bench": "cost_model",
                "cases": rows,
                "ratio_median": statistics.median(ratios),
                "ratio_min": min(ratios),
                "ratio_max": max(ratios),
            }
        )
    )


if __name__ == "__main__":
    main()
