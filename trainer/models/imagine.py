"""Imagined returns: a skill's policy rolled out inside a dynamics model, scored by the task.

For K candidate skills, every member of the model follows its own trajectory from each start
state: the policy acts on the member's imagined state, the member predicts the next one. The
task reward (a compiled spec, evaluated on the env's discriminator features) is summed along the
trajectory with discount γ and averaged over start states. The mean over members is the imagined
return; their spread (standard deviation) is its uncertainty. No environment sample is drawn.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from trainer.agents.actor_critic import SkillActor
from trainer.agents.dads_dynamics import SkillDynamics
from trainer.agents.rollout import rollout_skills
from trainer.common import cancel
from trainer.envs import EnvSpec, TaskReward
from trainer.models.dynamics import Dynamics, DynamicsEnsemble, delta_r2


@dataclass
class ImaginedReturns:
    mean: torch.Tensor  # (K,)
    std: torch.Tensor  # (K,) spread over the members
    per_member: torch.Tensor  # (E, K)


@torch.no_grad()
def imagine_states(
    model: Dynamics,
    actor: SkillActor,
    start_obs: torch.Tensor,
    skills: torch.Tensor,
    steps: Sequence[int],
) -> torch.Tensor:
    """Imagined states (E, K, S, sum(steps) + 1, o) of K skill sequences from S start states.

    ``start_obs`` is (S, o), the same for every member, or (E, S, o), each member's own (where
    its imagination of an earlier segment ended: members stay separate hypotheses, and the
    number of start states does not grow along a chain). ``skills`` is (K, n_segments, d):
    segment k runs skills[:, k] for steps[k] steps, as in ``trainer.agents.rollout.rollout_sequence``;
    segment k starts where segment k - 1 ended.
    """
    if skills.dim() != 3 or skills.shape[1] != len(steps):
        raise ValueError("skills must be (K, segments, skill_dim) with one entry per segment")
    e, k, s = model.members, skills.shape[0], start_obs.shape[-2]
    per_member = start_obs.float() if start_obs.dim() == 3 else start_obs.float()[None]
    x = per_member[:, None].expand(e, k, s, -1).reshape(e, k * s, -1)
    states = [x]
    # Batched fast paths where the model and the actor offer them (same functions).
    step = model.stepper() if isinstance(model, DynamicsEnsemble) else model
    for seg, n in enumerate(steps):
        act = actor.for_skills(skills[:, seg].repeat_interleave(s, dim=0), repeat=e)
        for _ in range(n):
            cancel.checkpoint()
            x = step(x, act(x.reshape(e * k * s, -1)).view(e, k * s, -1))
            states.append(x)
    return torch.stack(states, dim=2).reshape(e, k, s, len(states), -1)


@torch.no_grad()
def imagined_returns(
    model: Dynamics,
    actor: SkillActor,
    spec: EnvSpec,
    start_obs: torch.Tensor,
    skills: torch.Tensor,
    segments: Sequence[tuple[TaskReward, int]],
    gamma: float = 1.0,
) -> ImaginedReturns:
    """Discounted task return of each skill (sequence) inside the model; see the module doc.

    ``skills`` is (K, d) for one segment or (K, n_segments, d); ``segments`` holds each
    segment's (reward, steps). Rewards see the env's discriminator features of (s, s').
    """
    if skills.dim() == 2:
        skills = skills[:, None]
    steps = [n for _, n in segments]
    states = spec.disc_state(imagine_states(model, actor, start_obs, skills, steps))
    return score_states(states, segments, gamma)


def score_states(
    states: torch.Tensor, segments: Sequence[tuple[TaskReward, int]], gamma: float = 1.0
) -> ImaginedReturns:
    """The discounted task return of imagined feature trajectories (E, K, S, T + 1, d),
    averaged over start states; mean and spread over the E members."""
    e, k, s, t1, d = states.shape
    total = torch.zeros(e, k, s, dtype=torch.float64)
    t = 0
    for reward, n in segments:
        a, b = states[:, :, :, t : t + n], states[:, :, :, t + 1 : t + n + 1]
        r = reward(a.reshape(-1, d), b.reshape(-1, d)).double().reshape(e, k, s, n)
        total += (r * gamma ** torch.arange(t, t + n, dtype=torch.float64)).sum(dim=-1)
        t += n
    per_member = total.mean(dim=-1)
    return ImaginedReturns(
        per_member.mean(dim=0), per_member.std(dim=0, unbiased=False), per_member
    )


@torch.no_grad()
def skill_dynamics_step(dyn: SkillDynamics, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """The next feature state under DADS's skill dynamics: the mean of the most likely mixture
    component, as in DADS's model-predictive planning (Sharma et al. 2020)."""
    log_w, mean, _ = dyn.params(x, z)
    best = log_w.argmax(dim=-1)[..., None, None].expand(*mean.shape[:-2], 1, mean.shape[-1])
    return x + mean.gather(-2, best).squeeze(-2) * dyn.delta_scale.to(x.dtype)


@torch.no_grad()
def imagine_skill_features(
    dyn: SkillDynamics, start: torch.Tensor, skills: torch.Tensor, steps: Sequence[int]
) -> torch.Tensor:
    """Feature trajectories (1, K, S, sum(steps) + 1, d) of K skill sequences (K, segments, d)
    from S start feature states, predicted by the skill dynamics alone (no policy: DADS's
    skill dynamics already model what the skill's policy does)."""
    if skills.dim() != 3 or skills.shape[1] != len(steps):
        raise ValueError("skills must be (K, segments, skill_dim) with one entry per segment")
    start = start.reshape(-1, start.shape[-1])  # (S, d), or (1, S, d) from ``end_states``
    k, s = skills.shape[0], start.shape[0]
    x = start.float()[None].expand(k, s, -1).reshape(k * s, -1)
    states = [x]
    for seg, n in enumerate(steps):
        z = skills[:, seg].repeat_interleave(s, dim=0)
        for _ in range(n):
            cancel.checkpoint()
            x = skill_dynamics_step(dyn, x, z)
            states.append(x)
    return torch.stack(states, dim=1).reshape(1, k, s, len(states), -1)


@torch.no_grad()
def skill_dynamics_r2(
    dyn: SkillDynamics, s: torch.Tensor, s_next: torch.Tensor, z: torch.Tensor
) -> float:
    """R^2 of the one-step feature change that ``skill_dynamics_step`` predicts, pooled."""
    return delta_r2(s, s_next, skill_dynamics_step(dyn, s, z))


@torch.no_grad()
def rollout_error(
    model: Dynamics, actor: SkillActor, spec: EnvSpec, n_skills: int = 32, seed: int = 0
) -> dict[str, float | int]:
    """The model's multi-step error on fresh rollouts: ``n_skills`` random skills run for the
    env's horizon in the env and, from the same start states, inside the model (its members'
    mean). Errors are RMSEs in the discriminator's features (the units task rewards see): at
    the last step (where a skill stops, which sets most of a goal task's return) and over all
    steps. Costs ``n_skills * horizon`` env steps, at pretraining or fitting time."""
    z = torch.rand(n_skills, actor.shape.skill_dim, generator=torch.Generator().manual_seed(seed))
    full = rollout_skills(actor, spec, z)  # (K, T + 1, o), from the env's reset states
    real, start = spec.disc_state(full), full[:, 0]
    e, x = model.members, start.expand(model.members, -1, -1)
    imagined = [start]
    for _ in range(spec.horizon):
        x = model(x, actor(x, z.expand(e, -1, -1)))
        imagined.append(x.mean(dim=0))
    fake = spec.disc_state(torch.stack(imagined, dim=1))
    err = ((fake - real) ** 2).sum(dim=-1)  # (K, T + 1)
    return {
        "skills": n_skills,
        "steps": spec.horizon,
        "endpoint_rmse": round(float(err[:, -1].mean().sqrt()), 6),
        "path_rmse": round(float(err.mean().sqrt()), 6),
    }
