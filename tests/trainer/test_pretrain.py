from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
import torch

from trainer.pipelines.train_library import make_config
from trainer.pretrain.cic import CICConfig, pretrain_cic
from trainer.pretrain.dads import DADSConfig, pretrain_dads
from trainer.pretrain.loop import RewardInputs

from .conftest import TINY, run_cli


def test_learning_happens_discriminator_rises_well_above_chance() -> None:
    cfg = CICConfig(seed=1, **{**TINY, "steps": 12_000})
    result = pretrain_cic(cfg)
    chance = 1.0 / cfg.batch_size
    accs = [m["disc_acc"] for m in result.metrics]
    # The first window starts at chance; within ~350 updates the contrastive accuracy is a
    # multiple of it (4.7x at seed 1; 5x after 700 updates) and the loss is below the
    # uniform-guess loss log(B).
    assert accs[0] < 2 * chance
    assert max(accs) > 3 * chance, accs
    assert min(m["disc_loss"] for m in result.metrics) < math.log(cfg.batch_size) - 0.1


def test_same_seed_same_weights() -> None:
    cfg = CICConfig(seed=3, **{**TINY, "steps": 2_048, "learning_starts": 1_024})
    a, b = pretrain_cic(cfg), pretrain_cic(cfg)
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(pa, pb)
    for pa, pb in zip(a.discriminator.parameters(), b.discriminator.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_start_pair_mode_runs_and_reports_metrics() -> None:
    r = pretrain_cic(CICConfig(seed=0, pair_mode="start", **{**TINY, "steps": 2_048}))
    assert r.updates > 0 and r.metrics
    assert {"disc_acc", "disc_loss", "critic_loss", "reward_apt", "reward_logit"} <= set(
        r.metrics[-1]
    )


def test_progress_callback_can_stop_training() -> None:
    seen = []

    def stop(step: int, total: int, metrics: dict[str, float]) -> bool:
        seen.append(step)
        return False

    r = pretrain_cic(CICConfig(seed=0, **{**TINY, "steps": 6_400}), progress=stop)
    assert not r.completed and len(seen) == 1


def test_dads_learning_happens_skill_dynamics_likelihood_rises() -> None:
    cfg = DADSConfig(seed=0, **{**TINY, "steps": 12_800})
    result = pretrain_dads(cfg)
    nll = [m["dyn_nll"] for m in result.metrics]
    # The dynamics start near a unit Gaussian over the normalised delta (NLL ~2.1); a few hundred
    # updates must cut it clearly (a uniform random action alone has entropy log 4 = 1.39).
    assert nll[-1] < nll[0] - 0.25, nll
    assert {"reward_dads", "critic_loss", "dyn_mse"} <= set(result.metrics[-1])
    same = pretrain_dads(DADSConfig(seed=0, **{**TINY, "steps": 2_048, "learning_starts": 1_024}))
    again = pretrain_dads(DADSConfig(seed=0, **{**TINY, "steps": 2_048, "learning_starts": 1_024}))
    for pa, pb in zip(
        same.discriminator.parameters(), again.discriminator.parameters(), strict=True
    ):
        assert torch.equal(pa, pb)


def test_updates_per_iter_sets_the_replay_ratio() -> None:
    base = {**TINY, "steps": 2_048, "learning_starts": 1_024}
    one = pretrain_cic(CICConfig(seed=0, **base))
    three = pretrain_cic(CICConfig(seed=0, updates_per_iter=3.0, **base))
    half = pretrain_cic(CICConfig(seed=0, updates_per_iter=0.5, **base))
    assert three.updates == 3 * one.updates and half.updates == one.updates // 2


def test_contrastive_logit_pays_nothing_for_what_every_skill_does() -> None:
    from trainer.envs import PLANAR
    from trainer.pretrain.cic import CICObjective

    gen = torch.Generator().manual_seed(0)
    obj = CICObjective(CICConfig(logit_reward="contrastive", apt_weight=0.0), PLANAR)
    s, s_next = torch.randn(16, 2) * 50, torch.randn(16, 2) * 50
    same = torch.rand(1, 4).expand(16, 4)  # one skill for the whole batch: nothing to tell apart
    r, _ = obj.rl_reward(RewardInputs(s, s_next, same), gen)
    torch.testing.assert_close(r, torch.zeros(16), atol=1e-5, rtol=0)
    # with distinct skills it is log q(z|s,s') - log p(z) <= log B, and the positive logit differs
    z = torch.rand(16, 4)
    r, _ = obj.rl_reward(RewardInputs(s, s_next, z), gen)
    assert bool((r <= math.log(16) + 1e-6).all())
    pos = CICObjective(CICConfig(apt_weight=0.0), PLANAR)
    pos.module.load_state_dict(obj.module.state_dict())
    assert not torch.allclose(pos.rl_reward(RewardInputs(s, s_next, z), gen)[0], r)


def test_uniform_start_states_cover_the_workspace() -> None:
    # One iteration of the 32 envs, before any update: the stored states are the start states.
    one = {**TINY, "steps": 32, "learning_starts": 1_024}
    fixed = pretrain_cic(CICConfig(seed=0, **one)).replay["s"]
    uniform = pretrain_cic(CICConfig(seed=0, start_states="uniform", **one)).replay["s"]
    assert torch.equal(fixed, torch.zeros_like(fixed))  # planar's reset: the origin
    assert uniform.shape == (32, 2) and bool((uniform.abs() <= 128.0).all())
    assert float(uniform.std(dim=0).min()) > 40.0  # uniform on [-128, 128] has std 74


def test_uniform_start_states_need_an_env_that_can_be_reset_to_a_state() -> None:
    # Refused when the config is made, before any env is built.
    with pytest.raises(ValueError, match="start_states 'uniform'.*'fetch_reach' cannot"):
        CICConfig(env="fetch_reach", start_states="uniform")
    with pytest.raises(ValueError, match="unknown start_states"):
        CICConfig(start_states="random")  # type: ignore[arg-type]
    assert CICConfig(env="fetch_reach").start_states == "fixed"
    assert CICConfig(env="franka_kitchen", start_states="uniform").start_states == "uniform"


def test_make_config_refuses_unknown_and_mistyped_hyperparameters() -> None:
    cfg = make_config("cic", "planar", temperature=0.1, logit_weight=1)  # an int is a fine float
    assert (cfg.temperature, cfg.logit_weight, cfg.start_states) == (0.1, 1, "uniform")
    with pytest.raises(
        ValueError, match=r"unknown cic hyperparameters \['temprature'\].*temperature"
    ):
        make_config("cic", "planar", temprature=0.1)
    with pytest.raises(ValueError, match="unknown dads hyperparameters"):
        make_config("dads", "planar", apt_weight=0.0)  # CIC only
    with pytest.raises(ValueError, match=r"hyperparameter steps: .*valid integer \(got 1.5\)"):
        make_config("cic", "planar", steps=1.5)
    with pytest.raises(
        ValueError, match=r"hyperparameter temperature: .*valid number \(got 'low'\)"
    ):
        make_config("cic", "planar", temperature="low")
    with pytest.raises(ValueError, match="hyperparameter logit_reward: Input should be 'positive'"):
        make_config("cic", "planar", logit_reward=True)
    # the bounds are the trainer's own (trainer.common.config): the service derives them
    with pytest.raises(ValueError, match="hyperparameter steps: .*less than or equal to 5000000"):
        make_config("cic", "planar", steps=10**9)


def _pretrain_cli(tmp_path: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    tiny = [
        "--set",
        "n_envs=8",
        "--set",
        "batch_size=32",
        "--set",
        "learning_starts=64",
        "--set",
        "buffer_size=512",
        "--set",
        "hidden=16",
        "--set",
        "log_every=5",
        "--set",
        "dynamics_steps=20",
    ]
    out = str(tmp_path / "lib")
    return run_cli(
        "pretrain", "--steps", "256", "--seed", "3", "--out", out, "--no-progress", *tiny, *extra
    )


def test_cli_pretrain_set_reaches_the_library(tmp_path: Path) -> None:
    out = _pretrain_cli(tmp_path, "--set", "temperature=0.1", "--set", "logit_reward=contrastive")
    assert out.returncode == 0, out.stderr
    hp = json.loads((tmp_path / "lib" / "manifest.json").read_text())["hyperparameters"]
    assert (hp["temperature"], hp["logit_reward"], hp["seed"], hp["hidden"]) == (
        0.1,
        "contrastive",
        3,
        16,
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "temprature=0.1"], "unknown cic hyperparameters ['temprature']"),
        (["--set", "seed=4"], "set --seed with its own flag, not --set"),
        (["--set", "temperature"], "expected KEY=VALUE"),
        (
            ["--set", "hidden=wide"],
            "hyperparameter hidden: Input should be a valid integer (got 'wide')",
        ),
        (
            ["--set", "hidden=2"],
            "hyperparameter hidden: Input should be greater than or equal to 4",
        ),
    ],
)
def test_cli_pretrain_set_refuses_bad_settings(
    tmp_path: Path, extra: list[str], message: str
) -> None:
    out = _pretrain_cli(tmp_path, *extra)
    assert out.returncode != 0 and message in out.stderr
    assert not (tmp_path / "lib").exists()  # refused before any training


