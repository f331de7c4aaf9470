"""DADS skill dynamics and its batched EPIC path, against slow references."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Categorical, Independent, MixtureSameFamily, Normal

from tests.trainer.epic_reference import epic_distance_reference
from trainer.agents.dads_dynamics import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    DynamicsShape,
    SkillDynamics,
    delta_scale_from,
)
from trainer.epic import SamplingConfig, canonicalize, make_samples
from trainer.epic.dads import DADSAblationMatcher, DADSMatchingContext, DADSTaskMatcher

from .conftest import make_sampling_config

LOW = torch.tensor([-10.0, -10.0, -10.0])
HIGH = torch.tensor([10.0, 10.0, 10.0])
SCALE = torch.tensor([1.0, 2.0, 0.5])
GOAL = torch.tensor([3.0, -2.0, 1.0], dtype=torch.float64)
CASES = [("workspace", "each"), ("local", "each"), ("local", "first"), ("gaussian", "each")]


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def make_dyn(seed: int = 0, components: int = 3, skill_dim: int = 2) -> SkillDynamics:
    torch.manual_seed(seed)
    shape = DynamicsShape(3, skill_dim, hidden=32, components=components)
    return SkillDynamics(shape, LOW, HIGH, delta_scale=SCALE).double()


def cfg(kind: str = "workspace", anchor: str = "each", n: int = 64, m: int = 16) -> SamplingConfig:
    return make_sampling_config(
        kind, anchor, n_pearson=n, n_canonical=m, local_scale=2.0, gaussian_sigma=1.5, seed=3
    )


def r_ext(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
    # Depends on both states, so canonicalisation has work to do.
    goal = GOAL.to(s.dtype)
    return -(s_next - goal).norm(dim=-1) + 0.3 * torch.sin(s[:, 0]) * (s_next[:, 1] - s[:, 1])


def potential(x: torch.Tensor) -> torch.Tensor:
    return torch.cos(x[:, 0] / 3.0) * 5.0 + (x[:, 1] / 4.0) ** 2


def candidates(k: int = 4, skill_dim: int = 2, seed: int = 1) -> torch.Tensor:
    return torch.rand(
        k, skill_dim, generator=torch.Generator().manual_seed(seed), dtype=torch.float64
    )


def reference_losses(
    dyn: SkillDynamics,
    z: torch.Tensor,
    reward,
    samples,  # noqa: ANN001
) -> torch.Tensor:
    out = []
    for zk in z:

        def r_int(s: torch.Tensor, s_next: torch.Tensor, zk: torch.Tensor = zk) -> torch.Tensor:
            return dyn.reward(s, s_next, zk.to(s.dtype))

        out.append(epic_distance_reference(r_int, reward, samples))
    return torch.tensor(out, dtype=torch.float64)


# ------------------------------------------------------------------------------- the dynamics


def test_reward_is_the_gaussian_log_density_for_one_component() -> None:
    dyn = make_dyn(components=1)
    g = torch.Generator().manual_seed(0)
    s = LOW + (HIGH - LOW) * torch.rand(32, 3, generator=g, dtype=torch.float64)
    s_next = s + torch.randn(32, 3, generator=g, dtype=torch.float64)
    z = candidates(32)
    _, mean, log_std = dyn.params(s, z)
    delta_n = (s_next - s) / SCALE.double()
    expected = Normal(mean[:, 0], log_std[:, 0].exp()).log_prob(delta_n).sum(-1)
    torch.testing.assert_close(dyn.reward(s, s_next, z), expected, rtol=1e-12, atol=1e-12)


def test_reward_is_the_mixture_log_density() -> None:
    dyn = make_dyn(components=3)
    g = torch.Generator().manual_seed(1)
    s = LOW + (HIGH - LOW) * torch.rand(32, 3, generator=g, dtype=torch.float64)
    s_next = s + 3.0 * torch.randn(32, 3, generator=g, dtype=torch.float64)
    z = candidates(1)[0]  # broadcasts over the batch
    log_w, mean, log_std = dyn.params(s, z)
    mix = MixtureSameFamily(Categorical(logits=log_w), Independent(Normal(mean, log_std.exp()), 1))
    expected = mix.log_prob((s_next - s) / SCALE.double())
    torch.testing.assert_close(dyn.reward(s, s_next, z), expected, rtol=1e-12, atol=1e-12)
    assert bool((log_std >= LOG_STD_MIN).all()) and bool((log_std <= LOG_STD_MAX).all())


def test_fixed_std_and_delta_scale_travel_with_the_weights() -> None:
    torch.manual_seed(0)
    shape = DynamicsShape(3, 2, hidden=16, components=2, fixed_std=0.3)
    dyn = SkillDynamics(shape, LOW, HIGH, delta_scale=torch.tensor([0.5, 1.0, 4.0]))
    s = torch.zeros(5, 3)
    _, _, log_std = dyn.params(s, torch.full((2,), 0.5))
    torch.testing.assert_close(log_std, torch.full_like(log_std, math.log(0.3)))
    fresh = SkillDynamics(shape, LOW, HIGH)
    fresh.load_state_dict(dyn.state_dict())
    torch.testing.assert_close(fresh.delta_scale, torch.tensor([0.5, 1.0, 4.0]))
    with pytest.raises(ValueError):
        dyn.set_delta_scale(torch.tensor([1.0, 0.0, 1.0]))


def test_rl_reward_matches_its_definition() -> None:
    dyn = make_dyn()
    g = torch.Generator().manual_seed(2)
    s = LOW + (HIGH - LOW) * torch.rand(6, 3, generator=g, dtype=torch.float64)
    s_next = s + torch.randn(6, 3, generator=g, dtype=torch.float64)
    z = candidates(6)
    got = dyn.rl_reward(s, s_next, z, torch.Generator().manual_seed(7), n_prior=5)
    prior = torch.rand(6, 5, 2, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    own = dyn.reward(s, s_next, z)
    alt = torch.stack([dyn.reward(s, s_next, prior[:, j]) for j in range(5)], dim=1)
    expected = own - torch.log(alt.exp().mean(dim=1))
    torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-10)


def test_dynamics_learn_skill_dependent_deltas() -> None:
    torch.manual_seed(0)
    a = torch.tensor([[1.0, 0.5], [-0.5, 1.0]])
    g = torch.Generator().manual_seed(0)

    def batch(n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        s = 2.0 * torch.rand(n, 2, generator=g) - 1.0
        z = torch.rand(n, 2, generator=g)
        delta = 0.1 * (2.0 * z - 1.0) @ a.T + 0.005 * torch.randn(n, 2, generator=g)
        return s, s + delta, z

    s0, sn0, z0 = batch(2048)
    dyn = SkillDynamics(
        DynamicsShape(2, 2, hidden=32, components=2),
        -torch.ones(2),
        torch.ones(2),
        delta_scale=delta_scale_from(s0, sn0),
    )
    opt = torch.optim.Adam(dyn.parameters(), lr=3e-3)
    with torch.no_grad():
        nll_before = float(dyn.loss(s0, sn0, z0)[0])
    for _ in range(300):
        loss, metrics = dyn.loss(*batch(256))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert set(metrics) >= {"nll"}
    with torch.no_grad():
        nll_after = float(dyn.loss(s0, sn0, z0)[0])
    assert nll_after < nll_before - 2.0, (nll_before, nll_after)
    other = torch.rand(2048, 2, generator=g)
    r_true = dyn.rl_reward(s0, sn0, z0, torch.Generator().manual_seed(1))
    r_other = dyn.rl_reward(s0, sn0, other, torch.Generator().manual_seed(1))
    assert float(r_true.mean()) > float(r_other.mean()) + 1.0
    assert float((r_true > r_other).float().mean()) > 0.8


# -------------------------------------------------------------------------------- batched EPIC


@pytest.mark.parametrize(("kind", "anchor"), CASES)
def test_fast_path_matches_reference(kind: str, anchor: str) -> None:
    dyn = make_dyn()
    samples = make_samples(LOW, HIGH, cfg(kind, anchor), dtype=torch.float64)
    ctx = DADSMatchingContext.build(dyn, samples)
    z = candidates(3)
    with torch.no_grad():
        fast = ctx.task_for_reward(r_ext).loss(z)
    assert fast.shape == (3,) and fast.dtype == torch.float64
    torch.testing.assert_close(fast, reference_losses(dyn, z, r_ext, samples), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("components", [1, 2])
def test_fast_path_matches_reference_float32_and_one_component(components: int) -> None:
    dyn = make_dyn(seed=4, components=components).float()
    samples = make_samples(LOW, HIGH, cfg("local"), dtype=torch.float32)
    ctx = DADSMatchingContext.build(dyn, samples)
    z = candidates(3).float()
    with torch.no_grad():
        fast = ctx.task_for_reward(r_ext).loss(z)
    torch.testing.assert_close(fast, reference_losses(dyn, z, r_ext, samples), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("kind", ["workspace", "local"])
def test_blocking_and_density_dtype_do_not_change_the_result(kind: str) -> None:
    dyn = make_dyn(seed=5)
    samples = make_samples(LOW, HIGH, cfg(kind, n=50, m=12), dtype=torch.float64)
    z = candidates(7)
    with torch.no_grad():
        whole = DADSMatchingContext.build(dyn, samples).canonical_intrinsic(z)
        tiny = DADSMatchingContext.build(dyn, samples, max_floats=4_000)
        assert tiny._block_shape(7, samples.m)[0] < samples.n  # really split into blocks
        torch.testing.assert_close(tiny.canonical_intrinsic(z), whole, rtol=1e-12, atol=1e-9)
        f32 = DADSMatchingContext.build(dyn, samples, density_dtype=torch.float32)
        c_ext = canonicalize(r_ext, samples)
        torch.testing.assert_close(
            f32.task(c_ext).loss(z),
            DADSMatchingContext.build(dyn, samples).task(c_ext).loss(z),
            rtol=1e-5,
            atol=1e-6,
        )
    # Agrees with the literal canonicalisation of r_int for one z.
    with torch.no_grad():
        literal = canonicalize(lambda s, sn: dyn.reward(s, sn, z[0]), samples)
    torch.testing.assert_close(whole[0], literal, rtol=1e-10, atol=1e-8)


@pytest.mark.parametrize(("kind", "anchor"), CASES)
def test_scale_and_shift_of_the_task_reward_change_nothing(kind: str, anchor: str) -> None:
    ctx = DADSMatchingContext.build(make_dyn(), make_samples(LOW, HIGH, cfg(kind, anchor)))
    z = candidates(5)
    with torch.no_grad():
        base = ctx.task_for_reward(r_ext).loss(z)
        scaled = ctx.task_for_reward(lambda s, sn: 7.5 * r_ext(s, sn)).loss(z)
        shifted = ctx.task_for_reward(lambda s, sn: r_ext(s, sn) - 42.0).loss(z)
    torch.testing.assert_close(scaled, base, rtol=1e-9, atol=1e-9)
    torch.testing.assert_close(shifted, base, rtol=1e-9, atol=1e-9)


def test_potential_shaping_changes_nothing_on_a_shared_canonical_set() -> None:
    samples = make_samples(LOW, HIGH, cfg("workspace"), dtype=torch.float64)
    ctx = DADSMatchingContext.build(make_dyn(), samples)
    gamma = samples.gamma

    def shaped(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return r_ext(s, s_next) + gamma * potential(s_next) - potential(s)

    z = candidates(5)
    with torch.no_grad():
        base = ctx.task_for_reward(r_ext).loss(z)
        after = ctx.task_for_reward(shaped).loss(z)
    torch.testing.assert_close(after, base, rtol=1e-8, atol=1e-8)


def test_gradient_reaches_z_and_matches_finite_differences() -> None:
    dyn = make_dyn(seed=6)
    samples = make_samples(LOW, HIGH, cfg("local", n=40, m=10), dtype=torch.float64)
    ctx = DADSMatchingContext.build(dyn, samples, max_floats=3_000)  # several checkpointed blocks
    matcher = ctx.task_for_reward(r_ext)
    assert isinstance(matcher, DADSTaskMatcher) and matcher(candidates(2)).shape == (2,)
    z = candidates(2).requires_grad_(True)
    (grad,) = torch.autograd.grad(matcher.loss(z).sum(), z)
    assert bool(grad.isfinite().all()) and float(grad.abs().max()) > 0.0
    eps = 1e-6
    with torch.no_grad():
        for k in range(2):
            for j in range(2):
                dz = torch.zeros_like(z)
                dz[k, j] = eps
                fd = (matcher.loss(z + dz)[k] - matcher.loss(z - dz)[k]) / (2 * eps)
                assert abs(float(fd) - float(grad[k, j])) < 1e-5 * max(1.0, abs(float(fd)))


def test_constant_task_reward_gives_rho_zero() -> None:
    ctx = DADSMatchingContext.build(make_dyn(), make_samples(LOW, HIGH, cfg()))
    matcher = ctx.task(torch.full((ctx.samples.n,), 3.0))
    with torch.no_grad():
        torch.testing.assert_close(matcher.rho(candidates(3)), torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError):
        ctx.task(torch.zeros(ctx.samples.n + 1))
    with pytest.raises(ValueError):
        matcher.loss(torch.rand(3, 5))


@pytest.mark.parametrize("metric", ["l1", "l2", "l1_scale", "l2_scale"])
def test_ablation_matchers(metric: str) -> None:
    dyn = make_dyn()
    ctx = DADSMatchingContext.build(dyn, make_samples(LOW, HIGH, cfg("local"), dtype=torch.float64))
    z = candidates(4)
    target = z[2]

    def r_target(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return dyn.reward(s, s_next, target)

    with torch.no_grad():
        matcher = ctx.ablation(r_target, metric)  # type: ignore[arg-type]
        assert isinstance(matcher, DADSAblationMatcher)
        losses = matcher.loss(z)
        torch.testing.assert_close(
            matcher.intrinsic(z)[1], dyn.reward(ctx.samples.s, ctx.samples.s_next, z[1])
        )
    assert losses.shape == (4,) and bool(losses.isfinite().all())
    assert float(losses[2]) < 1e-9 * max(1.0, float(losses.max()))
    assert int(torch.argmin(losses)) == 2
    with pytest.raises(ValueError):
        ctx.ablation(r_target, "cosine")  # type: ignore[arg-type]


def test_context_round_trips_through_tensors() -> None:
    dyn = make_dyn()
    ctx = DADSMatchingContext.build(dyn, make_samples(LOW, HIGH, cfg("local", "first")))
    again = DADSMatchingContext.from_tensors(dyn, ctx.to_tensors())
    z = candidates(3)
    with torch.no_grad():
        torch.testing.assert_close(
            again.task_for_reward(r_ext).loss(z), ctx.task_for_reward(r_ext).loss(z)
        )
    assert again.disc is dyn and again.samples.anchor == "first"
