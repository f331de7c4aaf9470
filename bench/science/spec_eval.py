"""Benchmark: evaluating compiled reward expressions on an EPIC-sized batch.

EPIC evaluates the task reward on N * (2M + 1) transition pairs per request; with
N = M = 1024 that is B = 1024 * 2049 rows. Single-threaded, median of >= 20 runs.
Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch

from trainer.spec import compile_expression

FETCH_OBS = {"grip": 3, "grip_vel": 3, "block": 3, "block_rel": 3}

#: name -> (expression, schema). "fetch" uses the full 12-wide Fetch-like observation;
#: "fetch_reach_matching" the schema EPIC samples in for Fetch Reach (the discriminator's
#: input, gripper xyz), which is what matching actually evaluates.
CASES = {
    "planar": ("-dist(pos, [50, -30])", {"pos": 2}),
    "fetch": ("-dist(block, [1.3, 0.75, 0.42])", FETCH_OBS),
    "fetch_reach_matching": ("-dist(grip, [1.3, 0.75, 0.55])", {"grip": 3}),
    "fetch_rich": (
        "-dist(block, [1.3, 0.75, 0.42]) - 0.5 * dist(grip, block) + within(block, [1.3, 0.75, 0.42], 0.05)",
        FETCH_OBS,
    ),
}


def time_case(expr: str, schema: dict[str, int], batch: int, repeats: int) -> dict[str, float]:
    reward = compile_expression(expr, schema)
    gen = torch.Generator().manual_seed(0)
    dim = sum(schema.values())
    s = torch.rand(batch, dim, generator=gen) * 256 - 128
    s_next = torch.rand(batch, dim, generator=gen) * 256 - 128
    for _ in range(3):  # warm-up (constant caches, allocator)
        reward(s, s_next)
    times = []
    with torch.inference_mode():
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = reward(s, s_next)
            times.append((time.perf_counter() - t0) * 1000)
    assert out.shape == (batch,)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1024, help="Pearson pairs N (and canonical M)")
    ap.add_argument("--repeats", type=int, default=25)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    batch = args.n * (2 * args.n + 1)
    results = {name: time_case(e, sch, batch, args.repeats) for name, (e, sch) in CASES.items()}
    line = {
        "bench": "spec_eval",
        "batch": batch,
        "median_ms": results["planar"]["median_ms"],
        "expr": CASES["planar"][0],
        "threads": args.threads,
        "repeats": args.repeats,
        "dtype": "float32",
        "target_ms": 20.0,
        **{f"{k}_{m}": round(v, 3) for k, r in results.items() for m, v in r.items()},
        "exprs": {k: e for k, (e, _) in CASES.items()},
        "torch": torch.__version__,
    }
    print(json.dumps(line))


if __name__ == "__main__":
    main()
