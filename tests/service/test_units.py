"""Pure units of the service: references, cursors, caches, budgets, settings, tokens."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import pytest

from service.api.deps import token_ok
from service.cache import LRUCache
from service.config import Settings
from service.contexts import checked_sampling
from service.errors import Invalid
from service.jsonsafe import json_safe
from service.pagination import decode_cursor, encode_cursor
from service.registry import Ref, check_alias, parse_ref
from service.schemas import Budget
from service.selection import check_budget
from trainer.library.format import REPLAY


@pytest.mark.parametrize(
    ("text", "ref"),
    [
        ("planar-default", Ref("planar-default")),
        ("planar-default@3", Ref("planar-default", version=3)),
        ("planar-default:stable", Ref("planar-default", alias="stable")),
        ("a.b_c-1:latest", Ref("a.b_c-1", alias="latest")),
    ],
)
def test_parse_ref(text: str, ref: Ref) -> None:
    assert parse_ref(text) == ref
    assert str(parse_ref(text)) == text


@pytest.mark.parametrize(
    "text", ["", "Planar", "a@", "a@x", "a:", "a@1:b", "a:B", "-a", "a@1234567890", "a b", "a/b"]
)
def test_parse_ref_rejects(text: str) -> None:
    with pytest.raises(Invalid) as e:
        parse_ref(text)
    assert e.value.code == "invalid_reference"


def test_alias_rules() -> None:
    assert check_alias("stable") == "stable"
    for bad in ("latest", "1x", "A", "x" * 33):
        with pytest.raises(Invalid):
            check_alias(bad)


def test_cursor_roundtrip_and_garbage() -> None:
    assert decode_cursor(encode_cursor(42), int) == 42
    assert decode_cursor(encode_cursor("abc"), str) == "abc"
    assert decode_cursor(None, int) is None
    for bad in ("!!", "e30", encode_cursor("x"), encode_cursor(2**40), encode_cursor(True)):
        with pytest.raises(Invalid):
            decode_cursor(bad, int)


def test_lru_evicts_and_builds_once_under_concurrency() -> None:
    cache: LRUCache[str, int] = LRUCache(2)
    calls = []

    def slow() -> int:
        calls.append(1)
        time.sleep(0.1)
        return 7

    results = []
    threads = [
        threading.Thread(target=lambda: results.append(cache.get_or_create("k", slow)))
        for _ in range(8)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(calls) == 1 and sorted(hit for _, hit in results) == [False] + [True] * 7
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("k") is None and len(cache) == 2


def test_lru_factory_error_is_not_cached() -> None:
    cache: LRUCache[str, int] = LRUCache(2)

    def boom() -> int:
        raise RuntimeError("x")

    with pytest.raises(RuntimeError):
        cache.get_or_create("k", boom)
    assert cache.get_or_create("k", lambda: 3) == (3, False)


def test_budget_checks() -> None:
    assert check_budget("cem", None) == {}
    assert check_budget("random", Budget(n_candidates=10)) == {"n_candidates": 10}
    for method, budget in [
        ("cem", Budget(steps=3)),
        ("grid", Budget(n_candidates=3)),
        ("cem", Budget(samples=10, elites=11)),
        ("gd", Budget(steps=5000, restarts=64)),
    ]:
        with pytest.raises(Invalid):
            check_budget(method, budget)


def test_settings_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("SKILLMATCH_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("SKILLMATCH_TOKENS", " a , b,,")
    monkeypatch.setenv("SKILLMATCH_MAX_BODY_BYTES", "1234")
    monkeypatch.setenv("SKILLMATCH_WORKER", "false")
    s = Settings()
    assert s.tokens == ["a", "b"] and s.auth_enabled and s.max_body_bytes == 1234
    assert s.worker is False
    assert s.resolved_database_url == f"sqlite:///{tmp_path.resolve() / 'skillmatch.db'}"
    assert s.resolved_artifact_dir == tmp_path.resolve() / "artifacts"
    monkeypatch.setenv("SKILLMATCH_DATABASE_URL", "postgresql+psycopg://u@h/db")
    monkeypatch.setenv("SKILLMATCH_ARTIFACT_DIR", str(tmp_path / "store"))
    s = Settings()
    assert s.resolved_database_url == "postgresql+psycopg://u@h/db"
    assert s.resolved_artifact_dir == (tmp_path / "store").resolve()
    monkeypatch.delenv("SKILLMATCH_TOKENS")
    assert Settings().auth_enabled is False
    monkeypatch.setenv("SKILLMATCH_CONTEXT_DIR", "")  # empty: the default, beside the artifacts
    assert Settings().context_dir is None
    monkeypatch.setenv("SKILLMATCH_CONTEXT_DIR", str(tmp_path / "ctx"))
    assert Settings().context_dir == tmp_path / "ctx"


def test_token_compare() -> None:
    assert token_ok(["a", "bb"], "bb") and not token_ok(["a"], "b") and not token_ok([], "a")


def test_json_safe() -> None:
    assert json_safe({"a": float("nan"), "b": [1.0, float("inf")], "c": (2,)}) == {
        "a": None,
        "b": [1.0, None],
        "c": [2],
    }


def test_migrations_dir_from_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from service.db import migrate

    (tmp_path / "env.py").write_text("")
    monkeypatch.setenv("SKILLMATCH_MIGRATIONS_DIR", str(tmp_path))
    assert migrate.migrations_dir() == tmp_path
    monkeypatch.setattr(migrate.service, "__file__", str(tmp_path / "x" / "service" / "i.py"))
    monkeypatch.setenv("SKILLMATCH_MIGRATIONS_DIR", str(tmp_path / "nowhere"))
    monkeypatch.chdir(tmp_path / "..")
    with pytest.raises(migrate.MigrationsNotFound):
        migrate.migrations_dir()


def manifest(matching: dict, algo: str = "cic", transitions: bool = False) -> dict:
    files = {"policy.safetensors": "x", **({REPLAY: "y"} if transitions else {})}
    return {"algo": algo, "matching": matching, "files": files}


def test_vmf_skill_reward_is_checked_per_library() -> None:
    cic = manifest({"kind": "local", "anchor": "first", "skill_reward": "vmf", "n_canonical": 16})
    dads = {**cic, "algo": "dads"}
    assert checked_sampling(cic, {}).skill_reward == "vmf"
    with pytest.raises(Invalid) as e:
        checked_sampling(dads, {})
    assert e.value.code == "invalid_sampling" and "CIC libraries only" in e.value.message
    with pytest.raises(Invalid) as e:
        checked_sampling(cic, {"n_canonical": 1024})
    assert e.value.code == "invalid_sampling" and "fewer canonical samples" in e.value.message
    with pytest.raises(Invalid) as e:
        checked_sampling(cic, {"vmf_temperature": 0.0})
    assert "vmf_temperature" in e.value.message
    logit = checked_sampling(dads, {"skill_reward": "logit", "n_canonical": 1024})
    assert logit.skill_reward == "logit" and logit.n_canonical == 1024


def test_transition_offsets_need_stored_transitions() -> None:
    rec = {"kind": "local", "local_scale": 10.0, "anchor": "first"}
    stored, bare = manifest(rec, transitions=True), manifest(rec)
    cfg = checked_sampling(stored, {"offsets": "transitions"})
    assert cfg.offsets == "transitions" and cfg.anchor == "first"
    with pytest.raises(Invalid) as e:
        checked_sampling(bare, {"offsets": "transitions"})
    assert e.value.code == "invalid_sampling" and "offsets 'cube'" in e.value.message
    with pytest.raises(Invalid) as e:
        checked_sampling(stored, {"kind": "workspace", "offsets": "transitions"})
    assert e.value.code == "invalid_sampling" and "kind 'local'" in e.value.message
    assert checked_sampling(bare, {}).offsets == "cube"
    # A library that recommends transition offsets can still be asked for another kind.
    rec_t = manifest({**rec, "offsets": "transitions"}, transitions=True)
    assert checked_sampling(rec_t, {"kind": "workspace"}).kind == "workspace"
    assert checked_sampling(rec_t, {"n_pearson": 64}).offsets == "transitions"
