"""Files shipped inside the package: the default skill libraries (``EnvSpec.shipped_library``).

May import: trainer.envs.
"""

from __future__ import annotations

from pathlib import Path

LIBRARIES_DIR = Path(__file__).parent / "libraries"


def shipped_libraries() -> dict[str, tuple[str, Path]]:
    """env name -> (registry name, path) of every env's shipped default library."""
    from trainer.envs import ENV_SPECS  # lazy: importing trainer.assets stays torch-free

    return {
        name: (spec.shipped_library.name, LIBRARIES_DIR / spec.shipped_library.dir)
        for name, spec in ENV_SPECS.items()
        if spec.shipped_library is not None
    }


def default_library_path(env: str | None = None) -> Path:
    """Path of the shipped default library for ``env`` (default: the default env), trained by
    the command in docs/benchmarks.md."""
    from trainer.envs import DEFAULT_ENV

    env = DEFAULT_ENV if env is None else env
    try:
        return shipped_libraries()[env][1]
    except KeyError:
        raise ValueError(f"no default library is shipped for env {env!r}") from None
