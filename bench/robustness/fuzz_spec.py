"""Long fuzz of the spec pipeline: task JSON -> parser -> type checker -> compiler -> evaluation
on a batch of states (float32 and float64) -> the reward check (trainer.epic.degenerate).

Every input must end as a typed error (SpecError with its code and a span inside the
expression, or DegenerateReward saying on how many states) or as finite rewards; anything else
is a crash. A seeded generator loop, no extra dependency: random grammar trees with hostile
numbers, token soup, mutations of valid expressions, random text, and task documents (goals
and waypoints with odd targets, as dicts or as JSON text with NaN tokens). The CI version is
tests/trainer/spec/test_fuzz_pipeline.py (hypothesis, a few seconds).

    python -m bench.robustness.fuzz_spec --seconds 120 --seed 0

Prints one JSON line: inputs tried, crashes (and the first few), outcomes, the slowest input
and its time, p99.
"""

from __future__ import annotations

import argparse
import json
import logging
import random
import time
from collections import Counter
from typing import Any

import torch

from trainer.epic.degenerate import DegenerateReward, check_values
from trainer.spec import ERROR_CODES, FUNCTIONS, SpecError, compile_task

SCHEMAS = {"planar": {"pos": 2}, "fetch": {"grip": 3, "grip_vel": 3, "block": 3}}
FEATURES = {env: list(schema) for env, schema in SCHEMAS.items()}
GOOD_NUMBERS = ["0", "1", "-1", "2", "0.5", "1e308", "1e-320", "128", "500", "1e38", "3.4e38", ".5"]
BAD_NUMBERS = ["1e999", "9" * 400, "nan", "inf", "0x10", "1_000", "5.", "1e", "--1"]
NUMBERS = GOOD_NUMBERS + BAD_NUMBERS
OPS = ["+", "-", "*", "/", "**", "<", "<=", ">", ">=", "==", "!=", "and", "or"]
TOKENS = [*OPS, "(", ")", "[", "]", ",", ".", "not", "prev", "x", "y", "z", "w", "__class__",
          "lambda", "import", "'a'", "\\", "@", "$", "\x00", "\u202e", *FUNCTIONS]  # fmt: skip

log = logging.getLogger("fuzz_spec")


