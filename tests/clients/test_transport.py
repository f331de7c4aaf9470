"""The SDK over a mock transport: retries, backoff, Retry-After, idempotency, errors, pages."""

from __future__ import annotations

import asyncio
import email.utils
import json
import time
from collections.abc import Callable
from typing import Any

import httpx
import pytest
import skillmatch_client as sm
from skillmatch_client._base import parse_retry_after

Handler = Callable[[httpx.Request], httpx.Response]

SELECTION = {
    "id": "sel-1",
    "created_at": "2026-01-01T00:00:00Z",
    "library": {"name": "lib", "version": 1, "digest": "d" * 64, "ref": "lib@1"},
    "task": {"reward": "-dist(pos, [1, 2])"},
    "spec_hash": "h" * 64,
    "method": "cem",
    "metric": "epic",
    "variant": None,
    "seed": 0,
    "sampling": {},
    "budget": {},
    "skill": [0.1, 0.2],
    "skills": None,
    "epic_loss": 0.12,
    "candidates_scored": 5000,
    "env_samples": 0,
    "elapsed_ms": 3.0,
    "landscape_url": "/selections/sel-1/landscape.png",
}
JOB = {"id": "job-1", "kind": "pretrain", "status": "queued", "params": {}, "attempt": 0}


def err(
    status: int,
    code: str,
    message: str = "boom",
    detail: Any = None,
    headers: dict[str, str] | None = None,
) -> httpx.Response:
    return httpx.Response(
        status,
        headers=headers,
        json={"error": {"code": code, "message": message, "detail": detail}},
    )


class Recorder:
    """A scripted mock server: answers in order (the last one repeats), records requests."""

    def __init__(self, *answers: httpx.Response | Exception) -> None:
        self.answers = list(answers)
        self.requests: list[httpx.Request] = []

    def __call__(self, request: httpx.Request) -> httpx.Response:
        self.requests.append(request)
        a = self.answers[min(len(self.requests), len(self.answers)) - 1]
        if isinstance(a, Exception):
            raise a
        return a


#: How every mock client is made: ``sm.Client(**MOCK, http_client=...)``.
MOCK: dict[str, Any] = {"base_url": "http://sm.test", "token": "tok"}


def make(handler: Handler, **kw: Any) -> tuple[sm.Client, list[float]]:
    """A client of the mock server ``handler``, and the sleeps of its retries (it sleeps none)."""
    sleeps: list[float] = []
    c = sm.Client(**MOCK, http_client=httpx.Client(transport=httpx.MockTransport(handler)), **kw)
    c._sleep = sleeps.append
    return c, sleeps


def amake(handler: Handler, **kw: Any) -> tuple[sm.AsyncClient, list[float]]:
    """:func:`make`'s async twin."""
    sleeps: list[float] = []

    async def sleep(s: float) -> None:
        sleeps.append(s)

    http = httpx.AsyncClient(transport=httpx.MockTransport(handler))
    c = sm.AsyncClient(**MOCK, http_client=http, **kw)
    c._sleep = sleep
    return c, sleeps


# --- retries and backoff -------------------------------------------------------------------


def test_retries_503_then_succeeds_with_exponential_jittered_backoff() -> None:
    rec = Recorder(
        err(503, "not_ready"),
        err(503, "not_ready"),
        err(502, "bad_gateway"),
        httpx.Response(200, json=SELECTION),
    )
    c, sleeps = make(rec, max_retries=3)
    sel = c.select(library="lib", task={"reward": "-dist(pos, [1, 2])"})
    assert sel.skill == [0.1, 0.2] and len(rec.requests) == 4
    # base 0.5 s doubling, jitter takes off at most 25 %
    for i, s in enumerate(sleeps):
        base = 0.5 * 2**i
        assert 0.75 * base <= s <= base, sleeps
    assert [r.headers.get("x-skillmatch-retry-count") for r in rec.requests] == [
        None,
        "1",
        "2",
        "3",
    ]


