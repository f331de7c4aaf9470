"""The CLI's remote commands (``skillmatch select --url``, ``jobs``, ``libraries``) over the
SDK, against the live server; ``skillmatch-remote`` without torch."""

from __future__ import annotations

import json
import os
import shlex
import socket
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from service import cli as service_cli
from tests.clients.test_live import TASK, TINY_PRETRAIN
from tests.service.support import TOKEN, LiveServer


def run(capsys: pytest.CaptureFixture[str], command: str, *args: str) -> tuple[int, str, str]:
    """``skillmatch COMMAND ARGS...``: ``command`` split as a shell would, then ``args`` as they
    are (JSON, paths); the exit status, stdout and stderr."""
    code = service_cli.main([*shlex.split(command), *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_select_url_goes_through_the_sdk(
    server: LiveServer, capsys: pytest.CaptureFixture[str]
) -> None:
    select = f"select --url {server.url} --library planar-default:stable"
    code, out, _ = run(capsys, f"{select} --seed 1 --json", "--task", json.dumps(TASK))
    assert code == 0
    sel = json.loads(out)
    assert sel["library"]["ref"] == "planar-default@1" and sel["id"] and sel["skill"]
    assert (sel["metric"], sel["metric_source"]) == ("imagined", "library")
    for metric in ("epic", "epic+imagined"):  # --metric round-trips
        code, out, _ = run(capsys, f"{select} --metric {metric} --json", "--task", json.dumps(TASK))
        assert code == 0 and json.loads(out)["metric"] == metric
        assert json.loads(out)["metric_source"] == "request"
    # waypoints, a method and a budget, the task from a file
    task_file = Path(os.environ.get("TMPDIR", "/tmp")) / f"task-{uuid.uuid4().hex[:6]}.json"
    task_file.write_text(
        json.dumps(
            {
                "waypoints": [
                    {"reward": "-dist(pos, [50, 0])", "steps": 20},
                    {"goal": {"feature": "pos", "target": [50, 50]}, "steps": 20},
                ]
            }
        )
    )
    try:
        select = f"select --url {server.url} --library planar-default --method random"
        budget = '{"n_candidates": 50}'
        code, out, _ = run(capsys, select, "--task", f"@{task_file}", "--budget", budget)
    finally:
        task_file.unlink()
    assert code == 0 and len(json.loads(out)["skills"]) == 2


def test_select_env_url_is_remote_and_local_without(
    server: LiveServer,
    library_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setenv("SKILLMATCH_URL", server.url)
    task = json.dumps(TASK)
    code, out, _ = run(
        capsys, "select --library planar-default --method random --json", "--task", task
    )
    assert code == 0 and "landscape_url" in json.loads(out)  # the server's selection
    # --local, or no URL at all: the trainer's local select on a library directory
    for extra in (["--local"], []):
        if not extra:
            monkeypatch.delenv("SKILLMATCH_URL")
        argv = ("--library", str(library_path), "--task", task, *extra)
        code, out, _ = run(capsys, "select --method random --json", *argv)
        local = json.loads(out)
        assert code == 0 and "landscape_url" not in local and local["library_digest"]
        assert (local["metric"], local["metric_source"]) == ("imagined", "library")
    code, out, _ = run(capsys, "select --method random --metric epic --json", *argv)
    assert code == 0 and json.loads(out)["metric"] == "epic"  # --metric applies locally too


def test_select_spec_error(server: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    task = '{"reward": "-dist(poss, [1, 2])"}'
    code, out, err = run(
        capsys, f"select --url {server.url} --library planar-default", "--task", task
    )
    assert code == 1 and out == ""
    assert "unknown_name" in err and "poss" in err and "^^^^" in err


def test_connection_error_exit_status(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, _, err = run(capsys, f"libraries list --max-retries 0 --url http://127.0.0.1:{port}")
    assert code == 1 and "connection error" in err


def test_libraries_commands(server: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    url = ["--url", server.url]
    code, out, _ = run(capsys, "libraries list", *url)
    assert code == 0 and out.splitlines()[0].split()[0] == "NAME" and "planar-default" in out
    code, out, _ = run(capsys, "libraries list --json", *url)
    assert "planar-default" in [x["name"] for x in json.loads(out)]
    code, out, _ = run(capsys, "libraries get planar-default", *url)
    assert json.loads(out)["aliases"]["stable"] == 1
    code, out, _ = run(capsys, "libraries get planar-default 1", *url)
    assert json.loads(out)["ref"] == "planar-default@1"
    code, out, _ = run(capsys, "libraries versions planar-default", *url)
    assert code == 0 and "planar-default@1" in out
    code, out, err = run(capsys, "libraries set-alias planar-default cli 1", *url)
    assert code == 1 and "401" in err  # writes need the token
    code, out, _ = run(capsys, "libraries set-alias planar-default cli 1", *url, "--token", TOKEN)
    assert code == 0 and json.loads(out)["version"] == 1
    code, _, err = run(capsys, "libraries get nope", *url)
    assert code == 1 and "404" in err


def test_jobs_commands(server_env: LiveServer, capsys: pytest.CaptureFixture[str]) -> None:
    params = json.dumps({**TINY_PRETRAIN, "library": f"cli-{uuid.uuid4().hex[:6]}"})
    wait = "--wait --no-progress --poll 0.25 --json"
    code, out, _ = run(capsys, f"jobs create pretrain -p seed=3 {wait}", "--params", params)
    job = json.loads(out)
    assert code == 0 and job["status"] == "succeeded" and job["params"]["seed"] == 3
    code, out, _ = run(capsys, "jobs get", job["id"])
    assert json.loads(out)["id"] == job["id"]
    code, out, _ = run(capsys, "jobs list --kind pretrain --all")
    assert code == 0 and job["id"] in out and out.startswith("ID")
    code, out, _ = run(capsys, "jobs events", job["id"])
    assert code == 0 and out.strip()
    code, out, _ = run(capsys, "jobs events --follow --json", job["id"])
    assert all(json.loads(line)["id"] for line in out.splitlines())

    long = f"library=cli-long-{uuid.uuid4().hex[:6]}"
    code, out, _ = run(capsys, "jobs create pretrain -p steps=4000000 -p", long)
    long_id = json.loads(out)["id"]
    code, out, _ = run(capsys, "jobs wait --wait-timeout 0.5 --no-progress", long_id)
    assert code == 124
    code, out, _ = run(capsys, "jobs cancel --wait --wait-timeout 120 --poll 0.25 --json", long_id)
    assert code == 0 and json.loads(out)["status"] == "canceled"
    code, out, err = run(capsys, "jobs wait --no-progress", long_id)
    assert code == 1 and "canceled" in err


def test_skillmatch_remote_script_needs_no_torch(server: LiveServer) -> None:
    code = (
        "import sys\n"
        "from skillmatch_client.cli import main\n"
        f"rc = main(['libraries', 'get', 'planar-default', '--url', {server.url!r}])\n"
        "assert 'torch' not in sys.modules and 'trainer' not in sys.modules\n"
        "raise SystemExit(rc)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["name"] == "planar-default"
    script = Path(sys.executable).with_name("skillmatch-remote")
    r = subprocess.run(
        [str(script), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert r.returncode == 0 and "jobs" in r.stdout and "libraries" in r.stdout
