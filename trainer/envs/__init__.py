"""Environments: each declares its features, bounds, horizon and the rest of its facts (an EnvSpec).

Adding an env: its module (an ``EnvSpec`` with its batched factory, defaults and budgets) plus
its spec in the tuple that builds ``ENV_SPECS`` below. Nothing else switches on an env's name.

May import: trainer.common.
"""

from __future__ import annotations

from trainer.envs.base import BatchedEnv, EnvSpec, Feature, ShippedLibrary, TaskReward
from trainer.envs.planar import PLANAR, BatchedPlanar, PlanarEnv

from trainer.envs.fetch import (  # isort: skip  (after base, which it imports)
    FETCH_PUSH,
    FETCH_REACH,
    FetchPushPrimitivesEnv,
    FetchReachEnv,
)

from trainer.envs.fetch_obstacles import LAYOUTS as SCENES  # isort: skip  (after fetch)
from trainer.envs.fetch_obstacles import scene_segment_steps, scene_start  # isort: skip
from trainer.envs.kitchen import FRANKA_KITCHEN, FrankaKitchenEnv  # isort: skip

ENV_SPECS: dict[str, EnvSpec] = {
    s.name: s for s in (PLANAR, FETCH_REACH, FETCH_PUSH, FRANKA_KITCHEN)
}
# The env that commands and the service use when none is named (its shipped library is the
# service's main default).
DEFAULT_ENV = PLANAR.name


def get_env_spec(name: str) -> EnvSpec:
    try:
        return ENV_SPECS[name]
    except KeyError:
        raise ValueError(f"unknown env {name!r}; known: {', '.join(sorted(ENV_SPECS))}") from None


def make_batched_env(spec: EnvSpec, n: int) -> BatchedEnv:
    """The env's fastest batched implementation (its spec's ``make_batched``)."""
    if spec.make_batched is None:
        raise ValueError(f"no batched implementation of env {spec.name!r}")
    return spec.make_batched(n)


def feature_table(specs: tuple[EnvSpec, ...] | None = None) -> str:
    """The Markdown table of every env's features (docs/spec.md section 3 is this table)."""
    rows = ["| Env | Feature | Dim | Range | Tasks |", "|---|---|---|---|---|"]
    for spec in specs if specs is not None else tuple(ENV_SPECS.values()):
        for i, f in enumerate(sorted(spec.features, key=lambda f: f.start)):
            env = f"`{spec.name}`" if i == 0 else ""
            tasks = "yes" if f.name in spec.disc_features else ""
            rows.append(f"| {env} | `{f.name}` | {f.dim} | {_box(f)} | {tasks} |")
    return "\n".join(rows) + "\n"


def _box(f: Feature) -> str:
    def num(x: float) -> str:
        return f"{x:g}"

    if len(set(f.low)) == 1 and len(set(f.high)) == 1:
        power = "" if f.dim == 1 else {2: "²", 3: "³"}.get(f.dim, f"^{f.dim}")
        return f"[{num(f.low[0])}, {num(f.high[0])}]{power}"
    return " × ".join(f"[{num(lo)}, {num(hi)}]" for lo, hi in zip(f.low, f.high, strict=True))


__all__ = [
    "DEFAULT_ENV",
    "ENV_SPECS",
    "BatchedEnv",
    "EnvSpec",
    "FETCH_PUSH",
    "FETCH_REACH",
    "FRANKA_KITCHEN",
    "Feature",
    "PLANAR",
    "SCENES",
    "BatchedPlanar",
    "FetchPushPrimitivesEnv",
    "FetchReachEnv",
    "FrankaKitchenEnv",
    "PlanarEnv",
    "ShippedLibrary",
    "TaskReward",
    "feature_table",
    "get_env_spec",
    "make_batched_env",
    "scene_segment_steps",
    "scene_start",
]