def test_backoff_is_capped_and_jittered() -> None:
    c = sm.Client("http://sm.test")
    delays = [c._retry_delay(n, None) for n in range(12)]
    assert all(
        0.75 * min(0.5 * 2**n, 8.0) <= d <= min(0.5 * 2**n, 8.0) for n, d in enumerate(delays)
    )
    assert len({round(c._retry_delay(3, None), 6) for _ in range(20)}) > 1  # jitter


def test_429_honours_retry_after_seconds() -> None:
    rec = Recorder(
        err(429, "too_many_requests", headers={"Retry-After": "2.5"}),
        err(429, "too_many_requests", headers={"Retry-After": "0"}),
        httpx.Response(200, json=SELECTION),
    )
    c, sleeps = make(rec)
    c.select(library="lib", task="-dist(pos, [1, 2])")
    assert sleeps == [2.5, 0.0] and len(rec.requests) == 3


def test_retry_after_http_date_and_ms_and_absurd_values() -> None:
    soon = email.utils.formatdate(time.time() + 3, usegmt=True)
    assert 1.5 <= (parse_retry_after(httpx.Headers({"Retry-After": soon})) or 0) <= 3.5
    assert parse_retry_after(httpx.Headers({"Retry-After-Ms": "250"})) == 0.25
    assert parse_retry_after(httpx.Headers({"Retry-After": "soon"})) is None
    # a Retry-After over 60 s is not obeyed blindly: exponential backoff instead
    rec = Recorder(
        err(503, "x", headers={"Retry-After": "3600"}), httpx.Response(200, json=SELECTION)
    )
    c, sleeps = make(rec)
    c.select(library="lib", task="x")
    assert len(sleeps) == 1 and 0.375 <= sleeps[0] <= 0.5


def test_retries_exhausted_raise_the_last_status_error() -> None:
    rec = Recorder(
        err(503, "not_ready", "database unreachable", headers={"X-Request-Id": "req-42"})
    )
    c, sleeps = make(rec, max_retries=2)
    with pytest.raises(sm.InternalServerError) as ei:
        c.libraries.get("lib")
    e = ei.value
    assert len(rec.requests) == 3 and len(sleeps) == 2
    assert e.status_code == 503 and e.code == "not_ready" and e.request_id == "req-42"
    assert e.message == "database unreachable" and e.body["error"]["code"] == "not_ready"
    assert str(e) == "503 not_ready: database unreachable [request req-42]"


@pytest.mark.parametrize("status", [400, 401, 403, 404, 413, 422])
def test_no_retry_on_client_errors(status: int) -> None:
    rec = Recorder(err(status, "nope"), httpx.Response(200, json=SELECTION))
    c, sleeps = make(rec, max_retries=5)
    with pytest.raises(sm.APIStatusError) as ei:
        c.select(library="lib", task="x")
    assert ei.value.status_code == status
    assert len(rec.requests) == 1 and sleeps == []


def test_retry_on_408_and_transient_409_not_on_artifact_corrupted() -> None:
    rec = Recorder(
        err(408, "timeout"),
        err(409, "conflict", "alias being changed"),
        httpx.Response(200, json={"library": "lib", "alias": "a", "version": 1, "ref": "lib@1"}),
    )
    c, sleeps = make(rec)
    assert c.libraries.set_alias("lib", "a", 1).version == 1 and len(sleeps) == 2
    rec = Recorder(err(409, "artifact_corrupted"), httpx.Response(200, json={}))
    c, sleeps = make(rec)
    with pytest.raises(sm.ConflictError) as ei:
        c.libraries.verify("lib", 1)
    assert ei.value.code == "artifact_corrupted" and len(rec.requests) == 1


def test_x_should_retry_header_overrides() -> None:
    rec = Recorder(
        err(400, "x", headers={"x-should-retry": "true"}),
        err(503, "y", headers={"x-should-retry": "false"}),
    )
    c, _ = make(rec)
    with pytest.raises(sm.InternalServerError):
        c.libraries.get("lib")
    assert len(rec.requests) == 2


