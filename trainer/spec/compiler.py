"""Expressions and tasks -> compiled rewards."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from trainer.spec.ast import Call, Feature, Node, Number, Unary, Vector
from trainer.spec.errors import SpecError
from trainer.spec.interpret import CompiledReward, compile_ast
from trainer.spec.parser import parse_expression
from trainer.spec.schema import FeatureSchema, SchemaLike
from trainer.spec.task import (
    GoalSpec,
    GoalTask,
    RewardTask,
    Task,
    TaskSpec,
    WaypointsTask,
    canonical_json,
    hash_json_obj,
    parse_task,
    spec_hash,
)
from trainer.spec.typecheck import did_you_mean, shorten

logger = logging.getLogger(__name__)


def goal_to_ast(goal: GoalSpec) -> Node:
    """The AST a goal stands for: dense ``-dist(f, target)``, sparse ``within(f, target, tol)``."""
    feature = Feature(goal.feature)
    target = Vector(tuple(Number(float(v)) for v in goal.target))
    if goal.shape == "dense":
        return Unary("-", Call("dist", (feature, target)))
    return Call("within", (feature, target, Number(float(goal.tolerance))))


def goal_to_source(goal: GoalSpec) -> str:
    """The expression text of a goal; parses to :func:`goal_to_ast`'s tree."""
    target = "[" + ", ".join(repr(float(v)) for v in goal.target) + "]"
    if goal.shape == "dense":
        return f"-dist({goal.feature}, {target})"
    return f"within({goal.feature}, {target}, {float(goal.tolerance)!r})"


def compile_expression(
    src: str, schema: SchemaLike, *, location: str | None = None
) -> CompiledReward:
    """Parse, type-check and compile one expression (it must be a scalar).

    ``location`` (e.g. ``"waypoints[1].reward"``) is attached to any SpecError.
    """
    try:
        root = parse_expression(src)
        return compile_ast(root, schema, source=src, spec_hash=hash_json_obj({"reward": src}))
    except SpecError as err:
        if location is None:
            raise
        raise err.with_location(location) from None


def compile_goal(
    goal: GoalSpec, schema: SchemaLike, *, location: str | None = "goal"
) -> CompiledReward:
    """Compile a goal shorthand, checking the feature and the target length."""
    schema = FeatureSchema.coerce(schema)
    prefix = f"{location}." if location else ""
    if goal.feature not in schema:
        features = list(schema)
        raise SpecError(
            "unknown_name",
            f"unknown feature '{shorten(goal.feature)}'{did_you_mean(goal.feature, features)}"
            f" (the features are: {', '.join(features)})",
            None,
            f"{prefix}feature",
        )
    dim = schema[goal.feature]
    if len(goal.target) != dim:
        raise SpecError(
            "dimension",
            f"the target has {len(goal.target)} numbers, but feature '{goal.feature}' "
            f"has {dim} dimension{'s' if dim != 1 else ''}",
            None,
            f"{prefix}target",
        )
    try:
        return compile_ast(
            goal_to_ast(goal),
            schema,
            source=goal_to_source(goal),
            spec_hash=spec_hash(GoalTask(goal=goal)),
        )
    except SpecError as err:  # pragma: no cover - checked above
        raise err.with_location(location) if location else err from None


@dataclass(frozen=True)
class CompiledSegment:
    """One reward of a task; ``steps`` is None for single (non-sequenced) tasks."""

    reward: CompiledReward
    steps: int | None


@dataclass(frozen=True)
class CompiledTask:
    """A compiled task: one segment, or 2..16 for a waypoints task."""

    task: Task
    schema: FeatureSchema
    segments: list[CompiledSegment]
    is_sequence: bool
    spec_hash: str

    @property
    def reward(self) -> CompiledReward:
        """The reward of a single task (a sequence has no single reward)."""
        if self.is_sequence:
            raise ValueError("a waypoints task has one reward per segment; use .segments")
        return self.segments[0].reward

    @property
    def canonical_json(self) -> str:
        return canonical_json(self.task)


def compile_task(
    task: Task | TaskSpec | Mapping[str, Any] | str | bytes, schema: SchemaLike
) -> CompiledTask:
    """Validate (see :func:`parse_task`) and compile every reward of a task."""
    parsed = parse_task(task)
    schema = FeatureSchema.coerce(schema)
    segments: list[CompiledSegment] = []
    if isinstance(parsed, RewardTask):
        segments.append(
            CompiledSegment(compile_expression(parsed.reward, schema, location="reward"), None)
        )
    elif isinstance(parsed, GoalTask):
        segments.append(CompiledSegment(compile_goal(parsed.goal, schema, location="goal"), None))
    else:
        assert isinstance(parsed, WaypointsTask)
        for i, seg in enumerate(parsed.waypoints):
            where = f"waypoints[{i}]"
            if seg.goal is not None:
                reward = compile_goal(seg.goal, schema, location=f"{where}.goal")
            else:
                assert seg.reward is not None
                reward = compile_expression(seg.reward, schema, location=f"{where}.reward")
            segments.append(CompiledSegment(reward, seg.steps))
    return CompiledTask(
        task=parsed,
        schema=schema,
        segments=segments,
        is_sequence=isinstance(parsed, WaypointsTask),
        spec_hash=spec_hash(parsed),
    )
