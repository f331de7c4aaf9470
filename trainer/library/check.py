"""Strict checks of a skill-library artifact, before anything trusts it.

A registration (and the first load of a stored version) reads an artifact through
``check_library``: the manifest is bounded in size and depth, strict UTF-8 JSON without NaN or
overflowing numbers, and typed by a schema (sizes within caps, a known env and algo, the kind a
skill library); every safetensors header is parsed here (bounded length, offsets inside the
file, tensors back to back) and each tensor's dtype and shape compared with what the
manifest's networks imply, built on the meta device so that no shape costs memory. Then the
checksums are verified and the library built by ``build_library``, the code ``load_library``
(and so ``/select``) runs. Failures are ``ArtifactInvalid``, naming the file and field at fault
and never a path. Trainer-only: no ``service`` import; never unpickles.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from torch import nn

from trainer.agents.actor_critic import PolicyShape, SkillActor
from trainer.envs import ENV_SPECS, EnvSpec
from trainer.library.files import (
    MAX_MANIFEST_BYTES,
    ArtifactInvalid,
    TensorInfo,
    parse_json,
    read_manifest_bytes,
    read_safetensors_header,
    regular,
)
from trainer.library.format import (
    ALGOS,
    DISCRIMINATOR,
    DYNAMICS,
    MANIFEST,
    POLICY,
    READABLE_FORMATS,
    REPLAY,
    TRANSITIONS,
    LibraryError,
    SkillLibrary,
    build_library,
    sha256_file,
)
from trainer.library.sampling import sampling_config
from trainer.models.dynamics import DynamicsEnsemble, EnsembleShape

# Far above every trained library (hidden 64-256, skill_dim 2-16); a network at the cap is
# ~4 MB a layer, so one version can never make /select allocate gigabytes.
MAX_SKILL_DIM = 256
MAX_HIDDEN = 1024
MAX_IO_DIM = 1024
MAX_MEMBERS = 16
MAX_COMPONENTS = 64
LIBRARY_FILES = (POLICY, DISCRIMINATOR, REPLAY, TRANSITIONS, DYNAMICS)
__all__ = ["MAX_MANIFEST_BYTES", "ArtifactInvalid", "CheckedLibrary", "check_library", "parse_json"]
_TORCH_DTYPES = {torch.float32: "F32", torch.float64: "F64", torch.float16: "F16"}


@dataclass(frozen=True)
class CheckedLibrary:
    library: SkillLibrary
    manifest: dict[str, Any]
    digest: str


# --- the manifest's schema -------------------------------------------------------------------

Dim = Annotated[int, Field(strict=True, ge=1, le=MAX_IO_DIM)]
SkillDim = Annotated[int, Field(strict=True, ge=1, le=MAX_SKILL_DIM)]
Hidden = Annotated[int, Field(strict=True, ge=1, le=MAX_HIDDEN)]
Positive = Annotated[float, Field(strict=True, gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Sha256 = Annotated[str, Field(strict=True, pattern=r"^[0-9a-f]{64}$")]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class PolicyNet(_Strict):
    obs_dim: Dim
    skill_dim: SkillDim
    action_dim: Dim
    hidden: Hidden


class CICNet(_Strict):  # trainer.agents.cic_discriminator.DiscriminatorShape
    state_dim: Dim
    skill_dim: SkillDim
    hidden: Hidden = 64
    embed: Hidden = 64
    temperature: Positive = 0.5
    inputs: Literal["pair", "next"] = "pair"


class DADSNet(_Strict):  # trainer.agents.dads_dynamics.DynamicsShape
    state_dim: Dim
    skill_dim: SkillDim
    hidden: Hidden = 64
    components: Annotated[int, Field(strict=True, ge=1, le=MAX_COMPONENTS)] = 4
    fixed_std: Positive | None = None


class EnsembleNet(_Strict):  # trainer.models.dynamics.EnsembleShape (from_dict needs every field)
    obs_dim: Dim
    action_dim: Dim
    hidden: Hidden
    members: Annotated[int, Field(strict=True, ge=1, le=MAX_MEMBERS)]


class Networks(_Strict):
    policy: PolicyNet
    discriminator: dict[str, Any]  # CICNet or DADSNet, by the manifest's algo
    dynamics: EnsembleNet | None = None


# Skills live in a unit-scale box ([0, 1]^d as trained); a bound beyond this makes every
# search's candidates overflow (a width of 2e308 is inf) rather than a skill.
MAX_SUPPORT_ABS = 1e6
Bound = Annotated[
    float, Field(strict=True, allow_inf_nan=False, ge=-MAX_SUPPORT_ABS, le=MAX_SUPPORT_ABS)
]
# No trained network has a weight (or a normaliser, or a stored transition) this large; a
# tensor beyond it, or not finite, would make every loss meaningless.
MAX_TENSOR_ABS = 1e6


class Support(_Strict):
    low: list[Bound] = Field(max_length=MAX_SKILL_DIM)
    high: list[Bound] = Field(max_length=MAX_SKILL_DIM)


class SelectionEntry(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)
    recommended_metric: str | None = None
    model_error: Finite | None = None
    max_model_error: Finite | None = None


class Manifest(BaseModel):
    """The fields of a library manifest (format 1 or 2) that loading and selection read;
    the rest (hyperparameters, training, ...) is free-form."""

    model_config = ConfigDict(extra="allow", strict=True)
    format_version: int
    env: str
    algo: str = "cic"
    skill_dim: SkillDim
    skill_support: Support
    disc_features: list[str] | None = Field(default=None, max_length=64)
    networks: Networks
    files: dict[str, Sha256]  # which names: checked against LIBRARY_FILES below
    matching: dict[str, Any] = Field(default_factory=dict)
    selection: SelectionEntry | None = None


def _schema_error(e: ValidationError, *prefix: str) -> ArtifactInvalid:
    first = e.errors()[0]
    field = ".".join([*prefix, *(str(p) for p in first.get("loc", ()))]) or None
    return ArtifactInvalid(MANIFEST, str(first.get("msg", "invalid")), field)


def check_manifest(manifest: Any) -> tuple[Manifest, EnvSpec]:
    """The manifest typed and checked against its env, or ``ArtifactInvalid``."""
    if not isinstance(manifest, dict):
        raise ArtifactInvalid(MANIFEST, "is not a JSON object")
    kind = manifest.get("kind")
    if kind is not None and kind != "skill_library":
        raise ArtifactInvalid(MANIFEST, f"a {kind!r} artifact is not a skill library", "kind")
    fmt = manifest.get("format_version")
    if type(fmt) is not int or fmt not in READABLE_FORMATS:
        raise ArtifactInvalid(
            MANIFEST, f"unsupported format {fmt!r}; readable: {READABLE_FORMATS}", "format_version"
        )
    try:
        m = Manifest.model_validate(manifest)
    except ValidationError as e:
        raise _schema_error(e) from None
    env = ENV_SPECS.get(m.env)
    if env is None:
        raise ArtifactInvalid(
            MANIFEST, f"unknown env {m.env!r}; known: {', '.join(sorted(ENV_SPECS))}", "env"
        )
    if m.algo not in ALGOS:
        raise ArtifactInvalid(
            MANIFEST, f"unknown algo {m.algo!r}; known: {', '.join(ALGOS)}", "algo"
        )
    disc_model = CICNet if m.algo == "cic" else DADSNet
    try:
        disc = disc_model.model_validate(m.networks.discriminator)
    except ValidationError as e:
        raise _schema_error(e, "networks", "discriminator") from None
    _check_against_env(m, env, disc)
    return m, env


def _same(field: str, got: Any, want: Any, why: str) -> None:
    if got != want:
        raise ArtifactInvalid(MANIFEST, f"is {got!r}, {why} needs {want!r}", field)


def _check_against_env(m: Manifest, env: EnvSpec, disc: CICNet | DADSNet) -> None:
    k, policy = m.skill_dim, m.networks.policy
    _same("networks.policy.obs_dim", policy.obs_dim, env.obs_dim, f"env {env.name!r}")
    _same("networks.policy.action_dim", policy.action_dim, env.action_dim, f"env {env.name!r}")
    _same("networks.policy.skill_dim", policy.skill_dim, k, "skill_dim")
    _same("networks.discriminator.state_dim", disc.state_dim, env.disc_dim, f"env {env.name!r}")
    _same("networks.discriminator.skill_dim", disc.skill_dim, k, "skill_dim")
    for side in ("low", "high"):
        if len(getattr(m.skill_support, side)) != k:
            raise ArtifactInvalid(
                MANIFEST, f"needs {k} bounds (skill_dim)", f"skill_support.{side}"
            )
    if any(lo >= hi for lo, hi in zip(m.skill_support.low, m.skill_support.high, strict=True)):
        raise ArtifactInvalid(MANIFEST, "every low bound must be below its high", "skill_support")
    if m.disc_features is not None:
        _same("disc_features", m.disc_features, list(env.disc_features), f"env {env.name!r}")
    unknown = sorted(set(m.files) - set(LIBRARY_FILES))
    if unknown:
        raise ArtifactInvalid(
            MANIFEST, f"lists {unknown[0]!r}; a library holds {', '.join(LIBRARY_FILES)}", "files"
        )
    for needed in (POLICY, DISCRIMINATOR):
        if needed not in m.files:
            raise ArtifactInvalid(MANIFEST, f"does not list {needed}", "files")
    dyn = m.networks.dynamics
    if (dyn is None) != (DYNAMICS not in m.files):
        raise ArtifactInvalid(
            MANIFEST, f"needs an entry exactly when {DYNAMICS} is listed", "networks.dynamics"
        )
    if dyn is not None:
        _same("networks.dynamics.obs_dim", dyn.obs_dim, env.obs_dim, f"env {env.name!r}")
        _same("networks.dynamics.action_dim", dyn.action_dim, env.action_dim, f"env {env.name!r}")


# --- tensors against the manifest ------------------------------------------------------------

Want = dict[str, tuple[str, tuple[int | str, ...]]]  # name -> (dtype, shape; str: a free size)


def _module_want(module: nn.Module) -> Want:
    return {k: (_TORCH_DTYPES[v.dtype], tuple(v.shape)) for k, v in module.state_dict().items()}


def expected_tensors(m: Manifest, env: EnvSpec) -> dict[str, Want]:
    """The tensors each listed file must hold, from the manifest's networks (built on the meta
    device: shapes only, no memory) and the env's dimensions."""
    disc_cls, shape_cls = ALGOS[m.algo]
    with torch.device("meta"):
        actor = SkillActor(PolicyShape(**m.networks.policy.model_dump()), *env.obs_bounds())
        disc = disc_cls(shape_cls(**m.networks.discriminator), *env.disc_bounds())
        want = {POLICY: _module_want(actor), DISCRIMINATOR: _module_want(disc)}
        dyn = m.networks.dynamics
        if dyn is not None:
            box = torch.zeros(env.obs_dim)
            model = DynamicsEnsemble(EnsembleShape(**dyn.model_dump()), box, box + 1.0, box + 1.0)
            want[DYNAMICS] = _module_want(model)
    d, k, o, a = env.disc_dim, m.skill_dim, env.obs_dim, env.action_dim
    want[REPLAY] = {"s": ("F32", ("N", d)), "s_next": ("F32", ("N", d)), "z": ("F32", ("N", k))}
    want[TRANSITIONS] = {
        "obs": ("F32", ("N", o)),
        "next_obs": ("F32", ("N", o)),
        "action": ("F32", ("N", a)),
        "skill": ("F32", ("N", k)),
        "first": ("F32", ("N",)),
        "reset_obs": ("F32", ("M", o)),
    }
    return {name: want[name] for name in m.files}


