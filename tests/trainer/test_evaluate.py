from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path
from typing import Any

import pytest
import torch

from trainer.agents.rollout import episode_returns, rollout_sequence, rollout_skills
from trainer.epic import CICMatchingContext
from trainer.epic.kernel import CICKernelContext
from trainer.evaluation.harness import EvalBudget, evaluate_task, spearman
from trainer.library.format import SkillLibrary
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.spec import compile_task, parse_task

from .conftest import run_cli

SMALL = EvalBudget(
    oracle_skills=200,
    spearman_skills=100,
    env_cem_iterations=2,
    env_cem_samples=20,
    env_cem_elites=5,
    gd_steps=30,
)
GOAL = {"goal": {"feature": "pos", "target": [60, -40]}}


def test_spearman_matches_scipy() -> None:
    from scipy.stats import spearmanr

    gen = torch.Generator().manual_seed(0)
    a = torch.rand(300, generator=gen)
    b = a + 0.5 * torch.rand(300, generator=gen)
    b[:10] = b[0]  # ties
    assert spearman(a, b) == pytest.approx(spearmanr(a.numpy(), b.numpy()).statistic, abs=1e-9)


def test_returns_sum_the_task_reward_over_the_episode(tiny_library: SkillLibrary) -> None:
    task = compile_task(parse_task(GOAL), tiny_library.env.matching_schema)
    z = torch.rand(3, tiny_library.skill_dim)
    states = rollout_skills(tiny_library.actor, tiny_library.env, z)
    assert states.shape == (3, tiny_library.env.horizon + 1, 2)
    got = episode_returns(states, [task.segments[0].reward], [tiny_library.env.horizon])
    want = -(states[:, 1:] - torch.tensor([60.0, -40.0])).norm(dim=-1).sum(dim=1)
    torch.testing.assert_close(got, want)


def test_sequence_rollout_switches_skills_at_segment_boundaries(tiny_library: SkillLibrary) -> None:
    z = torch.rand(2, 2, tiny_library.skill_dim)
    seq = rollout_sequence(tiny_library.actor, tiny_library.env, z, [7, 5])
    first = rollout_skills(tiny_library.actor, tiny_library.env, z[:, 0], steps=7)
    torch.testing.assert_close(seq[:, :8], first)
    assert seq.shape[1] == 13


def test_harness_reports_every_method_with_env_steps(tiny_library: SkillLibrary) -> None:
    task = compile_task(parse_task(GOAL), tiny_library.env.matching_schema)
    methods = [
        "irm_cem",
        "irm_random",
        "irm_gd",
        "grid",
        "env_rollout",
        "env_cem",
        "random",
        "l1",
        "l2",
    ]
    res = evaluate_task(
        tiny_library,
        task,
        methods,
        seeds=2,
        sampling={"n_pearson": 128, "n_canonical": 64},
        budget=SMALL,
    )
    assert set(res["methods"]) == set(methods)
    h = tiny_library.env.horizon
    for m in ("irm_cem", "irm_random", "irm_gd", "l1", "l2", "random"):
        assert res["methods"][m]["env_steps"] == 0
    assert res["methods"]["grid"]["env_steps"] == 10 * h
    assert res["methods"]["env_rollout"]["env_steps"] == 10 * h
    assert res["methods"]["env_cem"]["env_steps"] == 40 * h
    for r in res["methods"].values():
        assert len(r["returns"]) == 2
        assert max(r["returns"]) <= res["oracle"]["return"]  # the oracle includes every pick
        if res["gap"] > 0:
            want = [100 * (x - res["random_return"]) / res["gap"] for x in r["returns"]]
            assert r["normalized"] == pytest.approx(sum(want) / 2)
    assert -1.0 <= res["spearman"] <= 1.0


def test_selection_is_deterministic_and_in_support(tiny_library: SkillLibrary) -> None:
    task = compile_task(parse_task(GOAL), tiny_library.env.matching_schema)
    cfg = sampling_config(tiny_library, {"n_pearson": 128, "n_canonical": 64}, seed=5)
    m = Matching.build(tiny_library, cfg)
    a = select_for_task(m, task, "cem", seed=1).to_dict()
    b = select_for_task(Matching.build(tiny_library, cfg), task, "cem", seed=1).to_dict()
    assert a["skill"] == b["skill"] and a["epic_loss"] == b["epic_loss"]
    assert all(0.0 <= x <= 1.0 for x in a["skill"])
    assert a["env_samples"] == 0 and a["candidates_scored"] == 5000


