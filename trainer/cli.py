"""The science commands of the ``skillmatch`` CLI: pretrain, fit-dynamics, select, evaluate.

``service.cli`` adds serve / worker / migrate on top; this module never imports service.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path
from typing import Any

from trainer.selection.methods import DEFAULT_METHOD, METHOD_NAMES, METHODS, SEQUENCE_VARIANTS

log = logging.getLogger("skillmatch")


def read_task_arg(value: str) -> Any:
    """A task given inline as JSON, or as @path to a JSON file."""
    text = Path(value[1:]).read_text() if value.startswith("@") else value
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise SystemExit(f"--task is not valid JSON: {e}") from None


def parse_settings(items: list[str]) -> dict[str, Any]:
    """``--set KEY=VALUE`` pairs; VALUE is JSON (``0.1``, ``"start"``), or a bare string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set {item!r}: expected KEY=VALUE")
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out


def cmd_pretrain(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from trainer.pipelines.train_library import make_config, train_library

    named = {
        "skill_dim": args.skill_dim,
        "seed": args.seed,
        "pair_mode": args.pair_mode,
        "start_states": args.start_states,
        "threads": args.threads,
        "steps": args.steps,
    }
    settings = parse_settings(args.set)
    clash = sorted(set(settings) & set(named))
    if clash:
        flags = ", ".join("--" + k.replace("_", "-") for k in clash)
        raise SystemExit(f"skillmatch pretrain: set {flags} with its own flag, not --set")
    try:
        cfg = make_config(args.algo, args.env, **settings, **named)
    except ValueError as e:
        raise SystemExit(f"skillmatch pretrain: {e}") from None
    bar = tqdm(total=cfg.steps, unit="step", disable=args.no_progress, dynamic_ncols=True)

    def progress(step: int, total: int, metrics: dict[str, float]) -> bool:
        bar.update(step - bar.n)
        key = "disc_acc" if "disc_acc" in metrics else "dyn_nll"
        bar.set_postfix({key: f"{metrics.get(key, 0):.3f}"})
        return True

    path, result = train_library(cfg, args.out, progress)
    bar.close()
    log.info(
        "wrote %s (%d env steps, %d updates, %.0f s)",
        path,
        result.env_steps,
        result.updates,
        result.wall_s,
    )
    return 0


def cmd_fit_dynamics(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from trainer.library.format import LibraryError, read_manifest
    from trainer.pipelines.fit_model import fit_library_model

    bars: list[tqdm[Any]] = []  # made at the first progress point: none for a refusal

    def progress(step: int, total: int) -> bool:
        if not bars:
            bars.append(
                tqdm(total=total, unit="step", disable=args.no_progress, dynamic_ncols=True)
            )
        bars[0].update(step - bars[0].n)
        return True

    try:
        path, report = fit_library_model(
            args.library, args.out, steps=args.steps, seed=args.seed, progress=progress
        )
    except (ValueError, LibraryError) as e:  # CannotFitModel is a ValueError
        raise SystemExit(f"skillmatch fit-dynamics: {e}") from None
    finally:
        for bar in bars:
            bar.close()
    manifest, digest = read_manifest(path)
    out = {
        "path": str(path),
        "digest": digest,
        "parent": manifest["parent"],
        "dynamics": manifest["dynamics"],
        "selection": manifest["selection"],
    }
    _emit(out, True)
    log.info(
        "wrote %s: held-out R2 %.4f, one-step RMSE %.4g (%.1f s)",
        path,
        report.r2,
        report.one_step_rmse,
        report.wall_s,
    )
    return 0


def _load_task(library_env_schema: dict[str, int], raw: Any) -> Any:
    from trainer.spec import SpecError, compile_task, parse_task

    try:
        return compile_task(parse_task(raw), library_env_schema)
    except SpecError as e:
        where = f" at {e.location}" if e.location else ""
        span = f" (chars {e.span[0]}-{e.span[1]})" if e.span else ""
        raise SystemExit(f"task error [{e.code}]{where}{span}: {e.message}") from None


def context_cache_dir() -> Path | None:
    """Where the local CLI keeps matching contexts between calls: $SKILLMATCH_CONTEXT_CACHE,
    else $XDG_CACHE_HOME/skillmatch/contexts (~/.cache/...); "off" (or "") keeps none."""
    env = os.environ.get("SKILLMATCH_CONTEXT_CACHE")
    if env is not None:
        return None if env.strip().lower() in ("", "off") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "skillmatch" / "contexts"


def cmd_select(args: argparse.Namespace) -> int:
    from trainer.library.format import load_library
    from trainer.library.sampling import sampling_config
    from trainer.selection.default_metric import resolve_metric
    from trainer.selection.matching import select_for_task
    from trainer.selection.methods import get_method

    lib = load_library(args.library)
    task = _load_task(lib.env.matching_schema, read_task_arg(args.task))
    sampling = json.loads(args.sampling) if args.sampling else None
    from trainer.runtime.context_store import load_or_build

    matching = load_or_build(
        context_cache_dir(), lib, sampling_config(lib, sampling, seed=args.seed)
    )
    # --metric comes with the remote options (skillmatch_client.cli) and applies locally too;
    # without it, the library's recommended metric (as on the server).
    choice = resolve_metric(
        lib.manifest, getattr(args, "metric", None), get_method(args.method).metrics
    )
    from trainer.envs import scene_start
    from trainer.epic import DegenerateReward

    try:
        start = scene_start(lib.env.name, args.scene) if args.scene else None
        result = select_for_task(
            matching,
            task,
            args.method,
            seed=args.seed,
            metric=choice.metric,
            variant=args.variant,
            start=start,
        )
    except DegenerateReward as e:
        raise SystemExit(f"task error [degenerate_reward]: {e}") from None
    except ValueError as e:
        raise SystemExit(f"task error: {e}") from None
    for warning in result.warnings:
        log.warning("%s", warning)
    out = {**result.to_dict(), **choice.to_dict()}
    out.update(
        library=str(args.library),
        library_digest=lib.digest,
        spec_hash=task.spec_hash,
        sampling=matching.sampling.to_dict(),
        context_ms=round(matching.build_ms, 1),
    )
    _emit(out, args.json)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from trainer.evaluation.harness import DEFAULT_METHODS, evaluate_task
    from trainer.library.format import load_library

    lib = load_library(args.library)
    task = _load_task(lib.env.matching_schema, read_task_arg(args.task))
    methods = args.methods.split(",") if args.methods else list(DEFAULT_METHODS)
    sampling = json.loads(args.sampling) if args.sampling else None
    from tqdm import tqdm

    from trainer.epic import DegenerateReward

    with tqdm(total=len(methods), unit="method", disable=args.no_progress) as bar:
        try:
            res = evaluate_task(
                lib,
                task,
                methods,
                seeds=args.seeds,
                sampling=sampling,
                progress=lambda m: bar.update(1),
            )
        except DegenerateReward as e:
            raise SystemExit(f"task error [degenerate_reward]: {e}") from None
    _emit(res, args.json)
    return 0


def _emit(obj: dict[str, Any], as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(obj) + "\n")
    else:
        sys.stdout.write(json.dumps(obj, indent=2) + "\n")


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("pretrain", help="pretrain a skill library without reward")
    # Checked by make_config (not argparse choices: naming them here would import torch at parse).
    p.add_argument(
        "--env",
        default="planar",
        help="env id (trainer.envs.ENV_SPECS); an unknown one lists the known ones",
    )
    p.add_argument("--algo", default="cic", help="cic | dads")
    p.add_argument("--skill-dim", type=int, default=None, help="default: the env's")
    p.add_argument("--steps", type=int, default=None, help="env steps (default: the env's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--pair-mode",
        choices=["step", "start"],
        default=None,
        help="discriminator pairs (default: step)",
    )
    p.add_argument(
        "--start-states",
        choices=["fixed", "uniform"],
        default=None,
        help="where pretraining episodes start (default: the env's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any other hyperparameter of the algo's config (repeatable), "
        "e.g. --set temperature=0.1",
    )
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_pretrain)

    p = sub.add_parser(
        "fit-dynamics",
        help="fit a new dynamics model for a CIC library (format 2) and write it as a new "
        "version (same skills, new model; its manifest names the parent)",
    )
    p.add_argument("library", type=Path, help="the library directory to fit a model for")
    p.add_argument("--out", required=True, type=Path, help="the new version's directory")
    p.add_argument("--steps", type=int, default=2000, help="gradient steps per ensemble member")
    p.add_argument("--seed", type=int, default=None, help="default: the library's seed")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_fit_dynamics)

    p = sub.add_parser("select", help="pick the skill whose intrinsic reward best matches a task")
    p.add_argument("--library", required=True, type=Path)
    p.add_argument("--task", required=True, help="task JSON, or @file.json")
    p.add_argument(
        "--method",
        default=DEFAULT_METHOD,
        choices=METHOD_NAMES,
        help="; ".join(m.describe() for m in METHODS.values()),
    )
    p.add_argument(
        "--variant",
        default="offline",
        choices=SEQUENCE_VARIANTS,
        help="sequencing variant for waypoint tasks",
    )
    p.add_argument(
        "--scene",
        default=None,
        help="an obstacle layout of the library's env the task runs in, for its start state "
        "(fetch_push: barrier, tunnel)",
    )
    p.add_argument("--sampling", default=None, help="JSON overrides of the library's EPIC sampling")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="one JSON line")
    p.set_defaults(func=cmd_select)

    p = sub.add_parser("evaluate", help="zero-shot comparison of selection methods on a task")
    p.add_argument("--library", required=True, type=Path)
    p.add_argument("--task", required=True, help="task JSON, or @file.json")
    p.add_argument(
        "--methods",
        default=None,
        help="comma-separated: default (the library's recommended selector), irm_cem, ... "
        "(IRM with EPIC), imagined, epic+imagined, imagined_min, l1, l2, ... (other metrics, "
        "by CEM), grid, env_rollout, env_cem, random, relabel; default: the main methods and "
        "'default'",
    )
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--sampling", default=None)
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_evaluate)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="skillmatch", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true")
    sub = parser.add_subparsers(dest="command", required=True)
    add_commands(sub)
    return parser


def run(parser: argparse.ArgumentParser, argv: list[str] | None = None) -> int:
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not args.verbose:  # httpx logs every request at INFO: noise before our own messages
        logging.getLogger("httpx").setLevel(logging.WARNING)
    from trainer.library.format import LibraryError

    try:
        return int(args.func(args))
    except LibraryError as e:  # a path that is not a (valid) library: say so, no traceback
        log.error("%s", e)
        return 2


def main(argv: list[str] | None = None) -> int:
    return run(build_parser(), argv)


if __name__ == "__main__":
    raise SystemExit(main())
