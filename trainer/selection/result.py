"""What a search returns: the best candidate it has seen, with the loss computed for it."""

from __future__ import annotations

from dataclasses import asdict, dataclass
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
