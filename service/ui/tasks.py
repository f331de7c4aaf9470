""" "Try a task": the library page's form, answered by the same service function as
``POST /select`` (``service.selection.run_selection``, under the same admission gate), then the
selection's page. A spec error comes back on the library page with its message and its span
underlined in the text the user typed."""

from __future__ import annotations

import json
import logging
from typing import Annotated, Any

import anyio
from fastapi import APIRouter, Path, Request, Response
from fastapi.responses import RedirectResponse
from pydantic import ValidationError

from service import registry, selection
from service.admission import run_admitted
from service.errors import Invalid, ServiceError
from service.schemas import SelectRequest
from service.state import ServiceState
from service.ui import spans, views
from service.ui.render import PageRoute, check_form_token, read_form, render, service_state

log = logging.getLogger(__name__)

router = APIRouter(prefix="/ui", route_class=PageRoute, include_in_schema=False)

Name = Annotated[str, Path(max_length=200)]


class FormError(Exception):
    def __init__(self, message: str, code: str, status: int = 422, detail: Any = None) -> None:
        super().__init__(message)
        self.message, self.code, self.status, self.detail = message, code, status, detail


def build_request(name: str, form: dict[str, str]) -> tuple[SelectRequest, spans.SpecText]:
    """The ``/select`` body the form describes (FormError naming what is wrong)."""
    ref = form.get("ref", "").strip() or name
    try:
        if registry.parse_ref(ref).name != name:
            raise FormError(f"{ref!r} is not a version of library {name!r}", "invalid_reference")
    except Invalid as e:
        raise FormError(e.message, e.code) from None
    text = form.get("spec", "")
    try:
        parsed = spans.parse_spec_text(text)
    except json.JSONDecodeError as e:
        raise FormError(
            f"the task is not valid JSON: {e.msg} (line {e.lineno}, column {e.colno})",
            "invalid_json",
            detail={"span": [e.pos, e.pos + 1], "raw": True},
        ) from None
    body: dict[str, Any] = {"library": ref, "task": parsed.task}
    if form.get("method"):
        body["method"] = form["method"]
    if form.get("metric"):
        body["metric"] = form["metric"]
    if form.get("seed", "").strip():
        body["seed"] = form["seed"].strip()
    try:
        return SelectRequest.model_validate(body), parsed
    except ValidationError as e:
        first = e.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        raise FormError(f"{where}: {first.get('msg')}", "validation_error") from None


def _marked_form(
    form: dict[str, str], err: FormError, parsed: spans.SpecText | None
) -> views.TryForm:
    text = form.get("spec", "")
    out = views.TryForm(
        ref=form.get("ref", ""),
        spec=text,
        method=form.get("method", "cem"),
        metric=form.get("metric", ""),
        seed=form.get("seed", "0"),
        error=err.message,
        code=err.code,
    )
    detail = err.detail if isinstance(err.detail, dict) else {}
    span = detail.get("span")
    if detail.get("raw") and span is not None:
        start = min(int(span[0]), len(text))
        out.marked = spans.split_at(text, (start, min(start + 1, len(text))))
        return out
    if parsed is None:
        return out
    location = detail.get("location")
    out.marked = spans.split_at(text, spans.error_span(text, parsed.bare, location, span))
    expression = _expression_at(parsed.task, location)
    if out.marked is None and expression is not None and span is not None:
        out.expression = spans.split_at(expression, (int(span[0]), int(span[1])))
    return out


def _expression_at(task: Any, location: str | None) -> str | None:
    """The string at ``location`` (``"waypoints[1].reward"``) in ``task``, if it is one."""
    if not location:
        return None
    node: Any = task
    for part in location.replace("[", ".[").split("."):
        if not part:
            continue
        try:
            node = node[int(part[1:-1])] if part.startswith("[") else node[part]
        except (KeyError, IndexError, TypeError, ValueError):
            return None
    return node if isinstance(node, str) else None


def _library_page(
    state: ServiceState, request: Request, name: str, form: views.TryForm, status: int
) -> Response:
    with state.sessions() as session:
        context = views.library_context(session, name, None, form)
    return render(request, "library.html", status, **context)


@router.post("/libraries/{name}/try", response_class=Response)
async def try_task(request: Request, name: Name) -> Response:
    state = service_state(request)
    form = await read_form(request)
    parsed: spans.SpecText | None = None
    try:
        if state.settings.protect_select:
            try:
                check_form_token(request, form)
            except ServiceError as e:
                raise FormError(e.message, e.code, e.status_code) from None
        body, parsed = build_request(name, form)
        try:
            read = await run_admitted(
                state.admission, request, "selection", selection.run_selection, state, body
            )
        except ServiceError as e:
            raise FormError(e.message, e.code, e.status_code, e.detail) from None
    except FormError as err:
        log.info("try a task on %s: %s (%s)", name, err.code, err.message)
        page = _marked_form(form, err, parsed)
        return await anyio.to_thread.run_sync(_library_page, state, request, name, page, err.status)
    return RedirectResponse(f"/ui/selections/{read.id}", status_code=303)