def check_tensors(file: str, got: Mapping[str, TensorInfo], want: Want) -> None:
    missing, extra = sorted(set(want) - set(got)), sorted(set(got) - set(want))
    if missing:
        raise ArtifactInvalid(file, f"has no tensor {missing[0]!r}, which the manifest implies")
    if extra:
        raise ArtifactInvalid(file, f"holds a tensor {extra[0]!r} the manifest does not imply")
    free: dict[str, int] = {}  # a free size ("N") is the same wherever it appears in a file
    for name, (dtype, shape) in want.items():
        t = got[name]
        if t.dtype != dtype:
            raise ArtifactInvalid(
                file, f"tensor {name!r} is {t.dtype}; the manifest implies {dtype}"
            )
        if not _fits(t.shape, shape, free):
            raise ArtifactInvalid(
                file,
                f"tensor {name!r} has shape {list(t.shape)}; the manifest implies {list(shape)}",
            )


def _fits(got: tuple[int, ...], want: tuple[int | str, ...], free: dict[str, int]) -> bool:
    if len(got) != len(want):
        return False
    for g, w in zip(got, want, strict=True):
        if isinstance(w, str):
            if g < 1 or free.setdefault(w, g) != g:
                return False
        elif g != w:
            return False
    return True


# --- the whole library -----------------------------------------------------------------------


