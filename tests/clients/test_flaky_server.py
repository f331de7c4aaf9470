"""The SDK against a real, deliberately flaky HTTP server on 127.0.0.1 (real sockets, real
sleeps): Retry-After is waited out, retried job submissions keep their key, slow answers
time out, a closed port is a connection error."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest
import skillmatch_client as sm

JOB = {"id": "job-1", "kind": "pretrain", "status": "queued", "params": {}}


class Flaky:
    """Per path: a script of (status, headers, body, delay_s); the last entry repeats."""

    def __init__(self) -> None:
        self.scripts: dict[str, list[tuple[int, dict[str, str], Any, float]]] = {}
        self.seen: list[tuple[float, str, str, dict[str, str], bytes]] = []
        self.lock = threading.Lock()

    def answer(
        self, method: str, path: str, headers: dict[str, str], body: bytes
    ) -> tuple[int, dict[str, str], Any, float]:
        with self.lock:
            self.seen.append((time.monotonic(), method, path, headers, body))
            n = sum(1 for s in self.seen if s[2] == path)
            script = self.scripts[path]
            return script[min(n, len(script)) - 1]


@pytest.fixture()
def flaky() -> Iterator[tuple[Flaky, str]]:
    state = Flaky()

    class H(BaseHTTPRequestHandler):
        def _do(self) -> None:
            length = int(self.headers.get("content-length") or 0)
            body = self.rfile.read(length) if length else b""
            status, headers, payload, delay = state.answer(
                self.command,
                self.path.split("?")[0],
                {k.lower(): v for k, v in self.headers.items()},
                body,
            )
            if delay:
                time.sleep(delay)
            data = json.dumps(payload).encode()
            try:
                self.send_response(status)
                for k, v in headers.items():
                    self.send_header(k, v)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)
            except (BrokenPipeError, ConnectionResetError):
                pass

        do_GET = do_POST = _do

        def log_message(self, *args: Any) -> None:
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), H)
    server.daemon_threads = True
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield state, f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def unavailable(retry_after: str | None = None) -> tuple[int, dict[str, str], Any, float]:
    headers = {"Retry-After": retry_after} if retry_after is not None else {}
    return (
        503,
        headers,
        {"error": {"code": "not_ready", "message": "warming up", "detail": None}},
        0.0,
    )


def test_503_and_429_retry_after_is_waited_out(flaky: tuple[Flaky, str]) -> None:
    state, url = flaky
    state.scripts["/jobs"] = [
        unavailable("0.4"),
        (
            429,
            {"Retry-After": "0.3"},
            {"error": {"code": "too_many_requests", "message": "slow down", "detail": None}},
            0,
        ),
        (202, {}, JOB, 0.0),
    ]
    with sm.Client(url, max_retries=3) as client:
        job = client.jobs.create("pretrain", {"steps": 10})
    assert job.id == "job-1"
    times = [s[0] for s in state.seen]
    gaps = [b - a for a, b in zip(times, times[1:], strict=False)]
    assert len(times) == 3 and 0.38 <= gaps[0] < 1.5 and 0.28 <= gaps[1] < 1.5, gaps
    keys = {s[3]["idempotency-key"] for s in state.seen}
    assert len(keys) == 1, "the retried submission must carry the same Idempotency-Key"
    assert all(
        json.loads(s[4]) == {"kind": "pretrain", "params": {"steps": 10}} for s in state.seen
    )


def test_422_is_not_retried(flaky: tuple[Flaky, str]) -> None:
    state, url = flaky
    detail = {
        "code": "syntax",
        "message": "unexpected ')' (at position 4)",
        "span": [4, 5],
        "location": "reward",
    }
    state.scripts["/select"] = [
        (
            422,
            {},
            {"error": {"code": "spec_error", "message": detail["message"], "detail": detail}},
            0.0,
        )
    ]
    with sm.Client(url, max_retries=3) as client, pytest.raises(sm.SpecError) as ei:
        client.select(library="lib", task="-pos)")
    assert len(state.seen) == 1 and ei.value.span == (4, 5)


def test_slow_answer_raises_api_timeout_error(flaky: tuple[Flaky, str]) -> None:
    state, url = flaky
    state.scripts["/jobs/job-1"] = [(200, {}, JOB, 1.5)]
    with sm.Client(url, max_retries=1) as client, pytest.raises(sm.APITimeoutError):
        client.jobs.get("job-1", timeout=0.2)
    # One retry, both timed out: the 1.5 s answer never arrived (APITimeoutError above).
    assert len([s for s in state.seen if s[2] == "/jobs/job-1"]) == 2


def test_async_client_timeout_and_retry(flaky: tuple[Flaky, str]) -> None:
    state, url = flaky
    state.scripts["/jobs/job-1"] = [unavailable("0.2"), (200, {}, JOB, 0.0)]
    state.scripts["/jobs/slow"] = [(200, {}, JOB, 1.0)]

    async def main() -> None:
        async with sm.AsyncClient(url, max_retries=2) as client:
            assert (await client.jobs.get("job-1")).id == "job-1"
            with pytest.raises(sm.APITimeoutError):
                await client.with_options(max_retries=0).jobs.get("slow", timeout=0.2)

    asyncio.run(main())


def test_closed_port_is_a_connection_error() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with sm.Client(f"http://127.0.0.1:{port}", max_retries=1) as client:
        client._sleep = lambda _s: None
        with pytest.raises(sm.APIConnectionError) as ei:
            client.health()
    assert not isinstance(ei.value, sm.APITimeoutError)
