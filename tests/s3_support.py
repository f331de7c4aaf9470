"""A real S3-compatible server for the tests: moto's standalone server, in a process of its own
on a free loopback port (``tests/conftest.py``'s ``s3`` fixture starts one per session)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from service.devserver import HOST, free_port

# The head of a child process's script: its first upload to object storage prints "uploaded
# one" and then stalls, so that the test can SIGKILL the writer mid-upload.
STALL_AFTER_FIRST_UPLOAD = """
import time
from service.object_store import ObjectStore

real_upload = ObjectStore._upload
uploads = [0]


def upload_then_stall(self, key, path):
    real_upload(self, key, path)
    uploads[0] += 1
    if uploads[0] == 1:
        print("uploaded one", flush=True)
        time.sleep(600)


ObjectStore._upload = upload_then_stall
"""
ROOT = Path(__file__).resolve().parents[1]


def kill_after_first_upload(script: str, *args: str, env: Mapping[str, str]) -> None:
    """Run ``script`` (with ``args``) in a child Python whose first upload stalls
    (``STALL_AFTER_FIRST_UPLOAD``), from the repository root, with ``env`` over this
    process's environment and one thread; SIGKILL it once that first object is uploaded."""
    child = subprocess.Popen(
        [sys.executable, "-c", STALL_AFTER_FIRST_UPLOAD + script, *args],
        cwd=ROOT,
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        assert child.stdout is not None
        line = child.stdout.readline()  # blocks until the first object is uploaded (or exit)
        assert line == b"uploaded one\n", line + child.stdout.read()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=30)


BUCKET = "skillmatch-test"
REGION = "us-east-1"


@dataclass
class S3Server:
    proc: subprocess.Popen[bytes]
    endpoint: str
    bucket: str
    env: dict[str, str]

    def client(self) -> Any:
        import boto3

        return boto3.client("s3", endpoint_url=self.endpoint, region_name=REGION)

    def new_url(self, tag: str = "t") -> str:
        """An ``s3://`` URL under a prefix no other test uses."""
        return f"s3://{self.bucket}/{tag}-{uuid.uuid4().hex[:8]}"

    def keys(self, url: str, below: str = "") -> list[str]:
        """Every key under ``url``'s prefix (and then ``below``), relative to the prefix."""
        prefix = url.removeprefix(f"s3://{self.bucket}/").strip("/") + "/"
        pages = self.client().get_paginator("list_objects_v2")
        out = []
        for page in pages.paginate(Bucket=self.bucket, Prefix=prefix + below):
            out += [str(o["Key"])[len(prefix) :] for o in page.get("Contents", [])]
        return sorted(out)

    def read(self, url: str, key: str) -> bytes:
        prefix = url.removeprefix(f"s3://{self.bucket}/").strip("/") + "/"
        body = self.client().get_object(Bucket=self.bucket, Key=prefix + key)["Body"]
        return bytes(body.read())

    def write(self, url: str, key: str, data: bytes) -> None:
        prefix = url.removeprefix(f"s3://{self.bucket}/").strip("/") + "/"
        self.client().put_object(Bucket=self.bucket, Key=prefix + key, Body=data)

    def delete(self, url: str, key: str) -> None:
        prefix = url.removeprefix(f"s3://{self.bucket}/").strip("/") + "/"
        self.client().delete_object(Bucket=self.bucket, Key=prefix + key)


def _wait(proc: subprocess.Popen[bytes], endpoint: str, log: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"moto's server exited with {proc.returncode}:\n{log.read_text()}")
        try:
            if httpx.get(endpoint, timeout=1.0).status_code < 500:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.05)
    proc.kill()
    raise RuntimeError(f"moto's server did not answer in {timeout} s:\n{log.read_text()}")


@contextmanager
def moto_server(tmp: Path, timeout: float = 30.0) -> Iterator[S3Server]:
    """Start ``python -m moto.server`` on loopback, create the bucket and point the AWS_*
    variables of this process (and so of every child it starts) at it, with fake
    credentials; everything is undone at the end."""
    port = free_port()
    endpoint = f"http://{HOST}:{port}"
    log = tmp / "moto.log"
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "moto.server", "-H", HOST, "-p", str(port)],
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    env = {
        "AWS_ENDPOINT_URL": endpoint,
        "AWS_ENDPOINT_URL_S3": endpoint,
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": REGION,
        # Nothing from the user's own AWS set-up.
        "AWS_CONFIG_FILE": str(tmp / "no-config"),
        "AWS_SHARED_CREDENTIALS_FILE": str(tmp / "no-credentials"),
    }
    unset = ("AWS_SESSION_TOKEN", "AWS_PROFILE", "AWS_REGION")
    saved = {k: os.environ.get(k) for k in [*env, *unset]}
    try:
        _wait(proc, endpoint, log, timeout)
        os.environ.update(env)
        for k in unset:
            os.environ.pop(k, None)
        server = S3Server(proc, endpoint, BUCKET, env)
        server.client().create_bucket(Bucket=BUCKET)
        yield server
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
