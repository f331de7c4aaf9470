from __future__ import annotations

import math

import torch

from trainer.pretrain_cic import CICConfig, pretrain_cic

from .conftest import TINY


def test_learning_happens_discriminator_rises_well_above_chance() -> None:
    cfg = CICConfig(seed=1, **{**TINY, "steps": 24_000})
    result = pretrain_cic(cfg)
    chance = 1.0 / cfg.batch_size
    accs = [m["disc_acc"] for m in result.metrics]
    # The first window starts at chance; within ~700 updates the contrastive accuracy is a
    # multiple of it and the loss is below the uniform-guess loss log(B).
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
    assert {"disc_acc", "disc_loss", "critic_loss", "reward_apt", "reward_logit"} <= set(r.metrics[-1])


def test_progress_callback_can_stop_training() -> None:
    seen = []

    def stop(step: int, total: int, metrics: dict[str, float]) -> bool:
        seen.append(step)
        return False

    r = pretrain_cic(CICConfig(seed=0, **{**TINY, "steps": 6_400}), progress=stop)
    assert not r.completed and len(seen) == 1
