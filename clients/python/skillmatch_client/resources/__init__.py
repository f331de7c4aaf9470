"""API resources: ``client.libraries``, ``client.jobs``, ``client.selections``."""

from skillmatch_client.resources.jobs import AsyncJobs, Jobs
from skillmatch_client.resources.libraries import AsyncLibraries, Libraries
from skillmatch_client.resources.selections import AsyncSelections, Selections

__all__ = ["Jobs", "AsyncJobs", "Libraries", "AsyncLibraries", "Selections", "AsyncSelections"]
