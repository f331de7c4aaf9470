"""Non-finite and degenerate rewards (issue 16, case 5): a NaN correlation is never distance 0,
a reward that is not finite or constant on the sampled states is a DegenerateReward that says
which, and a target outside its feature's range is a warning."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import pytest
import torch

import trainer.selection.imagined_metric as imagined_module
from trainer.epic import (
    CICMatchingContext,
    DegenerateReward,
    SamplingConfig,
    batched_pearson_rho,
    make_samples,
    pearson_distance_batched,
    rho_to_distance,
)
from trainer.epic.degenerate import check_canonical, check_pairs, check_values
from trainer.library.format import SkillLibrary, load_library
from trainer.library.sampling import sampling_config
from trainer.selection.matching import Matching, select_for_task
from trainer.selection.result import TaskSelection
from trainer.spec import compile_task

from .test_epic import HIGH, LOW, make_disc, r_goal, small_cfg

PLANAR = {"pos": 2}


# --- the distance: NaN is the worst, never 0 ---------------------------------------------------


def test_nan_rho_is_infinite_distance_and_finite_rho_unchanged() -> None:
    rho = torch.tensor([math.nan, 1.0, 1.0 + 1e-12, 0.0, -1.0, 0.3], dtype=torch.float64)
    d = rho_to_distance(rho)
    assert math.isinf(float(d[0])) and float(d[0]) > 0
    expected = [0.0, 0.0, math.sqrt(0.5), 1.0, math.sqrt(0.35)]
    torch.testing.assert_close(d[1:], torch.tensor(expected, dtype=torch.float64))


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_vector_has_nan_correlation(bad: float) -> None:
    a = torch.randn(3, 50, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    b = torch.randn(50, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    a[1, 7] = bad
    rho = batched_pearson_rho(a, b)
    assert torch.isnan(rho[1]) and torch.isfinite(rho[[0, 2]]).all()
    d = pearson_distance_batched(a, b)
    assert math.isinf(float(d[1])) and bool((d[[0, 2]] < 1.0).all())
    b_bad = b.clone()
    b_bad[0] = bad  # the external side: every row is NaN
    assert torch.isnan(batched_pearson_rho(a, b_bad)).all()


def test_cic_matcher_scores_a_non_finite_reward_as_worst() -> None:
    disc = make_disc()
    ctx = CICMatchingContext.build(disc, make_samples(LOW, HIGH, small_cfg(), dtype=torch.float64))
    z = torch.rand(5, 3, dtype=torch.float64)
    for value in (math.nan, math.inf):
        c = torch.randn(ctx.samples.n, dtype=torch.float64)
        c[3] = value
        loss = ctx.task(c).loss(z)
        assert torch.isinf(loss).all() and bool((loss > 0).all()), loss
    # A finite reward keeps the paper's numbers (a real distance in [0, 1]).
    fine = ctx.task_for_reward(r_goal).loss(z)
    assert bool(((fine >= 0) & (fine <= 1)).all())


# --- the reward check ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("values", "kind", "bad"),
    [
        ([1.0, math.nan, 2.0, math.inf], "non_finite", 2),
        ([-math.inf] * 4, "non_finite", 4),
        ([3.5] * 4, "constant", 4),
        ([0.0] * 4, "constant", 4),
    ],
)
def test_check_values_says_which(values: list[float], kind: str, bad: int) -> None:
    with pytest.raises(DegenerateReward) as info:
        check_values(torch.tensor(values, dtype=torch.float32))
    err = info.value
    assert err.kind == kind and err.bad == bad and err.total == 4
    if kind == "non_finite":
        assert f"not finite on {bad} of 4 sampled states" in str(err)
    else:
        assert "constant over the sampled states" in str(err) and "matches equally" in str(err)
    again = pickle.loads(pickle.dumps(err.at("reward")))
    assert again.to_dict() == {**err.to_dict(), "location": "reward"}
    assert str(again).startswith("reward: ")


def test_check_values_accepts_a_varying_finite_reward() -> None:
    check_values(torch.linspace(-1, 1, 100))
    check_values(torch.tensor([1.0, 1.0, 1.0, 1.0 + 1e-3]))


@pytest.mark.parametrize(
    "src",
    ["-dist(pos, [1e308, 1e308])", "pos.x / 0", "log(-abs(pos.x) - 1)", "exp(exp(exp(pos.x)))"],
)
def test_issue_rewards_are_not_finite_on_the_samples(src: str) -> None:
    reward = compile_task({"reward": src}, PLANAR).reward
    smp = make_samples(LOW, HIGH, small_cfg("workspace", n=256)).to(torch.float32)
    with pytest.raises(DegenerateReward) as info:
        check_pairs(reward, smp)
    assert info.value.kind == "non_finite" and 0 < (info.value.bad or 0) <= 256


def test_check_canonical_non_finite_around_finite_pairs() -> None:
    # Finite on the box, NaN outside it: gaussian canonical states leave the box.
    reward = compile_task({"reward": "sqrt(128 - abs(pos.x))"}, PLANAR).reward
    cfg = SamplingConfig(kind="gaussian", n_pearson=64, n_canonical=48, gaussian_sigma=8.0)
    smp = make_samples(LOW, HIGH, cfg, dtype=torch.float64)
    check_pairs(reward, smp)
    from trainer.epic import canonicalize

    with pytest.raises(DegenerateReward) as info:
        check_canonical(canonicalize(reward, smp))
    assert info.value.kind == "canonical_non_finite"


def test_check_canonical_constant() -> None:
    with pytest.raises(DegenerateReward) as info:
        check_canonical(torch.full((64,), -0.25, dtype=torch.float64))
    assert info.value.kind == "canonical_constant"
    check_canonical(torch.linspace(0, 1, 64, dtype=torch.float64))


# --- selection: refused once per task, located, warnings ---------------------------------------


@pytest.fixture(scope="module")
def planar_library(library_path: Path) -> SkillLibrary:
    return load_library(library_path)


@pytest.fixture(scope="module")
def planar_matching(planar_library: SkillLibrary) -> Matching:
    cfg = sampling_config(planar_library, {"n_pearson": 256, "n_canonical": 64})
    return Matching.build(planar_library, cfg)


def _select(m: Matching, task: dict, **kw: object) -> TaskSelection:
    compiled = compile_task(task, m.library.env.matching_schema)
    return select_for_task(m, compiled, "random", n_candidates=64, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("task", "kind", "where"),
    [
        ({"reward": "-dist(pos, [1e308, 1e308])"}, "non_finite", "reward"),
        ({"reward": "log(-abs(pos.x) - 1)"}, "non_finite", "reward"),
        ({"reward": "2"}, "constant", "reward"),
        ({"reward": "where(pos.x > 1000, 1, 0)"}, "constant", "reward"),
        (
            {
                "waypoints": [
                    {"goal": {"feature": "pos", "target": [10, 10]}, "steps": 10},
                    {"reward": "pos.x / 0", "steps": 10},
                ]
            },
            "non_finite",
            "waypoints[1].reward",
        ),
    ],
)
def test_select_refuses_a_degenerate_reward(
    planar_matching: Matching, task: dict, kind: str, where: str
) -> None:
    with pytest.raises(DegenerateReward) as info:
        _select(planar_matching, task)
    assert info.value.kind == kind and info.value.location == where
    assert str(info.value).startswith(f"{where}: the reward is ")


@pytest.mark.parametrize("metric", ["epic", "l2", "imagined"])
def test_select_refuses_a_constant_reward_under_every_metric(
    planar_matching: Matching, metric: str
) -> None:
    with pytest.raises(DegenerateReward) as info:
        _select(planar_matching, {"reward": "1 + 0 * pos.x"}, metric=metric)
    assert info.value.kind == "constant"


def test_target_outside_the_workspace_is_a_warning(planar_matching: Matching) -> None:
    far = _select(planar_matching, {"goal": {"feature": "pos", "target": [500, 500]}})
    assert len(far.warnings) == 1 and far.to_dict()["warnings"] == far.warnings
    text = far.warnings[0]
    assert text.startswith("goal: the target [500, 500] is outside the range of 'pos'")
    assert "planar" in text and "[-128, 128]" in text
    assert math.isfinite(far.segments[0].loss)
    near = _select(planar_matching, {"goal": {"feature": "pos", "target": [100, -100]}})
    assert near.warnings == [] and near.to_dict()["warnings"] == []
    seq = _select(
        planar_matching,
        {
            "waypoints": [
                {"reward": "-dist(pos, [0, -300]) - dist1(pos.x, 200)", "steps": 10},
                {"goal": {"feature": "pos", "target": [10, 10]}, "steps": 10},
            ]
        },
    )
    assert [w.split(":")[0] for w in seq.warnings] == ["waypoints[0].reward"] * 2


def test_a_reward_not_finite_on_imagined_states_never_gives_a_nan_pick(
    planar_matching: Matching, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Imagined returns that are NaN for some candidates rank them worst; NaN for all is a
    DegenerateReward, not a pick."""

    def partly_nan(library: object, reward: object, steps: int, start: object = None, **kw: object):  # noqa: ANN202
        def loss(z: torch.Tensor) -> torch.Tensor:
            out = z.sum(dim=-1).double()
            return torch.where(z[:, 0] > 0.5, torch.full_like(out, math.nan), out)

        return loss

    monkeypatch.setattr(imagined_module, "imagined_loss", partly_nan)
    sel = _select(
        planar_matching, {"goal": {"feature": "pos", "target": [50, 50]}}, metric="imagined"
    )
    assert math.isfinite(sel.segments[0].loss) and sel.segments[0].skill[0] <= 0.5

    def all_nan(library: object, reward: object, steps: int, start: object = None, **kw: object):  # noqa: ANN202
        return lambda z: torch.full((z.shape[0],), math.nan, dtype=torch.float64)

    monkeypatch.setattr(imagined_module, "imagined_loss", all_nan)
    with pytest.raises(DegenerateReward) as info:
        _select(
            planar_matching, {"goal": {"feature": "pos", "target": [50, 50]}}, metric="imagined"
        )
    assert info.value.kind == "no_finite_loss" and info.value.location == "goal"
