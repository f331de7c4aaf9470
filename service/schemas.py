"""Request (Create/Update) and response (Read) models of the HTTP API."""

from __future__ import annotations

import datetime as dt
from typing import TYPE_CHECKING, Annotated, Any, Generic, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, create_model

from trainer.envs import SCENES
from trainer.selection.methods import DEFAULT_METHOD, METHOD_NAMES, SEQUENCE_VARIANTS, budget_params
from trainer.selection.metrics import METRICS

T = TypeVar("T")

MAX_INT = 2**31 - 1
NAME_PATTERN = r"^[a-z0-9][a-z0-9._-]{0,63}$"
ALIAS_PATTERN = r"^[a-z][a-z0-9._-]{0,31}$"
TAG_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._:=-]{0,63}$"

LibraryName = Annotated[str, Field(pattern=NAME_PATTERN, examples=["planar-default"])]
AliasName = Annotated[str, Field(pattern=ALIAS_PATTERN, examples=["stable"])]
Tag = Annotated[str, Field(pattern=TAG_PATTERN, examples=["baseline"])]
VersionNumber = Annotated[int, Field(ge=1, le=MAX_INT)]
Description = Annotated[str, Field(max_length=10_000)]


class RequestModel(BaseModel):
    """A request body or a part of one: unknown fields are refused, and so are non-finite
    floats (service.errors refuses them anywhere in a JSON body; this covers typed fields)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# --- errors and lists ----------------------------------------------------------------------


class ErrorInfo(BaseModel):
    code: str = Field(examples=["not_found"])
    message: str
    detail: Any = None


class ErrorResponse(BaseModel):
    error: ErrorInfo


class Page(BaseModel, Generic[T]):
    items: list[T]
    next_cursor: str | None = Field(
        default=None, description="Pass as ?cursor= for the next page; null on the last page."
    )


# --- libraries -----------------------------------------------------------------------------


class LibraryRead(BaseModel):
    name: str
    description: str
    latest_version: int | None
    version_count: int
    aliases: dict[str, int] = Field(description="alias -> version")
    created_at: dt.datetime
    updated_at: dt.datetime


class LibraryUpdate(RequestModel):
    description: Description


class VersionRead(BaseModel):
    library: str
    version: int
    ref: str = Field(description="Pinned reference, e.g. 'planar-default@1'.")
    digest: str = Field(description="sha256 of manifest.json: the content address.")
    env: str
    algo: str
    skill_dim: int
    size_bytes: int
    tags: list[str]
    description: str
    aliases: list[str]
    lineage: dict[str, Any] | None
    manifest: dict[str, Any]
    created_at: dt.datetime


class VersionCreate(RequestModel):
    artifact_path: str = Field(
        min_length=1,
        max_length=4096,
        description="A library directory below the server's SKILLMATCH_IMPORT_ROOT (relative "
        "to it, or absolute); refused (403) when none is configured: upload an archive instead.",
    )
    lineage: dict[str, Any] | None = None
    tags: list[Tag] = Field(default_factory=list, max_length=32)
    description: Description = ""
    alias: AliasName | None = Field(default=None, description="Point this alias at the version.")


class VersionCreated(VersionRead):
    created: bool = Field(description="False when identical content was already registered.")


class VersionUpdate(RequestModel):
    tags: list[Tag] | None = Field(default=None, max_length=32, description="Replace all tags.")
    add_tags: list[Tag] = Field(default_factory=list, max_length=32)
    remove_tags: list[Tag] = Field(default_factory=list, max_length=32)
    description: Description | None = None


class VerifyRead(BaseModel):
    ok: bool
    digest: str
    files: int


class AliasRead(BaseModel):
    library: str
    alias: str
    version: int
    ref: str
    updated_at: dt.datetime


class AliasUpdate(RequestModel):
    version: VersionNumber


class AliasEventRead(BaseModel):
    alias: str
    from_version: int | None
    to_version: int
    created_at: dt.datetime


# --- selection -----------------------------------------------------------------------------


class SamplingOverrides(RequestModel):
    """Overrides of the library's recommended EPIC sampling (trainer.epic.SamplingConfig)."""

    kind: Literal["workspace", "local", "gaussian"] | None = None
    n_pearson: int | None = Field(default=None, ge=2, le=4096)
    n_canonical: int | None = Field(default=None, ge=1, le=4096)
    gamma: float | None = Field(default=None, ge=0.0, le=1.0)
    local_scale: float | None = Field(default=None, gt=0.0, le=1e6)
    gaussian_sigma: float | None = Field(default=None, gt=0.0, le=1e6)
    offsets: Literal["cube", "transitions"] | None = Field(
        default=None,
        description="local offsets: uniform in the cube, or the displacements of "
        "the library's stored pretraining transitions",
    )
    skill_reward: Literal["logit", "vmf"] | None = Field(
        default=None,
        description="CIC reward EPIC scores: the logit cos/T, or the sharper "
        "exp((cos - 1) / vmf_temperature)",
    )
    vmf_temperature: float | None = Field(default=None, ge=0.02, le=10.0)
    seed: int | None = Field(default=None, ge=0, le=MAX_INT)


def _budget_model() -> type[BaseModel]:
    """The search budget of every registered selection method (trainer.selection.methods): each field
    optional, bounded as the registry says, described by the methods that take it."""
    fields: dict[str, Any] = {}
    for name, (p, methods) in budget_params().items():
        desc = p.help or ", ".join(methods)
        fields[name] = (
            p.type | None,
            Field(default=None, description=desc, ge=p.ge, gt=p.gt, le=p.le),
        )
    model: type[BaseModel] = create_model(
        "Budget",
        __base__=RequestModel,
        __doc__="Search budget; only the fields of the chosen method may be given.",
        __module__=__name__,
        **fields,
    )
    return model


