"""Everything one running app holds: settings, DB, artifact store, caches, metrics."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from service.artifacts import ArtifactStore
from service.cache import LRUCache
from service.config import Settings
from service.db.engine import make_engine, make_sessionmaker
from service.library_loader import LibraryLoader
from service.metrics import Metrics
from service.object_store import remote_store
from trainer.common.losses import LossFn
from trainer.epic import MatchingContext, SamplingConfig
from trainer.library.format import SkillLibrary
from trainer.runtime.batching import Hub
from trainer.selection.matching import Matching, metric_loss
from trainer.selection.metrics import DEFAULT_METRIC, needs_model

TASK_CACHE_SIZE = 256
CONTEXTS_DIR = "contexts"
LANDSCAPE_CACHE_SIZE = 64

LossKey = tuple[str, str, int | None]  # (metric, the reward's spec hash, steps or None)


class CachedMatching:
    """A matching context that also memoises its per-reward loss functions: a wrapper around
    a ``Matching`` (``trainer.selection.matching.MatchingView``), which the core never calls
    back into.

    Canonicalising a task reward costs N(2M+1) reward evaluations (tens of ms); the loss it
    yields depends only on (context, reward, metric, steps), so repeated tasks reuse it. Keyed
    by the compiled reward's spec hash (steps matter to the model metrics only).
    """

    def __init__(self, inner: Matching, losses: LRUCache[LossKey, LossFn] | None = None) -> None:
        self.inner = inner
        # What the protocol reads: the inner matching's, fixed for its life.
        self.library: SkillLibrary = inner.library
        self.sampling: SamplingConfig = inner.sampling
        self.context: MatchingContext = inner.context
        self.losses: LRUCache[LossKey, LossFn] = losses or LRUCache(TASK_CACHE_SIZE)

    @classmethod
    def wrap(cls, m: Matching, metrics: Metrics | None = None) -> CachedMatching:
        hooks: dict[str, Any] = {}
        if metrics is not None:
            hooks = {"on_hit": lambda: metrics.hit("task"), "on_miss": lambda: metrics.miss("task")}
        return cls(m, LRUCache(TASK_CACHE_SIZE, **hooks))

    def loss_fn(
        self,
        reward: Any,
        metric: str = DEFAULT_METRIC,
        steps: int | None = None,
        start: torch.Tensor | None = None,
    ) -> LossFn:
        key = getattr(reward, "spec_hash", None)
        if not isinstance(key, str) or start is not None:  # a chained start: not reused
            return metric_loss(self, reward, metric, steps, start)
        fn, _ = self.losses.get_or_create(
            self.loss_key(metric, key, steps), lambda: metric_loss(self, reward, metric, steps)
        )
        return fn

    @staticmethod
    def loss_key(metric: str, spec_hash: str, steps: int | None) -> LossKey:
        return (metric, spec_hash, steps if needs_model(metric) else None)


@dataclass
class ServiceState:
    settings: Settings
    engine: Engine
    sessions: sessionmaker[Session]
    store: ArtifactStore
    libraries: LibraryLoader
    matchings: LRUCache[tuple[str, str], CachedMatching]
    landscapes: LRUCache[tuple[str, int, int], bytes]
    metrics: Metrics
    # Gates CPU-bound requests (service.admission; set in the app's lifespan: it needs the
    # event loop).
    admission: Any = None
    # Dynamic batching across concurrent selections (trainer.runtime.batching); None when turned off.
    batching: Hub | None = None

    @classmethod
    def create(cls, settings: Settings) -> ServiceState:
        metrics = Metrics()
        engine = make_engine(settings.resolved_database_url)
        # With SKILLMATCH_ARTIFACT_URL the directory is a read-through cache of object storage.
        store = ArtifactStore(settings.resolved_artifact_dir, remote_store(settings.artifact_url))
        return cls(
            settings=settings,
            engine=engine,
            sessions=make_sessionmaker(engine),
            store=store,
            libraries=LibraryLoader(
                store,
                settings.library_cache_size,
                lambda: metrics.hit("library"),
                lambda: metrics.miss("library"),
            ),
            matchings=LRUCache(
                settings.matching_cache_size,
                lambda: metrics.hit("context"),
                lambda: metrics.miss("context"),
            ),
            landscapes=LRUCache(
                LANDSCAPE_CACHE_SIZE,
                lambda: metrics.hit("landscape"),
                lambda: metrics.miss("landscape"),
            ),
            metrics=metrics,
            batching=Hub(
                settings.select_batch_window_ms / 1e3,
                settings.select_batch_max,
                on_batch=lambda kind, size: metrics.batch_size.labels(kind).observe(size),
                max_running=settings.resolved_select_batch_parallel,
                cohorts=settings.select_batch_cohorts,
            )
            if settings.select_batching
            else None,
        )

    @property
    def context_root(self) -> Path:
        """Where matching contexts are stored (trainer.runtime.context_store): the configured
        directory, else beside the artifacts."""
        return self.settings.context_dir or self.store.root / CONTEXTS_DIR

    def close(self) -> None:
        self.engine.dispose()
