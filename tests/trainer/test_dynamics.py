"""The learned dynamics model and imagined returns (trainer.models.dynamics, trainer.models.imagine)."""

from __future__ import annotations

import pytest
import torch
from safetensors.torch import load_file, save_file

from trainer.agents.actor_critic import PolicyShape, SkillActor
from trainer.agents.rollout import episode_returns, rollout_sequence, rollout_skills
from trainer.envs import PLANAR
from trainer.envs.planar import planar_step
from trainer.library.format import SkillLibrary
from trainer.models.dynamics import DynamicsConfig, DynamicsEnsemble, fit_dynamics, multi_step_rmse
from trainer.models.imagine import imagine_states, imagined_returns
from trainer.spec import compile_task


class ExactPlanar:
    """The planar transition itself, as a model of two identical members."""

    members = 2

    def __call__(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return planar_step(obs, action)


def _actor(seed: int = 0) -> SkillActor:
    torch.manual_seed(seed)
    low, high = PLANAR.obs_bounds()
    return SkillActor(PolicyShape(2, 3, 2, 32), low, high).eval()


def _reward(target: list[float]):  # noqa: ANN202
    task = compile_task({"goal": {"feature": "pos", "target": target}}, PLANAR.matching_schema)
    return task.segments[0].reward


def test_imagined_returns_equal_a_real_rollout_where_the_model_is_exact() -> None:
    actor, reward = _actor(), _reward([60.0, -40.0])
    z = torch.rand(16, 3, generator=torch.Generator().manual_seed(1))
    want = episode_returns(rollout_skills(actor, PLANAR, z), [reward], [PLANAR.horizon])
    got = imagined_returns(
        ExactPlanar(), actor, PLANAR, torch.zeros(1, 2), z, [(reward, PLANAR.horizon)]
    )
    torch.testing.assert_close(got.mean, want.double(), rtol=1e-5, atol=1e-3)
    assert float(got.std.max()) == 0.0  # identical members agree


def test_imagined_sequences_chain_their_segments() -> None:
    actor = _actor(2)
    rewards, steps = [_reward([50.0, 0.0]), _reward([50.0, 50.0])], [30, 40]
    z = torch.rand(8, 2, 3, generator=torch.Generator().manual_seed(3))
    real = rollout_sequence(actor, PLANAR, z, steps)
    imagined = imagine_states(ExactPlanar(), actor, torch.zeros(1, 2), z, steps)
    torch.testing.assert_close(imagined[0, :, 0], real)
    got = imagined_returns(
        ExactPlanar(), actor, PLANAR, torch.zeros(1, 2), z, list(zip(rewards, steps, strict=True))
    )
    torch.testing.assert_close(
        got.mean, episode_returns(real, rewards, steps).double(), rtol=1e-5, atol=1e-3
    )


def test_discount_weights_every_step_once() -> None:
    actor, reward = _actor(), _reward([0.0, 0.0])
    z = torch.rand(4, 3, generator=torch.Generator().manual_seed(4))
    states = rollout_skills(actor, PLANAR, z, steps=20)
    r = torch.stack([reward(states[:, t], states[:, t + 1]) for t in range(20)], dim=1).double()
    want = (r * 0.9 ** torch.arange(20, dtype=torch.float64)).sum(dim=1)
    got = imagined_returns(ExactPlanar(), actor, PLANAR, torch.zeros(1, 2), z, [(reward, 20)], 0.9)
    torch.testing.assert_close(got.mean, want, rtol=1e-5, atol=1e-4)


def _planar_transitions(n: int, seed: int) -> tuple[torch.Tensor, ...]:
    gen = torch.Generator().manual_seed(seed)
    low, high = PLANAR.obs_bounds()
    obs = low + (high - low) * torch.rand(n, 2, generator=gen)
    action = 2.0 * torch.rand(n, 2, generator=gen) - 1.0
    return obs, action, planar_step(obs, action)


def test_the_model_learns_the_planar_dynamics() -> None:
    obs, action, next_obs = _planar_transitions(4096, 0)
    low, high = PLANAR.obs_bounds()
    base = DynamicsConfig(hidden=64, members=2, steps=0, seed=0)
    _, untrained = fit_dynamics(obs, action, next_obs, low, high, base)
    model, trained = fit_dynamics(
        obs, action, next_obs, low, high, DynamicsConfig(hidden=64, members=2, steps=800, seed=0)
    )
    assert trained.one_step_rmse < 0.2 * untrained.one_step_rmse
    assert trained.r2 > 0.95 and untrained.r2 < 0.5
    assert trained.n_train + trained.n_holdout == 4096 and len(trained.member_rmse) == 2
    # Open loop along recorded actions: the error grows with the horizon but stays bounded.
    seq_obs, seq_act = [obs[:64]], []
    for _ in range(10):
        a = 2.0 * torch.rand(64, 2, generator=torch.Generator().manual_seed(len(seq_act))) - 1.0
        seq_act.append(a)
        seq_obs.append(planar_step(seq_obs[-1], a))
    one = multi_step_rmse(model, torch.stack(seq_obs[:2], 1), torch.stack(seq_act[:1], 1))
    ten = multi_step_rmse(model, torch.stack(seq_obs, 1), torch.stack(seq_act, 1))
    assert 0.0 < one < ten < 10 * 10.0  # under 10 units per step of a 10-unit action
    assert multi_step_rmse(ExactPlanar(), torch.stack(seq_obs, 1), torch.stack(seq_act, 1)) == 0.0


def test_the_model_round_trips_through_safetensors(tmp_path) -> None:  # noqa: ANN001
    obs, action, next_obs = _planar_transitions(512, 1)
    low, high = PLANAR.obs_bounds()
    model, _ = fit_dynamics(
        obs, action, next_obs, low, high, DynamicsConfig(hidden=16, members=3, steps=20)
    )
    save_file(model.to_tensors(), tmp_path / "dynamics.safetensors")
    again = DynamicsEnsemble.from_tensors(model.shape, load_file(tmp_path / "dynamics.safetensors"))
    x, a = obs[:32].expand(3, -1, -1), action[:32].expand(3, -1, -1)
    with torch.no_grad():
        torch.testing.assert_close(again(x, a), model(x, a), rtol=0, atol=0)


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="holdout"):
        DynamicsConfig(holdout=1.0)
    obs, action, next_obs = _planar_transitions(8, 2)
    low, high = PLANAR.obs_bounds()
    with pytest.raises(ValueError, match="one row per transition"):
        fit_dynamics(obs, action[:4], next_obs, low, high)
    with pytest.raises(ValueError, match="one batch per member"):
        model, _ = fit_dynamics(obs, action, next_obs, low, high, DynamicsConfig(steps=1))
        model(obs[None], action[None])


