"""The web pages over the ASGI app (TestClient, no browser), on SQLite and on PostgreSQL:
every page's status and content type, library search and pagination, the try-a-task form (a
spec error underlined, a good task redirected to its selection), and the token a cancel needs.
The browser tests (tests/browser) use the same pages as a user would."""

from __future__ import annotations

import datetime as dt
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from service.app import create_app
from service.config import Settings
from service.db.models import Library, LibraryVersion
from service.state import ServiceState
from tests.jobs.support import pretrain_body
from tests.service.support import Databases, backend_params, migrated

TOKEN = "ui-test-token-0123456789"
LIB = "planar-default"
PNG = b"\x89PNG\r\n\x1a\n"
N_LIBS = 30


def add_libraries(state: ServiceState, n: int, manifest: dict) -> None:
    """``n`` libraries ``bulk-00``… with one version each (rows only: no artifact), every
    third tagged ``gold`` and every fifth of algo ``dads``."""
    with state.sessions() as session:
        now = dt.datetime.now(dt.UTC)
        for i in range(n):
            lib = Library(name=f"bulk-{i:02d}", description=f"bulk library {i}", created_at=now)
            session.add(lib)
            session.flush()
            session.add(
                LibraryVersion(
                    library_id=lib.id,
                    version=1,
                    digest=f"{i:064x}",
                    env="planar",
                    algo="dads" if i % 5 == 0 else "cic",
                    skill_dim=4,
                    size_bytes=1,
                    manifest=manifest,
                    tags=["gold"] if i % 3 == 0 else ["plain"],
                    created_at=now,
                )
            )
        session.commit()


