"""Hostile inputs: every one is a SpecError (never another exception, a hang or a crash).
How fast they are rejected is bench/robustness/fuzz_spec.py's business; here a time bound only
guards against a hang."""

from __future__ import annotations

import json
import sys

import pytest
import torch

from trainer.spec import SpecError, compile_expression, compile_task, parse_task

from .conftest import FETCH, HANG_GUARD, PLANAR, batch

HOSTILE: dict[str, str] = {
    "dunder import": "__import__('os')",
    "dunder import no quotes": "__import__(os)",
    "dunder attribute": "pos.__class__",
    "dunder chain": "pos.__class__.__bases__[0].__subclasses__()",
    "dunder name": "__builtins__",
    "attribute chain": "pos.x.y.z",
    "attribute chain unknown": "a.b.c",
    "method call": "pos.x.real()",
    "lambda": "lambda x: x",
    "lambda call": "(lambda: 1)()",
    "import": "import os",
    "from import": "from os import system",
    "exec": "exec('import os')",
    "eval": "eval('1')",
    "compile": "compile('1', 'x', 'eval')",
    "open": "open('/etc/passwd')",
    "getattr": "getattr(pos, 'x')",
    "getattr bare": "getattr(pos, x)",
    "globals": "globals()",
    "huge literal 5000 digits": "9" * 5000,
    "huge literal 4000 digits": "9" * 4000,
    "huge float": "1e999",
    "huge float in vector": "-dist(pos, [1e999, 0])",
    "huge negative": "-1" + "0" * 400,
    "deep parens 10k": "(" * 10_000 + "pos.x" + ")" * 10_000,
    "deep parens 2k": "(" * 2000 + "pos.x" + ")" * 2000,
    "deep brackets": "[" * 2000 + "1" + "]" * 2000,
    "deep unary minus 10k": "-" * 10_000 + "pos.x",
    "deep unary minus 4k": "-" * 4000 + "pos.x",
    "deep unary plus": "+" * 4000 + "pos.x",
    "deep not 10k": "not " * 10_000 + "pos.x",
    "deep not 1k": "not " * 1000 + "pos.x",
    "deep calls": "abs(" * 1000 + "pos.x" + ")" * 1000,
    "long sum": "+".join(["pos.x"] * 600),
    "long sum of numbers": "+".join(["1"] * 2000),
    "long power chain": "**".join(["pos.x"] * 600),
    "many parens": "((((((((((((((((((((((((((((((pos.x))))))))))))))))))))))))))))))+" * 60 + "1",
    "many tokens": "(((pos.x)))+" * 300 + "1",
    "long vector": "sum([" + ",".join(["1"] * 1500) + "])",
    "deep but short": "abs(" * 40 + "pos.x" + ")" * 40,
    "deep mixed": "-(" * 40 + "pos.x" + ")" * 40,
    "one megabyte": "x" * 1_000_000,
    "one megabyte of spaces": " " * 1_000_000 + "pos.x",
    "nan": "nan",
    "NaN": "NaN",
    "inf": "inf",
    "minus inf": "-inf",
    "Infinity": "Infinity",
    "nan in vector": "dist(pos, [nan, 0])",
    "float nan call": "float('nan')",
    "cyrillic o": "-dist(p\u043es, [1, 2])",
    "cyrillic r": "\u0440os.x",
    "fullwidth digits": "pos.x + \uff11\uff12",
    "fullwidth letters": "\uff50\uff4f\uff53.x",
    "greek": "\u03c0 * 2",
    "arabic digits": "pos.x + \u0661",
    "zero width space": "pos\u200b.x",
    "nbsp": "pos.x\u00a0+ 1",
    "null byte": "pos.x\x00",
    "null byte middle": "pos\x00.x",
    "escape": "pos.x\x1b[31m",
    "f-string": "f'{pos}'",
    "f-string double": 'f"{pos.x}"',
    "bytes": "b'x'",
    "list comprehension": "[x for x in pos]",
    "generator": "sum(x for x in pos)",
    "dict": "{'a': 1}",
    "set": "{1, 2}",
    "slice": "pos[0:1]",
    "slice open": "pos[:]",
    "slice step": "pos[::2]",
    "tuple index": "pos[0, 1]",
    "expression index": "pos[1 + 0]",
    "float index": "pos[0.0]",
    "keyword arg": "clip(pos.x, lo=0, hi=1)",
    "keyword only": "norm(v=pos)",
    "starred arg": "max(*pos)",
    "double starred": "max(**pos)",
    "semicolon": "pos.x; import os",
    "newline statement": "pos.x\nimport os",
    "assignment": "x = 1",
    "walrus": "(x := pos.x)",
    "augmented": "pos.x += 1",
    "conditional": "pos.x if pos.y else 0",
    "ternary c": "pos.x > 0 ? 1 : 0",
    "chained comparison": "0 < pos.x < 1",
    "is": "pos.x is None",
    "in": "1 in pos",
    "None": "None",
    "True python": "True",
    "bitwise and": "pos.x & 1",
    "bitwise or": "pos.x | 1",
    "xor": "pos.x ^ 2",
    "invert": "~pos.x",
    "shift": "pos.x << 2",
    "modulo": "pos.x % 2",
    "floor div": "pos.x // 2",
    "matmul": "pos @ pos",
    "string": "'pos'",
    "comment": "pos.x # comment",
    "backslash": "pos.x \\\n + 1",
    "backtick": "`pos`",
    "dollar": "$pos",
    "empty": "",
    "whitespace only": " \n\t ",
    "empty call": "()",
    "empty vector": "[]",
    "trailing comma": "max(pos.x, 1,)",
    "unclosed": "dist(pos, [1, 2]",
    "unopened": "dist(pos, [1, 2]))",
    "prev alone": "prev",
    "prev prev": "prev.prev.pos.x",
    "prev call": "prev.dist(pos, pos)",
    "prev index": "prev[0]",
    "prev dunder": "prev.__class__",
    "unknown feature": "-dist(pso, [1, 2])",
    "unknown function": "dits(pos, [1, 2])",
    "vector reward": "pos",
    "dimension": "pos + [1, 2, 3]",
    "arity": "dist(pos)",
    "index out of range": "pos[7]",
    "huge index": "pos[" + "9" * 100 + "]",
    "negative huge index": "pos[-99999999999999999999]",
    "too many nodes": "[" + ",".join(["1"] * 600) + "]",
    "unicode name escape": "\\N{LATIN SMALL LETTER P}os.x",
    "surrogate": "pos.x\ud800",
    "emoji": "pos.x + \U0001f600",
    "rtl override": "pos.x\u202e + 1",
}


