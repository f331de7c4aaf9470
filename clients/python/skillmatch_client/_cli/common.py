"""What the remote commands share: reading arguments, printing, the client, SDK errors as exit
statuses, the server options, command groups."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from skillmatch_client._client import Client

    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

Command = Callable[[argparse.Namespace], int]
EXIT_ERROR = 1
EXIT_WAIT_TIMEOUT = 124


def json_arg(value: str, what: str) -> Any:
    """Inline JSON, or ``@path`` to a JSON file."""
    text = Path(value[1:]).read_text() if value.startswith("@") else value
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise SystemExit(f"{what} is not valid JSON: {e}") from None


def kv(values: Sequence[str] | None) -> dict[str, Any]:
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


def write(obj: Any, one_line: bool = False) -> None:
    text = json.dumps(obj) if one_line else json.dumps(obj, indent=2)
    sys.stdout.write(text + "\n")


def table(rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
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


def client(args: argparse.Namespace) -> Client:
    """The client of the server options (:func:`add_server_args`)."""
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


def guard(fn: Command) -> Command:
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


def add_server_args(g: argparse._ArgumentGroup, *, url_help: str, timeout_help: str) -> None:
    """``--url``, ``--token``, ``--timeout``, ``--max-retries``: what :func:`client` reads."""
    g.add_argument("--url", default=None, help=url_help)
    g.add_argument("--token", default=None, help="bearer token (default $SKILLMATCH_TOKEN)")
    g.add_argument("--timeout", type=float, default=None, help=timeout_help)
    g.add_argument("--max-retries", type=int, default=None)


def remote_parent() -> argparse.ArgumentParser:
    """The options of every command of a :class:`CommandGroup`: the server ones, ``--json``."""
    p = argparse.ArgumentParser(add_help=False)
    add_server_args(
        p.add_argument_group("server"),
        url_help="server URL (default $SKILLMATCH_URL, else http://127.0.0.1:8000)",
        timeout_help="per-request timeout, seconds",
    )
    p.add_argument("--json", action="store_true", help="machine-readable: one JSON document")
    return p


class CommandGroup:
    """``skillmatch NAME COMMAND ...``: a command with commands of its own, each taking the
    options of ``parent``."""

    def __init__(
        self, sub: Subparsers, parent: argparse.ArgumentParser, name: str, help: str
    ) -> None:
        group = sub.add_parser(name, help=help)
        self._sub = group.add_subparsers(dest=f"{name}_command", required=True, metavar="COMMAND")
        self._parent = parent

    def add(self, name: str, func: Command, help: str) -> argparse.ArgumentParser:
        """Add the command ``name`` that runs ``func``; returns its parser, for its arguments."""
        p = self._sub.add_parser(name, parents=[self._parent], help=help)
        p.set_defaults(func=func)
        return p
