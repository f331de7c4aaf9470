"""DADS pretraining (Sharma et al. 2020): skill dynamics q(s' - s | s, z) and its RL reward.

The skill-dynamics model is a mixture of Gaussians over the one-step change of the
discriminator features; the RL reward is DADS's
    log q(Δ | s, z) − log (1/L) Σ_l q(Δ | s, z_l),   z_l ~ U[0, 1]^d,
which rewards transitions this skill predicts well and other skills do not. The original uses
SAC; we keep the shared TD3 learner (``trainer.pretrain.loop``), so CIC and DADS differ only in the
objective. For matching, r_int = log q(s' − s | s, z) (``SkillDynamics.reward``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trainer.agents.dads_dynamics import DynamicsShape, SkillDynamics
from trainer.common.config import knob
from trainer.envs import EnvSpec
from trainer.pretrain.loop import (
    PretrainConfig,
    PretrainResult,
    ProgressFn,
    RewardInputs,
    run_pretraining,
)


@dataclass
class DADSConfig(PretrainConfig):
    # (the library check refuses more than 64 components: trainer.library.check)
    components: int = knob(4, ge=1, le=64, doc="Gaussians of the skill-dynamics mixture")
    n_prior: int = knob(64, ge=1, doc="L alternative skills in the reward's denominator")
    fixed_std: float | None = knob(
        None, gt=0.0, doc="std of every component (None: learned per component)"
    )

    algo = "dads"


class DADSObjective:
    def __init__(self, cfg: DADSConfig, spec: EnvSpec) -> None:
        low, high = spec.disc_bounds()
        self.cfg = cfg
        shape = DynamicsShape(
            spec.disc_dim, cfg.skill_dim, cfg.disc_hidden, cfg.components, cfg.fixed_std
        )
        # Deltas in units of the env's typical one-step move, so the density is well scaled.
        self.module = SkillDynamics(shape, low, high, delta_scale=spec.step_scale)
        self.opt = torch.optim.Adam(self.module.parameters(), lr=cfg.disc_lr)

    def update(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> dict[str, float]:
        loss, metrics = self.module.loss(s, s_next, z)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {f"dyn_{k}": float(v) for k, v in metrics.items()}

    def rl_reward(
        self, batch: RewardInputs, gen: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        # DADS has no exploration term: obs_next is unused
        r = self.module.rl_reward(batch.s, batch.s_next, batch.z, gen, self.cfg.n_prior)
        return r, {"reward_dads": float(r.mean())}


def pretrain_dads(cfg: DADSConfig, progress: ProgressFn | None = None) -> PretrainResult:
    """Train a DADS skill library; deterministic for a given config (seeded, single thread)."""
    return run_pretraining(cfg, lambda spec: DADSObjective(cfg, spec), progress)
