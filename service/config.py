"""Service configuration: environment variables ``SKILLMATCH_*`` (pydantic-settings)."""

from __future__ import annotations

import os
from functools import cached_property
from pathlib import Path
from typing import Annotated, Literal

from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the service reads from its environment.

    ``data_dir`` holds the SQLite file and the artifact store unless ``database_url`` /
    ``artifact_dir`` say otherwise.
    """

    model_config = SettingsConfigDict(env_prefix="SKILLMATCH_", extra="ignore")

    data_dir: Path = Path(".skillmatch")
    database_url: str | None = None
    artifact_dir: Path | None = None
    # Where library versions live: unset, the local directory artifact_dir (the embedded
    # default); ``s3://bucket/prefix``, S3-compatible object storage (endpoint and credentials
    # from the usual AWS_* variables), with artifact_dir as this process's read-through cache.
    artifact_url: str | None = None
    # How a worker runs a job's body: "inprocess" (its own thread), or "ray" (a Ray task on the
    # cluster at RAY_ADDRESS, with the job's declared resources).
    executor: Literal["inprocess", "ray"] = "inprocess"
    ray_address: str | None = Field(
        default=None,
        validation_alias=AliasChoices("ray_address", "SKILLMATCH_RAY_ADDRESS", "RAY_ADDRESS"),
    )
    # Bearer tokens for write endpoints (comma-separated in the env). Empty: auth is off.
    tokens: Annotated[list[str], NoDecode] = Field(default_factory=list)
    # /select stores a record but is a query: open unless this is set (then it needs a token).
    protect_select: bool = False
    max_body_bytes: int = Field(default=1 << 20, ge=1)
    # Library uploads (POST /libraries/{name}/versions, a tar or tar.gz body; service.intake):
    # the body as sent, and what it may expand to (files, bytes). Shipped libraries: 1-3 MB.
    max_upload_bytes: int = Field(default=512 << 20, ge=1)
    max_artifact_bytes: int = Field(default=1 << 30, ge=1)
    max_artifact_files: int = Field(default=16, ge=2, le=10_000)
    # Registration from a directory on the server (JSON {"artifact_path"}) reads only below
    # this directory (symlinks refused); unset, that route is refused (403).
    import_root: Path | None = None
    worker: bool = True
    auto_migrate: bool = False
    register_default: bool = True
    # The library registered at start; default: the one shipped in trainer/ for the default env
    # (trainer.envs.DEFAULT_ENV), under the name it ships with (EnvSpec.shipped_library).
    default_library_path: Path | None = None
    default_library_name: str | None = None
    matching_cache_size: int = Field(default=16, ge=1)
    library_cache_size: int = Field(default=8, ge=1)
    torch_threads: int = Field(default=1, ge=1)
    # Selections / landscapes computed at once (CPU-bound); others wait their turn.
    # Default: select_batch_max with batching on, else the number of CPUs.
    select_concurrency: int | None = Field(default=None, ge=1)
    # Dynamic batching (trainer.runtime.batching): concurrent selections on one library version share
    # their model rollouts and searches. A batch closes when every selection in progress is in
    # a batch, at select_batch_max items, or after select_batch_window_ms at most. With cohorts,
    # selections that arrive while others compute start together (docs/decisions.md). With it
    # on, a process runs select_batch_max selections at once by default (they must overlap to
    # batch); off, one per CPU.
    select_batching: bool = True
    select_batch_cohorts: bool = True
    select_batch_window_ms: float = Field(default=100.0, ge=0.0, le=10_000.0)
    select_batch_max: int = Field(default=16, ge=1, le=256)
    # Batches of one kind computed at once (each on one thread); default: the number of CPUs
    # (``serve --workers N`` gives each process its share).
    select_batch_parallel: int | None = Field(default=None, ge=1, le=256)
    # Bounded cost per selection: refused (422) when its estimate (trainer.runtime.cost) is above
    # select_max_cost_s; stopped (504) when it runs past select_timeout_s from its arrival
    # (queueing included); 429 when select_queue requests already wait for a CPU slot.
    select_max_cost_s: float = Field(default=20.0, gt=0.0, le=3600.0)
    select_timeout_s: float = Field(default=30.0, gt=0.0, le=3600.0)
    select_queue: int = Field(default=32, ge=0, le=10_000)
    # Serving on a non-loopback address without tokens leaves every write open: refused at
    # start unless the operator says so explicitly.
    allow_anonymous: bool = False
    # Build (or load) a version's recommended matching context right after it is registered
    # and at start-up, in the background, so that its first /select does not wait for it.
    warm_contexts: bool = True
    # Where matching contexts (derived data, keyed by library digest and sampling, checksummed)
    # are stored; default: beside the artifacts. Replicas may share one directory.
    context_dir: Path | None = None
    log_level: str = "INFO"
    # A running job whose worker has not heartbeated for this long is re-queued (or failed
    # when no attempts are left). Workers heartbeat six times per lease.
    lease_seconds: float = Field(default=30.0, gt=0.0, le=3600.0)

    @field_validator("context_dir", mode="before")
    @classmethod
    def _empty_is_default(cls, value: object) -> object:
        return None if value == "" else value

    @field_validator("tokens", mode="before")
    @classmethod
    def _split_tokens(cls, value: object) -> object:
        if isinstance(value, str):
            return [t.strip() for t in value.split(",") if t.strip()]
        return value

    @cached_property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'skillmatch.db').resolve()}"

    @cached_property
    def resolved_artifact_dir(self) -> Path:
        return (self.artifact_dir or self.data_dir / "artifacts").resolve()

    @property
    def resolved_select_concurrency(self) -> int:
        if self.select_concurrency is not None:
            return self.select_concurrency
        return self.select_batch_max if self.select_batching else max(1, os.cpu_count() or 1)

    @property
    def resolved_select_batch_parallel(self) -> int:
        return self.select_batch_parallel or max(1, os.cpu_count() or 1)

    @property
    def auth_enabled(self) -> bool:
        return bool(self.tokens)

    def resolved_default_library_path(self) -> Path | None:
        if self.default_library_path is not None:
            return self.default_library_path
        try:
            from trainer.assets import default_library_path

            return default_library_path()
        except ValueError:
            return None

    def resolved_default_library_name(self) -> str:
        if self.default_library_name is not None:
            return self.default_library_name
        from trainer.assets import shipped_libraries
        from trainer.envs import DEFAULT_ENV

        shipped = shipped_libraries().get(DEFAULT_ENV)
        return shipped[0] if shipped is not None else f"{DEFAULT_ENV}-default"
