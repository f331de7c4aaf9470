"""Hostile and careless input on the in-process app (issue 16, cases 3 and 5): non-finite
numbers anywhere in a JSON body are a 422 naming the field, the error handlers never fail,
degenerate rewards are a 422 that says which, and a goal outside the workspace is a warning."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from skillmatch_client.types import Selection

from service.app import create_app
from service.config import Settings
from service.errors import Invalid, find_non_finite, install_handlers
from tests.service.support import TOKEN, assert_error

LIB = "planar-default"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JSON = {"content-type": "application/json", **AUTH}


def strict_json(text: str) -> Any:
    """Parse as RFC 8259 JSON: NaN and Infinity tokens are an error."""

    def refuse(token: str) -> None:
        raise AssertionError(f"the response holds {token}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def app_client(
    library_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[TestClient]:
    data = tmp_path_factory.mktemp("hostile-input")
    cfg = Settings(
        data_dir=data,
        database_url=f"sqlite:///{data / 'skillmatch.db'}",
        auto_migrate=True,
        worker=False,
        tokens=[TOKEN],
        default_library_path=library_path,
        default_library_name=LIB,
    )
    with TestClient(create_app(cfg), raise_server_exceptions=False) as client:
        yield client


GOAL = '{"goal": {"feature": "pos", "target": [100, 100]}}'


@pytest.mark.parametrize(
    ("method", "path", "body", "loc"),
    [
        ("POST", "/select", f'{{"library": "{LIB}", "task": {GOAL}, "seed": NaN}}', ["seed"]),
        ("POST", "/select", f'{{"library": "{LIB}", "task": {GOAL}, "seed": 1e999}}', ["seed"]),
        (
            "POST",
            "/select",
            f'{{"library": "{LIB}", "task": {GOAL}, "seed": 1{"0" * 400}}}',
            ["seed"],
        ),
        (
            "POST",
            "/select",
            f'{{"library": "{LIB}", "task": {GOAL}, "sampling": {{"gamma": Infinity}}}}',
            ["sampling", "gamma"],
        ),
        (
            "POST",
            "/select",
            f'{{"library": "{LIB}", "task": {GOAL}, "sampling": {{"gamma": -Infinity}}}}',
            ["sampling", "gamma"],
        ),
        (
            "POST",
            "/select",
            f'{{"library": "{LIB}", "task": {{"goal": {{"feature": "pos", "target": [1, NaN]}}}}}}',
            ["task", "goal", "target", 1],
        ),
        (
            "POST",
            "/select",
            f'{{"library": "{LIB}", "method": "random", "task": {GOAL}, '
            '"budget": {"n_candidates": -1e999}}',
            ["budget", "n_candidates"],
        ),
        ("POST", "/jobs", '{"kind": "pretrain", "params": {"seed": NaN}}', ["params", "seed"]),
        (
            "POST",
            "/jobs",
            '{"kind": "finetune", "params": {"library": "x", "task": {"reward": "pos.x"}, '
            '"hyperparameters": {"lr": Infinity}}}',
            ["params", "hyperparameters", "lr"],
        ),
        ("PATCH", f"/libraries/{LIB}", '{"description": NaN}', ["description"]),
        ("PATCH", f"/libraries/{LIB}/versions/1", '{"tags": ["a", 1e400]}', ["tags", 1]),
        ("PUT", f"/libraries/{LIB}/aliases/stable", '{"version": NaN}', ["version"]),
    ],
)
def test_non_finite_numbers_are_a_422_naming_the_field(
    app_client: TestClient, method: str, path: str, body: str, loc: list[str | int]
) -> None:
    r = app_client.request(method, path, content=body, headers=JSON)
    strict_json(r.text)
    err = assert_error(r, 422, "validation_error")
    assert err["detail"][0]["loc"] == ["body", *loc]
    assert err["detail"][0]["type"] == "finite_number"
    where = "body" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc)
    assert err["message"].startswith(f"{where}: ") and "finite" in err["message"]


def test_find_non_finite_is_linear_in_deep_and_wide_bodies() -> None:
    wide = {"a": [[1.0] * 10] * 1000, "b": {"c": [0, 1, float("nan")]}}
    assert find_non_finite(wide) == (["b", "c", 2], find_non_finite([float("nan")])[1])  # type: ignore[index]
    deep: Any = 1.5
    for _ in range(5000):
        deep = [deep]
    assert find_non_finite(deep) is None
    deep = [deep, float("inf")]
    found = find_non_finite(deep)
    assert found is not None and found[0] == [1]
    assert find_non_finite({"x": True, "y": 10**300, "z": "NaN"}) is None


class _Unprintable:
    def __str__(self) -> str:
        raise RuntimeError("no")


def _tiny_app() -> FastAPI:
    app = FastAPI()
    install_handlers(app)

    @app.get("/validation/{case}")
    def validation(case: str) -> None:
        errors: list[Any] = [
            {"loc": ("body", "x"), "msg": "bad", "type": "t", "input": float("nan")},
            {"loc": ("body", object()), "msg": "bad", "type": "t", "input": 10**5000},
            {"loc": "body", "msg": "bad", "type": None, "input": {"huge": [float("inf")]}},
            "not a dict",
        ]
        if case == "unprintable":
            errors = [{"loc": ("body",), "msg": _Unprintable(), "type": "t"}]
        raise RequestValidationError(errors)

    @app.get("/service")
    def service() -> None:
        raise Invalid("bad", detail={"v": float("nan"), "w": [float("-inf"), 1.5], "o": object()})

    return app


@pytest.mark.parametrize("case", ["hostile", "unprintable"])
def test_the_validation_handler_never_fails(case: str) -> None:
    with TestClient(_tiny_app(), raise_server_exceptions=False) as client:
        r = client.get(f"/validation/{case}")
    strict_json(r.text)
    err = assert_error(r, 422, "validation_error")
    if case == "hostile":
        assert err["message"] == "body.x: bad (and 3 more)"
        assert err["detail"][0] == {"loc": ["body", "x"], "msg": "bad", "type": "t"}
    else:
        assert err["message"] == "the request is not valid"


def test_a_service_error_with_a_non_finite_detail_still_answers() -> None:
    with TestClient(_tiny_app(), raise_server_exceptions=False) as client:
        r = client.get("/service")
    strict_json(r.text)
    err = assert_error(r, 422, "invalid_request")
    assert err["message"] == "bad"


@pytest.mark.parametrize(
    ("reward", "kind", "says"),
    [
        ("-dist(pos, [1e308, 1e308])", "non_finite", "not finite on 1024 of 1024 sampled states"),
        ("pos.x / 0", "non_finite", "not finite on 1024 of 1024 sampled states"),
        ("log(-abs(pos.x) - 1)", "non_finite", "not finite on 1024 of 1024 sampled states"),
        ("exp(exp(exp(pos.x)))", "non_finite", "of 1024 sampled states"),
        ("3", "constant", "constant over the sampled states (3), so every skill matches equally"),
        ("0 * pos.x", "constant", "constant over the sampled states"),
    ],
)
def test_degenerate_rewards_are_a_422_that_says_which(
    app_client: TestClient, reward: str, kind: str, says: str
) -> None:
    body = {"library": LIB, "task": {"reward": reward}}
    r = app_client.post("/select", json=body)
    err = assert_error(r, 422, "degenerate_reward")
    assert err["detail"]["kind"] == kind and err["detail"]["location"] == "reward"
    assert err["message"].startswith("reward: the reward is ") and says in err["message"]


def test_constant_folding_that_overflows_is_a_spec_error_with_its_span(
    app_client: TestClient,
) -> None:
    r = app_client.post("/select", json={"library": LIB, "task": {"reward": "9**9**9**9"}})
    err = assert_error(r, 422, "spec_error")
    assert err["detail"]["code"] == "number" and err["detail"]["span"] == [3, 10]
    assert err["detail"]["location"] == "reward" and "'9**9**9'" in err["message"]


def test_a_goal_outside_the_workspace_is_a_warning(app_client: TestClient) -> None:
    far = {
        "library": LIB,
        "method": "random",
        "task": {"goal": {"feature": "pos", "target": [500, 500]}},
    }
    r = app_client.post("/select", json=far)
    assert r.status_code == 200, r.text
    sel = Selection.model_validate(r.json())
    assert len(sel.warnings) == 1 and "outside the range of 'pos'" in sel.warnings[0]
    assert sel.warnings[0].startswith("goal: the target [500, 500]")
    again = app_client.get(f"/selections/{sel.id}").json()
    assert again["warnings"] == sel.warnings
    near = {**far, "task": {"goal": {"feature": "pos", "target": [50, -50]}}}
    r = app_client.post("/select", json=near)
    assert r.status_code == 200 and r.json()["warnings"] == []


# --- fuzz: any JSON body on /select is answered without a server error ------------------------

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**400), 10**400),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
)
values = st.recursive(
    scalars,
    lambda kids: (
        st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
    ),
    max_leaves=12,
)
tasks = st.one_of(
    values,
    st.builds(
        lambda r: {"reward": r},
        st.one_of(
            st.sampled_from(["pos.x", "-dist(pos, [1, 2])", "1", "pos.x / 0", "9**9**9"]), values
        ),
    ),
    st.builds(
        lambda t, f: {"goal": {"feature": f, "target": t}},
        st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), values), max_size=3),
        st.sampled_from(["pos", "grip", 1]),
    ),
)
bodies = st.one_of(
    values,
    st.fixed_dictionaries(
        {"library": st.sampled_from([LIB, f"{LIB}@1", "nope"]), "task": tasks},
        optional={
            "method": st.sampled_from(["random", "cem", "gd", "grid"]) | values,
            "seed": values,
            "sampling": st.dictionaries(
                st.sampled_from(["gamma", "n_pearson", "n_canonical", "seed", "kind"]),
                values,
                max_size=2,
            )
            | values,
            "budget": st.dictionaries(
                st.sampled_from(["n_candidates", "iterations", "samples", "steps"]),
                values,
                max_size=2,
            ),
            "extra": values,
        },
    ),
)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=list(HealthCheck),
)
@given(body=bodies)
def test_select_body_fuzz_never_5xx(app_client: TestClient, body: Any) -> None:
    raw = json.dumps(body, allow_nan=True)  # NaN/Infinity tokens as careless clients send them
    r = app_client.post("/select", content=raw, headers={"content-type": "application/json"})
    assert r.status_code < 500, (raw[:300], r.text[:300])
    strict_json(r.text)
