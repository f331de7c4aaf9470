"""Registry browsing and administration: /libraries/..."""

from __future__ import annotations

import json
from typing import Annotated, Any, TypeVar

import anyio
from fastapi import APIRouter, Path, Query, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError

from service import contexts, intake, registration, registry
from service.api.deps import SessionDep, StateDep
from service.api.routes import WRITE, errors, writes
from service.errors import Invalid, ServiceError, find_non_finite
from service.pagination import DEFAULT_LIMIT, MAX_LIMIT
from service.registry import MAX_TAGS
from service.schemas import (
    ALIAS_PATTERN,
    MAX_INT,
    AliasEventRead,
    AliasRead,
    AliasUpdate,
    LibraryRead,
    LibraryUpdate,
    Page,
    Tag,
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
    return registration.update_library(session, name, body.description)


@router.get(
    "/{name}/versions",
    response_model=Page[VersionRead],
    summary="Versions of a library, newest first",
)
def list_versions(
    session: SessionDep, name: Name, limit: Limit = DEFAULT_LIMIT, cursor: Cursor = None
) -> Page[VersionRead]:
    return registry.list_versions(session, name, limit, cursor)


REGISTER_DESCRIPTION = """\
The body is the library directory as a **tar archive**, plain or gzip-compressed
(`Content-Type: application/x-tar`, or `application/gzip`; the format is read from the bytes):
`manifest.json` and the files it lists, as regular files at the archive's top level or all in
one directory (`tar -czf lib.tgz -C runs/planar-s0 .` or `tar -czf lib.tgz planar-s0/`).
Symlinks, hard links, devices, absolute or `..` names and files the manifest does not list are
refused; the body is capped by SKILLMATCH_MAX_UPLOAD_BYTES and the files by
SKILLMATCH_MAX_ARTIFACT_FILES / SKILLMATCH_MAX_ARTIFACT_BYTES (413). The library is checked
before anything is stored (manifest schema, every tensor's dtype and shape, one load: 422
naming the file and field). The version's metadata goes in the query: `tags` (repeated),
`alias`, `description`, `lineage` (a JSON object).

Admin only: a JSON body `{"artifact_path": ...}` registers a directory on the server, below
SKILLMATCH_IMPORT_ROOT (symlinks refused); without one configured this is a 403.
"""

_ARCHIVE = {"schema": {"type": "string", "format": "binary"}}
REGISTER_BODY: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/x-tar": _ARCHIVE,
            "application/gzip": _ARCHIVE,
            "application/json": {"schema": VersionCreate.model_json_schema()},
        },
    }
}
TagsQuery = Annotated[
    list[Tag],
    Query(max_length=MAX_TAGS, description="Tags of the version (repeat: ?tags=a&tags=b)."),
]
AliasQuery = Annotated[
    str | None, Query(pattern=ALIAS_PATTERN, description="Point this alias at the version.")
]
DescriptionQuery = Annotated[
    str,
    # The query counts toward the server's request-head limit: longer ones go by PATCH later.
    Query(max_length=2_000, description="About the version (longer: PATCH the version)."),
]
LineageQuery = Annotated[
    str | None,
    Query(max_length=2_048, description='Where it came from: a JSON object, e.g. {"run": 7}.'),
]


M = TypeVar("M", bound=BaseModel)


async def json_body(request: Request, model: type[M]) -> M:
    """The JSON body as ``model``; its errors as FastAPI's own (422 ``validation_error``),
    non-finite numbers included (this route has no body field for the app-wide check)."""
    raw = await request.body()
    try:
        found = find_non_finite(json.loads(raw))
    except (ValueError, RecursionError):
        found = None  # not JSON: pydantic says so below
    if found is not None:
        path, why = found
        loc = ("body", *path)
        raise RequestValidationError([{"type": "finite_number", "loc": loc, "msg": why}])
    try:
        return model.model_validate_json(raw)
    except ValidationError as e:
        errors = [{**err, "loc": ("body", *err.get("loc", ()))} for err in e.errors()]
        raise RequestValidationError(errors) from None


def content_length(request: Request) -> int | None:
    try:
        return int(request.headers["content-length"])
    except (KeyError, ValueError):
        return None


@router.post(
    "/{name}/versions",
    response_model=VersionCreated,
    status_code=201,
    summary="Register a version: upload the library as a tar (or tar.gz) archive",
    description=REGISTER_DESCRIPTION,
    dependencies=WRITE,
    openapi_extra=REGISTER_BODY,
    responses=writes(
        403,
        409,
        415,
        more={
            200: {
                "model": VersionCreated,
                "description": "Identical content was already registered: that version",
            }
        },
    ),
)
async def register_version(
    request: Request,
    state: StateDep,
    name: Name,
    response: Response,
    tags: TagsQuery = [],  # noqa: B006 - FastAPI copies defaults
    alias: AliasQuery = None,
    description: DescriptionQuery = "",
    lineage: LineageQuery = None,
) -> VersionCreated:
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media == "application/json":
        if tags or alias is not None or description or lineage is not None:
            raise Invalid(
                "a JSON registration takes its metadata in the body, not the query",
                code="invalid_request",
            )
        body = await json_body(request, VersionCreate)
        created = await anyio.to_thread.run_sync(intake.import_version, state, name, body)
    elif media in ("", *intake.ARCHIVE_TYPES):
        meta = intake.VersionMeta(intake.parse_lineage(lineage), tuple(tags), description, alias)
        created = await intake.upload_version(
            state, name, meta, request.stream(), content_length(request)
        )
    else:
        raise ServiceError(
            f"unsupported Content-Type {media!r}: send the library as application/x-tar "
            "(plain or gzip)",
            code="unsupported_media_type",
            status_code=415,
        )
    if not created.created:
        response.status_code = status.HTTP_200_OK
    elif state.settings.warm_contexts:  # the version is ready to serve when this answers
        await anyio.to_thread.run_sync(contexts.warm_context, state, created.digest)
    return created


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
    return registration.update_version(session, name, version, body)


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
    return registration.set_alias(session, name, alias, body.version)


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