@pytest.fixture(scope="module", params=backend_params())
def client(
    request: pytest.FixtureRequest,
    databases: Databases,
    library_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("ui-pages")
    cfg = Settings(
        data_dir=data,
        database_url=migrated(databases.new(str(request.param), "ui")),
        worker=False,
        warm_contexts=False,
        tokens=[TOKEN],
        default_library_path=library_path,
        default_library_name=LIB,
    )
    app = create_app(cfg)
    with TestClient(app, raise_server_exceptions=False) as c:
        state: ServiceState = app.state.service
        with state.sessions() as session:
            manifest = session.scalars(select(LibraryVersion.manifest)).one()
        add_libraries(state, N_LIBS, manifest)
        yield c


def names(html: str) -> list[str]:
    return re.findall(r'<td><a href="/ui/libraries/([a-z0-9._-]+)">', html)


def test_static_pages_and_assets(client: TestClient) -> None:
    for url in ["/", "/ui/libraries", "/ui/selections", "/ui/jobs", "/docs", "/redoc"]:
        r = client.get(url)
        assert r.status_code == 200, (url, r.text)
        assert r.headers["content-type"].startswith("text/html")
    home = client.get("/")
    assert "default-src 'self'" in home.headers["content-security-policy"]
    for href in ["/ui/libraries", "/ui/selections", "/ui/jobs", "/docs"]:
        assert f'href="{href}"' in home.text
    docs = client.get("/docs").text
    assert "/static/docs/swagger-ui-bundle.js" in docs and "cdn" not in docs.lower()
    assert "fonts.googleapis" not in client.get("/redoc").text
    for url, media in [
        ("/static/ui/style.css", "text/css"),
        ("/static/ui/job.js", "text/javascript"),
        ("/static/docs/swagger-ui-bundle.js", "text/javascript"),
        ("/static/docs/redoc.standalone.js", "text/javascript"),
        ("/favicon.ico", "image/svg+xml"),
    ]:
        r = client.get(url)
        assert r.status_code == 200 and r.headers["content-type"].startswith(media), url


def test_library_and_version_pages(client: TestClient) -> None:
    page = client.get(f"/ui/libraries/{LIB}")
    assert page.status_code == 200 and 'id="try-form"' in page.text and "stable" in page.text
    v = client.get(f"/ui/libraries/{LIB}/versions/1")
    assert v.status_code == 200
    for text in ["Skill atlas", "policy.safetensors", "Verify checksums", "Dynamics model"]:
        assert text in v.text
    for fig in ("atlas", "training"):
        img = client.get(f"/ui/libraries/{LIB}/versions/1/{fig}.png")
        assert img.status_code == 200 and img.headers["content-type"] == "image/png"
        assert img.content.startswith(PNG) and "immutable" in img.headers["cache-control"]
    missing = client.get("/ui/libraries/nope")
    assert missing.status_code == 404 and "does not exist" in missing.text
    assert missing.headers["content-type"].startswith("text/html")
    assert client.get(f"/ui/libraries/{LIB}/versions/9").status_code == 404


def test_library_search_and_pagination(client: TestClient) -> None:
    first = client.get("/ui/libraries", params={"limit": 10})
    assert first.status_code == 200
    assert names(first.text) == [f"bulk-{i:02d}" for i in range(10)]
    cursor = re.search(r'href="[^"]*cursor=([^"&]+)[^"]*">next page', first.text)
    assert cursor is not None
    second = client.get("/ui/libraries", params={"limit": 10, "cursor": cursor.group(1)})
    assert names(second.text) == [f"bulk-{i:02d}" for i in range(10, 20)]
    assert "first page" in second.text
    everything, seen = client.get("/ui/libraries", params={"limit": 200}), None
    seen = names(everything.text)
    assert len(seen) == N_LIBS + 1 and LIB in seen and "next page" not in everything.text

    gold = names(client.get("/ui/libraries", params={"q": "GOLD", "limit": 200}).text)
    assert gold == [f"bulk-{i:02d}" for i in range(0, N_LIBS, 3)]  # by tag, any case
    by_name = names(client.get("/ui/libraries", params={"q": "bulk-1"}).text)
    assert by_name == [f"bulk-{i:02d}" for i in range(10, 20)]
    dads = names(client.get("/ui/libraries", params={"algo": "dads", "limit": 200}).text)
    assert dads == [f"bulk-{i:02d}" for i in range(0, N_LIBS, 5)]
    assert names(client.get("/ui/libraries", params={"q": "%"}).text) == []  # literal %
    bad = client.get("/ui/libraries", params={"cursor": "not-a-cursor"})
    assert bad.status_code == 422 and "cursor" in bad.text


def test_try_a_task(client: TestClient) -> None:
    url = f"/ui/libraries/{LIB}/try"
    form = {"spec": '{"reward": "-dist(pos, [50, 20]) + foo"}', "ref": LIB, "method": "cem"}
    bad = client.post(url, data=form)
    assert bad.status_code == 422 and 'id="spec-error"' in bad.text
    assert '<span class="err-span">foo</span>' in bad.text
    not_json = client.post(url, data={**form, "spec": '{"reward": '})
    assert not_json.status_code == 422 and "not valid JSON" in not_json.text
    other = client.post(url, data={**form, "ref": "bulk-01"})
    assert other.status_code == 422 and "is not a version of library" in other.text

    good = {
        "spec": "-dist(pos, [50, -30])",  # a bare expression is a reward task
        "ref": f"{LIB}@1",
        "method": "random",
        "metric": "epic",
        "seed": "3",
    }
    r = client.post(url, data=good, follow_redirects=False)
    assert r.status_code == 303, r.text
    page_url = r.headers["location"]
    assert re.fullmatch(r"/ui/selections/[0-9a-f]{32}", page_url)
    page = client.get(page_url)
    assert page.status_code == 200 and f"{LIB}@1" in page.text and "random" in page.text
    path = client.get(page_url + "/path.png")
    assert path.status_code == 200 and path.content.startswith(PNG)
    sel_id = page_url.rsplit("/", 1)[1]
    assert client.get(f"/selections/{sel_id}").json()["method"] == "random"
    assert sel_id in client.get("/ui/selections").text
    assert client.get("/ui/selections/nope").status_code == 404


def test_job_pages_and_cancel_needs_a_token(client: TestClient) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    r = client.post("/jobs", json=pretrain_body(1000, "ui-job"), headers=auth)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]  # no worker: it stays queued
    page = client.get(f"/ui/jobs/{job_id}")
    assert page.status_code == 200 and 'id="cancel-form"' in page.text
    assert 'name="token"' in page.text and "queued" in page.text
    curve = client.get(f"/ui/jobs/{job_id}/curve.png")
    assert curve.status_code == 200 and curve.content.startswith(PNG)
    assert job_id in client.get("/ui/jobs", params={"status": "queued"}).text
    assert job_id not in client.get("/ui/jobs", params={"status": "succeeded"}).text
    assert client.get("/ui/jobs/nope").status_code == 404

    cancel = f"/ui/jobs/{job_id}/cancel"
    assert client.post(cancel, data={}).status_code == 401
    assert client.post(cancel, data={"token": "wrong"}).status_code == 401
    assert client.get(f"/jobs/{job_id}").json()["status"] == "queued"
    ok = client.post(cancel, data={"token": TOKEN}, follow_redirects=False)
    assert ok.status_code == 303 and ok.headers["location"] == f"/ui/jobs/{job_id}"
    assert client.get(f"/jobs/{job_id}").json()["status"] == "canceled"
    again = client.post(cancel, data={}, headers=auth, follow_redirects=False)
    assert again.status_code == 303  # a bearer header works too; already canceled is fine
    assert 'id="cancel-form"' not in client.get(f"/ui/jobs/{job_id}").text
    assert job_id in client.get("/ui/jobs", params={"status": "canceled"}).text


def test_try_a_task_needs_a_token_when_select_is_protected(client: TestClient) -> None:
    settings = client.app.state.service.settings  # type: ignore[attr-defined]
    form = {"spec": "-dist(pos, [10, 10])", "ref": LIB, "method": "random", "metric": "epic"}
    settings.protect_select = True
    try:
        assert 'name="token"' in client.get(f"/ui/libraries/{LIB}").text
        refused = client.post(f"/ui/libraries/{LIB}/try", data=form)
        assert refused.status_code == 401 and "token" in refused.text
        ok = client.post(
            f"/ui/libraries/{LIB}/try", data={**form, "token": TOKEN}, follow_redirects=False
        )
        assert ok.status_code == 303
    finally:
        settings.protect_select = False
