"""Library versions in S3-compatible object storage (``SKILLMATCH_ARTIFACT_URL=s3://bucket/prefix``).

Under ``<prefix>/`` a version has the names of a local version directory,
``<digest>/manifest.json`` and ``<digest>/<file>``; a publish in progress writes
``.tmp/<upload id>/<file>``. The endpoint and credentials are boto3's own (``AWS_ENDPOINT_URL``
or ``AWS_ENDPOINT_URL_S3``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``,
``AWS_DEFAULT_REGION``, ``~/.aws/config``).

Publishing is atomic for readers: every file goes to a fresh temporary key, is then copied
server-side to its final key, the data files first and ``manifest.json`` last, and the
temporary keys are deleted. A version is published iff its manifest key exists, so a writer
killed at any point leaves no visible version: only temporary keys (``cleanup`` removes them
after an age threshold) or data keys without a manifest (the retry overwrites them with the same
bytes).

A published version is immutable: publishing it again is a no-op while its manifest hashes to
the digest and every file it lists is there with its size, unless a reader found its bytes
corrupted (``mark_corrupted`` leaves ``<digest>/.corrupt``). Otherwise it is logged and replaced
from the caller's verified copy. This module moves bytes only: ``service.artifacts`` verifies
every download before it is used.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from service.errors import ServiceError
from trainer.library.format import MANIFEST

log = logging.getLogger(__name__)

TMP = ".tmp"
CORRUPT = ".corrupt"  # a reader's report; files in a manifest never start with a dot
RETRY_AFTER_S = 5


class ArtifactStoreUnavailable(ServiceError):
    """The object storage did not answer, or refused us (not a fault of one version)."""

    status_code = 503
    code = "artifact_store_unavailable"


def _not_found(e: Exception) -> bool:
    from botocore.exceptions import ClientError

    if not isinstance(e, ClientError):
        return False
    err = e.response.get("Error", {})
    status = e.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
    return err.get("Code") in ("NoSuchKey", "404", "NotFound") or status == 404


@contextmanager
def _s3_errors(what: str) -> Iterator[None]:
    """Any failure of the storage itself becomes a 503 naming ``what`` was being done."""
    from botocore.exceptions import BotoCoreError, ClientError

    try:
        yield
    except (BotoCoreError, ClientError) as e:
        log.warning("object storage: %s failed: %s", what, e)
        raise ArtifactStoreUnavailable(
            f"the artifact object storage is unavailable ({what} failed)",
            headers={"Retry-After": str(RETRY_AFTER_S)},
        ) from None


@dataclass(frozen=True)
class Upload:
    """The temporary keys of one publish (alive or abandoned)."""

    upload_id: str
    keys: tuple[str, ...]
    newest: float  # the last modification of any of its keys, epoch seconds


class ObjectStore:
    """One bucket and key prefix. boto3 clients are thread-safe: one is shared."""

    def __init__(self, bucket: str, prefix: str = "", client: Any = None) -> None:
        self.bucket = bucket
        self.prefix = f"{prefix.strip('/')}/" if prefix.strip("/") else ""
        if client is None:
            try:
                import boto3
            except ImportError:
                raise RuntimeError(
                    "SKILLMATCH_ARTIFACT_URL needs boto3: pip install 'skillmatch[scale]'"
                ) from None
            from botocore.config import Config

            client = boto3.client("s3", config=Config(retries={"mode": "standard"}))
        self.client = client

    @classmethod
    def from_url(cls, url: str) -> ObjectStore:
        """``s3://bucket`` or ``s3://bucket/prefix``."""
        parts = urlsplit(url)
        if parts.scheme != "s3" or not parts.netloc or parts.query or parts.fragment:
            raise ValueError(f"SKILLMATCH_ARTIFACT_URL must look like s3://bucket/prefix: {url!r}")
        return cls(parts.netloc, parts.path)

    @property
    def url(self) -> str:
        return f"s3://{self.bucket}/{self.prefix}"

    def key(self, digest: str, name: str) -> str:
        return f"{self.prefix}{digest}/{name}"

    # --- reading -----------------------------------------------------------------------------

    def is_published(self, digest: str) -> bool:
        with _s3_errors("a manifest lookup"):
            try:
                self.client.head_object(Bucket=self.bucket, Key=self.key(digest, MANIFEST))
            except Exception as e:
                if _not_found(e):
                    return False
                raise
        return True

    def _get_bytes(self, key: str) -> bytes | None:
        with _s3_errors("a download"):
            try:
                return bytes(self.client.get_object(Bucket=self.bucket, Key=key)["Body"].read())
            except Exception as e:
                if _not_found(e):
                    return None
                raise

    def _download(self, key: str, dest: Path) -> bool:
        with _s3_errors("a download"):
            try:
                body = self.client.get_object(Bucket=self.bucket, Key=key)["Body"]
            except Exception as e:
                if _not_found(e):
                    return False
                raise
            with dest.open("xb") as f:
                shutil.copyfileobj(body, f, 1 << 20)
                f.flush()
                os.fsync(f.fileno())
        return True

    def download(self, digest: str, dest: Path) -> bool:
        """The version's manifest and the files it lists into the empty directory ``dest``;
        False when it is not published. Unverified: a listed file missing from the bucket, or
        a name that would leave ``dest``, is skipped for the caller's verification to report."""
        if not self._download(self.key(digest, MANIFEST), dest / MANIFEST):
            return False
        raw = (dest / MANIFEST).read_bytes()
        try:
            files = json.loads(raw).get("files")
        except (ValueError, RecursionError, AttributeError):
            return True
        for name in files if isinstance(files, dict) else ():
            if isinstance(name, str) and _safe_name(name):
                self._download(self.key(digest, name), dest / name)
        return True

    # --- writing -----------------------------------------------------------------------------

    def publish(self, digest: str, src: Path, manifest: dict[str, Any]) -> bool:
        """Publish the verified version directory ``src`` as ``digest`` (see the module doc);
        False when it is published intact already."""
        names = [str(n) for n in manifest["files"]]
        problem = self._published_problem(digest, src, names)
        if problem is None:
            return False
        if problem != "unpublished":
            log.warning(
                "published artifact %s is corrupted (%s); replacing it", digest[:12], problem
            )
        tmp = f"{self.prefix}{TMP}/{uuid.uuid4().hex}/"
        uploaded: list[str] = []
        try:
            with _s3_errors("an upload"):
                for name in [*names, MANIFEST]:
                    self._upload(tmp + name, src / name)
                    uploaded.append(tmp + name)
                for name in [*names, MANIFEST]:  # the manifest last: it makes the version visible
                    self.client.copy_object(
                        Bucket=self.bucket,
                        Key=self.key(digest, name),
                        CopySource={"Bucket": self.bucket, "Key": tmp + name},
                    )
        finally:
            self._delete(uploaded)  # best effort: cleanup sweeps what a failure leaves
        if problem != "unpublished":
            self._delete([self.key(digest, CORRUPT)])
        log.info("published artifact %s to %s", digest[:12], self.url)
        return True

    def _upload(self, key: str, path: Path) -> None:
        with path.open("rb") as f:
            self.client.put_object(Bucket=self.bucket, Key=key, Body=f)

    def _published_problem(self, digest: str, src: Path, names: list[str]) -> str | None:
        """None when ``digest`` is published intact, "unpublished" when it is not published,
        else what is wrong with the published copy."""
        with _s3_errors("a listing"):
            sizes = {
                k[len(self.key(digest, "")) :]: size
                for k, size, _ in self._list(self.key(digest, ""))
            }
        if MANIFEST not in sizes:
            return "unpublished"
        if CORRUPT in sizes:
            return "a reader found its bytes corrupted"
        raw = self._get_bytes(self.key(digest, MANIFEST))
        if raw is None:
            return "unpublished"  # removed meanwhile
        if hashlib.sha256(raw).hexdigest() != digest:
            return "its manifest.json does not hash to the digest"
        for name in names:
            if sizes.get(name) != (src / name).stat().st_size:
                return f"{name} is missing or has the wrong size"
        return None

    def mark_corrupted(self, digest: str, reason: str) -> None:
        """Record that a download of ``digest`` failed verification, so that the next publish
        replaces it. Best effort (a reader may have read-only credentials)."""
        try:
            with _s3_errors("a corruption report"):
                self.client.put_object(
                    Bucket=self.bucket, Key=self.key(digest, CORRUPT), Body=reason.encode()
                )
        except ArtifactStoreUnavailable:
            pass

    # --- clean-up ----------------------------------------------------------------------------

    def _list(self, prefix: str) -> Iterator[tuple[str, int, float]]:
        """(key, size, last modified in epoch seconds) of every key below ``prefix``."""
        pages = self.client.get_paginator("list_objects_v2")
        for page in pages.paginate(Bucket=self.bucket, Prefix=prefix):
            for obj in page.get("Contents", []):
                yield str(obj["Key"]), int(obj["Size"]), obj["LastModified"].timestamp()

    def uploads(self) -> list[Upload]:
        """Every publish whose temporary keys are still there."""
        root = f"{self.prefix}{TMP}/"
        by_id: dict[str, list[tuple[str, float]]] = {}
        with _s3_errors("a listing"):
            for key, _, modified in self._list(root):
                by_id.setdefault(key[len(root) :].split("/", 1)[0], []).append((key, modified))
        return [
            Upload(uid, tuple(k for k, _ in items), max(m for _, m in items))
            for uid, items in sorted(by_id.items())
        ]

    def cleanup(self, max_age_s: float) -> int:
        """Remove the temporary keys of publishes not written to for ``max_age_s`` (their
        writer is gone: one that is alive adds a key per file); the number removed."""
        now = time.time()
        stale = [u for u in self.uploads() if now - u.newest >= max_age_s]
        for u in stale:
            self._delete(list(u.keys))
        if stale:
            log.info("removed %d abandoned uploads from %s", len(stale), self.url)
        return len(stale)

    def _delete(self, keys: list[str]) -> None:
        for i in range(0, len(keys), 1000):  # DeleteObjects takes at most 1000 keys
            batch = [{"Key": k} for k in keys[i : i + 1000]]
            try:
                with _s3_errors("a delete"):
                    self.client.delete_objects(
                        Bucket=self.bucket, Delete={"Objects": batch, "Quiet": True}
                    )
            except ArtifactStoreUnavailable:
                pass  # logged; what is left is swept later


def _safe_name(name: str) -> bool:
    return "/" not in name and "\\" not in name and not name.startswith(".") and name != MANIFEST


def remote_store(url: str | None) -> ObjectStore | None:
    """The object store of ``SKILLMATCH_ARTIFACT_URL``, or None (local only) when it is unset."""
    return ObjectStore.from_url(url) if url else None
