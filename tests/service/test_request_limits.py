"""Bounded cost per request on a live server: the cost estimate (422), the horizon cap, the
deadline that stops the work (504), a client that goes away, and the bounded queue (429)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.service.support import (
    ROOT,
    Databases,
    LiveServer,
    assert_error,
    migrated,
    server_fixture,
)

GOAL = {"goal": {"feature": "pos", "target": [10.0, 20.0]}}
# Under the server's cost limit below, but minutes of work: only a stop can end it early.
HOG: dict[str, Any] = {
    "library": "planar-default",
    "task": GOAL,
    "metric": "imagined",
    "budget": {"iterations": 50, "samples": 4000, "elites": 5},
}
HANG_GUARD_S = 90.0  # generous: the hog alone would run for minutes


limited = server_fixture(
    "limits",
    SKILLMATCH_SELECT_CONCURRENCY="1",
    SKILLMATCH_SELECT_QUEUE="0",
    SKILLMATCH_SELECT_TIMEOUT_S="600",
    SKILLMATCH_SELECT_MAX_COST_S="1000",
)


def _gauge(c: httpx.Client, name: str) -> float:
    text = c.get("/metrics").text
    m = re.search(rf"^{name} ([0-9.e+-]+)$", text, re.M)
    assert m is not None, text
    return float(m.group(1))


def _wait_running(c: httpx.Client, value: float) -> None:
    end = time.monotonic() + HANG_GUARD_S
    while _gauge(c, "skillmatch_cpu_requests_running") != value:
        assert time.monotonic() < end, f"running never became {value}"
        time.sleep(0.1)


def test_an_estimate_over_the_limit_is_refused_before_any_work(limited: LiveServer) -> None:
    with limited.client() as c:
        task = {"waypoints": [{**GOAL, "steps": 200}] * 16}
        body = {**HOG, "task": task, "budget": {"iterations": 50, "samples": 20_000, "elites": 5}}
        err = assert_error(c.post("/select", json=body), 422, "too_expensive")
        assert "SKILLMATCH_SELECT_MAX_COST_S" in err["message"]
        assert err["detail"]["estimate_s"] > err["detail"]["limit_s"] == 1000
        assert "imagined rollouts" in err["detail"]["parts"]
        assert _gauge(c, "skillmatch_cpu_requests_running") == 0


def test_waypoint_steps_are_capped_by_the_horizon(limited: LiveServer) -> None:
    task = {"waypoints": [{**GOAL, "steps": 50}, {**GOAL, "steps": 1_000_000}]}
    with limited.client() as c:
        err = assert_error(c.post("/select", json={"library": "planar-default", "task": task}), 422)
        assert err["code"] == "invalid_steps" and "waypoints[1].steps" in err["message"]
        assert err["detail"] == {"segment": 1, "steps": 1_000_000, "horizon": 200}


def test_a_client_that_goes_away_stops_its_work(limited: LiveServer) -> None:
    with limited.client() as c:
        before = _gauge(c, 'skillmatch_cpu_requests_stopped_total{reason="client"}')
        with limited.client(timeout=2.0) as impatient, pytest.raises(httpx.ReadTimeout):
            impatient.post("/select", json=HOG)
        _wait_running(c, 0)  # long before the hog's minutes of work
        stopped = _gauge(c, 'skillmatch_cpu_requests_stopped_total{reason="client"}')
        assert stopped == before + 1
        assert c.post("/select", json={"library": "planar-default", "task": GOAL}).is_success


def test_a_full_queue_answers_429_with_retry_after(limited: LiveServer) -> None:
    with limited.client() as c:

        def hog() -> None:
            with limited.client(timeout=3.0) as h, pytest.raises(httpx.ReadTimeout):
                h.post("/select", json=HOG)

        t = threading.Thread(target=hog)
        t.start()
        try:
            _wait_running(c, 1)
            r = c.post("/select", json={"library": "planar-default", "task": GOAL})
            err = assert_error(r, 429, "too_many_requests")
            assert r.headers["Retry-After"] == "1" and "busy" in err["message"]
            assert c.get("/healthz").is_success  # the event loop is not blocked
        finally:
            t.join()
        _wait_running(c, 0)


short_deadline = server_fixture(
    "deadline",
    SKILLMATCH_SELECT_CONCURRENCY="1",
    SKILLMATCH_SELECT_TIMEOUT_S="3",
    SKILLMATCH_SELECT_MAX_COST_S="1000",
)


def test_the_deadline_stops_the_work_and_answers_504(short_deadline: LiveServer) -> None:
    with short_deadline.client(timeout=HANG_GUARD_S) as c:
        r = c.post("/select", json=HOG)
        err = assert_error(r, 504, "deadline_exceeded")
        assert r.headers["x-should-retry"] == "false"  # the SDK does not repeat it
        assert "SKILLMATCH_SELECT_TIMEOUT_S" in err["message"]
        assert err["detail"]["timeout_s"] == 3
        _wait_running(c, 0)
        assert _gauge(c, 'skillmatch_cpu_requests_stopped_total{reason="deadline"}') >= 1


def test_openapi_marks_select_open_unless_it_is_protected(limited: LiveServer) -> None:
    with limited.client() as c:
        paths = c.get("/openapi.json").json()["paths"]
    assert "security" not in paths["/select"]["post"]  # open by default
    assert paths["/libraries/{name}"]["patch"].get("security")  # tokens are set: writes


def test_serving_the_network_without_tokens_is_refused(
    tmp_path: Path, databases: Databases
) -> None:
    url = migrated(databases.new("sqlite", "anon"))
    env = {k: v for k, v in os.environ.items() if k != "SKILLMATCH_TOKENS"}
    env |= {"SKILLMATCH_DATA_DIR": str(tmp_path), "SKILLMATCH_DATABASE_URL": url}
    r = subprocess.run(
        [sys.executable, "-m", "service.cli", "serve", "--host", "0.0.0.0", "--port", "1"],
        env=env,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert r.returncode == 2 and "refusing to serve on 0.0.0.0" in r.stderr
    assert "--allow-anonymous" in r.stderr
