"""Franka Kitchen adapter: gymnasium's checker, features against MuJoCo's raw state through the
batched path, end-effector control, real object interaction, the paper's tasks as specs, and a
tiny CIC library that selects and evaluates (the full runs are bench/science/kitchen_eval.py)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from gymnasium.utils.env_checker import check_env

from trainer.envs import ENV_SPECS, FRANKA_KITCHEN, FrankaKitchenEnv, kitchen, make_batched_env
from trainer.envs.kitchen import EE_HIGH, EE_LOW, KITCHEN_TASKS, TASK_GOALS
from trainer.evaluation.harness import evaluate_task
from trainer.library.format import load_library
from trainer.spec import compile_task, parse_task

from .conftest import TINY_EVAL

ROOT = Path(__file__).resolve().parents[2]
# Toward the kettle's back edge and down: the hand pushes the kettle back towards its goal
# burner (measured: +0.28 m in y in 100 steps, ending 0.12 m from its goal).
PUSH_KETTLE = np.array([0.5, 1.0, -0.3, 1.0], dtype=np.float32)


def feature(obs: np.ndarray, name: str) -> np.ndarray:
    f = FRANKA_KITCHEN.feature(name)
    return obs[..., f.start : f.stop]


def test_env_passes_gymnasium_checker() -> None:
    check_env(FrankaKitchenEnv(), skip_render_check=True)


def test_registered_and_listed() -> None:
    kitchen.register()
    env = gym.make(FRANKA_KITCHEN.gym_id)
    assert isinstance(env.unwrapped, FrankaKitchenEnv)
    assert ENV_SPECS["franka_kitchen"] is FRANKA_KITCHEN
    assert FRANKA_KITCHEN.obs_dim == 29 and FRANKA_KITCHEN.disc_dim == 8


def test_batched_features_are_mujocos_raw_state() -> None:
    env = make_batched_env(FRANKA_KITCHEN, 2)
    try:
        obs = env.reset()
        actions = torch.tensor([[1.0, 0.0, 0.5, 1.0], [-1.0, 1.0, 0.0, -1.0]])
        for _ in range(5):
            obs = env.step(actions)
        assert obs.shape == (2, FRANKA_KITCHEN.obs_dim)
        for i, e in enumerate(env.envs):  # type: ignore[attr-defined]
            d = e.data
            raw = {
                "ee": d.site("end_effector").xpos,
                "fingers": d.qpos[7:9],
                "arm": d.qpos[:7],
                "kettle": d.joint("kettle").qpos[:3],
                "kettle_rot": d.joint("kettle").qpos[3:7],
                "slide": d.joint("slide_cabinet").qpos,
                "hinge": np.concatenate(
                    [d.joint("left_hinge_cabinet").qpos, d.joint("right_hinge_cabinet").qpos]
                ),
                "light": np.concatenate(
                    [d.joint("light_switch").qpos, d.joint("light_joint").qpos]
                ),
                "microwave": d.joint("microwave").qpos,
                "bottom_burner": np.concatenate(
                    [d.joint("knob_Joint_2").qpos, d.joint("bottom_left_burner").qpos]
                ),
                "top_burner": np.concatenate(
                    [d.joint("knob_Joint_4").qpos, d.joint("top_left_burner").qpos]
                ),
            }
            assert set(raw) == {f.name for f in FRANKA_KITCHEN.features}
            for name, want in raw.items():
                np.testing.assert_allclose(feature(obs[i].numpy(), name), want, atol=1e-5)
        # The two copies took different actions: the batch is not one env seen twice.
        assert float(obs[0, 0] - obs[1, 0]) > 0.1
    finally:
        env.close()


def test_end_effector_follows_the_action_keeps_its_orientation_and_its_box() -> None:
    env = FrankaKitchenEnv()
    obs, _ = env.reset(seed=0)
    start_rot = env.data.site("end_effector").xmat.copy()
    start = feature(obs, "ee").copy()
    for _ in range(20):
        obs, r, term, trunc, _ = env.step(np.array([0.0, 0.0, 1.0, 1.0], dtype=np.float32))
    assert r == 0.0 and not term and not trunc  # reward-free without a task
    moved = feature(obs, "ee") - start
    assert moved[2] > 0.15 and abs(moved[0]) < 0.05 and abs(moved[1]) < 0.05
    turned = np.abs(env.data.site("end_effector").xmat - start_rot).max()
    assert turned < 0.3
    for _ in range(100):  # pressed against the top of the box for a long time
        obs, *_ = env.step(np.array([0.0, 0.0, 1.0, 1.0], dtype=np.float32))
    assert feature(obs, "ee")[2] <= EE_HIGH[2] + 0.02
    assert np.all(feature(obs, "ee") >= np.array(EE_LOW) - 0.02)
    again, _ = env.reset(seed=123)  # one start state: a rollout depends on the skill only
    np.testing.assert_allclose(feature(again, "ee"), start, atol=1e-6)


def test_the_hand_moves_the_kettle_and_the_task_rewards_it() -> None:
    task = compile_task(parse_task(KITCHEN_TASKS["kettle"]), FRANKA_KITCHEN.matching_schema)
    env = FrankaKitchenEnv(task=task.segments[0].reward)
    obs, _ = env.reset()
    kettle0 = feature(obs, "kettle").copy()
    rewards = []
    for _ in range(100):
        obs, r, *_ = env.step(PUSH_KETTLE)
        rewards.append(r)
    assert feature(obs, "kettle")[1] - kettle0[1] > 0.2  # real contact moved it back
    done = np.linalg.norm(feature(obs, "kettle") - np.array(TASK_GOALS["kettle"])) < 0.3
    assert done and rewards[-1] == 1.0 and rewards[0] == 0.0


def test_state_is_saved_and_restored_exactly() -> None:
    env = FrankaKitchenEnv()
    env.reset()
    for _ in range(30):
        env.step(PUSH_KETTLE)
    saved = env.get_state()
    ahead = [env.step(PUSH_KETTLE)[0] for _ in range(10)]
    env.set_state(saved)
    again = [env.step(PUSH_KETTLE)[0] for _ in range(10)]
    np.testing.assert_array_equal(np.stack(ahead), np.stack(again))


def test_a_start_places_the_hand_and_nothing_else_or_falls_back() -> None:
    env = FrankaKitchenEnv()
    start, _ = env.reset()
    objects = slice(FRANKA_KITCHEN.feature("kettle").start, None)  # the kettle onwards
    ee = FRANKA_KITCHEN.feature("ee")

    def hand_at(point: list[float] | np.ndarray) -> np.ndarray:
        obs = start.copy()
        obs[ee.start : ee.stop] = point
        return obs

    goal = feature(start, "ee") + np.array([0.02, 0.1, 0.25])  # up and behind: free space
    obs, info = env.reset(options={"start_obs": hand_at(goal)})
    assert info["placed"]
    assert np.linalg.norm(feature(obs, "ee") - goal) < kitchen.PLACE_TOLERANCE
    np.testing.assert_array_equal(obs[objects], start[objects])  # every object where it starts
    # The hand holds still there (the actuators hold the placed pose).
    held = [env.step(np.array([0.0, 0.0, 0.0, 1.0]))[0] for _ in range(5)][-1]
    assert np.linalg.norm(feature(held, "ee") - feature(obs, "ee")) < 0.02
    # Inside the hinged cabinet: the arm would go through its door, so the usual start.
    inside = hand_at([-0.88, 0.68, 2.65])
    obs, info = env.reset(options={"start_obs": inside})
    assert not info["placed"]
    np.testing.assert_allclose(obs, start, atol=1e-6)
    # The batched form: one row each, as pretraining's start_states="uniform" asks.
    batched = make_batched_env(FRANKA_KITCHEN, 2)
    try:
        starts = torch.as_tensor(np.stack([hand_at(goal), inside]))
        got = batched.reset_to(starts.float()).numpy()  # type: ignore[attr-defined]
    finally:
        batched.close()
    assert np.linalg.norm(feature(got[0], "ee") - goal) < kitchen.PLACE_TOLERANCE
    np.testing.assert_allclose(got[1], start, atol=1e-6)


def test_the_paper_tasks_are_the_ones_in_the_docs() -> None:
    text = (ROOT / "docs" / "spec.md").read_text()
    for name, spec in KITCHEN_TASKS.items():
        m = re.search(rf"`{name}`: `(\{{.*?\}})`", text)
        assert m, f"docs/spec.md lacks the {name} task"
        assert json.loads(m.group(1)) == spec
        compile_task(parse_task(spec), FRANKA_KITCHEN.matching_schema)


def test_tiny_kitchen_library_selects_and_evaluates(tiny_kitchen_library: Path) -> None:
    lib = load_library(tiny_kitchen_library)
    assert lib.env is FRANKA_KITCHEN and lib.skill_dim == 2 and lib.has_model
    assert lib.manifest["hyperparameters"]["start_states"] == "uniform"  # the env's default
    task = compile_task(parse_task(KITCHEN_TASKS["slide_cabinet"]), lib.env.matching_schema)
    methods = ["irm_cem", "imagined", "env_rollout", "random"]
    res = evaluate_task(
        lib, task, methods, seeds=1, sampling={"n_pearson": 32, "n_canonical": 8}, budget=TINY_EVAL
    )
    assert res["methods"]["env_rollout"]["env_steps"] == 3 * lib.env.horizon
    for m in ("irm_cem", "imagined", "random"):
        assert res["methods"][m]["env_steps"] == 0
        assert 0.0 <= res["methods"][m]["returns"][0] <= lib.env.horizon
