"""POST /select and the stored selections."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Request, Response

from service import selection, selection_reads
from service.admission import run_admitted
from service.api.deps import SessionDep, StateDep, select_auth
from service.api.routes import errors, non_json
from service.pagination import DEFAULT_LIMIT, MAX_LIMIT
from service.schemas import Page, SelectionRead, SelectRequest

router = APIRouter(tags=["selection"], responses=errors(400, 404, 413, 422))

SelectionId = Annotated[str, Path(max_length=64, description="Selection id.")]


@router.post(
    "/select",
    response_model=SelectionRead,
    responses=errors(401, 409, 429, 504),
    summary="Select the skill (or one skill per waypoint) that best matches a task",
)
async def select(
    state: StateDep,
    request: Request,
    body: SelectRequest,
    _auth: Annotated[None, Depends(select_auth)] = None,
) -> SelectionRead:
    return await run_admitted(
        state.admission, request, "selection", selection.run_selection, state, body
    )


@router.get(
    "/selections", response_model=Page[SelectionRead], summary="Stored selections, newest first"
)
def list_selections(
    session: SessionDep,
    limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = DEFAULT_LIMIT,
    cursor: Annotated[str | None, Query(max_length=512)] = None,
) -> Page[SelectionRead]:
    return selection_reads.list_selections(session, limit, cursor)


@router.get(
    "/selections/{selection_id}", response_model=SelectionRead, summary="One stored selection"
)
def get_selection(session: SessionDep, selection_id: SelectionId) -> SelectionRead:
    return selection_reads.read_selection(session, selection_id)


@router.get(
    "/selections/{selection_id}/landscape.png",
    summary="EPIC loss over a 2-D slice of skill space through z*",
    response_class=Response,
    responses=non_json("image/png", "PNG: loss over skill dims 0 and 1 through z*", 409, 429, 504),
)
async def landscape(
    state: StateDep,
    request: Request,
    selection_id: SelectionId,
    segment: Annotated[int, Query(ge=0, le=64, description="Waypoint segment")] = 0,
    resolution: Annotated[int, Query(ge=8, le=128, description="Grid points per axis")] = 41,
) -> Response:
    png = await run_admitted(
        state.admission,
        request,
        "landscape",
        selection.landscape_png,
        state,
        selection_id,
        segment,
        resolution,
    )
    return Response(
        png, media_type="image/png", headers={"Cache-Control": "public, max-age=86400, immutable"}
    )
