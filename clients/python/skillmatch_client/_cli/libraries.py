"""``libraries list|get|versions|set-alias``: browse the skill-library registry of a server."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from skillmatch_client._cli.common import CommandGroup, client, guard, table, write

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
def cmd_libraries_set_alias(args: argparse.Namespace) -> int:
    with client(args) as c:
        write(c.libraries.set_alias(args.name, args.alias, args.version).to_dict(), args.json)
    return 0


def add_libraries(sub: Subparsers, parent: argparse.ArgumentParser) -> None:
    """``libraries COMMAND``, each command with the options of ``parent``."""
    g = CommandGroup(sub, parent, "libraries", help="browse the skill-library registry of a server")
    g.add("list", cmd_libraries_list, "every library")

    p = g.add("get", cmd_libraries_get, "one library, or one of its versions")
    p.add_argument("name")
    p.add_argument("version", nargs="?", type=int, default=None)

    p = g.add("versions", cmd_libraries_versions, "versions of a library, newest first")
    p.add_argument("name")

    p = g.add("set-alias", cmd_libraries_set_alias, "point name:alias at a version")
    p.add_argument("name")
    p.add_argument("alias")
    p.add_argument("version", type=int)
