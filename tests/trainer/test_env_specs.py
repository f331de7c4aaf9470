"""Each env carries its own facts in its EnvSpec; nothing else switches on an env's name."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
import torch

from trainer.assets import default_library_path, shipped_libraries
from trainer.envs import DEFAULT_ENV, ENV_SPECS, FETCH_PUSH, FETCH_REACH, PLANAR, feature_table
from trainer.evaluation.harness import EvalBudget
from trainer.pipelines.train_library import make_config, recommended_matching
from trainer.pretrain.replay import ReplayBuffer

ROOT = Path(__file__).resolve().parents[2]
GENERATED = "<!-- Generated from the env specs by `python -m trainer.envs`"


def test_spec_md_feature_table_is_the_generated_one() -> None:
    lines = (ROOT / "docs" / "spec.md").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(GENERATED)) + 1
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    assert "\n".join(lines[start:end]) + "\n" == feature_table(), (
        "docs/spec.md section 3 is stale: paste the output of `python -m trainer.envs`"
    )


def test_the_table_lists_every_feature_with_its_box() -> None:
    table = feature_table()
    for spec in ENV_SPECS.values():
        assert f"| `{spec.name}` |" in table
        for f in spec.features:
            assert f"| `{f.name}` | {f.dim} |" in table
    assert "| `planar` | `pos` | 2 | [-128, 128]² | yes |" in table
    assert "|  | `block_z` | 1 | [0.35, 0.5] |  |" in table


def test_specs_are_frozen_and_hashable() -> None:
    assert len({hash(s) for s in ENV_SPECS.values()}) == len(ENV_SPECS)
    with pytest.raises(dataclasses.FrozenInstanceError):
        PLANAR.batch_limit = 1  # type: ignore[misc]


def test_env_facts_are_the_ones_measured() -> None:
    # The numbers the envs were measured with (docs/decisions.md, docs/benchmarks.md).
    assert DEFAULT_ENV == "planar"
    assert [s.can_reset_to for s in (PLANAR, FETCH_REACH, FETCH_PUSH)] == [True, False, False]
    assert [s.batch_limit for s in (PLANAR, FETCH_REACH, FETCH_PUSH)] == [1 << 20, 64, 64]
    assert make_config("cic", "planar").start_states == "uniform"
    reach = make_config("cic", "fetch_reach")
    assert (reach.skill_dim, reach.steps, reach.n_envs, reach.apt_weight) == (8, 160_000, 16, 0.0)
    push = make_config("dads", "fetch_push")  # apt_weight is CIC's only: it does not apply
    assert (push.skill_dim, push.steps, push.updates_per_iter, push.disc_hidden) == (
        4,
        8_000,
        8.0,
        16,
    )
    assert recommended_matching(make_config("cic", "planar"))["offsets"] == "transitions"
    assert "offsets" not in recommended_matching(make_config("cic", "fetch_reach"))
    assert EvalBudget.for_env("planar") == EvalBudget() == EvalBudget.for_env("unknown")
    assert EvalBudget.for_env("fetch_reach") == EvalBudget(
        oracle_skills=1000, env_cem_samples=20, env_cem_elites=5
    )
    assert EvalBudget.for_env("fetch_push") == EvalBudget(
        oracle_skills=500, env_cem_samples=16, env_cem_elites=4
    )
    # The paper's Kitchen setup: skill dim 2, discriminator hidden 64, alpha 0.1.
    kitchen = make_config("cic", "franka_kitchen")
    assert (kitchen.skill_dim, kitchen.disc_hidden, kitchen.apt_weight, kitchen.steps) == (
        2,
        64,
        0.1,
        200_000,
    )


def test_shipped_libraries_come_from_the_specs() -> None:
    assert {e: (n, p.name) for e, (n, p) in shipped_libraries().items()} == {
        "planar": ("planar-default", "planar-cic"),
        "fetch_reach": ("fetch-reach-default", "fetch-reach-cic"),
    }
    assert default_library_path() == default_library_path("planar")
    for _, path in shipped_libraries().values():
        assert (path / "manifest.json").is_file()
    with pytest.raises(ValueError, match="no default library is shipped for env 'fetch_push'"):
        default_library_path("fetch_push")


def _env_name_switches(path: Path, names: set[str]) -> list[str]:
    """Comparisons with an env name, and dicts keyed by env names, in one module."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        consts: list[ast.expr] = []
        if isinstance(node, ast.Compare):
            consts = [node.left, *node.comparators]
        elif isinstance(node, ast.Dict):
            consts = [k for k in node.keys if k is not None]
        elif isinstance(node, ast.MatchValue):
            consts = [node.value]
        found += [
            f"{path.relative_to(ROOT)}:{c.lineno}: {c.value!r}"
            for c in consts
            if isinstance(c, ast.Constant) and c.value in names
        ]
    return found


def test_nothing_outside_the_envs_switches_on_an_env_name() -> None:
    names = set(ENV_SPECS)
    offenders = [
        hit
        for pkg in ("trainer", "service")
        for path in sorted((ROOT / pkg).rglob("*.py"))
        if "envs" not in path.relative_to(ROOT).parts
        for hit in _env_name_switches(path, names)
    ]
    assert offenders == []


def test_replay_buffer_is_a_ring_of_named_fields() -> None:
    buf = ReplayBuffer(5, {"obs": 2, "reward": ()})
    assert buf.fields == ("obs", "reward") and buf["reward"].shape == (5,)
    for i in range(3):
        buf.add(obs=torch.full((2, 2), float(i)), reward=torch.tensor([i, i + 0.5]))
    assert buf.size == 5  # 6 added: the oldest was overwritten
    assert buf["reward"].tolist() == [2.5, 0.5, 1.0, 1.5, 2.0]
    assert buf.held("reward").shape == (5,)
    assert buf["reward"][buf.latest(3)].tolist() == [2.5, 2.0, 1.5]
    obs, reward = buf.sample(7, torch.Generator().manual_seed(3))
    idx = torch.randint(0, 5, (7,), generator=torch.Generator().manual_seed(3))
    assert torch.equal(obs, buf["obs"][idx]) and torch.equal(reward, buf["reward"][idx])
    with pytest.raises(ValueError, match="takes the fields obs, reward"):
        buf.add(obs=torch.zeros(1, 2))


def test_the_reservoir_keeps_a_uniform_sample_of_the_whole_stream() -> None:
    from trainer.pretrain.replay import Reservoir

    res = Reservoir(1000, {"t": ()}, seed=0)
    for start in range(0, 20_000, 32):
        res.add(t=torch.arange(start, start + 32, dtype=torch.float32))
    kept = res.contents()["t"]
    assert res.seen == 20_000 and kept.shape == (1000,) and len(set(kept.tolist())) == 1000
    # Uniform over the stream: each fifth of it holds about a fifth of the sample.
    counts = torch.histc(kept, bins=5, min=0, max=20_000)
    assert bool((counts > 150).all() and (counts < 250).all()), counts
    small = Reservoir(10, {"t": ()}, seed=0)
    small.add(t=torch.arange(4.0))
    assert small.contents()["t"].tolist() == [0.0, 1.0, 2.0, 3.0]
