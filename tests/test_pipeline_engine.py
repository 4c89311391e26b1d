"""The step runner on stand-in stages: call counting, selective invalidation, damage, crashes,
concurrency, reproducibility, the lock file and status."""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import logging
import os
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import stand_in_stages as si

from mocap.errors import FileFormatError, PipelineError
from pipeline import engine
from pipeline.cache import Cache
from pipeline.config import load_config
from pipeline.engine import REPORT_NAME
from pipeline.lock import LOCK_NAME, RunLock, read_lock

TESTS_DIR = Path(__file__).resolve().parent
ROOT = TESTS_DIR.parent
SECTIONS = {s.config_section: s.config_type for s in si.STAGES}
# Generous: subprocesses import numpy, casadi, mujoco and cv2 on a loaded 2-core machine.
SUBPROCESS_TIMEOUT_S = 120.0
# The stage the concurrency test's first process holds for this long [s]; the second must
# have waited for most of it.
HOLD_S = 1.5
MIN_WAIT_S = 0.5

SCRIPT = f"""
import json, sys, time
from pathlib import Path
sys.path[:0] = [{str(ROOT)!r}, {str(TESTS_DIR)!r}]
import stand_in_stages as s
from pipeline import engine
numbers, out, cache = sys.argv[1:4]
if len(sys.argv) > 4:  # a barrier, so two processes call run at the same moment
    Path(sys.argv[4]).touch()
    while not Path(sys.argv[5]).exists():
        time.sleep(0.01)
r = engine.run([s.numbers_input(Path(numbers)), s.marker_set_input()], None, out_dir=out,
               stages=s.STAGES, cache_dir=cache)
print(json.dumps({{"executed": list(r.executed),
                  "waits": {{x.name: x.lock_wait_s for x in r.stages}}}}))
"""


@pytest.fixture(autouse=True)
def _reset_calls(monkeypatch):
    si.CALLS.clear()
    monkeypatch.delenv("STAND_IN_SLEEP", raising=False)
    monkeypatch.delenv("STAND_IN_STARTED", raising=False)


@pytest.fixture
def numbers(tmp_path: Path) -> Path:
    path = tmp_path / "numbers.txt"
    path.write_text("1\n2\n3\n4\n")
    return path


def inputs(path: Path, units: str | None = None) -> list[engine.RunInput]:
    return [si.numbers_input(path, units), si.marker_set_input()]


def config(*overrides: str):
    return load_config(None, SECTIONS, overrides)


def go(path: Path, tmp_path: Path, cfg=None, out: str = "out", **kw) -> engine.RunResult:
    return engine.run(inputs(path, kw.pop("units", None)), cfg, out_dir=tmp_path / out,
                      stages=si.STAGES, cache_dir=tmp_path / "cache", **kw)


def entries(cache_root: Path, stage: str) -> list[Path]:
    return sorted(p for p in (cache_root / stage).glob("*/*")
                  if p.is_dir() and not p.name.startswith(".tmp-"))


# --- call counting --------------------------------------------------------------------------

def test_second_identical_run_executes_zero_stages(numbers: Path, tmp_path: Path) -> None:
    first = go(numbers, tmp_path)
    assert first.executed == ("scale", "offset", "export")
    assert si.CALLS == {"scale": 1, "offset": 1, "export": 1}
    second = go(numbers, tmp_path)
    assert second.executed == ()
    assert all(s.cache_hit for s in second.stages)
    assert si.CALLS == {"scale": 1, "offset": 1, "export": 1}
    assert [s.key for s in second.stages] == [s.key for s in first.stages]
    assert second["offset"].report == {"n": 4, "mean": 6.0}  # (2 * [1..4]).mean() + 1


def test_downstream_setting_reruns_only_it_and_later_stages(numbers: Path,
                                                            tmp_path: Path) -> None:
    go(numbers, tmp_path)
    result = go(numbers, tmp_path, config("offset.offset_m=5"))
    assert result.executed == ("offset", "export")
    assert si.CALLS == {"scale": 1, "offset": 2, "export": 2}
    assert (tmp_path / "out" / "values.csv").read_text().split() == \
        [f"{v:.6f}" for v in (7, 9, 11, 13)]
    # Only the stage's own section enters its key: an export setting leaves the rest cached.
    assert go(numbers, tmp_path, config("offset.offset_m=5", "export.decimals=2")).executed \
        == ("export",)


