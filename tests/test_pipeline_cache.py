"""The content-addressed store: pinned keys, atomic entries, damage detection, memo, clean."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from stand_in_stages import STAGES, marker_set_input, numbers_input

import pipeline.cache as cache_mod
from mocap.errors import CacheError
from mocap.io.artifact import load_npz
from pipeline import engine
from pipeline.cache import (
    DOC_ARRAY,
    Cache,
    FileHashes,
    cache_key,
    canonical_json,
    jsonable,
    library_versions,
    output_hash,
    resolve_cache_dir,
)
from pipeline.config import load_config

# Fixed library versions for pinned keys: the real ones change with every upgrade.
PINNED_VERSIONS = {"numpy": "2.4.6", "scipy": "1.17.1", "casadi": "3.8.2", "mujoco": "4.0.1",
                   "opencv": "5.1.0", "ezc3d": "1.7.2"}
# The key of a fixed payload. It changes only when the key recipe changes, which must go
# with a stage-version or schema bump (a reviewed decision), never by accident.
GOLDEN_KEY = "34d877290febb4a14203ad3ce62b5b14d7ba2dcefd70db48012d5e494a9af6d7"
GOLDEN_CANONICAL = (
    '{"config":{"marker_weights":{"LFHD":2.0},"max_gap_s":0.2,"seed":0},'
    '"inputs":{"trial":{"params":{"units":"mm","up":null},"sha256":["' + "ab" * 32 + '"]}},'
    '"stage":"estimate",'
    '"version":1,'
    '"versions":{"casadi":"3.8.2","ezc3d":"1.7.2","mujoco":"4.0.1","numpy":"2.4.6",'
    '"opencv":"5.1.0","scipy":"1.17.1"}}')
# The key the engine gives the stand-in "scale" stage (version 1, default config) for an
# input file holding "1\n2\n3\n": pins the fingerprint form of run inputs too.
GOLDEN_SCALE_KEY = "a4e1ae4632dbb95c2acd8b61876ffb01460338c7299b43d53597af1cd668abb0"


def golden_args() -> tuple:
    return ("estimate", 1, {"max_gap_s": 0.2, "marker_weights": {"LFHD": 2.0}, "seed": 0},
            {"trial": {"sha256": ["ab" * 32], "params": {"units": "mm", "up": None}}},
            PINNED_VERSIONS)


def test_golden_key_is_pinned() -> None:
    assert cache_key(*golden_args()) == GOLDEN_KEY
    assert hashlib.sha256(GOLDEN_CANONICAL.encode()).hexdigest() == GOLDEN_KEY
    assert canonical_json(dict(zip(("stage", "version", "config", "inputs", "versions"),
                                   golden_args(), strict=True))) == GOLDEN_CANONICAL


def test_golden_engine_key_of_a_stand_in_stage(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(cache_mod, "library_versions", lambda *_: dict(PINNED_VERSIONS))
    monkeypatch.setattr(engine, "library_versions", lambda *_: dict(PINNED_VERSIONS))
    numbers = tmp_path / "n.txt"
    numbers.write_text("1\n2\n3\n")
    rows = engine.status([numbers_input(numbers), marker_set_input()], None, stages=STAGES,
                         cache_dir=tmp_path / "cache")
    assert rows[0].name == "scale" and rows[0].key == GOLDEN_SCALE_KEY


@pytest.mark.parametrize("field", range(5))
def test_every_part_of_the_payload_changes_the_key(field: int) -> None:
    args = list(golden_args())
    changed = [
        "simulate",
        2,
        {**args[2], "max_gap_s": 0.25},
        {"trial": {"sha256": ["cd" * 32], "params": {"units": "mm", "up": None}}},
        {**PINNED_VERSIONS, "mujoco": "4.0.2"},
    ]
    args[field] = changed[field]
    assert cache_key(*args) != GOLDEN_KEY


def test_key_ignores_dict_order() -> None:
    args = list(golden_args())
    args[2] = dict(reversed(list(args[2].items())))
    args[4] = dict(sorted(PINNED_VERSIONS.items(), reverse=True))
    assert cache_key(*args) == GOLDEN_KEY


def test_library_versions_name_the_six_libraries() -> None:
    v = library_versions()
    assert sorted(v) == ["casadi", "ezc3d", "mujoco", "numpy", "opencv", "scipy"]
    assert v["numpy"] == np.__version__


def test_jsonable_unwraps_numpy_and_drops_non_finite() -> None:
    doc = jsonable({"a": np.float64(1.5), "b": (np.int64(2), float("nan")),
                    "c": np.arange(2), "d": float("inf")}, "report")
    assert doc == {"a": 1.5, "b": [2, None], "c": [0, 1], "d": None}
    assert type(doc["b"][0]) is int
    with pytest.raises(CacheError, match=r"report\.x"):
        jsonable({"x": object()}, "report")


def test_resolve_cache_dir_option_env_default(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(cache_mod.CACHE_ENV, raising=False)
    assert resolve_cache_dir() == tmp_path / ".marionette" / "cache"
    monkeypatch.setenv(cache_mod.CACHE_ENV, str(tmp_path / "env"))
    assert resolve_cache_dir() == tmp_path / "env"
    assert resolve_cache_dir("opt") == tmp_path / "opt"


# --- entries --------------------------------------------------------------------------------

KEY = "ab" * 32


def store(cache: Cache, key: str = KEY, value: float = 1.0, **kw):
    with cache.lock("stage", key):
        return cache.write("stage", key, {"x": np.full(3, value)}, {"v": value},
                           {"report": {"r": value}}, **kw)


def test_entry_round_trip_and_layout(tmp_path: Path) -> None:
    cache = Cache(tmp_path)
    entry = store(cache)
    assert entry.path == tmp_path / "stage" / "ab" / KEY
    assert sorted(p.name for p in entry.path.iterdir()) == ["artifact.npz", "meta.json"]
    arrays, doc = entry.load_artifact()
    assert doc == {"v": 1.0} and np.array_equal(arrays["x"], np.ones(3))
    assert DOC_ARRAY in load_npz(entry.artifact_path)  # the doc travels inside the npz
    found, damaged = cache.lookup("stage", KEY)
    assert damaged is None and found is not None and found.output_hash == entry.output_hash
    assert cache.lookup("stage", "cd" * 32) == (None, None)
    # No temporary folder is left next to the entry.
    assert [p.name for p in entry.path.parent.iterdir() if p.name.startswith(".tmp-")] == []


def test_output_hash_covers_content_only(tmp_path: Path) -> None:
    meta = store(Cache(tmp_path)).meta
    assert output_hash({**meta, "timings": {"run_s": 99.0}}) == output_hash(meta)
    # Reports carry wall-clock figures (frames/s), so they stay out of the content hash.
    assert output_hash({**meta, "report": {"r": 2.0}}) == output_hash(meta)
    assert output_hash({**meta, "artifact_sha256": "0" * 64}) != output_hash(meta)
    assert output_hash({**meta, "files": {"a.txt": "1" * 64}}) != output_hash(meta)
    # The key, config and versions say how a result was asked for, not what it is: the same
    # result under another key (a setting that changes nothing) has the same hash.
    assert output_hash({**meta, "key": "ab" * 32, "config": {"unused_s": 1.0},
                        "versions": {"numpy": "0"}}) == output_hash(meta)


def test_an_entry_that_appeared_meanwhile_wins(tmp_path: Path) -> None:
    cache = Cache(tmp_path)
    first = store(cache, value=1.0)
    second = store(cache, value=2.0)  # as if another process renamed its entry in first
    assert second.output_hash == first.output_hash
    assert np.array_equal(second.load_artifact()[0]["x"], np.ones(3))
    replaced = store(cache, value=2.0, replace=True)  # a forced recompute replaces it
    assert np.array_equal(replaced.load_artifact()[0]["x"], np.full(3, 2.0))
    assert len([p for p in (tmp_path / "stage" / "ab").iterdir() if p.is_dir()]) == 1


@pytest.mark.parametrize("damage", ["garbage_artifact", "flipped_byte", "truncated_meta",
                                    "missing_artifact", "wrong_key_in_meta"])
def test_damaged_entries_are_detected(tmp_path: Path, damage: str) -> None:
    cache = Cache(tmp_path)
    entry = store(cache)
    art, meta = entry.artifact_path, entry.path / "meta.json"
    if damage == "garbage_artifact":
        art.write_bytes(b"not a zip file at all")
    elif damage == "flipped_byte":
        data = bytearray(art.read_bytes())
        data[len(data) // 2] ^= 0xFF  # still a loadable npz, perhaps, but not ours
        art.write_bytes(bytes(data))
    elif damage == "truncated_meta":
        meta.write_text(meta.read_text()[:20])
    elif damage == "missing_artifact":
        art.unlink()
    else:
        meta.write_text(meta.read_text().replace(KEY, "cd" * 32))
    found, reason = cache.lookup("stage", KEY)
    assert found is None and reason
    cache.remove_damaged("stage", KEY, reason)
    assert not entry.path.exists()


def test_lock_excludes_a_second_holder_and_cleans_leftovers(tmp_path: Path) -> None:
    cache = Cache(tmp_path)
    parent = cache.entry_dir("stage", KEY).parent
    parent.mkdir(parents=True)
    leftover = parent / f".tmp-{KEY}-killed"
    leftover.mkdir()
    (leftover / "artifact.npz").write_bytes(b"half")
    other = parent / f".tmp-{'cd' * 32}-other"  # another key's writer: not ours to delete
    other.mkdir()
    order: list[str] = []

    def second() -> None:
        with cache.lock("stage", KEY) as waited_s:
            order.append(f"second waited {waited_s:.2f}")

    with cache.lock("stage", KEY):
        assert not leftover.exists() and other.exists()
        t = threading.Thread(target=second)
        t.start()
        time.sleep(0.3)
        order.append("first done")
    t.join()
    assert order[0] == "first done"
    assert float(order[1].split()[-1]) >= 0.2


def test_clean_removes_entries_and_refuses_other_folders(tmp_path: Path) -> None:
    cache = Cache(tmp_path / "c")
    cache.ensure_root()
    store(cache)
    store(cache, key="cd" * 32)
    assert cache.clean("other") == 0
    assert cache.clean("stage") == 2
    assert not (tmp_path / "c" / "stage").exists() and (tmp_path / "c").exists()
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "thesis.tex").write_text("x")
    with pytest.raises(CacheError, match="not a marionette cache"):
        Cache(tmp_path / "precious").clean()
    assert (tmp_path / "precious" / "thesis.tex").exists()
    with pytest.raises(CacheError, match="not a stage name"):
        cache.clean("../precious")


# --- file hashes ----------------------------------------------------------------------------

def test_file_hashes_are_memoised_by_size_and_mtime(tmp_path: Path, monkeypatch) -> None:
    data = tmp_path / "trial.txt"
    data.write_text("1\n2\n")
    old = time.time_ns() - 10_000_000_000
    os.utime(data, ns=(old, old))
    calls: list[Path] = []
    real = cache_mod.sha256_file
    monkeypatch.setattr(cache_mod, "sha256_file", lambda p: calls.append(Path(p)) or real(p))
    memo = FileHashes(tmp_path / "file_hashes.json")
    first = memo.sha256(data)
    memo.save()
    again = FileHashes(tmp_path / "file_hashes.json").sha256(data)  # a new process
    assert first == again == hashlib.sha256(b"1\n2\n").hexdigest()
    assert len(calls) == 1
    data.write_text("1\n2\n3\n")  # new size and mtime: read again
    assert FileHashes(tmp_path / "file_hashes.json").sha256(data) == \
        hashlib.sha256(b"1\n2\n3\n").hexdigest()
    assert len(calls) == 2


def test_a_just_written_file_is_not_memoised(tmp_path: Path) -> None:
    # Its mtime might not tell a same-size rewrite in the same clock tick apart.
    data = tmp_path / "trial.txt"
    data.write_text("1\n")
    memo = FileHashes(tmp_path / "file_hashes.json")
    memo.sha256(data)
    memo.save()
    assert not (tmp_path / "file_hashes.json").exists()


def test_unreadable_memo_is_warned_about_and_ignored(tmp_path: Path, caplog) -> None:
    (tmp_path / "file_hashes.json").write_text("{broken")
    data = tmp_path / "x.txt"
    data.write_text("x")
    with caplog.at_level(logging.WARNING):
        digest = FileHashes(tmp_path / "file_hashes.json").sha256(data)
    assert digest == hashlib.sha256(b"x").hexdigest()
    assert "file_hashes.json" in caplog.text


def test_engine_uses_the_memo_file_in_the_cache(tmp_path: Path) -> None:
    numbers = tmp_path / "n.txt"
    numbers.write_text("4\n")
    old = time.time_ns() - 10_000_000_000
    os.utime(numbers, ns=(old, old))
    cfg = load_config(None, {s.config_section: s.config_type for s in STAGES})
    engine.status([numbers_input(numbers), marker_set_input()], cfg, stages=STAGES,
                  cache_dir=tmp_path / "cache")
    memo = (tmp_path / "cache" / "file_hashes.json").read_text()
    assert str(numbers.absolute()) in memo


def test_library_versions_memo_gives_the_imported_versions(tmp_path: Path) -> None:
    assert library_versions(tmp_path) == library_versions()
    memo = json.loads((tmp_path / cache_mod.LIBRARY_VERSIONS_NAME).read_text())
    assert memo["schema"] == cache_mod._MEMO_SCHEMA
    assert memo["libraries"]["cv2"]["version"] == library_versions()["opencv"]
    cache_mod._library_versions.cache_clear()
    assert library_versions(tmp_path) == library_versions()
    # A stale stamp (the library was reinstalled) is not trusted: it is imported again.
    for rec in memo["libraries"].values():
        rec["version"] = "stale"
        rec["stamp"][1] += 1
    (tmp_path / cache_mod.LIBRARY_VERSIONS_NAME).write_text(json.dumps(memo))
    cache_mod._library_versions.cache_clear()
    assert "stale" not in library_versions(tmp_path).values()


def test_library_versions_import_none_of_the_libraries(tmp_path: Path) -> None:
    """A cold cache reads the versions from the installed metadata: casadi, OpenCV, mujoco
    and ezc3d stay unimported (a run that does not need them does not pay their imports),
    and the versions are those an imported module's process would record too."""
    import subprocess
    import sys

    code = ("import json, sys\nfrom pipeline.cache import library_versions\n"
            f"v = library_versions({str(tmp_path)!r})\n"
            "print(json.dumps([v, [m for m in ('casadi', 'cv2', 'mujoco', 'ezc3d') "
            "if m in sys.modules]]))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, cwd=Path(__file__).resolve().parents[1])
    versions, imported = json.loads(done.stdout.strip().splitlines()[-1])
    assert imported == []
    import cv2  # noqa: F401 - imported now: the versions must not depend on it

    cache_mod._library_versions.cache_clear()
    assert library_versions() == versions
