"""The ``skillmatch`` console script: the trainer's science commands plus the service's."""

from __future__ import annotations

import argparse

from trainer import cli as trainer_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skillmatch", description="Skill selection by intrinsic reward matching")
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    trainer_cli.add_commands(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    return trainer_cli.run(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
