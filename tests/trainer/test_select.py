"""Skill selection methods and sequencing helpers."""

from __future__ import annotations

import pytest
import torch

from trainer.agents.cic_discriminator import CICDiscriminator, DiscriminatorShape
from trainer.epic import CICMatchingContext, SamplingConfig, make_samples
from trainer.selection.methods import METHODS
from trainer.selection.search import (
    select,
    select_cem,
    select_gd,
    select_grid,
    select_random,
    select_sequence,
    select_sequence_rollout,
)

Z0 = torch.tensor([0.2, 0.7, 0.9])


def quadratic(z0: torch.Tensor):  # noqa: ANN201
    def loss(z: torch.Tensor) -> torch.Tensor:
        return ((z - z0.to(z.dtype)) ** 2).sum(dim=-1)

    return loss


class Recorder:
    """Wraps a loss and remembers every candidate it scored."""

    def __init__(self, fn) -> None:  # noqa: ANN001
        self.fn = fn
        self.seen: list[torch.Tensor] = []

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        self.seen.append(z.detach().clone())
        return self.fn(z)

    @property
    def all(self) -> torch.Tensor:
        return torch.cat(self.seen)


@pytest.mark.parametrize(("method", "tol"), [("cem", 0.03), ("random", 0.15), ("gd", 0.02)])
def test_methods_find_interior_minimum(method: str, tol: float) -> None:
    res = select(method, quadratic(Z0), 3, seed=0)
    assert res.method == method
    assert torch.dist(torch.tensor(res.skill), Z0) < tol
    assert res.loss == pytest.approx(float(quadratic(Z0)(torch.tensor([res.skill]))[0]), abs=1e-6)
    assert res.env_samples == 0 and res.elapsed_ms > 0


def test_candidates_scored() -> None:
    rec = Recorder(quadratic(Z0))
    assert select_cem(rec, 3).candidates_scored == 5000 == rec.all.shape[0]
    assert select_random(quadratic(Z0), 3).candidates_scored == 5000
    assert select_random(quadratic(Z0), 3, n_candidates=100).candidates_scored == 100
    assert select_gd(quadratic(Z0), 3, steps=20).candidates_scored == 21
    assert select_gd(quadratic(Z0), 3, steps=20, restarts=4).candidates_scored == 84
    assert select_grid(quadratic(Z0), 3).candidates_scored == 10


def test_cem_returns_best_seen_not_last_iteration() -> None:
    calls = [0]

    def drifting(z: torch.Tensor) -> torch.Tensor:
        # Later iterations are uniformly worse, so the best ever seen is in iteration 0.
        calls[0] += 1
        return quadratic(Z0)(z) + 10.0 * calls[0]

    res = select_cem(drifting, 3, seed=1)
    assert res.history is not None and len(res.history) == 5
    assert res.history[-1] > res.history[0]
    assert res.loss == min(res.history) == res.history[0]


@pytest.mark.parametrize("method", sorted(METHODS))
def test_skills_stay_in_support_when_minimum_is_outside(method: str) -> None:
    # Bug 3 of the reference: CEM and GD left [0, 1]^d.
    outside = torch.tensor([1.6, -0.4, 0.5])
    rec = Recorder(quadratic(outside))
    res = select(method, rec, 3, seed=0)
    seen = rec.all
    assert float(seen.min()) >= 0.0 and float(seen.max()) <= 1.0
    assert all(0.0 <= x <= 1.0 for x in res.skill)
    if method in ("cem", "gd"):
        assert torch.dist(torch.tensor(res.skill), torch.tensor([1.0, 0.0, 0.5])) < 0.03


def test_custom_support_box() -> None:
    low, high = torch.tensor([-1.0, 2.0]), torch.tensor([1.0, 5.0])
    target = torch.tensor([0.3, 9.0])  # second coordinate outside
    for method in sorted(METHODS):
        rec = Recorder(quadratic(target))
        res = select(method, rec, 2, low=low, high=high, seed=0)
        assert bool(((rec.all >= low) & (rec.all <= high)).all())
        if method != "grid":
            assert res.skill[1] == pytest.approx(5.0, abs=0.05)


def test_grid_is_the_diagonal_sweep() -> None:
    rec = Recorder(quadratic(torch.full((4,), 0.62)))
    res = select_grid(rec, 4)
    expected = torch.tensor([[k / 9] * 4 for k in range(10)])
    torch.testing.assert_close(rec.all, expected)
    assert res.skill == pytest.approx([6 / 9] * 4)


@pytest.mark.parametrize("method", sorted(METHODS))
def test_deterministic_under_seed(method: str) -> None:
    a = select(method, quadratic(Z0), 3, seed=7, **({"steps": 30} if method == "gd" else {}))
    b = select(method, quadratic(Z0), 3, seed=7, **({"steps": 30} if method == "gd" else {}))
    assert a.skill == b.skill and a.loss == b.loss
    if method in ("cem", "random"):
        assert select(method, quadratic(Z0), 3, seed=8).skill != a.skill


def test_generator_seed_accepted() -> None:
    a = select_random(quadratic(Z0), 3, seed=torch.Generator().manual_seed(3))
    b = select_random(quadratic(Z0), 3, seed=3)
    assert a.skill == b.skill


