"""`marionette batch` on stand-in stages: the local process pool and a Dask LocalCluster give
the same outputs as single runs, re-run nothing, isolate a failing (or crashing) trial, and
share one cache safely between racing workers.

This module is also a stage registry (the stand-in stages, with a trial reader that can kill
its process), so worker processes can import it by name for the crash test.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import stand_in_stages as si

import pipeline
from mocap.errors import PipelineError
from pipeline import batch, cli, setup
from pipeline.cache import Cache
from pipeline.lock import LOCK_NAME, read_lock

# The racing test holds the first stage this long [s] so both workers reach its lock while it
# is held; the worker that lost the race must have waited most of it.
HOLD_S = 1.5
MIN_WAIT_S = 0.3
# The stand-in stages compute 2 * x + 1 in float64 and print 6 decimals: exact to that.
VALUE_ATOL = 5e-7
N_TRIALS = 4
CONNECT_TIMEOUT_S = 1.0
# Generous: a subprocess imports numpy, casadi, mujoco and cv2 on a loaded 2-core machine.
SUBPROCESS_TIMEOUT_S = 120.0
# The stage the interrupt test's trials sleep in [s]: long enough to be caught in it.
INTERRUPT_HOLD_S = 0.5
TESTS_DIR = Path(__file__).resolve().parent
# `marionette` with the stand-ins as its registry, in a process of its own.
# SIGINT gets Python's handler back: a shell starts background jobs with it ignored, and the
# test must behave as a terminal's foreground process does.
CLI_SCRIPT = f"""
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path[:0] = [{str(TESTS_DIR.parent)!r}, {str(TESTS_DIR)!r}]
import stand_in_stages
sys.modules["pipeline.stages"] = stand_in_stages
from pipeline import cli
sys.exit(cli.main(sys.argv[1:]))
"""
STAGE_NAMES = [s.name for s in si.STAGES]

# --- this module as a registry: the stand-ins, plus a trial file that kills its worker -------

STAGES = si.STAGES
CRASH = "crash"


def load_trial(path, *, units=None, up=None):
    """The stand-in reader, except that a file saying "crash" kills the process reading it;
    it leaves the reader's OMP_NUM_THREADS in `<path>.env`."""
    if Path(path).read_text().startswith(CRASH):
        os._exit(3)
    Path(f"{path}.env").write_text(os.environ.get("OMP_NUM_THREADS", "unset"))
    return si.load_trial(path, units=units, up=up)


