"""Where skills go, in the env's workspace: the data of the skill atlas and of a selection's path.

The workspace is the discriminator's feature space (planar: ``pos``, the xy plane; Fetch Reach:
the gripper's xyz, drawn as a top and a side view; Fetch Push: the block's xy). Trajectories
come from the library's own model when it has one (its dynamics ensemble with the policy, the
members' mean; or a DADS library's skill dynamics), so drawing one costs no env sample; a
library without a model shows its stored pretraining transitions instead, each coloured by the
nearest of the atlas's skills. No matplotlib here: ``service.ui.charts`` draws.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from trainer.agents.rollout import rollout_sequence
from trainer.envs import EnvSpec
from trainer.library.format import SkillLibrary
from trainer.selection.imagined_metric import MissingModelData, imagination

ATLAS_SKILLS = 12
MAX_POINTS = 4000  # stored transitions drawn in an atlas without a model
_AXIS_NAMES = ("x", "y", "z")


@dataclass(frozen=True)
class Axis:
    """One component of the workspace: its index in the feature vector, label and range."""

    index: int
    label: str
    low: float
    high: float


def workspace_axes(spec: EnvSpec) -> list[Axis]:
    """The components of the env's discriminator features, labelled with their units."""
    axes: list[Axis] = []
    for name in spec.disc_features:
        f = spec.feature(name)
        unit = f.unit or "workspace units"
        for k in range(f.dim):
            part = _AXIS_NAMES[k] if f.dim <= len(_AXIS_NAMES) else str(k)
            label = f"{name}.{part} ({unit})" if f.dim > 1 else f"{name} ({unit})"
            axes.append(Axis(len(axes), label, f.low[k], f.high[k]))
    return axes


def panels(spec: EnvSpec) -> list[tuple[Axis, Axis]]:
    """The 2-D views a plot of the workspace shows: the env's own ``views`` where it names
    them (Kitchen: the kettle from above, the cabinet doors, the switch); else the plane itself
    for 2-D features, and for 3-D ones the top view (x, y) and the side view (x, z)."""
    axes = workspace_axes(spec)
    if spec.views:
        by_name = {a.label.split(" ")[0]: a for a in axes}
        return [(by_name[x], by_name[y]) for x, y in spec.views]
    if len(axes) < 2:
        return []
    if len(axes) == 2:
        return [(axes[0], axes[1])]
    return [(axes[0], axes[1]), (axes[0], axes[2])]


def feature_slices(spec: EnvSpec) -> dict[str, slice]:
    """Each discriminator feature's slice of the workspace vector."""
    out: dict[str, slice] = {}
    at = 0
    for name in spec.disc_features:
        dim = spec.feature(name).dim
        out[name] = slice(at, at + dim)
        at += dim
    return out


@dataclass
class Atlas:
    """Where ``skills`` (K, d) go from the start state ``start`` (workspace vector).

    ``paths`` (K, T + 1, w): their trajectories (from a model), or None; then ``points``
    (N, w) are stored transitions and ``labels`` (N,) the nearest skill of each."""

    skills: torch.Tensor
    start: torch.Tensor | None
    source: str
    paths: torch.Tensor | None = None
    points: torch.Tensor | None = None
    labels: torch.Tensor | None = None


def atlas_skills(library: SkillLibrary, n: int = ATLAS_SKILLS) -> torch.Tensor:
    """``n`` skills spread over the support (a scrambled Sobol sequence, seed 0): the same
    for every version of the same shape, so two atlases compare."""
    low, high = library.support
    engine = torch.quasirandom.SobolEngine(library.skill_dim, scramble=True, seed=0)
    return low + (high - low) * engine.draw(n)


def _mean_paths(library: SkillLibrary, skills: torch.Tensor, steps: list[int]) -> torch.Tensor:
    """(K, T + 1, w): the members' mean trajectory of each skill sequence (K, segments, d)
    from the first of the env's reset states, in the workspace. MissingModelData without a
    model."""
    imag = imagination(library)
    states = imag.trajectories(imag.reset[:1], skills, steps)  # (E, K, 1, T + 1, o)
    return imag.features(states)[:, :, 0].mean(dim=0)


@torch.no_grad()
def skill_atlas(library: SkillLibrary, n: int = ATLAS_SKILLS) -> Atlas:
    """The atlas of ``library``: ``n`` skills over the env's horizon, in its model."""
    skills = atlas_skills(library, n)
    horizon = library.env.horizon
    try:
        paths = _mean_paths(library, skills[:, None], [horizon])
    except MissingModelData:
        pass
    else:
        source = (
            "the library's skill dynamics"
            if library.dynamics is None
            else f"the library's dynamics model (mean of {library.dynamics.members} members)"
        )
        return Atlas(skills, paths[0, 0], source, paths=paths)
    return _stored_atlas(library, skills)


def _stored_atlas(library: SkillLibrary, skills: torch.Tensor) -> Atlas:
    """Stored pretraining transitions, coloured by the nearest atlas skill."""
    spec = library.env
    tr, replay = library.transitions, library.replay
    if "next_obs" in tr and "skill" in tr:
        points, z, source = spec.disc_state(tr["next_obs"]), tr["skill"], "stored transitions"
        start = spec.disc_state(tr["reset_obs"][0]) if "reset_obs" in tr else None
    elif "s_next" in replay and "z" in replay:
        points, z, source = replay["s_next"], replay["z"], "stored replay sample"
        start = None
    else:
        return Atlas(skills, None, "nothing: the library stores neither a model nor transitions")
    if points.shape[0] > MAX_POINTS:
        keep = torch.randperm(points.shape[0], generator=torch.Generator().manual_seed(0))
        points, z = points[keep[:MAX_POINTS]], z[keep[:MAX_POINTS]]
    labels = torch.cdist(z.float(), skills).argmin(dim=1)
    return Atlas(skills, start, source, points=points.float(), labels=labels)


@dataclass
class SkillPath:
    """The path (T + 1, w) of a selection's skills, segment by segment."""

    states: torch.Tensor
    bounds: list[tuple[int, int]]  # each segment's [first, last] state index
    source: str


@torch.no_grad()
def skill_path(library: SkillLibrary, skills: list[list[float]], steps: list[int]) -> SkillPath:
    """Where the picked skill (one per segment) goes from the start state: in the library's
    model (no env sample), else rolled out in the env itself."""
    z = torch.tensor([skills], dtype=torch.float32)  # (1, segments, d)
    bounds, at = [], 0
    for n in steps:
        bounds.append((at, at + n))
        at += n
    try:
        states = _mean_paths(library, z, steps)[0]
        source = "imagined in the library's model"
    except MissingModelData:
        full = rollout_sequence(library.actor, library.env, z, steps)
        states, source = library.env.disc_state(full[0]), "rolled out in the env"
    return SkillPath(states, bounds, source)
