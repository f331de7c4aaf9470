"""First start: register the shipped default libraries (``EnvSpec.shipped_library`` of each env)."""

from __future__ import annotations

import logging
from pathlib import Path

from sqlalchemy import select

from service import registration
from service.db.models import Alias, Library
from service.errors import ServiceError
from service.state import ServiceState

log = logging.getLogger(__name__)

DEFAULT_ALIAS = "stable"


def extra_defaults() -> dict[str, tuple[str, Path]]:
    """Shipped libraries of the other envs, registered beside the main default (the default
    env's) when it is the shipped one: env -> (registry name, path)."""
    from trainer.assets import shipped_libraries
    from trainer.envs import DEFAULT_ENV

    return {env: lib for env, lib in shipped_libraries().items() if env != DEFAULT_ENV}


def register_default_library(state: ServiceState) -> registration.RegisteredVersion | None:
    """Register the shipped libraries unless their content is already there (idempotent).

    The alias ``stable`` is created when a library has none (on first start it points at
    version 1); it is never moved afterwards. A missing default library is logged, not fatal.
    Returns the main default's registration.
    """
    from trainer.envs import DEFAULT_ENV

    settings = state.settings
    path = settings.resolved_default_library_path()
    name = settings.resolved_default_library_name()
    if path is None or not (path / "manifest.json").is_file():
        log.warning("no default library at %s: %s is not registered", path, name)
        return None
    main = _register(
        state, name, path, f"The default {DEFAULT_ENV} skill library shipped with skillmatch."
    )
    if settings.default_library_path is None:
        for env, (extra_name, extra) in extra_defaults().items():
            if (extra / "manifest.json").is_file():
                _register(
                    state,
                    extra_name,
                    extra,
                    f"The default {env} skill library shipped with skillmatch.",
                )
    return main


def _register(
    state: ServiceState, name: str, path: Path, description: str
) -> registration.RegisteredVersion | None:
    with state.sessions() as session:
        try:
            reg = registration.register_version(
                session,
                name,
                path,
                {"source": "shipped default library", "library": path.name},  # no server path
                store=state.store,
                description="",
            )
        except ServiceError as e:
            log.error("cannot register the default library from %s: %s", path, e.message)
            return None
        lib = session.scalar(select(Library).where(Library.name == name))
        assert lib is not None
        has_alias = session.scalar(
            select(Alias.id).where(Alias.library_id == lib.id, Alias.name == DEFAULT_ALIAS)
        )
        if has_alias is None:
            registration.set_alias(session, name, DEFAULT_ALIAS, reg.version)
        if reg.created and not lib.description:
            lib.description = description
            session.commit()
        if reg.created:
            log.info("registered the default library as %s@%d", name, reg.version)
        return reg
