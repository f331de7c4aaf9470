"""Typed response models (pydantic v2).

Every model accepts fields it does not know (``extra="allow"``), so a newer server never
breaks an older SDK; unknown fields are kept and reachable as attributes and in
``model_dump()``.
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "Model",
    "Library",
    "LibraryVersion",
    "Alias",
    "AliasEvent",
    "Verification",
    "LibraryRef",
    "SegmentSkill",
    "Selection",
    "JobProgress",
    "JobError",
    "Job",
    "JobEvent",
    "JobStatus",
    "JobKind",
    "TERMINAL_STATUSES",
]


class Model(BaseModel):
    model_config = ConfigDict(extra="allow", populate_by_name=True, protected_namespaces=())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (datetimes as ISO strings)."""
        return self.model_dump(mode="json")


# --- libraries -----------------------------------------------------------------------------


class Library(Model):
    name: str
    description: str = ""
    latest_version: int | None = None
    version_count: int = 0
    aliases: dict[str, int] = Field(default_factory=dict, description="alias -> version")
    created_at: dt.datetime | None = None
    updated_at: dt.datetime | None = None


class LibraryVersion(Model):
    library: str
    version: int
    ref: str
    digest: str
    env: str
    algo: str
    skill_dim: int
    size_bytes: int = 0
    tags: list[str] = Field(default_factory=list)
    description: str = ""
    aliases: list[str] = Field(default_factory=list)
    lineage: dict[str, Any] | None = None
    manifest: dict[str, Any] = Field(default_factory=dict)
    created_at: dt.datetime | None = None
    created: bool | None = Field(
        default=None,
        description="Set by register: False when the identical content was already registered.",
    )


class Alias(Model):
    library: str
    alias: str
    version: int
    ref: str
    updated_at: dt.datetime | None = None


class AliasEvent(Model):
    alias: str
    from_version: int | None = None
    to_version: int
    created_at: dt.datetime | None = None


class Verification(Model):
    ok: bool
    digest: str
    files: int


# --- selection -----------------------------------------------------------------------------


class LibraryRef(Model):
    name: str
    version: int
    digest: str
    ref: str


class SegmentSkill(Model):
    skill: list[float]
    epic_loss: float | None = None
    imagined_return: float | None = None
    imagined_std: float | None = None
    loss: float | None = None
    steps: int | None = None


MetricSource = Literal["request", "library", "fallback"]


class Selection(Model):
    id: str
    created_at: dt.datetime | None = None
    library: LibraryRef
    task: dict[str, Any]
    spec_hash: str
    method: str
    metric: str = "epic"
    metric_source: MetricSource = Field(
        default="request",
        description="request | library (its recommended metric) | fallback (epic instead)",
    )
    metric_note: str = ""
    variant: str | None = None
    scene: str | None = Field(default=None, description="the obstacle layout the task ran in")
    seed: int = 0
    sampling: dict[str, Any] = Field(default_factory=dict)
    budget: dict[str, Any] = Field(default_factory=dict)
    skill: list[float] | None = Field(default=None, description="z* (null for waypoints)")
    skills: list[SegmentSkill] | None = Field(default=None, description="one per segment")
    epic_loss: float | None = None
    imagined_return: float | None = Field(
        default=None, description="return of z* inside the library's model (null: none)"
    )
    imagined_std: float | None = Field(
        default=None, description="its spread over the model's ensemble members"
    )
    loss: float | None = Field(default=None, description="the chosen metric's loss of z*")
    candidates_scored: int = 0
    env_samples: int = 0
    elapsed_ms: float = 0.0
    timings_ms: dict[str, float] = Field(default_factory=dict)
    cache: dict[str, bool] = Field(default_factory=dict)
    warnings: list[str] = Field(
        default_factory=list,
        description="what the selection noticed but did not refuse, e.g. a goal target "
        "outside its feature's range in the env",
    )
    landscape_url: str | None = None
    error: str | None = Field(
        default=None, description="why a stored selection's result cannot be shown (null: it can)"
    )

    @property
    def is_sequenced(self) -> bool:
        return self.skills is not None


# --- jobs ----------------------------------------------------------------------------------

JobStatus = Literal["queued", "running", "succeeded", "failed", "canceled"]
JobKind = Literal["pretrain", "finetune", "evaluate", "fit_dynamics"]
TERMINAL_STATUSES: frozenset[str] = frozenset({"succeeded", "failed", "canceled"})


class JobProgress(Model):
    step: int = 0
    total: int | None = None

    @property
    def fraction(self) -> float | None:
        return None if not self.total else min(1.0, self.step / self.total)


class JobError(Model):
    code: str = "error"
    message: str = ""


class Job(Model):
    id: str
    kind: str = Field(description="pretrain | finetune | evaluate | fit_dynamics")
    status: str = Field(description="queued | running | succeeded | failed | canceled")
    params: dict[str, Any] = Field(default_factory=dict)
    attempt: int = Field(default=0, description="Attempts started so far (1 on the first run)")
    max_attempts: int | None = None
    progress: JobProgress | None = None
    result: dict[str, Any] | None = None
    error: JobError | None = None
    cancel_requested: bool = False
    worker: str | None = None
    created_at: dt.datetime | None = None
    started_at: dt.datetime | None = None
    heartbeat_at: dt.datetime | None = None
    finished_at: dt.datetime | None = None
    events_url: str | None = None

    @property
    def done(self) -> bool:
        """In a terminal state: succeeded, failed or canceled."""
        return self.status in TERMINAL_STATUSES


class JobEvent(Model):
    """One log line (``type == "log"``) or metric point (``type == "metric"``, in ``data``)."""

    id: int
    attempt: int = 0
    type: str = Field(default="log", description="log | metric")
    message: str | None = None
    data: dict[str, Any] | None = None
    created_at: dt.datetime | None = None
