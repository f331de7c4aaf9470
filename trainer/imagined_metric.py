"""The ``imagined`` metric of a library: minus the return a skill earns inside its model.

A CIC library of format 2 stores a dynamics ensemble fitted on its pretraining transitions and
the env's reset observations (trainer.library); older libraries, and DADS libraries (whose own
skill dynamics are not wired to this metric yet), cannot serve it: ``MissingModelData`` names
what is missing and the fix.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from trainer.dynamics import DynamicsEnsemble
from trainer.envs import TaskReward
from trainer.imagine import imagine_states, imagined_returns
from trainer.library import SkillLibrary

LossFn = Callable[[torch.Tensor], torch.Tensor]


class MissingModelData(ValueError):
    """The library lacks what the imagined metric needs (a fitted model, reset states)."""


def library_model(library: SkillLibrary) -> tuple[DynamicsEnsemble, torch.Tensor]:
    """The library's dynamics ensemble and its distinct reset observations."""
    if library.algo == "dads":
        raise MissingModelData(
            "metric 'imagined' is not available for DADS libraries yet (their skill dynamics "
            "model s' - s, not the full observation); use metric 'epic'"
        )
    if not library.has_model or library.dynamics is None or "reset_obs" not in library.transitions:
        raise MissingModelData(
            f"metric 'imagined' needs a dynamics model and the env's reset states; library "
            f"{library.digest[:12]} (format {library.manifest.get('format_version')}) stores "
            "neither: pretrain it again (libraries of format 2 keep both), or use metric 'epic'"
        )
    return library.dynamics, torch.unique(library.transitions["reset_obs"], dim=0)


def imagined_loss(
    library: SkillLibrary, reward: TaskReward, steps: int, start: torch.Tensor | None = None
) -> LossFn:
    """loss(z (K, d)) = minus the imagined return over ``steps`` steps (from ``start``, default
    the env's reset states), so every selection method minimises it."""
    model, reset = library_model(library)
    origin = reset if start is None else start

    def loss(z: torch.Tensor) -> torch.Tensor:
        got = imagined_returns(model, library.actor, library.env, origin, z, [(reward, steps)])
        return -got.mean

    return loss


@torch.no_grad()
def imagined_end_states(
    library: SkillLibrary, skill: list[float], steps: int, start: torch.Tensor | None = None
) -> torch.Tensor:
    """Where the skill ends after ``steps`` steps in each member's imagination: (E * S, o), the
    start states of the next waypoint segment."""
    model, reset = library_model(library)
    origin = reset if start is None else start
    z = torch.tensor([skill], dtype=torch.float32)[:, None]
    states = imagine_states(model, library.actor, origin, z, [steps])  # (E, 1, S, T + 1, o)
    return states[:, 0, :, -1].reshape(-1, states.shape[-1])
