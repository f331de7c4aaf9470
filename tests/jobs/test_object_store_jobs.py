"""A job worker killed (SIGKILL) while it uploads its pretrained library to object storage (a
real S3-compatible server, moto's, on loopback): no version is visible, and the retry, by a
worker on another host (its own empty cache), registers exactly one, published and verified."""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import pytest
from sqlalchemy import update

from service.artifacts import ArtifactStore
from service.config import Settings
from service.jobs.models import SUCCEEDED, Job
from service.jobs.worker import Worker
from service.object_store import remote_store
from service.state import ServiceState
from tests.jobs.test_queue import add, row
from tests.jobs.test_sweeps import _lineages
from tests.jobs.test_workers import FLEET_HP
from tests.s3_support import S3Server, kill_after_first_upload
from tests.service.support import migrated

WORKER = """
from service.config import Settings
from service.jobs.worker import Worker
from service.state import ServiceState

state = ServiceState.create(Settings(register_default=False, warm_contexts=False))
Worker(state, "doomed").run_once()
"""


@pytest.mark.slow
def test_a_worker_killed_mid_upload_leaves_no_version_and_the_retry_registers_once(
    s3: S3Server, tmp_path: Path
) -> None:
    url = s3.new_url("jobkill")
    db_url = migrated(f"sqlite:///{tmp_path / 'skillmatch.db'}")
    settings = {"database_url": db_url, "artifact_url": url, "lease_seconds": 2.0}
    state = ServiceState.create(
        Settings(data_dir=tmp_path / "host2", register_default=False, **settings)
    )
    try:
        params = {"steps": 256, "library": "s3lib", "env": "planar", "skill_dim": 4}
        job_id = add(state, params={**params, "seed": 0, "hyperparameters": FLEET_HP})
        env = {
            "SKILLMATCH_DATABASE_URL": db_url,
            "SKILLMATCH_DATA_DIR": str(tmp_path / "host1"),
            "SKILLMATCH_ARTIFACT_URL": url,
        }
        kill_after_first_upload(WORKER, env=env)  # trained, registering: one object uploaded
        assert _lineages(state, job_id) == []  # no version is visible
        assert [k for k in s3.keys(url) if not k.startswith(".tmp/")] == []
        # The lease runs out; a worker on another host takes the job over.
        past = dt.datetime.now(dt.UTC) - dt.timedelta(seconds=30)
        with state.sessions() as s:
            s.execute(update(Job).where(Job.id == job_id).values(heartbeat_at=past))
            s.commit()
        assert Worker(state, "survivor").run_once() == SUCCEEDED
        r = row(state, job_id)
        assert r.attempt == 2 and r.result is not None and r.result["created"]
        (lineage,) = _lineages(state, job_id)  # registered once
        assert lineage["attempt"] == 2
        digest = r.result["digest"]
        fresh = ArtifactStore(tmp_path / "host3", remote_store(url))  # an empty cache
        assert fresh.verify(digest)["training"]["env_steps"] >= 256
    finally:
        state.close()
