"""``jobs create|get|list|cancel|wait|events``: submit, follow and cancel jobs on a server."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING, Any

from skillmatch_client._cli.common import (
    EXIT_ERROR,
    CommandGroup,
    client,
    guard,
    json_arg,
    kv,
    table,
    write,
)

if TYPE_CHECKING:
    from skillmatch_client._cli.common import Subparsers
    from skillmatch_client._client import Client
    from skillmatch_client.types import Job

JOB_COLUMNS = ("id", "kind", "status", "progress", "attempt", "created_at")
KINDS = ("pretrain", "finetune", "evaluate", "fit_dynamics")
STATUSES = ("queued", "running", "succeeded", "failed", "canceled")


def _job_row(job: Job) -> dict[str, Any]:
    row = job.to_dict()
    p = job.progress
    row["progress"] = None if p is None else (f"{p.step}/{p.total}" if p.total else p.step)
    return row


def _wait_and_report(c: Client, args: argparse.Namespace, job: Job) -> int:
    done = c.jobs.wait(
        job.id, timeout=args.wait_timeout, poll_interval=args.poll, progress=not args.no_progress
    )
    write(done.to_dict(), args.json)
    if done.status != "succeeded":
        err = f": {done.error.message}" if done.error else ""
        sys.stderr.write(f"skillmatch: job {done.id} {done.status}{err}\n")
        return EXIT_ERROR
    return 0


@guard
def cmd_jobs_create(args: argparse.Namespace) -> int:
    params = json_arg(args.params, "--params") if args.params else {}
    if not isinstance(params, dict):
        raise SystemExit("--params must be a JSON object")
    params.update(kv(args.param))
    with client(args) as c:
        job = c.jobs.create(
            args.kind, params, max_attempts=args.max_attempts, idempotency_key=args.idempotency_key
        )
        if args.wait:
            return _wait_and_report(c, args, job)
    write(job.to_dict(), args.json)
    return 0


@guard
def cmd_jobs_get(args: argparse.Namespace) -> int:
    with client(args) as c:
        write(c.jobs.get(args.id).to_dict(), args.json)
    return 0


@guard
def cmd_jobs_list(args: argparse.Namespace) -> int:
    with client(args) as c:
        page = c.jobs.list(status=args.status, kind=args.kind, limit=args.limit)
        jobs = list(page) if args.all else page.items
    if args.json:
        write([j.to_dict() for j in jobs], True)
    else:
        table([_job_row(j) for j in jobs], JOB_COLUMNS)
    return 0


@guard
def cmd_jobs_cancel(args: argparse.Namespace) -> int:
    with client(args) as c:
        job = c.jobs.cancel(args.id)
        if args.wait:
            done = c.jobs.wait(job.id, timeout=args.wait_timeout, poll_interval=args.poll)
            write(done.to_dict(), args.json)
            return 0 if done.status == "canceled" else EXIT_ERROR
    write(job.to_dict(), args.json)
    return 0


@guard
def cmd_jobs_wait(args: argparse.Namespace) -> int:
    with client(args) as c:
        return _wait_and_report(c, args, c.jobs.get(args.id))


@guard
def cmd_jobs_events(args: argparse.Namespace) -> int:
    with client(args) as c:
        events = (
            c.jobs.follow(args.id, after=args.after, poll_interval=args.poll)
            if args.follow
            else iter(c.jobs.events(args.id, after=args.after))
        )
        for e in events:
            if args.json:
                write(e.to_dict(), True)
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


def add_jobs(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``jobs COMMAND``, each command with the options of ``parent``."""
    g = CommandGroup(sub, parent, "jobs", help="submit, follow and cancel jobs on a server")
    p = g.add("create", cmd_jobs_create, "submit a job (prints it, or --wait)")
    p.add_argument("kind", choices=KINDS)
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

    p = g.add("get", cmd_jobs_get, "one job")
    p.add_argument("id")

    p = g.add("list", cmd_jobs_list, "jobs, newest first")
    p.add_argument("--status", choices=STATUSES)
    p.add_argument("--kind", choices=KINDS)
    p.add_argument("--limit", type=int, default=None, help="page size")
    p.add_argument("--all", action="store_true", help="every page, not just the first")

    p = g.add("cancel", cmd_jobs_cancel, "cancel a job")
    p.add_argument("id")
    p.add_argument("--wait", action="store_true", help="wait until it is canceled")
    _add_wait_args(p)

    p = g.add("wait", cmd_jobs_wait, "wait for a job to finish (progress bar on stderr)")
    p.add_argument("id")
    p.add_argument("--no-progress", action="store_true")
    _add_wait_args(p)

    p = g.add("events", cmd_jobs_events, "a job's logs and metrics")
    p.add_argument("id")
    p.add_argument("--after", type=int, default=None, help="only events with a larger id")
    p.add_argument("-f", "--follow", action="store_true", help="keep listening until done")
    p.add_argument("--poll", type=float, default=1.0)
