"""Python SDK of the skillmatch HTTP API.

    >>> from skillmatch_client import Client, Goal
    >>> with Client("http://127.0.0.1:8000") as client:          # doctest: +SKIP
    ...     sel = client.select(library="planar-default:stable",
    ...                         task=Goal(feature="pos", target=[20, 40]))

The names below are loaded on first use (but the exceptions, which import nothing), so
``import skillmatch_client`` itself costs next to nothing (httpx and pydantic are imported when
a client or model is first touched).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from skillmatch_client._exceptions import (
    APIConnectionError,
    APIError,
    APIResponseValidationError,
    APIStatusError,
    APITimeoutError,
    AuthenticationError,
    BadRequestError,
    ConflictError,
    InternalServerError,
    NotFoundError,
    PayloadTooLargeError,
    PermissionDeniedError,
    RateLimitError,
    SkillmatchError,
    SpecError,
    UnprocessableEntityError,
    WaitTimeoutError,
)
from skillmatch_client._version import __version__

if TYPE_CHECKING:
    from skillmatch_client._base import NOT_GIVEN, NotGiven
    from skillmatch_client._client import AsyncClient, Client
    from skillmatch_client._pagination import AsyncPage, AsyncPaginator, SyncPage
    from skillmatch_client.tasks import Goal, Reward, Segment, Waypoints
    from skillmatch_client.types import (
        Alias,
        AliasEvent,
        Job,
        JobError,
        JobEvent,
        JobProgress,
        Library,
        LibraryRef,
        LibraryVersion,
        SegmentSkill,
        Selection,
        Verification,
    )

#: The submodule of each lazily loaded name (``__version__`` and the exceptions, which import
#: nothing, are imported above).
_LAZY: dict[str, str] = {
    "Client": "_client",
    "AsyncClient": "_client",
    "NOT_GIVEN": "_base",
    "NotGiven": "_base",
    "SyncPage": "_pagination",
    "AsyncPage": "_pagination",
    "AsyncPaginator": "_pagination",
    "Goal": "tasks",
    "Reward": "tasks",
    "Segment": "tasks",
    "Waypoints": "tasks",
    "Library": "types",
    "LibraryVersion": "types",
    "Alias": "types",
    "AliasEvent": "types",
    "Verification": "types",
    "LibraryRef": "types",
    "SegmentSkill": "types",
    "Selection": "types",
    "Job": "types",
    "JobError": "types",
    "JobEvent": "types",
    "JobProgress": "types",
}

__all__ = [
    "__version__",
    "Client",
    "AsyncClient",
    "NOT_GIVEN",
    "NotGiven",
    "SyncPage",
    "AsyncPage",
    "AsyncPaginator",
    "Goal",
    "Reward",
    "Segment",
    "Waypoints",
    "SkillmatchError",
    "APIError",
    "APIConnectionError",
    "APITimeoutError",
    "APIResponseValidationError",
    "APIStatusError",
    "BadRequestError",
    "AuthenticationError",
    "PermissionDeniedError",
    "NotFoundError",
    "ConflictError",
    "PayloadTooLargeError",
    "UnprocessableEntityError",
    "SpecError",
    "RateLimitError",
    "InternalServerError",
    "WaitTimeoutError",
    "Library",
    "LibraryVersion",
    "Alias",
    "AliasEvent",
    "Verification",
    "LibraryRef",
    "SegmentSkill",
    "Selection",
    "Job",
    "JobError",
    "JobEvent",
    "JobProgress",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'skillmatch_client' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"skillmatch_client.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