def test_max_retries_zero_and_with_options() -> None:
    rec = Recorder(err(503, "x"))
    c, sleeps = make(rec, max_retries=0)
    with pytest.raises(sm.InternalServerError):
        c.libraries.get("lib")
    assert len(rec.requests) == 1
    c2 = c.with_options(max_retries=1, timeout=3.0)
    with pytest.raises(sm.InternalServerError):
        c2.libraries.get("lib")
    assert len(rec.requests) == 3 and c.max_retries == 0
    assert rec.requests[-1].extensions["timeout"]["read"] == 3.0
    c2.close()  # shares the pool: closing the copy leaves the original open
    with pytest.raises(sm.InternalServerError):
        c.libraries.get("lib")


# --- connection errors and timeouts --------------------------------------------------------


def test_connection_errors_are_retried_then_raise_api_connection_error() -> None:
    rec = Recorder(
        httpx.ConnectError("refused"),
        httpx.RemoteProtocolError("reset"),
        httpx.Response(200, json=JOB),
    )
    c, sleeps = make(rec)
    assert c.jobs.get("job-1").id == "job-1" and len(sleeps) == 2
    rec = Recorder(httpx.ConnectError("refused"))
    c, sleeps = make(rec, max_retries=1)
    with pytest.raises(sm.APIConnectionError) as ei:
        c.jobs.get("job-1")
    assert not isinstance(ei.value, sm.APITimeoutError) and len(rec.requests) == 2
    assert ei.value.request is not None and ei.value.request.url.path == "/jobs/job-1"


def test_timeouts_raise_api_timeout_error_after_retries() -> None:
    rec = Recorder(httpx.ReadTimeout("slow"))
    c, sleeps = make(rec, max_retries=2)
    with pytest.raises(sm.APITimeoutError) as ei:
        c.select(library="lib", task="x", timeout=0.5)
    assert isinstance(ei.value, sm.APIConnectionError) and isinstance(ei.value, sm.SkillmatchError)
    assert len(rec.requests) == 3 and len(sleeps) == 2
    assert rec.requests[0].extensions["timeout"] == {
        "connect": 0.5,
        "read": 0.5,
        "write": 0.5,
        "pool": 0.5,
    }


def test_per_call_timeout_and_client_default_timeout() -> None:
    rec = Recorder(httpx.Response(200, json=JOB))
    c, _ = make(rec, timeout=httpx.Timeout(7.0, connect=1.0))
    c.jobs.get("j")
    c.jobs.get("j", timeout=None)
    assert rec.requests[0].extensions["timeout"]["read"] == 7.0
    assert rec.requests[0].extensions["timeout"]["connect"] == 1.0
    assert rec.requests[1].extensions["timeout"]["read"] is None
    # a custom httpx client's own timeout is the default when none is passed
    custom = httpx.Client(transport=httpx.MockTransport(rec), timeout=11.0)
    sm.Client("http://sm.test", http_client=custom).jobs.get("j")
    assert rec.requests[2].extensions["timeout"]["read"] == 11.0


# --- idempotency ---------------------------------------------------------------------------


def test_job_creation_reuses_one_idempotency_key_across_retries() -> None:
    rec = Recorder(
        httpx.ConnectError("refused"),
        err(503, "x"),
        httpx.ReadTimeout("slow"),
        httpx.Response(202, json=JOB),
    )
    c, sleeps = make(rec, max_retries=3)
    job = c.jobs.create("pretrain", {"steps": 100})
    assert job.status == "queued" and len(rec.requests) == 4
    keys = {r.headers["idempotency-key"] for r in rec.requests}
    assert len(keys) == 1 and next(iter(keys)).startswith("skm-")
    assert all(
        json.loads(r.content) == {"kind": "pretrain", "params": {"steps": 100}}
        for r in rec.requests
    )
    # a second submission is a new job: a new key; an explicit key is sent as given
    c.jobs.create("pretrain", {"steps": 100})
    c.jobs.create("pretrain", idempotency_key="mine-1", max_attempts=2)
    assert rec.requests[4].headers["idempotency-key"] not in keys
    assert rec.requests[5].headers["idempotency-key"] == "mine-1"
    assert json.loads(rec.requests[5].content)["max_attempts"] == 2


