"""The app factory: ``create_app(settings)`` -> FastAPI. Uvicorn runs ``service.app:create_app``
with ``--factory``; settings come from the environment (``SKILLMATCH_*``)."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

import torch
from fastapi import FastAPI

from service import ui
from service.admission import Admission
from service.api.routes import health, jobs, libraries, selections
from service.bootstrap import register_default_library
from service.config import Settings
from service.contexts import start_warming
from service.db import migrate
from service.errors import install_handlers
from service.jobs.worker import start_in_process_worker
from service.middleware import BodyLimitMiddleware, MetricsMiddleware
from service.state import ServiceState
from trainer import __version__

log = logging.getLogger(__name__)


def prepare(state: ServiceState) -> str | None:
    """Start-up work that needs the DB: migration check, store clean-up, default library.
    Returns the default library's digest when it is registered."""
    if state.settings.auto_migrate:
        migrate.upgrade(state.engine)
    migrate.require_current(state.engine)
    state.store.cleanup()
    if state.settings.register_default:
        reg = register_default_library(state)
        return reg.digest if reg is not None else None
    return None


def document_auth_as_enforced(app: FastAPI, settings: Settings) -> None:
    """OpenAPI marks an operation as secured only where this server checks a token: none
    without SKILLMATCH_TOKENS, /select only with SKILLMATCH_PROTECT_SELECT."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        schema = generate()
        for path, operations in schema.get("paths", {}).items():
            open_here = not settings.auth_enabled or (
                path == "/select" and not settings.protect_select
            )
            for op in operations.values():
                if open_here and isinstance(op, dict):
                    op.pop("security", None)
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    torch.set_num_threads(settings.torch_threads)
    state = ServiceState.create(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state.admission = Admission(
            settings.resolved_select_concurrency,
            settings.select_queue,
            settings.select_timeout_s,
            state.metrics,
        )
        try:
            default = prepare(state)
        except migrate.DatabaseNotMigrated as e:
            log.error("%s", e)
            raise
        if default is not None and settings.warm_contexts:
            start_warming(state, default)
        # The in-process job worker (service.jobs.worker), unless SKILLMATCH_WORKER=false /
        # ``serve --no-worker``; separate ``skillmatch worker`` processes may run beside it.
        stop: Callable[[], None] | None = None
        if settings.worker:
            stop = start_in_process_worker(state)
        log.info(
            "skillmatch %s ready (db %s, artifacts %s, auth %s)",
            __version__,
            state.engine.url.render_as_string(hide_password=True),
            state.store.root,
            "on" if settings.auth_enabled else "off",
        )
        try:
            yield
        finally:
            if stop is not None:
                stop()
            state.close()

    app = FastAPI(
        title="skillmatch",
        version=__version__,
        summary="Skill selection by intrinsic reward matching (IRM) over a library registry.",
        lifespan=lifespan,
        # Served offline by service.ui (no CDN): /docs and /redoc.
        docs_url=None,
        redoc_url=None,
    )
    app.state.service = state
    install_handlers(app)
    for r in (selections.router, libraries.router, health.router, jobs.router):
        app.include_router(r)
    ui.install(app)  # the web pages, their assets and the offline API docs
    document_auth_as_enforced(app, settings)
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(MetricsMiddleware, metrics=state.metrics)
    return app
