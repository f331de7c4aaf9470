"""Pure-ASGI middleware: request body cap (413) and Prometheus request metrics."""

from __future__ import annotations

import re
import time
from dataclasses import dataclass
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.errors import error_response
from service.metrics import Metrics


@dataclass(eq=False)
class _HTTPMiddleware:
    """Pure ASGI: ``handle`` sees the HTTP requests; other scopes (lifespan, websocket) go
    straight to the app."""

    app: ASGIApp

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            await self.handle(scope, receive, send)
        else:
            await self.app(scope, receive, send)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        raise NotImplementedError


_UPLOAD_PATH = re.compile(r"^/libraries/[^/]+/versions/?$")


def _is_upload(scope: Scope, headers: dict[bytes, bytes]) -> bool:
    """A POST of a library archive (any body but JSON) to ``/libraries/{name}/versions``."""
    if scope.get("method") != "POST" or not _UPLOAD_PATH.match(scope.get("path", "")):
        return False
    media = headers.get(b"content-type", b"").split(b";")[0].strip().lower()
    return media != b"application/json"


@dataclass(eq=False)
class BodyLimitMiddleware(_HTTPMiddleware):
    """Reject bodies over ``max_bytes`` with 413: by Content-Length before reading, and by
    counting the bytes actually received (chunked or lying clients), before the app runs."""

    max_bytes: int

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        headers = dict(scope.get("headers") or [])
        if _is_upload(scope, headers):
            # A library archive: streamed to disk by its route under its own cap
            # (SKILLMATCH_MAX_UPLOAD_BYTES, service.intake), never held in memory here.
            await self.app(scope, receive, send)
            return
        length = headers.get(b"content-length")
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                await error_response(400, "bad_request", "invalid Content-Length header")(
                    scope, receive, send
                )
                return
            if declared > self.max_bytes:
                await self._too_large(scope, receive, send)
                return
        chunks: list[bytes] = []
        total = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            body = message.get("body", b"")
            total += len(body)
            if total > self.max_bytes:
                await self._too_large(scope, receive, send)
                return
            chunks.append(body)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _too_large(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = error_response(
            413,
            "payload_too_large",
            f"the request body exceeds the limit of {self.max_bytes} bytes",
            {"max_bytes": self.max_bytes},
            headers={"Connection": "close"},
        )
        await response(scope, receive, send)


@dataclass(eq=False)
class MetricsMiddleware(_HTTPMiddleware):
    """Requests in flight, and per route and status: counts and latencies."""

    metrics: Metrics

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        status = 500
        t0 = time.perf_counter()

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        self.metrics.in_flight.inc()
        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            self.metrics.in_flight.dec()
            route: Any = scope.get("route")
            path = getattr(route, "path", None) or "<unmatched>"
            method = scope.get("method", "")
            self.metrics.requests.labels(method, path, str(status)).inc()
            self.metrics.latency.labels(method, path).observe(time.perf_counter() - t0)
