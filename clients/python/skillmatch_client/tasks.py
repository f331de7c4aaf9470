"""Small builders for tasks in the reward-spec language (plain dicts work just as well).

>>> Reward("-dist(pos, [50, -30])").to_dict()
{'reward': '-dist(pos, [50, -30])'}
>>> Goal(feature="pos", target=[20, 40]).to_dict()
{'goal': {'feature': 'pos', 'target': [20.0, 40.0]}}
>>> Waypoints([Segment(Goal("pos", [50, 0]), steps=100), ("-dist(pos, [50, 50])", 100)]).to_dict()
... # doctest: +NORMALIZE_WHITESPACE
{'waypoints': [{'goal': {'feature': 'pos', 'target': [50.0, 0.0]}, 'steps': 100},
               {'reward': '-dist(pos, [50, 50])', 'steps': 100}]}
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias

__all__ = ["Reward", "Goal", "Segment", "Waypoints", "TaskLike", "task_to_dict"]


@dataclass(frozen=True)
class Reward:
    """``{"reward": expr}``: an expression over the env's named features."""

    expr: str

    def to_dict(self) -> dict[str, Any]:
        return {"reward": self.expr}


@dataclass(frozen=True)
class Goal:
    """``{"goal": {...}}``: reach ``target`` with ``feature`` (dense: ``-dist``, sparse:
    ``within(feature, target, tolerance)``)."""

    feature: str
    target: Sequence[float]
    shape: Literal["dense", "sparse"] | None = None
    tolerance: float | None = None

    def spec(self) -> dict[str, Any]:
        out: dict[str, Any] = {"feature": self.feature, "target": [float(x) for x in self.target]}
        if self.shape is not None:
            out["shape"] = self.shape
        if self.tolerance is not None:
            out["tolerance"] = float(self.tolerance)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"goal": self.spec()}


@dataclass(frozen=True)
class Segment:
    """One waypoint segment: a reward or a goal, held for ``steps`` env steps."""

    task: Reward | Goal | str | Mapping[str, Any]
    steps: int

    def to_dict(self) -> dict[str, Any]:
        inner = task_to_dict(self.task)
        if "waypoints" in inner:
            raise ValueError("a waypoint segment cannot itself be a waypoints task")
        return {**inner, "steps": int(self.steps)}


SegmentLike: TypeAlias = (
    "Segment | tuple[Reward | Goal | str | Mapping[str, Any], int] | Mapping[str, Any]"
)


@dataclass(frozen=True)
class Waypoints:
    """``{"waypoints": [...]}``: a sequenced task; one skill is selected per segment.

    Segments may be :class:`Segment`, ``(task, steps)`` pairs, or dicts such as
    ``{"reward": "...", "steps": 50}``.
    """

    segments: Sequence[SegmentLike] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"waypoints": [_segment(s) for s in self.segments]}


def _segment(s: SegmentLike) -> dict[str, Any]:
    if isinstance(s, Segment):
        return s.to_dict()
    if isinstance(s, tuple):
        task, steps = s
        return Segment(task, steps).to_dict()
    if isinstance(s, Mapping):
        return dict(s)
    raise TypeError(f"not a waypoint segment: {s!r}")


TaskLike: TypeAlias = "Reward | Goal | Waypoints | str | Mapping[str, Any]"


def task_to_dict(task: TaskLike) -> dict[str, Any]:
    """The JSON form of a task. A bare string is a reward expression."""
    if isinstance(task, Reward | Goal | Waypoints):
        return task.to_dict()
    if isinstance(task, str):
        return {"reward": task}
    if isinstance(task, Mapping):
        return _jsonable(task)
    if isinstance(task, Iterable):
        raise TypeError(
            "a task is a dict, a str, or Reward/Goal/Waypoints; "
            "wrap a list of segments in Waypoints([...])"
        )
    raise TypeError(f"not a task: {task!r}")


def _jsonable(value: Any) -> Any:
    if isinstance(value, Reward | Goal | Waypoints | Segment):
        return value.to_dict()
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    return value
