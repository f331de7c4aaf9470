"""The reward spec language: task JSON -> batched torch rewards ``r(s, s') -> (B,)``.

>>> from trainer.spec import compile_expression
>>> r = compile_expression("-dist(pos, [50, -30])", {"pos": 2})
>>> import torch
>>> r(torch.zeros(4, 2), torch.tensor([[50.0, -30.0]] * 4)).tolist()
[-0.0, -0.0, -0.0, -0.0]

See docs/spec.md for the grammar, the functions, the limits and examples. Knows no env: a
task names features, and whoever compiles it passes their dimensions.

May import: trainer.common.
"""

from trainer.spec.ast import Node, to_source
from trainer.spec.compiler import (
    CompiledSegment,
    CompiledTask,
    compile_ast,
    compile_expression,
    compile_goal,
    compile_task,
    goal_to_ast,
    goal_to_source,
)
from trainer.spec.errors import ERROR_CODES, SpecError
from trainer.spec.interpret import CompiledReward
from trainer.spec.parser import parse_expression
from trainer.spec.schema import FeatureSchema
from trainer.spec.task import (
    GoalSpec,
    GoalTask,
    RewardTask,
    Segment,
    Task,
    TaskSpec,
    WaypointsTask,
    canonical_json,
    parse_task,
    spec_error_from_validation,
    spec_hash,
)
from trainer.spec.typecheck import FUNCTIONS, SCALAR, ValueType, typecheck

__all__ = [
    "ERROR_CODES",
    "FUNCTIONS",
    "SCALAR",
    "CompiledReward",
    "CompiledSegment",
    "CompiledTask",
    "FeatureSchema",
    "GoalSpec",
    "GoalTask",
    "Node",
    "RewardTask",
    "Segment",
    "SpecError",
    "Task",
    "TaskSpec",
    "ValueType",
    "WaypointsTask",
    "canonical_json",
    "compile_ast",
    "compile_expression",
    "compile_goal",
    "compile_task",
    "goal_to_ast",
    "goal_to_source",
    "parse_expression",
    "parse_task",
    "spec_error_from_validation",
    "spec_hash",
    "to_source",
    "typecheck",
]
