"""Placing a spec error in the text a user typed (service.ui.spans), against the positions the
spec compiler reports."""

from __future__ import annotations

import json

import pytest

from service.ui.spans import error_span, parse_spec_text, raw_offset, split_at, value_spans
from trainer.spec import SpecError, compile_task

SCHEMA = {"pos": 2}


def marked(text: str) -> str:
    """The text of the compiler's error span, as the page underlines it."""
    parsed = parse_spec_text(text)
    with pytest.raises(SpecError) as e:
        compile_task(parsed.task, SCHEMA)
    err = e.value.to_dict()
    parts = split_at(text, error_span(text, parsed.bare, err["location"], err["span"]))
    assert parts is not None, err
    return parts[1]


def test_value_spans_by_path() -> None:
    text = (
        '{ "waypoints" : [ {"reward": "a"}, {"goal": {"feature": "pos", "target": [1, -2.5e1]}} ] }'
    )
    spans = value_spans(text)
    assert text[slice(*spans["waypoints[0].reward"])] == '"a"'
    assert text[slice(*spans["waypoints[1].goal.feature"])] == '"pos"'
    assert text[slice(*spans["waypoints[1].goal.target[1]"])] == "-2.5e1"
    assert text[slice(*spans[""])] == text


@pytest.mark.parametrize(
    ("text", "underlined"),
    [
        ('{"reward": "-dist(pos, [50, 20]) + foo"}', "foo"),
        ('{\n  "reward":\n    "bar(pos)"\n}', "bar(pos)"),
        ('{"reward": "\\u002ddist(pos, [1, 2]) + foo"}', "foo"),  # an escape before the span
        ('{"reward": "\\"x\\" + foo"}', '\\"'),  # a quote: not an expression
        (
            '{"waypoints": [{"reward": "-dist(pos, [1, 1])", "steps": 5},'
            ' {"reward": "-dist(pos, [1, 1]) + zap", "steps": 5}]}',
            "zap",
        ),
        ('{"goal": {"feature": "poz", "target": [1, 2]}}', '"poz"'),  # no span: the value
        ("-dist(pos, [50, 20]) + foo", "foo"),  # a bare expression
    ],
)
def test_error_span_underlines_the_compilers_span(text: str, underlined: str) -> None:
    assert marked(text) == underlined


def test_raw_offset_counts_decoded_characters() -> None:
    literal = json.dumps("a\né😀b")  # "a\\n\\u00e9\\ud83d\\ude00b"
    assert literal[raw_offset(literal, 0)] == "a"
    assert literal[raw_offset(literal, 1) : raw_offset(literal, 1) + 2] == "\\n"
    assert literal[raw_offset(literal, 4)] == "b"


def test_no_place_for_an_error_without_location() -> None:
    assert error_span('{"rewardx": 1}', False, None, None) is None
    assert split_at("abc", None) is None
    with pytest.raises(json.JSONDecodeError):
        parse_spec_text('{"reward": ')
