"""Hard limits of the reward spec language.

Every limit is checked before the work it bounds, and a violation is a
:class:`~trainer.spec.errors.SpecError` with code ``"limit"``: never a hang, a
``RecursionError`` or a crash.
"""

from __future__ import annotations

#: Longest expression source, in characters (checked before parsing).
MAX_SOURCE_LENGTH = 4096

#: Most AST nodes in one expression.
MAX_NODES = 512

#: Deepest AST (a leaf alone has depth 1); also bounds bracket nesting.
MAX_DEPTH = 32

#: Most tokens in one expression. Not one of the headline limits: a valid expression
#: of at most MAX_NODES nodes without redundant parentheses stays well below it; it
#: bounds the parser's work on inputs that are long but shallow in nodes.
MAX_TOKENS = 2048

#: Fewest and most segments of a waypoints task.
MIN_WAYPOINTS = 2
MAX_WAYPOINTS = 16

#: Longest goal target vector (feature dimensions are far smaller).
MAX_TARGET_LENGTH = 256

#: Most steps of one waypoint segment.
MAX_SEGMENT_STEPS = 1_000_000

#: Longest task JSON text accepted by ``parse_task`` when given a string.
MAX_TASK_JSON_LENGTH = 262_144

#: Longest feature name in a schema or a goal.
MAX_NAME_LENGTH = 64
