"""Files shipped inside the package: the default skill libraries."""

from __future__ import annotations

from pathlib import Path

LIBRARIES_DIR = Path(__file__).parent / "libraries"
# env name -> directory name of the shipped default library for that env
DEFAULT_LIBRARIES = {"planar": "planar-cic", "fetch_reach": "fetch-reach-cic"}


def default_library_path(env: str = "planar") -> Path:
    """Path of the shipped default library for ``env`` (trained by the command in docs/benchmarks.md)."""
    try:
        return LIBRARIES_DIR / DEFAULT_LIBRARIES[env]
    except KeyError:
        raise ValueError(f"no default library is shipped for env {env!r}") from None
