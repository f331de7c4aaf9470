"""Targets a task names outside the range of their feature: a warning, not an error.

A goal such as ``(500, 500)`` on planar (whose ``pos`` lies in [-128, 128]²) is a valid reward:
it ranks states by how close they get, and every skill stays far from it. Selection still runs,
but the answer says so (``warnings``). Found for goals and for literal targets of ``dist``,
``dist1`` and ``within`` in expressions (``-dist(pos, [500, 0])``); other expressions are not
analysed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from trainer.spec.ast import Call, Component, Feature, Node, Number, Unary, Vector, walk
from trainer.spec.compiler import CompiledTask
from trainer.spec.task import GoalTask, WaypointsTask

#: feature name -> (low, high), one float per component.
Bounds = Mapping[str, tuple[Sequence[float], Sequence[float]]]

_TARGET_CALLS = ("dist", "dist1", "within")


def segment_locations(task: CompiledTask) -> list[str]:
    """Where each segment's reward sits in the task JSON: ``"reward"``, ``"goal"``,
    ``"waypoints[1].reward"``..."""
    t = task.task
    if isinstance(t, WaypointsTask):
        return [
            f"waypoints[{i}].{'goal' if seg.goal is not None else 'reward'}"
            for i, seg in enumerate(t.waypoints)
        ]
    return ["goal" if isinstance(t, GoalTask) else "reward"]


def _literal(node: Node) -> list[float] | None:
    """The numbers of a literal scalar or vector (``-3``, ``[1, -2]``), else None."""
    if isinstance(node, Number):
        return [node.value]
    if isinstance(node, Unary) and node.op == "-" and isinstance(node.operand, Number):
        return [-node.operand.value]
    if isinstance(node, Vector):
        out: list[float] = []
        for item in node.items:
            got = _literal(item)
            if got is None or len(got) != 1:
                return None
            out.extend(got)
        return out
    return None


def _feature_box(node: Node, bounds: Bounds) -> tuple[str, list[float], list[float]] | None:
    """The name and box of a feature (``pos``) or of one of its components (``pos.x``)."""
    if isinstance(node, Feature) and node.name in bounds:
        low, high = bounds[node.name]
        return node.name, list(low), list(high)
    if isinstance(node, Component) and isinstance(node.operand, Feature):
        name = node.operand.name
        if name in bounds:
            low, high = bounds[name]
            i = node.index % len(low)
            return f"{name}[{i}]", [low[i]], [high[i]]
    return None


def _box_text(low: list[float], high: list[float]) -> str:
    return " × ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high, strict=True))


def _outside(target: list[float], low: list[float], high: list[float]) -> bool:
    return any(not lo <= v <= hi for v, lo, hi in zip(target, low, high, strict=True))


def reward_target_warnings(root: Node, bounds: Bounds, where: str, env: str) -> list[str]:
    """Warnings for the literal targets of one reward that lie outside their feature's box."""
    out: list[str] = []
    for node in walk(root):
        if not isinstance(node, Call) or node.func not in _TARGET_CALLS:
            continue
        a, b = node.args[0], node.args[1]
        for feat, other in ((a, b), (b, a)):
            box = _feature_box(feat, bounds)
            target = _literal(other)
            if box is None or target is None:
                continue
            name, low, high = box
            if len(target) == 1 and len(low) > 1:
                target = target * len(low)  # a scalar broadcasts against the vector
            if len(target) != len(low) or not _outside(target, low, high):
                continue
            shown = ", ".join(f"{v:g}" for v in target)
            out.append(
                f"{where}: the target [{shown}] is outside the range of '{name}' in env "
                f"'{env}' ({_box_text(low, high)}); no state reaches it, so skills are ranked "
                "only by how far they head towards it"
            )
            break
    return out


def literal_targets(root: Node) -> list[tuple[str, list[float]]]:
    """The (feature, target) pairs of the ``dist``, ``dist1`` and ``within`` calls of a reward
    whose one side is a whole feature (``pos``) and the other a literal (``[50, -30]``; a scalar
    broadcasts): the points a plot of the task can mark. Other targets are not analysed."""
    out: list[tuple[str, list[float]]] = []
    for node in walk(root):
        if not isinstance(node, Call) or node.func not in _TARGET_CALLS:
            continue
        for feat, other in ((node.args[0], node.args[1]), (node.args[1], node.args[0])):
            target = _literal(other)
            if isinstance(feat, Feature) and not feat.prev and target is not None:
                out.append((feat.name, target))
                break
    return out


def target_warnings(task: CompiledTask, bounds: Bounds, env: str) -> list[str]:
    """One warning per target of ``task`` outside its feature's box (``bounds``, ``env``'s)."""
    out: list[str] = []
    for seg, where in zip(task.segments, segment_locations(task), strict=True):
        out.extend(reward_target_warnings(seg.reward.ast, bounds, where, env))
    return out
