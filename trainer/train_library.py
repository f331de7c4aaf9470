"""Pretrain a skill library and write it as an artifact: the one path from config to version."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from trainer.envs import get_env_spec
from trainer.library import write_library
from trainer.pretrain import PretrainConfig, PretrainResult, ProgressFn
from trainer.pretrain_cic import CICConfig, pretrain_cic
from trainer.pretrain_dads import DADSConfig, pretrain_dads

CONFIGS: dict[str, type[PretrainConfig]] = {"cic": CICConfig, "dads": DADSConfig}

# Per-env choices for local EPIC sampling, measured on that env's dev goals only
# (docs/decisions.md): on planar, offsets drawn from the library's own stored transitions.
# Fetch keeps the uniform cube it was measured with.
LOCAL_MATCHING: dict[str, dict[str, Any]] = {"planar": {"offsets": "transitions"}}

# DADS scores every candidate against every canonical point (no closed form): fewer samples.
DADS_SAMPLES = {"n_pearson": 256, "n_canonical": 32}


# Per-env defaults sized for this 2-core CPU (docs/benchmarks.md has the wall times). MuJoCo
# steps are dear, so the Fetch envs run fewer copies and more updates per iteration.
ENV_DEFAULTS: dict[str, dict[str, Any]] = {
    # Episodes start anywhere in the box: the discriminator then sees transitions from the whole
    # box EPIC samples, and every skill heads for its end point from anywhere (docs/decisions.md).
    "planar": {"start_states": "uniform"},
    # At these budgets the APT term, and the positive logit on 2 of 3 seeds, drove every Reach
    # skill into one corner of the box; the contrastive logit alone spreads them
    # (docs/decisions.md, "No APT on Fetch; the contrastive logit").
    "fetch_reach": {"skill_dim": 8, "steps": 160_000, "n_envs": 16, "batch_size": 256,
                    "buffer_size": 160_000, "learning_starts": 4_096, "expl_decay_steps": 60_000,
                    "apt_weight": 0.0, "logit_reward": "contrastive"},
    "fetch_push": {"skill_dim": 4, "steps": 8_000, "n_envs": 8, "batch_size": 256,
                   "buffer_size": 20_000, "learning_starts": 1_024, "expl_decay_steps": 4_000,
                   "updates_per_iter": 8.0, "disc_hidden": 16, "apt_weight": 0.0,
                   "logit_reward": "contrastive"},
}


def make_config(algo: str, env: str, **overrides: Any) -> PretrainConfig:
    """The config for (algo, env): the env's defaults, then explicit overrides (None = default)."""
    if algo not in CONFIGS:
        raise ValueError(f"unknown algo {algo!r}; known: {', '.join(CONFIGS)}")
    get_env_spec(env)
    cls = CONFIGS[algo]
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "env"}
    given = {k: v for k, v in overrides.items() if v is not None}
    unknown = sorted(set(given) - set(fields))
    if unknown:
        raise ValueError(f"unknown {algo} hyperparameters {unknown}; valid: {', '.join(sorted(fields))}")
    for name, value in given.items():
        _check_type(name, value, fields[name].default)
    # An env default that the algorithm does not have (apt_weight for DADS) does not apply.
    defaults = {k: v for k, v in ENV_DEFAULTS.get(env, {}).items() if k in fields}
    return cls(env=env, **{**defaults, **given})


def _check_type(name: str, value: Any, default: Any) -> None:
    """Overrides from the CLI arrive as parsed JSON: a number where a number goes, and so on."""
    if default is None or default is dataclasses.MISSING:  # optional: no type to hold it to
        return
    number = not isinstance(value, bool)  # JSON true is no number
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = number and isinstance(value, int)
    elif isinstance(default, float):  # an int is a fine float
        ok = number and isinstance(value, (int, float))
    else:
        ok = isinstance(value, type(default))
    if not ok:
        raise ValueError(f"hyperparameter {name} must be {type(default).__name__}, "
                         f"got {value!r}")


def recommended_matching(cfg: PretrainConfig) -> dict[str, Any]:
    """EPIC sampling that matches the pairs the discriminator was trained on (docs/decisions.md)."""
    if cfg.pair_mode == "step":
        # One step moves a feature by at most the env's step_scale per axis: local pairs on that
        # scale, canonical samples of both terms centred on the first state (near
        # shaping-invariant; docs/decisions.md).
        out: dict[str, Any] = {"kind": "local", "local_scale": get_env_spec(cfg.env).step_scale,
                               "anchor": "first", **LOCAL_MATCHING.get(cfg.env, {})}
    else:
        out = {"kind": "workspace"}
    if cfg.algo == "dads":
        out.update(DADS_SAMPLES)
    return out


def pretrain(cfg: PretrainConfig, progress: ProgressFn | None = None) -> PretrainResult:
    if isinstance(cfg, DADSConfig):
        return pretrain_dads(cfg, progress)
    if isinstance(cfg, CICConfig):
        return pretrain_cic(cfg, progress)
    raise TypeError(f"no pretraining for {type(cfg).__name__}")


def train_library(
    cfg: PretrainConfig, out: str | Path, progress: ProgressFn | None = None,
    extra: dict[str, Any] | None = None,
) -> tuple[Path, PretrainResult]:
    result = pretrain(cfg, progress)
    if not result.completed:
        raise InterruptedError("pretraining was stopped before it finished")
    last = result.metrics[-1] if result.metrics else {}
    path = write_library(
        out,
        env=get_env_spec(cfg.env),
        actor=result.actor,
        discriminator=result.discriminator,
        algo=cfg.algo,
        hyperparameters=cfg.to_dict(),
        matching=recommended_matching(cfg),
        seed=cfg.seed,
        training={"env_steps": result.env_steps, "updates": result.updates,
                  "wall_s": round(result.wall_s, 1), "final_metrics": last,
                  "pair_mode": cfg.pair_mode},
        extra=extra,
        replay=result.replay,
    )
    return path, result
