"""``libraries list|get|versions|upload|set-alias``: the skill-library registry of a server."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from skillmatch_client._cli.common import (
    EXIT_ERROR,
    CommandGroup,
    client,
    guard,
    json_arg,
    table,
    write,
)

if TYPE_CHECKING:
    from skillmatch_client._cli.common import Subparsers

LIBRARY_COLUMNS = ("name", "latest_version", "version_count", "aliases", "description")
VERSION_COLUMNS = (
    "version",
    "ref",
    "env",
    "algo",
    "skill_dim",
    "aliases",
    "tags",
    "digest",
    "created_at",
)


@guard
def cmd_libraries_list(args: argparse.Namespace) -> int:
    with client(args) as c:
        libs = list(c.libraries.list())
    if args.json:
        write([x.to_dict() for x in libs], True)
    else:
        table([x.to_dict() for x in libs], LIBRARY_COLUMNS)
    return 0


@guard
def cmd_libraries_get(args: argparse.Namespace) -> int:
    with client(args) as c:
        if args.version is not None:
            write(c.libraries.get_version(args.name, args.version).to_dict(), args.json)
        else:
            write(c.libraries.get(args.name).to_dict(), args.json)
    return 0


@guard
def cmd_libraries_versions(args: argparse.Namespace) -> int:
    with client(args) as c:
        versions = list(c.libraries.versions(args.name))
    if args.json:
        write([v.to_dict() for v in versions], True)
    else:
        table([{**v.to_dict(), "digest": v.digest[:12]} for v in versions], VERSION_COLUMNS)
    return 0


@guard
def cmd_libraries_upload(args: argparse.Namespace) -> int:
    """Pack a local library directory and register it as the next version (prints it)."""
    lineage = json_arg(args.lineage, "--lineage") if args.lineage else None
    if lineage is not None and not isinstance(lineage, dict):
        raise SystemExit("--lineage must be a JSON object")
    with client(args) as c:
        try:
            v = c.libraries.upload(
                args.name,
                args.path,
                lineage=lineage,
                tags=args.tag,
                description=args.description,
                alias=args.alias,
                compress=args.gzip,
            )
        except (OSError, ValueError) as e:  # not a library directory here: no request sent
            sys.stderr.write(f"skillmatch: {e}\n")
            return EXIT_ERROR
    write(v.to_dict(), args.json)
    return 0


@guard
def cmd_libraries_set_alias(args: argparse.Namespace) -> int:
    with client(args) as c:
        write(c.libraries.set_alias(args.name, args.alias, args.version).to_dict(), args.json)
    return 0


def add_libraries(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``libraries COMMAND``, each command with the options of ``parent``."""
    g = CommandGroup(
        sub, parent, "libraries", help="browse the skill-library registry of a server, upload"
    )
    g.add("list", cmd_libraries_list, "every library")

    p = g.add("get", cmd_libraries_get, "one library, or one of its versions")
    p.add_argument("name")
    p.add_argument("version", nargs="?", type=int, default=None)

    p = g.add("versions", cmd_libraries_versions, "versions of a library, newest first")
    p.add_argument("name")

    p = g.add(
        "upload",
        cmd_libraries_upload,
        "upload a library directory of this machine as the next version of a library",
    )
    p.add_argument("name")
    p.add_argument("path", help="a library directory (manifest.json and the files it lists)")
    p.add_argument("--tag", action="append", default=None, help="a tag (repeatable)")
    p.add_argument("--alias", default=None, help="point this alias at the new version")
    p.add_argument("--description", default=None)
    p.add_argument("--lineage", default=None, help="JSON object (or @file.json)")
    p.add_argument("--gzip", action="store_true", help="compress the archive")

    p = g.add("set-alias", cmd_libraries_set_alias, "point name:alias at a version")
    p.add_argument("name")
    p.add_argument("alias")
    p.add_argument("version", type=int)