def test_skill_dynamics_imagine_their_most_likely_component() -> None:
    from trainer.agents.dads_dynamics import DynamicsShape, SkillDynamics
    from trainer.models.imagine import imagine_skill_features, skill_dynamics_r2

    dyn = SkillDynamics(DynamicsShape(2, 3, hidden=8, components=2), -torch.ones(2), torch.ones(2))
    dyn.set_delta_scale(torch.tensor([0.5, 2.0]))
    with torch.no_grad():  # outputs: constant weights (component 1 wins), constant means
        last = dyn.trunk[-1]
        last.weight.zero_()
        last.bias.zero_()
        last.bias[:2] = torch.tensor([0.0, 3.0])  # log-weights
        last.bias[2:6] = torch.tensor([9.0, 9.0, 1.0, -1.0])  # means: component 0, 1
    start = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
    z = torch.rand(4, 2, 3)
    states = imagine_skill_features(dyn, start, z, [3, 2])
    assert states.shape == (1, 4, 2, 6, 2)
    step = torch.tensor([0.5, -2.0])  # component 1's mean times delta_scale
    want = start[None, :, None] + step * torch.arange(6.0)[None, None, :, None]
    torch.testing.assert_close(states[0], want.expand(4, -1, -1, -1))
    s = torch.rand(16, 2)
    assert skill_dynamics_r2(dyn, s, s + step, torch.rand(16, 3)) == 1.0


def test_the_multi_step_error_is_zero_for_an_exact_model_and_recorded_at_pretraining(
    tiny_library: SkillLibrary,
) -> None:
    from trainer.models.imagine import rollout_error

    exact = rollout_error(ExactPlanar(), tiny_library.actor, tiny_library.env, n_skills=4)
    assert exact["endpoint_rmse"] == exact["path_rmse"] == 0.0
    assert exact["steps"] == tiny_library.env.horizon
    multi = tiny_library.manifest["dynamics"]["multi_step"]
    assert multi["skills"] == 32 and multi["endpoint_rmse"] > 0.0 and multi["path_rmse"] > 0.0