def test_nan_losses_never_win() -> None:
    def loss(z: torch.Tensor) -> torch.Tensor:
        out = quadratic(Z0)(z)
        return torch.where(z[:, 0] > 0.5, torch.full_like(out, float("nan")), out)

    for method in ("random", "cem", "grid"):
        res = select(method, loss, 3)
        assert res.loss == res.loss  # not NaN
        assert res.skill[0] <= 0.5


def test_gd_does_not_touch_loss_parameters() -> None:
    lin = torch.nn.Linear(3, 1)
    select_gd(lambda z: lin(z).squeeze(-1), 3, steps=5)
    assert all(p.grad is None for p in lin.parameters())


def test_dispatcher_rejects_unknown_method_and_budget() -> None:
    with pytest.raises(ValueError, match="cem, random, gd, grid"):
        select("bayesopt", quadratic(Z0), 3)
    with pytest.raises(TypeError):
        select("grid", quadratic(Z0), 3, n_candidates=5)
    with pytest.raises(ValueError):
        select("random", lambda z: z.sum(), 3)  # wrong loss shape


def test_select_sequence_offline() -> None:
    targets = [torch.tensor([0.1, 0.1]), torch.tensor([0.9, 0.4])]
    res = select_sequence([quadratic(t) for t in targets], "cem", 2, seed=0)
    assert len(res) == 2
    for r, t in zip(res, targets, strict=True):
        assert torch.dist(torch.tensor(r.skill), t) < 0.03 and r.env_samples == 0


def test_rollout_sequencing_uses_previous_segment_latter_half() -> None:
    steps = [6, 8, 10, 4]
    rollout_calls: list[tuple[int, list[int]]] = []
    received: dict[int, torch.Tensor | None] = {}

    def rollout(skills: list[list[float]], seg_steps: list[int]) -> torch.Tensor:
        # Tag each state of the last segment with (segment index, time step).
        rollout_calls.append((len(skills), list(seg_steps)))
        last = len(skills) - 1
        t = torch.arange(seg_steps[-1], dtype=torch.float32)
        return torch.stack([torch.full_like(t, float(last)), t], dim=1)

    def make_loss(k: int, pearson: torch.Tensor | None):  # noqa: ANN202
        received[k] = pearson
        return quadratic(torch.tensor([0.1 * (k + 1), 0.5]))

    res = select_sequence_rollout(make_loss, rollout, steps, "grid", 2)
    assert len(res) == 4
    assert received[0] is None
    for k in range(1, 4):
        states = received[k]
        assert states is not None
        n_prev = steps[k - 1]
        assert bool((states[:, 0] == k - 1).all()), f"segment {k} got states of another segment"
        torch.testing.assert_close(
            states[:, 1], torch.arange(n_prev // 2, n_prev, dtype=torch.float32)
        )
    assert rollout_calls == [(1, [6]), (2, [6, 8]), (3, [6, 8, 10])]
    assert [r.env_samples for r in res] == [0, 6, 14, 24]


def test_rollout_sequencing_with_int_steps() -> None:
    def rollout(skills: list[list[float]], seg_steps: list[int]) -> torch.Tensor:
        return torch.zeros(seg_steps[-1], 2)

    res = select_sequence_rollout(
        lambda k, p: quadratic(Z0[:2]), rollout, 5, "random", 2, n_segments=3, n_candidates=50
    )
    assert [r.env_samples for r in res] == [0, 5, 10]
    with pytest.raises(ValueError):
        select_sequence_rollout(lambda k, p: quadratic(Z0[:2]), rollout, 5, "random", 2)


def test_cem_on_cic_fast_path() -> None:
    torch.manual_seed(0)
    low, high = torch.tensor([-128.0, -128.0]), torch.tensor([128.0, 128.0])
    disc = CICDiscriminator(DiscriminatorShape(2, 4, hidden=32, embed=16), low, high)
    smp = make_samples(low, high, SamplingConfig(n_pearson=128, n_canonical=64))
    matcher = CICMatchingContext.build(disc, smp).task_for_reward(
        lambda s, sn: -(sn - torch.tensor([50.0, 50.0])).norm(dim=-1)
    )
    for method in sorted(METHODS):
        res = select(method, matcher.loss, 4, **({"steps": 50} if method == "gd" else {}))
        assert all(0.0 <= x <= 1.0 for x in res.skill)
        again = float(matcher.loss(torch.tensor([res.skill])).detach()[0])
        assert res.loss == pytest.approx(again, abs=1e-6)
    cem = select("cem", matcher.loss, 4)
    assert cem.loss <= select("grid", matcher.loss, 4).loss + 0.05


def test_gd_on_a_constant_task_reward_returns_without_error() -> None:
    """A reward that ignores the state has rho = 0 for every skill; GD must not crash on it."""
    from trainer.selection.search import select_gd

    torch.manual_seed(0)
    low, high = torch.tensor([-1.0, -1.0]), torch.tensor([1.0, 1.0])
    disc = CICDiscriminator(DiscriminatorShape(2, 3, 16, 8), low, high)
    samples = make_samples(low, high, SamplingConfig(n_pearson=32, n_canonical=8))
    ctx = CICMatchingContext.build(disc, samples)
    matcher = ctx.task_for_reward(lambda s, sn: torch.ones(s.shape[0]))
    res = select_gd(matcher.loss, 3, steps=5)
    assert res.loss == pytest.approx(2**-0.5)
