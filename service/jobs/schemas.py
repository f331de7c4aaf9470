"""The table of job kinds (``JOB_KINDS``), the ``POST /jobs`` body built from it, and the
job read models. Each kind's parameters: ``service.jobs.params``.
"""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal, Union, cast

from pydantic import BaseModel, Field, create_model

from service.jobs.models import KEY_LEN
from service.jobs.params import EvaluateParams, FinetuneParams, FitDynamicsParams, RequestModel
from service.jobs.pretrain_params import PretrainParams

MAX_ATTEMPTS = 10

# --- bodies --------------------------------------------------------------------------------

Attempts = Annotated[
    int, Field(ge=1, le=MAX_ATTEMPTS, description="Attempts before the job fails for good.")
]


@dataclass(frozen=True)
class JobKindSpec:
    """One kind of job. ``JOB_KINDS`` is the one place that names them: ``JobKind``, the
    ``POST /jobs`` body ``JobCreate`` (one ``<Kind>JobCreate`` model per kind), its OpenAPI
    examples and the worker's dispatch all derive from it.

    ``params``: the kind's parameters (validated, with limits; the first of its JSON-schema
    ``examples`` is the kind's example request). ``body``: the worker function that runs it
    (``JobContext -> result dict``, see ``service.jobs.kinds``), as ``"module:function"``;
    the worker imports it (``service.jobs.runner.load_body``), so the API's schemas do not
    load the training code. ``summary``:
    the title of its example. To add a kind: write its params model (``service.jobs.params``)
    and its body, add one entry here, and any submit-time checks to
    ``service.jobs.submit.prepare_params``.
    """

    name: str
    params: type[RequestModel]
    body: str
    summary: str

    @property
    def params_optional(self) -> bool:
        """Every param has a default, so a request may leave ``params`` out."""
        return not any(f.is_required() for f in self.params.model_fields.values())

    @property
    def example(self) -> dict[str, Any]:
        """The first of the params model's JSON-schema examples ({} if it has none)."""
        extra = self.params.model_config.get("json_schema_extra")
        examples = extra.get("examples") if isinstance(extra, dict) else None
        return cast(dict[str, Any], examples[0]) if isinstance(examples, list) and examples else {}


JOB_KINDS: dict[str, JobKindSpec] = {
    k.name: k
    for k in (
        JobKindSpec(
            "pretrain",
            PretrainParams,
            "service.jobs.pretrain_job:run_pretrain",
            "Pretrain a CIC library and register it",
        ),
        JobKindSpec(
            "finetune",
            FinetuneParams,
            "service.jobs.kinds:run_finetune",
            "Finetune the IRM-selected skill on a goal",
        ),
        JobKindSpec(
            "evaluate",
            EvaluateParams,
            "service.jobs.kinds:run_evaluate",
            "The zero-shot comparison table",
        ),
        JobKindSpec(
            "fit_dynamics",
            FitDynamicsParams,
            "service.jobs.kinds:run_fit_dynamics",
            "Fit a new dynamics model for a library and register it as a new version",
        ),
    )
}


def _job_create(spec: JobKindSpec) -> type[RequestModel]:
    """The ``POST /jobs`` body of one kind: ``{"kind", "params", "max_attempts"}``."""
    params: Any = Field(default_factory=spec.params) if spec.params_optional else ...
    model: type[RequestModel] = create_model(
        "".join(w.capitalize() for w in spec.name.split("_")) + "JobCreate",
        __base__=RequestModel,
        __module__=__name__,
        kind=(Literal[spec.name], ...),  # type: ignore[arg-type]
        params=(spec.params, params),
        max_attempts=(Attempts, 3),
    )
    return model


JOB_CREATE: dict[str, type[RequestModel]] = {name: _job_create(k) for name, k in JOB_KINDS.items()}

if TYPE_CHECKING:
    # Both are built from JOB_KINDS at run time; to a type checker a kind is a string and a
    # body one of the generated ``<Kind>JobCreate`` models.
    JobKind = str
    JobCreate = Any
else:
    JobKind = Literal[tuple(JOB_KINDS)]
    JobCreate = Annotated[Union[tuple(JOB_CREATE.values())], Field(discriminator="kind")]  # noqa: UP007
IdempotencyKey = Annotated[str, Field(min_length=1, max_length=KEY_LEN)]


# --- reads ---------------------------------------------------------------------------------

JobStatus = Literal["queued", "running", "succeeded", "failed", "canceled"]


class JobProgress(BaseModel):
    step: int
    total: int | None


class JobError(BaseModel):
    code: str
    message: str


class JobRead(BaseModel):
    id: str
    kind: JobKind
    status: JobStatus
    params: dict[str, Any] = Field(
        description="The validated parameters; the library reference is pinned in library_version."
    )
    attempt: int = Field(description="Attempts started so far (1 on the first run).")
    max_attempts: int
    progress: JobProgress | None
    result: dict[str, Any] | None
    error: JobError | None
    cancel_requested: bool
    worker: str | None = Field(description="The worker running (or last running) the job.")
    created_at: dt.datetime
    started_at: dt.datetime | None
    heartbeat_at: dt.datetime | None
    finished_at: dt.datetime | None
    events_url: str


class JobEventRead(BaseModel):
    id: int
    attempt: int
    type: Literal["log", "metric"]
    message: str | None
    data: dict[str, Any] | None
    created_at: dt.datetime


class JobEventPage(BaseModel):
    items: list[JobEventRead]
    next_after: int | None = Field(
        description="Pass as ?after= to get only newer events "
        "(the last id seen; null if there is none)."
    )
    has_more: bool = Field(description="More events than the limit are already there.")
