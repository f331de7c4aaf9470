"""The skill-library artifact: manifest.json + safetensors, checksummed, written atomically.

A version is a directory. ``manifest.json`` lists every other file with its sha256;
loading verifies them all. No pickle anywhere: tensors are safetensors, the rest JSON.
The version's identity is the sha256 of its manifest bytes.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from trainer.agents.actor_critic import PolicyShape, SkillActor
from trainer.agents.cic_discriminator import CICDiscriminator, DiscriminatorShape
from trainer.agents.dads_dynamics import DynamicsShape, SkillDynamics
from trainer.envs import EnvSpec, get_env_spec
from trainer.models.dynamics import DynamicsEnsemble, EnsembleShape

# 2: optional transitions.safetensors (model data) and dynamics.safetensors (a fitted model).
FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)
MANIFEST = "manifest.json"
POLICY = "policy.safetensors"
DISCRIMINATOR = "discriminator.safetensors"
REPLAY = "replay.safetensors"  # optional: a sample of pretraining transitions (Relabel baseline)
# Optional: a uniform sample of the run's full transitions (obs, action, next_obs, skill, first)
# plus reset observations, and the dynamics ensemble fitted on them (trainer.models.dynamics).
TRANSITIONS = "transitions.safetensors"
DYNAMICS = "dynamics.safetensors"

# The discriminator of each algorithm: its class and the dataclass of its manifest shape.
Discriminator = CICDiscriminator | SkillDynamics
ALGOS: dict[str, tuple[type[Any], type[Any]]] = {
    "cic": (CICDiscriminator, DiscriminatorShape),
    "dads": (SkillDynamics, DynamicsShape),
}


class LibraryError(Exception):
    """A library directory that cannot be used (missing, malformed, or corrupted).

    ``reason`` says what is wrong without the directory's path (what a server may show a
    client); ``str()`` leads with the path when one is given, for local callers.
    """

    def __init__(self, reason: str, path: str | os.PathLike[str] | None = None) -> None:
        self.reason = reason
        self.path = None if path is None else Path(path)
        super().__init__(reason if path is None else f"{path}: {reason}")


class LibraryIntegrityError(LibraryError):
    """A file's bytes do not match the checksum recorded in the manifest."""


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    import numpy
    import safetensors

    from trainer import __version__

    return {
        "skillmatch": __version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "safetensors": safetensors.__version__,
        "python": platform.python_version(),
    }


@dataclass
class SkillLibrary:
    path: Path
    manifest: dict[str, Any]
    actor: SkillActor
    discriminator: Discriminator
    env: EnvSpec
    digest: str  # sha256 of manifest.json
    replay: dict[str, torch.Tensor] = field(default_factory=dict)
    transitions: dict[str, torch.Tensor] = field(default_factory=dict)
    dynamics: DynamicsEnsemble | None = None

    @property
    def has_model(self) -> bool:
        """Whether it can serve the imagined metric (trainer.selection.imagined_metric)."""
        return manifest_has_model(self.manifest)

    @property
    def algo(self) -> str:
        return str(self.manifest.get("algo", "cic"))

    @property
    def skill_dim(self) -> int:
        return int(self.manifest["skill_dim"])

    @property
    def support(self) -> tuple[torch.Tensor, torch.Tensor]:
        s = self.manifest["skill_support"]
        return torch.tensor(s["low"], dtype=torch.float32), torch.tensor(
            s["high"], dtype=torch.float32
        )

    @property
    def matching(self) -> dict[str, Any]:
        """The sampling the library recommends for EPIC (see docs/decisions.md)."""
        return dict(self.manifest.get("matching", {}))


