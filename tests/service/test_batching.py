"""Dynamic batching in the served /select (SKILLMATCH_SELECT_BATCHING): concurrent selections
on one library share their model rollouts, and each still gets its own answer or error."""

from __future__ import annotations

import re
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.service.support import Databases, LiveServer, fresh_live_server, server_fixture

GOALS = [[60.0, 20.0], [-80.0, 40.0], [10.0, -90.0], [-30.0, -30.0], [90.0, 90.0], [0.0, 50.0]]
BUDGET = {"iterations": 2, "samples": 12, "elites": 3}


# A long window: a batch closes once every running selection has joined it, so the
# concurrent requests below batch whatever the machine's load (none waits 5 s alone).
batching_server = server_fixture(
    "batching",
    SKILLMATCH_SELECT_BATCHING="true",
    SKILLMATCH_SELECT_BATCH_WINDOW_MS="5000",
    SKILLMATCH_SELECT_BATCH_PARALLEL="1",
)


def batch_histogram(server: LiveServer) -> tuple[float, float]:
    """(items, batches) counted by skillmatch_select_batch_items so far."""
    with server.client() as c:
        text = c.get("/metrics").text
    total = re.findall(r"^skillmatch_select_batch_items_sum\{[^}]*\} ([0-9.e+]+)$", text, re.M)
    count = re.findall(r"^skillmatch_select_batch_items_count\{[^}]*\} ([0-9.e+]+)$", text, re.M)
    return sum(map(float, total)), sum(map(float, count))


def select(server: LiveServer, body: dict) -> tuple[int, dict]:
    with server.client() as c:
        r = c.post("/select", json={"library": "planar-default", **body})
        return r.status_code, r.json()


def test_concurrent_selections_share_rollouts_and_keep_their_answers(
    batching_server: LiveServer,
) -> None:
    bodies = [
        {"task": {"goal": {"feature": "pos", "target": g}}, "metric": "imagined", "budget": BUDGET}
        for g in GOALS
    ]
    alone = [select(batching_server, b) for b in bodies]  # one at a time: batches of one
    items0, batches0 = batch_histogram(batching_server)
    with ThreadPoolExecutor(len(bodies)) as pool:
        together = list(pool.map(lambda b: select(batching_server, b), bodies))
    items, batches = batch_histogram(batching_server)
    assert items - items0 > batches - batches0  # some batch held more than one request's rollout
    for (s1, a), (s2, b) in zip(alone, together, strict=True):
        assert s1 == s2 == 200, (a, b)
        # The same search, seeds and candidates: only the rollouts' rounding differs.
        assert b["skill"] == pytest.approx(a["skill"], abs=1e-6)
        assert b["imagined_return"] == pytest.approx(a["imagined_return"], rel=1e-3, abs=1e-2)


def test_a_bad_request_among_batched_ones_fails_alone(batching_server: LiveServer) -> None:
    good = {"task": {"goal": {"feature": "pos", "target": [20.0, 20.0]}}, "metric": "imagined"}
    bad = {"task": {"goal": {"feature": "nope", "target": [1.0, 2.0]}}, "metric": "imagined"}
    with ThreadPoolExecutor(4) as pool:
        out = list(pool.map(lambda b: select(batching_server, {**b, "budget": BUDGET}),
                            [good, bad, good, bad]))  # fmt: skip
    assert [s for s, _ in out] == [200, 422, 200, 422]
    for status, body in out:
        if status == 422:
            assert body["error"]["code"] == "spec_error"


def test_batching_off_serves_the_same_pick(
    batching_server: LiveServer,
    databases: Databases,
    library_path: Path,
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    body = {"task": {"goal": {"feature": "pos", "target": GOALS[0]}}, "metric": "imagined",
            "budget": BUDGET}  # fmt: skip
    status, on = select(batching_server, body)  # alone: a batch of one, the same numbers
    assert status == 200
    with fresh_live_server(
        "unbatched", "sqlite", databases, library_path, tmp_path_factory,
        SKILLMATCH_SELECT_BATCHING="false",
    ) as s:  # fmt: skip
        status, off = select(s, body)
        assert status == 200
        items, batches = batch_histogram(s)
        assert items == batches == 0  # nothing went through the batching hub
    assert off["skill"] == on["skill"]
    assert off["imagined_return"] == on["imagined_return"]