def test_planar_libraries_match_on_their_own_transition_offsets(tiny_library: SkillLibrary) -> None:
    assert tiny_library.matching["offsets"] == "transitions"  # the planar recommendation
    m = Matching.build(tiny_library, sampling_config(tiny_library, {"n_pearson": 256}))
    rp = tiny_library.replay
    stored = {tuple(r) for r in (rp["s_next"] - rp["s"]).tolist()}
    assert {tuple(r) for r in m.context.samples.canonical.tolist()} <= stored
    # Without stored transitions the choice is refused with a message that says what to use.
    bare = dataclasses.replace(tiny_library, replay={})
    with pytest.raises(ValueError, match="offsets 'cube'"):
        Matching.build(bare, sampling_config(bare))
    Matching.build(bare, sampling_config(bare, {"offsets": "cube", "n_pearson": 64}))


def test_cic_libraries_select_with_the_vmf_reward_on_request(tiny_library: SkillLibrary) -> None:
    assert "skill_reward" not in tiny_library.matching  # the logit is the default
    assert isinstance(
        Matching.build(tiny_library, sampling_config(tiny_library, {"n_pearson": 64})).context,
        CICMatchingContext,
    )
    vmf = {"skill_reward": "vmf", "n_canonical": 16, "n_pearson": 128}
    m = Matching.build(tiny_library, sampling_config(tiny_library, vmf))
    assert isinstance(m.context, CICKernelContext) and m.context.tau == 0.05
    task = compile_task(
        parse_task({"goal": {"feature": "pos", "target": [40, -60]}}),
        tiny_library.env.matching_schema,
    )
    for method in ("cem", "random", "gd"):
        out = select_for_task(m, task, method, seed=0, **({"steps": 20} if method == "gd" else {}))
        assert 0.0 <= out.segments[0].loss <= 1.0 and out.env_samples == 0
    # Too many canonical pairs for the per-candidate path: refused before any work.
    with pytest.raises(ValueError, match="fewer canonical samples"):
        Matching.build(tiny_library, sampling_config(tiny_library, {**vmf, "n_canonical": 1024}))


def test_waypoints_offline_and_rollout(tiny_library: SkillLibrary) -> None:
    wp = {
        "waypoints": [
            {"goal": {"feature": "pos", "target": [50, 50]}, "steps": 20},
            {"goal": {"feature": "pos", "target": [-50, 50]}, "steps": 20},
            {"goal": {"feature": "pos", "target": [-50, -50]}, "steps": 20},
        ]
    }
    task = compile_task(parse_task(wp), tiny_library.env.matching_schema)
    m = Matching.build(
        tiny_library, sampling_config(tiny_library, {"n_pearson": 64, "n_canonical": 32})
    )
    off = select_for_task(m, task, "random", n_candidates=200).to_dict()
    assert [s["steps"] for s in off["skills"]] == [20, 20, 20] and off["env_samples"] == 0
    roll = select_for_task(m, task, "random", variant="rollout", n_candidates=200).to_dict()
    assert roll["env_samples"] == 20 + 40  # segment 1 rolls out 1 segment, segment 2 two


def _select_cli(
    library: Path, task: dict[str, Any], *extra: str
) -> subprocess.CompletedProcess[str]:
    """``skillmatch select --json`` of a task on a library."""
    return run_cli(
        "select", "--library", str(library), "--task", json.dumps(task), "--json", *extra
    )


def test_cli_select_prints_the_contract(tiny_library_path: Path) -> None:
    sampling = json.dumps({"n_pearson": 128, "n_canonical": 64})
    out = _select_cli(
        tiny_library_path, GOAL, "--method", "random", "--seed", "0", "--sampling", sampling
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("skill", "epic_loss", "method", "candidates_scored", "env_samples", "elapsed_ms"):
        assert key in res
    assert res["env_samples"] == 0 and res["method"] == "random"


def test_cli_select_reports_spec_errors(tiny_library_path: Path) -> None:
    bad = {"reward": "-dist(pso, [1, 2])"}
    out = _select_cli(tiny_library_path, bad)
    assert out.returncode != 0 and "pos" in out.stderr


def test_cli_select_refuses_a_scene_of_another_env(tiny_library_path: Path) -> None:
    out = _select_cli(tiny_library_path, GOAL, "--scene", "barrier")
    assert out.returncode != 0 and "layout of fetch_push, not of planar" in out.stderr


def test_cli_evaluate_takes_the_default_and_the_model_metrics(tiny_library_path: Path) -> None:
    methods = "default,imagined,epic+imagined,relabel"
    out = run_cli(
        "evaluate",
        "--library",
        str(tiny_library_path),
        "--task",
        json.dumps(GOAL),
        "--methods",
        methods,
        "--seeds",
        "1",
        "--json",
        "--no-progress",
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert list(res["methods"]) == methods.split(",")
    assert all(isinstance(v["normalized"], float) for v in res["methods"].values())
    assert all(v["env_steps"] == 0 for v in res["methods"].values())
    assert -1.0 <= res["spearman"] <= 1.0 and -1.0 <= res["spearman_imagined"] <= 1.0
    # 'default' is CEM on the metric the library's manifest resolves to, and says which.
    assert res["default_metric"]["metric"] in ("imagined", "epic")
    assert res["default_metric"]["metric_source"] in ("library", "fallback")
