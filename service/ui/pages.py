"""The read-only pages: home, libraries, a library, a version (with its atlas and training
figures), selections, a selection (with its path). Thin: each calls ``service.ui.views``.
Sync routes, so FastAPI runs them (figures included) in its thread pool, off the event loop."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Request, Response
from fastapi.responses import HTMLResponse

from service.api.deps import SessionDep, StateDep
from service.api.routes import non_json
from service.jobs import reads
from service.pagination import MAX_INT, MAX_LIMIT
from service.ui import queries, views
from service.ui.render import PageRoute, figure, png_response, render

router = APIRouter(route_class=PageRoute, tags=["ui"])
pages = APIRouter(prefix="/ui", route_class=PageRoute, include_in_schema=False)

PAGE_SIZE = 25
Limit = Annotated[int, Query(ge=1, le=MAX_LIMIT)]
Cursor = Annotated[str | None, Query(max_length=512)]
Name = Annotated[str, Path(max_length=200)]
VersionNo = Annotated[int, Path(ge=1, le=MAX_INT)]
SelectionId = Annotated[str, Path(max_length=64)]
Facet = Annotated[str | None, Query(max_length=64)]
HOME_ROWS = 10


@router.get(
    "/",
    summary="Browse libraries, selections and jobs (HTML)",
    response_class=HTMLResponse,
    responses=non_json("text/html", "HTML page"),
)
def index(request: Request, session: SessionDep) -> HTMLResponse:
    libs, _ = queries.search_libraries(session, None, None, None, HOME_ROWS, None)
    sels, _ = queries.selection_page(session, None, HOME_ROWS)
    jobs = reads.list_jobs(session, 5, None)
    return render(
        request,
        "index.html",
        libs=libs,
        selections=sels,
        jobs=jobs.items,
        activity=queries.recent_activity(session),
    )


@pages.get("/libraries", response_class=HTMLResponse)
def libraries(
    request: Request,
    session: SessionDep,
    q: Annotated[str | None, Query(max_length=100)] = None,
    env: Facet = None,
    algo: Facet = None,
    cursor: Cursor = None,
    limit: Limit = PAGE_SIZE,
) -> HTMLResponse:
    rows, nxt = queries.search_libraries(session, q, env, algo, limit, cursor)
    return render(
        request,
        "libraries.html",
        rows=rows,
        next_cursor=nxt,
        q=q or "",
        env=env or "",
        algo=algo or "",
        first_page=cursor is None,
        **queries.facet_values(session),
    )


@pages.get("/libraries/{name}", response_class=HTMLResponse)
def library(
    request: Request,
    session: SessionDep,
    name: Name,
    cursor: Cursor = None,
    ref: Annotated[str | None, Query(max_length=200)] = None,
) -> HTMLResponse:
    form = views.TryForm(ref=ref or "")
    return render(request, "library.html", **views.library_context(session, name, cursor, form))


@pages.get("/libraries/{name}/versions/{version}", response_class=HTMLResponse)
def version(
    request: Request, session: SessionDep, state: StateDep, name: Name, version: VersionNo
) -> HTMLResponse:
    return render(request, "version.html", **views.version_context(state, session, name, version))


@pages.get("/libraries/{name}/versions/{version}/atlas.png", response_class=Response)
def atlas(request: Request, state: StateDep, name: Name, version: VersionNo) -> Response:
    row = views.version_row(state, name, version)
    return png_response(
        figure(request, ("atlas", row.digest), lambda: views.atlas_figure(state, row))
    )


@pages.get("/libraries/{name}/versions/{version}/training.png", response_class=Response)
def training(request: Request, state: StateDep, name: Name, version: VersionNo) -> Response:
    row = views.version_row(state, name, version)
    return png_response(
        figure(request, ("training", row.digest), lambda: views.training_figure(state, row))
    )


@pages.get("/selections", response_class=HTMLResponse)
def selections(
    request: Request, session: SessionDep, cursor: Cursor = None, limit: Limit = PAGE_SIZE
) -> HTMLResponse:
    rows, nxt = queries.selection_page(session, cursor, limit)
    return render(request, "selections.html", rows=rows, next_cursor=nxt, first_page=cursor is None)


@pages.get("/selections/{selection_id}", response_class=HTMLResponse)
def selection_page(
    request: Request, session: SessionDep, selection_id: SelectionId
) -> HTMLResponse:
    return render(request, "selection.html", **views.selection_context(session, selection_id))


@pages.get("/selections/{selection_id}/path.png", response_class=Response)
def path(request: Request, state: StateDep, selection_id: SelectionId) -> Response:
    return png_response(
        figure(request, ("path", selection_id), lambda: views.path_figure(state, selection_id))
    )
