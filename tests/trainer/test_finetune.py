"""Finetuning a skill on a task reward (trainer.evaluation.finetune), tiny budgets."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from trainer.agents.rollout import episode_returns, rollout_skills
from trainer.evaluation.finetune import (
    FinetuneConfig,
    eval_return,
    finetune,
    load_finetuned,
    write_finetuned,
)
from trainer.library.format import LibraryError, LibraryIntegrityError, SkillLibrary
from trainer.spec import CompiledReward, compile_task

GOAL = {"goal": {"feature": "pos", "target": [60, 60]}}
FAST = dict(
    n_envs=16,
    batch_size=128,
    lr=1e-3,
    hidden=64,
    learning_starts=1024,
    critic_warmup=50,
    eval_every=1000,
)


def reward_of(lib: SkillLibrary) -> CompiledReward:
    return compile_task(GOAL, lib.env.matching_schema).segments[0].reward


def poor_skill(lib: SkillLibrary) -> torch.Tensor:
    """The worst of 64 seeded skills on the goal: a deliberately poor start."""
    z = torch.rand(64, lib.skill_dim, generator=torch.Generator().manual_seed(0))
    rets = episode_returns(
        rollout_skills(lib.actor, lib.env, z), [reward_of(lib)], [lib.env.horizon]
    )
    return z[int(rets.argmin())]


@pytest.mark.parametrize("seed", [0, 1])
def test_curve_starts_at_zero_shot_and_rises(tiny_library: SkillLibrary, seed: int) -> None:
    z = poor_skill(tiny_library)
    reward = reward_of(tiny_library)
    zero_shot = eval_return(tiny_library.actor, tiny_library.env, z, reward)
    res = finetune(tiny_library, reward, z, FinetuneConfig(steps=6_000, seed=seed, **FAST))
    steps = [p["step"] for p in res.curve]
    assert steps[0] == 0 and steps == sorted(steps) and steps[-1] >= 6_000
    assert res.zero_shot_return == pytest.approx(zero_shot, rel=1e-6)
    # the library's own actor is untouched
    assert eval_return(tiny_library.actor, tiny_library.env, z, reward) == zero_shot
    assert res.final_return > zero_shot + 0.1 * abs(zero_shot), [
        p["eval_return"] for p in res.curve
    ]
    assert res.final_return == pytest.approx(
        eval_return(res.actor, tiny_library.env, z, reward), rel=1e-6
    )
    assert res.completed and res.updates > 0 and res.reward_scale > 0


def test_same_seed_same_curve_and_progress_can_stop(tiny_library: SkillLibrary) -> None:
    z = poor_skill(tiny_library)
    cfg = FinetuneConfig(steps=2_048, seed=3, **FAST)
    a = finetune(tiny_library, reward_of(tiny_library), z, cfg)
    b = finetune(tiny_library, reward_of(tiny_library), z, cfg)
    assert [p["eval_return"] for p in a.curve] == [p["eval_return"] for p in b.curve]
    seen: list[int] = []

    def stop_after_first(step: int, total: int, point: dict[str, float]) -> bool:
        seen.append(step)
        return step == 0

    c = finetune(tiny_library, reward_of(tiny_library), z, cfg, progress=stop_after_first)
    assert not c.completed and seen == [0, 1008] and len(c.curve) == 2


def test_artifact_roundtrip_and_integrity(tiny_library: SkillLibrary, tmp_path: Path) -> None:
    z = poor_skill(tiny_library)
    res = finetune(
        tiny_library, reward_of(tiny_library), z, FinetuneConfig(steps=1_024, seed=0, **FAST)
    )
    out = write_finetuned(tmp_path / "ft", res, tiny_library, task=GOAL)
    assert not list(tmp_path.glob(".ft.tmp-*"))  # temp dir renamed away
    loaded = load_finetuned(out)
    assert loaded.manifest["kind"] == "finetuned_policy"
    assert loaded.manifest["curve"] == res.curve and loaded.skill == res.skill
    assert loaded.manifest["base_library"]["digest"] == tiny_library.digest
    assert eval_return(loaded.actor, tiny_library.env, z, reward_of(tiny_library)) == pytest.approx(
        res.final_return, rel=1e-6
    )
    with pytest.raises(LibraryError):
        write_finetuned(out, res, tiny_library)  # immutable
    (out / "policy.safetensors").write_bytes(b"garbage")
    with pytest.raises(LibraryIntegrityError):
        load_finetuned(out)


def test_config_checks(tiny_library: SkillLibrary) -> None:
    with pytest.raises(ValueError):
        FinetuneConfig(steps=10, gamma=2.0)
    with pytest.raises(ValueError, match="dims"):
        finetune(tiny_library, reward_of(tiny_library), [0.5], FinetuneConfig(steps=16))


def test_should_stop_is_checked_between_evaluations(tiny_library: SkillLibrary) -> None:
    calls = {"n": 0}

    def stop_soon() -> bool:
        calls["n"] += 1
        return calls["n"] > 10

    res = finetune(
        tiny_library,
        reward_of(tiny_library),
        poor_skill(tiny_library),
        FinetuneConfig(steps=100_000, seed=0, **{**FAST, "eval_every": 50_000}),
        should_stop=stop_soon,
    )
    assert not res.completed and len(res.curve) == 1 and calls["n"] == 11


def test_bc_weight_keeps_the_actor_near_the_starting_skill(tiny_library: SkillLibrary) -> None:
    z = poor_skill(tiny_library)
    reward = reward_of(tiny_library)
    cfg = dict(steps=4_000, seed=0, **FAST)
    free = finetune(tiny_library, reward, z, FinetuneConfig(**cfg))
    held = finetune(tiny_library, reward, z, FinetuneConfig(**cfg, bc_weight=100.0))
    obs = torch.rand(256, 2) * 256 - 128
    zb = z.expand(256, -1)
    with torch.no_grad():
        base = tiny_library.actor(obs, zb)
        drift_free = (free.actor(obs, zb) - base).abs().mean()
        drift_held = (held.actor(obs, zb) - base).abs().mean()
    assert drift_held < drift_free
