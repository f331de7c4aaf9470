"""Task JSON: pydantic v2 models (also the service's request schema) and ``parse_task``.

A task is exactly one of::

    {"reward": "<expr>"}
    {"goal": {"feature": "grip", "target": [1.3, 0.75, 0.55], "shape": "dense", "tolerance": 0.05}}
    {"waypoints": [{"reward": "<expr>", "steps": 50}, {"goal": {...}, "steps": 50}, ...]}

Structure is checked here (extra keys are forbidden, numbers must be finite, strict
types: ``"3"`` is not a step count and ``true`` is not a number); expressions are
parsed and checked against an env's features by :func:`trainer.spec.compile_task`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    RootModel,
    StringConstraints,
    Tag,
    ValidationError,
    model_validator,
)

from trainer.spec.errors import SpecError
from trainer.spec.limits import (
    MAX_NAME_LENGTH,
    MAX_SEGMENT_STEPS,
    MAX_SOURCE_LENGTH,
    MAX_TARGET_LENGTH,
    MAX_TASK_JSON_LENGTH,
    MAX_WAYPOINTS,
    MIN_WAYPOINTS,
)

FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]

FeatureName = Annotated[
    str,
    StringConstraints(strict=True, pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=MAX_NAME_LENGTH),
]

Expression = Annotated[
    str,
    Field(
        strict=True,
        max_length=MAX_SOURCE_LENGTH,
        description="A reward expression over the env's features, e.g. '-dist(pos, [50, -30])'.",
        examples=["-dist(pos, [50, -30])"],
    ),
]

Steps = Annotated[
    int, Field(strict=True, ge=1, le=MAX_SEGMENT_STEPS, description="Env steps of this segment.")
]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GoalSpec(_Model):
    """Reach ``target`` with ``feature``: dense = ``-dist(feature, target)``,
    sparse = ``within(feature, target, tolerance)``."""

    feature: FeatureName = Field(description="Name of a feature of the env, e.g. 'grip'.")
    target: Annotated[
        tuple[FiniteFloat, ...], Field(min_length=1, max_length=MAX_TARGET_LENGTH)
    ] = Field(description="Target value; its length must equal the feature's dimension.")
    shape: Literal["dense", "sparse"] = "dense"
    tolerance: Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)] = Field(
        default=0.05, description="Radius of success for the sparse shape."
    )


class RewardTask(_Model):
    """A single reward expression."""

    reward: Expression


class GoalTask(_Model):
    """A single goal, shorthand for an expression."""

    goal: GoalSpec


class Segment(_Model):
    """One segment of a sequenced task: a reward or a goal, and its number of steps."""

    reward: Expression | None = None
    goal: GoalSpec | None = None
    steps: Steps

    @model_validator(mode="after")
    def _one_of(self) -> Segment:
        if (self.reward is None) == (self.goal is None):
            raise ValueError("a segment needs exactly one of 'reward' or 'goal'")
        return self

    def as_task(self) -> RewardTask | GoalTask:
        """The segment's reward as a single task (without ``steps``)."""
        if self.goal is not None:
            return GoalTask(goal=self.goal)
        assert self.reward is not None
        return RewardTask(reward=self.reward)


class WaypointsTask(_Model):
    """A sequence of 2 to 16 segments, matched one skill per segment."""

    waypoints: Annotated[
        tuple[Segment, ...], Field(min_length=MIN_WAYPOINTS, max_length=MAX_WAYPOINTS)
    ]


Task = RewardTask | GoalTask | WaypointsTask

_TAGS = ("reward", "goal", "waypoints")
_KIND_MESSAGE = "a task needs exactly one of the keys 'reward', 'goal' or 'waypoints'"


def _task_kind(value: Any) -> str | None:
    if isinstance(value, RewardTask):
        return "reward"
    if isinstance(value, GoalTask):
        return "goal"
    if isinstance(value, WaypointsTask):
        return "waypoints"
    if isinstance(value, Mapping):
        present = [k for k in _TAGS if k in value]
        if len(present) == 1:
            return present[0]
    return None


TaskUnion = Annotated[
    Annotated[RewardTask, Tag("reward")]
    | Annotated[GoalTask, Tag("goal")]
    | Annotated[WaypointsTask, Tag("waypoints")],
    Discriminator(_task_kind, custom_error_type="task_kind", custom_error_message=_KIND_MESSAGE),
]


