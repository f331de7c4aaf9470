"""First start registers every shipped default library, once."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from service import registry
from service.bootstrap import extra_defaults, register_default_library
from service.config import Settings
from service.state import ServiceState
from tests.service.support import Databases, migrated
from trainer.assets import default_library_path


@pytest.fixture()
def state(databases: Databases, tmp_path: Path) -> Iterator[ServiceState]:
    url = migrated(databases.new("sqlite", "bootstrap"))
    st = ServiceState.create(Settings(database_url=url, data_dir=tmp_path, register_default=False))
    yield st
    st.close()


def test_shipped_defaults_are_registered_once_with_a_stable_alias(state: ServiceState) -> None:
    assert (default_library_path("fetch_reach") / "manifest.json").is_file()
    first = register_default_library(state)
    again = register_default_library(state)
    assert first is not None and first.created and again is not None and not again.created
    with state.sessions() as session:
        for name in ("planar-default", *(n for n, _ in extra_defaults().values())):
            ref = registry.parse_ref(f"{name}:stable")
            row = registry.resolve(session, ref)
            assert row.version == 1
        fetch = registry.resolve(session, registry.parse_ref("fetch-reach-default"))
        assert fetch.manifest["env"] == "fetch_reach"
