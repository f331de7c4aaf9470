"""Fetch Reach / Fetch Push adapters, lockstep batching, and tiny CIC + DADS runs on each env.

Budgets are tiny (seconds): these prove the plumbing (env -> pretraining -> artifact -> EPIC
selection -> zero-shot evaluation) on real MuJoCo, not the quality of the skills; the full runs
are benchmarks (bench/science/fetch_eval.py, docs/benchmarks.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from tests.conftest import train_tiny_mujoco
from trainer.agents.rollout import episode_returns, rollout_skills
from trainer.envs import (
    FETCH_PUSH,
    FETCH_REACH,
    FetchPushPrimitivesEnv,
    FetchReachEnv,
    make_batched_env,
)
from trainer.envs.fetch import BLOCK_START, PUSH_X, push_direction
from trainer.evaluation.harness import evaluate_task
from trainer.library.format import load_library
from trainer.library.sampling import sampling_config
from trainer.pipelines.train_library import make_config, recommended_matching
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import compile_task, parse_task

from .conftest import TINY_EVAL


def fresh_return(lib: Any, task: Any, z: torch.Tensor) -> float:
    """Return of skill z by a fresh rollout, without the harness's cache."""
    states = rollout_skills(lib.actor, lib.env, z, lib.env.horizon)
    return float(
        episode_returns(states, [task.segments[0].reward], [lib.env.horizon], spec=lib.env)[0]
    )


TINY_FETCH = dict(
    n_envs=4, batch_size=32, buffer_size=2_000, hidden=32, log_every=10, dynamics_steps=20
)
SAMPLING = {"n_pearson": 64, "n_canonical": 16}


@pytest.mark.parametrize("env_cls", [FetchReachEnv, FetchPushPrimitivesEnv])
def test_env_passes_gymnasium_checker(env_cls: type) -> None:
    check_env(env_cls(), skip_render_check=True)


def test_registered_gym_ids_make_the_adapters() -> None:
    import gymnasium as gym

    from trainer.envs import fetch

    fetch.register()
    for spec, cls in ((FETCH_REACH, FetchReachEnv), (FETCH_PUSH, FetchPushPrimitivesEnv)):
        env = gym.make(spec.gym_id)
        assert isinstance(env.unwrapped, cls)
        assert env.observation_space.shape == (spec.obs_dim,)


def test_reach_observation_is_named_and_moves_with_the_action() -> None:
    env = FetchReachEnv()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (FETCH_REACH.obs_dim,) == (10,)
    grip = FETCH_REACH.feature("grip")
    start = obs[grip.start : grip.stop].copy()
    for _ in range(5):
        obs, r, term, trunc, _ = env.step(np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32))
    assert r == 0.0 and not term and not trunc  # reward-free without a task
    moved = obs[grip.start : grip.stop] - start
    assert moved[0] > 0.1 and abs(moved[1]) < 0.03
    again, _ = env.reset(seed=123)  # one start state: rollouts depend on the skill only
    np.testing.assert_allclose(again[:3], start, atol=1e-6)


def test_reach_task_reward_is_the_compiled_goal() -> None:
    task = compile_task(
        parse_task({"goal": {"feature": "grip", "target": [1.4, 0.8, 0.6]}}),
        FETCH_REACH.matching_schema,
    )
    env = FetchReachEnv(task=task.segments[0].reward)
    env.reset()
    obs, r, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert r == pytest.approx(-float(np.linalg.norm(obs[:3] - [1.4, 0.8, 0.6])), abs=1e-5)


@pytest.mark.parametrize(
    ("action", "axis", "sign"),
    [((0.9, 0.2), 0, 1.0), ((-0.9, 0.5), 0, -1.0), ((0.1, 0.4), 1, 1.0), ((0.3, -0.8), 1, -1.0)],
)
def test_push_direction_from_action_signs(
    action: tuple[float, float], axis: int, sign: float
) -> None:
    assert push_direction(np.array(action)) == (axis, sign)


def test_push_moves_the_block_along_one_axis_and_keeps_it_in_the_region() -> None:
    env = FetchPushPrimitivesEnv()
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs[:2], BLOCK_START, atol=1e-3)
    obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    dx, dy = obs[0] - BLOCK_START[0], obs[1] - BLOCK_START[1]
    assert 0.08 < dx < 0.2 and abs(dy) < 0.02
    for _ in range(4):  # keep pushing +x: the block stops at the region's edge, on the table
        obs, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert obs[0] < PUSH_X[1] + 0.04 and obs[2] > 0.4
    assert env.low_level_steps > 5 * 10  # real arm motion under every push