def test_changing_the_input_file_reruns_everything(numbers: Path, tmp_path: Path) -> None:
    go(numbers, tmp_path)
    numbers.write_text("1\n2\n3\n5\n")
    assert go(numbers, tmp_path).executed == ("scale", "offset", "export")
    # Input options (here units) enter the key as well.
    assert go(numbers, tmp_path, units="mm").executed == ("scale", "offset", "export")
    # Same content under another name is the same input: nothing recomputed.
    moved = tmp_path / "moved.txt"
    moved.write_bytes(numbers.read_bytes())
    assert go(moved, tmp_path).executed == ()


def test_until_and_force(numbers: Path, tmp_path: Path, caplog) -> None:
    result = go(numbers, tmp_path, until="scale")
    assert result.executed == ("scale",)
    assert [s.name for s in read_lock(tmp_path / "out").stages] == ["scale"]
    assert not (tmp_path / "out" / "values.csv").exists()
    # A file-writing stage comes along once every stage it reads is selected.
    result = go(numbers, tmp_path, until="offset")
    assert result.executed == ("offset", "export")
    assert (tmp_path / "out" / "values.csv").exists()
    go(numbers, tmp_path)
    with caplog.at_level(logging.WARNING):
        forced = go(numbers, tmp_path, force=["offset"])
    assert forced.executed == ("offset",)  # same key downstream: export stays cached
    assert "not deterministic" not in caplog.text
    assert go(numbers, tmp_path, force=["all"]).executed == ("scale", "offset", "export")
    with pytest.raises(PipelineError, match="--until 'simulate'.*scale, offset, export"):
        go(numbers, tmp_path, until="simulate")
    with pytest.raises(PipelineError, match="--force 'nope'"):
        go(numbers, tmp_path, force=["nope"])


def test_forcing_a_non_deterministic_stage_warns(numbers: Path, tmp_path: Path,
                                                 caplog) -> None:
    calls = itertools.count()  # a stage whose result changes from call to call
    noisy = dataclasses.replace(
        si.SCALE, run=lambda v, c: (si.Values(v * c.factor + next(calls), "x"),
                                    si.Report(1, 0.0)))
    stages = (noisy,)
    engine.run(inputs(numbers), None, out_dir=tmp_path / "o", stages=stages,
               cache_dir=tmp_path / "c")
    with caplog.at_level(logging.WARNING):
        engine.run(inputs(numbers), None, out_dir=tmp_path / "o", stages=stages,
                   cache_dir=tmp_path / "c", force=["scale"])
    assert "not deterministic" in caplog.text


def test_a_forced_stage_with_a_new_result_recomputes_what_reads_it(numbers: Path,
                                                                   tmp_path: Path) -> None:
    """Code changed without a version bump, then `--force` on it: its dependents, keyed on
    the old result, must not be served from the cache (the export would hold stale files)."""
    go(numbers, tmp_path)
    changed = dataclasses.replace(
        si.SCALE, run=lambda v, c: (si.Values(np.asarray(v, float) * c.factor + 1.0, "new"),
                                    si.Report(1, 0.0)))
    stages = tuple(changed if st.name == "scale" else st for st in si.STAGES)
    result = engine.run(inputs(numbers), None, out_dir=tmp_path / "out", stages=stages,
                        cache_dir=tmp_path / "cache", force=["scale"])
    assert result.executed == ("scale", "offset", "export")
    # The export holds what a clean run of the new code writes.
    engine.run(inputs(numbers), None, out_dir=tmp_path / "clean", stages=stages,
               cache_dir=tmp_path / "fresh-cache")
    assert (tmp_path / "out" / "values.csv").read_bytes() == \
        (tmp_path / "clean" / "values.csv").read_bytes()
    # Forced again with the same result: nothing else is recomputed.
    again = engine.run(inputs(numbers), None, out_dir=tmp_path / "out", stages=stages,
                       cache_dir=tmp_path / "cache", force=["scale"])
    assert again.executed == ("scale",)


