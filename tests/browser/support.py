"""Helpers of the browser tests: what the fixtures built, what went wrong on a page, and
the checks every test repeats (an image that loaded, a screenshot)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from tests.jobs.support import pretrain_body
from tests.service.support import LiveServer

TINY = "tiny-planar"
TAG = "browser-tag"
FINISHED_STEPS = 4_000  # the finished job: a few seconds of CPU
LIVE_STEPS = 60_000  # the job watched live (canceled long before it ends)
PNG = b"\x89PNG\r\n\x1a\n"


@dataclass
class Site:
    """The running service and what the fixtures put in it."""

    server: LiveServer
    finished_job: dict[str, Any]
    artifacts: Path

    @property
    def url(self) -> str:
        return self.server.url

    def client(self) -> httpx.Client:
        return self.server.client()


@dataclass
class Watch:
    """What went wrong on a page: console errors, page errors, failed or blocked requests.
    ``allow`` holds URL fragments whose 4xx answers (and their console lines) a test expects."""

    problems: list[str] = field(default_factory=list)
    allow: list[str] = field(default_factory=list)
    blocked: list[str] = field(default_factory=list)

    def allowed(self, text: str) -> bool:
        return any(a in text for a in self.allow)


def live_pretrain(site: Site) -> str:
    """Submit a pretrain job long enough to watch; its id."""
    with site.client() as c:
        r = c.post("/jobs", json=pretrain_body(LIVE_STEPS, "tiny-live", seed=1))
        assert r.status_code == 202, r.text
        return str(r.json()["id"])


def shoot(pg: Any, site: Site, name: str) -> Path:
    """A full-page screenshot ``<name>.png`` in the artifacts directory."""
    path = site.artifacts / f"{name}.png"
    pg.screenshot(path=str(path), full_page=True)
    return path


def image_loaded(pg: Any, selector: str) -> None:
    """The image ``selector`` finished loading with content (natural size > 0), and its URL
    answers a non-empty PNG."""
    img = pg.locator(selector)
    img.scroll_into_view_if_needed()
    pg.wait_for_function(
        "s => { const i = document.querySelector(s); return i && i.complete && i.naturalWidth > 0; }",
        arg=selector,
        timeout=60_000,
    )
    src = img.evaluate("i => i.currentSrc")
    r = pg.request.get(src)
    assert r.status == 200 and r.headers["content-type"] == "image/png", (src, r.status)
    body = r.body()
    assert len(body) > 1000 and body.startswith(PNG), (src, len(body))
