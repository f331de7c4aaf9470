"""EPIC: sampling, canonicalisation, invariances, and the fast CIC path against slow references."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

from tests.trainer.epic_reference import (
    GenericMatcher,
    canonicalize_reference,
    cic_loss_reference,
    epic_distance_reference,
    pearson_distance_reference,
)
from trainer.agents.cic_discriminator import CICDiscriminator, DiscriminatorShape
from trainer.epic import (
    CICMatchingContext,
    EpicSamples,
    SamplingConfig,
    batched_pearson_rho,
    canonicalize,
    epic_distance,
    make_samples,
    pearson_distance,
    pearson_distance_batched,
    rho_to_distance,
)

from .conftest import make_sampling_config

LOW = torch.tensor([-128.0, -128.0])
HIGH = torch.tensor([128.0, 128.0])
GOAL = torch.tensor([40.0, -20.0], dtype=torch.float64)
KINDS = ["workspace", "local", "gaussian"]


def small_cfg(
    kind: str = "workspace", seed: int = 0, n: int = 64, m: int = 48, anchor: str = "each"
) -> SamplingConfig:
    return make_sampling_config(
        kind, anchor, n_pearson=n, n_canonical=m, local_scale=20.0, gaussian_sigma=8.0, seed=seed
    )


def make_disc(seed: int = 0, skill_dim: int = 3, temperature: float = 0.5) -> CICDiscriminator:
    torch.manual_seed(seed)
    shape = DiscriminatorShape(2, skill_dim, hidden=32, embed=16, temperature=temperature)
    return CICDiscriminator(shape, LOW, HIGH).double()


def r_goal(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
    return -(s_next - GOAL.to(s_next.dtype)).norm(dim=-1)


def r_other(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
    # Depends on both states, so canonicalisation has work to do.
    return torch.sin(s[:, 0] / 40.0) * s_next[:, 1] / 128.0 + 0.3 * (s_next[:, 0] - s[:, 0]) / 128.0


def potential(x: torch.Tensor) -> torch.Tensor:
    return torch.cos(x[:, 0] / 30.0) * 5.0 + (x[:, 1] / 64.0) ** 2


def shaped(reward, gamma: float):  # noqa: ANN001, ANN202
    def r(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return reward(s, s_next) + gamma * potential(s_next) - potential(s)

    return r


# ------------------------------------------------------------------------------------ sampling


def test_sampling_config_roundtrip_and_key() -> None:
    cfg = SamplingConfig(kind="local", local_scale=5, seed=3)
    assert isinstance(cfg.local_scale, float)
    again = SamplingConfig.from_dict(cfg.to_dict())
    assert again == cfg and again.key() == cfg.key()
    assert (
        SamplingConfig.from_dict({"kind": "local", "local_scale": 5.0, "seed": 3}).key()
        == cfg.key()
    )
    assert SamplingConfig(kind="local", local_scale=5, seed=4).key() != cfg.key()
    assert cfg.key().startswith("local-")


@pytest.mark.parametrize(
    "bad",
    [
        {"kind": "replay"},
        {"n_pearson": 1},
        {"gamma": 1.5},
        {"local_scale": 0},
        {"n_canonical": 2.5},
        {"kind": "local", "offsets": "replay"},
        {"kind": "workspace", "offsets": "transitions"},
        {"kind": "gaussian", "offsets": "transitions"},
    ],
)
def test_sampling_config_rejects_bad_values(bad: dict) -> None:
    with pytest.raises(ValueError):
        SamplingConfig(**bad)


def test_sampling_config_rejects_unknown_fields() -> None:
    with pytest.raises(ValueError, match="unknown"):
        SamplingConfig.from_dict({"kind": "workspace", "n": 3})


@pytest.mark.parametrize("kind", KINDS)
def test_make_samples_deterministic(kind: str) -> None:
    a = make_samples(LOW, HIGH, small_cfg(kind, seed=1))
    b = make_samples(LOW, HIGH, small_cfg(kind, seed=1))
    c = make_samples(LOW, HIGH, small_cfg(kind, seed=2))
    for x, y in [(a.s, b.s), (a.s_next, b.s_next), (a.canonical, b.canonical)]:
        assert torch.equal(x, y)
    assert not torch.equal(a.s, c.s)
    # Same draws in every dtype.
    d = make_samples(LOW, HIGH, small_cfg(kind, seed=1), dtype=torch.float64)
    torch.testing.assert_close(d.s.float(), a.s)


def test_make_samples_supports() -> None:
    ws = make_samples(LOW, HIGH, small_cfg("workspace"))
    assert ws.mode == "shared" and ws.n == 64 and ws.m == 48
    for x in (ws.s, ws.s_next, ws.canonical):
        assert bool(((x >= LOW) & (x <= HIGH)).all())
    assert ws.canonical_for(ws.s[:5]).shape == (5, 48, 2)

    loc = make_samples(LOW, HIGH, small_cfg("local"))
    assert loc.mode == "offset"
    assert float((loc.s_next - loc.s).abs().max()) <= 20.0 + 1e-4
    assert float(loc.canonical.abs().max()) <= 20.0
    canon = loc.canonical_for(loc.s)
    assert canon.shape == (64, 48, 2)
    assert bool(((canon >= LOW) & (canon <= HIGH)).all())
    assert float((canon - loc.s[:, None]).abs().max()) <= 20.0 + 1e-4

    gau = make_samples(LOW, HIGH, small_cfg("gaussian"))
    torch.testing.assert_close(gau.canonical_for(gau.s), gau.s[:, None] + gau.canonical[None])


def test_make_samples_from_pearson_states() -> None:
    pool = torch.tensor([[1.0, 2.0], [3.0, 4.0], [-5.0, 6.0]])
    for kind in KINDS:
        smp = make_samples(LOW, HIGH, small_cfg(kind), pearson_states=pool)
        assert all(any(torch.equal(row, p) for p in pool) for row in smp.s)
        again = make_samples(LOW, HIGH, small_cfg(kind), pearson_states=pool)
        assert torch.equal(smp.s, again.s) and torch.equal(smp.s_next, again.s_next)
    loc = make_samples(LOW, HIGH, small_cfg("local"), pearson_states=pool)
    assert float((loc.s_next - loc.s).abs().max()) <= 20.0 + 1e-4


def test_make_samples_transition_offsets() -> None:
    pool = torch.tensor([[10.0, 0.0], [0.0, -3.0], [0.5, 0.5]])
    cfg = SamplingConfig(kind="local", offsets="transitions", n_pearson=200, n_canonical=40)
    smp = make_samples(LOW, HIGH, cfg, offset_pool=pool)
    # Every offset is one of the stored displacements (s' is clipped to the box, canonical rows not).
    inside = ((smp.s + 10.0).abs() < 118.0).all(dim=1)
    for delta in (smp.s_next - smp.s)[inside]:
        assert any(torch.allclose(delta, p, atol=1e-4) for p in pool)
    assert all(any(torch.equal(row, p) for p in pool) for row in smp.canonical)
    assert {tuple(r.tolist()) for r in smp.canonical} == {tuple(p.tolist()) for p in pool}
    assert bool(((smp.s_next >= LOW) & (smp.s_next <= HIGH)).all())
    again = make_samples(LOW, HIGH, cfg, offset_pool=pool)
    assert torch.equal(smp.s_next, again.s_next) and torch.equal(smp.canonical, again.canonical)
    # The cube is the default, and the pool is ignored by it.
    cube = make_samples(LOW, HIGH, SamplingConfig(kind="local", local_scale=20.0), offset_pool=pool)
    assert float(cube.canonical.abs().max()) <= 20.0 and cube.canonical.unique(dim=0).shape[0] > 3
    assert cfg.key() != SamplingConfig(kind="local", n_pearson=200, n_canonical=40).key()


@pytest.mark.parametrize("pool", [None, torch.zeros(0, 2), torch.zeros(5, 3)])
def test_make_samples_transition_offsets_need_a_pool(pool: torch.Tensor | None) -> None:
    cfg = SamplingConfig(kind="local", offsets="transitions")
    with pytest.raises(ValueError, match="offset_pool|transitions"):
        make_samples(LOW, HIGH, cfg, offset_pool=pool)


def test_samples_tensor_roundtrip() -> None:
    smp = make_samples(LOW, HIGH, small_cfg("local"))
    back = EpicSamples.from_tensors(smp.to_tensors("x."), "x.")
    assert back.mode == "offset" and back.gamma == smp.gamma
    assert back.clip_low is not None and torch.equal(back.clip_low, LOW)
    torch.testing.assert_close(back.canonical_for(back.s), smp.canonical_for(smp.s))


# ---------------------------------------------------------------------------- canonicalisation


@pytest.mark.parametrize("kind", KINDS)
def test_canonicalize_matches_loop_reference_and_is_chunk_independent(kind: str) -> None:
    smp = make_samples(LOW, HIGH, small_cfg(kind), dtype=torch.float64)
    ref = canonicalize_reference(r_other, smp)
    for max_pairs in (1, 100, 1 << 16):
        fast = canonicalize(r_other, smp, max_pairs=max_pairs)
        np.testing.assert_allclose(fast.numpy(), ref, rtol=0, atol=1e-10)


def test_pearson_distance_matches_reference_and_batched() -> None:
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(5, 100, generator=gen, dtype=torch.float64)
    b = torch.randn(100, generator=gen, dtype=torch.float64)
    batched = pearson_distance_batched(a, b)
    for k in range(5):
        assert pearson_distance(a[k], b) == pytest.approx(float(batched[k]), abs=1e-14)
        assert pearson_distance(a[k], b) == pytest.approx(
            pearson_distance_reference(a[k].numpy(), b.numpy()), abs=1e-12
        )


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(1e-3, 1e3), shift=st.floats(-1e3, 1e3), seed=st.integers(0, 3))
def test_affine_invariance(scale: float, shift: float, seed: int) -> None:
    smp = make_samples(LOW, HIGH, small_cfg("workspace", seed=seed), dtype=torch.float64)

    def r_affine(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return scale * r_other(s, s_next) + shift

    assert epic_distance(r_other, r_affine, smp) == pytest.approx(0.0, abs=1e-6)


def test_negation_gives_distance_one() -> None:
    smp = make_samples(LOW, HIGH, small_cfg("workspace"), dtype=torch.float64)

    def r_neg(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return -r_other(s, s_next)

    assert epic_distance(r_other, r_neg, smp) == pytest.approx(1.0, abs=1e-9)


def test_rho_rounding_above_one_gives_distance_zero() -> None:
    # Bug 2 of the reference: rho > 1 from rounding returned distance 1.
    assert float(rho_to_distance(torch.tensor(1.0 + 1e-12, dtype=torch.float64))) == 0.0
    assert float(rho_to_distance(torch.tensor(-1.0 - 1e-12, dtype=torch.float64))) == 1.0
    # And on real vectors whose raw correlation with themselves rounds above 1.
    gen = torch.Generator().manual_seed(0)
    found = 0
    for _ in range(200):
        a = torch.randn(37, generator=gen, dtype=torch.float64) * 1e3 + 7.0
        ac = a - a.mean()
        if float((ac * ac).sum() / (ac.norm() * ac.norm())) > 1.0:
            found += 1
            assert pearson_distance(a, a) == 0.0
            assert float(batched_pearson_rho(a, a)) == 1.0
    assert found > 0


def test_constant_vector_has_zero_correlation() -> None:
    a = torch.full((50,), 0.1, dtype=torch.float64)
    b = torch.randn(50, dtype=torch.float64)
    assert float(batched_pearson_rho(a, b)) == 0.0
    assert pearson_distance(a, b) == pytest.approx(math.sqrt(0.5))
    assert pearson_distance(torch.zeros(50), torch.zeros(50)) == pytest.approx(math.sqrt(0.5))


def test_shaping_removed_exactly_with_shared_canonical_set() -> None:
    smp = make_samples(LOW, HIGH, small_cfg("workspace"), dtype=torch.float64)
    g = smp.gamma
    diff = canonicalize(shaped(r_other, g), smp) - canonicalize(r_other, smp)
    # C(F)_i = (gamma^2 - gamma) * mean_j Phi(X_j), the same for every i.
    expected = (g * g - g) * float(potential(smp.canonical).mean())
    np.testing.assert_allclose(diff.numpy(), expected, atol=1e-10)
    assert epic_distance(r_other, shaped(r_other, g), smp) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("kind", ["local", "gaussian"])
def test_shaping_residual_with_per_state_canonical_sets(kind: str) -> None:
    # Per-state canonical sets do NOT remove shaping: C(F)_i = g (g Pbar(s'_i) - Pbar(s_i)).
    smp = make_samples(LOW, HIGH, small_cfg(kind), dtype=torch.float64)
    g = smp.gamma
    diff = canonicalize(shaped(r_other, g), smp) - canonicalize(r_other, smp)

    def pbar(x: torch.Tensor) -> torch.Tensor:
        canon = smp.canonical_for(x)
        return potential(canon.reshape(-1, 2)).reshape(canon.shape[:2]).mean(dim=1)

    expected = g * (g * pbar(smp.s_next) - pbar(smp.s))
    np.testing.assert_allclose(diff.numpy(), expected.numpy(), atol=1e-10)
    assert epic_distance(r_other, shaped(r_other, g), smp) > 0.05


@pytest.mark.parametrize("kind", ["local", "gaussian"])
def test_first_state_anchor_leaves_only_a_gamma_squared_minus_gamma_residual(kind: str) -> None:
    # Both canonical terms of row i centred on s_i: C(F)_i = (g^2 - g) Pbar(s_i), about 1% of Pbar.
    smp = make_samples(LOW, HIGH, small_cfg(kind, anchor="first"), dtype=torch.float64)
    g = smp.gamma
    diff = canonicalize(shaped(r_other, g), smp) - canonicalize(r_other, smp)
    canon = smp.canonical_for(smp.s)
    pbar = potential(canon.reshape(-1, 2)).reshape(canon.shape[:2]).mean(dim=1)
    np.testing.assert_allclose(diff.numpy(), ((g * g - g) * pbar).numpy(), atol=1e-10)
    each = make_samples(LOW, HIGH, small_cfg(kind, anchor="each"), dtype=torch.float64)
    assert epic_distance(r_other, shaped(r_other, g), smp) < 0.2 * epic_distance(
        r_other, shaped(r_other, g), each
    )


def test_sampling_error_between_seeds_is_small() -> None:
    def r_goal2(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return -(s_next - torch.tensor([-60.0, 30.0], dtype=s.dtype)).norm(dim=-1)

    d = [
        epic_distance(r_goal, r_goal2, make_samples(LOW, HIGH, small_cfg(seed=k, n=512, m=256)))
        for k in range(3)
    ]
    assert max(d) - min(d) < 0.05


# ------------------------------------------------------------------------------ CIC fast path


@pytest.mark.parametrize(
    ("kind", "anchor"), [(k, "each") for k in KINDS] + [("local", "first"), ("gaussian", "first")]
)
def test_fast_cic_loss_matches_reference(kind: str, anchor: str) -> None:
    disc = make_disc(seed=1)
    smp = make_samples(LOW, HIGH, small_cfg(kind, seed=4, anchor=anchor), dtype=torch.float64)
    ctx = CICMatchingContext.build(disc, smp, max_pairs=500)  # exercise chunking
    matcher = ctx.task_for_reward(r_goal)
    z = torch.rand(3, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    fast = matcher.loss(z)
    ref = [cic_loss_reference(disc, zk, r_goal, smp) for zk in z]
    np.testing.assert_allclose(fast.detach().numpy(), ref, rtol=0, atol=1e-5)
    # Sanity: reward-based reference agrees with epic_distance_reference's own composition.
    assert ref[0] == pytest.approx(
        epic_distance_reference(lambda s, sn: disc.reward(s, sn, z[0]), r_goal, smp), abs=1e-12
    )


def test_fast_cic_loss_float32_close_to_float64_reference() -> None:
    disc64 = make_disc(seed=2)
    disc32 = copy.deepcopy(disc64).float()
    smp = make_samples(LOW, HIGH, small_cfg("workspace", seed=5))
    matcher = CICMatchingContext.build(disc32, smp).task_for_reward(r_goal)
    z = torch.rand(2, 3, generator=torch.Generator().manual_seed(1))
    ref = [cic_loss_reference(disc64, zk.double(), r_goal, smp.to(torch.float64)) for zk in z]
    np.testing.assert_allclose(matcher.loss(z).detach().numpy(), ref, atol=1e-4)


def test_generic_matcher_matches_fast_path() -> None:
    disc = make_disc(seed=3)
    smp = make_samples(LOW, HIGH, small_cfg("local", seed=1), dtype=torch.float64)
    ctx = CICMatchingContext.build(disc, smp)
    generic = GenericMatcher(disc.reward, smp, canonicalize(r_goal, smp), max_pairs=1000)
    z = torch.rand(4, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    np.testing.assert_allclose(
        generic.loss(z).detach().numpy(),
        ctx.task_for_reward(r_goal).loss(z).detach().numpy(),
        atol=1e-9,
    )


def test_cic_loss_invariant_to_external_shaping_and_scale() -> None:
    disc = make_disc(seed=4)
    smp = make_samples(LOW, HIGH, small_cfg("workspace", seed=2), dtype=torch.float64)
    ctx = CICMatchingContext.build(disc, smp)
    z = torch.rand(50, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    base = ctx.task_for_reward(r_goal).loss(z)

    def r_affine(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return 3.0 * r_goal(s, s_next) - 17.0

    for variant in (shaped(r_goal, smp.gamma), r_affine):
        torch.testing.assert_close(ctx.task_for_reward(variant).loss(z), base, atol=1e-7, rtol=0)


def test_cic_loss_invariant_to_temperature() -> None:
    disc = make_disc(seed=5, temperature=0.5)
    hot = copy.deepcopy(disc)
    hot.temperature = 0.05
    smp = make_samples(LOW, HIGH, small_cfg("gaussian", seed=3), dtype=torch.float64)
    z = torch.rand(2, 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    for zk in z:
        assert cic_loss_reference(disc, zk, r_goal, smp) == pytest.approx(
            cic_loss_reference(hot, zk, r_goal, smp), abs=1e-9
        )
    a = CICMatchingContext.build(disc, smp).task_for_reward(r_goal).loss(z)
    b = CICMatchingContext.build(hot, smp).task_for_reward(r_goal).loss(z)
    torch.testing.assert_close(a, b)


def test_constant_external_reward_gives_uncorrelated_loss() -> None:
    disc = make_disc()
    ctx = CICMatchingContext.build(disc, make_samples(LOW, HIGH, small_cfg(), dtype=torch.float64))
    loss = ctx.task_for_reward(lambda s, sn: torch.full((s.shape[0],), 2.0, dtype=s.dtype)).loss(
        torch.rand(4, 3, dtype=torch.float64)
    )
    torch.testing.assert_close(loss, torch.full((4,), math.sqrt(0.5), dtype=torch.float64))


def test_loss_is_differentiable_in_z() -> None:
    disc = make_disc(seed=6)
    smp = make_samples(LOW, HIGH, small_cfg("workspace"), dtype=torch.float64)
    matcher = CICMatchingContext.build(disc, smp).task_for_reward(r_goal)
    z = torch.rand(3, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    z.requires_grad_(True)
    assert torch.autograd.gradcheck(matcher.loss, (z,), eps=1e-6, atol=1e-5)


def test_context_tensor_and_safetensors_roundtrip(tmp_path) -> None:  # noqa: ANN001
    safetensors_torch = pytest.importorskip("safetensors.torch")
    disc = make_disc(seed=7)
    ctx = CICMatchingContext.build(
        disc, make_samples(LOW, HIGH, small_cfg("local"), dtype=torch.float64)
    )
    path = tmp_path / "context.safetensors"
    safetensors_torch.save_file(ctx.to_tensors(), str(path))
    back = CICMatchingContext.from_tensors(disc, safetensors_torch.load_file(str(path)))
    z = torch.rand(5, 3, dtype=torch.float64)
    torch.testing.assert_close(
        back.task_for_reward(r_goal).loss(z), ctx.task_for_reward(r_goal).loss(z)
    )


# ---------------------------------------------------------------------------------- ablations


def _direct_intrinsic(disc: CICDiscriminator, smp: EpicSamples, z: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        return np.stack([disc.reward(smp.s, smp.s_next, zk).numpy() for zk in z])


def test_ablation_metrics_match_direct_computation() -> None:
    disc = make_disc(seed=8)
    smp = make_samples(LOW, HIGH, small_cfg("workspace", n=200), dtype=torch.float64)
    ctx = CICMatchingContext.build(disc, smp)
    z = torch.rand(4, 3, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    x = _direct_intrinsic(disc, smp, z)
    # A reward of the same order as r_int, so the fitted scales are interior.
    y = (0.7 * x[0] + 0.1 * r_goal(smp.s, smp.s_next).numpy() / 128.0).astype(np.float64)

    def r_ext(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(y)

    losses = {
        m: ctx.ablation(r_ext, m).loss(z).detach().numpy()
        for m in ("l1", "l2", "l1_scale", "l2_scale")
    }
    np.testing.assert_allclose(losses["l1"], np.abs(x - y).mean(axis=1), atol=1e-10)
    np.testing.assert_allclose(losses["l2"], ((x - y) ** 2).mean(axis=1), atol=1e-10)
    for k in range(len(z)):
        a2 = max(0.0, float(x[k] @ y / (x[k] @ x[k])))
        assert losses["l2_scale"][k] == pytest.approx(((a2 * x[k] - y) ** 2).mean(), abs=1e-10)
        best = minimize_scalar(
            lambda a, k=k: np.abs(a * x[k] - y).mean(),
            bounds=(0, 10),
            method="bounded",
            options={"xatol": 1e-10},
        )
        assert losses["l1_scale"][k] == pytest.approx(min(best.fun, np.abs(y).mean()), abs=1e-7)
        assert losses["l1_scale"][k] <= losses["l1"][k] + 1e-12


def test_ablation_scale_is_non_negative() -> None:
    disc = make_disc(seed=9)
    smp = make_samples(LOW, HIGH, small_cfg("workspace"), dtype=torch.float64)
    ctx = CICMatchingContext.build(disc, smp)
    z = torch.rand(1, 3, dtype=torch.float64)
    y = -_direct_intrinsic(disc, smp, z)[0]  # best unconstrained scale is -1

    def r_ext(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(y)

    for metric, direct in (("l1_scale", np.abs(y).mean()), ("l2_scale", (y**2).mean())):
        assert float(ctx.ablation(r_ext, metric).loss(z).detach()[0]) == pytest.approx(
            direct, rel=1e-9
        )
