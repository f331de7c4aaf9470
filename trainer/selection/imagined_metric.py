"""The model-based metrics of a library: the return a skill earns inside its model.

``imagined``: minus the imagined return (the ensemble members' mean). ``imagined_min``: minus
its lowest member's, a pessimistic reading where the members disagree. ``epic+imagined``: EPIC's
best candidates of each batch re-ranked by the imagined return. A library of format 2 stores a
dynamics ensemble fitted on its pretraining transitions and the env's reset observations
(trainer.library.format): the skill's policy acts inside the ensemble. A DADS library without an
ensemble imagines with its skill dynamics q(s' - s | s, z) alone, which predicts the skill's
feature trajectory (DADS's planner).
Older libraries cannot serve these metrics: ``MissingModelData`` names what is missing and the fix.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from trainer.agents.dads_dynamics import SkillDynamics
from trainer.common.batch import coalesce
from trainer.common.losses import LossFn
from trainer.envs import TaskReward
from trainer.library.format import SkillLibrary
from trainer.models.imagine import (
    ImaginedReturns,
    imagine_skill_features,
    imagine_states,
    score_states,
)
from trainer.selection.metrics import EPIC, SHORTLIST_FRACTION

if TYPE_CHECKING:
    from trainer.selection.view import LossRequest


class MissingModelData(ValueError):
    """The library lacks what the imagined metric needs (a fitted model, reset states)."""


@dataclass(frozen=True)
class Imagination:
    """Where a library imagines skills: its start states and how it rolls a skill out.

    States live in the model's own space: full observations for an ensemble, discriminator
    features for DADS's skill dynamics.
    """

    library: SkillLibrary
    reset: torch.Tensor  # (S, model state dim): the distinct start states

    @property
    def by_skill_dynamics(self) -> bool:
        return self.library.dynamics is None

    @property
    def members(self) -> int:
        dyn = self.library.dynamics
        return 1 if dyn is None else dyn.members

    def trajectories(
        self, start: torch.Tensor | None, skills: torch.Tensor, steps: list[int]
    ) -> torch.Tensor:
        """(E, K, S, sum(steps) + 1, state dim) for skills (K, segments, d) from ``start``
        (None: the env's reset states). From the reset states, concurrent requests' rollouts
        on the same library run as one batch where the service batches (trainer.runtime.batching):
        the candidates of every request go through the model together."""
        if start is not None:
            return self._trajectories(start, skills, steps)
        key = ("imagine", id(self.library), tuple(steps))
        return coalesce(key, functools.partial(self._batched_from_reset, steps=steps), skills)

    def _batched_from_reset(
        self, batch: Sequence[torch.Tensor], steps: list[int]
    ) -> list[torch.Tensor]:
        states = self._trajectories(self.reset, torch.cat(list(batch)), steps)
        return list(states.split([int(z.shape[0]) for z in batch], dim=1))

    def _trajectories(
        self, start: torch.Tensor, skills: torch.Tensor, steps: list[int]
    ) -> torch.Tensor:
        lib = self.library
        if lib.dynamics is not None:
            return imagine_states(lib.dynamics, lib.actor, start, skills, steps)
        assert isinstance(lib.discriminator, SkillDynamics)
        return imagine_skill_features(lib.discriminator, start, skills, steps)

    def features(self, states: torch.Tensor) -> torch.Tensor:
        if self.by_skill_dynamics:
            return states
        return self.library.env.disc_state(states)

    def returns(
        self, reward: TaskReward, steps: int, z: torch.Tensor, start: torch.Tensor | None = None
    ) -> ImaginedReturns:
        """The imagined return of each candidate z (K, d) over ``steps`` steps from ``start``
        (default: the env's reset states)."""
        states = self.trajectories(start, z[:, None], [steps])
        return score_states(self.features(states), [(reward, steps)])

    @torch.no_grad()
    def end_states(
        self, skill: list[float], steps: int, start: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Where the skill ends after ``steps`` steps in each member's imagination: (E, S, o),
        each member's start states of the next waypoint segment."""
        z = torch.tensor([skill], dtype=torch.float32)[:, None]
        states = self.trajectories(start, z, [steps])  # (E, 1, S, T + 1, o)
        return states[:, 0, :, -1]


def imagination(library: SkillLibrary) -> Imagination:
    """The library's imagination, or MissingModelData naming what it lacks."""
    reset = library.transitions.get("reset_obs")
    is_dads = isinstance(library.discriminator, SkillDynamics)
    if reset is None or (not is_dads and library.dynamics is None):
        needs = (
            "the env's reset states" if is_dads else "a dynamics model and the env's reset states"
        )
        raise MissingModelData(
            f"the imagined metrics need {needs}; library {library.digest[:12]} (format "
            f"{library.manifest.get('format_version')}) does not store them: pretrain it again "
            "(libraries of format 2 keep both) or fit a model for it (skillmatch fit-dynamics), "
            "or use metric 'epic'"
        )
    reset = torch.unique(reset, dim=0)
    by_features = library.dynamics is None  # DADS's skill dynamics, on features
    return Imagination(library, library.env.disc_state(reset) if by_features else reset)


def imagined_loss(
    library: SkillLibrary,
    reward: TaskReward,
    steps: int,
    start: torch.Tensor | None = None,
    worst_member: bool = False,
) -> LossFn:
    """loss(z (K, d)) = minus the imagined return over ``steps`` steps (from ``start``, default
    the env's reset states), so every selection method minimises it: the members' mean, or with
    ``worst_member`` the lowest member's (``imagined_min``; a single model is its own worst)."""
    imag = imagination(library)

    def loss(z: torch.Tensor) -> torch.Tensor:
        imagined = imag.returns(reward, steps, z, start)
        if worst_member:
            return -imagined.per_member.min(dim=0).values
        return -imagined.mean

    return loss


def shortlist_loss(epic: LossFn, imagined: LossFn, fraction: float = SHORTLIST_FRACTION) -> LossFn:
    """EPIC shortlists each batch (its best ``fraction``, at least one), the imagined return
    ranks the shortlist; the rest of the batch gets +inf, so no search keeps it. Only the
    shortlist is imagined: cheaper than ``imagined`` on the same budget."""

    def loss(z: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            e = epic(z).double()
        k = max(1, math.ceil(fraction * z.shape[0]))
        best = torch.topk(torch.nan_to_num(e, nan=math.inf), k, largest=False).indices
        out = torch.full((z.shape[0],), math.inf, dtype=torch.float64)
        out[best] = imagined(z[best]).double()
        return out

    return loss


def imagined_metric_loss(req: LossRequest, *, worst_member: bool = False) -> LossFn:
    """The registry's ``imagined`` (and, ``worst_member``, ``imagined_min``) loss."""
    lib = req.matching.library
    return imagined_loss(lib, req.reward, req.steps, req.start, worst_member=worst_member)


def shortlist_metric_loss(req: LossRequest, *, fraction: float = SHORTLIST_FRACTION) -> LossFn:
    """The registry's ``epic+imagined`` loss; its EPIC part is the view's own (cached) loss."""
    imagined = imagined_loss(req.matching.library, req.reward, req.steps, req.start)
    return shortlist_loss(req.matching.loss_fn(req.reward, EPIC), imagined, fraction)
