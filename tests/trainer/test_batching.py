"""Dynamic batching (trainer.runtime.batching): concurrent calls share one batch, each keeps its own
result, error and cancellation; a selection gives the same answer batched or not."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from pathlib import Path

import pytest
import torch

from tests.jobs.support import wait_for
from trainer.common import cancel
from trainer.common.batch import coalesce
from trainer.runtime.batching import Hub

HANG_GUARD = pytest.mark.timeout(60)


def doubled(items: Sequence[int]) -> list[int]:
    return [2 * x for x in items]


def run_together(hub: Hub, n: int, body) -> list[object]:
    """``body(i)`` in n threads, each in a hub session, started together; their results (or
    the exception each raised)."""
    out: list[object] = [None] * n
    ready = threading.Barrier(n)

    def work(i: int) -> None:
        with hub.session():
            ready.wait()
            try:
                out[i] = body(i)
            except Exception as e:  # noqa: BLE001 - the test looks at it
                out[i] = e

    threads = [threading.Thread(target=work, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def test_without_a_hub_a_call_runs_alone() -> None:
    calls: list[list[int]] = []

    def record(items: Sequence[int]) -> list[int]:
        calls.append(list(items))
        return doubled(items)

    assert coalesce("k", record, 3) == 6
    assert calls == [[3]]


@HANG_GUARD
def test_concurrent_calls_share_a_batch_and_keep_their_own_results() -> None:
    batches: list[list[int]] = []

    def record(items: Sequence[int]) -> list[int]:
        batches.append(list(items))
        return doubled(items)

    # a long window: the batch closes because every active request has joined, not by time
    hub = Hub(window_s=30.0, max_batch=64)
    out = run_together(hub, 8, lambda i: coalesce("k", record, i))
    assert out == [2 * i for i in range(8)]
    assert sorted(x for b in batches for x in b) == list(range(8))
    assert len(batches) < 8 and hub.stats.largest > 1
    assert hub.stats.calls == 8 and hub.stats.batches == len(batches)


@HANG_GUARD
def test_max_batch_closes_a_batch() -> None:
    hub = Hub(window_s=30.0, max_batch=3)
    sizes: list[int] = []

    def record(items: Sequence[int]) -> list[int]:
        sizes.append(len(items))
        return doubled(items)

    out = run_together(hub, 7, lambda i: coalesce("k", record, i))
    assert out == [2 * i for i in range(7)]
    assert max(sizes) <= 3 and sum(sizes) == 7


@HANG_GUARD
def test_different_keys_never_share_a_batch() -> None:
    seen: list[set[str]] = []

    def tagged(tag: str):
        def run(items: Sequence[tuple[str, int]]) -> list[int]:
            seen.append({t for t, _ in items})
            return [x for _, x in items]

        return run

    hub = Hub(window_s=0.05, max_batch=64)
    keys = ["a", "b"]
    out = run_together(
        hub, 6, lambda i: coalesce(keys[i % 2], tagged(keys[i % 2]), (keys[i % 2], i))
    )
    assert out == list(range(6))
    assert all(len(tags) == 1 for tags in seen)


@HANG_GUARD
def test_a_lone_request_does_not_wait_for_the_window() -> None:
    # A 1-hour window: were a lone request to wait for it, the hang guard would fail the test.
    hub = Hub(window_s=3600.0, max_batch=64)
    with hub.session():
        assert coalesce("k", doubled, 21) == 42


@HANG_GUARD
def test_an_items_error_reaches_only_its_own_caller() -> None:
    def picky(items: Sequence[int]) -> list[int]:
        if 3 in items:
            raise ValueError("three is refused")
        return doubled(items)

    hub = Hub(window_s=30.0, max_batch=64)
    out = run_together(hub, 6, lambda i: coalesce("k", picky, i))
    assert isinstance(out[3], ValueError) and "three" in str(out[3])
    assert [out[i] for i in range(6) if i != 3] == [0, 2, 4, 8, 10]


@HANG_GUARD
def test_a_waiting_caller_obeys_its_own_cancel_token() -> None:
    hub = Hub(window_s=0.0, max_batch=64)
    release, started = threading.Event(), threading.Event()

    def slow(items: Sequence[int]) -> list[int]:
        started.set()
        release.wait(30)
        return doubled(items)

    results: dict[str, object] = {}

    def leader() -> None:
        with hub.session():
            results["leader"] = coalesce("k", slow, 1)

    t = threading.Thread(target=leader)
    t.start()
    assert started.wait(30)
    # This caller leads the next batch, which waits for the running one; its token trips while
    # it waits (the running batch would hold it for 30 s: the hang guard would fail the test).
    token = cancel.CancelToken()
    waiting, out = in_thread(lambda: _under_token(hub, token, slow, 2))
    wait_for(lambda: hub.in_batches == 2, 30)
    token.cancel("client disconnected")
    waiting.join()
    assert isinstance(out["error"], cancel.Cancelled)
    release.set()
    t.join()
    assert results["leader"] == 2
    assert hub._coalescers == {}  # the abandoned batch left nothing behind


def _under_token(hub: Hub, token: cancel.CancelToken, run_batch, item: int) -> int:
    with hub.session(), cancel.cancellable(token):
        return coalesce("k", run_batch, item)


@HANG_GUARD
def test_a_leader_that_gives_up_hands_its_batch_to_a_follower() -> None:
    hub = Hub(window_s=3600.0, max_batch=64, max_running=1)
    release, started = threading.Event(), threading.Event()
    batches: list[list[int]] = []

    def slow(items: Sequence[int]) -> list[int]:
        batches.append(sorted(items))
        started.set()
        if 1 in items:
            release.wait(30)
        return doubled(items)

    first, first_out = in_thread(lambda: _under_token(hub, cancel.CancelToken(), slow, 1))
    assert started.wait(30)
    gone = cancel.CancelToken()
    leader, leader_out = in_thread(lambda: _under_token(hub, gone, slow, 2))
    wait_for(lambda: hub.in_batches == 2, 30)
    follower, follower_out = in_thread(lambda: _under_token(hub, cancel.CancelToken(), slow, 3))
    wait_for(lambda: hub.in_batches == 3, 30)
    gone.cancel("client disconnected")
    leader.join()
    assert isinstance(leader_out["error"], cancel.Cancelled)
    release.set()
    for t in (first, follower):
        t.join()
    assert first_out["value"] == 2 and follower_out["value"] == 6
    assert batches == [[1], [2, 3]]  # the follower led the batch its leader left


@HANG_GUARD
def test_a_batch_stops_only_when_all_its_callers_are_cancelled() -> None:
    """One caller's deadline must not stop the work of the others in its batch; a batch whose
    callers have all gone stops (a lone caller keeps its own cancellation)."""
    gate = threading.Barrier(2)

    def checked(items: Sequence[int]) -> list[int]:
        cancel.checkpoint()
        return doubled(items)

    def first_cancelled(i: int) -> int:
        token = cancel.CancelToken()
        with cancel.cancellable(token):
            gate.wait()
            if i == 0:
                token.cancel("gone")
            return coalesce("k", checked, i + 1)

    out = run_together(Hub(window_s=30.0, max_batch=64), 2, first_cancelled)
    # Both joined one batch (the hub waits for every active request): the live caller's work
    # went on whoever led it; the cancelled one got the answer as leader, or stopped waiting.
    assert out[1] == 4
    assert out[0] == 2 or isinstance(out[0], cancel.Cancelled)

    def all_cancelled(i: int) -> int:
        token = cancel.CancelToken()
        with cancel.cancellable(token):
            gate.wait()
            token.cancel("gone")
            gate.wait()
            return coalesce("k", checked, i + 1)

    out = run_together(Hub(window_s=30.0, max_batch=64), 2, all_cancelled)
    assert all(isinstance(x, cancel.Cancelled) for x in out)
    token = cancel.CancelToken()
    with Hub().session(), pytest.raises(cancel.Cancelled), cancel.cancellable(token):
        token.cancel("gone")
        coalesce("k", checked, 1)


@HANG_GUARD
def test_concurrent_imagined_selections_batch_and_pick_what_they_pick_alone(
    library_path: Path,
) -> None:
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.matching import Matching, select_for_task
    from trainer.spec import compile_task

    lib = load_library(library_path)
    matching = Matching.build(lib, sampling_config(lib))
    goals = [[60.0, 20.0], [-80.0, 40.0], [10.0, -90.0], [-30.0, -30.0]]
    tasks = [
        compile_task({"goal": {"feature": "pos", "target": g}}, lib.env.matching_schema)
        for g in goals
    ]
    budget = {"iterations": 2, "samples": 12, "elites": 3}
    alone = [select_for_task(matching, t, "cem", 0, "imagined", **budget) for t in tasks]
    hub = Hub(window_s=30.0, max_batch=64, max_running=1)
    together = run_together(
        hub,
        len(tasks),
        lambda i: select_for_task(matching, tasks[i], "cem", 0, "imagined", **budget),
    )
    assert hub.stats.largest > 1  # the rollouts of different requests ran as one
    for a, b in zip(alone, together, strict=True):
        assert not isinstance(b, Exception), b
        # The same search, seed and candidates: batching changes the rollouts' floating-point
        # rounding only (matrix products of another size), not the candidates' ranking here.
        ra, rb = a.views[0]["imagined_return"], b.views[0]["imagined_return"]
        assert ra is not None and rb is not None
        assert rb == pytest.approx(ra, rel=1e-3, abs=1e-2)
        za, zb = torch.tensor(a.segments[0].skill), torch.tensor(b.segments[0].skill)
        assert torch.allclose(za, zb, atol=1e-6)


@HANG_GUARD
def test_dads_scoring_batches_across_tasks_with_the_alone_numbers() -> None:
    from tests.trainer.test_dads import HIGH, LOW, candidates, cfg, make_dyn, r_ext
    from trainer.epic import make_samples
    from trainer.epic.dads import DADSMatchingContext

    ctx = DADSMatchingContext.build(make_dyn(), make_samples(LOW, HIGH, cfg(), dtype=torch.float64))

    def shifted(s: torch.Tensor, s_next: torch.Tensor) -> torch.Tensor:
        return r_ext(s, s_next) + s_next[:, 0]

    matchers = [ctx.task_for_reward(r) for r in (r_ext, shifted, r_ext)]
    zs = [candidates(k, seed=k) for k in (3, 5, 2)]
    with torch.no_grad():
        alone = [m.loss(z) for m, z in zip(matchers, zs, strict=True)]
    hub = Hub(window_s=30.0, max_batch=64)
    with torch.no_grad():
        together = run_together(hub, 3, lambda i: matchers[i].loss(zs[i]))
    assert hub.stats.largest == 3  # one pass for the three tasks' candidates
    for a, b in zip(alone, together, strict=True):
        assert isinstance(b, torch.Tensor), b
        torch.testing.assert_close(b, a, rtol=1e-9, atol=1e-12)


@HANG_GUARD
def test_cic_scoring_batches_across_tasks(library_path: Path) -> None:
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.matching import Matching
    from trainer.spec import compile_task

    lib = load_library(library_path)
    matching = Matching.build(lib, sampling_config(lib, {"n_pearson": 128, "n_canonical": 32}))
    goals = [[60.0, 20.0], [-80.0, 40.0], [10.0, -90.0]]
    losses = [
        matching.loss_fn(
            compile_task({"goal": {"feature": "pos", "target": g}}, lib.env.matching_schema)
            .segments[0]
            .reward,
            "epic",
        )
        for g in goals
    ]
    zs = [
        torch.rand(k, lib.skill_dim, generator=torch.Generator().manual_seed(k)) for k in (50, 7, 1)
    ]
    alone = [f(z) for f, z in zip(losses, zs, strict=True)]
    hub = Hub(window_s=30.0, max_batch=64)
    together = run_together(hub, 3, lambda i: losses[i](zs[i]))
    assert hub.stats.largest == 3
    for a, b in zip(alone, together, strict=True):
        assert isinstance(b, torch.Tensor), b
        # the float32 skill embedding of a larger batch may round differently
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6)


def test_batched_cem_searches_each_problem_as_alone() -> None:
    from trainer.selection.search import select_cem, select_cem_batch

    targets = [
        torch.tensor([0.2, 0.7, 0.5]),
        torch.tensor([0.9, 0.1, 0.3]),
        torch.tensor([0.5] * 3),
    ]

    def bowl(t: torch.Tensor):
        return lambda z: ((z - t) ** 2).sum(dim=-1).double()

    problems = [(bowl(t), seed) for t, seed in zip(targets, (0, 7, 3), strict=True)]

    def score_many(pairs):
        return [loss(z) for loss, z in pairs]

    budget = {"iterations": 4, "samples": 64, "elites": 8}
    together = select_cem_batch(problems, score_many, 3, 0.0, 1.0, **budget)
    for (loss, seed), got in zip(problems, together, strict=True):
        alone = select_cem(loss, 3, 0.0, 1.0, seed, **budget)
        assert got.candidates_scored == alone.candidates_scored
        assert got.skill == pytest.approx(alone.skill, abs=1e-5)
        assert got.loss == pytest.approx(alone.loss, abs=1e-9)
        assert got.history == pytest.approx(alone.history, abs=1e-9)


@HANG_GUARD
def test_concurrent_epic_selections_search_as_one(library_path: Path) -> None:
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.matching import Matching, select_for_task
    from trainer.spec import compile_task

    lib = load_library(library_path)
    matching = Matching.build(lib, sampling_config(lib, {"n_pearson": 256, "n_canonical": 64}))
    goals = [[60.0, 20.0], [-80.0, 40.0], [10.0, -90.0], [-30.0, -30.0]]
    tasks = [
        compile_task({"goal": {"feature": "pos", "target": g}}, lib.env.matching_schema)
        for g in goals
    ]
    alone = [select_for_task(matching, t, "cem", i, "epic") for i, t in enumerate(tasks)]
    hub = Hub(window_s=30.0, max_batch=64)
    together = run_together(hub, 4, lambda i: select_for_task(matching, tasks[i], "cem", i, "epic"))
    assert hub.stats.largest == 4  # the four searches ran as one
    for a, b in zip(alone, together, strict=True):
        assert not isinstance(b, Exception), b
        assert b.segments[0].candidates_scored == a.segments[0].candidates_scored
        assert b.segments[0].loss == pytest.approx(a.segments[0].loss, abs=1e-5)
        assert b.segments[0].skill == pytest.approx(a.segments[0].skill, abs=1e-3)


@HANG_GUARD
def test_idle_keys_are_forgotten() -> None:
    """A key per budget or step count must not pile up in a long-running server."""
    # Three keys: no batch ever holds every session, so each closes on the (short) window.
    hub = Hub(window_s=0.05, max_batch=64)
    out = run_together(hub, 6, lambda i: coalesce(("k", i % 3), doubled, i))
    assert out == [2 * i for i in range(6)]
    assert hub._coalescers == {}


# --- cohorts (Hub(cohorts=True), the service's default) --------------------------------------


def in_thread(body) -> tuple[threading.Thread, dict[str, object]]:
    out: dict[str, object] = {}

    def run() -> None:
        try:
            out["value"] = body()
        except Exception as e:  # noqa: BLE001 - the test looks at it
            out["error"] = e

    t = threading.Thread(target=run)
    t.start()
    return t, out


@HANG_GUARD
def test_requests_that_arrive_while_a_cohort_runs_enter_together() -> None:
    # An hour's window: only "every request is in a batch" may close a batch here.
    hub = Hub(window_s=3600.0, max_batch=64, cohorts=True)
    batches: list[list[int]] = []
    release = threading.Event()

    def record(items: Sequence[int]) -> list[int]:
        batches.append(sorted(items))
        if 0 in items:
            release.wait(30)
        return doubled(items)

    def request(i: int):
        def run() -> int:
            with hub.session():
                return coalesce("k", record, i)

        return run

    first, first_out = in_thread(request(0))
    wait_for(lambda: batches == [[0]], 30)  # its batch is computing
    later = [in_thread(request(i)) for i in (1, 2, 3)]
    wait_for(lambda: bool(hub._queue) and hub._queue[0].members == 3, 30)
    assert batches == [[0]]  # the three wait at the door, not in batches of their own
    release.set()
    for t, _ in [(first, first_out), *later]:
        t.join()
    assert first_out["value"] == 0
    assert [out["value"] for _, out in later] == [2, 4, 6]
    assert batches == [[0], [1, 2, 3]]


@HANG_GUARD
def test_a_lone_request_in_a_cohort_never_waits() -> None:
    hub = Hub(window_s=3600.0, max_batch=64, cohorts=True)
    with hub.on_the_way(), hub.session():
        assert coalesce("k", doubled, 21) == 42
    assert hub.active == 0 and hub.incoming == 0 and not hub._queue


@HANG_GUARD
def test_a_cohort_waits_for_a_request_on_its_way_and_not_for_one_that_failed() -> None:
    hub = Hub(window_s=3600.0, max_batch=64, cohorts=True)
    batches: list[list[int]] = []

    def record(items: Sequence[int]) -> list[int]:
        batches.append(sorted(items))
        return doubled(items)

    checked, go_on = threading.Event(), threading.Event()

    def slow_checks(i: int, fail: bool):
        def run() -> int:
            with hub.on_the_way():
                checked.set()
                go_on.wait(30)  # its lookups and checks, before its search
                if fail:
                    raise ValueError("a spec error")
                with hub.session():
                    return coalesce("k", record, i)

        return run

    slow, slow_out = in_thread(slow_checks(1, fail=False))
    assert checked.wait(30)
    quick, quick_out = in_thread(lambda: _one_request(hub, record, 0))
    wait_for(lambda: bool(hub._queue) and hub._queue[0].members == 1, 30)
    assert batches == []  # the quick one waits for the one on its way
    go_on.set()
    for t in (slow, quick):
        t.join()
    assert quick_out["value"] == 0 and slow_out["value"] == 2
    assert batches == [[0, 1]]

    checked.clear()
    go_on.clear()
    failing, failing_out = in_thread(slow_checks(5, fail=True))
    assert checked.wait(30)
    quick, quick_out = in_thread(lambda: _one_request(hub, record, 3))
    wait_for(lambda: bool(hub._queue), 30)
    go_on.set()  # it fails before its session: the cohort goes without it
    for t in (failing, quick):
        t.join()
    assert isinstance(failing_out["error"], ValueError)
    assert quick_out["value"] == 6 and batches[-1] == [3]
    assert hub.incoming == 0 and hub.active == 0 and not hub._queue


def _one_request(hub: Hub, record, i: int) -> int:
    with hub.on_the_way(), hub.session():
        return coalesce("k", record, i)


@HANG_GUARD
def test_a_cohort_of_different_keys_does_not_wait_for_the_window() -> None:
    """Members whose batches differ (two libraries, two budgets) each close theirs once every
    member is in one: an hour's window would fail the hang guard."""
    hub = Hub(window_s=3600.0, max_batch=64, cohorts=True)
    release = threading.Event()

    def blocking(items: Sequence[int]) -> list[int]:
        release.wait(30)
        return doubled(items)

    def request(key: str, i: int, run_batch=doubled):
        def run() -> int:
            with hub.session():
                return coalesce(key, run_batch, i)

        return run

    first, _ = in_thread(request("a", 0, blocking))
    wait_for(lambda: hub.in_batches == 1, 30)
    later = [in_thread(request(k, i)) for k, i in (("a", 1), ("b", 2), ("a", 3), ("b", 4))]
    wait_for(lambda: bool(hub._queue) and hub._queue[0].members == 4, 30)
    release.set()
    first.join()
    for t, _ in later:
        t.join()
    assert [out["value"] for _, out in later] == [2, 4, 6, 8]
    assert hub.by_kind["a"].largest == 2 and hub.by_kind["b"].largest == 2


@HANG_GUARD
def test_a_request_waiting_at_the_door_obeys_its_own_cancel_token() -> None:
    hub = Hub(window_s=3600.0, max_batch=64, cohorts=True)
    release, started = threading.Event(), threading.Event()

    def slow(items: Sequence[int]) -> list[int]:
        started.set()
        release.wait(30)
        return doubled(items)

    first, first_out = in_thread(lambda: _one_request(hub, slow, 1))
    assert started.wait(30)
    token = cancel.CancelToken()

    def waiting() -> int:
        with cancel.cancellable(token):
            return _one_request(hub, doubled, 2)

    t, out = in_thread(waiting)
    wait_for(lambda: bool(hub._queue), 30)
    token.cancel("client disconnected")
    t.join()
    assert isinstance(out["error"], cancel.Cancelled)
    assert not hub._queue  # it left no empty cohort behind
    release.set()
    first.join()
    assert first_out["value"] == 2
    assert hub.active == 0 and hub.incoming == 0
