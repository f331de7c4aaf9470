"""The harness of the paper's Table 3 on the long-horizon Fetch tasks
(``trainer.evaluation.seq_tasks``): which skill sequence each method picks, and what it returns
in the real env.

Methods, each returning one skill per segment:
- ``irm_seq`` (the paper's IRM Seq with EPIC, CEM): every segment matched offline, no env
  samples (``select_for_task``, variant ``offline``); ``irm_seq_random`` and ``irm_seq_gd``
  the same with random search and gradient descent.
- ``irm_seq_rollout`` (the paper's IRM Seq scheme): the first segment matched offline; each
  later one on the latter half of the states of the segment before it, the chosen skills
  replayed in the task env (env samples, counted).
- ``imagined`` and ``epic+imagined`` (the imagined re-ranking of EPIC's shortlist): the model
  metrics, chaining the segments through the model from the
  task's start state (no env samples; the model has never seen a wall).
- ``env_seq`` (the paper's Env Seq): per segment, N = 10 / n_segments random skills rolled out
  in the task env from the current state (MuJoCo state restored exactly), the best committed.
- ``hrl`` (the paper's HRL): a TD3 manager over the skill space acting once per segment
  (``trainer.evaluation.hrl``), randomly initialised, trained for ``hrl_episodes`` episodes of the task
  in the real env (its env steps are reported), scored by its greedy sequence.
- ``random``: one random skill per segment (the mean over many sequences is the floor).
- The oracle, for normalisation: ``env_seq`` with ``oracle_per_segment`` candidates per
  segment, a dense greedy search in the real env.

Scores: 100 (R - R_random) / (R_oracle - R_random), R the summed task reward of the sequence.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from trainer.evaluation.hrl import ManagerConfig, train_manager
from trainer.evaluation.seq_tasks import Runner, SeqTask, start_obs
from trainer.library.format import SkillLibrary
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task

ENV_SEQ_BUDGET = 10  # skills rolled out per task by Env Seq, split over the segments


# The selections from the library alone: (search, metric, sequencing variant).
ZERO_SHOT = {
    "irm_seq": ("cem", "epic", "offline"),
    "irm_seq_random": ("random", "epic", "offline"),
    "irm_seq_gd": ("gd", "epic", "offline"),
    "irm_seq_rollout": ("cem", "epic", "rollout"),
    "imagined": ("cem", "imagined", "offline"),
    "epic+imagined": ("cem", "epic+imagined", "offline"),
}
SEQUENCE_METHODS = (*ZERO_SHOT, "env_seq", "hrl", "random")


def evaluate_sequence_task(
    lib: SkillLibrary,
    task: SeqTask,
    seeds: int = 3,
    random_sequences: int = 20,
    oracle_per_segment: int = 20,
    methods: tuple[str, ...] = SEQUENCE_METHODS,
    hrl_episodes: int = 40,
    floor: tuple[float, float] | None = None,
) -> dict[str, Any]:
    """Every method's return on ``task`` (mean over ``seeds`` selection seeds), env steps
    per selection, and the normalised scores. ``floor``: (R_random, R_oracle) of an earlier
    run of the same task and library (both are deterministic), not measured again."""
    runner = Runner(task, lib)
    gen = torch.Generator().manual_seed(0)
    n_seg = task.segments
    t0 = time.perf_counter()

    def uniform(g: torch.Generator) -> list[list[float]]:
        return runner.random_skills(n_seg, g)

    if floor is None:
        r_random = float(np.mean([runner.returns(uniform(gen)) for _ in range(random_sequences)]))
        oracle_seq = runner.greedy(oracle_per_segment, torch.Generator().manual_seed(1))
        r_oracle = runner.returns(oracle_seq)
    else:
        r_random, r_oracle = floor
    out: dict[str, Any] = {
        "task": task.name,
        "segments": n_seg,
        "random_return": r_random,
        "oracle_return": r_oracle,
        "oracle_env_steps": oracle_per_segment * runner.task_steps if floor is None else None,
        "methods": {},
    }
    start = start_obs(runner)
    for method in methods:
        rets, steps = [], 0
        for seed in range(seeds):
            before = runner.env_steps
            if method in ZERO_SHOT:
                search, metric, variant = ZERO_SHOT[method]
                matching = Matching.build(lib, sampling_config(lib, None, seed=seed))
                sel = select_for_task(
                    matching,
                    runner.compiled,
                    search,
                    seed=seed,
                    metric=metric,
                    variant=variant,
                    start=start,
                    rollout=runner.last_segment_states,
                )
                skills = [list(map(float, r.skill)) for r in sel.segments]
                picked = runner.env_steps - before
            elif method == "env_seq":
                per = max(1, ENV_SEQ_BUDGET // n_seg)
                skills = runner.greedy(per, torch.Generator().manual_seed(100 + seed))
                picked = runner.env_steps - before
            elif method == "hrl":
                budget = hrl_episodes * runner.task_steps
                skills, _ = train_manager(runner, ManagerConfig(env_steps=budget, seed=seed))
                picked = runner.env_steps - before
            elif method == "random":
                skills = uniform(torch.Generator().manual_seed(200 + seed))
                picked = 0
            else:
                raise ValueError(f"unknown method {method!r}")
            rets.append(runner.returns(skills))
            steps = picked
        mean = float(np.mean(rets))
        span = r_oracle - r_random
        out["methods"][method] = {
            "return_mean": mean,
            "return_se": float(np.std(rets, ddof=1) / np.sqrt(len(rets))) if len(rets) > 1 else 0.0,
            "normalized": 100.0 * (mean - r_random) / span if span > 1e-9 else float("nan"),
            "env_steps": steps,
        }
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    return out
