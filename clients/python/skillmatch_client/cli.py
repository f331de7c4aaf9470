"""The remote commands of the CLI, over this SDK: ``select --url``, ``jobs ...``,
``libraries ...``.

``skillmatch`` (the server's console script) mounts them with :func:`add_remote_commands`;
``skillmatch-remote`` (this package's console script) is the same commands on their own, for
machines without the server installed. The server is ``--url`` or ``$SKILLMATCH_URL``, the
token ``--token`` or ``$SKILLMATCH_TOKEN``.

Exit status: 0 on success; 1 on an API or connection error, or when a waited-for job did not
succeed; 2 on a usage error; 124 when ``--wait-timeout`` ran out.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from skillmatch_client._client import Client
    from skillmatch_client.types import Job

log = logging.getLogger("skillmatch_client.cli")

Command = Callable[[argparse.Namespace], int]
EXIT_ERROR = 1
EXIT_WAIT_TIMEOUT = 124

# The server's /select enums, as plain strings (the SDK never imports the server; a test checks
# these against its OpenAPI document).
METHODS = ("cem", "random", "gd", "grid")
METRICS = ("epic", "l1", "l2", "l1_scale", "l2_scale")
VARIANTS = ("offline", "rollout")


# --- helpers -------------------------------------------------------------------------------


def _json_arg(value: str, what: str) -> Any:
    """Inline JSON, or ``@path`` to a JSON file."""
    text = Path(value[1:]).read_text() if value.startswith("@") else value
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise SystemExit(f"{what} is not valid JSON: {e}") from None


def _kv(values: Sequence[str] | None) -> dict[str, Any]:
    """``key=value`` pairs; a value that parses as JSON is taken as JSON (numbers, lists)."""
    out: dict[str, Any] = {}
    for item in values or ():
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--param {item!r}: expected key=value")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def _write(obj: Any, one_line: bool = False) -> None:
    text = json.dumps(obj) if one_line else json.dumps(obj, indent=2)
    sys.stdout.write(text + "\n")


def _table(rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
    cells = [[_cell(r.get(c)) for c in columns] for r in rows]
    widths = [max([len(c)] + [len(row[i]) for row in cells]) for i, c in enumerate(columns)]
    lines = ["  ".join(c.upper().ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    sys.stdout.write("\n".join(line.rstrip() for line in lines) + "\n")


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return ",".join(f"{k}={v}" for k, v in value.items()) or "-"
    if isinstance(value, list):
        return ",".join(str(v) for v in value) or "-"
    return str(value)


def _client(args: argparse.Namespace) -> Client:
    from skillmatch_client._client import Client

    kw: dict[str, Any] = {}
    if getattr(args, "timeout", None) is not None:
        kw["timeout"] = args.timeout
    if getattr(args, "max_retries", None) is not None:
        kw["max_retries"] = args.max_retries
    return Client(args.url, args.token, **kw)


def _located(task: Any, location: str | None) -> str | None:
    """The string at a spec-error location such as ``waypoints[1].reward`` in ``task``."""
    if not location:
        return None
    node: Any = task
    for part in location.replace("[", ".").replace("]", "").split("."):
        if not part:
            continue
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            return None
    return node if isinstance(node, str) else None


def _guard(fn: Command) -> Command:
    """Turn SDK errors into a message on stderr and exit status 1."""

    def run(args: argparse.Namespace) -> int:
        from skillmatch_client._exceptions import (
            APIStatusError,
            SkillmatchError,
            SpecError,
            WaitTimeoutError,
        )

        try:
            return fn(args)
        except SpecError as e:
            source = _located(getattr(args, "_task", None), e.location)
            where = f" at {e.location}" if e.location else ""
            text = e.render(source) if source is not None else e.message
            sys.stderr.write(f"skillmatch: task error [{e.spec_code}]{where}: {text}\n")
        except WaitTimeoutError as e:
            sys.stderr.write(f"skillmatch: {e}\n")
            return EXIT_WAIT_TIMEOUT
        except APIStatusError as e:
            sys.stderr.write(f"skillmatch: {e}\n")
            if e.detail and isinstance(e.detail, list | dict):
                sys.stderr.write(json.dumps(e.detail, indent=2) + "\n")
        except SkillmatchError as e:
            sys.stderr.write(f"skillmatch: {e}\n")
        return EXIT_ERROR

    run.__name__ = fn.__name__
    run.__doc__ = fn.__doc__
    return run


def _add_server_args(g: argparse._ArgumentGroup, *, url_help: str, timeout_help: str) -> None:
    """``--url``, ``--token``, ``--timeout``, ``--max-retries``: what :func:`_client` reads."""
    g.add_argument("--url", default=None, help=url_help)
    g.add_argument("--token", default=None, help="bearer token (default $SKILLMATCH_TOKEN)")
    g.add_argument("--timeout", type=float, default=None, help=timeout_help)
    g.add_argument("--max-retries", type=int, default=None)


def _remote_parent() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    _add_server_args(
        p.add_argument_group("server"),
        url_help="server URL (default $SKILLMATCH_URL, else http://127.0.0.1:8000)",
        timeout_help="per-request timeout, seconds",
    )
    p.add_argument("--json", action="store_true", help="machine-readable: one JSON document")
    return p


# --- select --------------------------------------------------------------------------------


def is_remote(args: argparse.Namespace) -> bool:
    """``select`` runs on a server when ``--url`` or ``$SKILLMATCH_URL`` is given (and not
    ``--local``)."""
    if getattr(args, "local", False):
        return False
    return bool(getattr(args, "url", None) or os.environ.get("SKILLMATCH_URL"))


@_guard
def cmd_select(args: argparse.Namespace) -> int:
    """``POST /select`` through the SDK; prints the selection as JSON."""
    task = _json_arg(args.task, "--task")
    args._task = task
    sampling = _json_arg(args.sampling, "--sampling") if args.sampling else None
    budget = _json_arg(args.budget, "--budget") if getattr(args, "budget", None) else None
    with _client(args) as client:
        sel = client.select(
            library=str(args.library),
            task=task,
            method=args.method,
            metric=getattr(args, "metric", None),
            variant=args.variant,
            seed=args.seed,
            sampling=sampling,
            budget=budget,
        )
    _write(sel.to_dict(), args.json)
    return 0


def _add_select_remote_args(p: argparse.ArgumentParser, *, standalone: bool) -> None:
    g = p.add_argument_group("remote (with --url or $SKILLMATCH_URL)")
    _add_server_args(
        g,
        url_help="run on this server instead of locally (default $SKILLMATCH_URL)",
        timeout_help="request timeout, seconds",
    )
    g.add_argument("--metric", default=None, choices=METRICS)
    g.add_argument("--budget", default=None, help="JSON search budget of the method")
    if not standalone:
        g.add_argument(
            "--local", action="store_true", help="run locally even when $SKILLMATCH_URL is set"
        )


def _augment_select(p: argparse.ArgumentParser) -> None:
    """Make an existing local ``select`` parser remote-capable: same options, plus the
    server ones; dispatches to :func:`cmd_select` when :func:`is_remote`."""
    local: Command | None = p.get_default("func")
    _add_select_remote_args(p, standalone=False)

    def select(args: argparse.Namespace) -> int:
        if is_remote(args) or local is None:
            return cmd_select(args)
        return local(args)

    p.set_defaults(func=select)
    p.epilog = (
        (p.epilog or "") + " With --url or $SKILLMATCH_URL the selection runs on "
        "the server and --library is a registry reference (name, name@3, "
        "name:alias)."
    ).strip()


def _add_select(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("select", help="select the skill that best matches a task (server)")
    p.add_argument(
        "--library", required=True, help="registry reference: name (latest), name@3 or name:alias"
    )
    p.add_argument("--task", required=True, help="task JSON, or @file.json")
    p.add_argument("--method", default="cem", choices=METHODS)
    p.add_argument("--variant", default=None, choices=VARIANTS)
    p.add_argument("--sampling", default=None, help="JSON overrides of the EPIC sampling")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--json", action="store_true", help="one JSON line")
    _add_select_remote_args(p, standalone=True)
    p.set_defaults(func=cmd_select)


# --- jobs ----------------------------------------------------------------------------------

JOB_COLUMNS = ("id", "kind", "status", "progress", "attempt", "created_at")


def _job_row(job: Job) -> dict[str, Any]:
    row = job.to_dict()
    p = job.progress
    row["progress"] = None if p is None else (f"{p.step}/{p.total}" if p.total else p.step)
    return row


def _wait_and_report(client: Client, args: argparse.Namespace, job: Job) -> int:
    done = client.jobs.wait(
        job.id, timeout=args.wait_timeout, poll_interval=args.poll, progress=not args.no_progress
    )
    _write(done.to_dict(), args.json)
    if done.status != "succeeded":
        err = f": {done.error.message}" if done.error else ""
        sys.stderr.write(f"skillmatch: job {done.id} {done.status}{err}\n")
        return EXIT_ERROR
    return 0


@_guard
def cmd_jobs_create(args: argparse.Namespace) -> int:
    params = _json_arg(args.params, "--params") if args.params else {}
    if not isinstance(params, dict):
        raise SystemExit("--params must be a JSON object")
    params.update(_kv(args.param))
    with _client(args) as client:
        job = client.jobs.create(
            args.kind, params, max_attempts=args.max_attempts, idempotency_key=args.idempotency_key
        )
        if args.wait:
            return _wait_and_report(client, args, job)
    _write(job.to_dict(), args.json)
    return 0


@_guard
def cmd_jobs_get(args: argparse.Namespace) -> int:
    with _client(args) as client:
        _write(client.jobs.get(args.id).to_dict(), args.json)
    return 0


@_guard
def cmd_jobs_list(args: argparse.Namespace) -> int:
    with _client(args) as client:
        page = client.jobs.list(status=args.status, kind=args.kind, limit=args.limit)
        jobs = list(page) if args.all else page.items
    if args.json:
        _write([j.to_dict() for j in jobs], True)
    else:
        _table([_job_row(j) for j in jobs], JOB_COLUMNS)
    return 0


@_guard
def cmd_jobs_cancel(args: argparse.Namespace) -> int:
    with _client(args) as client:
        job = client.jobs.cancel(args.id)
        if args.wait:
            done = client.jobs.wait(job.id, timeout=args.wait_timeout, poll_interval=args.poll)
            _write(done.to_dict(), args.json)
            return 0 if done.status == "canceled" else EXIT_ERROR
    _write(job.to_dict(), args.json)
    return 0


@_guard
def cmd_jobs_wait(args: argparse.Namespace) -> int:
    with _client(args) as client:
        return _wait_and_report(client, args, client.jobs.get(args.id))


@_guard
def cmd_jobs_events(args: argparse.Namespace) -> int:
    with _client(args) as client:
        events = (
            client.jobs.follow(args.id, after=args.after, poll_interval=args.poll)
            if args.follow
            else iter(client.jobs.events(args.id, after=args.after))
        )
        for e in events:
            if args.json:
                _write(e.to_dict(), True)
            else:
                what = e.message if e.type == "log" else json.dumps(e.data)
                ts = e.created_at.isoformat(timespec="seconds") if e.created_at else "-"
                sys.stdout.write(f"{e.id:>6} {ts} {e.type:<6} {what}\n")
            sys.stdout.flush()
    return 0


def _add_wait_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--wait-timeout",
        type=float,
        default=None,
        help="give up waiting after this many seconds (exit 124)",
    )
    p.add_argument("--poll", type=float, default=1.0, help="poll interval, seconds")


def _add_jobs(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parent: argparse.ArgumentParser
) -> None:
    jobs = sub.add_parser("jobs", help="submit, follow and cancel jobs on a server")
    js = jobs.add_subparsers(dest="jobs_command", required=True, metavar="COMMAND")

    p = js.add_parser("create", parents=[parent], help="submit a job (prints it, or --wait)")
    p.add_argument("kind", choices=["pretrain", "finetune", "evaluate"])
    p.add_argument("--params", default=None, help="params JSON object, or @file.json")
    p.add_argument(
        "-p",
        "--param",
        action="append",
        metavar="KEY=VALUE",
        help="one param (value parsed as JSON when it is); repeatable",
    )
    p.add_argument("--max-attempts", type=int, default=None)
    p.add_argument(
        "--idempotency-key",
        default=None,
        help="resubmitting with the same key returns the same job",
    )
    p.add_argument("--wait", action="store_true", help="wait for the job to finish")
    p.add_argument("--no-progress", action="store_true", help="no progress bar with --wait")
    _add_wait_args(p)
    p.set_defaults(func=cmd_jobs_create)

    p = js.add_parser("get", parents=[parent], help="one job")
    p.add_argument("id")
    p.set_defaults(func=cmd_jobs_get)

    p = js.add_parser("list", parents=[parent], help="jobs, newest first")
    p.add_argument("--status", choices=["queued", "running", "succeeded", "failed", "canceled"])
    p.add_argument("--kind", choices=["pretrain", "finetune", "evaluate"])
    p.add_argument("--limit", type=int, default=None, help="page size")
    p.add_argument("--all", action="store_true", help="every page, not just the first")
    p.set_defaults(func=cmd_jobs_list)

    p = js.add_parser("cancel", parents=[parent], help="cancel a job")
    p.add_argument("id")
    p.add_argument("--wait", action="store_true", help="wait until it is canceled")
    _add_wait_args(p)
    p.set_defaults(func=cmd_jobs_cancel)

    p = js.add_parser(
        "wait", parents=[parent], help="wait for a job to finish (progress bar on stderr)"
    )
    p.add_argument("id")
    p.add_argument("--no-progress", action="store_true")
    _add_wait_args(p)
    p.set_defaults(func=cmd_jobs_wait)

    p = js.add_parser("events", parents=[parent], help="a job's logs and metrics")
    p.add_argument("id")
    p.add_argument("--after", type=int, default=None, help="only events with a larger id")
    p.add_argument("-f", "--follow", action="store_true", help="keep listening until done")
    p.add_argument("--poll", type=float, default=1.0)
    p.set_defaults(func=cmd_jobs_events)


# --- libraries -----------------------------------------------------------------------------


@_guard
def cmd_libraries_list(args: argparse.Namespace) -> int:
    with _client(args) as client:
        libs = list(client.libraries.list())
    if args.json:
        _write([x.to_dict() for x in libs], True)
    else:
        _table(
            [x.to_dict() for x in libs],
            ("name", "latest_version", "version_count", "aliases", "description"),
        )
    return 0


@_guard
def cmd_libraries_get(args: argparse.Namespace) -> int:
    with _client(args) as client:
        if args.version is not None:
            _write(client.libraries.get_version(args.name, args.version).to_dict(), args.json)
        else:
            _write(client.libraries.get(args.name).to_dict(), args.json)
    return 0


@_guard
def cmd_libraries_versions(args: argparse.Namespace) -> int:
    with _client(args) as client:
        versions = list(client.libraries.versions(args.name))
    if args.json:
        _write([v.to_dict() for v in versions], True)
    else:
        rows = [{**v.to_dict(), "digest": v.digest[:12]} for v in versions]
        _table(
            rows,
            (
                "version",
                "ref",
                "env",
                "algo",
                "skill_dim",
                "aliases",
                "tags",
                "digest",
                "created_at",
            ),
        )
    return 0


@_guard
def cmd_libraries_set_alias(args: argparse.Namespace) -> int:
    with _client(args) as client:
        _write(client.libraries.set_alias(args.name, args.alias, args.version).to_dict(), args.json)
    return 0


def _add_libraries(
    sub: argparse._SubParsersAction[argparse.ArgumentParser], parent: argparse.ArgumentParser
) -> None:
    libs = sub.add_parser("libraries", help="browse the skill-library registry of a server")
    ls = libs.add_subparsers(dest="libraries_command", required=True, metavar="COMMAND")

    p = ls.add_parser("list", parents=[parent], help="every library")
    p.set_defaults(func=cmd_libraries_list)

    p = ls.add_parser("get", parents=[parent], help="one library, or one of its versions")
    p.add_argument("name")
    p.add_argument("version", nargs="?", type=int, default=None)
    p.set_defaults(func=cmd_libraries_get)

    p = ls.add_parser("versions", parents=[parent], help="versions of a library, newest first")
    p.add_argument("name")
    p.set_defaults(func=cmd_libraries_versions)

    p = ls.add_parser("set-alias", parents=[parent], help="point name:alias at a version")
    p.add_argument("name")
    p.add_argument("alias")
    p.add_argument("version", type=int)
    p.set_defaults(func=cmd_libraries_set_alias)


# --- mounting ------------------------------------------------------------------------------


def add_remote_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``jobs`` and ``libraries``, and make ``select`` remote-capable: an existing
    ``select`` (the local one of ``skillmatch``) gains ``--url``/``--token``/... and runs on
    the server when a URL is given; without one, a remote-only ``select`` is added."""
    parent = _remote_parent()
    if "select" in subparsers.choices:
        _augment_select(subparsers.choices["select"])
    else:
        _add_select(subparsers)
    _add_jobs(subparsers, parent)
    _add_libraries(subparsers, parent)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skillmatch-remote",
        description="The skillmatch CLI's remote commands, over the HTTP API.",
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_remote_commands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    func: Command = args.func
    return int(func(args))


if __name__ == "__main__":
    raise SystemExit(main())
