from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from service.config import Settings
from service.state import ServiceState
from tests.service.support import Databases, backend_params, migrated

# tiny_library_path: tests/conftest.py's tiny CIC library (format 2, with transitions and a model).


@pytest.fixture(params=backend_params())
def state(
    request: pytest.FixtureRequest, databases: Databases, tmp_path: Path
) -> Iterator[ServiceState]:
    """The service's state in this process (no default library) on a newly migrated database
    of each backend; its lease is the test module's ``LEASE`` seconds."""
    tag = request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_")
    url = migrated(databases.new(str(request.param), tag))
    lease = float(request.module.LEASE)
    st = ServiceState.create(
        Settings(database_url=url, data_dir=tmp_path, lease_seconds=lease, register_default=False)
    )
    yield st
    st.close()
