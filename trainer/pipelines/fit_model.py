"""Fit a fresh dynamics model for an existing library and write it as a new library version.

A CIC library of format 2 keeps a uniform sample of its pretraining transitions
(``transitions.safetensors``), and the dynamics ensemble fitted on them at the end of pretraining
(``trainer.pipelines.train_library``) serves the imagined metrics. ``fit_library_model`` fits that ensemble
again, with another budget or seed, without pretraining again. The new version has the parent's
policy, discriminator, replay and transitions tensors unchanged; the new model with its fit
config and held-out errors (manifest ``dynamics``); the metric recommendation they imply
(``selection``, ``trainer.selection.default_metric``); and its parent (``parent``: the parent's digest,
``"fit": "dynamics"``). Everything else in the manifest is carried over.

A DADS library gets an ensemble the same way (its skill dynamics can imagine alone, but the
ensemble with the policy predicts better; docs/decisions.md). A library that stores no
transitions (format 1) has nothing to fit one on: ``CannotFitModel``.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from trainer.library.format import (
    DYNAMICS,
    FORMAT_VERSION,
    TRANSITIONS,
    LibraryError,
    load_library,
    read_manifest,
    read_tensors,
    write_artifact,
)
from trainer.models.dynamics import (
    DynamicsConfig,
    FitProgressFn,
    FitReport,
    dynamics_entry,
    fit_dynamics,
)
from trainer.models.imagine import rollout_error
from trainer.selection.default_metric import selection_entry

DEFAULT_STEPS = 2_000  # gradient steps per member, as pretraining's dynamics_steps
FIT = "dynamics"  # what a derived version fitted anew (its manifest's parent.fit)

# CannotFitModel codes (the service answers them with a 409 of the same code).
TRANSITIONS_MISSING = "transitions_missing"
TRANSITIONS_INVALID = "transitions_invalid"
UNSUPPORTED_ALGO = "unsupported_algo"


class CannotFitModel(ValueError):
    """A library version a dynamics model cannot be fitted for; ``code`` says why."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def check_fittable(manifest: dict[str, Any], name: str = "the library") -> None:
    """Raise ``CannotFitModel`` unless a dynamics model can be fitted for the version whose
    manifest this is (``name`` names it in the message). Reads the manifest only."""
    algo = manifest.get("algo", "cic")
    if algo not in ("cic", "dads"):
        raise CannotFitModel(UNSUPPORTED_ALGO, f"{name}: no dynamics model for algo {algo!r}")
    if TRANSITIONS not in manifest.get("files", {}):
        fmt = manifest.get("format_version")
        why = (
            f"format {fmt} libraries keep none: pretrain it again"
            if fmt == 1
            else "it was pretrained with model_transitions=0: pretrain it again with "
            "model_transitions > 0"
        )
        raise CannotFitModel(
            TRANSITIONS_MISSING, f"{name} stores no transitions to fit a model on ({why})"
        )


def fit_library_model(
    src: str | os.PathLike[str],
    out: str | os.PathLike[str],
    steps: int = DEFAULT_STEPS,
    seed: int | None = None,
    progress: FitProgressFn | None = None,
) -> tuple[Path, FitReport]:
    """Fit a new dynamics ensemble on the transitions of the library at ``src`` and write the
    new version to ``out`` (atomically; it must not exist). ``steps``: gradient steps per
    member; ``seed``: of the fit (default: the library's own seed); ``progress(step, total)``
    as in ``trainer.models.dynamics.fit_dynamics`` (False stops it: ``InterruptedError``).

    Returns the new version's path and the model's held-out errors. Raises ``CannotFitModel``
    (a ``ValueError``) for a DADS library or one without transitions, ``LibraryError`` for a
    directory that is no valid library, or an ``out`` that exists.
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if Path(out).exists():
        raise LibraryError("it already exists; artifacts are immutable", out)
    manifest, _ = read_manifest(src)
    # Named by its directory's name only: a server's job error must not show its paths.
    check_fittable(manifest, Path(src).name)  # before loading (and verifying) every tensor
    lib = load_library(src)
    cfg = DynamicsConfig(
        steps=steps, seed=int(lib.manifest.get("seed", 0)) if seed is None else seed
    )
    t = lib.transitions
    low, high = lib.env.obs_bounds()
    try:
        model, report = fit_dynamics(
            t["obs"], t["action"], t["next_obs"], low, high, cfg, progress, lib.env.disc_state
        )
    except (KeyError, ValueError) as e:
        raise CannotFitModel(
            TRANSITIONS_INVALID, f"{Path(src).name}: its transitions cannot be fitted on ({e})"
        ) from None
    derived = {k: v for k, v in lib.manifest.items() if k != "files"}
    derived.update(
        format_version=FORMAT_VERSION,
        networks={**lib.manifest["networks"], "dynamics": asdict(model.shape)},
        dynamics=dynamics_entry(
            cfg, report, rollout_error(model, lib.actor, lib.env, seed=cfg.seed)
        ),
        selection=selection_entry(lib.env.name, lib.algo, report.task_r2),
        parent={"digest": lib.digest, "fit": FIT, "created_at": lib.manifest.get("created_at")},
        created_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    tensors = read_tensors(lib.path, lib.manifest)
    tensors[DYNAMICS] = model.to_tensors()
    return write_artifact(out, tensors, derived), report