class TaskSpec(RootModel[TaskUnion]):
    """Any task; ``TaskSpec.model_validate(obj).root`` is a RewardTask, GoalTask or WaypointsTask."""

    model_config = ConfigDict(frozen=True)


def format_location(loc: tuple[int | str, ...]) -> str | None:
    """``("waypoints", 2, "steps")`` -> ``"waypoints[2].steps"``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or None


def spec_error_from_validation(err: ValidationError) -> SpecError:
    """The first problem of a pydantic error on a task body, as a SpecError.

    For services that let their framework validate ``TaskSpec`` bodies: the 422 then
    has the same code, message and location as :func:`parse_task` would give.
    """
    errors = err.errors(include_url=False)
    # A failed item also makes pydantic report "too short after validation" for its list:
    # drop such follow-on length errors when a problem inside the list is reported.
    errors = [
        e
        for e in errors
        if not (
            e["type"] in ("too_short", "too_long")
            and any(
                len(o["loc"]) > len(e["loc"]) and o["loc"][: len(e["loc"])] == e["loc"]
                for o in errors
            )
        )
    ] or errors
    first = errors[0]
    kind = first["type"]
    loc = tuple(first["loc"])
    if kind != "task_kind" and loc and loc[0] in _TAGS:
        loc = loc[1:]  # the union tag pydantic puts first
    location = format_location(loc)
    msg = str(first["msg"]).removeprefix("Value error, ")
    code = "invalid_task"
    if kind == "extra_forbidden":
        msg = f"unknown key '{loc[-1]}' (extra keys are not allowed)"
    elif kind == "missing":
        msg = "this key is required"
    elif kind == "json_invalid":
        msg = f"the task is not valid JSON ({msg})"
    elif kind in ("too_short", "too_long") and loc == ("waypoints",):
        code = "limit"
        given = first.get("input")
        got = (
            len(given)
            if isinstance(given, list | tuple)
            else first.get("ctx", {}).get("actual_length")
        )
        msg = f"a waypoints task needs {MIN_WAYPOINTS} to {MAX_WAYPOINTS} segments, got {got}"
    elif kind == "string_too_long":
        code = "limit"
        msg = f"an expression may have at most {MAX_SOURCE_LENGTH} characters"
    else:
        msg = msg[:1].lower() + msg[1:]
    if len(errors) > 1:
        more = len(errors) - 1
        msg += f" (and {more} more problem{'s' if more > 1 else ''})"
    message = f"{location}: {msg}" if location else msg
    return SpecError(code, message, None, location)


def parse_task(obj: Task | TaskSpec | Mapping[str, Any] | str | bytes) -> Task:
    """Validate a task given as a dict, a JSON string, or a model; raise SpecError if invalid.

    Errors have code ``invalid_task`` (or ``limit`` for too few/many segments or a too
    long expression) and a ``location`` such as ``"waypoints[2].steps"``.
    """
    if isinstance(obj, RewardTask | GoalTask | WaypointsTask):
        return obj
    if isinstance(obj, TaskSpec):
        return obj.root
    try:
        if isinstance(obj, str | bytes):
            if len(obj) > MAX_TASK_JSON_LENGTH:
                raise SpecError(
                    "limit", f"the task JSON is longer than {MAX_TASK_JSON_LENGTH} characters"
                )
            spec = TaskSpec.model_validate_json(obj)
        elif isinstance(obj, Mapping):
            spec = TaskSpec.model_validate(dict(obj))
        else:
            raise SpecError(
                "invalid_task", f"a task must be a JSON object, not {type(obj).__name__}"
            )
    except ValidationError as err:
        raise spec_error_from_validation(err) from None
    return spec.root


def canonical_json(task: Task | Segment | GoalSpec) -> str:
    """Canonical JSON: defaults filled in, nulls dropped, keys sorted, no whitespace."""
    data = task.model_dump(mode="json", exclude_none=True)
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def hash_json_obj(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def spec_hash(task: Task) -> str:
    """sha256 (hex) of the task's canonical JSON."""
    return hashlib.sha256(canonical_json(task).encode("utf-8")).hexdigest()
