"""Dynamic batching in-process: T threads selecting new tasks at once, without and with a hub.

    python -m bench.serving.select_batching [--threads 16] [--per-thread 10] [--metric epic]

The service's selection calls (``trainer.selection.matching.select_for_task``) on the shipped planar
library's recommended context, with no HTTP or database around them, so the figures isolate
what batching (``trainer.runtime.batching``) changes: each of --threads threads runs --per-thread
selections of goal tasks nobody sent before, first with no hub (every request alone), then in
a ``Hub`` session as the service runs them. Prints one JSON line: selections per second, the
process CPU per selection, the batch sizes by kind, and how many of the first --threads tasks
got the very candidate they get when selected alone.
"""

from __future__ import annotations

import argparse
import json
import os
import threading
import time
from dataclasses import asdict
from typing import Any

import torch

from bench import support
from trainer.runtime.batching import Hub
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.result import TaskSelection


def run(
    matching: Matching, tasks: list[Any], threads: int, metric: str, hub: Hub | None
) -> tuple[list[TaskSelection], float, float]:
    out: list[Any] = [None] * len(tasks)

    def work(i: int) -> None:
        for j in range(i, len(tasks), threads):
            if hub is None:
                out[j] = select_for_task(matching, tasks[j], "cem", 0, metric)
            else:
                with hub.session():
                    out[j] = select_for_task(matching, tasks[j], "cem", 0, metric)

    t0, c0 = time.perf_counter(), time.process_time()
    pool = [threading.Thread(target=work, args=(i,)) for i in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--threads", type=int, default=16)
    ap.add_argument("--per-thread", type=int, default=10)
    ap.add_argument("--metric", default="epic")
    ap.add_argument("--window-ms", type=float, default=2.0)
    args = ap.parse_args()
    torch.set_num_threads(1)  # as the service runs (SKILLMATCH_TORCH_THREADS)
    _, matching, tasks = support.planar_goal_tasks(args.threads * args.per_thread)
    alone = [select_for_task(matching, t, "cem", 0, args.metric) for t in tasks[: args.threads]]
    result: dict[str, Any] = {"bench": "select_batching", "metric": args.metric}
    result.update(threads=args.threads, selections=len(tasks), cpu_count=os.cpu_count())
    cores = os.cpu_count() or 1
    modes: list[tuple[str, Hub | None, int]] = [
        ("off", None, args.threads),
        ("off_one_thread_per_core", None, cores),  # how the service runs with batching off
        ("on", Hub(args.window_ms / 1e3, 16, max_running=1), args.threads),
    ]
    for name, hub, threads in modes:
        picks, wall, cpu = run(matching, tasks, threads, args.metric, hub)
        result[name] = {
            "threads": threads,
            "selections_per_s": round(len(tasks) / wall, 1),
            "cpu_per_selection_ms": round(1e3 * cpu / len(tasks), 2),
            # the same candidate picked as alone (batching rounds, and may flip a near-tie)
            "picks_equal_to_alone": sum(
                p.segments[0].skill == a.segments[0].skill
                for p, a in zip(picks, alone, strict=False)
            ),
            "batches": {k: asdict(v) for k, v in hub.by_kind.items()} if hub else None,
        }
    for off in ("off", "off_one_thread_per_core"):
        result[f"ratio_on_vs_{off}"] = round(
            result["on"]["selections_per_s"] / result[off]["selections_per_s"], 2
        )
    result["loadavg_1m"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main()
