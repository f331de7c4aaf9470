"""A minimal browsable HTML page: libraries, versions, aliases, recent selections."""

from __future__ import annotations

from html import escape

from fastapi import APIRouter
from fastapi.responses import HTMLResponse
from sqlalchemy import select

from service import registry
from service.api.deps import SessionDep
from service.api.routes import non_json
from service.db.models import Library, Selection

router = APIRouter(tags=["ui"])

_STYLE = """body{font-family:system-ui,sans-serif;margin:2em;max-width:70em}
table{border-collapse:collapse;margin-bottom:1.5em}td,th{border:1px solid #ccc;padding:.25em .6em;
text-align:left;font-size:.9em}code{font-size:.85em}h2{margin-top:1.5em}"""


@router.get(
    "/",
    summary="Browse libraries and selections",
    response_class=HTMLResponse,
    responses=non_json("text/html", "HTML page"),
)
def index(session: SessionDep) -> HTMLResponse:
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>skillmatch</title>"
        f"<style>{_STYLE}</style></head><body><h1>skillmatch</h1>"
        "<p><a href='/docs'>API docs</a> · <a href='/metrics'>metrics</a></p>"
    ]
    libs = list(session.scalars(select(Library).order_by(Library.name).limit(100)))
    if not libs:
        parts.append("<p>No libraries registered yet.</p>")
    for read in registry.library_reads(session, libs):
        aliases = ", ".join(f"{escape(a)} → {v}" for a, v in read.aliases.items()) or "—"
        parts.append(
            f"<h2>{escape(read.name)}</h2><p>{escape(read.description)}</p>"
            f"<p>aliases: {aliases}</p><table><tr><th>version</th><th>digest</th>"
            "<th>env</th><th>algo</th><th>skill dim</th><th>tags</th><th>created</th></tr>"
        )
        lib = next(x for x in libs if x.name == read.name)
        for v in registry.newest_versions(session, lib, 50):
            parts.append(
                f"<tr><td>{v.version}</td><td><code>{v.digest[:16]}…</code></td>"
                f"<td>{escape(v.env)}</td><td>{escape(v.algo)}</td><td>{v.skill_dim}</td>"
                f"<td>{escape(', '.join(v.tags))}</td><td>{v.created_at:%Y-%m-%d %H:%M}</td></tr>"
            )
        parts.append("</table>")
    sels = list(session.scalars(select(Selection).order_by(Selection.created_at.desc()).limit(20)))
    if sels:
        parts.append(
            "<h2>Recent selections</h2><table><tr><th>id</th><th>method</th>"
            "<th>loss</th><th>ms</th><th>landscape</th></tr>"
        )
        for s in sels:
            loss = "—" if s.epic_loss is None else f"{s.epic_loss:.4f}"
            parts.append(
                f"<tr><td><a href='/selections/{s.id}'><code>{s.id[:12]}</code></a></td>"
                f"<td>{escape(s.method)}</td><td>{loss}</td><td>{s.elapsed_ms:.1f}</td>"
                f"<td><a href='/selections/{s.id}/landscape.png'>png</a></td></tr>"
            )
        parts.append("</table>")
    parts.append("</body></html>")
    return HTMLResponse("".join(parts))