if TYPE_CHECKING:
    Budget = BaseModel
    Method = str
    Metric = str
    Variant = str
    Scene = str
else:
    Budget = _budget_model()
    Method = Literal[METHOD_NAMES]
    Metric = Literal[METRICS]
    Variant = Literal[SEQUENCE_VARIANTS]
    Scene = Literal[tuple(sorted(SCENES))]


class SelectRequest(RequestModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"library": "planar-default:stable", "task": {"reward": "-dist(pos, [50, -30])"}},
                {
                    "library": "planar-default",
                    "method": "random",
                    "seed": 3,
                    "task": {"goal": {"feature": "pos", "target": [20, 40]}},
                },
                {
                    "library": "planar-default@1",
                    "method": "cem",
                    "task": {
                        "waypoints": [
                            {"reward": "-dist(pos, [50, 0])", "steps": 100},
                            {"goal": {"feature": "pos", "target": [50, 50]}, "steps": 100},
                        ]
                    },
                },
            ]
        },
    )

    library: str = Field(
        min_length=1,
        max_length=200,
        description="'name' (latest), 'name@3' (pinned) or 'name:alias'.",
        examples=["planar-default:stable"],
    )
    task: dict[str, Any] = Field(
        description="A task in the spec language: {'reward': expr} | {'goal': {...}} | "
        "{'waypoints': [{'reward'|'goal': ..., 'steps': n}, ...]}.",
        examples=[{"reward": "-dist(pos, [50, -30])"}],
    )
    method: Method = DEFAULT_METHOD
    metric: Metric | None = Field(
        default=None,
        description="How candidates are scored. Omitted: the metric the library's manifest "
        "recommends, or 'epic' where it recommends none or its model's held-out error is above "
        "the manifest's threshold (the response's metric_source and metric_note say which). "
        "'epic' is the paper's method; 'imagined', 'epic+imagined' and 'imagined_min' (the "
        "ensemble's least favourable member) need a library with a model (409 model_missing "
        "otherwise).",
    )
    sampling: SamplingOverrides | None = None
    budget: Budget | None = None
    seed: int = Field(default=0, ge=0, le=MAX_INT, description="Seed of the search method.")
    variant: Variant = Field(
        default="offline", description="Sequencing variant for waypoint tasks."
    )
    scene: Scene | None = Field(
        default=None,
        description="An obstacle layout of the library's env the task runs in "
        "(fetch_push: 'barrier', 'tunnel'): the model metrics imagine from its start state. "
        "Its walls are in no model: nothing here avoids them.",
    )


class LibraryRef(BaseModel):
    name: str
    version: int
    digest: str
    ref: str


class SegmentSkill(BaseModel):
    skill: list[float]
    epic_loss: float | None
    imagined_return: float | None = Field(
        default=None, description="Its return inside the library's model (null: no model)."
    )
    imagined_std: float | None = Field(
        default=None, description="Spread of that return over the model's ensemble members."
    )
    loss: float | None = Field(default=None, description="The loss the chosen metric gave it.")
    steps: int | None


class SelectionRead(BaseModel):
    id: str
    created_at: dt.datetime
    library: LibraryRef
    task: dict[str, Any]
    spec_hash: str
    method: str
    metric: str = Field(description="The metric used (the request's or the library's default).")
    metric_source: Literal["request", "library", "fallback"] = Field(
        default="request",
        description="'request': asked for; 'library': the manifest's recommendation; "
        "'fallback': 'epic' because the recommended metric's model error is above its threshold.",
    )
    metric_note: str = Field(default="", description="Why this metric, in words.")
    variant: str | None
    scene: str | None = Field(default=None, description="The obstacle layout the task ran in.")
    seed: int
    sampling: dict[str, Any] = Field(description="The effective sampling configuration.")
    budget: dict[str, Any]
    skill: list[float] | None = Field(description="z* of a single task (null for waypoints).")
    skills: list[SegmentSkill] | None = Field(description="One skill per waypoint segment.")
    epic_loss: float | None = Field(description="EPIC loss of z* (mean over segments).")
    imagined_return: float | None = Field(
        default=None,
        description="Return of z* (summed over segments) rolled out in the library's dynamics "
        "model, with no env samples; null when the library has none.",
    )
    imagined_std: float | None = Field(
        default=None,
        description="Uncertainty of imagined_return: its spread over the ensemble's members "
        "(single tasks; null for waypoints, see each segment, and for one-model libraries).",
    )
    loss: float | None = Field(
        default=None, description="The chosen metric's loss of z* (mean over segments)."
    )
    candidates_scored: int
    env_samples: int
    elapsed_ms: float = Field(description="Server-side time of the matching (selection) itself.")
    timings_ms: dict[str, float] = Field(default_factory=dict)
    cache: dict[str, bool] = Field(default_factory=dict, description="Which caches were hit.")
    warnings: list[str] = Field(
        default_factory=list,
        description="Things about the task worth knowing that did not stop the selection, e.g. "
        "a goal target outside the range of its feature in the env (no state reaches it).",
    )
    landscape_url: str
    error: str | None = Field(
        default=None,
        description="Why this stored selection's result cannot be shown (null: it can); its "
        "result fields are then empty.",
    )


# --- health --------------------------------------------------------------------------------


class HealthRead(BaseModel):
    status: Literal["ok"]
    version: str


class ReadyRead(BaseModel):
    status: Literal["ready", "not_ready"]
    checks: dict[str, str]
