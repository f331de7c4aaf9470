"""Matching contexts in the service: the sampling a request may ask for, the context of
(library version, sampling) from memory, the artifact store's stored contexts
(trainer.runtime.context_store) or a build, and the warm-up that prepares a new version's recommended
context before its first /select."""

from __future__ import annotations

import logging
import threading
from collections.abc import Mapping
from typing import Any

from service.errors import Invalid
from service.state import CachedMatching, ServiceState
from trainer.epic import SamplingConfig
from trainer.library.format import REPLAY, SkillLibrary
from trainer.library.sampling import check_offsets_available, check_skill_reward, merge_sampling
from trainer.runtime.context_store import load_or_build

log = logging.getLogger(__name__)

MAX_CONTEXT_PAIRS = 1 << 22  # n_pearson * n_canonical: bounds the cost of one context build


def checked_sampling(manifest: Mapping[str, Any], overrides: Mapping[str, Any]) -> SamplingConfig:
    """A library version's recommended sampling with request overrides, validated and
    size-capped (422). The manifest also says whether the version stores the pretraining
    transitions ``offsets: "transitions"`` draws on, and whether it is a CIC library, the only
    kind ``skill_reward: "vmf"`` applies to."""
    try:
        cfg = SamplingConfig.from_dict(merge_sampling(manifest.get("matching", {}), overrides))
        check_offsets_available(cfg, REPLAY in manifest.get("files", {}))
        check_skill_reward(cfg, is_cic=manifest.get("algo", "cic") == "cic")
    except (ValueError, TypeError) as e:
        raise Invalid(f"invalid sampling: {e}", code="invalid_sampling") from None
    if cfg.n_pearson * cfg.n_canonical > MAX_CONTEXT_PAIRS:
        raise Invalid(
            f"sampling.n_pearson * sampling.n_canonical must be at most {MAX_CONTEXT_PAIRS}",
            code="invalid_sampling",
        )
    return cfg


def matching_for(
    state: ServiceState, digest: str, library: SkillLibrary, sampling: SamplingConfig
) -> tuple[CachedMatching, bool]:
    """The cached matching context for (library version, sampling config): in memory, else
    loaded from the artifact store's contexts (trainer.runtime.context_store), else built and stored."""
    return state.matchings.get_or_create(
        (digest, sampling.key()),
        lambda: CachedMatching.wrap(
            load_or_build(state.context_root, library, sampling), state.metrics
        ),
    )


def start_warming(state: ServiceState, digest: str) -> None:
    """``warm_context`` in a daemon thread (at start-up: the server answers at once)."""
    threading.Thread(
        target=warm_context, args=(state, digest), name=f"warm-{digest[:8]}", daemon=True
    ).start()


def warm_context(state: ServiceState, digest: str) -> None:
    """Load or build (and store) the recommended matching context of a version, so that its
    first /select does not wait for it: part of a registration (upload, import, a job's) before
    it answers, and in the background at start-up."""
    try:
        library = state.libraries.get(digest)
        sampling = checked_sampling(library.manifest, {})
        _, cached = matching_for(state, digest, library, sampling)
        log.info("matching context of %s ready (%s)", digest[:12], "cached" if cached else "new")
    except Exception as e:  # noqa: BLE001 - a warm-up failure is the next /select's to report
        log.warning("could not prepare the matching context of %s: %s", digest[:12], e)
