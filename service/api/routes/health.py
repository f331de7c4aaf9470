"""Liveness, readiness and Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from sqlalchemy import text

from service.api.deps import StateDep
from service.api.routes import non_json
from service.db.migrate import migration_state
from service.schemas import HealthRead, ReadyRead
from trainer import __version__

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=HealthRead, summary="The process is up")
def healthz() -> HealthRead:
    return HealthRead(status="ok", version=__version__)


@router.get(
    "/readyz",
    response_model=ReadyRead,
    summary="DB reachable and migrations current",
    responses={503: {"model": ReadyRead, "description": "Not ready"}},
)
def readyz(state: StateDep) -> Response:
    checks: dict[str, str] = {}
    try:
        with state.engine.connect() as conn:
            conn.execute(text("SELECT 1"))
        checks["database"] = "ok"
        mig = migration_state(state.engine)
        checks["migrations"] = "ok" if mig.is_current else f"not current: {mig.describe()}"
    except Exception as e:  # noqa: BLE001 - any failure means "not ready"
        checks.setdefault("database", f"unreachable: {type(e).__name__}")
        checks.setdefault("migrations", "unknown")
    ok = all(v == "ok" for v in checks.values())
    body = ReadyRead(status="ready" if ok else "not_ready", checks=checks)
    return JSONResponse(body.model_dump(), status_code=200 if ok else 503)


@router.get(
    "/metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses=non_json("text/plain", "Prometheus text"),
)
def metrics(state: StateDep) -> Response:
    return Response(generate_latest(state.metrics.registry), media_type=CONTENT_TYPE_LATEST)
