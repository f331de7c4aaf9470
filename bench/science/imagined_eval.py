"""Imagined-return selection, prototyped on a library's stored transitions (dev goals only).

    python -m bench.science.imagined_eval trainer/assets/libraries/planar-cic

A dynamics ensemble (trainer.models.dynamics) is fitted on the library's stored pretraining
transitions, with actions recovered as pi(s, z) (the stored replay keeps no actions yet), and
CEM searches z on the imagined return (trainer.models.imagine) from the env's reset state: zero
env samples. Its pick is scored with the evaluation harness's normalisation (100 = best of the
2000-skill sweep, 0 = mean random skill) beside IRM CEM, Env Rollout and Relabel from the same
harness run. Only envs whose observation is the discriminator's input qualify (planar): the
replay of the others keeps too little of the observation. One JSON line per goal, then a
summary line.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics

import torch

from trainer.agents.rollout import episode_returns
from trainer.envs import make_batched_env
from trainer.evaluation.goals import PLANAR_DEV_GOALS
from trainer.evaluation.harness import TrajectoryCache, evaluate_task, spearman
from trainer.library.format import load_library
from trainer.models.dynamics import DynamicsConfig, fit_dynamics
from trainer.models.imagine import imagined_returns
from trainer.selection.search import select_cem
from trainer.spec import compile_task

BASELINES = ["irm_cem", "env_rollout", "relabel"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--fit-steps", type=int, default=2000)
    ap.add_argument("--members", type=int, default=5)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    lib = load_library(args.library)
    spec = lib.env
    if spec.obs_dim != spec.disc_dim:
        raise SystemExit(f"{spec.name}: the stored replay keeps only the discriminator's input")
    rp = lib.replay
    with torch.no_grad():
        action = lib.actor(rp["s"], rp["z"])
    low, high = spec.obs_bounds()
    cfg = DynamicsConfig(members=args.members, steps=args.fit_steps, seed=0)
    model, fit = fit_dynamics(rp["s"], action, rp["s_next"], low, high, cfg)
    env = make_batched_env(spec, 1)
    start = env.reset()
    env.close()
    cache = TrajectoryCache(lib)
    d, (zlo, zhi) = lib.skill_dim, lib.support
    rows = []
    for gx, gy in PLANAR_DEV_GOALS:  # never the held-out goals
        task = compile_task({"goal": {"feature": "pos", "target": [gx, gy]}}, spec.matching_schema)
        reward = task.segments[0].reward
        res = evaluate_task(lib, task, BASELINES, seeds=args.seeds, cache=cache)
        r_random, gap = res["random_return"], res["gap"]

        def imagined(z: torch.Tensor, reward=reward) -> torch.Tensor:  # noqa: ANN001
            return imagined_returns(model, lib.actor, spec, start, z, [(reward, spec.horizon)]).mean

        norm = []
        for seed in range(args.seeds):
            pick = select_cem(lambda z: -imagined(z), d, zlo, zhi, seed=seed)
            true = float(
                episode_returns(cache(torch.tensor([pick.skill])), [reward], [spec.horizon])[0]
            )
            norm.append(100.0 * (true - r_random) / gap)
        g = torch.Generator().manual_seed(12345)  # the harness's sweep: its first 500 skills
        probe = zlo + (zhi - zlo) * torch.rand(500, d, generator=g)

        rho = spearman(imagined(probe), episode_returns(cache(probe), [reward], [spec.horizon]))
        row = {
            "goal": [gx, gy],
            "imagined_cem": round(statistics.mean(norm), 1),
            **{m: round(res["methods"][m]["normalized"], 1) for m in BASELINES},
            "spearman_imagined": round(rho, 3),
            "spearman_epic": round(res["spearman"], 3),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    keys = ["imagined_cem", *BASELINES, "spearman_imagined", "spearman_epic"]
    summary = {
        "bench": "imagined_eval",
        "library": args.library,
        "goals": "dev",
        "seeds": args.seeds,
        "model": {"members": cfg.members, "fit_steps": cfg.steps, **fit.to_dict()},
        "mean": {k: round(statistics.mean(r[k] for r in rows), 3) for k in keys},
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
