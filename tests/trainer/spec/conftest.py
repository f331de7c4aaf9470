from __future__ import annotations

import pytest
import torch

from trainer.spec import FeatureSchema

PLANAR = FeatureSchema({"pos": 2})
# Tests assert behaviour, not speed (bench/ measures that). A hostile input that hangs is
# stopped by pytest-timeout: ``@HANG_GUARD`` on a test, minutes above anything a loaded
# machine takes, and a failure only when the input really hangs.
HANG_GUARD = pytest.mark.timeout(300)
FETCH = FeatureSchema({"grip": 3, "grip_vel": 3, "block": 3, "block_rel": 3})


def batch(schema: FeatureSchema, n: int = 64, seed: int = 0, dtype: torch.dtype = torch.float64):
    """(s, s_next): half continuous in [-128, 128], half small integers (ties, zeros)."""
    gen = torch.Generator().manual_seed(seed)
    cont = torch.rand(2, n // 2, schema.dim, generator=gen, dtype=dtype) * 256 - 128
    ints = torch.randint(-2, 3, (2, n - n // 2, schema.dim), generator=gen).to(dtype)
    both = torch.cat([cont, ints], dim=1)
    return both[0], both[1]


@pytest.fixture
def planar() -> FeatureSchema:
    return PLANAR


@pytest.fixture
def fetch() -> FeatureSchema:
    return FETCH
