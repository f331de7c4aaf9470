"""Templates (Jinja2, package data under ``service/ui/templates``), the UI's own state (its
figure cache), the route class that answers errors of a page as an HTML page, and the token
check of the forms that write."""

from __future__ import annotations

import datetime as dt
import json
import logging
import math
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from functools import lru_cache
from typing import Any
from urllib.parse import parse_qsl, urlencode

import jinja2
from fastapi import Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute

from service.api.deps import token_ok
from service.cache import LRUCache
from service.errors import ServiceError, Unauthorized
from service.state import ServiceState
from trainer import __version__

log = logging.getLogger(__name__)

FIGURE_CACHE_SIZE = 128
MAX_FORM_BYTES = 64 << 10
IMMUTABLE = {"Cache-Control": "public, max-age=86400, immutable"}
NO_STORE = {"Cache-Control": "no-store"}
# Pages load nothing from outside this server, and run no inline script or style.
PAGE_HEADERS = {
    **NO_STORE,
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; object-src 'none'; "
    "base-uri 'self'; form-action 'self'; frame-ancestors 'none'",
}


@dataclass
class UiState:
    """What the pages keep between requests: rendered figures, keyed by what makes them
    immutable (a version's digest, a selection's id, a job's last event)."""

    figures: LRUCache[tuple[Any, ...], bytes]


def ui_state(request: Request) -> UiState:
    state: UiState = request.app.state.ui
    return state


def service_state(request: Request) -> ServiceState:
    state: ServiceState = request.app.state.service
    return state


def figure(request: Request, key: tuple[Any, ...], draw: Callable[[], bytes]) -> bytes:
    """The cached PNG of ``key``, drawn once (single-flight) by ``draw``."""
    png, _ = ui_state(request).figures.get_or_create(key, draw)
    return png


SHORT_LIVED = {"Cache-Control": "private, max-age=60"}


def png_response(png: bytes, immutable: bool = True) -> Response:
    """A figure: cacheable for good when what it shows cannot change, else for a minute."""
    return Response(png, media_type="image/png", headers=IMMUTABLE if immutable else SHORT_LIVED)


# --- template filters -------------------------------------------------------------------------


def fmt_number(value: Any, digits: int = 4) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool) or not isinstance(value, int | float):
        return str(value)
    if isinstance(value, int):
        return f"{value:,}"
    if not math.isfinite(value):
        return str(value)
    return f"{value:.{digits}g}"


def fmt_time(value: dt.datetime | None) -> str:
    return "—" if value is None else value.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def fmt_bytes(n: int | None) -> str:
    if n is None:
        return "—"
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return f"{n} B"


def pretty_json(value: Any, indent: int = 0, width: int = 72) -> str:
    """Indented JSON that keeps a list or object on one line where it fits (``[80, 0]``)."""
    flat = json.dumps(value, ensure_ascii=False)
    if len(flat) + indent <= width or not isinstance(value, dict | list) or not value:
        return flat
    pad = " " * (indent + 2)
    if isinstance(value, dict):
        items = [
            f"{pad}{json.dumps(str(k), ensure_ascii=False)}: {pretty_json(v, indent + 2, width)}"
            for k, v in value.items()
        ]
        return "{\n" + ",\n".join(items) + "\n" + " " * indent + "}"
    items = [pad + pretty_json(v, indent + 2, width) for v in value]
    return "[\n" + ",\n".join(items) + "\n" + " " * indent + "]"


def task_summary(task: Any, limit: int = 90) -> str:
    """One line that says what a task asks for."""
    if not isinstance(task, dict):
        return str(task)[:limit]
    if "reward" in task:
        text = str(task["reward"])
    elif isinstance(task.get("goal"), dict):
        goal = task["goal"]
        text = f"goal {goal.get('feature')} → {json.dumps(goal.get('target'))}"
    elif isinstance(task.get("waypoints"), list):
        text = f"{len(task['waypoints'])} waypoints: " + "; ".join(
            task_summary(w, 40) for w in task["waypoints"]
        )
    else:
        text = json.dumps(task)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def with_query(request: Request, **changes: Any) -> str:
    """This page's URL with query parameters replaced (None removes one)."""
    params = dict(request.query_params)
    for k, v in changes.items():
        if v is None or v == "":
            params.pop(k, None)
        else:
            params[k] = str(v)
    query = urlencode(params)
    return request.url.path + (f"?{query}" if query else "")


@lru_cache(maxsize=1)
def environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("service.ui", "templates"),
        autoescape=jinja2.select_autoescape(["html"]),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(
        num=fmt_number,
        when=fmt_time,
        size=fmt_bytes,
        pretty=pretty_json,
        summary=task_summary,
        short=lambda d, n=12: (str(d)[:n] + "…") if d else "—",
    )
    env.globals["version"] = __version__
    return env


def render(
    request: Request, template: str, status_code: int = 200, /, **context: Any
) -> HTMLResponse:
    settings = service_state(request).settings
    html = (
        environment()
        .get_template(template)
        .render(
            request=request,
            auth_enabled=settings.auth_enabled,
            protect_select=settings.protect_select,
            with_query=lambda **kw: with_query(request, **kw),
            **context,
        )
    )
    return HTMLResponse(html, status_code=status_code, headers=PAGE_HEADERS)


class PageRoute(APIRoute):
    """A page's errors as an HTML page (status kept), not the API's JSON error body."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def page_handler(request: Request) -> Response:
            try:
                return await handler(request)
            except ServiceError as e:
                return render(
                    request, "error.html", e.status_code, status=e.status_code, message=e.message
                )
            except RequestValidationError as e:
                errors = e.errors()
                first = errors[0] if errors else {}
                where = ".".join(str(p) for p in first.get("loc", ()))
                message = f"{where}: {first.get('msg', 'invalid request')}"
                return render(request, "error.html", 422, status=422, message=message)

        return page_handler


# --- forms ------------------------------------------------------------------------------------


async def read_form(request: Request) -> dict[str, str]:
    """An ``application/x-www-form-urlencoded`` body (the only kind the pages send)."""
    raw = await request.body()
    if len(raw) > MAX_FORM_BYTES:
        raise ServiceError("the form is too large", code="payload_too_large", status_code=413)
    return dict(parse_qsl(raw.decode("utf-8", errors="replace"), keep_blank_values=True))


def check_form_token(request: Request, form: dict[str, str]) -> None:
    """Writes from a page need a token when the server has any: the form's ``token`` field
    or an ``Authorization: Bearer`` header (401 otherwise)."""
    tokens = service_state(request).settings.tokens
    if not tokens:
        return
    presented = form.get("token", "")
    header = request.headers.get("authorization", "")
    if not presented and header.lower().startswith("bearer "):
        presented = header[7:]
    if not presented or not token_ok(tokens, presented):
        raise Unauthorized("a valid token is required for this action")