@pytest.fixture(scope="module", autouse=True)
def _warm() -> None:
    compile_expression("-dist(pos, [1, 2])", PLANAR)  # builds the parser once


@HANG_GUARD
@pytest.mark.parametrize("src", list(HOSTILE.values()), ids=list(HOSTILE))
@pytest.mark.parametrize("schema", [PLANAR, FETCH], ids=["planar", "fetch"])
def test_hostile_input_is_a_spec_error(src: str, schema) -> None:
    limit = sys.getrecursionlimit()

    def attempt() -> None:
        with pytest.raises(SpecError) as info:
            compile_expression(src, schema)
        err = info.value
        assert err.code in {
            "syntax",
            "unknown_name",
            "unknown_function",
            "arity",
            "type",
            "dimension",
            "index",
            "number",
            "limit",
        }
        assert err.message and isinstance(err.message, str)
        if err.span is not None:
            start, end = err.span
            assert 0 <= start <= end <= len(src)
        json.dumps(err.to_dict())

    attempt()
    assert sys.getrecursionlimit() == limit


@HANG_GUARD
@pytest.mark.parametrize("src", list(HOSTILE.values())[:60], ids=list(HOSTILE)[:60])
def test_hostile_input_inside_a_task(src: str) -> None:
    one = {"reward": src}
    two = {"waypoints": [{"reward": "pos.x", "steps": 1}, {"reward": src, "steps": 2}]}
    for task, where in ((one, "reward"), (two, "waypoints[1].reward")):
        for doc in (task, json.dumps(task)):
            with pytest.raises(SpecError) as info:
                compile_task(doc, PLANAR)
            err = info.value
            if err.location is None:  # only a whole document over the size cap
                assert err.code == "limit" and isinstance(doc, str)
            else:
                assert err.location == where


@pytest.mark.parametrize(
    ("src", "quoted"),
    [
        ("9**9**9", "9**9**9"),
        ("10**10**10", "10**10**10"),
        ("9 ** 9 ** 9 ** 9 ** 9", "9 ** 9 ** 9"),
        ("9**9**9**9", "9**9**9"),
        ("(-8) ** (1/3)", "(-8.0) ** (1.0 / 3.0)"),
        ("2 ** 1024 * pos.x", "2 ** 1024"),
        ("pos.x + exp(1000)", "exp(1000)"),
        ("pos.x / 0 + 1/0", "1/0"),
        ("dist(pos, [log(0), 1])", "log(0)"),
    ],
)
def test_constant_folding_that_overflows_is_a_spec_error(src: str, quoted: str) -> None:
    """A constant sub-expression is folded once in float64; the innermost one that is not
    finite is a ``number`` error quoting it, with its span."""
    with pytest.raises(SpecError) as info:
        compile_expression(src, PLANAR)
    err = info.value
    assert err.code == "number" and err.span is not None
    assert quoted in err.message and "not a finite number" in err.message
    start, end = err.span
    assert 0 <= start < end <= len(src)


@pytest.mark.parametrize("src", ["2 ** 1000 * pos.x", "pos.x ** 9 ** 9", "1e300 * pos.x"])
def test_runtime_overflow_compiles_and_is_float_math(src: str) -> None:
    """Only constants are folded: overflow that depends on the state is a runtime value (the
    reward check of selection refuses it on the sampled states)."""
    reward = compile_expression(src, PLANAR)
    s, n = batch(PLANAR, 1000, dtype=torch.float32)
    out = reward(s, n)
    assert out.dtype == torch.float32 and out.shape == (1000,)
    assert not torch.isfinite(out).all()


@HANG_GUARD
def test_hostile_task_documents() -> None:
    cases = [
        "[" * 100_000,
        '{"reward": ' + "[" * 10_000 + "]" * 10_000 + "}",
        '{"goal": {"feature": "pos", "target": [' + "9" * 5000 + ", 1]}}",
        '{"goal": {"feature": "pos", "target": [1e999, 1]}}',
        '{"reward": "pos.x", "reward": "pos.y", "x": 1}',
        "\x00",
        "",
        "null",
        '"pos.x"',
        "x" * 10_000_000,
        json.dumps({"waypoints": [{"reward": "pos.x", "steps": 1}] * 10_000}),
        json.dumps({"goal": {"feature": "pos", "target": [1.0] * 100_000}}),
    ]
    for doc in cases:
        with pytest.raises(SpecError) as info:
            compile_task(doc, PLANAR)
        assert info.value.code in ("invalid_task", "limit", "dimension")
    with pytest.raises(SpecError):
        parse_task({"reward": None})