def test_lockstep_envs_step_in_parallel_and_return_to_the_pool() -> None:
    env = make_batched_env(FETCH_REACH, 3)
    obs = env.reset()
    assert obs.shape == (3, 10)
    nxt = env.step(torch.tensor([[1.0, 0, 0, 0], [-1.0, 0, 0, 0], [0, 0, 0, 0]]))
    assert nxt[0, 0] > obs[0, 0] > nxt[1, 0]
    envs = list(env.envs)  # type: ignore[attr-defined]
    env.close()
    again = make_batched_env(FETCH_REACH, 2)
    assert set(map(id, again.envs)) <= set(map(id, envs))  # type: ignore[attr-defined]
    again.close()


@pytest.fixture(scope="module")
def fetch_libraries(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("fetch-libs")
    runs = {
        "reach-cic": make_config("cic", "fetch_reach", steps=240, learning_starts=64, **TINY_FETCH),
        "reach-dads": make_config(
            "dads", "fetch_reach", steps=240, learning_starts=64, **TINY_FETCH
        ),
        "push-cic": make_config(
            "cic", "fetch_push", steps=24, learning_starts=8, updates_per_iter=2.0, **TINY_FETCH
        ),
        "push-dads": make_config(
            "dads", "fetch_push", steps=24, learning_starts=8, updates_per_iter=2.0, **TINY_FETCH
        ),
    }
    return {name: train_tiny_mujoco(cfg, out / name) for name, cfg in runs.items()}


@pytest.mark.parametrize(
    ("name", "goal"),
    [
        ("reach-cic", {"feature": "grip", "target": [1.5, 0.6, 0.7]}),
        ("reach-dads", {"feature": "grip", "target": [1.2, 0.9, 0.5]}),
        ("push-cic", {"feature": "block_xy", "target": [1.4, 0.8]}),
        ("push-dads", {"feature": "block_xy", "target": [1.2, 0.6]}),
    ],
)
def test_tiny_library_selects_and_evaluates(
    fetch_libraries: dict[str, Path], name: str, goal: dict
) -> None:
    lib = load_library(fetch_libraries[name])
    assert lib.algo == name.split("-")[1] and lib.env.name == f"fetch_{name.split('-')[0]}"
    assert lib.matching["kind"] == "local"
    assert lib.matching["local_scale"] == pytest.approx(lib.env.step_scale)
    task = compile_task(parse_task({"goal": goal}), lib.env.matching_schema)
    m = Matching.build(lib, sampling_config(lib, SAMPLING, seed=0))
    sel = select_for_task(m, task, "cem", seed=0, iterations=2, samples=32, elites=4)
    z = sel.segments[0].skill
    assert len(z) == lib.skill_dim and all(0.0 <= x <= 1.0 for x in z)
    assert sel.env_samples == 0
    methods = [
        "irm_cem",
        "irm_gd",
        "irm_random",
        "env_rollout",
        "env_cem",
        "grid",
        "relabel",
        "random",
    ]
    res = evaluate_task(lib, task, methods, seeds=1, sampling=SAMPLING, budget=TINY_EVAL)
    assert set(res["methods"]) == set(methods)
    for meth in ("irm_cem", "irm_gd", "irm_random", "relabel", "random"):
        assert res["methods"][meth]["env_steps"] == 0
    assert res["methods"]["env_rollout"]["env_steps"] == 3 * lib.env.horizon
    # The scores are the documented normalisation of the returns actually measured, and a
    # pick's return is what rolling that skill out earns (the cache serves true rollouts).
    for v in res["methods"].values():
        want = [100 * (r - res["random_return"]) / res["gap"] for r in v["returns"]]
        assert v["normalized"] == pytest.approx(sum(want) / len(want))
    pick = torch.tensor(res["methods"]["irm_cem"]["skills"])
    fresh = fresh_return(lib, task, pick)
    assert fresh == pytest.approx(res["methods"]["irm_cem"]["returns"][0], abs=1e-3)
    assert np.isfinite(res["spearman"]) and res["spearman_skills"] == TINY_EVAL.spearman_skills


def test_dads_matching_recommends_fewer_samples() -> None:
    rec = recommended_matching(make_config("dads", "fetch_reach"))
    assert rec["n_canonical"] < 1024 and rec["kind"] == "local"
    assert make_config("cic", "fetch_push").skill_dim == 4  # the env's default
    assert FETCH_PUSH.disc_features == ("block_xy",)
