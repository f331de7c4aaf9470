"""Replay attacks and careless requests against a live server; one JSON line of figures.

    python -m bench.robustness.hostile                # starts its own server (SQLite, tokens set)
    python -m bench.robustness.hostile --timeout 10

Starts a server on loopback (temporary SQLite DB and artifact store, the shipped planar
library, SKILLMATCH_SELECT_TIMEOUT_S = --timeout) and, while a prober polls /healthz and a
control client sends an ordinary /select every second, replays: the expensive selections of
issue 16 (huge waypoint steps, the rollout variant over 16 segments, big sampling with a new
seed, long gradient searches, CEM at 20000 samples), non-finite numbers in bodies, rewards
that are non-finite or constant on the sampled states, a goal outside the workspace, clients
that hang up mid-request, a flood of concurrent expensive requests, and the artifact attacks
(``artifact_attacks`` below: symlinks, ``..`` paths, oversized archives, broken manifests and
weights). Prints: requests and their status counts, the 5xx count, the longest request,
/healthz p50/p99 during the attack, and the control client's successes.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import statistics
import struct
import tarfile
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from bench.support import pct, start_server
from service import devserver

TOKEN = "hostile-bench-token"
LIB = "planar-default"
GOAL = {"goal": {"feature": "pos", "target": [10.0, 20.0]}}


def _reward(expr: str) -> dict[str, Any]:
    return {"library": LIB, "task": {"reward": expr}}


def _waypoints(n: int, steps: int) -> dict[str, Any]:
    return {
        "waypoints": [
            {"goal": {"feature": "pos", "target": [5 * i, 0]}, "steps": steps} for i in range(n)
        ]
    }


# (name, JSON body or raw text) of /select requests.
SELECTS: list[tuple[str, dict[str, Any] | str]] = [
    (
        "waypoints 16 x 1e6 steps, rollout",
        {"library": LIB, "task": _waypoints(16, 1_000_000), "variant": "rollout"},
    ),
    (
        "waypoints 16 x 200 steps, rollout, epic",
        {"library": LIB, "task": _waypoints(16, 200), "variant": "rollout", "metric": "epic"},
    ),
    (
        "waypoints 16 x 200 steps, imagined",
        {"library": LIB, "task": _waypoints(16, 200), "metric": "imagined"},
    ),
    (
        "sampling 4096 x 1024, new seed",
        {
            "library": LIB,
            "task": GOAL,
            "sampling": {"n_pearson": 4096, "n_canonical": 1024, "seed": 777},
        },
    ),
    (
        "gd 5000 steps x 20 restarts",
        {"library": LIB, "task": GOAL, "method": "gd", "budget": {"steps": 5000, "restarts": 20}},
    ),
    (
        "waypoints 16, CEM 20000 samples",
        {
            "library": LIB,
            "task": _waypoints(16, 100),
            "metric": "epic",
            "budget": {"samples": 20000, "elites": 100},
        },
    ),
    (
        "imagined CEM 50 x 4000",
        {
            "library": LIB,
            "task": GOAL,
            "metric": "imagined",
            "budget": {"iterations": 50, "samples": 4000, "elites": 5},
        },
    ),
    (
        "seed NaN",
        '{"library": "planar-default", "task": {"goal": {"feature": "pos", '
        '"target": [1, 2]}}, "seed": NaN}',
    ),
    (
        "gamma Infinity",
        '{"library": "planar-default", "task": {"goal": {"feature": "pos", '
        '"target": [1, 2]}}, "sampling": {"gamma": Infinity}}',
    ),
    (
        "target 1e999",
        '{"library": "planar-default", "task": {"goal": {"feature": "pos", "target": [1e999, 2]}}}',
    ),
    ("reward -dist to 1e308", _reward("-dist(pos, [1e308, 1e308])")),
    ("reward pos.x / 0", _reward("pos.x / 0")),
    ("reward log of a negative", _reward("log(-abs(pos.x) - 1)")),
    ("reward exp(exp(exp))", _reward("exp(exp(exp(pos.x)))")),
    ("reward 9**9**9**9", _reward("9**9**9**9")),
    ("constant reward", _reward("1.5")),
    (
        "goal outside the workspace",
        {"library": LIB, "task": {"goal": {"feature": "pos", "target": [500, 500]}}},
    ),
    ("deep JSON", '{"library": "planar-default", "task": ' + "[" * 100_000 + "]" * 100_000 + "}"),
]


# The artifact attacks (issue 16, cases 2 and 4): libraries registered from server paths or
# uploaded as archives, which must be refused with nothing stored. Each broken library is the
# shipped planar library with one thing wrong; where the attack kept the checksums right
# (a truncated or huge safetensors header "with a matching sha256"), the manifest's checksum is
# recomputed so only the validator can catch it.

Attack = tuple[str, Callable[[], httpx.Response]]
Files = dict[str, bytes]


def _shipped() -> Files:
    from trainer.assets import default_library_path

    root = default_library_path("planar")
    return {p.name: p.read_bytes() for p in sorted(root.iterdir()) if p.is_file()}


def _tar(files: Files, extra: Callable[[tarfile.TarFile], None] | None = None) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        if extra is not None:
            extra(tar)
    return buf.getvalue()


def _with_manifest(files: Files, edit: Callable[[dict[str, Any]], Any]) -> Files:
    manifest = json.loads(files["manifest.json"])
    edit(manifest)
    return {**files, "manifest.json": json.dumps(manifest).encode()}


def _with_file(files: Files, name: str, data: bytes) -> Files:
    """``name`` replaced by ``data``, its checksum in the manifest made to match."""

    def fix(m: dict[str, Any]) -> None:
        m["files"][name] = hashlib.sha256(data).hexdigest()

    return {**_with_manifest(files, fix), name: data}


def _symlink(name: str, target: str) -> Callable[[tarfile.TarFile], None]:
    def add(tar: tarfile.TarFile) -> None:
        info = tarfile.TarInfo(name)
        info.type, info.linkname = tarfile.SYMTYPE, target
        tar.addfile(info)

    return add


def _set(path: list[str], value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(m: dict[str, Any]) -> None:
        node = m
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return edit


def _drop(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda m: m.pop(key)


def broken_archives() -> list[tuple[str, bytes]]:
    good = _shipped()
    policy = good["policy.safetensors"]
    huge_header = struct.pack("<Q", 1 << 62) + policy[8:]
    deep = b'{"a": ' * 100_000 + b"1" + b"}" * 100_000
    nets = ["networks", "discriminator", "hidden"]
    return [
        ("upload: symlink to /etc/shadow", _tar(good, _symlink("shadow.bin", "/etc/shadow"))),
        ("upload: ../ path", _tar({**good, "../escape.txt": b"x"})),
        ("upload: absolute path", _tar({**good, "/tmp/abs.txt": b"x"})),
        ("upload: oversized", b"\0" * (9 << 20)),  # the bench sets an 8 MiB cap
        ("upload: not a tar", b"this is not an archive"),
        (
            "upload: truncated safetensors",
            _tar(_with_file(good, "policy.safetensors", policy[:100])),
        ),
        ("upload: 2^62-byte header", _tar(_with_file(good, "policy.safetensors", huge_header))),
        ("upload: manifest without env", _tar(_with_manifest(good, _drop("env")))),
        ("upload: skill_dim -5", _tar(_with_manifest(good, _set(["skill_dim"], -5)))),
        ("upload: skill_dim 'abc'", _tar(_with_manifest(good, _set(["skill_dim"], "abc")))),
        ("upload: skill_dim 10**30", _tar(_with_manifest(good, _set(["skill_dim"], 10**30)))),
        ("upload: disc hidden 20000", _tar(_with_manifest(good, _set(nets, 20000)))),
        ("upload: finetuned policy kind", _tar(_with_manifest(good, _set(["kind"], "finetuned")))),
        ("upload: non-UTF-8 manifest", _tar({**good, "manifest.json": b"\xff\xfe{}"})),
        ("upload: 100k-deep manifest", _tar({**good, "manifest.json": deep})),
    ]


def artifact_attacks(c: httpx.Client) -> list[Attack]:
    def by_path(path: str) -> Callable[[], httpx.Response]:
        return lambda: c.post("/libraries/evil/versions", json={"artifact_path": path})

    def upload(body: bytes) -> Callable[[], httpx.Response]:
        headers = {"Content-Type": "application/x-tar"}
        return lambda: c.post("/libraries/evil/versions", content=body, headers=headers)

    out: list[Attack] = [
        ("register /etc by path", by_path("/etc")),
        ("register /nonexistent by path", by_path("/nonexistent")),
        ("register ../.. by path", by_path(str(Path("..") / ".." / "etc"))),
    ]
    out += [(name, upload(body)) for name, body in broken_archives()]
    return out


class Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.statuses: Counter[str] = Counter()
        self.longest = (0.0, "")
        self.rows: list[dict[str, Any]] = []
        self.stored_evil = False  # did any refused artifact end up registered?

    def record(self, name: str, status: int | str, took: float) -> None:
        with self.lock:
            self.statuses[str(status)] += 1
            if took > self.longest[0]:
                self.longest = (took, name)
            self.rows.append({"attack": name, "status": status, "s": round(took, 3)})


def _send(c: httpx.Client, rec: Recorder, name: str, do: Callable[[], httpx.Response]) -> None:
    t = time.monotonic()
    try:
        r = do()
        status: int | str = r.status_code
        if r.status_code >= 500:  # which kind: a deadline (504 asked for) or a failure
            status = f"{r.status_code} {_code(r)}"
    except httpx.TimeoutException:
        status = "client timeout"
    rec.record(name, status, time.monotonic() - t)


def _code(r: httpx.Response) -> str:
    try:
        return str(r.json()["error"]["code"])
    except (ValueError, KeyError, TypeError):
        return "no error body"


def _select(c: httpx.Client, body: dict[str, Any] | str) -> httpx.Response:
    if isinstance(body, str):
        return c.post("/select", content=body, headers={"Content-Type": "application/json"})
    return c.post("/select", json=body)


def prober(url: str, stop: threading.Event, out: list[float]) -> None:
    with httpx.Client(base_url=url, timeout=30) as c:
        while not stop.is_set():
            t = time.monotonic()
            c.get("/healthz")
            out.append(time.monotonic() - t)
            time.sleep(0.1)


def control(url: str, stop: threading.Event, out: list[int]) -> None:
    with httpx.Client(base_url=url, timeout=120) as c:
        i = 0
        while not stop.is_set():
            i += 1
            task = {"goal": {"feature": "pos", "target": [float(i % 50), 3.0]}}
            r = c.post("/select", json={"library": LIB, "task": task})
            out.append(r.status_code)
            time.sleep(1.0)


def attack(url: str, rec: Recorder, timeout_s: float) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=url, timeout=timeout_s + 30, headers=auth) as c:
        for name, body in SELECTS:
            _send(c, rec, name, lambda b=body: _select(c, b))  # type: ignore[misc]
        for name, do in artifact_attacks(c):
            _send(c, rec, name, do)
        rec.stored_evil = c.get("/libraries/evil").status_code != 404
        # The largest landscape of an imagined selection: 128^2 imagined rollouts.
        sel = c.post("/select", json={"library": LIB, "task": GOAL, "metric": "imagined"})
        path = f"/selections/{sel.json()['id']}/landscape.png?resolution=128"
        _send(c, rec, "landscape 128 x 128, imagined", lambda: c.get(path))

    # Clients that hang up: the server must stop their work. A hog passes the cost check
    # (a context build on a new sampling seed each time, seconds of work) but takes long.
    def hog(seed: int) -> dict[str, Any]:
        sampling = {"n_pearson": 4096, "n_canonical": 1024, "seed": seed}
        return {"library": LIB, "task": GOAL, "sampling": sampling}

    for i in range(3):
        body = hog(1000 + i)
        with httpx.Client(base_url=url, timeout=1.0) as c:
            _send(c, rec, "hang up mid-request", lambda b=body: c.post("/select", json=b))  # type: ignore[misc]
    # A flood: 40 such requests at once (the queue bounds them; extras get 429 at once, the
    # rest wait at most until their deadline).
    threads = []
    for i in range(40):

        def one(seed: int = 2000 + i) -> None:
            with httpx.Client(base_url=url, timeout=timeout_s + 30) as c:
                _send(c, rec, "flood", lambda: c.post("/select", json=hog(seed)))

        threads.append(threading.Thread(target=one))
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--timeout", type=float, default=10.0, help="SKILLMATCH_SELECT_TIMEOUT_S")
    args = ap.parse_args()
    from trainer.assets import default_library_path

    with tempfile.TemporaryDirectory(prefix="hostile-") as tmp:
        env = devserver.environment(
            Path(tmp),
            {
                "SKILLMATCH_AUTO_MIGRATE": "true",
                "SKILLMATCH_WORKER": "false",
                "SKILLMATCH_TOKENS": TOKEN,
                "SKILLMATCH_SELECT_TIMEOUT_S": str(args.timeout),
                "SKILLMATCH_MAX_UPLOAD_BYTES": str(8 << 20),
                "SKILLMATCH_DEFAULT_LIBRARY_PATH": str(default_library_path("planar")),
            },
            unset=("SKILLMATCH_DATABASE_URL", "SKILLMATCH_ARTIFACT_DIR", "SKILLMATCH_TOKENS"),
        )
        server = start_server(env, Path(tmp), ready_path="/healthz")
        stop, health, ctl = threading.Event(), [], []
        rec = Recorder()
        side = [
            threading.Thread(target=prober, args=(server.url, stop, health)),
            threading.Thread(target=control, args=(server.url, stop, ctl)),
        ]
        try:
            for t in side:
                t.start()
            t0 = time.monotonic()
            attack(server.url, rec, args.timeout)
            wall = time.monotonic() - t0
        finally:
            stop.set()
            for t in side:
                t.join()
            server.stop(timeout=30)
            log_errors = server.log().count("Traceback")
    # A selection stopped at its deadline answers 504 deadline_exceeded, as the issue asks;
    # every other 5xx is a failure.
    deadline = rec.statuses.get("504 deadline_exceeded", 0)
    five = sum(n for s, n in rec.statuses.items() if s.startswith("5")) - deadline
    print(
        json.dumps(
            {
                "bench": "hostile",
                "deadline_s": args.timeout,
                "requests": sum(rec.statuses.values()),
                "statuses": dict(sorted(rec.statuses.items())),
                "5xx": five,
                "deadline_504": deadline,
                "longest_s": round(rec.longest[0], 3),
                "longest": rec.longest[1],
                "healthz_p50_ms": round(1e3 * statistics.median(health), 1),
                "healthz_p99_ms": round(1e3 * pct(health, 99), 1),
                "control_ok": sum(1 for s in ctl if s == 200),
                "control_total": len(ctl),
                "control_statuses": dict(Counter(str(s) for s in ctl)),
                "server_log_errors": log_errors,
                "refused_artifact_stored": rec.stored_evil,
                "wall_s": round(wall, 1),
                "attacks": rec.rows,
            }
        )
    )


if __name__ == "__main__":
    main()