def test_progress_hook_sees_every_stage(numbers: Path, tmp_path: Path) -> None:
    seen: list[tuple[str, str]] = []

    class Line:
        def __init__(self, name: str) -> None:
            self.name = name

        def set(self, word: str) -> None:
            seen.append((self.name, word))

    @contextlib.contextmanager
    def progress(name: str):
        yield Line(name)

    go(numbers, tmp_path, progress=progress)
    go(numbers, tmp_path, config("export.decimals=3"), progress=progress)
    assert seen == [("scale", "done"), ("offset", "done"), ("export", "done"),
                    ("scale", "cached"), ("offset", "cached"), ("export", "done")]


# --- damaged entries ------------------------------------------------------------------------

def test_corrupted_artifact_is_warned_about_and_recomputed(numbers: Path, tmp_path: Path,
                                                           caplog) -> None:
    first = go(numbers, tmp_path)
    (entry,) = entries(tmp_path / "cache", "scale")
    (entry / "artifact.npz").write_bytes(b"\x00garbage" * 10)
    with caplog.at_level(logging.WARNING):
        second = go(numbers, tmp_path)
    assert str(entry) in caplog.text and "recomputing" in caplog.text
    assert second.executed == ("scale",)  # the rest is cached under the same keys
    assert second["scale"].output_hash == first["scale"].output_hash
    assert Cache(tmp_path / "cache").lookup("scale", first["scale"].key)[0] is not None


def test_entry_that_cannot_be_loaded_is_replaced_when_needed(numbers: Path, tmp_path: Path,
                                                             caplog) -> None:
    first = go(numbers, tmp_path)
    cache = Cache(tmp_path / "cache")
    key = first["scale"].key
    with cache.lock("scale", key):  # checksums fine, but not a Values artifact
        cache.write("scale", key, {"wrong": np.zeros(1)}, {}, {"report": {}}, replace=True)
    with caplog.at_level(logging.WARNING):
        second = go(numbers, tmp_path, force=["offset"])
    assert "from_artifact failed" in caplog.text
    assert second.executed == ("offset",)
    assert si.CALLS["scale"] == 2  # recomputed to feed offset
    assert cache.lookup("scale", key)[0].load_artifact()[0].keys() == {"values"}


# --- crashes and concurrency ----------------------------------------------------------------

def test_sigkill_mid_stage_leaves_no_partial_entry(numbers: Path, tmp_path: Path) -> None:
    started = tmp_path / "started.txt"
    env = {**os.environ, "STAND_IN_SLEEP": "offset:60", "STAND_IN_STARTED": str(started)}
    out, cache_root = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(numbers), str(out),
                             str(cache_root)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
        while "offset" not in (started.read_text() if started.exists() else ""):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the stand-in never reached offset"
            time.sleep(0.02)
        proc.kill()
    finally:
        proc.wait(timeout=SUBPROCESS_TIMEOUT_S)
    rows = engine.status(inputs(numbers), None, out_dir=out, stages=si.STAGES,
                         cache_dir=cache_root)
    assert [(r.name, r.fresh) for r in rows] == [("scale", True), ("offset", False),
                                                ("export", False)]
    cache = Cache(cache_root)
    offset_dir = cache.entry_dir("offset", rows[1].key)
    assert not offset_dir.exists()
    assert not out.exists() or not any(out.iterdir())  # nothing half-written in OUT
    # As if it had been killed while writing: a leftover temp folder for the key.
    leftover = offset_dir.parent / f".tmp-{rows[1].key}-killed"
    leftover.mkdir(parents=True, exist_ok=True)
    (leftover / "artifact.npz").write_bytes(b"partial")
    result = go(numbers, tmp_path)
    assert result.executed == ("offset", "export")
    assert not leftover.exists()
    assert cache.lookup("offset", rows[1].key)[0] is not None
    assert read_lock(out).stage("offset").key == rows[1].key


