"""The planar point: a 2-D point in [-128, 128]^2 moved by actions scaled by 10.

Two implementations that agree step for step: a gymnasium Env (for checks,
rollouts and users) and a batched torch version for fast pretraining.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch

from trainer.envs.base import EnvSpec, Feature, ShippedLibrary, TaskReward

BOUND = 128.0
ACTION_SCALE = 10.0
HORIZON = 200


def _batched(n: int) -> BatchedPlanar:
    return BatchedPlanar(n)


PLANAR = EnvSpec(
    name="planar",
    gym_id="skillmatch/Planar-v0",
    features=(Feature("pos", 0, 2, (-BOUND, -BOUND), (BOUND, BOUND)),),
    disc_features=("pos",),
    horizon=HORIZON,
    action_dim=2,
    skill_steps=50,
    step_scale=ACTION_SCALE,
    notes="2-D point, start (0, 0), actions in [-1, 1]^2 scaled by 10, position clipped",
    make_batched=_batched,
    can_reset_to=True,
    batch_limit=1 << 20,  # a torch batch: no copies to bound
    # Episodes start anywhere in the box: the discriminator then sees transitions from the whole
    # box EPIC samples, and every skill heads for its end point from anywhere (docs/decisions.md).
    pretrain_defaults={"start_states": "uniform"},
    # Local EPIC sampling, measured on this env's dev goals only (docs/decisions.md): offsets
    # drawn from the library's own stored transitions.
    local_matching={"offsets": "transitions"},
    shipped_library=ShippedLibrary(dir="planar-cic", name="planar-default"),
)


def planar_step(pos: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Shared transition: both implementations call this, so they cannot drift apart."""
    return (pos + ACTION_SCALE * action.clamp(-1.0, 1.0)).clamp(-BOUND, BOUND)


class PlanarEnv(gym.Env[np.ndarray, np.ndarray]):
    """Reward-free by default; pass ``task`` (a compiled spec reward) to get task rewards."""

    metadata = {"render_modes": []}

    def __init__(self, task: TaskReward | None = None, horizon: int = HORIZON) -> None:
        self.observation_space = gym.spaces.Box(-BOUND, BOUND, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.task = task
        self.horizon = horizon
        self._pos = torch.zeros(2)
        self._t = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = torch.zeros(2)
        self._t = 0
        return self._pos.numpy().astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        prev = self._pos
        self._pos = planar_step(prev, torch.as_tensor(action, dtype=torch.float32))
        self._t += 1
        reward = 0.0
        if self.task is not None:
            reward = float(self.task(prev[None], self._pos[None])[0])
        truncated = self._t >= self.horizon
        return self._pos.numpy().astype(np.float32), reward, False, truncated, {}


class BatchedPlanar:
    """n independent planar points stepped together as one (n, 2) tensor."""

    spec = PLANAR

    def __init__(self, n_envs: int, device: torch.device | str = "cpu") -> None:
        self.n_envs = n_envs
        self.device = torch.device(device)
        self.pos = torch.zeros(n_envs, 2, device=self.device)

    def reset(self) -> torch.Tensor:
        self.pos = torch.zeros(self.n_envs, 2, device=self.device)
        return self.pos.clone()

    def reset_to(self, pos: torch.Tensor) -> torch.Tensor:
        """Start every point at a given position (clipped to the workspace)."""
        self.pos = pos.to(self.device, torch.float32).clamp(-BOUND, BOUND).clone()
        return self.pos.clone()

    def step(self, action: torch.Tensor) -> torch.Tensor:
        self.pos = planar_step(self.pos, action)
        return self.pos.clone()

    def close(self) -> None:
        """Nothing to release; part of the batched-env interface."""


def register() -> None:
    if PLANAR.gym_id not in gym.registry:
        gym.register(id=PLANAR.gym_id, entry_point="trainer.envs.planar:PlanarEnv")