def _states(env: str, n: int, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """Half uniform in [-128, 128], half small integers (zeros, ties, signs)."""
    gen = torch.Generator().manual_seed(0)
    d = sum(SCHEMAS[env].values())
    cont = torch.rand(2, n // 2, d, generator=gen, dtype=dtype) * 256 - 128
    ints = torch.randint(-2, 3, (2, n - n // 2, d), generator=gen).to(dtype)
    both = torch.cat([cont, ints], dim=1)
    return both[0], both[1]


STATES = {
    (env, dt): _states(env, 256, dt) for env in SCHEMAS for dt in (torch.float32, torch.float64)
}


def expr(rng: random.Random, env: str, depth: int = 0) -> str:
    """A random grammar tree: mostly scalar-ish and well-formed (so that many reach
    evaluation), with a share of bad names, numbers and arities, and huge values."""
    if depth > 4 or rng.random() < 0.3:
        r = rng.random()
        if r < 0.5:
            feat = rng.choice(FEATURES[env]) if rng.random() < 0.95 else "nope"
            pre = "prev." if rng.random() < 0.2 else ""
            comp = rng.choice([".x", ".y", ".x", "[-1]", "", "[7]"])
            return f"{pre}{feat}{comp}"
        if r < 0.9:
            return rng.choice(GOOD_NUMBERS if rng.random() < 0.9 else BAD_NUMBERS)
        return "[" + ", ".join(expr(rng, env, depth + 1) for _ in range(rng.randint(0, 4))) + "]"
    r = rng.random()
    if r < 0.45:
        return f"({expr(rng, env, depth + 1)} {rng.choice(OPS)} {expr(rng, env, depth + 1)})"
    if r < 0.55:
        return f"{rng.choice(['-', '-', 'not '])}{expr(rng, env, depth + 1)}"
    name = rng.choice([*FUNCTIONS, *FUNCTIONS, "open", "dits"])
    info = FUNCTIONS.get(name)
    if info is not None and rng.random() < 0.85:
        n = rng.randint(info.min_args, info.max_args or info.min_args + 2)
    else:
        n = rng.randint(0, 4)
    args = ", ".join(expr(rng, env, depth + 1) for _ in range(n))
    return f"{name}({args})"


def mutate(rng: random.Random, text: str) -> str:
    chars = list(text)
    for _ in range(rng.randint(1, 4)):
        i = rng.randint(0, len(chars))
        r = rng.random()
        if r < 0.4 and chars:
            del chars[min(i, len(chars) - 1)]
        elif r < 0.8:
            chars.insert(i, rng.choice("()[],.+-*/<>=! 019exyzp_\n"))
        else:
            chars.insert(i, rng.choice(TOKENS))
    return "".join(chars)


def number_value(rng: random.Random) -> Any:
    return rng.choice(
        [0, 1, -1, 500, 1e308, -1e308, float("nan"), float("inf"), 10**400, 1e-320, "1", None, True]
    )


def goal(rng: random.Random, env: str) -> dict[str, Any]:
    feat = rng.choice(FEATURES[env] + ["nope", ""])
    dim = SCHEMAS[env].get(feat, 2)
    target: Any = [
        rng.uniform(-600, 600) if rng.random() < 0.7 else number_value(rng)
        for _ in range(dim + rng.choice([0, 0, 0, 1, -1]))
    ]
    out: dict[str, Any] = {"feature": feat, "target": target}
    if rng.random() < 0.3:
        out["shape"] = rng.choice(["dense", "sparse", "round"])
        out["tolerance"] = rng.choice([0.05, 5.0, 0.0, -1.0, float("inf"), 1e308])
    return out


def reward_text(rng: random.Random, env: str) -> str:
    r = rng.random()
    if r < 0.5:
        return expr(rng, env)
    if r < 0.75:
        return mutate(rng, expr(rng, env))
    if r < 0.9:
        return " ".join(
            rng.choice(TOKENS + NUMBERS + FEATURES[env]) for _ in range(rng.randint(1, 12))
        )
    return "".join(chr(rng.randint(0, 0x2FF)) for _ in range(rng.randint(0, 40)))


def task(rng: random.Random, env: str) -> Any:
    r = rng.random()
    if r < 0.55:
        return {"reward": reward_text(rng, env)}
    if r < 0.75:
        return {"goal": goal(rng, env)}
    if r < 0.95:
        segs: list[Any] = []
        for _ in range(rng.randint(0, 5)):
            seg: dict[str, Any] = (
                {"goal": goal(rng, env)}
                if rng.random() < 0.5
                else {"reward": reward_text(rng, env)}
            )
            seg["steps"] = rng.choice([1, 10, 100, 0, -1, 10**7, 1.5, "3"])
            segs.append(seg)
        return {"waypoints": segs}
    return rng.choice([None, [], "pos.x", {"reward": 1}, {"x": 1}, {"reward": "pos.x", "goal": {}}])


def _source_of(doc: Any, location: str | None) -> str | None:
    if not isinstance(doc, dict) or location is None:
        return None
    if location == "reward":
        return doc.get("reward") if isinstance(doc.get("reward"), str) else None
    if location.startswith("waypoints[") and location.endswith("].reward"):
        seg = doc["waypoints"][int(location[len("waypoints[") : -len("].reward")])]
        return seg.get("reward")
    return None


def run_one(doc: Any, env: str, as_text: bool) -> str:
    """The outcome of one input; raises (AssertionError or anything else) on a crash."""
    given = json.dumps(doc, allow_nan=True) if as_text else doc
    try:
        compiled = compile_task(given, SCHEMAS[env])
    except SpecError as err:
        assert err.code in ERROR_CODES and err.message, err
        json.dumps(err.to_dict(), allow_nan=False)
        if err.span is not None:
            src = _source_of(doc, err.location)
            assert src is not None and 0 <= err.span[0] <= err.span[1] <= len(src), err
        return f"spec_error:{err.code}"
    outcome = "finite"
    for seg in compiled.segments:
        for dtype in (torch.float32, torch.float64):
            s, sn = STATES[(env, dtype)]
            out = seg.reward(s, sn)
            assert out.shape == (s.shape[0],) and out.dtype == dtype, (out.shape, out.dtype)
            try:
                check_values(out)
            except DegenerateReward as err:
                assert err.kind in ("non_finite", "constant") and err.total == s.shape[0]
                if dtype == torch.float32:
                    outcome = err.kind
                continue
            assert bool(torch.isfinite(out).all())
    return outcome


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="time budget")
    ap.add_argument("--max-inputs", type=int, default=0, help="stop after this many (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    rng = random.Random(args.seed)
    outcomes: Counter[str] = Counter()
    crashes: list[dict[str, str]] = []
    durations: list[float] = []
    slowest = (0.0, "")
    n_crashes = 0
    t_end = time.perf_counter() + args.seconds
    while time.perf_counter() < t_end and not (
        args.max_inputs and len(durations) >= args.max_inputs
    ):
        env = rng.choice(list(SCHEMAS))
        doc = task(rng, env)
        as_text = rng.random() < 0.3
        t0 = time.perf_counter()
        try:
            outcome = run_one(doc, env, as_text)
        except Exception as e:  # noqa: BLE001 - every other exception is a crash to report
            outcome = "crash"
            n_crashes += 1
            if len(crashes) < 5:
                crashes.append(
                    {"input": repr(doc)[:300], "error": f"{type(e).__name__}: {e}"[:300]}
                )
            log.warning("crash on %r: %r", doc, e)
        dt = time.perf_counter() - t0
        durations.append(dt)
        outcomes[outcome.split(":")[0]] += 1
        if dt > slowest[0]:
            slowest = (dt, repr(doc)[:200])
    durations.sort()
    line = {
        "bench": "fuzz_spec",
        "seed": args.seed,
        "seconds": args.seconds,
        "inputs": len(durations),
        "crashes": n_crashes,
        "outcomes": dict(sorted(outcomes.items())),
        "p50_ms": round(1e3 * durations[len(durations) // 2], 3) if durations else None,
        "p99_ms": round(1e3 * durations[int(0.99 * len(durations))], 3) if durations else None,
        "slowest_ms": round(1e3 * slowest[0], 2),
        "slowest_input": slowest[1],
        "first_crashes": crashes,
    }
    print(json.dumps(line))


if __name__ == "__main__":
    main()
