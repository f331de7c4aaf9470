"""API resources: ``client.libraries``, ``client.jobs``, ``client.selections``, and the
``TypedDict`` of each method's keyword options (for typing your own wrappers)."""

from skillmatch_client.resources._resource import PageOptions
from skillmatch_client.resources.jobs import (
    AsyncJobs,
    EventFilters,
    FollowOptions,
    JobFilters,
    JobOptions,
    Jobs,
    WaitOptions,
)
from skillmatch_client.resources.libraries import (
    AsyncLibraries,
    Libraries,
    RegisterOptions,
    VersionUpdate,
)
from skillmatch_client.resources.selections import AsyncSelections, Selections, SelectOptions

__all__ = ["Jobs", "AsyncJobs", "Libraries", "AsyncLibraries", "Selections", "AsyncSelections"]
__all__ += ["PageOptions", "JobOptions", "JobFilters", "EventFilters", "FollowOptions"]
__all__ += ["WaitOptions", "RegisterOptions", "VersionUpdate", "SelectOptions"]
