"""Server-side render time of the web pages' lists with 1,000 libraries and 1,000 selections.

    python -m bench.serving.ui_pages                     # 1,000 of each, 30 requests per page
    python -m bench.serving.ui_pages --libraries 5000 --selections 5000 --requests 50

A temporary SQLite database and artifact store; the app (``service.app:create_app``) runs in
this process under Starlette's TestClient (no network, so the time is the app's: routing, the
queries, the template). At start the shipped planar library is registered and one real
``POST /select`` answered; then --libraries library rows (one version each, the shipped
manifest, every third tagged ``gold``) and --selections copies of that selection are inserted.
Each page is requested --requests times after 3 warm-ups. Prints one JSON line: per page the
median and p90 in ms, the rows it showed, and whether it offered a next page (pagination).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import re
import statistics
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select

from service.app import create_app
from service.config import Settings
from service.db.models import Library, LibraryVersion, Selection
from service.state import ServiceState

LIB = "planar-default"
TARGET_MS = 300.0


def insert_rows(state: ServiceState, libraries: int, selections: int) -> None:
    with state.sessions() as session:
        template = session.scalars(select(Selection)).one()
        manifest = session.scalars(select(LibraryVersion.manifest)).first()
        now = dt.datetime.now(dt.UTC)
        libs = [
            Library(name=f"lib-{i:05d}", description=f"bench library {i}", created_at=now)
            for i in range(libraries)
        ]
        session.add_all(libs)
        session.flush()
        session.add_all(
            LibraryVersion(
                library_id=lib.id,
                version=1,
                digest=uuid.uuid5(uuid.NAMESPACE_OID, lib.name).hex * 2,
                env="planar",
                algo="cic",
                skill_dim=4,
                size_bytes=1_500_000,
                manifest=manifest,
                tags=["gold", "bench"] if i % 3 == 0 else ["bench"],
                created_at=now,
            )
            for i, lib in enumerate(libs)
        )
        columns = {p.key: getattr(template, p.key) for p in Selection.__mapper__.column_attrs}
        session.add_all(
            Selection(
                **{**columns, "id": uuid.uuid4().hex, "created_at": now - dt.timedelta(seconds=i)}
            )
            for i in range(selections)
        )
        session.commit()


def timed(c: TestClient, url: str, n: int) -> dict[str, Any]:
    for _ in range(3):
        c.get(url).raise_for_status()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        r = c.get(url)
        times.append((time.perf_counter() - t0) * 1e3)
        r.raise_for_status()
    times.sort()
    return {
        "median_ms": round(statistics.median(times), 2),
        "p90_ms": round(times[int(0.9 * (len(times) - 1))], 2),
        "rows": r.text.count("<tr>") - r.text.count("<thead><tr>"),
        "next_page": "next page" in r.text,
        "bytes": len(r.content),
    }


def next_cursor(html: str) -> str:
    m = re.search(r"cursor=([A-Za-z0-9_-]+)", html)
    assert m, "no next page"
    return m.group(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--libraries", type=int, default=1000)
    ap.add_argument("--selections", type=int, default=1000)
    ap.add_argument("--requests", type=int, default=30)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp)
        cfg = Settings(
            data_dir=data,
            database_url=f"sqlite:///{data / 'skillmatch.db'}",
            auto_migrate=True,
            worker=False,
            warm_contexts=False,
        )
        app = create_app(cfg)
        with TestClient(app) as c:
            body = {"library": LIB, "task": {"reward": "-dist(pos, [50, -30])"}, "metric": "epic"}
            c.post("/select", json=body).raise_for_status()
            insert_rows(app.state.service, args.libraries, args.selections)
            lib_page2 = next_cursor(c.get("/ui/libraries").text)
            sel_page2 = next_cursor(c.get("/ui/selections").text)
            pages = {
                "home": "/",
                "libraries": "/ui/libraries",
                "libraries_page_2": f"/ui/libraries?cursor={lib_page2}",
                "libraries_search_name": "/ui/libraries?q=lib-009",
                "libraries_search_tag": "/ui/libraries?q=gold",
                "libraries_filter_env": "/ui/libraries?env=planar",
                "selections": "/ui/selections",
                "selections_page_2": f"/ui/selections?cursor={sel_page2}",
                "library": f"/ui/libraries/{LIB}",
                "jobs": "/ui/jobs",
            }
            out = {name: timed(c, url, args.requests) for name, url in pages.items()}
    worst = max(v["median_ms"] for v in out.values())
    print(
        json.dumps(
            {
                "bench": "ui_pages",
                "libraries": args.libraries + 1,
                "selections": args.selections + 1,
                "requests": args.requests,
                "pages": out,
                "worst_median_ms": worst,
                "target_ms": TARGET_MS,
                "ok": worst < TARGET_MS,
            }
        )
    )


if __name__ == "__main__":
    main()
