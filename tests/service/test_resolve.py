"""A library reference resolves in one query, to the version it names, with its library loaded;
a reference that names nothing says which part is missing."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import event
from sqlalchemy.orm import Session

from service import registry
from service.db.engine import make_sessionmaker
from service.db.models import Alias, Library, LibraryVersion
from service.errors import NotFound
from tests.service.support import Databases, backend_params, engine_for, migrated


def _version(lib: Library, n: int) -> LibraryVersion:
    return LibraryVersion(
        library=lib,
        version=n,
        digest=f"{n:064x}",
        env="planar",
        algo="cic",
        skill_dim=4,
        size_bytes=1,
        manifest={},
    )


@pytest.fixture(params=backend_params())
def session(request: pytest.FixtureRequest, databases: Databases) -> Iterator[Session]:
    url = migrated(databases.new(request.param, "resolve"))
    with engine_for(url) as engine, make_sessionmaker(engine)() as s:
        lib, other = Library(name="lib"), Library(name="other")
        v1, v2, v3, w1 = (_version(lib, 1), _version(lib, 2), _version(lib, 3), _version(other, 1))
        s.add_all([lib, other, v1, v2, v3, w1])
        s.flush()
        s.add(Alias(library_id=lib.id, name="stable", version_id=v2.id))
        s.add(Alias(library_id=other.id, name="stable", version_id=w1.id))
        s.commit()
        yield s


def _statements(session: Session) -> list[str]:
    seen: list[str] = []
    event.listen(
        session.get_bind(), "before_cursor_execute", lambda *a: seen.append(a[2]), named=False
    )
    return seen


@pytest.mark.parametrize(
    ("ref", "version"),
    [("lib", 3), ("lib:latest", 3), ("lib@1", 1), ("lib:stable", 2), ("other:stable", 1)],
)
def test_every_ref_form_is_one_query_with_the_library_loaded(
    session: Session, ref: str, version: int
) -> None:
    session.expunge_all()  # nothing cached from setting up
    seen = _statements(session)
    row = registry.resolve(session, ref)
    assert (row.library.name, row.version) == (ref.split("@")[0].split(":")[0], version)
    assert row.digest == f"{version:064x}" and row.library_id == row.library.id
    assert len(seen) == 1, seen  # the library came with the version


@pytest.mark.parametrize(
    ("ref", "code"),
    [
        ("nope", "library_not_found"),
        ("nope:stable", "library_not_found"),
        ("lib@9", "version_not_found"),
        ("lib:canary", "alias_not_found"),
    ],
)
def test_a_reference_to_nothing_names_what_is_missing(
    session: Session, ref: str, code: str
) -> None:
    with pytest.raises(NotFound) as e:
        registry.resolve(session, ref)
    assert e.value.code == code
