"""Canonicalising a reward of s' alone computes the shared canonical term once: the same vector,
bit for bit, as the general path, and the slow reference agrees with both."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.trainer.epic_reference import canonicalize_reference
from trainer.epic import SamplingConfig
from trainer.epic.distance import canonicalize
from trainer.epic.sampling import make_samples
from trainer.spec import compile_expression

SCHEMA = {"pos": 2}
LOW, HIGH = torch.tensor([-10.0, -10.0]), torch.tensor([10.0, 10.0])


@pytest.mark.parametrize(
    "sampling",
    [
        {"kind": "local", "anchor": "first", "local_scale": 2.0},
        {"kind": "local", "anchor": "each", "local_scale": 2.0},
        {"kind": "workspace"},
    ],
)
@pytest.mark.parametrize("expr", ["-dist(pos, [3, -2])", "pos.x - prev.pos.x"])
def test_sharing_changes_no_number(sampling: dict[str, object], expr: str) -> None:
    cfg = SamplingConfig.from_dict({"n_pearson": 48, "n_canonical": 12, **sampling})
    samples = make_samples(LOW, HIGH, cfg, dtype=torch.float64)
    reward = compile_expression(expr, SCHEMA)

    def general(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return reward(s, s_next)  # no ``uses_prev``: the general path, both terms evaluated

    fast = canonicalize(reward, samples, max_pairs=64)
    assert torch.equal(fast, canonicalize(general, samples, max_pairs=64))
    np.testing.assert_allclose(fast.numpy(), canonicalize_reference(reward, samples), rtol=1e-10)


def test_a_reward_of_s_next_alone_is_evaluated_half_as_often() -> None:
    cfg = SamplingConfig.from_dict(
        {"n_pearson": 32, "n_canonical": 8, "kind": "local", "anchor": "first"}
    )
    samples = make_samples(LOW, HIGH, cfg, dtype=torch.float64)
    reward = compile_expression("-dist(pos, [3, -2])", SCHEMA)
    assert samples.anchor == "first" and not reward.uses_prev
    counted = {"fast": 0, "general": 0}

    class Counting:
        def __init__(self, key: str, uses_prev: bool) -> None:
            self.key, self.uses_prev = key, uses_prev

        def __call__(self, s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
            counted[self.key] += s.shape[0]
            return reward(s, s_next)

    canonicalize(Counting("fast", False), samples)
    canonicalize(Counting("general", True), samples)
    n, m = samples.n, samples.m
    assert counted == {"fast": n * (m + 1), "general": n * (2 * m + 1)}


def test_the_chunk_size_changes_no_number() -> None:
    cfg = SamplingConfig.from_dict({"n_pearson": 64, "n_canonical": 16, "kind": "local"})
    samples = make_samples(LOW, HIGH, cfg)
    reward = compile_expression("-dist(pos, [3, -2]) + 0.1 * (pos.x - prev.pos.x)", SCHEMA)
    whole = canonicalize(reward, samples)
    for pairs in (16, 100, 1024):
        assert torch.equal(canonicalize(reward, samples, max_pairs=pairs), whole)
