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

#: The submodule of each lazily loaded name; the rest of ``__all__`` (not imported above) are
#: the response models of ``types``.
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
}

# One group a line (what a type checker reads as ``__all__`` too): the clients and pages, the
# task builders, the exceptions, the response models.
__all__ = ["__version__", "Client", "AsyncClient", "NOT_GIVEN", "NotGiven"]
__all__ += ["SyncPage", "AsyncPage", "AsyncPaginator", "Goal", "Reward", "Segment", "Waypoints"]
__all__ += ["SkillmatchError", "APIError", "APIConnectionError", "APITimeoutError"]
__all__ += ["APIResponseValidationError", "APIStatusError", "BadRequestError"]
__all__ += ["AuthenticationError", "PermissionDeniedError", "NotFoundError", "ConflictError"]
__all__ += ["PayloadTooLargeError", "UnprocessableEntityError", "SpecError", "RateLimitError"]
__all__ += ["InternalServerError", "WaitTimeoutError"]
__all__ += ["Library", "LibraryVersion", "Alias", "AliasEvent", "Verification", "LibraryRef"]
__all__ += ["SegmentSkill", "Selection", "Job", "JobError", "JobEvent", "JobProgress"]


def __getattr__(name: str) -> Any:
    if name not in __all__:
        raise AttributeError(f"module 'skillmatch_client' has no attribute {name!r}")
    module = _LAZY.get(name, "types")
    value = getattr(importlib.import_module(f"skillmatch_client.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
