"""What the library, version and selection pages show (their template contexts) and how their
figures are drawn: service functions between the routes (``service.ui.pages``) and the
queries (``service.ui.queries``). Figures are CPU work: call them from a worker thread."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy.orm import Session

from service import registry, selection, selection_reads
from service.db.models import LibraryVersion
from service.errors import Conflict
from service.state import ServiceState
from service.ui import charts, queries, workspace
from service.ui.queries import Lineage
from trainer.envs import get_env_spec
from trainer.selection.methods import METHOD_NAMES
from trainer.selection.metrics import METRICS
from trainer.spec.targets import literal_targets

SKILL_PREVIEW = 6
RECENT_SELECTIONS = 10
VERSION_PAGE = 20

# The manifest's sections in reading order: (title, keys); the rest go under "Other".
MANIFEST_SECTIONS: list[tuple[str, tuple[str, ...]]] = [
    (
        "Overview",
        (
            "format_version",
            "env",
            "algo",
            "skill_dim",
            "skill_support",
            "disc_features",
            "seed",
            "created_at",
        ),
    ),
    ("Training", ("training",)),
    ("Dynamics model", ("dynamics",)),
    ("Metric recommendation", ("selection",)),
    ("EPIC sampling", ("matching",)),
    ("Networks", ("networks",)),
    ("Hyperparameters", ("hyperparameters",)),
    ("Parent", ("parent",)),
    ("Package versions", ("package_versions",)),
]
_HIDDEN = {"files"}  # shown as the file table


def _flat(prefix: str, value: Any, out: list[tuple[str, str]]) -> None:
    if isinstance(value, dict) and value:
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, list) and all(not isinstance(v, dict | list) for v in value):
        out.append((prefix, ", ".join(as_text(v) for v in value) or "[]"))
    else:
        out.append((prefix, as_text(value)))


def as_text(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list | dict):
        return json.dumps(value)
    return str(value)


def manifest_sections(manifest: dict[str, Any]) -> list[tuple[str, list[tuple[str, str]]]]:
    """The manifest as titled tables of (dotted key, value)."""
    used = set(_HIDDEN)
    out: list[tuple[str, list[tuple[str, str]]]] = []
    for title, keys in MANIFEST_SECTIONS:
        rows: list[tuple[str, str]] = []
        for key in keys:
            if key in manifest:
                used.add(key)
                single = len(keys) == 1 and isinstance(manifest[key], dict)
                _flat("" if single else key, manifest[key], rows)
        if rows:
            out.append((title, rows))
    rest: list[tuple[str, str]] = []
    for key in sorted(set(manifest) - used):
        _flat(key, manifest[key], rest)
    if rest:
        out.append(("Other", rest))
    return out


# --- the library page -------------------------------------------------------------------------


@dataclass
class TryForm:
    """The state of the "try a task" form (what the user typed, and what went wrong)."""

    ref: str = ""
    spec: str = '{"goal": {"feature": "pos", "target": [60, 60]}}'
    method: str = "cem"
    metric: str = ""
    seed: str = "0"
    error: str | None = None
    code: str | None = None
    marked: tuple[str, str, str] | None = None  # (before, underlined, after) of ``spec``
    expression: tuple[str, str, str] | None = None  # the same, for an expression alone


@dataclass
class VersionRow:
    row: LibraryVersion
    lineage: Lineage
    aliases: list[str] = field(default_factory=list)


def library_context(
    session: Session, name: str, cursor: str | None, form: TryForm | None = None
) -> dict[str, Any]:
    lib = registry.get_library(session, name)
    read = registry.library_reads(session, [lib])[0]
    rows, nxt = queries.version_page(session, lib, cursor, VERSION_PAGE)
    lineage = queries.lineages(session, rows)
    by_version: dict[int, list[str]] = {}
    for alias, v in read.aliases.items():
        by_version.setdefault(v, []).append(alias)
    versions = [VersionRow(r, lineage[r.id], by_version.get(r.version, [])) for r in rows]
    form = form or TryForm()
    if not form.ref:
        form.ref = name
    latest = rows[0] if rows and cursor is None else None
    if latest is not None and form.spec == TryForm.spec:
        form.spec = example_task(latest)
    return {
        "lib": lib,
        "read": read,
        "versions": versions,
        "next_cursor": nxt,
        "first_page": cursor is None,
        "events": queries.alias_events(session, lib),
        "refs": queries.all_refs(session, lib),
        "form": form,
        "methods": list(METHOD_NAMES),
        "metrics": list(METRICS),
    }


def example_task(row: LibraryVersion) -> str:
    """A goal task towards the upper corner of the version's workspace: the form's example."""
    try:
        spec = get_env_spec(row.env)
    except ValueError:
        return TryForm.spec
    name = spec.disc_features[0]
    f = spec.feature(name)
    target = [round(lo + 0.7 * (hi - lo), 3) for lo, hi in zip(f.low, f.high, strict=True)]
    return json.dumps({"goal": {"feature": name, "target": target}})


# --- the version page -------------------------------------------------------------------------


def version_context(
    state: ServiceState, session: Session, name: str, number: int
) -> dict[str, Any]:
    lib = registry.get_library(session, name)
    row = registry.get_version(session, lib, number)
    read = registry.version_read(session, lib, row)
    job = queries.training_job(session, row)
    sels, _ = queries.selection_page(session, None, RECENT_SELECTIONS, version_id=row.id)
    return {
        "lib": lib,
        "v": read,
        "lineage": queries.lineages(session, [row])[row.id],
        "files": queries.version_files(state.store, row),
        "sections": manifest_sections(read.manifest),
        "training_job": job,
        "selections": sels,
        "base": f"/ui/libraries/{lib.name}/versions/{row.version}",
    }


def version_row(state: ServiceState, name: str, number: int) -> LibraryVersion:
    with state.sessions() as session:
        lib = registry.get_library(session, name)
        row = registry.get_version(session, lib, number)
        session.expunge(row)
        return row


def atlas_figure(state: ServiceState, row: LibraryVersion) -> bytes:
    library = state.libraries.get(row.digest)
    atlas = workspace.skill_atlas(library)
    title = f"Skill atlas · {row.env} · {row.algo} · {row.skill_dim}-D skills · {row.digest[:12]}"
    return charts.atlas_png(atlas, library.env, title)


def training_figure(state: ServiceState, row: LibraryVersion) -> bytes:
    with state.sessions() as session:
        job = queries.training_job(session, row)
        if job is None:
            return charts.placeholder_png("no pretraining job is recorded for this version")
        points = queries.metric_points(session, job.id)
    series = charts.metric_series(points)
    return charts.curves_png(series, f"Pretraining · job {job.id[:12]}")


# --- the selection page -----------------------------------------------------------------------


def selection_context(session: Session, selection_id: str) -> dict[str, Any]:
    read = selection_reads.read_selection(session, selection_id)
    segments = len(read.skills) if read.skills else 1
    return {
        "s": read,
        "segments": segments,
        "landscapes": [f"{read.landscape_url}?segment={k}" for k in range(segments)],
        "path_url": f"/ui/selections/{read.id}/path.png",
        "version_url": f"/ui/libraries/{read.library.name}/versions/{read.library.version}",
    }


def path_figure(state: ServiceState, selection_id: str) -> bytes:
    with state.sessions() as session:
        read = selection_reads.read_selection(session, selection_id)
    if read.error is not None:
        raise Conflict(read.error, code="selection_unreadable")
    library = state.libraries.get(read.library.digest)
    compiled = selection.compile_checked(read.task, library.env.matching_schema)
    skills = [s.skill for s in read.skills] if read.skills else [read.skill or []]
    steps = [int(seg.steps or library.env.horizon) for seg in compiled.segments]
    path = workspace.skill_path(library, skills, steps)
    targets = [
        (k, feature, point)
        for k, seg in enumerate(compiled.segments)
        for feature, point in literal_targets(seg.reward.ast)
    ]
    title = f"{read.library.ref} · {read.method} · {read.metric} · selection {read.id[:12]}"
    return charts.path_png(path, library.env, targets, workspace.feature_slices(library.env), title)
