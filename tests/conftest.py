"""Fixtures shared by every test package (keep this small)."""

from __future__ import annotations

import fcntl
import os
import tempfile
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

from tests.s3_support import S3Server, moto_server

if TYPE_CHECKING:
    from tests.service.support import Databases

PG_ENV = "SKILLMATCH_TEST_PG_URL"
# The local CLI keeps matching contexts under ~/.cache by default: not the tests' to fill.
os.environ.setdefault("SKILLMATCH_CONTEXT_CACHE", tempfile.mkdtemp(prefix="skillmatch-contexts-"))
# The servers' matching contexts, shared by every server this test process starts (as replicas
# may share one): a context is a pure function of (digest, sampling), so only the first server
# to select on a library builds it. tests/service/test_contexts.py checks the default place.
os.environ.setdefault("SKILLMATCH_CONTEXT_DIR", tempfile.mkdtemp(prefix="skillmatch-served-"))
# One intra-op thread in the test process and in every CLI, server and worker it starts (the
# servers already ask for one): a test process and its server share two cores, and torch ops
# split over threads that wait on each other slow down severalfold when a core is taken
# (test_cli_evaluate_...: 5 s with one thread, 11-52 s with two next to another process).
# Set before anything imports torch (this conftest is loaded first).
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")


# The longest test files first: pytest-xdist (--dist loadfile --no-loadscope-reorder, the
# Makefile's) hands files to its workers in collection order, so with these at the front the
# run ends on short files instead of one worker finishing a long one alone while the other
# idles (longest-first scheduling). From
# --durations on a quiet machine (2026-12-25); a stale list costs balance, never correctness.
LONGEST_FIRST = (
    "tests/jobs/test_workers.py",
    "tests/service/test_api.py",
    "tests/service/test_schemathesis.py",
    "tests/jobs/test_ray.py",
    "tests/integration/test_crash.py",
    "tests/service/test_request_limits.py",
    "tests/trainer/test_pretrain.py",
    "tests/trainer/test_fetch.py",
    "tests/jobs/test_api.py",
    "tests/clients/test_readme.py",
    "tests/service/test_scenes.py",
    "tests/trainer/test_evaluate.py",
    "tests/trainer/test_long_horizon.py",
    "tests/service/test_migrations.py",
    "tests/jobs/test_sweeps.py",
    "tests/service/test_contexts.py",
    "tests/service/test_kitchen_service.py",
    "tests/clients/test_install.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = [p for p in LONGEST_FIRST if not (config.rootpath / p).is_file()]
    if missing:  # a renamed file: keep the list true
        raise pytest.UsageError(f"tests/conftest.py LONGEST_FIRST names no file: {missing}")
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.partition("::")[0], len(rank)))  # stable


@pytest.fixture(scope="session")
def library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real skill library: the shipped default when it exists, else one trained once
    per session (about 20-30 s of CPU)."""
    from trainer.assets import default_library_path

    shipped = default_library_path("planar")
    if (shipped / "manifest.json").is_file():
        return shipped
    from trainer.pipelines.train_library import train_library
    from trainer.pretrain.cic import CICConfig

    out = tmp_path_factory.mktemp("service-lib") / "planar-small"
    path, _ = train_library(CICConfig(steps=12000, learning_starts=2048), out)
    return path


@pytest.fixture(scope="session")
def pg_url() -> str | None:
    """Admin URL of the PostgreSQL server (CI: scripts/ensure_postgres.sh), or None."""
    return os.environ.get(PG_ENV) or None


@pytest.fixture(scope="session")
def databases(tmp_path_factory: pytest.TempPathFactory, pg_url: str | None) -> Iterator[Databases]:
    """Throw-away databases (``tests.service.support.Databases``) for the session, each test
    module making its own; all dropped at the end."""
    from tests.service.support import Databases

    dbs = Databases(tmp_path_factory.mktemp("dbs"), pg_url)
    yield dbs
    dbs.drop_all()


def built_once(
    tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], Path]
) -> Path:
    """``build(out)`` (a fresh directory ``out``; it returns the path it wrote) once per test
    run, for session fixtures that train: the pytest-xdist workers of one run share the result
    (the first to get the lock builds it, the others wait and reuse it), a plain run builds it
    in its own temporary directory. Tests treat the result as read-only, as they already must
    with a session fixture."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # the run's directory, above each worker's own
    done = root / f"{name}.built"
    with (root / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if done.is_file():
            return Path(done.read_text())
        out = Path(tempfile.mkdtemp(prefix=f"{name}-", dir=root))
        path = build(out)
        done.write_text(str(path))
        return path


@pytest.fixture(scope="session")
def tiny_library_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (tiny-budget) CIC library written through the normal artifact path (format 2:
    transitions and a dynamics model), trained once per run for every package (a few
    seconds): tests.trainer.conftest.TINY at seed 0."""
    from tests.trainer.conftest import TINY
    from trainer.pipelines.train_library import train_library
    from trainer.pretrain.cic import CICConfig

    return built_once(
        tmp_path_factory,
        "tiny-cic",
        lambda out: train_library(CICConfig(seed=0, **TINY), out / "tiny")[0],
    )


def train_tiny_mujoco(cfg: Any, out: Path, error_skills: int = 4) -> Path:
    """``train_library(cfg, out)`` for a tiny MuJoCo run: writing a library measures its model's
    error on fresh env rollouts of 32 skills (for the manifest; no test reads it), which on
    MuJoCo is most of a tiny run. ``error_skills`` still run that path end to end."""
    import trainer.pipelines.train_library as train_library_module

    with pytest.MonkeyPatch.context() as mp:
        err = partial(train_library_module.rollout_error, n_skills=error_skills)
        mp.setattr(train_library_module, "rollout_error", err)
        return train_library_module.train_library(cfg, out)[0]


@pytest.fixture(scope="session")
def tiny_kitchen_library(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny-budget CIC library on Franka Kitchen (real MuJoCo, 48 env steps, with transitions
    and a dynamics model), built once per run for the trainer's and the service's tests."""
    from trainer.pipelines.train_library import make_config

    cfg = make_config(
        "cic",
        "franka_kitchen",
        steps=48,
        learning_starts=16,
        n_envs=2,
        batch_size=32,
        buffer_size=500,
        hidden=32,
        log_every=5,
        dynamics_steps=20,
    )
    return built_once(
        tmp_path_factory, "tiny-kitchen-cic", lambda out: train_tiny_mujoco(cfg, out / "kitchen", 2)
    )


@pytest.fixture(scope="session")
def s3(tmp_path_factory: pytest.TempPathFactory) -> Iterator[S3Server]:
    """A real S3-compatible server (moto's, its own process on loopback) with one bucket; the
    AWS_* variables point at it from here on, in this process and in the ones it starts. Tests
    keep apart by prefix (``S3Server.new_url``)."""
    with moto_server(tmp_path_factory.mktemp("s3")) as server:
        yield server