def test_async_idempotency_key_and_retry_after() -> None:
    rec = Recorder(
        err(429, "slow down", headers={"Retry-After": "1"}),
        err(503, "x", headers={"Retry-After": "0.25"}),
        httpx.Response(202, json=JOB),
    )

    async def main() -> tuple[sm.Job, list[float]]:
        c, sleeps = amake(rec)
        async with c:
            return await c.jobs.create("pretrain"), sleeps

    job, sleeps = asyncio.run(main())
    assert job.id == "job-1" and sleeps == [1.0, 0.25]
    assert len({r.headers["idempotency-key"] for r in rec.requests}) == 1


# --- errors --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("status", "cls"),
    [
        (400, sm.BadRequestError),
        (401, sm.AuthenticationError),
        (403, sm.PermissionDeniedError),
        (404, sm.NotFoundError),
        (409, sm.ConflictError),
        (413, sm.PayloadTooLargeError),
        (422, sm.UnprocessableEntityError),
        (429, sm.RateLimitError),
        (500, sm.InternalServerError),
        (503, sm.InternalServerError),
        (418, sm.APIStatusError),
    ],
)
def test_error_class_by_status(status: int, cls: type[sm.APIStatusError]) -> None:
    c, _ = make(Recorder(err(status, "c", "msg", {"k": 1})), max_retries=0)
    with pytest.raises(cls) as ei:
        c.libraries.get("lib")
    assert type(ei.value) is cls
    assert ei.value.status_code == status and ei.value.detail == {"k": 1}
    assert ei.value.response.status_code == status and ei.value.code == "c"


def test_non_json_error_body() -> None:
    c, _ = make(Recorder(httpx.Response(502, text="upstream down")), max_retries=0)
    with pytest.raises(sm.InternalServerError) as ei:
        c.libraries.get("lib")
    assert ei.value.body == "upstream down" and ei.value.message == "upstream down"
    assert ei.value.code is None


def test_spec_error_exposes_message_and_span() -> None:
    detail = {
        "code": "unknown_name",
        "message": "unknown feature 'poss' (at position 6)",
        "span": [6, 10],
        "location": "reward",
    }
    c, _ = make(Recorder(err(422, "spec_error", detail["message"], detail)))
    src = "-dist(poss, [1, 2])"
    with pytest.raises(sm.SpecError) as ei:
        c.select(library="lib", task={"reward": src})
    e = ei.value
    assert isinstance(e, sm.UnprocessableEntityError)
    assert e.span == (6, 10) and e.location == "reward" and e.spec_code == "unknown_name"
    assert e.message == "unknown feature 'poss' (at position 6)"
    assert src[e.span[0] : e.span[1]] == "poss"
    assert e.render(src).splitlines()[-1] == "        ^^^^"


def test_response_validation_error() -> None:
    c, _ = make(Recorder(httpx.Response(200, json={"unexpected": True})))
    with pytest.raises(sm.APIResponseValidationError):
        c.jobs.get("j")


# --- requests: config, auth, paths, bodies -------------------------------------------------


def test_env_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SKILLMATCH_URL", "http://envhost:9999/")
    monkeypatch.setenv("SKILLMATCH_TOKEN", "envtok")
    c = sm.Client()
    assert c.base_url == "http://envhost:9999" and c.token == "envtok"
    assert "envtok" not in repr(c)
    assert sm.Client("http://other", token="t").base_url == "http://other"
    monkeypatch.delenv("SKILLMATCH_URL")
    monkeypatch.delenv("SKILLMATCH_TOKEN")
    c = sm.Client()
    assert c.base_url == "http://127.0.0.1:8000" and c.token is None
    with pytest.raises(ValueError):
        sm.Client(max_retries=-1)


