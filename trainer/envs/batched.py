"""Many gymnasium envs stepped in lockstep behind the batched-tensor interface of BatchedPlanar.

The MuJoCo envs have no batched twin, so pretraining and rollouts step n copies one after
another and batch only the networks. Copies are pooled per env because building one costs
~20 ms and an evaluation rolls out thousands of skills in chunks.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import Any

import gymnasium as gym
import numpy as np
import torch

EnvFactory = Callable[[], gym.Env[Any, Any]]

_pool: dict[str, list[gym.Env[Any, Any]]] = {}
_pool_lock = threading.Lock()


def _stacked(observations: Iterable[np.ndarray]) -> torch.Tensor:
    """One observation per env -> (n, obs_dim) float32."""
    return torch.as_tensor(np.stack(list(observations)), dtype=torch.float32)


class LockstepEnvs:
    """n envs of one kind; reset() -> (n, obs_dim), step(actions (n, a)) -> (n, obs_dim).

    Episodes are not auto-reset: callers count steps and call reset(), like BatchedPlanar.
    ``close()`` returns the envs to the pool for the next user.
    """

    max_batch = 64  # rollouts of more skills are chunked (memory and pool size)

    def __init__(self, key: str, factory: EnvFactory, n_envs: int) -> None:
        self.key = key
        self.n_envs = n_envs
        with _pool_lock:
            free = _pool.setdefault(key, [])
            self.envs = [free.pop() for _ in range(min(n_envs, len(free)))]
        self.envs += [factory() for _ in range(n_envs - len(self.envs))]

    def reset(self) -> torch.Tensor:
        return _stacked(e.reset(seed=0)[0] for e in self.envs)

    def reset_to(self, starts: torch.Tensor) -> torch.Tensor:
        """Each env started at its row of ``starts`` (full observations), as far as the env can
        (its ``reset(options={"start_obs": row})``); for envs that declare ``can_reset_to``."""
        rows = starts.detach().cpu().numpy()
        return _stacked(
            e.reset(seed=0, options={"start_obs": row})[0]
            for e, row in zip(self.envs, rows, strict=True)
        )

    def step(self, action: torch.Tensor) -> torch.Tensor:
        a = action.detach().cpu().numpy()
        return _stacked(e.step(row)[0] for e, row in zip(self.envs, a, strict=True))

    def close(self) -> None:
        with _pool_lock:
            _pool.setdefault(self.key, []).extend(self.envs)
        self.envs = []

    def __enter__(self) -> LockstepEnvs:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
