"""Matching contexts kept on disk: built once per (library digest, sampling), then loaded.

A matching context (trainer.selection.matching.Matching) is a pure function of the library's bytes and the
sampling config, and building one costs seconds (every Pearson state against every canonical
state through the discriminator). So it is stored as safetensors under
``<root>/<digest>/<sampling key>.safetensors`` with a JSON sidecar holding the file's sha256 and
what it was built from. Both are written to temporary names and renamed into place (atomic on
POSIX), so a reader sees a whole file or none. A file that is missing, unreadable, of another
format, for another digest or sampling, or whose checksum does not match is ignored (and logged):
the context is built again and the file rewritten. Contexts without a tensor form (the vMF
kernel's) are built every time.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
import uuid
from pathlib import Path
from typing import Any

import safetensors.torch as st

from trainer.agents.dads_dynamics import SkillDynamics
from trainer.epic import SamplingConfig
from trainer.epic.cic import CICMatchingContext
from trainer.epic.dads import DADSMatchingContext
from trainer.library.format import SkillLibrary
from trainer.selection.matching import Matching

log = logging.getLogger(__name__)

FORMAT = "1"
STORABLE = (CICMatchingContext, DADSMatchingContext)


def context_path(root: Path, digest: str, sampling: SamplingConfig) -> Path:
    return root / digest / f"{sampling.key()}.safetensors"


def _sidecar(path: Path) -> Path:
    return path.with_suffix(".json")


def _identity(library: SkillLibrary, sampling: SamplingConfig, kind: str) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "digest": library.digest,
        "sampling": sampling.to_dict(),
        "kind": kind,
    }


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def save_context(root: Path, matching: Matching) -> Path | None:
    """Store ``matching``'s context; None for a context without a tensor form."""
    ctx = matching.context
    if not isinstance(ctx, STORABLE):
        return None
    path = context_path(root, matching.library.digest, matching.sampling)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = st.save(ctx.to_tensors())
    meta = _identity(matching.library, matching.sampling, type(ctx).__name__)
    meta["sha256"] = hashlib.sha256(data).hexdigest()
    _atomic_write(path, data)
    _atomic_write(_sidecar(path), json.dumps(meta, sort_keys=True).encode())
    return path


def load_context(root: Path, library: SkillLibrary, sampling: SamplingConfig) -> Matching | None:
    """The stored context of (library, sampling), or None when there is no valid one."""
    path = context_path(root, library.digest, sampling)
    t0 = time.perf_counter()
    try:
        meta = json.loads(_sidecar(path).read_text())
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        log.warning("ignoring the stored context %s: %s", path.name, e)
        return None
    disc = library.discriminator
    kind = DADSMatchingContext if isinstance(disc, SkillDynamics) else CICMatchingContext
    want = _identity(library, sampling, kind.__name__)
    stale = {k: meta.get(k) for k in want} != want
    if stale or hashlib.sha256(data).hexdigest() != meta.get("sha256"):
        log.warning("ignoring the stored context %s: stale or corrupted", path.name)
        return None
    try:
        tensors = st.load(data)
        ctx: CICMatchingContext | DADSMatchingContext = (
            DADSMatchingContext.from_tensors(disc, tensors)
            if isinstance(disc, SkillDynamics)
            else CICMatchingContext.from_tensors(disc, tensors)
        )
    except (KeyError, ValueError, RuntimeError, TypeError) as e:
        log.warning("ignoring the stored context %s: %s", path.name, e)
        return None
    return Matching(library, sampling, ctx, 1e3 * (time.perf_counter() - t0))


def load_or_build(root: Path | None, library: SkillLibrary, sampling: SamplingConfig) -> Matching:
    """The context of (library, sampling): loaded from ``root`` when stored there, else built
    (and stored, when ``root`` is given and writable)."""
    if root is not None:
        loaded = load_context(root, library, sampling)
        if loaded is not None:
            return loaded
    matching = Matching.build(library, sampling)
    if root is not None:
        try:
            save_context(root, matching)
        except OSError as e:  # a read-only cache is no reason to fail a selection
            log.warning("could not store the matching context under %s: %s", root, e)
    return matching