def test_request_shape_auth_paths_and_builders() -> None:
    rec = Recorder(httpx.Response(200, json=SELECTION))
    c, _ = make(rec, default_headers={"X-Team": "a"})
    c.select(
        library="lib:stable",
        method="random",
        seed=3,
        budget={"n_candidates": 10},
        task=sm.Waypoints(
            [
                (sm.Goal(feature="pos", target=[50, 0]), 100),
                sm.Segment(sm.Reward("-dist(pos, [0, 9])"), steps=20),
            ]
        ),
    )
    r = rec.requests[0]
    assert r.method == "POST" and r.url == "http://sm.test/select"
    assert r.headers["authorization"] == "Bearer tok" and r.headers["x-team"] == "a"
    assert r.headers["user-agent"].startswith("skillmatch-client/")
    assert json.loads(r.content) == {
        "library": "lib:stable",
        "method": "random",
        "seed": 3,
        "budget": {"n_candidates": 10},
        "task": {
            "waypoints": [
                {"goal": {"feature": "pos", "target": [50.0, 0.0]}, "steps": 100},
                {"reward": "-dist(pos, [0, 9])", "steps": 20},
            ]
        },
    }
    c.selections.get("a/b")  # a name cannot escape its path segment
    assert rec.requests[1].url.raw_path == b"/selections/a%2Fb"


def test_base_url_with_path_prefix() -> None:
    rec = Recorder(httpx.Response(200, json=JOB))
    c = sm.Client(
        "http://sm.test/api/", http_client=httpx.Client(transport=httpx.MockTransport(rec))
    )
    c.jobs.cancel("j1")
    assert str(rec.requests[0].url) == "http://sm.test/api/jobs/j1/cancel"


# --- pagination ----------------------------------------------------------------------------


def _library(name: str) -> dict[str, Any]:
    return {
        "name": name,
        "description": "",
        "latest_version": 1,
        "version_count": 1,
        "aliases": {},
        "created_at": "2026-01-01T00:00:00Z",
        "updated_at": "2026-01-01T00:00:00Z",
    }


def _paged(request: httpx.Request) -> httpx.Response:
    pages = {None: (["a", "b"], "c1"), "c1": (["c", "d"], "c2"), "c2": (["e"], None)}
    items, nxt = pages[request.url.params.get("cursor")]
    return httpx.Response(200, json={"items": [_library(n) for n in items], "next_cursor": nxt})


def test_lists_auto_paginate() -> None:
    seen: list[httpx.Request] = []

    def handler(r: httpx.Request) -> httpx.Response:
        seen.append(r)
        return _paged(r)

    c, _ = make(handler)
    page = c.libraries.list(limit=2)
    assert [x.name for x in page.items] == ["a", "b"] and page.has_next_page()
    assert len(seen) == 1
    assert [x.name for x in page] == ["a", "b", "c", "d", "e"]
    assert len(seen) == 3 and all(r.url.params["limit"] == "2" for r in seen)
    assert [len(p.items) for p in c.libraries.list(limit=2).iter_pages()] == [2, 2, 1]
    last = c.libraries.list().get_next_page().get_next_page()
    assert not last.has_next_page()
    with pytest.raises(RuntimeError):
        last.get_next_page()


def test_async_lists_auto_paginate() -> None:
    async def main() -> tuple[list[str], list[str]]:
        c, _ = amake(_paged)
        async with c:
            first = await c.libraries.list(limit=2)
            names = [x.name async for x in c.libraries.list(limit=2)]
            return [x.name for x in first.items], names

    first, names = asyncio.run(main())
    assert first == ["a", "b"] and names == ["a", "b", "c", "d", "e"]


# --- jobs.wait -----------------------------------------------------------------------------


def _job(status: str, step: int, total: int = 100) -> httpx.Response:
    return httpx.Response(
        200, json={**JOB, "status": status, "progress": {"step": step, "total": total}}
    )


def test_wait_polls_until_terminal_and_reports_progress(capsys: pytest.CaptureFixture[str]) -> None:
    rec = Recorder(
        _job("queued", 0), _job("running", 40), _job("running", 80), _job("succeeded", 100)
    )
    c, sleeps = make(rec)
    seen: list[str] = []
    job = c.jobs.wait("job-1", poll_interval=0.2, progress=lambda j: seen.append(j.status))
    assert job.status == "succeeded" and job.done and sleeps == [0.2, 0.2, 0.2]
    assert seen == ["queued", "running", "running", "succeeded"]


