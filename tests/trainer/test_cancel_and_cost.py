"""Cooperative cancellation (trainer.common.cancel), the selection cost model (trainer.runtime.cost), and the
imagined waypoint chain keeping one start set per member."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
import torch

from trainer import cli
from trainer.common.cancel import Cancelled, CancelToken, cancellable, checkpoint
from trainer.library.format import SkillLibrary
from trainer.models.imagine import imagine_states
from trainer.runtime.cost import estimate_selection
from trainer.selection.imagined_metric import imagination
from trainer.selection.methods import get_method
from trainer.selection.search import select_cem


def test_checkpoint_is_a_no_op_outside_a_token() -> None:
    checkpoint()


def test_a_cancelled_token_stops_the_search_inside_its_loop() -> None:
    token, calls = CancelToken(), []

    def loss(z: torch.Tensor) -> torch.Tensor:
        calls.append(1)
        if len(calls) == 2:
            token.cancel("enough")  # from inside the work, as another thread would
        return z.sum(dim=1)

    with cancellable(token), pytest.raises(Cancelled, match="enough") as err:
        select_cem(loss, 2, iterations=50, samples=8, elites=2)
    assert len(calls) == 2 and err.value.reason == "enough"


def test_a_passed_deadline_stops_work_before_it_starts() -> None:
    with pytest.raises(Cancelled) as err, cancellable(CancelToken(timeout_s=-1.0)):
        raise AssertionError("the block must not run")
    assert err.value.reason == "deadline"


def test_a_token_is_per_thread_of_work() -> None:
    seen: list[str] = []

    def other() -> None:
        checkpoint()  # no token here: the other thread's cancellation does not leak in
        seen.append("ran")

    token = CancelToken()
    with pytest.raises(Cancelled), cancellable(token):
        token.cancel("stop")
        t = threading.Thread(target=other)
        t.start()
        t.join()
        checkpoint()
    assert seen == ["ran"]


def _estimate(lib: SkillLibrary, **kw: Any) -> float:
    method, metric = kw.pop("method", "cem"), kw.pop("metric", "epic")
    budget = get_method(method).full_budget(metric, kw.pop("budget", {}))
    args: dict[str, Any] = {
        "segments": [(6, None)],
        "variant": None,
        "n_pearson": 256,
        "n_canonical": 64,
        "context_cached": True,
        **kw,
    }
    return estimate_selection(lib, method=method, metric=metric, budget=budget, **args).seconds


def test_the_estimate_grows_with_the_work_asked_for(tiny_library: SkillLibrary) -> None:
    base = _estimate(tiny_library)
    assert 0 < base < _estimate(tiny_library, budget={"samples": 10_000})
    assert base < _estimate(tiny_library, context_cached=False)
    assert base < _estimate(tiny_library, n_pearson=1024)
    waypoints = [(6, 50)] * 4
    offline = _estimate(tiny_library, segments=waypoints, variant="offline")
    rollout = _estimate(tiny_library, segments=waypoints, variant="rollout")
    assert base < offline < rollout  # rollout sequencing builds a context per segment
    imagined = _estimate(tiny_library, metric="imagined")
    assert imagined < _estimate(tiny_library, metric="imagined", budget={"samples": 400})
    gd = _estimate(tiny_library, method="gd", budget={"steps": 100})
    assert gd < _estimate(tiny_library, method="gd", budget={"steps": 1000})
    few = _estimate(tiny_library, method="random", budget={"n_candidates": 100})
    assert few < _estimate(tiny_library, method="random", budget={"n_candidates": 100_000})
    assert _estimate(tiny_library, method="grid") > 0  # every registered method is costed


def test_a_waypoint_chain_keeps_one_start_set_per_member(tiny_library: SkillLibrary) -> None:
    imag = imagination(tiny_library)
    e, s = imag.members, imag.reset.shape[0]
    first = imag.end_states([0.3] * tiny_library.skill_dim, 10)
    second = imag.end_states([0.7] * tiny_library.skill_dim, 10, first)
    assert first.shape == second.shape == (e, s, imag.reset.shape[1])
    # Member m's second segment starts where member m's first ended, and no other.
    model, actor = tiny_library.dynamics, tiny_library.actor
    assert model is not None
    z = torch.full((1, 1, tiny_library.skill_dim), 0.7)
    states = imagine_states(model, actor, first, z, [10])
    assert torch.equal(states[:, 0, :, 0], first)
    assert torch.allclose(states[:, 0, :, -1], second)


def test_the_cli_says_a_bad_library_path_without_a_traceback(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    task = '{"goal": {"feature": "pos", "target": [1, 2]}}'
    argv = ["select", "--library", str(tmp_path / "nope"), "--task", task]
    assert cli.main(argv) == 2
    assert "no manifest.json; not a skill library" in caplog.text
