"""What every environment declares: named features, workspace bounds, horizon, and the facts
the rest of the code asks about it (batched form, pretraining defaults, matching and evaluation
choices, shipped library), so that nothing outside an env's own module switches on its name."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Protocol

import torch

# A batched task reward r(s, s') over (B, d) tensors of discriminator-space states.
TaskReward = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class BatchedEnv(Protocol):
    """n envs as one: reset() -> (n, obs_dim), step(actions) -> (n, obs_dim); no auto-reset."""

    n_envs: int

    def reset(self) -> torch.Tensor: ...
    def step(self, action: torch.Tensor) -> torch.Tensor: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class ShippedLibrary:
    """A default skill library shipped inside the package for one env."""

    dir: str  # directory under trainer/assets/libraries/
    name: str  # the registry name the service registers it as on first start


@dataclass(frozen=True)
class Feature:
    """A named slice of the flat observation, with the box it lives in."""

    name: str
    start: int
    dim: int
    low: tuple[float, ...]
    high: tuple[float, ...]
    # The physical unit of its components ("m", "rad"); "" for the abstract units of a toy env.
    # Plots label their axes with it.
    unit: str = ""

    @property
    def stop(self) -> int:
        return self.start + self.dim


@dataclass(frozen=True)
class EnvSpec:
    """Static facts about one environment that the matching core relies on.

    ``disc_features`` are the features the skill discriminator sees; EPIC samples
    states in that reduced space, so tasks are compiled against ``matching_schema``.

    Everything else that depends on the env lives here too: adding an env is its module plus
    its spec in the tuple that builds ``trainer.envs.ENV_SPECS``. The mapping fields are
    left out of the hash (so a spec is hashable) and are not to be mutated.
    """

    name: str
    gym_id: str
    features: tuple[Feature, ...]
    disc_features: tuple[str, ...]
    horizon: int
    action_dim: int
    skill_steps: int = 50  # pretraining resamples z this often
    # Typical largest one-step change of a discriminator feature: the scale of local EPIC pairs
    # and of DADS's modelled deltas.
    step_scale: float = 1.0
    notes: str = ""
    extra: Mapping[str, float] = field(default_factory=dict, hash=False)
    # The fastest batched form of the env: n -> BatchedEnv (None: the env has none).
    make_batched: Callable[[int], BatchedEnv] | None = None
    # Whether the batched form can start episodes at given states (``reset_to``).
    can_reset_to: bool = False
    # Most envs one batched env should hold (torch batches are free, MuJoCo copies are not);
    # the default is LockstepEnvs.max_batch.
    batch_limit: int = 64
    # Pretraining defaults (PretrainConfig fields), under explicit overrides; a field the
    # algorithm lacks (apt_weight for DADS) does not apply.
    pretrain_defaults: Mapping[str, Any] = field(default_factory=dict, hash=False)
    # SamplingConfig entries recommended with local EPIC sampling (pair_mode "step").
    local_matching: Mapping[str, Any] = field(default_factory=dict, hash=False)
    # EvalBudget fields that differ from its defaults (sized to what one rollout costs).
    eval_budget: Mapping[str, int] = field(default_factory=dict, hash=False)
    # The default library shipped for this env, if any.
    shipped_library: ShippedLibrary | None = None
    # The 2-D views a picture of the workspace shows, as pairs of discriminator components
    # ("kettle.x", "slide"); empty: the first feature's plane (a top and a side view if 3-D).
    views: tuple[tuple[str, str], ...] = ()
    # Feature groups of CIC's exploration bonus, one particle-entropy term each with its own
    # scale, so that a small motion of a switch counts as much as a large one of a kettle;
    # empty: one term over the discriminator's input.
    explore_groups: tuple[tuple[str, ...], ...] = ()

    def __post_init__(self) -> None:
        # Module-level singletons: their tables are read-only views, not shared mutable dicts.
        for name in ("extra", "pretrain_defaults", "local_matching", "eval_budget"):
            object.__setattr__(self, name, MappingProxyType(dict(getattr(self, name))))

    def feature(self, name: str) -> Feature:
        for f in self.features:
            if f.name == name:
                return f
        raise KeyError(name)

    @property
    def obs_dim(self) -> int:
        return max(f.stop for f in self.features)

    @property
    def schema(self) -> dict[str, int]:
        """Feature schema of the full observation (name -> dimension), in layout order."""
        return {f.name: f.dim for f in sorted(self.features, key=lambda f: f.start)}

    @property
    def matching_schema(self) -> dict[str, int]:
        """Schema of the discriminator's input, the space EPIC samples in."""
        return {n: self.feature(n).dim for n in self.disc_features}

    @property
    def disc_dim(self) -> int:
        return sum(self.feature(n).dim for n in self.disc_features)

    def disc_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Workspace box (low, high) of the discriminator input."""
        return self.bounds(self.disc_features)

    def obs_bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Box (low, high) of the full observation, used to normalise policy and critic inputs."""
        return self.bounds(tuple(self.schema))

    def bounds(self, names: tuple[str, ...]) -> tuple[torch.Tensor, torch.Tensor]:
        """Box (low, high) of the named features, concatenated in the given order."""
        low: list[float] = []
        high: list[float] = []
        for n in names:
            f = self.feature(n)
            low.extend(f.low)
            high.extend(f.high)
        return torch.tensor(low), torch.tensor(high)

    def project(self, obs: torch.Tensor, names: tuple[str, ...]) -> torch.Tensor:
        """The named features of flat observations (..., obs_dim), concatenated in order."""
        parts = [obs[..., self.feature(n).start : self.feature(n).stop] for n in names]
        return torch.cat(parts, dim=-1)

    def disc_state(self, obs: torch.Tensor) -> torch.Tensor:
        """Project flat observations (..., obs_dim) to discriminator input (..., disc_dim)."""
        return self.project(obs, self.disc_features)
