"""The ``skillmatch`` console script: the trainer's science commands plus the service's.

Service commands: ``serve`` (HTTP API under uvicorn, with an in-process job worker unless
``--no-worker``), ``migrate`` (alembic upgrade head) and ``worker`` (a job worker process).
"""

from __future__ import annotations

import argparse
import logging
import os

from trainer import cli as trainer_cli

log = logging.getLogger("skillmatch")

LOOPBACK = {"127.0.0.1", "localhost", "::1"}


def cmd_migrate(args: argparse.Namespace) -> int:
    from service.config import Settings
    from service.db import migrate
    from service.db.engine import make_engine

    settings = Settings()
    engine = make_engine(settings.resolved_database_url, pool=False)
    try:
        before = migrate.migration_state(engine)
        migrate.upgrade(engine, args.revision)
        after = migrate.migration_state(engine)
    finally:
        engine.dispose()
    url = engine.url.render_as_string(hide_password=True)
    if before.current == after.current:
        log.info("%s is up to date (%s)", url, ", ".join(sorted(after.current)) or "empty")
    else:
        log.info(
            "migrated %s: %s -> %s",
            url,
            ", ".join(sorted(before.current)) or "empty",
            ", ".join(sorted(after.current)),
        )
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.config import Settings
    from service.db import migrate
    from service.db.engine import make_engine

    if args.no_worker:
        os.environ["SKILLMATCH_WORKER"] = "false"
    if args.migrate:
        os.environ["SKILLMATCH_AUTO_MIGRATE"] = "true"
    settings = Settings()
    if not settings.auto_migrate:
        engine = make_engine(settings.resolved_database_url, pool=False)
        try:
            migrate.require_current(engine)
        except migrate.DatabaseNotMigrated as e:
            log.error("%s", e)
            return 2
        finally:
            engine.dispose()
    if args.host not in LOOPBACK and not settings.tokens:
        if not (settings.allow_anonymous or args.allow_anonymous):
            log.error(
                "refusing to serve on %s without SKILLMATCH_TOKENS: every write endpoint would "
                "be open to the network; set tokens, or pass --allow-anonymous "
                "(SKILLMATCH_ALLOW_ANONYMOUS=true) to accept that",
                args.host,
            )
            return 2
        log.warning("serving on %s without SKILLMATCH_TOKENS: write endpoints are open", args.host)
    if args.workers > 1 and args.migrate:
        log.error("--migrate with --workers > 1 would race; run `skillmatch migrate` first")
        return 2
    # Each process is one Python interpreter: /select is CPU-bound Python glue around small
    # torch ops, so one process tops out near one core (docs/benchmarks.md, /select under load).
    level = "debug" if args.verbose else "info"
    if args.workers > 1:  # a socket per process, so connections spread over them
        from service.multiserve import serve

        return serve(args.host, args.port, args.workers, level, args.access_log)
    uvicorn.run(
        "service.app:create_app",
        factory=True,
        host=args.host,
        port=args.port,
        log_level=level,
        access_log=args.access_log,
    )
    return 0


def cmd_worker(args: argparse.Namespace) -> int:
    from service.jobs.worker import run_worker_process

    return run_worker_process(poll_interval=args.poll_interval, worker_id=args.worker_id)


def add_worker_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "worker",
        help="run a job worker (pretrain / finetune / evaluate / fit_dynamics jobs) "
        "against the configured database",
    )
    p.add_argument(
        "--poll-interval", type=float, default=1.0, help="seconds between queue polls when idle"
    )
    p.add_argument("--worker-id", default=None, help="name in job records (default host:pid)")
    p.set_defaults(func=cmd_worker)


def add_service_commands(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the HTTP API (uvicorn)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument(
        "--no-worker",
        action="store_true",
        help="do not run the in-process job worker (SKILLMATCH_WORKER=false)",
    )
    p.add_argument(
        "--migrate",
        action="store_true",
        help="apply pending migrations at start (SKILLMATCH_AUTO_MIGRATE=true)",
    )
    p.add_argument("--access-log", action="store_true", help="log every request")
    p.add_argument(
        "--allow-anonymous",
        action="store_true",
        help="serve a non-loopback address without SKILLMATCH_TOKENS (writes open to anyone)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=1,
        help="HTTP worker processes (each keeps its own matching cache and, unless "
        "--no-worker, its own in-process job worker)",
    )
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("migrate", help="create or upgrade the database schema (alembic)")
    p.add_argument("--revision", default="head")
    p.set_defaults(func=cmd_migrate)

    add_worker_command(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="skillmatch", description="Skill selection by intrinsic reward matching"
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    trainer_cli.add_commands(sub)
    add_service_commands(sub)
    add_sdk_commands(sub)
    return parser


def add_sdk_commands(sub: argparse._SubParsersAction) -> None:
    """The remote commands from the SDK (clients/python), when it is installed: ``jobs``,
    ``libraries``, and ``select --url`` / ``$SKILLMATCH_URL`` (else ``select`` stays local)."""
    try:
        from skillmatch_client.cli import add_remote_commands
    except ImportError:
        return
    add_remote_commands(sub)


def main(argv: list[str] | None = None) -> int:
    return trainer_cli.run(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
