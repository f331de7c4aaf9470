"""The service's loss cache: a wrapper around a trainer ``Matching`` (not a subclass the core
calls back into) that memoises each task reward's loss, for every metric built on it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from service.state import CachedMatching
from trainer.library.format import load_library
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import compile_task

GOAL = {"goal": {"feature": "pos", "target": [60.0, -40.0]}}


@pytest.fixture(scope="module")
def matching(tiny_library_path: Path) -> Matching:
    lib = load_library(tiny_library_path)
    return Matching.build(lib, sampling_config(lib, {"n_pearson": 64, "n_canonical": 8}))


def test_the_services_cache_wraps_a_matching_and_serves_the_metrics_built_on_epic(
    matching: Matching,
) -> None:
    cached = CachedMatching.wrap(matching)
    task = compile_task(GOAL, matching.library.env.matching_schema)
    reward = task.segments[0].reward
    epic = cached.loss_fn(reward, "epic")
    assert cached.loss_fn(reward, "epic") is epic  # memoised per (metric, reward)
    before = len(cached.losses)
    cached.loss_fn(reward, "epic+imagined")  # its EPIC part is the cached one
    assert len(cached.losses) == before + 1
    z = torch.rand(8, matching.library.skill_dim, generator=torch.Generator().manual_seed(2))
    assert torch.equal(epic(z), matching.loss_fn(reward, "epic")(z))
    assert cached.context is matching.context and cached.library is matching.library

    # A selection through the wrapper picks what one on the bare matching picks.
    for metric in ("epic", "epic+imagined"):
        a = select_for_task(cached, task, "random", metric=metric, n_candidates=32)
        b = select_for_task(matching, task, "random", metric=metric, n_candidates=32)
        assert a.segments[0].skill == b.segments[0].skill
