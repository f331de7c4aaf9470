"""Slow, obviously-correct EPIC references the fast paths of trainer.epic are tested against.

``GenericMatcher`` is the slow exact path for any skill-conditioned r_int(s, s', z): it
canonicalises r_int(., ., z_k) per candidate with trainer.epic.canonicalize. The ``*_reference``
functions are loop implementations (explicit loops over the Pearson pairs, literal means over the
canonical states, textbook Pearson in numpy).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor

from trainer.epic.cic import param_dtype
from trainer.epic.distance import (
    DEFAULT_MAX_PAIRS,
    RewardFn,
    canonicalize,
    pearson_distance_batched,
)
from trainer.epic.sampling import EpicSamples

SkillRewardFn = Callable[[Tensor, Tensor, Tensor], Tensor]
"""r(s (B, d), s_next (B, d), z (B, skill_dim)) -> (B,)."""


def _with_skill(reward_fn_z: SkillRewardFn, z: Tensor, s: Tensor, s_next: Tensor) -> Tensor:
    return reward_fn_z(s, s_next, z.to(s.dtype).expand(s.shape[0], -1))


class GenericMatcher:
    """EPIC loss for any skill-conditioned reward: canonicalises r_int(., ., z_k) per candidate.

    Cost O(K N M) reward evaluations. Gradients w.r.t. z are tracked only if z requires grad
    (memory then grows with N M per candidate).
    """

    def __init__(
        self,
        reward_fn_z: SkillRewardFn,
        samples: EpicSamples,
        c_ext: Tensor,
        max_pairs: int = DEFAULT_MAX_PAIRS,
    ) -> None:
        if c_ext.shape != (samples.n,):
            raise ValueError(f"c_ext must be ({samples.n},), got {tuple(c_ext.shape)}")
        self.reward_fn_z = reward_fn_z
        self.samples = samples
        self.c_ext = c_ext.detach().to(torch.float64)
        self.max_pairs = max_pairs

    def canonical_intrinsic(self, z: Tensor) -> Tensor:
        """C(r_int(., ., z_k)) for every candidate, (K, N)."""
        z = torch.atleast_2d(z)
        with torch.set_grad_enabled(torch.is_grad_enabled() and z.requires_grad):
            rows = [
                canonicalize(
                    functools.partial(_with_skill, self.reward_fn_z, zk),
                    self.samples,
                    self.max_pairs,
                )
                for zk in z
            ]
        return torch.stack(rows)

    def loss(self, z: Tensor) -> Tensor:
        return pearson_distance_batched(self.canonical_intrinsic(z), self.c_ext)

    __call__ = loss


def _canonical_states_literal(samples: EpicSamples, x: Tensor) -> Tensor:
    """The M canonical next-states of one state x, built one by one."""
    if samples.mode == "shared":
        return samples.canonical
    rows = []
    for j in range(samples.m):
        y = x + samples.canonical[j]
        if samples.clip_low is not None and samples.clip_high is not None:
            y = torch.maximum(torch.minimum(y, samples.clip_high), samples.clip_low)
        rows.append(y)
    return torch.stack(rows)


def canonicalize_reference(reward_fn: RewardFn, samples: EpicSamples) -> np.ndarray:
    """C(r) with an explicit loop over the Pearson pairs and literal means over j."""
    m, gamma = samples.m, samples.gamma
    out = np.empty(samples.n, dtype=np.float64)
    with torch.no_grad():
        for i in range(samples.n):
            s_i, sn_i = samples.s[i], samples.s_next[i]
            direct = float(reward_fn(s_i[None], sn_i[None])[0])
            x_next = _canonical_states_literal(samples, s_i if samples.anchor == "first" else sn_i)
            x_s = _canonical_states_literal(samples, s_i)
            mean_next = float(reward_fn(sn_i.repeat(m, 1), x_next).double().sum()) / m
            mean_s = float(reward_fn(s_i.repeat(m, 1), x_s).double().sum()) / m
            out[i] = direct + gamma * mean_next - mean_s
    return out


def pearson_distance_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Textbook Pearson, rho = 0 for an exactly constant vector, clipped, then the EPIC distance."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ac, bc = a - a.mean(), b - b.mean()
    na, nb = float(np.sqrt((ac * ac).sum())), float(np.sqrt((bc * bc).sum()))
    rho = 0.0 if na == 0.0 or nb == 0.0 else float((ac * bc).sum()) / (na * nb)
    rho = min(1.0, max(-1.0, rho))
    return math.sqrt((1.0 - rho) / 2.0)


def epic_distance_reference(r_a: RewardFn, r_b: RewardFn, samples: EpicSamples) -> float:
    return pearson_distance_reference(
        canonicalize_reference(r_a, samples), canonicalize_reference(r_b, samples)
    )


def cic_loss_reference(disc: Any, z: Tensor, r_ext: RewardFn, samples: EpicSamples) -> float:
    """EPIC loss of one skill z (skill_dim,) with the full critic disc.reward on every pair."""
    z = torch.as_tensor(z).to(param_dtype(disc)).flatten()
    samples = samples.to(param_dtype(disc))

    def r_int(s: Tensor, s_next: Tensor) -> Tensor:
        return cast(Tensor, disc.reward(s, s_next, z))

    return epic_distance_reference(r_int, r_ext, samples)
