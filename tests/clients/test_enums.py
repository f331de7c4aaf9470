"""The SDK's CLI offers exactly the choices the server's OpenAPI document declares, and leaves
the server's registries (methods, metrics) to the server."""

from __future__ import annotations

import httpx
import pytest
from skillmatch_client import cli

from tests.service.support import TOKEN, LiveServer


def test_cli_choices_equal_the_server_enums(server: LiveServer) -> None:
    doc = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    props = doc["components"]["schemas"]["SelectRequest"]["properties"]
    assert tuple(props["variant"]["enum"]) == cli.VARIANTS


def test_an_unknown_method_or_metric_is_the_servers_422_listing_its_own(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    props = doc["components"]["schemas"]["SelectRequest"]["properties"]
    methods = props["method"]["enum"]
    metrics = next(v for v in props["metric"]["anyOf"] if "enum" in v)["enum"]
    task = '{"goal": {"feature": "pos", "target": [10, 10]}}'
    for flag, listed in (("--method", methods), ("--metric", metrics)):
        argv = ["select", "--url", server.url, "--library", "planar-default", "--task", task]
        code = cli.main([*argv, "--token", TOKEN, flag, "vibes"])  # skillmatch-remote
        err = capsys.readouterr().err
        assert code != 0 and "vibes" in err, err
        assert all(name in err for name in listed), err


def test_job_kinds_equal_the_servers(server: LiveServer) -> None:
    from typing import get_args

    from skillmatch_client._cli.jobs import KINDS
    from skillmatch_client.types import JobKind

    doc = httpx.get(f"{server.url}/openapi.json", timeout=30).json()
    kinds = tuple(doc["components"]["schemas"]["JobRead"]["properties"]["kind"]["enum"])
    assert kinds == KINDS == get_args(JobKind)