def test_two_processes_on_one_cache_compute_each_key_once(numbers: Path,
                                                          tmp_path: Path) -> None:
    env = {**os.environ, "STAND_IN_SLEEP": f"scale:{HOLD_S}"}
    cache_root = tmp_path / "cache"
    procs = []
    for i in range(2):
        procs.append(subprocess.Popen(
            [sys.executable, "-c", SCRIPT, str(numbers), str(tmp_path / f"out{i}"),
             str(cache_root), str(tmp_path / f"ready{i}"), str(tmp_path / "go")],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
    while not all((tmp_path / f"ready{i}").exists() for i in range(2)):
        assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
        assert time.monotonic() < deadline
        time.sleep(0.01)
    (tmp_path / "go").touch()
    reports = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=SUBPROCESS_TIMEOUT_S)
        assert p.returncode == 0, stderr
        reports.append(json.loads(stdout.strip().splitlines()[-1]))
    # Each key computed once in all (which process wins a later stage is a race).
    assert Counter(n for r in reports for n in r["executed"]) == \
        {"scale": 1, "offset": 1, "export": 1}
    (waiter,) = [r for r in reports if "scale" not in r["executed"]]
    assert waiter["waits"]["scale"] > MIN_WAIT_S  # it really ran while the other held the key
    for stage in ("scale", "offset", "export"):
        (entry,) = entries(cache_root, stage)
        assert Cache(cache_root).lookup(stage, entry.name)[0] is not None
    assert (tmp_path / "out0" / "values.csv").read_bytes() == \
        (tmp_path / "out1" / "values.csv").read_bytes()


# --- reproducibility and the lock file ------------------------------------------------------

def test_same_inputs_give_bit_identical_artifacts_and_lock(numbers: Path,
                                                           tmp_path: Path) -> None:
    a = engine.run(inputs(numbers), None, out_dir=tmp_path / "a", stages=si.STAGES,
                   cache_dir=tmp_path / "ca")
    time.sleep(1.1)  # zip timestamps have 2 s resolution; a clock-dependent writer would show
    b = engine.run(inputs(numbers), None, out_dir=tmp_path / "b", stages=si.STAGES,
                   cache_dir=tmp_path / "cb")
    assert a.executed == b.executed == ("scale", "offset", "export")
    for stage in ("scale", "offset", "export"):
        (ea,), (eb,) = entries(tmp_path / "ca", stage), entries(tmp_path / "cb", stage)
        assert (ea / "artifact.npz").read_bytes() == (eb / "artifact.npz").read_bytes()
    for rel in ("values.csv", "sub/summary.json"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
    la = json.loads((tmp_path / "a" / LOCK_NAME).read_text())
    lb = json.loads((tmp_path / "b" / LOCK_NAME).read_text())
    assert la.pop("this_run") != lb.pop("this_run")  # timings differ ...
    assert la == lb  # ... and nothing else does
    assert [s.output_hash for s in a.stages] == [s.output_hash for s in b.stages]


def test_lock_file_records_each_stage(numbers: Path, tmp_path: Path) -> None:
    result = go(numbers, tmp_path)
    go(numbers, tmp_path)
    lock = read_lock(tmp_path / "out" / LOCK_NAME)
    assert [s.name for s in lock.stages] == ["scale", "offset", "export"]
    scale, offset, _ = lock.stages
    assert scale.key == result["scale"].key
    assert scale.inputs["trial"]["files"][0]["path"] == str(numbers)
    assert offset.inputs["scale"] == {"stage_key": scale.key}
    assert offset.config["offset_m"] == 1.0
    assert all(t.cache_hit for t in lock.timings.values())
    assert sorted(lock.versions) == ["casadi", "ezc3d", "mujoco", "numpy", "opencv", "scipy"]
    assert RunLock.from_dict(lock.to_dict()) == lock
    assert result["export"].report == {"n": 4, "mean": None}  # NaN is stored as null


@pytest.mark.parametrize(("mutate", "message"), [
    (lambda d: d.update(schema=2), "lock schema 2"),
    (lambda d: d.pop("stages"), "'stages' must be a list"),
    (lambda d: d.update(extra=1), "unknown keys"),
    (lambda d: d["stages"][0].update(key="abc"), "sha256 hex"),
    (lambda d: d["stages"][1].pop("output_hash"), "output_hash must be str"),
    (lambda d: d["stages"][1].update(version="1"), "version must be int"),
    (lambda d: d["stages"][1]["inputs"].update(scale={"key": "x"}), "run input is"),
    (lambda d: d["stages"][0]["inputs"]["trial"]["files"][0].pop("sha256"), "each file"),
    (lambda d: d["stages"].append(d["stages"][0]), "repeat"),
    (lambda d: d["this_run"]["stages"]["scale"].pop("cache_hit"), "cache_hit"),
])
def test_read_lock_checks_the_schema(numbers: Path, tmp_path: Path, mutate, message) -> None:
    go(numbers, tmp_path)
    path = tmp_path / "out" / LOCK_NAME
    doc = json.loads(path.read_text())
    mutate(doc)
    path.write_text(json.dumps(doc))
    with pytest.raises(FileFormatError, match=message) as exc:
        read_lock(path)
    assert str(path) in str(exc.value)


def test_exported_files_reach_every_out_from_the_cache(numbers: Path, tmp_path: Path) -> None:
    go(numbers, tmp_path, out="first")
    result = go(numbers, tmp_path, out="second")
    assert result.executed == ()
    for rel in ("values.csv", "sub/summary.json"):
        assert (tmp_path / "second" / rel).read_bytes() == (tmp_path / "first" / rel).read_bytes()
    names = sorted(p.name for p in (tmp_path / "second").rglob("*"))
    # No temp files left behind.
    assert names == sorted([LOCK_NAME, REPORT_NAME, "values.csv", "sub", "summary.json"])


# --- status and errors ----------------------------------------------------------------------

def status(numbers: Path, tmp_path: Path, cfg=None, **kw) -> dict[str, tuple[bool, tuple]]:
    rows = engine.status(inputs(numbers, kw.pop("units", None)), cfg, out_dir=tmp_path / "out",
                         stages=si.STAGES, cache_dir=tmp_path / "cache", **kw)
    return {r.name: (r.fresh, r.reasons) for r in rows}


def test_status_says_why_a_stage_is_stale(numbers: Path, tmp_path: Path) -> None:
    assert status(numbers, tmp_path) == {n: (False, ("not cached",))
                                         for n in ("scale", "offset", "export")}
    go(numbers, tmp_path)
    assert status(numbers, tmp_path) == {n: (True, ()) for n in ("scale", "offset", "export")}
    assert status(numbers, tmp_path, config("offset.mode=subtract")) == {
        "scale": (True, ()), "offset": (False, ("config changed",)),
        "export": (False, ("upstream changed",))}
    assert status(numbers, tmp_path, units="mm")["scale"] == (False, ("input options changed",))
    assert status(numbers, tmp_path, force=["export"])["export"] == (False, ("forced",))
    numbers.write_text("9\n")
    assert status(numbers, tmp_path) == {
        "scale": (False, ("input file changed",)), "offset": (False, ("upstream changed",)),
        "export": (False, ("upstream changed",))}
    assert si.CALLS["scale"] == 1  # status runs nothing
    numbers.write_text("1\n2\n3\n4\n")
    Cache(tmp_path / "cache").clean("offset")
    assert status(numbers, tmp_path)["offset"] == (False, ("not cached",))


def test_missing_input_and_bad_config_are_pipeline_errors(numbers: Path,
                                                          tmp_path: Path) -> None:
    with pytest.raises(PipelineError, match="needs input 'marker_set'.*inputs given: trial"):
        engine.run([si.numbers_input(numbers)], None, out_dir=tmp_path / "o",
                   stages=si.STAGES, cache_dir=tmp_path / "c")
    with pytest.raises(PipelineError, match=r"config \[scale\] is a OffsetConfig"):
        go(numbers, tmp_path, {"scale": si.OffsetConfig()})
    with pytest.raises(FileFormatError, match="input 'trial': cannot read"):
        go(tmp_path / "absent.txt", tmp_path)
    with pytest.raises(PipelineError, match="comes after it"):
        engine.run(inputs(numbers), None, out_dir=tmp_path / "o",
                   stages=(si.OFFSET, si.SCALE), cache_dir=tmp_path / "c")
    assert not (tmp_path / "o").exists()


def test_report_json_holds_every_stage_report(numbers: Path, tmp_path: Path) -> None:
    first = go(numbers, tmp_path)
    report = json.loads((tmp_path / "out" / REPORT_NAME).read_text())
    assert sorted(report) == sorted(s.name for s in first.stages)
    assert report == {s.name: dict(s.report) for s in first.stages}
    go(numbers, tmp_path)  # all cached: the same reports again
    assert json.loads((tmp_path / "out" / REPORT_NAME).read_text()) == report
