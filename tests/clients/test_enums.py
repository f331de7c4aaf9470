"""The SDK's CLI offers exactly the choices the server's OpenAPI document declares."""

from __future__ import annotations

import httpx
from skillmatch_client import cli

from tests.service.support import LiveServer


def test_cli_choices_equal_the_server_enums(server: LiveServer) -> None:
    doc = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    props = doc["components"]["schemas"]["SelectRequest"]["properties"]
    assert tuple(props["method"]["enum"]) == cli.METHODS
    metric = next(v for v in props["metric"]["anyOf"] if "enum" in v)  # optional: or null
    assert tuple(metric["enum"]) == cli.METRICS
    assert tuple(props["variant"]["enum"]) == cli.VARIANTS


def test_job_kinds_equal_the_servers(server: LiveServer) -> None:
    from typing import get_args

    from skillmatch_client._cli.jobs import KINDS
    from skillmatch_client.types import JobKind

    doc = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    kinds = tuple(doc["components"]["schemas"]["JobRead"]["properties"]["kind"]["enum"])
    assert kinds == KINDS == get_args(JobKind)
