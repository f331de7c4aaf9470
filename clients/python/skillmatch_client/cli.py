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
import logging
import os
import sys
from collections.abc import Sequence

from skillmatch_client._cli.common import (
    Command,
    add_server_args,
    client,
    guard,
    json_arg,
    remote_parent,
    write,
)
from skillmatch_client._cli.jobs import add_jobs
from skillmatch_client._cli.libraries import add_libraries

log = logging.getLogger("skillmatch_client.cli")

# The server's /select enums, as plain strings (the SDK never imports the server; a test checks
# these against its OpenAPI document).
VARIANTS = ("offline", "rollout")


# --- select --------------------------------------------------------------------------------


def is_remote(args: argparse.Namespace) -> bool:
    """``select`` runs on a server when ``--url`` or ``$SKILLMATCH_URL`` is given (and not
    ``--local``)."""
    if getattr(args, "local", False):
        return False
    return bool(getattr(args, "url", None) or os.environ.get("SKILLMATCH_URL"))


@guard
def cmd_select(args: argparse.Namespace) -> int:
    """``POST /select`` through the SDK; prints the selection as JSON."""
    task = json_arg(args.task, "--task")
    args._task = task
    sampling = json_arg(args.sampling, "--sampling") if args.sampling else None
    budget = json_arg(args.budget, "--budget") if getattr(args, "budget", None) else None
    with client(args) as c:
        sel = c.select(
            library=str(args.library),
            task=task,
            method=args.method,
            metric=getattr(args, "metric", None),
            variant=args.variant,
            seed=args.seed,
            sampling=sampling,
            budget=budget,
            scene=getattr(args, "scene", None),
        )
    write(sel.to_dict(), args.json)
    return 0


def _add_select_remote_args(p: argparse.ArgumentParser, *, standalone: bool) -> None:
    g = p.add_argument_group("remote (with --url or $SKILLMATCH_URL)")
    add_server_args(
        g,
        url_help="run on this server instead of locally (default $SKILLMATCH_URL)",
        timeout_help="request timeout, seconds",
    )
    # Methods and metrics are the server's registries: it refuses an unknown one with a 422
    # that lists its own, so a new one needs no SDK release.
    g.add_argument(
        "--metric", default=None, help="a metric of the server's (default: the library's)"
    )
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
    p.add_argument("--method", default="cem", help="a selection method of the server's")
    p.add_argument("--variant", default=None, choices=VARIANTS)
    p.add_argument(
        "--scene", default=None, help="an obstacle layout of the library's env (barrier, tunnel)"
    )
    p.add_argument("--sampling", default=None, help="JSON overrides of the EPIC sampling")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--json", action="store_true", help="one JSON line")
    _add_select_remote_args(p, standalone=True)
    p.set_defaults(func=cmd_select)


# --- mounting ------------------------------------------------------------------------------


def add_remote_commands(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``jobs`` and ``libraries``, and make ``select`` remote-capable: an existing
    ``select`` (the local one of ``skillmatch``) gains ``--url``/``--token``/... and runs on
    the server when a URL is given; without one, a remote-only ``select`` is added."""
    parent = remote_parent()
    if "select" in subparsers.choices:
        _augment_select(subparsers.choices["select"])
    else:
        _add_select(subparsers)
    add_jobs(subparsers, parent)
    add_libraries(subparsers, parent)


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
