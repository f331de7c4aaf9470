"""CIC pretraining (Laskin et al. 2022): the contrastive discriminator and its RL reward.

RL reward = kNN particle entropy (APT) of the reached state + the discriminator's
positive logit. Without the logit term every skill ends in the same place and the
discriminator stays at chance (measured), so both weights default to 1. The TD3 loop
itself is ``trainer.pretrain.run_pretraining``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch

from trainer.agents.cic_discriminator import (
    CICDiscriminator,
    DiscInputs,
    DiscriminatorShape,
    check_disc_inputs,
)
from trainer.envs import EnvSpec
from trainer.pretrain import (
    PairMode,
    PretrainConfig,
    PretrainResult,
    ProgressFn,
    run_pretraining,
    skill_support,
)

__all__ = [
    "CICConfig",
    "CICObjective",
    "PairMode",
    "PretrainResult",
    "ProgressFn",
    "apt_reward",
    "pretrain_cic",
    "skill_support",
]


LogitReward = Literal["positive", "contrastive"]


@dataclass
class CICConfig(PretrainConfig):
    embed: int = 64
    temperature: float = 0.5
    knn_k: int = 16
    apt_weight: float = 1.0
    logit_weight: float = 1.0
    # "positive": the skill's own logit <g, h(z)>/T. "contrastive": that logit minus the
    # log-mean-exp of the logits of the batch's other skills, i.e. log q(z|s,s') - log p(z):
    # a transition every skill makes (a corner) earns nothing.
    logit_reward: LogitReward = "positive"
    # What the discriminator sees: the pair (s, s'), or only the state reached s'.
    disc_inputs: DiscInputs = "pair"

    algo = "cic"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_disc_inputs(self.disc_inputs)  # before any env is built (a 422 for jobs)


class RunningMean:
    def __init__(self) -> None:
        self.mean = 1.0
        self.count = 0

    def update(self, x: float) -> float:
        self.count += 1
        self.mean += (x - self.mean) / min(self.count, 1000)
        return self.mean


def apt_reward(x: torch.Tensor, k: int, scale: RunningMean) -> torch.Tensor:
    """Particle-entropy reward: log(1 + mean distance to the k nearest states in the batch)."""
    d = torch.cdist(x, x)
    knn = d.topk(k + 1, dim=1, largest=False).values[:, 1:].mean(dim=1)
    return torch.log1p(knn / max(scale.update(float(knn.mean())), 1e-8))


class CICObjective:
    """Contrastive (CPC) discriminator; RL reward = APT entropy + positive logit."""

    def __init__(self, cfg: CICConfig, spec: EnvSpec) -> None:
        low, high = spec.disc_bounds()
        self.cfg = cfg
        self.module = CICDiscriminator(
            DiscriminatorShape(
                spec.disc_dim,
                cfg.skill_dim,
                cfg.disc_hidden,
                cfg.embed,
                cfg.temperature,
                cfg.disc_inputs,
            ),
            low,
            high,
        )
        self.opt = torch.optim.Adam(self.module.parameters(), lr=cfg.disc_lr)
        self.apt_scale = RunningMean()

    def update(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> dict[str, float]:
        loss, acc = self.module.contrastive_loss(s, s_next, z)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {"disc_loss": loss.item(), "disc_acc": acc.item()}

    @torch.no_grad()
    def rl_reward(
        self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor, gen: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        r_apt = (
            apt_reward(self.module.normalize_state(s_next), self.cfg.knn_k, self.apt_scale)
            if self.cfg.apt_weight
            else torch.zeros(s.shape[0])
        )
        if self.cfg.logit_reward == "contrastive":
            logits = self.module.contrastive_logits(s, s_next, z)
            r_logit = logits.diagonal() - torch.logsumexp(logits, dim=1) + math.log(len(logits))
        else:
            r_logit = self.module.reward(s, s_next, z)
        reward = self.cfg.apt_weight * r_apt + self.cfg.logit_weight * r_logit
        return reward, {"reward_apt": float(r_apt.mean()), "reward_logit": float(r_logit.mean())}


def pretrain_cic(cfg: CICConfig, progress: ProgressFn | None = None) -> PretrainResult:
    """Train a CIC skill library; deterministic for a given config (seeded, single thread)."""
    return run_pretraining(cfg, lambda spec: CICObjective(cfg, spec), progress)
