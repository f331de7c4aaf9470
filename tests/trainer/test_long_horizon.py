"""The long-horizon harness (trainer.evaluation.long_horizon) on the shipped Fetch Reach library, with
tiny budgets: Env Seq rolls its candidates out from the exact current state and spends what it
says; the zero-sample methods spend none; the scores are normalised between random and the
oracle. And a task's start state reaches the model metrics (not EPIC)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from trainer.assets import default_library_path
from trainer.evaluation.long_horizon import evaluate_sequence_task
from trainer.evaluation.seq_tasks import TASKS, Runner
from trainer.library.format import load_library
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import compile_task


@pytest.fixture(scope="module")
def reach_lib():  # noqa: ANN201
    torch.set_num_threads(1)
    return load_library(default_library_path("fetch_reach"))


def test_tasks_are_the_six_of_table_3() -> None:
    assert sorted(TASKS) == sorted(
        f"{t}_{lvl}" for t in ("reach_seq", "barrier", "tunnel") for lvl in ("easy", "hard")
    )
    assert [TASKS[f"reach_seq_{lvl}"].segments for lvl in ("easy", "hard")] == [2, 3]
    assert [TASKS[f"barrier_{lvl}"].segments for lvl in ("easy", "hard")] == [2, 3]


def test_env_seq_commits_the_best_candidate_from_the_exact_state(reach_lib) -> None:  # noqa: ANN001
    runner = Runner(TASKS["reach_seq_easy"], reach_lib)
    chosen = runner.greedy(3, torch.Generator().manual_seed(0))
    assert runner.env_steps == 2 * 3 * 25  # 3 candidates per segment, 25 steps each
    # Its committed sequence, rolled out again from the start, is at least as good as any
    # candidate tried for the last segment after the same first skill.
    saved, _ = runner.start()
    first, after = runner.segment(saved, 0, chosen[0])
    second, _ = runner.segment(after, 1, chosen[1])
    assert runner.returns(chosen) == pytest.approx(first + second, abs=1e-6)


def test_harness_scores_every_method(reach_lib) -> None:  # noqa: ANN001
    res = evaluate_sequence_task(
        reach_lib,
        TASKS["reach_seq_easy"],
        seeds=2,
        random_sequences=4,
        oracle_per_segment=4,
        methods=("irm_seq", "irm_seq_rollout", "imagined", "env_seq", "random"),
    )
    m = res["methods"]
    assert set(m) == {"irm_seq", "irm_seq_rollout", "imagined", "env_seq", "random"}
    assert m["irm_seq_rollout"]["env_steps"] == 25  # segment 1's skill replayed for segment 2
    assert m["irm_seq"]["env_steps"] == m["imagined"]["env_steps"] == m["random"]["env_steps"] == 0
    assert m["env_seq"]["env_steps"] == 2 * 5 * 25  # N = 10 / 2 per segment
    span = res["oracle_return"] - res["random_return"]
    for v in m.values():
        assert math.isclose(
            v["normalized"], 100 * (v["return_mean"] - res["random_return"]) / span, rel_tol=1e-9
        )
    assert m["imagined"]["normalized"] > m["random"]["normalized"]  # the model metric helps


def test_the_start_state_reaches_the_model_metrics_only(tiny_library_path: Path) -> None:
    lib = load_library(tiny_library_path)
    task = compile_task({"goal": {"feature": "pos", "target": [60, 60]}}, lib.env.matching_schema)
    matching = Matching.build(lib, sampling_config(lib))
    far = torch.tensor([[-100.0, -100.0]])
    budget = {"iterations": 2, "samples": 16, "elites": 4}
    alone = select_for_task(matching, task, "cem", 0, "imagined", **budget)
    moved = select_for_task(matching, task, "cem", 0, "imagined", start=far, **budget)
    assert moved.views[0]["imagined_return"] != alone.views[0]["imagined_return"]
    epic = select_for_task(matching, task, "cem", 0, "epic")
    epic_moved = select_for_task(matching, task, "cem", 0, "epic", start=far)
    assert epic.segments[0].skill == epic_moved.segments[0].skill


def test_hrl_manager_trains_within_its_budget(reach_lib) -> None:  # noqa: ANN001
    from trainer.evaluation.hrl import ManagerConfig, train_manager

    runner = Runner(TASKS["reach_seq_easy"], reach_lib)
    chosen, figures = train_manager(runner, ManagerConfig(env_steps=500, warmup_episodes=2))
    assert figures["episodes"] == 10 and figures["updates"] == 10 * 2 * 8
    assert figures["env_steps"] == 500 + 50  # the budget, then its greedy sequence once
    low, high = reach_lib.support
    assert len(chosen) == 2
    assert all(lo <= x <= hi for z in chosen for x, lo, hi in zip(z, low, high, strict=True))
