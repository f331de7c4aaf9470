"""Environments: each declares its features, bounds and horizon (an EnvSpec)."""

from __future__ import annotations

from trainer.envs.base import EnvSpec, Feature
from trainer.envs.planar import PLANAR, BatchedPlanar, PlanarEnv

ENV_SPECS: dict[str, EnvSpec] = {PLANAR.name: PLANAR}


def get_env_spec(name: str) -> EnvSpec:
    try:
        return ENV_SPECS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r}; known: {', '.join(sorted(ENV_SPECS))}") from None


__all__ = ["ENV_SPECS", "EnvSpec", "Feature", "PLANAR", "BatchedPlanar", "PlanarEnv", "get_env_spec"]
