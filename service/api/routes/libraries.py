"""Registry browsing and administration: /libraries/..."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response, status

from service import registry
from service.api.deps import SessionDep, StateDep
from service.api.routes import WRITE, errors, writes
from service.pagination import DEFAULT_LIMIT, MAX_LIMIT
from service.schemas import (
    MAX_INT,
    AliasEventRead,
    AliasRead,
    AliasUpdate,
    LibraryRead,
    LibraryUpdate,
    Page,
    VerifyRead,
    VersionCreate,
    VersionCreated,
    VersionRead,
    VersionUpdate,
)

router = APIRouter(prefix="/libraries", tags=["libraries"], responses=errors(400, 404, 413, 422))

Limit = Annotated[int, Query(ge=1, le=MAX_LIMIT, description="Page size.")]
Cursor = Annotated[str | None, Query(max_length=512, description="From next_cursor.")]
Name = Annotated[str, Path(max_length=200, description="Library name.")]
VersionNo = Annotated[int, Path(ge=1, le=MAX_INT, description="Version number.")]
AliasPath = Annotated[str, Path(max_length=200, description="Alias name.")]


@router.get("", response_model=Page[LibraryRead], summary="List libraries (by name)")
def list_libraries(
    session: SessionDep, limit: Limit = DEFAULT_LIMIT, cursor: Cursor = None
) -> Page[LibraryRead]:
    return registry.list_libraries(session, limit, cursor)


@router.get("/{name}", response_model=LibraryRead, summary="One library")
def get_library(session: SessionDep, name: Name) -> LibraryRead:
    return registry.read_library(session, name)


@router.patch(
    "/{name}",
    response_model=LibraryRead,
    summary="Update a library's description",
    dependencies=WRITE,
    responses=writes(),
)
def update_library(session: SessionDep, name: Name, body: LibraryUpdate) -> LibraryRead:
    return registry.update_library(session, name, body.description)


@router.get(
    "/{name}/versions",
    response_model=Page[VersionRead],
    summary="Versions of a library, newest first",
)
def list_versions(
    session: SessionDep, name: Name, limit: Limit = DEFAULT_LIMIT, cursor: Cursor = None
) -> Page[VersionRead]:
    return registry.list_versions(session, name, limit, cursor)


@router.post(
    "/{name}/versions",
    response_model=VersionCreated,
    status_code=201,
    summary="Register a version from a library directory on the server (admin)",
    dependencies=WRITE,
    responses=writes(
        more={
            200: {
                "model": VersionCreated,
                "description": "Identical content was already registered: that version",
            }
        }
    ),
)
def register_version(
    session: SessionDep, state: StateDep, name: Name, body: VersionCreate, response: Response
) -> VersionCreated:
    reg = registry.register_version(
        session,
        name,
        body.artifact_path,
        body.lineage,
        store=state.store,
        tags=body.tags,
        description=body.description,
        alias=body.alias,
    )
    if not reg.created:
        response.status_code = status.HTTP_200_OK
    read = registry.read_version(session, name, reg.version)
    return VersionCreated(**read.model_dump(), created=reg.created)


@router.get("/{name}/versions/{version}", response_model=VersionRead, summary="One version")
def get_version(session: SessionDep, name: Name, version: VersionNo) -> VersionRead:
    return registry.read_version(session, name, version)


@router.patch(
    "/{name}/versions/{version}",
    response_model=VersionRead,
    summary="Update a version's tags or description (its bytes never change)",
    dependencies=WRITE,
    responses=writes(),
)
def update_version(
    session: SessionDep, name: Name, version: VersionNo, body: VersionUpdate
) -> VersionRead:
    return registry.update_version(
        session,
        name,
        version,
        tags=body.tags,
        add_tags=body.add_tags,
        remove_tags=body.remove_tags,
        description=body.description,
    )


@router.get(
    "/{name}/versions/{version}/verify",
    response_model=VerifyRead,
    summary="Check every checksum of a version's stored artifact",
    responses=errors(409),
)
def verify_version(
    session: SessionDep, state: StateDep, name: Name, version: VersionNo
) -> VerifyRead:
    lib = registry.get_library(session, name)
    row = registry.get_version(session, lib, version)
    manifest = state.store.verify(row.digest)
    return VerifyRead(ok=True, digest=row.digest, files=len(manifest.get("files", {})) + 1)


@router.get("/{name}/aliases", response_model=Page[AliasRead], summary="Aliases of a library")
def list_aliases(
    session: SessionDep, name: Name, limit: Limit = DEFAULT_LIMIT, cursor: Cursor = None
) -> Page[AliasRead]:
    return registry.list_aliases(session, name, limit, cursor)


@router.get(
    "/{name}/alias-history",
    response_model=Page[AliasEventRead],
    summary="Every alias move of a library, newest first",
)
def library_alias_history(
    session: SessionDep, name: Name, limit: Limit = DEFAULT_LIMIT, cursor: Cursor = None
) -> Page[AliasEventRead]:
    return registry.alias_history(session, name, None, limit, cursor)


@router.get("/{name}/aliases/{alias}", response_model=AliasRead, summary="One alias")
def get_alias(session: SessionDep, name: Name, alias: AliasPath) -> AliasRead:
    return registry.read_alias(session, name, alias)


@router.put(
    "/{name}/aliases/{alias}",
    response_model=AliasRead,
    summary="Point an alias at a version (created if new; the move is logged)",
    dependencies=WRITE,
    responses=writes(),
)
def set_alias(session: SessionDep, name: Name, alias: AliasPath, body: AliasUpdate) -> AliasRead:
    return registry.set_alias(session, name, alias, body.version)


@router.get(
    "/{name}/aliases/{alias}/history",
    response_model=Page[AliasEventRead],
    summary="Moves of one alias, newest first",
)
def alias_history(
    session: SessionDep,
    name: Name,
    alias: AliasPath,
    limit: Limit = DEFAULT_LIMIT,
    cursor: Cursor = None,
) -> Page[AliasEventRead]:
    return registry.alias_history(session, name, alias, limit, cursor)