# --- fixtures -------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cluster_address():
    """One Dask LocalCluster (2 worker processes, 1 thread each) for the whole module; its
    HTTP server on a free port (it would take 8787, which a concurrent run may hold)."""
    distributed = pytest.importorskip("distributed", reason="dask.distributed not installed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  silence_logs=logging.ERROR, dashboard_address=":0") as c:
        yield c.scheduler_address


@pytest.fixture(autouse=True)
def registry(monkeypatch, tmp_path: Path):
    """The stand-ins as `pipeline.stages` (for the CLI), a private cache and working folder."""
    monkeypatch.setitem(sys.modules, "pipeline.stages", si)
    monkeypatch.setattr(pipeline, "stages", si, raising=False)
    monkeypatch.setenv("MARIONETTE_CACHE", str(tmp_path / "default-cache"))
    monkeypatch.delenv("STAND_IN_SLEEP", raising=False)
    monkeypatch.delenv("STAND_IN_STARTED", raising=False)
    monkeypatch.chdir(tmp_path)
    return si


@pytest.fixture
def trials(tmp_path: Path, rng: np.random.Generator) -> list[Path]:
    """N_TRIALS small trials of 3..6 numbers; two share the stem `walk` in other folders."""
    paths = [tmp_path / "data" / "a" / "walk.txt", tmp_path / "data" / "b" / "walk.txt",
             tmp_path / "data" / "run.txt", tmp_path / "data" / "jump.txt"][:N_TRIALS]
    for i, path in enumerate(paths):
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("".join(f"{float(v)!r}\n" for v in rng.normal(size=3 + i)))
    return paths


def tasks_for(paths, out: Path, cache: Path, registry: str = "stand_in_stages"):
    return batch.make_tasks(paths, out, registry=registry, stages=si.STAGES, cache_dir=cache)


def go(paths, out: Path, cache: Path, backend: str, address: str | None,
       registry: str = "stand_in_stages") -> batch.BatchResult:
    tasks = tasks_for(paths, out, cache, registry)
    if backend == "dask":
        return batch.run_batch(tasks, out, scheduler=address,
                               connect_timeout_s=CONNECT_TIMEOUT_S)
    return batch.run_batch(tasks, out, workers=2)


def address_for(backend: str, request) -> str | None:
    return request.getfixturevalue("cluster_address") if backend == "dask" else None


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def exported(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.name not in (LOCK_NAME, "report.json")}


# --- batches against single runs ------------------------------------------------------------

@pytest.mark.parametrize("backend", ["pool", "dask"])
def test_batch_equals_single_runs_and_a_rerun_executes_nothing(
        backend: str, request, monkeypatch, capsys, trials: list[Path],
        tmp_path: Path) -> None:
    address = address_for(backend, request)
    started = tmp_path / "started.txt"
    if backend == "pool":  # spawned pool processes inherit the environment
        monkeypatch.setenv("STAND_IN_STARTED", str(started))
    out, cache = tmp_path / "out", tmp_path / "cache"
    # As if a first batch had been interrupted after two trials ...
    first = go(trials[:2], out, cache, backend, address)
    assert [r["status"] for r in first.rows] == ["ok", "ok"]
    # ... the whole batch resumes: those two run no stage, the others run all of theirs.
    result = go(trials, out, cache, backend, address)
    names = batch.trial_names(trials)
    assert names == ["a-walk", "b-walk", "run", "jump"]
    by_name = {r["trial"]: r for r in result.rows}
    assert sorted(by_name) == sorted(names)
    for name in names:
        row = by_name[name]
        assert row["status"] == "ok", row["error"]
        assert row["executed"] == ([] if name in names[:2] else STAGE_NAMES)
    if backend == "pool":  # each stage started once per trial, in the workers
        assert Counter(started.read_text().split()) == Counter(STAGE_NAMES * N_TRIALS)

    # Each trial alone (`marionette run`, its own cache) gives the same keys, output hashes
    # and files.
    for path, name in zip(trials, names, strict=True):
        alone = tmp_path / "alone" / name
        code, _, err = run_cli(capsys, "run", "--markers", str(path), "--out", str(alone),
                               "--cache", str(tmp_path / "alone-cache"))
        assert code == 0, err
        solo, batched = read_lock(alone), read_lock(out / name)
        assert [(s.name, s.key, s.output_hash) for s in batched.stages] == \
            [(s.name, s.key, s.output_hash) for s in solo.stages]
        assert exported(out / name) == exported(alone)
        values = np.loadtxt(path)
        assert np.allclose(np.loadtxt(out / name / "values.csv"), 2 * values + 1,
                           atol=VALUE_ATOL)
        row = by_name[name]
        assert row["frames"] == values.size
        assert row["reports"]["scale.mean"] == pytest.approx(2 * values.mean(), rel=1e-12)
        for stage in solo.stages:  # the same bits, whatever the reports say
            assert row["stages"][stage.name]["output_hash"] == stage.output_hash
            solo_bits = batch.content_hash(tmp_path / "alone-cache", stage.name, stage.key)
            assert solo_bits is not None
            assert row["stages"][stage.name]["content_hash"] == solo_bits

    # A second batch runs nothing anywhere.
    calls_before = started.read_text().split() if started.exists() else []
    again = go(trials, out, cache, backend, address)
    assert [r["executed"] for r in again.rows] == [[]] * N_TRIALS
    assert all(r["status"] == "ok" for r in again.rows)
    assert all(all(s["cache_hit"] for s in r["stages"].values()) for r in again.rows)
    if backend == "pool":
        assert started.read_text().split() == calls_before  # no stage started in any worker

    # The summary: one row per trial, written atomically (no temporary files left).
    doc = json.loads((out / "summary.json").read_text())
    assert (doc["trials"], doc["ok"], doc["failed"]) == (N_TRIALS, N_TRIALS, 0)
    assert doc["frames"] == sum(np.loadtxt(p).size for p in trials) == again.frames
    rows = list(csv.DictReader(io.StringIO((out / "summary.csv").read_text())))
    assert [r["trial"] for r in rows] == sorted(names)
    assert {"frames", "scale_s", "offset_s", "export_s", "offset.mean", "offset.n",
            "error", "scale.mean", "scale.n"} <= set(rows[0])
    header = (out / "summary.csv").read_text().splitlines()[0].split(",")
    # The headline columns come after the stage times, each once (offset.n is also a report
    # scalar of the same name).
    assert header.index("offset.mean") < header.index("error_stage") < header.index("scale.n")
    assert header.count("offset.n") == 1 and header.count("offset.mean") == 1
    assert all(r["executed"] == "" and r["cache_hits"] == "3" for r in rows)
    by_trial = {r["trial"]: r for r in rows}
    for path, name in zip(trials, names, strict=True):
        values = np.loadtxt(path)
        assert float(by_trial[name]["offset.mean"]) == pytest.approx(2 * values.mean() + 1)
        assert int(by_trial[name]["offset.n"]) == values.size
        assert by_name[name]["headline"] == {"offset.mean": pytest.approx(2 * values.mean() + 1),
                                             "offset.n": values.size}
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("backend", ["pool", "dask"])
def test_a_corrupted_trial_fails_alone(backend: str, request, capsys, trials: list[Path],
                                       tmp_path: Path) -> None:
    address = address_for(backend, request)
    bad = tmp_path / "data" / "broken.txt"
    bad.write_bytes(b"\x00\xff not numbers\n")
    where = ["--scheduler", address] if address else ["--workers", "2"]
    code, out, err = run_cli(capsys, "batch", "--markers", str(tmp_path / "data" / "**" /
                                                                "*.txt"),
                             "--out", "out", "--cache", "cache", *where)
    assert code == batch.EXIT_TRIALS_FAILED, err
    assert f"1 of {N_TRIALS + 1} trials failed" in out
    assert "failed  broken" in out and "scale: PipelineError" in out
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert (doc["ok"], doc["failed"]) == (N_TRIALS, 1)
    (failed,) = [r for r in doc["rows"] if r["status"] == "failed"]
    assert failed["trial"] == "broken" and failed["file"] == str(bad)
    assert failed["error"]["stage"] == "scale"  # the stage that was reading the trial
    assert failed["error"]["type"] == "PipelineError" and str(bad) in failed["error"]["message"]
    assert failed["error"]["traceback"] is None  # bad input, not a bug
    assert all(r["executed"] == STAGE_NAMES for r in doc["rows"] if r["status"] == "ok")
    rows = list(csv.DictReader(io.StringIO((tmp_path / "out" / "summary.csv").read_text())))
    (bad_row,) = [r for r in rows if r["status"] == "failed"]
    assert (bad_row["error_stage"], bad_row["error_type"]) == ("scale", "PipelineError")


def test_a_trial_that_kills_its_worker_fails_alone(monkeypatch, trials: list[Path],
                                                   tmp_path: Path, caplog) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    crash = tmp_path / "data" / "segfault.txt"
    crash.write_text(CRASH + "\n")
    out = tmp_path / "out"
    with caplog.at_level(logging.WARNING):
        result = go([*trials, crash], out, tmp_path / "cache", "pool", None, __name__)
    assert "worker process died" in caplog.text
    by_name = {r["trial"]: r for r in result.rows}
    assert by_name["segfault"]["status"] == "failed"
    assert by_name["segfault"]["error"]["type"] == batch.WORKER_DIED
    assert [n for n, r in by_name.items() if r["status"] == "ok"] == \
        [n for n in sorted(by_name) if n != "segfault"]
    assert batch.exit_status(result) == batch.EXIT_TRIALS_FAILED
    # Worker processes get one BLAS/OpenMP thread each (as dask's workers do); not this one.
    assert {Path(f"{p}.env").read_text() for p in trials} == {"1"}
    assert "OMP_NUM_THREADS" not in os.environ


def test_an_interrupted_batch_stops_at_once_and_resumes_where_it_stopped(
        trials: list[Path], tmp_path: Path) -> None:
    started = tmp_path / "started.txt"
    env = {**os.environ, "STAND_IN_SLEEP": f"scale:{INTERRUPT_HOLD_S}",
           "STAND_IN_STARTED": str(started)}
    out, cache = tmp_path / "out", tmp_path / "cache"
    proc = subprocess.Popen(
        [sys.executable, "-c", CLI_SCRIPT, "batch", "--markers",
         str(tmp_path / "data" / "**" / "*.txt"), "--out", str(out), "--cache", str(cache),
         "--workers", "1"],
        env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        deadline = time.monotonic() + SUBPROCESS_TIMEOUT_S
        # Wait until the second trial is inside its first stage, then Ctrl-C (the terminal
        # sends SIGINT to the whole process group: the command and its workers).
        while (started.read_text().split() if started.exists() else []).count("scale") < 2:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the batch never reached its second trial"
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)
        at_interrupt = started.read_text().split()
        _, err = proc.communicate(timeout=SUBPROCESS_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130 and "interrupted" in err
    assert started.read_text().split() == at_interrupt  # no trial went on after Ctrl-C
    # One worker, interrupted in the second trial's first stage: one trial had finished. The
    # summary lists it as ok, or as not_run when its row had not reached the command yet.
    doc = json.loads((out / "summary.json").read_text())
    reported = [r["trial"] for r in doc["rows"] if r["status"] == "ok"]
    assert len(reported) <= 1 and doc["failed"] == 0
    assert doc["not_run"] == N_TRIALS - len(reported)
    # The same command again: the finished trial runs no stage, the rest run all of theirs
    # (the one cut off mid-stage left no entry).
    result = go(trials, out, cache, "pool", None)
    assert all(row["status"] == "ok" for row in result.rows)
    resumed = [row["trial"] for row in result.rows if not row["executed"]]
    assert len(resumed) == 1 and set(reported) <= set(resumed)
    assert [row["executed"] for row in result.rows if row["executed"]] == \
        [STAGE_NAMES] * (N_TRIALS - 1)
    assert not list(cache.rglob(".tmp-*"))  # no temporary folder left behind


def test_two_workers_racing_on_one_key_leave_one_valid_entry(monkeypatch,
                                                             tmp_path: Path) -> None:
    # Same content under two names: the same keys, computed by two processes at once.
    paths = [tmp_path / "one.txt", tmp_path / "two.txt"]
    for p in paths:
        p.write_text("1\n2\n3\n")
    monkeypatch.setenv("STAND_IN_SLEEP", f"scale:{HOLD_S}")
    cache = tmp_path / "cache"
    result = go(paths, tmp_path / "out", cache, "pool", None)
    assert [r["status"] for r in result.rows] == ["ok", "ok"]
    assert len({r["worker"] for r in result.rows}) == 2
    assert Counter(n for r in result.rows for n in r["executed"]) == Counter(STAGE_NAMES)
    (waiter,) = [r for r in result.rows if "scale" not in r["executed"]]
    assert waiter["stages"]["scale"]["lock_wait_s"] > MIN_WAIT_S
    keys = {s: {r["stages"][s]["key"] for r in result.rows} for s in STAGE_NAMES}
    assert all(len(k) == 1 for k in keys.values())
    for stage, (key,) in keys.items():
        dirs = [p for p in (cache / stage).glob("*/*") if p.is_dir()]
        assert [d.name for d in dirs] == [key]  # no second entry, no temporary folder
        assert Cache(cache).lookup(stage, key)[0] is not None
    assert exported(tmp_path / "out" / "one") == exported(tmp_path / "out" / "two")


# --- the task function, in this process --------------------------------------------------------

def test_settings_reach_the_worker_as_they_reach_a_single_run(capsys, trials: list[Path],
                                                              tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text('[offset]\nweights = { LFHD = 2 }\nwindow = [1, 3]\nmode = "subtract"\n')
    overrides = ["offset.offset_m=3", "scale.tags=['a', 'b']"]
    config = setup.load_run_config(toml, overrides, si.STAGES)
    (task,) = batch.make_tasks(trials[:1], tmp_path / "out", registry="stand_in_stages",
                               stages=si.STAGES, config=config, cache_dir=tmp_path / "cache")
    row = batch.run_trial(task)  # plain data in, plain data out
    assert row["status"] == "ok", row["error"]
    assert json.loads(json.dumps(row)) == row
    argv = ["run", "--markers", str(trials[0]), "--out", "alone", "--config", str(toml),
            "--cache", str(tmp_path / "alone-cache")]
    for o in overrides:
        argv += ["--set", o]
    assert run_cli(capsys, *argv)[0] == 0
    alone = read_lock(Path("alone"))
    assert alone.stage("offset").config["offset_m"] == 3.0
    assert {s.name: s.key for s in alone.stages} == {n: v["key"]
                                                     for n, v in row["stages"].items()}
    values = np.loadtxt(trials[0])
    assert np.allclose(np.loadtxt(tmp_path / "out" / "walk" / "values.csv"),
                       2 * values - 3, atol=VALUE_ATOL)


def test_a_bug_in_a_stage_is_a_failed_row_with_its_traceback(monkeypatch, trials: list[Path],
                                                              tmp_path: Path) -> None:
    def broken(values, config):
        raise RuntimeError("a bug, not bad input")

    (task,) = tasks_for(trials[:1], tmp_path / "out", tmp_path / "cache")
    monkeypatch.setattr(si, "STAGES", (si.SCALE, dataclasses.replace(si.OFFSET, run=broken),
                                       si.EXPORT))
    row = batch.run_trial(task)
    assert row["status"] == "failed" and row["frames"] == np.loadtxt(trials[0]).size
    assert row["error"]["stage"] == "offset" and row["error"]["type"] == "RuntimeError"
    assert "a bug, not bad input" in row["error"]["message"]
    assert "Traceback" in row["error"]["traceback"] and "broken" in row["error"]["traceback"]


# --- options, names and errors --------------------------------------------------------------

def test_trial_names_are_unique_and_deterministic(tmp_path: Path) -> None:
    d = tmp_path / "t"
    paths = [d / "cmu" / "01_01.c3d", d / "hdm" / "01_01.c3d", d / "x" / "walk.c3d",
             d / "x" / "walk.trc", d / "x" / "Walk.c3d", d / "run.c3d", d / "y" / "run.c3d",
             d / "run-2.c3d", d / "t-run.c3d"]
    names = batch.trial_names(paths)
    # Same stem: parent folders until they differ; same folder: the extension; a clash left
    # (Walk/walk on a case-insensitive disk, or with a real stem such as "t-run") gets -2.
    assert names == ["cmu-01_01", "hdm-01_01", "walk-c3d-2", "walk-trc", "Walk-c3d",
                     "t-run-2", "y-run", "run-2", "t-run"]
    for order in (list(reversed(range(len(paths)))), [4, 0, 8, 2, 6, 1, 3, 7, 5]):
        assert batch.trial_names([paths[i] for i in order]) == [names[i] for i in order]
    assert len({n.casefold() for n in names}) == len(names)
    assert batch.trial_names([d / "a" / "t.c3d"]) == ["t"]


def test_find_trials(tmp_path: Path) -> None:
    for rel in ("a/x.c3d", "a/b/y.c3d", "z.trc", "a/notes.md"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("")
    assert batch.find_trials(str(tmp_path / "**" / "*.c3d")) == \
        [tmp_path / "a" / "b" / "y.c3d", tmp_path / "a" / "x.c3d"]
    # Patterns and files together, each file once, sorted.
    assert batch.find_trials([str(tmp_path / "*.trc"), str(tmp_path / "a" / "x.c3d"),
                              str(tmp_path / "a" / "*.c3d")]) == \
        [tmp_path / "a" / "x.c3d", tmp_path / "z.trc"]
    with pytest.raises(PipelineError, match="no files match"):
        batch.find_trials(str(tmp_path / "*.bvh"))
    with pytest.raises(PipelineError, match="is a folder; give a pattern"):
        batch.find_trials(str(tmp_path / "a"))


@pytest.mark.parametrize(("argv", "message"), [
    (["--markers", "nothing*.txt"], "no files match"),
    (["--markers", "{g}", "--marker-set", "nope"], "--marker-set 'nope'"),
    (["--markers", "{g}", "--until", "simulate"], "--until 'simulate'"),
    (["--markers", "{g}", "--force", "nope"], "--force 'nope'"),
    (["--markers", "{g}", "--set", "offset.offst=1"], "unknown key offset.offst"),
    (["--markers", "{g}", "--workers", "0"], "--workers 0: give a number >= 1"),
    (["--markers", "{g}", "--subject", r"(\d+)_x"], "matches none of the files"),
    (["--markers", "{g}", "--subject", r"(\w+)"], "it cannot calibrate a subject"),
    (["--markers", "{g}", "--skeleton", "{g}"], "--skeleton"),
])
def test_bad_options_exit_2_before_running_anything(capsys, trials: list[Path], argv,
                                                    message: str) -> None:
    glob = str(trials[0].parent.parent / "*.txt")
    argv = [a.replace("{g}", glob) for a in argv]
    code, out, err = run_cli(capsys, "batch", *argv, "--out", "out")
    assert code == cli.EXIT_USER_ERROR
    assert err.startswith("marionette: error: ") and message in err
    assert len(err.strip().splitlines()) == 1
    assert not Path("out").exists()


def test_usage_errors(capsys) -> None:
    code, _, err = run_cli(capsys, "batch", "--out", "out")
    assert code == cli.EXIT_USER_ERROR and "--markers" in err
    code, _, err = run_cli(capsys, "batch", "--markers", "x", "--out", "o", "--workers", "2",
                           "--scheduler", "tcp://h:1")
    assert code == cli.EXIT_USER_ERROR and "not allowed with argument" in err


def test_scheduler_errors(monkeypatch, capsys, trials: list[Path], tmp_path: Path) -> None:
    tasks = tasks_for(trials, tmp_path / "out", tmp_path / "cache")
    with pytest.raises(PipelineError, match="cannot connect"):
        batch.run_batch(tasks, tmp_path / "out", scheduler="tcp://127.0.0.1:9",
                        connect_timeout_s=CONNECT_TIMEOUT_S)
    with pytest.raises(PipelineError, match="give one of them"):
        batch.run_batch(tasks, tmp_path / "out", scheduler="tcp://127.0.0.1:9", workers=2)
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # as if not installed
    code, _, err = run_cli(capsys, "batch", "--markers", str(trials[0]), "--out", "out",
                           "--scheduler", "tcp://127.0.0.1:9")
    assert code == cli.EXIT_USER_ERROR and "pip install marionette[batch]" in err
    with pytest.raises(ImportError):  # an ImportError as well as a MarionetteError
        batch.run_batch(tasks, tmp_path / "out", scheduler="tcp://127.0.0.1:9")


# --- rows, headlines and progress -------------------------------------------------------------

def test_rows_flatten_the_reports_and_hold_the_headline(trials: list[Path],
                                                       tmp_path: Path) -> None:
    reports = {
        "simulate": {"n_frames": 240, "frames_per_s": 812.5, "status": "ok",
                     "marker_error_mm": {"mean": 2.5, "p95": 6.0, "max": 9.0},
                     "skate_mm_per_frame": {"mean": None, "max": 1.0},
                     "penetration_mm": 3.0, "planted_fraction": [0.5, 0.4],
                     "limb_reach_deg": {"left_knee": {"output_joint_deg": 171.0}}},
        "estimate": {"marker_error_mm": {"mean": 7.0, "max": 20.0}, "converged": True},
    }
    flat = batch.flatten_report(reports["simulate"], "simulate")
    assert flat == {"simulate.n_frames": 240, "simulate.frames_per_s": 812.5,
                    "simulate.status": "ok", "simulate.marker_error_mm.mean": 2.5,
                    "simulate.marker_error_mm.p95": 6.0, "simulate.marker_error_mm.max": 9.0,
                    "simulate.skate_mm_per_frame.max": 1.0, "simulate.penetration_mm": 3.0,
                    "simulate.limb_reach_deg.left_knee.output_joint_deg": 171.0}
    assert batch.flatten_report(reports["estimate"], "estimate") == {
        "estimate.marker_error_mm.mean": 7.0, "estimate.marker_error_mm.max": 20.0}
    # A failed trial's row has every headline column, empty.
    bad = tmp_path / "bad.txt"
    bad.write_text("not numbers\n")
    (task,) = tasks_for([bad], tmp_path / "out", tmp_path / "cache")
    row = batch.run_trial(task)
    assert row["status"] == "failed" and row["headline"] == {"offset.mean": None,
                                                             "offset.n": None}


def test_progress_line_on_a_terminal() -> None:
    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    stream = Tty()
    with batch.TrialProgress(3, stream) as bar:
        bar.advance({"status": "ok", "frames": 120})
        bar.advance({"status": "failed", "frames": None})
    text = stream.getvalue()
    assert "2/3" in text and "1 failed" in text and "trials/min" in text and "frames/s" in text
    assert text.endswith("\n")
    quiet = io.StringIO()
    with batch.TrialProgress(3, quiet) as bar:
        bar.advance({"status": "ok", "frames": 120})
    assert quiet.getvalue() == ""
