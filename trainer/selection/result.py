"""What a search returns (the best candidate it has seen, with the loss computed for it), and
what a task's selection returns (one result per segment, with both views of each pick)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class SelectionResult:
    skill: list[float]
    loss: float
    method: str
    candidates_scored: int
    env_samples: int = 0
    elapsed_ms: float = 0.0
    history: list[float] | None = None  # best loss of each iteration (step for gd)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TaskSelection:
    method: str
    metric: str
    segments: list[SelectionResult]
    steps: list[int | None]
    is_sequence: bool
    elapsed_ms: float
    variant: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    # Both views of each segment's pick, whatever the metric: its EPIC loss and its imagined
    # return (None where the library has no model).
    views: list[dict[str, float | None]] = field(default_factory=list)
    # Things about the task the answer should carry (e.g. a target outside the workspace).
    warnings: list[str] = field(default_factory=list)

    @property
    def env_samples(self) -> int:
        return sum(r.env_samples for r in self.segments)

    @property
    def candidates_scored(self) -> int:
        return sum(r.candidates_scored for r in self.segments)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "method": self.method,
            "metric": self.metric,
            "candidates_scored": self.candidates_scored,
            "env_samples": self.env_samples,
            "elapsed_ms": round(self.elapsed_ms, 3),
        }
        views = self.views or [{"epic_loss": r.loss} for r in self.segments]
        if self.is_sequence:
            out["skills"] = [
                {"skill": r.skill, "loss": r.loss, "steps": n, **v}
                for r, n, v in zip(self.segments, self.steps, views, strict=True)
            ]
            out["loss"] = sum(r.loss for r in self.segments) / len(self.segments)
            epic = [x for v in views if (x := v.get("epic_loss")) is not None]
            out["epic_loss"] = sum(epic) / len(epic) if len(epic) == len(views) else None
            imagined = [x for v in views if (x := v.get("imagined_return")) is not None]
            out["imagined_return"] = sum(imagined) if len(imagined) == len(views) else None
            out["variant"] = self.variant
        else:
            out["skill"] = self.segments[0].skill
            out["loss"] = self.segments[0].loss
            out.update(views[0])
        out["warnings"] = list(self.warnings)
        out.update(self.extra)
        return out
