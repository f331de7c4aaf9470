"""First start: register the shipped default libraries (``planar-default``, ``fetch-reach-default``)."""

from __future__ import annotations

import logging
from pathlib import Path

from sqlalchemy import select

from service import registry
from service.db.models import Alias, Library
from service.errors import ServiceError
from service.state import ServiceState

log = logging.getLogger(__name__)

DEFAULT_ALIAS = "stable"
# Shipped libraries for other envs, registered beside the main default when it is the shipped
# one: env -> registry name.
EXTRA_DEFAULTS = {"fetch_reach": "fetch-reach-default"}


def register_default_library(state: ServiceState) -> registry.RegisteredVersion | None:
    """Register the shipped libraries unless their content is already there (idempotent).

    The alias ``stable`` is created when a library has none (on first start it points at
    version 1); it is never moved afterwards. A missing default library is logged, not fatal.
    Returns the main default's registration.
    """
    settings = state.settings
    path = settings.resolved_default_library_path()
    if path is None or not (path / "manifest.json").is_file():
        log.warning("no default library at %s: %s is not registered", path,
                    settings.default_library_name)
        return None
    main = _register(state, settings.default_library_name, path,
                     "The default planar skill library shipped with skillmatch.")
    if settings.default_library_path is None:
        from trainer.assets import default_library_path

        for env, name in EXTRA_DEFAULTS.items():
            extra = default_library_path(env)
            if (extra / "manifest.json").is_file():
                _register(state, name, extra,
                          f"The default {env} skill library shipped with skillmatch.")
    return main


def _register(state: ServiceState, name: str, path: Path,
              description: str) -> registry.RegisteredVersion | None:
    with state.sessions() as session:
        try:
            reg = registry.register_version(
                session, name, path, {"source": "shipped default library", "path": str(path)},
                store=state.store, description="")
        except ServiceError as e:
            log.error("cannot register the default library from %s: %s", path, e.message)
            return None
        lib = session.scalar(select(Library).where(Library.name == name))
        assert lib is not None
        has_alias = session.scalar(select(Alias.id).where(Alias.library_id == lib.id,
                                                          Alias.name == DEFAULT_ALIAS))
        if has_alias is None:
            registry.set_alias(session, name, DEFAULT_ALIAS, reg.version)
        if reg.created and not lib.description:
            lib.description = description
            session.commit()
        if reg.created:
            log.info("registered the default library as %s@%d", name, reg.version)
        return reg
