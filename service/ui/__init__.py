"""The web pages: server-rendered HTML (Jinja2 templates in ``templates/``), one stylesheet
and a little plain JavaScript (``static/``), PNG figures drawn by matplotlib, and offline API
docs; every asset is served by the app itself. Read-only, except the forms that try a task
(as open as ``POST /select``) and cancel a job (a token when the server has tokens).

``install(app)`` adds them to the app: ``/`` and ``/ui/...`` (the pages), ``/static/ui``,
``/docs`` and ``/redoc``."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from service.cache import LRUCache
from service.ui import jobs, pages, tasks
from service.ui.docs import install_docs
from service.ui.render import FIGURE_CACHE_SIZE, UiState

STATIC = Path(__file__).resolve().parent / "static"


def install(app: FastAPI) -> None:
    app.state.ui = UiState(figures=LRUCache(FIGURE_CACHE_SIZE))
    for r in (pages.router, pages.pages, tasks.router, jobs.router):
        app.include_router(r)
    app.mount("/static/ui", StaticFiles(directory=STATIC), name="ui-static")
    install_docs(app)

    @app.get("/favicon.ico", include_in_schema=False)
    async def favicon() -> FileResponse:
        return FileResponse(STATIC / "favicon.svg", media_type="image/svg+xml")