@pytest.mark.parametrize("prefer_tqdm", [True, False])
def test_wait_progress_bar(prefer_tqdm: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from skillmatch_client import _progress

    if not prefer_tqdm:  # the no-tqdm fallback
        monkeypatch.setitem(__import__("sys").modules, "tqdm", None)
    rec = Recorder(_job("running", 0), _job("running", 50), _job("succeeded", 100))
    c, _ = make(rec)
    buf = io.StringIO()
    job = c.jobs.wait("job-1", progress=True, file=buf)
    assert job.status == "succeeded"
    out = buf.getvalue()
    assert "100" in out and "succeeded" in out
    bar = _progress.make_bar("x", io.StringIO())
    assert isinstance(bar, _progress.TqdmBar if prefer_tqdm else _progress.PlainBar)


def test_wait_timeout_raises_and_keeps_the_job() -> None:
    rec = Recorder(_job("running", 10))
    c = sm.Client("http://sm.test", http_client=httpx.Client(transport=httpx.MockTransport(rec)))
    t0 = time.monotonic()
    with pytest.raises(sm.WaitTimeoutError) as ei:
        c.jobs.wait("job-1", timeout=0.3, poll_interval=0.1)
    assert time.monotonic() - t0 >= 0.25  # it waited out its timeout (no upper bound: timing)
    assert isinstance(ei.value, TimeoutError) and ei.value.job.status == "running"


def test_async_wait() -> None:
    rec = Recorder(_job("running", 10), _job("canceled", 10))

    async def main() -> sm.Job:
        c, _ = amake(rec)
        async with c:
            return await c.jobs.wait("job-1", poll_interval=0.01)

    assert asyncio.run(main()).status == "canceled"


# --- the public surface --------------------------------------------------------------------


def _public_methods() -> list[tuple[str, Callable[..., Any]]]:
    from skillmatch_client import resources

    classes = [sm.Client, sm.AsyncClient] + [getattr(resources, n) for n in resources.__all__]
    return [
        (f"{cls.__name__}.{name}", fn)
        for cls in classes
        for name, fn in vars(cls).items()
        if callable(fn) and not name.startswith("_")
    ]


def test_public_methods_spell_out_their_parameters() -> None:
    import inspect

    for name, fn in _public_methods():
        kinds = {p.kind for p in inspect.signature(fn).parameters.values()}
        assert inspect.Parameter.VAR_KEYWORD not in kinds, name  # help() names every option
    from skillmatch_client.resources import Jobs

    params = inspect.signature(Jobs.wait).parameters
    assert params["poll_interval"].default == 1.0 and params["progress"].default is False
    assert inspect.signature(Jobs.list).parameters["limit"].default is None


def test_a_wrong_keyword_fails_at_the_call_even_for_generators() -> None:
    c, _ = make(Recorder(_job("running", 0)))
    with pytest.raises(TypeError, match="pollinterval"):
        c.jobs.follow("job-1", pollinterval=0.1)  # type: ignore[call-arg]
    a, _ = amake(Recorder(_job("running", 0)))
    with pytest.raises(TypeError, match="pollinterval"):
        a.jobs.follow("job-1", pollinterval=0.1)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        c.libraries.list(page_size=3)  # type: ignore[call-arg]


def test_sleep_is_per_client() -> None:
    c, sleeps = make(Recorder(err(503, "x"), httpx.Response(200, json={"status": "ok"})))
    assert sm.Client("http://sm.test")._sleep is time.sleep  # the copy above is patched only
    assert c.with_options(timeout=1.0)._sleep == sleeps.append  # a copy keeps the patch
    c.health()
    assert len(sleeps) == 1


def test_package_names_resolve_from_an_explicit_map() -> None:
    import skillmatch_client._exceptions as exceptions

    eager = [name for name in sm.__all__ if name not in sm._LAZY]
    assert all(name in vars(sm) for name in eager)  # imported with the package, not lazily
    errors = {
        n
        for n, v in vars(exceptions).items()
        if isinstance(v, type) and issubclass(v, exceptions.SkillmatchError)
    }
    assert errors <= set(eager)  # every exception class is exported
    for name in sm.__all__:
        assert getattr(sm, name) is not None
    with pytest.raises(AttributeError):
        sm.Selections  # noqa: B018 - not a top-level name, though it lives in a submodule
