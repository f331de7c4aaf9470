from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.utils.env_checker import check_env

from trainer.envs import PLANAR, BatchedPlanar, PlanarEnv
from trainer.envs.planar import register


def test_passes_gymnasium_checker() -> None:
    check_env(PlanarEnv(), skip_render_check=True)


def test_registered_id_makes_the_env() -> None:
    register()
    env = gym.make(PLANAR.gym_id)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2,)


def test_dynamics_scale_clip_and_horizon() -> None:
    env = PlanarEnv()
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [0, 0])
    obs, *_ = env.step(np.array([1.0, -0.5], dtype=np.float32))
    np.testing.assert_allclose(obs, [10.0, -5.0])
    for t in range(2, PLANAR.horizon + 1):
        obs, _, terminated, truncated, _ = env.step(np.array([1.0, 5.0], dtype=np.float32))
        assert not terminated
        assert truncated == (t == PLANAR.horizon)
    np.testing.assert_allclose(obs, [128.0, 128.0])  # clipped to the box, actions clipped to ±1


def test_batched_matches_gymnasium_step_for_step() -> None:
    gen = torch.Generator().manual_seed(0)
    actions = torch.rand(50, 4, 2, generator=gen) * 2.4 - 1.2
    batched = BatchedPlanar(4)
    batched.reset()
    envs = [PlanarEnv() for _ in range(4)]
    for e in envs:
        e.reset(seed=0)
    for a in actions:
        nb = batched.step(a)
        for i, e in enumerate(envs):
            obs, *_ = e.step(a[i].numpy())
            np.testing.assert_allclose(obs, nb[i].numpy(), rtol=0, atol=1e-5)


def test_task_reward_uses_the_state_reached() -> None:
    env = PlanarEnv(task=lambda s, s_next: -(s_next - torch.tensor([10.0, 0.0])).norm(dim=-1))
    env.reset(seed=0)
    _, reward, *_ = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert reward == 0.0


def test_spec_declares_features_and_bounds() -> None:
    assert PLANAR.matching_schema == {"pos": 2}
    low, high = PLANAR.disc_bounds()
    assert low.tolist() == [-128, -128] and high.tolist() == [128, 128]
