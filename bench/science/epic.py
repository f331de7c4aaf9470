"""Batched EPIC + CEM against the reference's per-candidate loop (docs/architecture.md).

Prints one JSON line:
  context_ms                 build CICMatchingContext (2 N M pred_net evaluations)
  task_ms                    canonicalise the task reward over N (2M + 1) pairs and build its matcher
  batched_cem_ms             median of one CEM selection (5 x 1000) with a warm context
  per_candidate_ms           mean time to score one candidate the reference's way: full critic on
                             all N (2M + 1) pairs, canonicalise, Pearson
  extrapolated_loop_cem_ms   per_candidate_ms * 5000
  ratio                      extrapolated_loop_cem_ms / batched_cem_ms
  ratio_cold                 extrapolated_loop_cem_ms / (context_ms + task_ms + batched_cem_ms)
  vmf_context_ms, vmf_cem_ms the same for the vmf skill reward (trainer.epic.kernel: exact per
                             candidate on cached pair embeddings), N x --vmf-m canonical samples

Usage: python -m bench.science.epic [--skill-dim 8] [--n 1024] [--m 1024] [--loop-candidates 10]
"""

from __future__ import annotations

import functools
import json
import statistics
import time

import torch

from bench import support
from trainer.agents.cic_discriminator import CICDiscriminator, DiscriminatorShape
from trainer.epic import (
    CICMatchingContext,
    SamplingConfig,
    canonicalize,
    make_samples,
    pearson_distance,
)
from trainer.epic.kernel import CICKernelContext
from trainer.selection.search import select_cem


def main() -> None:
    p = support.epic_parser(__doc__, n=1024, m=1024, kind="workspace")
    p.add_argument("--embed", type=int, default=64)
    p.add_argument("--cem-repeats", type=int, default=7)
    p.add_argument("--loop-candidates", type=int, default=10)
    p.add_argument("--vmf-m", type=int, default=16, help="canonical samples of the vmf path")
    p.add_argument("--vmf-tau", type=float, default=0.05)
    args = p.parse_args()

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    low, high = torch.full((2,), -128.0), torch.full((2,), 128.0)
    disc = CICDiscriminator(
        DiscriminatorShape(2, args.skill_dim, hidden=args.hidden, embed=args.embed), low, high
    ).eval()
    goal = torch.tensor([64.0, -32.0])

    def task_reward(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return -(s_next - goal).norm(dim=-1)

    def critic(s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return disc.reward(s, s_next, z)

    cfg = SamplingConfig(kind=args.kind, n_pearson=args.n, n_canonical=args.m, seed=args.seed)
    samples = make_samples(low, high, cfg)

    t0 = time.perf_counter()
    ctx = CICMatchingContext.build(disc, samples)
    context_ms = 1e3 * (time.perf_counter() - t0)

    t0 = time.perf_counter()
    matcher = ctx.task_for_reward(task_reward)
    task_ms = 1e3 * (time.perf_counter() - t0)

    select_cem(matcher.loss, args.skill_dim, seed=0)  # warm-up
    cem_ms, cem_loss = [], 0.0
    for rep in range(args.cem_repeats):
        t0 = time.perf_counter()
        res = select_cem(matcher.loss, args.skill_dim, seed=rep)
        cem_ms.append(1e3 * (time.perf_counter() - t0))
        cem_loss = res.loss
    batched_cem_ms = statistics.median(cem_ms)

    # The reference's approach: every candidate re-evaluates the whole critic on every pair.
    gen = torch.Generator().manual_seed(args.seed)
    candidates = torch.rand(args.loop_candidates, args.skill_dim, generator=gen)
    with torch.no_grad():
        c_ext = canonicalize(task_reward, samples)
        loop_losses, loop_ms = [], []
        for z in candidates:
            t0 = time.perf_counter()
            c_int = canonicalize(functools.partial(critic, z=z), samples)
            loop_losses.append(pearson_distance(c_int, c_ext))
            loop_ms.append(1e3 * (time.perf_counter() - t0))
        fast = matcher.loss(candidates)
    per_candidate_ms = statistics.mean(loop_ms)
    extrapolated = per_candidate_ms * 5000
    max_err = max(abs(a - float(b)) for a, b in zip(loop_losses, fast, strict=True))

    # The opt-in vmf reward: no closed form, so fewer canonical samples.
    vmf_cfg = SamplingConfig(
        kind=args.kind,
        n_pearson=args.n,
        n_canonical=args.vmf_m,
        seed=args.seed,
        skill_reward="vmf",
        vmf_temperature=args.vmf_tau,
    )
    vmf_samples = make_samples(low, high, vmf_cfg)
    t0 = time.perf_counter()
    vmf_ctx = CICKernelContext.build(disc, vmf_samples, args.vmf_tau)
    vmf_context_ms = 1e3 * (time.perf_counter() - t0)
    vmf_matcher = vmf_ctx.task_for_reward(task_reward)
    vmf_ms = []
    for rep in range(3):
        t0 = time.perf_counter()
        select_cem(vmf_matcher.loss, args.skill_dim, seed=rep)
        vmf_ms.append(1e3 * (time.perf_counter() - t0))

    print(
        json.dumps(
            {
                "bench": "epic",
                "kind": args.kind,
                "skill_dim": args.skill_dim,
                "hidden": args.hidden,
                "embed": args.embed,
                "n_pearson": args.n,
                "n_canonical": args.m,
                "threads": torch.get_num_threads(),
                "context_ms": round(context_ms, 1),
                "task_ms": round(task_ms, 1),
                "batched_cem_ms": round(batched_cem_ms, 2),
                "batched_cem_ms_runs": [round(x, 2) for x in cem_ms],
                "per_candidate_ms": round(per_candidate_ms, 1),
                "loop_candidates": args.loop_candidates,
                "extrapolated_loop_cem_ms": round(extrapolated, 0),
                "ratio": round(extrapolated / batched_cem_ms, 0),
                "ratio_cold": round(extrapolated / (context_ms + task_ms + batched_cem_ms), 1),
                "cem_loss": round(cem_loss, 5),
                "fast_vs_loop_max_abs_err": max_err,
                "vmf_n_canonical": args.vmf_m,
                "vmf_context_ms": round(vmf_context_ms, 1),
                "vmf_cem_ms": round(statistics.median(vmf_ms), 1),
            }
        )
    )


if __name__ == "__main__":
    main()
