"""The browser tests' fixtures: the real service (uvicorn subprocess, in-process job worker) with
a tiny library that a finished pretrain job registered, and one headless Debian Chromium
driven by Playwright for these tests (scripts/ensure_chromium.sh installs it); both are
package-scoped, so Playwright's event loop is gone before other packages' tests run. Every page
fails its test on a console error, a page error or a failed request (a request that a later
navigation aborted is not one); requests to anything but 127.0.0.1 are aborted (and count as
failures), so every page must work offline."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

from tests.browser.support import FINISHED_STEPS, TAG, TINY, Site, Watch
from tests.jobs.support import pretrain_body, wait_terminal
from tests.service.support import Databases, live_server, migrated

CHROMIUM = Path(os.environ.get("SKILLMATCH_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS_ENV = "SKILLMATCH_TEST_ARTIFACTS"

try:
    from playwright.sync_api import Browser, BrowserContext, Page, Route, sync_playwright
except ImportError:  # pragma: no cover - the dev extras install it
    sync_playwright = None  # type: ignore[assignment]


@pytest.fixture(scope="session")
def artifacts_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where screenshots go: $SKILLMATCH_TEST_ARTIFACTS, else a temporary directory."""
    env = os.environ.get(ARTIFACTS_ENV)
    path = Path(env) if env else tmp_path_factory.mktemp("browser-artifacts")
    path.mkdir(parents=True, exist_ok=True)
    return path


@pytest.fixture(scope="package")
def site(
    tmp_path_factory: pytest.TempPathFactory, library_path: Path, artifacts_dir: Path
) -> Iterator[Site]:
    if sync_playwright is None or not CHROMIUM.is_file():
        pytest.skip(f"needs playwright and {CHROMIUM} (scripts/ensure_chromium.sh)")
    dbs = Databases(tmp_path_factory.mktemp("browser-dbs"), None)
    url = migrated(dbs.new("sqlite", "browser"))
    env = {"SKILLMATCH_WORKER": "true", "SKILLMATCH_LEASE_SECONDS": "3"}
    with live_server(tmp_path_factory.mktemp("browser-site"), url, library_path, **env) as s:
        with s.client() as c:
            body = pretrain_body(FINISHED_STEPS, TINY)
            body["params"]["description"] = "Trained by the browser tests' fixture"
            r = c.post("/jobs", json=body)
            assert r.status_code == 202, r.text
            job = wait_terminal(c, r.json()["id"], timeout=180)
            assert job["status"] == "succeeded", job
            r = c.patch(f"/libraries/{TINY}/versions/1", json={"add_tags": [TAG]})
            assert r.status_code == 200, r.text
            assert c.put(f"/libraries/{TINY}/aliases/stable", json={"version": 1}).is_success
            assert c.patch(f"/libraries/{TINY}", json={"description": "A tiny test library"})
        yield Site(s, job, artifacts_dir)


@pytest.fixture(scope="package")
def browser(site: Site) -> Iterator[Browser]:
    assert sync_playwright is not None
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


@pytest.fixture()
def page(browser: Browser, site: Site) -> Iterator[tuple[Page, Watch]]:
    """A fresh page (its own context: no cookies or storage from another test)."""
    context: BrowserContext = browser.new_context(
        base_url=site.url, viewport={"width": 1280, "height": 900}
    )
    watch = Watch()
    local = urlparse(site.url).hostname

    def route(r: Route) -> None:
        if urlparse(r.request.url).hostname == local:
            r.continue_()
        else:
            watch.blocked.append(r.request.url)
            r.abort()

    context.route("**/*", route)
    pg = context.new_page()
    pg.set_default_timeout(20_000)

    def on_console(msg: Any) -> None:
        if msg.type == "error" and not watch.allowed(f"{msg.text} {msg.location.get('url', '')}"):
            watch.problems.append(f"console error: {msg.text} ({msg.location})")

    def on_response(resp: Any) -> None:
        if resp.status >= 400 and not watch.allowed(resp.url):
            watch.problems.append(f"{resp.status} {resp.request.method} {resp.url}")

    # A request cut short because the page went on to another one is not a failure: each
    # request remembers how many navigations had happened when it started.
    navigations = [0]
    started: dict[int, int] = {}
    aborted: list[tuple[int, str]] = []

    def on_navigated(frame: Any) -> None:
        if frame == pg.main_frame:
            navigations[0] += 1

    def on_failed(r: Any) -> None:
        if r.failure == "net::ERR_ABORTED":
            aborted.append((started.get(id(r), navigations[0]), r.url))
        else:
            watch.problems.append(f"failed: {r.url} {r.failure}")

    pg.on("framenavigated", on_navigated)
    pg.on("request", lambda r: started.setdefault(id(r), navigations[0]))
    pg.on("console", on_console)
    pg.on("pageerror", lambda e: watch.problems.append(f"page error: {e}"))
    pg.on("requestfailed", on_failed)
    pg.on("response", on_response)
    try:
        yield pg, watch
        assert not watch.blocked, f"requests outside the server: {watch.blocked}"
        watch.problems += [f"aborted: {u}" for n, u in aborted if n == navigations[0]]
        assert not watch.problems, "\n".join(watch.problems)
    finally:
        context.close()