def write_artifact(
    out_dir: str | os.PathLike[str],
    tensors: dict[str, dict[str, torch.Tensor]],
    manifest: dict[str, Any],
) -> Path:
    """Write an immutable artifact directory atomically: safetensors files + manifest.json.

    ``tensors`` maps file names to state dicts; their sha256 go into ``manifest["files"]``.
    Everything is written to a temp dir in the same parent, then renamed into place, so a crash
    never leaves a half-written artifact under ``out_dir``. Refuses to overwrite.
    """
    out = Path(out_dir)
    if out.exists():
        raise LibraryError("it already exists; artifacts are immutable", out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        for name, state in tensors.items():
            save_file({k: v.detach().contiguous() for k, v in state.items()}, str(tmp / name))
        manifest = {**manifest, "files": {name: sha256_file(tmp / name) for name in tensors}}
        with (tmp / MANIFEST).open("w") as f:
            json.dump(manifest, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        # mkdtemp makes 0700; an artifact is read by other users and processes (server, worker).
        os.chmod(tmp, 0o755)
        for written in tmp.iterdir():
            os.chmod(written, 0o644)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def write_library(
    out_dir: str | os.PathLike[str],
    *,
    env: EnvSpec,
    actor: SkillActor,
    discriminator: Discriminator,
    algo: str,
    hyperparameters: dict[str, Any],
    matching: dict[str, Any],
    seed: int,
    training: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    replay: dict[str, torch.Tensor] | None = None,
    transitions: dict[str, torch.Tensor] | None = None,
    dynamics: tuple[DynamicsEnsemble, dict[str, Any]] | None = None,
) -> Path:
    """Write a library version to ``out_dir`` atomically; versions are immutable.

    ``dynamics`` is a fitted model with its manifest entry (its fit config and held-out errors).
    """
    if algo not in ALGOS or not isinstance(discriminator, ALGOS[algo][0]):
        raise LibraryError(f"algo {algo!r} does not match a {type(discriminator).__name__}")
    low, high = torch.zeros(discriminator.skill_dim), torch.ones(discriminator.skill_dim)
    shape = discriminator.shape
    manifest: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "env": env.name,
        "algo": algo,
        "skill_dim": discriminator.skill_dim,
        "skill_support": {"low": low.tolist(), "high": high.tolist()},
        "disc_features": list(env.disc_features),
        "networks": {"policy": asdict(actor.shape), "discriminator": asdict(shape)},
        "hyperparameters": hyperparameters,
        "matching": matching,
        "seed": seed,
        "training": training or {},
        "package_versions": package_versions(),
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **(extra or {}),
    }
    tensors = {POLICY: actor.state_dict(), DISCRIMINATOR: discriminator.state_dict()}
    if replay:
        tensors[REPLAY] = replay
    if transitions:
        tensors[TRANSITIONS] = transitions
    if dynamics is not None:
        model, entry = dynamics
        tensors[DYNAMICS] = model.to_tensors()
        manifest["networks"]["dynamics"] = asdict(model.shape)
        manifest["dynamics"] = entry
    return write_artifact(out_dir, tensors, manifest)


def manifest_has_model(manifest: dict[str, Any]) -> bool:
    """Whether a version can serve the imagined metrics: a library with a dynamics ensemble, or
    a DADS library (its skill dynamics can imagine alone) that stores the env's reset states."""
    files = manifest.get("files", {})
    if manifest.get("algo", "cic") == "dads" and TRANSITIONS in files:
        return True
    return DYNAMICS in files


def read_manifest(path: str | os.PathLike[str]) -> tuple[dict[str, Any], str]:
    p = Path(path) / MANIFEST
    try:
        raw = p.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        raise LibraryError(f"no {MANIFEST}; not a skill library", path) from None
    try:
        manifest = json.loads(raw)
    except (ValueError, RecursionError) as e:  # also not UTF-8, or nested too deeply
        raise LibraryError(f"{MANIFEST} is not valid JSON ({e})", path) from None
    if not isinstance(manifest, dict) or manifest.get("format_version") not in READABLE_FORMATS:
        raise LibraryError(
            f"unsupported manifest format {manifest.get('format_version')!r}"
            if isinstance(manifest, dict)
            else f"{MANIFEST} is not an object",
            path,
        )
    return manifest, hashlib.sha256(raw).hexdigest()


def verify_library(path: str | os.PathLike[str]) -> tuple[dict[str, Any], str]:
    """Check every checksum in the manifest; returns (manifest, digest)."""
    manifest, digest = read_manifest(path)
    files = manifest.get("files")
    if not isinstance(files, dict) or not files:
        raise LibraryError("the manifest lists no files", path)
    for name, expected in files.items():
        if not isinstance(name, str) or "/" in name or name.startswith(".") or name == MANIFEST:
            raise LibraryError(f"the manifest names an invalid file {name!r}", path)
        f = Path(path) / name
        if not f.is_file():
            raise LibraryIntegrityError(f"{name} is missing", path)
        # Only the manifest's hash is named: the file's own would tell a caller about its bytes.
        if sha256_file(f) != expected:
            raise LibraryIntegrityError(
                f"{name} is corrupted (its sha256 is not the manifest's {str(expected)[:12]}…)",
                path,
            )
    return manifest, digest


def read_tensors(
    path: str | os.PathLike[str], manifest: dict[str, Any]
) -> dict[str, dict[str, torch.Tensor]]:
    """Every file a version's manifest lists, as ``{file name: tensors}`` (all are safetensors):
    what ``write_artifact`` takes to write a version derived from it. Verify it first."""
    return {name: load_file(str(Path(path) / name)) for name in manifest["files"]}


def load_library(path: str | os.PathLike[str]) -> SkillLibrary:
    """Load and verify a library directory. Never unpickles: safetensors + JSON only."""
    manifest, digest = verify_library(path)
    return build_library(path, manifest, digest)


def build_library(
    path: str | os.PathLike[str], manifest: dict[str, Any], digest: str
) -> SkillLibrary:
    """The networks and tensors of a verified library (``load_library`` after the checksums;
    ``trainer.library.check`` calls it after its own checks so the bytes are hashed once)."""
    try:
        env = get_env_spec(manifest["env"])
    except (KeyError, TypeError, ValueError) as e:
        raise LibraryError(f"the manifest names no known env ({e})", path) from None
    algo = manifest.get("algo", "cic")
    if algo not in ALGOS:
        raise LibraryError(f"unknown algo {algo!r}; known: {', '.join(ALGOS)}", path)
    disc_cls, shape_cls = ALGOS[algo]
    try:
        p = manifest["networks"]["policy"]
        actor = SkillActor(PolicyShape.from_dict(p), *env.obs_bounds())
        actor.load_state_dict(load_file(str(Path(path) / POLICY)))
        disc = disc_cls(shape_cls(**manifest["networks"]["discriminator"]), *env.disc_bounds())
        disc.load_state_dict(load_file(str(Path(path) / DISCRIMINATOR)))
        files = manifest["files"]
        replay = load_file(str(Path(path) / REPLAY)) if REPLAY in files else {}
        transitions = load_file(str(Path(path) / TRANSITIONS)) if TRANSITIONS in files else {}
        dynamics = None
        if DYNAMICS in files:
            shape = EnsembleShape.from_dict(manifest["networks"]["dynamics"])
            dynamics = DynamicsEnsemble.from_tensors(shape, load_file(str(Path(path) / DYNAMICS)))
            dynamics.requires_grad_(False)
    except (KeyError, TypeError, ValueError, RuntimeError, SafetensorError) as e:
        raise LibraryError(f"cannot build the networks from the manifest ({e})", path) from None
    actor.eval()
    disc.eval()
    for m in (actor, disc):
        m.requires_grad_(False)
    return SkillLibrary(
        Path(path), manifest, actor, disc, env, digest, replay, transitions, dynamics
    )
