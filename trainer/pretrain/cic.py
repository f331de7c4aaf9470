"""CIC pretraining (Laskin et al. 2022): the contrastive discriminator and its RL reward.

RL reward = kNN particle entropy (APT) of the reached state + the discriminator's
positive logit. The entropy is over the discriminator's input, or, where the env names
exploration groups, one term per group of the full observation (Kitchen: the hand and each
object apart). Without the logit term every skill ends in the same place and the
discriminator stays at chance (measured), so both weights default to 1. The TD3 loop
itself is ``trainer.pretrain.loop.run_pretraining``.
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
    check_choice,
    check_disc_inputs,
)
from trainer.agents.nets import BoxNormalizer
from trainer.common.config import knob
from trainer.envs import EnvSpec
from trainer.pretrain.loop import (
    PairMode,
    PretrainConfig,
    PretrainResult,
    ProgressFn,
    RewardInputs,
    run_pretraining,
    skill_support,
)

__all__ = [
    "CICConfig",
    "CICObjective",
    "GroupedAPT",
    "PairMode",
    "PretrainResult",
    "ProgressFn",
    "apt_reward",
    "pretrain_cic",
    "skill_support",
]


LogitReward = Literal["positive", "contrastive"]
AptOver = Literal["groups", "disc"]


@dataclass
class CICConfig(PretrainConfig):
    embed: int = knob(64, ge=2, le=512, doc="width of the discriminator's embedding")
    temperature: float = knob(
        0.5, gt=0.0, le=100.0, doc="temperature of the discriminator's contrastive logits"
    )
    knn_k: int = knob(16, ge=1, le=256, doc="neighbours of the kNN particle entropy (APT)")
    apt_weight: float = knob(1.0, ge=0.0, le=1e3, doc="weight of the entropy (APT) reward")
    logit_weight: float = knob(1.0, ge=0.0, le=1e3, doc="weight of the discriminator reward")
    # "positive": the skill's own logit <g, h(z)>/T. "contrastive": that logit minus the
    # log-mean-exp of the logits of the batch's other skills, i.e. log q(z|s,s') - log p(z):
    # a transition every skill makes (a corner) earns nothing.
    logit_reward: LogitReward = knob(
        "positive",
        doc="the discriminator reward: the skill's own logit (positive), or "
        "log q(z|s,s') - log p(z) (contrastive)",
    )
    disc_inputs: DiscInputs = knob(
        "pair", doc="what the CIC discriminator sees: (s, s') or only s'"
    )
    # "groups": the env's exploration groups where it names any (EnvSpec.explore_groups), else
    # the discriminator's input; "disc", always the latter.
    apt_over: AptOver = knob(
        "groups",
        doc="what CIC's entropy term is over: the env's exploration groups "
        "(Kitchen: the hand and each object) or the discriminator's input",
    )

    algo = "cic"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_disc_inputs(self.disc_inputs)  # before any env is built (a 422 for jobs)
        check_choice("apt_over", self.apt_over, AptOver)


class RunningMean:
    def __init__(self) -> None:
        self.mean = 1.0
        self.count = 0

    def update(self, x: float) -> float:
        self.count += 1
        self.mean += (x - self.mean) / min(self.count, 1000)
        return self.mean


def apt_reward(x: torch.Tensor, k: int, scale: RunningMean, floor: float = 1e-8) -> torch.Tensor:
    """Particle-entropy reward: log(1 + mean distance to the k nearest states in the batch),
    over the running mean of that distance (at least ``floor``)."""
    d = torch.cdist(x, x)
    knn = d.topk(k + 1, dim=1, largest=False).values[:, 1:].mean(dim=1)
    return torch.log1p(knn / max(scale.update(float(knn.mean())), floor))


# The smallest distance scale of one exploration group, in its box's [-1, 1] units: an object
# that never moves has a running kNN distance near 0, and its first small motion (0.5% of its
# range) then earns log(2) rather than an unbounded reward.
GROUP_SCALE_FLOOR = 0.01


class GroupedAPT:
    """One particle-entropy term per feature group of the full observation, each over its own
    box and its own running scale, summed (``EnvSpec.explore_groups``)."""

    def __init__(self, spec: EnvSpec, k: int) -> None:
        self.spec, self.k = spec, k
        self.normalizers = [BoxNormalizer(*spec.bounds(g)) for g in spec.explore_groups]
        self.scales = [RunningMean() for _ in spec.explore_groups]

    def __call__(self, obs_next: torch.Tensor) -> torch.Tensor:
        terms = [
            apt_reward(norm(self.spec.project(obs_next, group)), self.k, scale, GROUP_SCALE_FLOOR)
            for group, norm, scale in zip(
                self.spec.explore_groups, self.normalizers, self.scales, strict=True
            )
        ]
        return torch.stack(terms).sum(dim=0)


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
        grouped = cfg.apt_over == "groups" and bool(spec.explore_groups)
        self.grouped_apt = GroupedAPT(spec, cfg.knn_k) if grouped else None

    def update(self, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor) -> dict[str, float]:
        loss, acc = self.module.contrastive_loss(s, s_next, z)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return {"disc_loss": loss.item(), "disc_acc": acc.item()}

    @torch.no_grad()
    def rl_reward(
        self, batch: RewardInputs, gen: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, float]]:
        s, s_next, z, obs_next = batch.s, batch.s_next, batch.z, batch.obs_next
        if not self.cfg.apt_weight:
            r_apt = torch.zeros(s.shape[0])
        elif self.grouped_apt is not None:
            if obs_next is None:
                raise ValueError("this env's exploration groups need the full next observation")
            r_apt = self.grouped_apt(obs_next)
        else:
            r_apt = apt_reward(self.module.normalize_state(s_next), self.cfg.knn_k, self.apt_scale)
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
