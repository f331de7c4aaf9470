"""Batched DADS EPIC scoring against a faithful per-candidate loop.

Prints one JSON line (progress goes to logging, on stderr):
  build_ms                  build DADSMatchingContext (2 N state encodings)
  task_ms                   canonicalise the task reward and build its matcher
  batched_ms                median time to score --candidates candidates (default 1000) at once
  batched_cpu_ms            the same run's process CPU time (less sensitive to a busy machine)
  per_candidate_ms          mean time to score one candidate the reference's way: canonicalise
                            r_int(., ., z) with trainer.epic.canonicalize (full network on all
                            N (2M + 1) pairs), then Pearson
  extrapolated_loop_ms      per_candidate_ms * --candidates
  ratio                     extrapolated_loop_ms / batched_ms
  fast_vs_loop_max_abs_err  largest |distance difference| over the loop's candidates

Usage: python -m bench.science.epic_dads [--n 512] [--m 64] [--components 4] [--loop-candidates 5]
"""

from __future__ import annotations

import json
import logging
import statistics
import time

import torch

from bench import support
from trainer.agents.dads_dynamics import DynamicsShape, SkillDynamics
from trainer.epic import SamplingConfig, canonicalize, make_samples, pearson_distance
from trainer.epic.dads import DADSMatchingContext

log = logging.getLogger("bench.science.epic_dads")


def main() -> None:
    p = support.epic_parser(__doc__, n=512, m=64, kind="local")
    p.add_argument("--state-dim", type=int, default=3)
    p.add_argument("--components", type=int, default=4)
    p.add_argument("--candidates", type=int, default=1000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--loop-candidates", type=int, default=5)
    p.add_argument("--density-dtype", default="float64", choices=["float64", "float32"])
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    d = args.state_dim
    low, high = torch.full((d,), -10.0), torch.full((d,), 10.0)
    shape = DynamicsShape(d, args.skill_dim, hidden=args.hidden, components=args.components)
    dyn = SkillDynamics(shape, low, high, delta_scale=0.5).eval()
    goal = torch.linspace(-4.0, 4.0, d)

    def task_reward(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return -(s_next - goal).norm(dim=-1)

    cfg = SamplingConfig(
        kind=args.kind, n_pearson=args.n, n_canonical=args.m, local_scale=1.0, seed=args.seed
    )
    samples = make_samples(low, high, cfg)
    density_dtype = getattr(torch, args.density_dtype)

    t0 = time.perf_counter()
    ctx = DADSMatchingContext.build(dyn, samples, density_dtype=density_dtype)
    build_ms = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    matcher = ctx.task_for_reward(task_reward)
    task_ms = 1e3 * (time.perf_counter() - t0)

    gen = torch.Generator().manual_seed(args.seed)
    z = torch.rand(args.candidates, args.skill_dim, generator=gen)
    runs, cpu_runs = [], []
    with torch.no_grad():
        matcher.loss(z[:8])  # warm-up
        for rep in range(args.repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            fast = matcher.loss(z)
            runs.append(1e3 * (time.perf_counter() - t0))
            cpu_runs.append(1e3 * (time.process_time() - c0))
            log.info("batched run %d: %d candidates in %.0f ms", rep, args.candidates, runs[-1])
    batched_ms = statistics.median(runs)

    # The reference's way: every candidate re-evaluates the whole network on every pair.
    loop_ms, errs = [], []
    with torch.no_grad():
        c_ext = canonicalize(task_reward, ctx.samples)
        for k in range(args.loop_candidates):
            zk = z[k]
            t0 = time.perf_counter()
            c_int = canonicalize(lambda s, sn, zk=zk: dyn.reward(s, sn, zk), ctx.samples)
            dist = pearson_distance(c_int, c_ext)
            loop_ms.append(1e3 * (time.perf_counter() - t0))
            errs.append(abs(dist - float(fast[k])))
    per_candidate_ms = statistics.mean(loop_ms)
    extrapolated = per_candidate_ms * args.candidates
    log.info("loop: %.1f ms per candidate", per_candidate_ms)

    print(
        json.dumps(
            {
                "bench": "epic_dads",
                "kind": args.kind,
                "state_dim": d,
                "skill_dim": args.skill_dim,
                "hidden": args.hidden,
                "components": args.components,
                "n_pearson": args.n,
                "n_canonical": args.m,
                "density_dtype": args.density_dtype,
                "threads": torch.get_num_threads(),
                "build_ms": round(build_ms, 2),
                "task_ms": round(task_ms, 1),
                "candidates": args.candidates,
                "batched_ms": round(batched_ms, 1),
                "batched_ms_runs": [round(x, 1) for x in runs],
                "batched_cpu_ms": round(statistics.median(cpu_runs), 1),
                "per_candidate_ms": round(per_candidate_ms, 1),
                "loop_candidates": args.loop_candidates,
                "extrapolated_loop_ms": round(extrapolated, 0),
                "ratio": round(extrapolated / batched_ms, 1),
                "fast_vs_loop_max_abs_err": max(errs),
            }
        )
    )


if __name__ == "__main__":
    main()
