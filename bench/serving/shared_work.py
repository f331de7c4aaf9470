"""What batching can share of an EPIC selection: each part's CPU per request, alone and in
batches of B, in-process on one thread, and the on/off ratio that this allows.

    python -m bench.serving.shared_work [--batches 1 4 8 16] [--repeats 15]

On the shipped planar library's recommended context, with new goal tasks: the task's own
canonicalisation (every request pays it), the CEM search (``select_cem_batch`` of B searches in
lock step, as the service's batches run them) and the pick's imagined view (the rollout of B
picks as one, ``Imagination``). Each figure is the median thread CPU of --repeats runs, divided
by B. ``ratio_bound`` is what batching could give if a request cost nothing else (no HTTP, no
database): (canonicalisation + search alone + view alone) / (canonicalisation + search and view
per request in a batch of B). A server's own per-request work (HTTP, ORM, JSON) only lowers it.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch

from bench import support
from trainer.common.losses import scorer_of
from trainer.selection.imagined_metric import imagination
from trainer.selection.search import select_cem_batch


def cpu_ms(fn: Callable[[], Any], repeats: int) -> float:
    """Median thread CPU of ``fn()`` in ms, after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 8, 16])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    batches = sorted({1, *args.batches})  # B = 1 is the "alone" every ratio divides by
    torch.set_num_threads(1)  # as the service runs (SKILLMATCH_TORCH_THREADS)
    lib, matching, tasks = support.planar_goal_tasks(batches[-1])
    rewards = [task.segments[0].reward for task in tasks]
    losses = [matching.loss_fn(r, "epic") for r in rewards]
    scorer = scorer_of(losses[0])
    assert scorer is not None, "the EPIC loss of a CIC library scores in batches"
    d = lib.discriminator.skill_dim
    low, high = lib.support
    imag = imagination(lib)
    steps = [lib.env.horizon]
    unit = torch.rand(batches[-1], 1, d, generator=torch.Generator().manual_seed(0))
    picks = low + (high - low) * unit  # within the skill support

    canonicalisation = cpu_ms(lambda: matching.loss_fn(rewards[0], "epic"), args.repeats)
    by_batch: dict[str, dict[str, float]] = {}
    for b in batches:
        problems = [(losses[i], i) for i in range(b)]
        search = cpu_ms(
            lambda p=problems: select_cem_batch(p, scorer.score_many, d, low, high), args.repeats
        )
        view = cpu_ms(lambda z=picks[:b]: imag.trajectories(None, z, steps), args.repeats)
        by_batch[str(b)] = {"search_ms": round(search / b, 2), "view_ms": round(view / b, 2)}
    alone = by_batch["1"]
    result: dict[str, Any] = {
        "bench": "shared_work",
        "library": "planar (shipped)",
        "canonicalisation_ms": round(canonicalisation, 2),
        "per_request": by_batch,
        "ratio_bound": {
            b: round(
                (canonicalisation + alone["search_ms"] + alone["view_ms"])
                / (canonicalisation + parts["search_ms"] + parts["view_ms"]),
                2,
            )
            for b, parts in by_batch.items()
        },
        "repeats": args.repeats,
        "cpu_count": os.cpu_count(),
        "loadavg_1m": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
