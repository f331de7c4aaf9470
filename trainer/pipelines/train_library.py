"""Pretrain a skill library and write it as an artifact: the one path from config to version."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from trainer.agents.actor_critic import SkillActor
from trainer.agents.dads_dynamics import SkillDynamics
from trainer.common.config import check_overrides
from trainer.envs import EnvSpec, get_env_spec
from trainer.library.format import write_library
from trainer.models.dynamics import DynamicsConfig, DynamicsEnsemble, dynamics_entry, fit_dynamics
from trainer.models.imagine import rollout_error, skill_dynamics_r2
from trainer.pretrain.cic import CICConfig, pretrain_cic
from trainer.pretrain.dads import DADSConfig, pretrain_dads
from trainer.pretrain.loop import PretrainConfig, PretrainResult, ProgressFn
from trainer.selection.default_metric import selection_entry

CONFIGS: dict[str, type[PretrainConfig]] = {"cic": CICConfig, "dads": DADSConfig}

# DADS scores every candidate against every canonical point (no closed form): fewer samples.
DADS_SAMPLES = {"n_pearson": 256, "n_canonical": 32}


def make_config(algo: str, env: str, **overrides: Any) -> PretrainConfig:
    """The config for (algo, env): the env's defaults (``EnvSpec.pretrain_defaults``), then
    explicit overrides (None = default), checked against the config's declaration (names,
    types and bounds: ``trainer.common.config.check_overrides``)."""
    if algo not in CONFIGS:
        raise ValueError(f"unknown algo {algo!r}; known: {', '.join(CONFIGS)}")
    spec = get_env_spec(env)
    cls = CONFIGS[algo]
    given = {k: v for k, v in overrides.items() if v is not None}
    checked = check_overrides(cls, given, what=f"{algo} hyperparameters", exclude=("env",))
    # An env default that the algorithm does not have (apt_weight for DADS) does not apply.
    names = {f.name for f in dataclasses.fields(cls)}
    defaults = {k: v for k, v in spec.pretrain_defaults.items() if k in names}
    return cls(env=env, **{**defaults, **checked})


def recommended_matching(cfg: PretrainConfig) -> dict[str, Any]:
    """EPIC sampling that matches the pairs the discriminator was trained on (docs/decisions.md)."""
    if cfg.pair_mode == "step":
        # One step moves a feature by at most the env's step_scale per axis: local pairs on that
        # scale, canonical samples of both terms centred on the first state (near
        # shaping-invariant; docs/decisions.md), plus the env's own local-matching choices.
        spec = get_env_spec(cfg.env)
        out: dict[str, Any] = {
            "kind": "local",
            "local_scale": spec.step_scale,
            "anchor": "first",
            **spec.local_matching,
        }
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
    cfg: PretrainConfig,
    out: str | Path,
    progress: ProgressFn | None = None,
    extra: dict[str, Any] | None = None,
) -> tuple[Path, PretrainResult]:
    result = pretrain(cfg, progress)
    if not result.completed:
        raise InterruptedError("pretraining was stopped before it finished")
    last = result.metrics[-1] if result.metrics else {}
    spec = get_env_spec(cfg.env)
    dynamics = fit_library_dynamics(cfg, spec, result.transitions, result.actor)
    r2 = model_r2(cfg, spec, result, dynamics)
    path = write_library(
        out,
        env=spec,
        actor=result.actor,
        discriminator=result.discriminator,
        algo=cfg.algo,
        hyperparameters=cfg.to_dict(),
        matching=recommended_matching(cfg),
        seed=cfg.seed,
        training={
            "env_steps": result.env_steps,
            "updates": result.updates,
            "wall_s": round(result.wall_s, 1),
            "final_metrics": last,
            "pair_mode": cfg.pair_mode,
        },
        extra={**(extra or {}), "selection": selection_entry(cfg.env, cfg.algo, r2)},
        replay=result.replay,
        transitions=result.transitions,
        dynamics=dynamics,
    )
    return path, result


def model_r2(
    cfg: PretrainConfig,
    spec: EnvSpec,
    result: PretrainResult,
    dynamics: tuple[DynamicsEnsemble, dict[str, Any]] | None,
) -> float | None:
    """How well the library's model predicts the change of the features task rewards see
    (None: it has none): the ensemble's held-out R^2, or for DADS without one its skill
    dynamics' R^2 on the kept transitions."""
    if dynamics is not None:
        held_out = dynamics[1]["held_out"]
        got = held_out.get("feature_r2")
        return float(held_out["r2"] if got is None else got)
    t = result.transitions
    if cfg.algo != "dads" or "obs" not in t or not isinstance(result.discriminator, SkillDynamics):
        return None
    feats = spec.disc_state(t["obs"]), spec.disc_state(t["next_obs"])
    return skill_dynamics_r2(result.discriminator, *feats, t["skill"])


def fit_library_dynamics(
    cfg: PretrainConfig, spec: EnvSpec, transitions: dict[str, torch.Tensor], actor: SkillActor
) -> tuple[DynamicsEnsemble, dict[str, Any]] | None:
    """The dynamics ensemble of a library, fitted on its kept transitions, with the manifest
    entry that records the fit. DADS libraries get one too: their skill dynamics can imagine a
    skill alone, but the ensemble with the policy predicts far better (docs/decisions.md)."""
    if not cfg.dynamics_steps or not transitions:
        return None
    fit_cfg = DynamicsConfig(steps=cfg.dynamics_steps, seed=cfg.seed)
    low, high = spec.obs_bounds()
    t = transitions
    model, report = fit_dynamics(
        t["obs"], t["action"], t["next_obs"], low, high, fit_cfg, features=spec.disc_state
    )
    return model, dynamics_entry(fit_cfg, report, rollout_error(model, actor, spec, seed=cfg.seed))
