"""Property-based API tests over the whole OpenAPI schema (schemathesis 4), on both backends:
no server errors, and every response conforms to its documented status codes, content types
and schemas.

schemathesis' pytest plugin (``schemathesis.pytest.from_fixture``) does not run under
pytest 9.2 (it sets ``Function._nodeid``), so this drives the public Python API directly:
for every operation, its explicit examples plus positive and negative generated cases.
"""

from __future__ import annotations

import time
from typing import Any

import httpx
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from tests.service.support import TOKEN, LiveServer

MAX_EXAMPLES = 10  # per operation and generation mode
HEADERS = {"Authorization": f"Bearer {TOKEN}"}
CHECKS = [
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
    content_type_conformance,
]


def _run(strategy: Any, base_url: str, counter: list[int]) -> None:
    @given(case=strategy)
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
        phases=[Phase.explicit, Phase.generate, Phase.shrink],
    )
    def check(case: schemathesis.Case) -> None:
        counter[0] += 1
        case.call_and_validate(base_url=base_url, headers=HEADERS, timeout=60, checks=CHECKS)

    check()


def test_openapi_contract(server: LiveServer) -> None:
    """Against this module's own server (tests/service/conftest.py: module-scoped)."""
    schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
    failures: list[str] = []
    operations = 0
    calls = [0]
    t0 = time.monotonic()
    for result in schema.get_all_operations():
        op = result.ok()
        operations += 1
        strategies = [(s, False) for s in op.get_strategies_from_examples()]
        strategies += [
            (op.as_strategy(generation_mode=GenerationMode.POSITIVE), False),
            (op.as_strategy(generation_mode=GenerationMode.NEGATIVE), True),
        ]
        for strategy, negative in strategies:
            try:
                _run(strategy, server.url, calls)
            except Unsatisfiable:
                if not negative:  # an operation without inputs has no invalid input
                    failures.append(f"{op.label}: no valid input could be generated")
            except Exception as e:  # noqa: BLE001 - collect every operation's failures
                failures.append(f"{op.label}: {type(e).__name__}: {e}")
    print(f"schemathesis: {operations} operations, {calls[0]} calls, {time.monotonic() - t0:.1f} s")
    metrics = httpx.get(f"{server.url}/metrics").text
    statuses = sorted(
        {
            line.split('status="')[1].split('"')[0]
            for line in metrics.splitlines()
            if line.startswith("skillmatch_http_requests_total{")
        }
    )
    print(f"statuses seen: {statuses}")
    assert operations >= 17
    assert "200" in statuses and not any(s.startswith("5") for s in statuses)
    assert not failures, "\n\n".join(failures)