def test_next_state_discriminator_ignores_the_first_state_and_round_trips(tmp_path: Path) -> None:
    from trainer.library.format import load_library
    from trainer.pipelines.train_library import train_library

    cfg = CICConfig(seed=0, disc_inputs="next", **{**TINY, "steps": 2_048})
    path, result = train_library(cfg, tmp_path / "lib")
    disc = load_library(path).discriminator
    assert not any(k.startswith("state_net.") for k in disc.state_dict())  # nothing unused stored
    gen = torch.Generator().manual_seed(0)
    s, s2 = (torch.rand(64, 2, generator=gen) * 256 - 128 for _ in range(2))
    z = torch.rand(64, 4, generator=gen)
    with torch.no_grad():
        r = disc.reward(s, s2, z)
        assert torch.equal(r, disc.reward(s2, s2, z))  # only the state reached counts
        assert torch.equal(r, result.discriminator.reward(s, s2, z))  # stored as trained
        assert float(r.std()) > 0
    with pytest.raises(ValueError, match="unknown disc_inputs 'both'"):
        CICConfig(disc_inputs="both")  # type: ignore[arg-type]


def test_grouped_exploration_pays_a_small_rare_motion_like_a_large_common_one() -> None:
    from trainer.envs import FRANKA_KITCHEN
    from trainer.pretrain.cic import GroupedAPT

    spec = FRANKA_KITCHEN
    apt = GroupedAPT(spec, k=4)
    low, high = spec.obs_bounds()
    obs = ((low + high) / 2).expand(64, -1).clone()  # everything at rest, the hand still
    assert torch.equal(apt(obs), torch.zeros(64))
    gen = torch.Generator().manual_seed(0)
    kettle, light = spec.feature("kettle"), spec.feature("light")
    # The kettle is knocked 10-30 cm in half the batch; the switch turns 1 cm in one row.
    obs[:32, kettle.start : kettle.stop] += (torch.rand(32, 3, generator=gen) - 0.5) * 0.4
    obs[40, light.start] -= 0.01
    r = apt(obs)
    assert r[40] >= 0.5 * r[:32].median(), (float(r[40]), float(r[:32].median()))
    assert torch.equal(r[41:], torch.zeros(23))  # rows where nothing moved earn nothing
    # Over the discriminator's input as one box, the same switch turn is worth far less than
    # a kettle knock: the reason for the groups.
    from trainer.agents.nets import BoxNormalizer
    from trainer.pretrain.cic import RunningMean, apt_reward

    flat_box = BoxNormalizer(*spec.disc_bounds())
    flat = apt_reward(flat_box(spec.disc_state(obs)), 4, RunningMean())
    assert flat[40] < 0.5 * flat[:32].median(), (float(flat[40]), float(flat[:32].median()))


def test_grouped_exploration_needs_the_full_observation() -> None:
    from trainer.envs import FRANKA_KITCHEN
    from trainer.pretrain.cic import CICObjective

    obj = CICObjective(CICConfig(skill_dim=2), FRANKA_KITCHEN)
    s = torch.zeros(32, FRANKA_KITCHEN.disc_dim)
    with pytest.raises(ValueError, match="full next observation"):
        obj.rl_reward(RewardInputs(s, s, torch.rand(32, 2)), torch.Generator())
    obs = torch.zeros(32, FRANKA_KITCHEN.obs_dim)
    r, terms = obj.rl_reward(RewardInputs(s, s, torch.rand(32, 2), obs_next=obs), torch.Generator())
    assert r.shape == (32,) and "reward_apt" in terms
    # apt_over="disc" puts the entropy back on the discriminator's input: no observation needed
    flat = CICObjective(CICConfig(skill_dim=2, apt_over="disc"), FRANKA_KITCHEN)
    assert flat.grouped_apt is None
    assert flat.rl_reward(RewardInputs(s, s, torch.rand(32, 2)), torch.Generator())[0].shape == (
        32,
    )
    with pytest.raises(ValueError, match="apt_over"):
        CICConfig(apt_over="hands")
