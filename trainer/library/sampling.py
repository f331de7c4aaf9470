"""A library's EPIC sampling: its recommendation, a request's overrides, and what it allows.

The manifest's ``matching`` entry records the sampling the library was trained for (the pairs
its discriminator saw, docs/decisions.md); a request may override it. The checks here are the
ones that depend on the library: stored transitions for ``offsets: transitions``, a CIC
discriminator for the vmf reward, and the cap on the vmf kernel's pairs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from trainer.epic import MAX_KERNEL_PAIRS, SamplingConfig
from trainer.library.format import SkillLibrary


def merge_sampling(recommended: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Overrides on top of a library's recommendation. The recommended offsets belong to its
    "local" kind: an override to another kind that says nothing of offsets drops them."""
    merged = {**recommended, **overrides}
    if "offsets" not in overrides and merged.get("kind", "workspace") != "local":
        merged.pop("offsets", None)
    return merged


def sampling_config(
    library: SkillLibrary, overrides: Mapping[str, Any] | None = None, seed: int | None = None
) -> SamplingConfig:
    """The library's recommended sampling, with request overrides and an explicit seed on top."""
    merged = merge_sampling(library.matching, overrides or {})
    if seed is not None:
        merged["seed"] = seed
    return SamplingConfig.from_dict(merged)


def check_offsets_available(sampling: SamplingConfig, has_transitions: bool) -> None:
    """Transition offsets draw on a library's stored pretraining transitions: refuse them
    (ValueError) for a library that has none."""
    if sampling.offsets == "transitions" and not has_transitions:
        raise ValueError(
            "offsets 'transitions' needs a library version that stores pretraining "
            "transitions (replay.safetensors); this one does not: use offsets 'cube'"
        )


def check_skill_reward(sampling: SamplingConfig, is_cic: bool) -> None:
    """The vmf reward transforms CIC's cosine (a DADS library has none) and scores every
    candidate on all N x M canonical pairs, which are capped (ValueError)."""
    if sampling.skill_reward == "logit":
        return
    if not is_cic:
        raise ValueError(
            f"skill_reward {sampling.skill_reward!r} applies to CIC libraries only; "
            "DADS libraries take 'logit' (their own log-ratio reward)"
        )
    if sampling.n_pearson * sampling.n_canonical > MAX_KERNEL_PAIRS:
        raise ValueError(
            f"skill_reward 'vmf' scores every candidate on all canonical pairs: n_pearson x "
            f"n_canonical = {sampling.n_pearson} x {sampling.n_canonical} exceeds "
            f"{MAX_KERNEL_PAIRS}; use fewer canonical samples (16 score like 1024 on planar)"
        )


def transition_offsets(library: SkillLibrary, sampling: SamplingConfig) -> torch.Tensor | None:
    """Displacements s' - s of the library's stored transitions, where the sampling draws on them."""
    check_offsets_available(sampling, bool(library.replay))
    if sampling.offsets != "transitions":
        return None
    return library.replay["s_next"] - library.replay["s"]