def check_library(path: str | os.PathLike[str]) -> CheckedLibrary:
    """Check the library directory ``path`` and build it once; ``ArtifactInvalid`` (naming the
    file and field) for anything wrong. Reads the manifest and every file it lists, only."""
    root = Path(path)
    raw = read_manifest_bytes(root)
    manifest = parse_json(raw, MANIFEST)
    m, env = check_manifest(manifest)
    for name, expected in m.files.items():
        regular(root / name, name)
        if sha256_file(root / name) != expected:
            raise ArtifactInvalid(name, "is corrupted: its sha256 is not the manifest's")
    for name, want in expected_tensors(m, env).items():
        check_tensors(name, read_safetensors_header(root / name, name), want)
    digest = hashlib.sha256(raw).hexdigest()
    try:
        library = build_library(root, manifest, digest)
    except LibraryError as e:
        raise ArtifactInvalid(None, e.reason) from None
    check_values(library)
    _check_selection_defaults(library)
    return CheckedLibrary(library, manifest, digest)


def check_values(library: SkillLibrary) -> None:
    """Every tensor the library loaded finite and within ``MAX_TENSOR_ABS`` (``ArtifactInvalid``
    naming the file and tensor): weights, normalisers, stored transitions and reset states."""
    tensors: dict[str, dict[str, torch.Tensor]] = {
        POLICY: library.actor.state_dict(),
        DISCRIMINATOR: library.discriminator.state_dict(),
        REPLAY: library.replay,
        TRANSITIONS: library.transitions,
    }
    if library.dynamics is not None:
        tensors[DYNAMICS] = library.dynamics.state_dict()
    for file, named in tensors.items():
        for name, t in named.items():
            if not t.is_floating_point() or t.numel() == 0:
                continue
            if not bool(torch.isfinite(t).all()):
                raise ArtifactInvalid(file, "holds values that are not finite (NaN or inf)", name)
            if float(t.abs().max()) > MAX_TENSOR_ABS:
                raise ArtifactInvalid(
                    file,
                    f"holds values beyond +-{MAX_TENSOR_ABS:g}, which no trained network has",
                    name,
                )


def _check_selection_defaults(library: SkillLibrary) -> None:
    """The sampling every /select starts from, read once here (the recommended metric needs
    the metric registry: ``trainer.selection.servable``)."""
    try:
        sampling_config(library)
    except (TypeError, ValueError) as e:
        raise ArtifactInvalid(MANIFEST, f"is not a valid sampling ({e})", "matching") from None
