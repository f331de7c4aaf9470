"""Pretrain a skill library and write it as an artifact: the one path from config to version."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trainer.envs import get_env_spec
from trainer.library import write_library
from trainer.pretrain_cic import CICConfig, PretrainResult, ProgressFn, pretrain_cic


def recommended_matching(cfg: CICConfig) -> dict[str, Any]:
    """EPIC sampling that matches the pairs the discriminator was trained on (docs/decisions.md)."""
    if cfg.pair_mode == "step":
        # One action moves at most 10 per axis: local pairs on that scale, canonical samples of
        # both terms centred on the first state (near shaping-invariant; docs/decisions.md).
        return {"kind": "local", "local_scale": 10.0, "anchor": "first"}
    return {"kind": "workspace"}


def train_library(
    cfg: CICConfig, out: str | Path, progress: ProgressFn | None = None,
    extra: dict[str, Any] | None = None,
) -> tuple[Path, PretrainResult]:
    result = pretrain_cic(cfg, progress)
    if not result.completed:
        raise InterruptedError("pretraining was stopped before it finished")
    last = result.metrics[-1] if result.metrics else {}
    path = write_library(
        out,
        env=get_env_spec(cfg.env),
        actor=result.actor,
        discriminator=result.discriminator,
        algo="cic",
        hyperparameters=cfg.to_dict(),
        matching=recommended_matching(cfg),
        seed=cfg.seed,
        training={"env_steps": result.env_steps, "updates": result.updates,
                  "wall_s": round(result.wall_s, 1), "final_metrics": last,
                  "pair_mode": cfg.pair_mode},
        extra=extra,
    )
    return path, result
