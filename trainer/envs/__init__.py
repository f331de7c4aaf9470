"""Environments: each declares its features, bounds and horizon (an EnvSpec)."""

from __future__ import annotations

from typing import Protocol

import torch

from trainer.envs.base import EnvSpec, Feature, TaskReward
from trainer.envs.planar import PLANAR, BatchedPlanar, PlanarEnv

from trainer.envs.fetch import (  # isort: skip  (after base, which it imports)
    FETCH_PUSH, FETCH_REACH, FetchPushPrimitivesEnv, FetchReachEnv,
)

ENV_SPECS: dict[str, EnvSpec] = {s.name: s for s in (PLANAR, FETCH_REACH, FETCH_PUSH)}


class BatchedEnv(Protocol):
    """n envs as one: reset() -> (n, obs_dim), step(actions) -> (n, obs_dim); no auto-reset."""

    n_envs: int

    def reset(self) -> torch.Tensor: ...
    def step(self, action: torch.Tensor) -> torch.Tensor: ...
    def close(self) -> None: ...


def get_env_spec(name: str) -> EnvSpec:
    try:
        return ENV_SPECS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r}; known: {', '.join(sorted(ENV_SPECS))}") from None


def can_reset_to(spec: EnvSpec) -> bool:
    """Whether the env's batched form can start episodes at given states (``reset_to``)."""
    return spec.name == PLANAR.name


def batch_limit(spec: EnvSpec) -> int:
    """Most envs one batched env should hold: torch batches are free, MuJoCo copies are not."""
    from trainer.envs.batched import LockstepEnvs

    return 1 << 20 if spec.name == PLANAR.name else LockstepEnvs.max_batch


def make_batched_env(spec: EnvSpec, n: int) -> BatchedEnv:
    """The fastest batched implementation of an env: torch for planar, lockstep MuJoCo for Fetch."""
    from trainer.envs.batched import LockstepEnvs

    if spec.name == PLANAR.name:
        return BatchedPlanar(n)
    if spec.name == FETCH_REACH.name:
        return LockstepEnvs(spec.name, FetchReachEnv, n)
    if spec.name == FETCH_PUSH.name:
        return LockstepEnvs(spec.name, FetchPushPrimitivesEnv, n)
    raise ValueError(f"no batched implementation of env {spec.name!r}")


__all__ = ["ENV_SPECS", "BatchedEnv", "EnvSpec", "FETCH_PUSH", "FETCH_REACH", "Feature", "PLANAR",
           "BatchedPlanar", "FetchPushPrimitivesEnv", "FetchReachEnv", "PlanarEnv", "TaskReward",
           "batch_limit", "can_reset_to", "get_env_spec", "make_batched_env"]
