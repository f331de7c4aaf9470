"""The vmf skill reward: exact per-candidate EPIC on cached pair embeddings (trainer.epic.kernel)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from tests.trainer.epic_reference import epic_distance_reference
from tests.trainer.test_epic import HIGH, LOW, make_disc, r_goal, shaped, small_cfg
from trainer.epic import CICMatchingContext, SamplingConfig, make_samples
from trainer.epic.kernel import CICKernelContext, vmf
from trainer.library.sampling import check_skill_reward


def vmf_reference(disc, z: torch.Tensor, tau: float):  # noqa: ANN001, ANN201
    """r(s, s') = exp((cos(g, h(z)) - 1) / tau) with the full discriminator, one skill."""

    def r(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        cos = disc.reward(s, s_next, z) * disc.temperature
        return torch.exp((cos - 1.0) / tau)

    return r


@pytest.mark.parametrize(
    ("kind", "anchor"), [("workspace", "each"), ("local", "first"), ("gaussian", "each")]
)
@pytest.mark.parametrize("tau", [0.05, 0.5])
def test_kernel_loss_matches_slow_reference(kind: str, anchor: str, tau: float) -> None:
    disc = make_disc(seed=1)
    smp = make_samples(LOW, HIGH, small_cfg(kind, seed=4, anchor=anchor), dtype=torch.float64)
    matcher = CICKernelContext.build(disc, smp, tau).task_for_reward(r_goal)
    z = torch.rand(5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    ref = [epic_distance_reference(vmf_reference(disc, zk, tau), r_goal, smp) for zk in z]
    np.testing.assert_allclose(matcher.loss(z).detach().numpy(), ref, rtol=0, atol=1e-9)


def test_kernel_loss_chunks_candidates(monkeypatch: pytest.MonkeyPatch) -> None:
    import trainer.epic.kernel as ek

    disc = make_disc(seed=2)
    smp = make_samples(LOW, HIGH, small_cfg("local", anchor="first"), dtype=torch.float64)
    matcher = CICKernelContext.build(disc, smp, 0.1).task_for_reward(r_goal)
    z = torch.rand(11, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    whole = matcher.loss(z)
    monkeypatch.setattr(ek, "CANDIDATE_CHUNK", 4)
    torch.testing.assert_close(matcher.loss(z), whole, rtol=0, atol=1e-12)


def test_kernel_loss_float32_close_to_float64() -> None:
    disc64 = make_disc(seed=3)
    disc32 = copy.deepcopy(disc64).float()
    smp = make_samples(LOW, HIGH, small_cfg("local", seed=2, anchor="first"))
    z = torch.rand(6, 3, generator=torch.Generator().manual_seed(2))
    fast = CICKernelContext.build(disc32, smp, 0.05).task_for_reward(r_goal).loss(z)
    ref = [
        epic_distance_reference(
            vmf_reference(disc64, zk.double(), 0.05), r_goal, smp.to(torch.float64)
        )
        for zk in z
    ]
    np.testing.assert_allclose(fast.detach().numpy(), ref, atol=1e-5)


def test_kernel_loss_invariant_to_task_scaling_and_shaping() -> None:
    disc = make_disc(seed=4)
    smp = make_samples(LOW, HIGH, small_cfg("workspace", seed=2), dtype=torch.float64)
    ctx = CICKernelContext.build(disc, smp, 0.1)
    z = torch.rand(40, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    base = ctx.task_for_reward(r_goal).loss(z)
    for variant in (shaped(r_goal, smp.gamma), lambda s, sn: 4.0 * r_goal(s, sn) + 9.0):
        torch.testing.assert_close(ctx.task_for_reward(variant).loss(z), base, atol=1e-7, rtol=0)


def test_large_temperature_approaches_the_logit() -> None:
    # exp((cos - 1) / tau) = 1 + (cos - 1) / tau + O(1 / tau^2): affine in the logit as tau grows.
    disc = make_disc(seed=5)
    smp = make_samples(LOW, HIGH, small_cfg("local", anchor="first"), dtype=torch.float64)
    z = torch.rand(8, 3, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    with torch.no_grad():
        logit = CICMatchingContext.build(disc, smp).task_for_reward(r_goal).loss(z)
        hot = CICKernelContext.build(disc, smp, 10.0).task_for_reward(r_goal).loss(z)
        cold = CICKernelContext.build(disc, smp, 0.05).task_for_reward(r_goal).loss(z)
    assert float((hot - logit).abs().max()) < 0.01
    assert float((cold - logit).abs().max()) > 0.01  # the sharpening does change the loss


def test_kernel_loss_is_differentiable_in_z() -> None:
    disc = make_disc(seed=6)
    smp = make_samples(LOW, HIGH, small_cfg("local", anchor="first"), dtype=torch.float64)
    matcher = CICKernelContext.build(disc, smp, 0.2).task_for_reward(r_goal)
    z = torch.rand(3, 3, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    z.requires_grad_(True)
    assert torch.autograd.gradcheck(matcher.loss, (z,), eps=1e-6, atol=1e-5)


def test_kernel_ablation_uses_the_vmf_reward() -> None:
    disc = make_disc(seed=7)
    smp = make_samples(LOW, HIGH, small_cfg("local", anchor="first"), dtype=torch.float64)
    ctx = CICKernelContext.build(disc, smp, 0.1)
    z = torch.rand(3, 3, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    r_ext = r_goal(smp.s, smp.s_next)
    for k, zk in enumerate(z):
        r_int = vmf_reference(disc, zk, 0.1)(smp.s, smp.s_next)
        want = float(((r_int - r_ext) ** 2).mean())
        assert float(ctx.ablation(r_goal, "l2").loss(z)[k]) == pytest.approx(want, rel=1e-9)


def test_vmf_never_overflows() -> None:
    cos = torch.tensor([-1.0, 0.0, 1.0])
    out = vmf(cos, 0.02)
    assert bool(torch.isfinite(out).all()) and float(out[2]) == 1.0
    assert float(out[0]) == pytest.approx(math.exp(-100.0), rel=1e-6)


def test_sampling_config_checks_the_skill_reward() -> None:
    with pytest.raises(ValueError, match="skill_reward"):
        SamplingConfig(skill_reward="exp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="vmf_temperature"):
        SamplingConfig(skill_reward="vmf", vmf_temperature=0.001)
    cfg = SamplingConfig(skill_reward="vmf", n_pearson=1024, n_canonical=16)
    check_skill_reward(cfg, is_cic=True)
    with pytest.raises(ValueError, match="CIC libraries only"):
        check_skill_reward(cfg, is_cic=False)
    with pytest.raises(ValueError, match="fewer canonical samples"):
        check_skill_reward(SamplingConfig(skill_reward="vmf", n_canonical=1024), is_cic=True)
    check_skill_reward(SamplingConfig(n_canonical=1024), is_cic=False)  # the logit: no limits
