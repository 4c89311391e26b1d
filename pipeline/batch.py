"""`marionette batch`: one pipeline run per trial, in local processes or on a Dask cluster.

Every trial is one task: `run_trial(TrialTask) -> row`, a top-level function taking a small
picklable description (paths, strings, plain config dicts) and returning a small JSON-able row.
The worker builds its own run inputs and stage list (from the registry module named in the
task), runs the cached engine into `DIR/<trial>/` and catches whatever goes wrong, so one bad
trial never stops the batch. The tasks go either to a `concurrent.futures.ProcessPoolExecutor`
(spawned processes) or, with a scheduler address, to a `dask.distributed` cluster; there is no
scheduler of our own.

All workers share one content-addressed cache (per-key flock and atomic renames make that
safe), so a re-run executes no stage for the trials that finished and an interrupted batch
resumes where it stopped. Results are the engine's: bit-identical to running a trial alone.

The batch ends by writing `DIR/summary.csv` and `DIR/summary.json` (atomically; also every
`SUMMARY_EVERY_S` while it runs): one row per trial with its status, frames, each stage's
time, key metrics found in the stage reports (`METRIC_KEYS`) and every numeric scalar of the
reports under dotted names (`simulate.marker_error_mm.mean`).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import glob
import hashlib
import importlib
import io
import json
import logging
import math
import multiprocessing
import os
import socket
import sys
import threading
import time
import traceback
import uuid
from collections import defaultdict, deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from mocap.errors import MarionetteError, PipelineError
from pipeline import cli
from pipeline.cache import META_NAME, Cache, canonical_json, jsonable, resolve_cache_dir
from pipeline.config import config_to_dict
from pipeline.engine import RunInput, StageDef, _check_force, _select
from pipeline.engine import run as run_pipeline

__all__ = [
    "METRIC_KEYS",
    "BatchDependencyError",
    "BatchResult",
    "TrialProgress",
    "TrialTask",
    "content_hash",
    "default_workers",
    "exit_status",
    "failed_row",
    "find_trials",
    "flatten_report",
    "format_result",
    "make_tasks",
    "metrics_from_reports",
    "registry_name",
    "run_batch",
    "run_trial",
    "trial_names",
    "write_summary",
]

log = logging.getLogger(__name__)

SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_SCHEMA = 1
# While a batch runs, the summary is rewritten at most this often [s] (and once at the end),
# and never more often than SUMMARY_SLOWDOWN times the last write's duration, so that writing
# a large summary takes at most ~1/SUMMARY_SLOWDOWN of the batch's time.
SUMMARY_EVERY_S = 30.0
SUMMARY_SLOWDOWN = 10.0
# The environment of local worker processes, as dask's nanny sets it for its workers
# (distributed.nanny.pre-spawn-environ): one thread per BLAS/OpenMP pool, since the processes
# are the parallelism. Values the user set win.
WORKER_ENVIRON: Mapping[str, str] = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
                                     "OPENBLAS_NUM_THREADS": "1"}
# Exit status of `marionette batch` when one or more trials failed (2 means bad arguments,
# as for every command; the count of failures is printed and is in the summary).
EXIT_TRIALS_FAILED = 1
# Row status values.
OK, FAILED, NOT_RUN = "ok", "failed", "not_run"
# The worker process that ran the trial died (a crash in native code, killed for memory).
WORKER_DIED = "WorkerDied"

# Key metrics of a row: name -> paths into {stage: report} tried in order; the first that
# leads to a finite number wins. The stage reports are free-form (each stage writes its own
# `to_dict()`), so these are candidates, looked up defensively; every numeric scalar of every
# report is in the row as well (`flatten_report`).
METRIC_KEYS: Mapping[str, tuple[tuple[str, ...], ...]] = {
    "marker_error_mm": (("simulate", "marker_error_mm", "mean"),
                        ("simulate", "marker_error_mm"),
                        ("simulate", "marker_rms_mm", "mean"),
                        ("estimate", "marker_error_mm", "mean"),
                        ("estimate", "marker_error_mm"),
                        ("estimate", "marker_rms_mm", "mean")),
    "marker_error_max_mm": (("simulate", "marker_error_mm", "max"),
                            ("estimate", "marker_error_mm", "max")),
    "skate_mm_per_frame": (("simulate", "skate_mm_per_frame", "mean"),
                           ("simulate", "skate_mm_per_frame"),
                           ("simulate", "skate_mm", "mean"),
                           ("simulate", "skate_mm")),
    "penetration_max_mm": (("simulate", "penetration_mm", "max"),
                           ("simulate", "penetration_mm")),
    "frames_per_s": (("simulate", "frames_per_s"),),
}
# Where a report may state the trial's frame count (used when the trial was not loaded).
FRAME_KEYS: tuple[tuple[str, ...], ...] = (
    ("simulate", "n_frames"), ("retarget", "n_frames"), ("estimate", "n_frames"),
    ("export", "n_frames"), ("estimate", "frames"), ("simulate", "frames"))


class BatchDependencyError(PipelineError, ImportError):
    """The optional Dask packages that `--scheduler` needs are not installed."""


# --- finding and naming trials --------------------------------------------------------------

def find_trials(patterns: str | Sequence[str]) -> list[Path]:
    """The marker files matching glob patterns (or named directly), sorted, each once.

    Args:
        patterns: glob patterns (`**` recurses) or file names.

    Returns:
        Absolute paths, sorted by their text.

    Raises:
        PipelineError: a pattern matches no file, or names a directory.
    """
    if isinstance(patterns, str | os.PathLike):
        patterns = [str(patterns)]
    found: set[Path] = set()
    for pattern in patterns:
        pattern = str(pattern)
        if glob.has_magic(pattern):
            matches = [Path(m) for m in glob.glob(os.path.expanduser(pattern), recursive=True)]
            files = [m for m in matches if m.is_file()]
        else:
            path = Path(pattern).expanduser()
            if path.is_dir():
                raise PipelineError(f"--markers {pattern!r} is a folder; give a pattern such as "
                                    f"'{path / '*.c3d'}' (or '{path / '**' / '*.c3d'}')")
            files = [path] if path.is_file() else []
        if not files:
            raise PipelineError(f"--markers {pattern!r}: no files match")
        found.update(f.absolute() for f in files)
    return sorted(found, key=str)


def trial_names(paths: Sequence[str | Path]) -> list[str]:
    """A name per file for `DIR/<name>/`: its stem, made unique deterministically.

    Files whose stems clash (case-insensitively) get as many of their parent folders as it
    takes to tell them apart (`cmu-01_01`, `hdm05-01_01`); files in one folder that differ
    only by extension get it appended (`walk-c3d`, `walk-trc`). A name that still clashes gets
    `-2`, `-3`, ... (plain stems first, then in the order of the paths' text, skipping names
    taken by other files). The names depend only on the set of paths, not on their order.
    """
    abs_paths = [Path(p).absolute() for p in paths]
    names = [p.stem for p in abs_paths]
    groups: dict[str, list[int]] = defaultdict(list)
    for i, name in enumerate(names):
        groups[name.casefold()].append(i)
    for members in groups.values():
        if len(members) < 2:
            continue
        depth = max(len(abs_paths[i].parent.parts) - 1 for i in members)
        for k in range(1, depth + 1):
            cand = {i: "-".join([*abs_paths[i].parent.parts[1:][-k:], abs_paths[i].stem])
                    for i in members}
            if len({c.casefold() for c in cand.values()}) == len(members):
                for i, c in cand.items():
                    names[i] = c
                break
        else:
            for i in members:
                names[i] = f"{abs_paths[i].stem}-{abs_paths[i].suffix.lstrip('.')}"
    taken = {n.casefold() for n in names}
    claimed: set[str] = set()
    unique = list(names)
    order = sorted(range(len(names)),
                   key=lambda i: (names[i] != abs_paths[i].stem, str(abs_paths[i])))
    for i in order:
        name = names[i]
        if name.casefold() in claimed:
            n = 2
            while f"{name}-{n}".casefold() in taken:
                n += 1
            unique[i] = f"{name}-{n}"
            taken.add(unique[i].casefold())
        claimed.add(unique[i].casefold())
    return unique


# --- the task a worker runs -----------------------------------------------------------------

@dataclass(frozen=True)
class TrialTask:
    """Everything a worker needs to run one trial; plain, picklable values only.

    Attributes:
        name: the trial's name (its folder under DIR).
        markers: the marker file (absolute; it must be readable on the worker).
        out_dir: OUT of this trial, `DIR/<name>` (absolute).
        cache_dir: the cache root shared by all workers (absolute).
        registry: the stage registry module the worker imports ("pipeline.stages").
        config: section -> plain settings (`config_to_dict`), rebuilt by the worker with the
            registry's config classes.
        marker_set, character, units, up: as for `marionette run` (None: its defaults).
        until, force: as for `marionette run`.
    """

    name: str
    markers: str
    out_dir: str
    cache_dir: str
    registry: str = cli.REGISTRY
    config: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    marker_set: str | None = None
    character: str | None = None
    units: str | None = None
    up: str | None = None
    until: str | None = None
    force: tuple[str, ...] = ()


def _plain_config(config: Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for section, value in (config or {}).items():
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[str(section)] = config_to_dict(value)
        elif isinstance(value, Mapping):
            out[str(section)] = jsonable(dict(value), f"[{section}]")
        else:
            raise PipelineError(f"config [{section}]: a config instance or a table of "
                                f"settings; got {type(value).__name__}")
    return out


def make_tasks(paths: Sequence[str | Path], out_dir: str | Path, *,
               registry: str = cli.REGISTRY, stages: Sequence[StageDef] | None = None,
               config: Mapping[str, Any] | None = None, cache_dir: str | Path | None = None,
               marker_set: str | None = None, character: str | None = None,
               units: str | None = None, up: str | None = None, until: str | None = None,
               force: Sequence[str] = ()) -> list[TrialTask]:
    """One TrialTask per marker file, checking once here what would fail every trial.

    Args:
        paths: the marker files (`find_trials`).
        out_dir: DIR; trial `name` goes to `DIR/<name>/` (`trial_names`).
        registry: the registry module workers import (default `pipeline.stages`).
        stages: its stage list, to check `until`/`force` and the config (default: imported
            from `registry`).
        config: section -> config instance (`load_config`) or plain table; checked here.
        cache_dir: the shared cache (default: $MARIONETTE_CACHE, else ./.marionette/cache),
            resolved to an absolute path here so every worker uses the same one.
        marker_set, character, units, up, until, force: as for `marionette run`.

    Raises:
        PipelineError, ConfigError, MarkerSetError: a bad option (nothing is run then).
    """
    if not paths:
        raise PipelineError("no marker files to run")
    module = cli.load_registry(registry)
    all_stages = tuple(stages) if stages is not None else tuple(module.STAGES)
    _select(all_stages, until)
    _check_force(all_stages, force)
    plain = _plain_config(config)
    cli.load_run_config(plain, (), all_stages)  # unknown sections and bad values fail here
    # Marker set and character are the same for every trial: a bad one fails here, once.
    cli.run_inputs(paths[0], marker_set=marker_set, character=character, units=units, up=up,
                   registry=module)
    root = Path(out_dir).absolute()
    cache = str(resolve_cache_dir(cache_dir))
    return [TrialTask(name=name, markers=str(Path(p).absolute()), out_dir=str(root / name),
                      cache_dir=cache, registry=registry, config=plain, marker_set=marker_set,
                      character=character, units=units, up=up, until=until,
                      force=tuple(force))
            for p, name in zip(paths, trial_names(paths), strict=True)]


def _frames_of(trial: Any) -> int | None:
    n = getattr(trial, "n_frames", None)
    if isinstance(n, int):
        return n
    shape = getattr(getattr(trial, "positions_m", trial), "shape", None)
    if shape:
        return int(shape[0])
    return None


def _lookup(reports: Mapping[str, Any], path: Sequence[str]) -> Any:
    value: Any = reports
    for part in path:
        if not isinstance(value, Mapping) or part not in value:
            return None
        value = value[part]
    return value


def _number(value: Any) -> float | int | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return value if math.isfinite(value) else None


def metrics_from_reports(reports: Mapping[str, Mapping[str, Any]]) -> dict[str, float | None]:
    """The `METRIC_KEYS` metrics found in {stage: report}; None where none of the candidate
    paths leads to a finite number."""
    out: dict[str, float | None] = {}
    for name, paths in METRIC_KEYS.items():
        out[name] = None
        for path in paths:
            value = _number(_lookup(reports, path))
            if value is not None:
                out[name] = float(value)
                break
    return out


def flatten_report(report: Any, prefix: str) -> dict[str, Any]:
    """Every numeric scalar of a report (nested tables included) under a dotted name, plus
    string `status` fields; lists and other strings are left out (see the full report with
    `marionette show STAGE --out DIR/<trial>`)."""
    out: dict[str, Any] = {}
    if isinstance(report, Mapping):
        for key, value in report.items():
            name = f"{prefix}.{key}"
            if isinstance(value, Mapping):
                out.update(flatten_report(value, name))
            elif _number(value) is not None:
                out[name] = value
            elif key == "status" and isinstance(value, str):
                out[name] = value
    return out


@contextlib.contextmanager
def _tracking(current: dict[str, str | None], name: str) -> Iterator[None]:
    current["stage"] = name
    yield None
    current["stage"] = None  # only when the stage finished: an error leaves its name


def content_hash(cache_dir: str | Path, stage: str, key: str) -> str | None:
    """sha256 over a cache entry's artifact and exported files only (not its report).

    The engine's `output_hash` also covers the stage report, and reports may hold wall-clock
    figures (a solver's time, frames/s); this hash tells whether two runs produced the same
    bits. None when the entry cannot be read.
    """
    try:
        meta = json.loads((Cache(cache_dir).entry_dir(stage, key) / META_NAME).read_text())
        payload = {"artifact_sha256": meta["artifact_sha256"], "files": meta["files"]}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return hashlib.sha256(canonical_json(payload).encode("utf-8")).hexdigest()


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _error(stage: str | None, exc: BaseException, with_traceback: bool) -> dict[str, Any]:
    return {"stage": stage, "type": type(exc).__name__, "message": str(exc) or repr(exc),
            "traceback": traceback.format_exc() if with_traceback else None}


def _base_row(task: TrialTask) -> dict[str, Any]:
    return {"trial": task.name, "file": task.markers, "out": task.out_dir, "status": NOT_RUN,
            "frames": None, "seconds": None, "executed": [], "stages": {},
            "metrics": dict.fromkeys(METRIC_KEYS), "reports": {}, "error": None,
            "worker": None}


def failed_row(task: TrialTask, error_type: str, message: str,
               stage: str | None = None) -> dict[str, Any]:
    """The row of a trial whose worker never returned one (it died, or the task was lost)."""
    row = _base_row(task)
    row.update(status=FAILED, error={"stage": stage, "type": error_type, "message": message,
                                     "traceback": None})
    return row


def run_trial(task: TrialTask) -> dict[str, Any]:
    """Run the pipeline on one trial (in a worker) and describe the outcome as a JSON-able row.

    Never raises for a failing trial: bad input (MarionetteError), a bug in a stage (any
    exception) or a stage calling sys.exit become a row with status "failed" and
    `error = {stage, type, message, traceback}` (the traceback only for unexpected errors).

    Returns:
        {"trial", "file", "out", "status": "ok"|"failed", "frames", "seconds" (wall time of
        the run in the worker [s]), "executed" (stages computed, not taken from the cache),
        "stages": {name: {"seconds", "cache_hit", "lock_wait_s", "key", "output_hash",
        "content_hash" (see `content_hash`)}},
        "metrics": {METRIC_KEYS name: value or None}, "reports": {dotted name: scalar},
        "error", "worker" (host:pid)}.
    """
    row = _base_row(task)
    row["worker"] = _worker_id()
    current: dict[str, str | None] = {"stage": None}
    loaded: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        registry = cli.load_registry(task.registry)
        stages = tuple(registry.STAGES)
        config = cli.load_run_config(task.config, (), stages)
        inputs = cli.run_inputs(task.markers, marker_set=task.marker_set,
                                character=task.character, units=task.units, up=task.up,
                                registry=registry)
        trial_input = next(i for i in inputs if i.name == "trial")

        def load_and_keep() -> Any:
            loaded["trial"] = trial_input.load()
            return loaded["trial"]

        inputs = [RunInput(i.name, load_and_keep, i.files, dict(i.params))
                  if i is trial_input else i for i in inputs]
        result = run_pipeline(inputs, config, out_dir=task.out_dir, stages=stages,
                              cache_dir=task.cache_dir, until=task.until, force=task.force,
                              progress=lambda name: _tracking(current, name))
    except (Exception, SystemExit) as exc:
        row.update(status=FAILED, seconds=time.perf_counter() - t0,
                   error=_error(current["stage"], exc, not isinstance(exc, MarionetteError)))
        if "trial" in loaded:
            row["frames"] = _frames_of(loaded["trial"])
        return jsonable(row, f"trial {task.name}")
    reports = {s.name: dict(s.report) for s in result.stages}
    frames = _frames_of(loaded["trial"]) if "trial" in loaded else None
    for path in FRAME_KEYS:
        if frames is not None:
            break
        n = _number(_lookup(reports, path))
        frames = int(n) if n is not None else None
    if frames is None:  # all cached, and no report says: read the trial (cheap)
        with contextlib.suppress(Exception):
            frames = _frames_of(trial_input.load())
    flat: dict[str, Any] = {}
    for name, report in reports.items():
        flat.update(flatten_report(report, name))
    row.update(status=OK, seconds=time.perf_counter() - t0, frames=frames,
               executed=list(result.executed),
               stages={s.name: {"seconds": s.seconds, "cache_hit": s.cache_hit,
                                "lock_wait_s": s.lock_wait_s, "key": s.key,
                                "output_hash": s.output_hash,
                                "content_hash": content_hash(task.cache_dir, s.name, s.key)}
                       for s in result.stages},
               metrics=metrics_from_reports(reports), reports=flat)
    return jsonable(row, f"trial {task.name}")


# --- progress -------------------------------------------------------------------------------

class TrialProgress:
    """A progress line over trials on stderr (only on a terminal):

        batch  37/120  1 failed  12.4 trials/min  1,480 frames/s  elapsed 2:59  eta 6:41

    frames/s counts the frames of finished trials (cached ones too) per second of wall time.
    """

    _PERIOD_S = 0.5

    def __init__(self, total: int, stream: TextIO | None = None,
                 enabled: bool | None = None) -> None:
        self.total = total
        self.out = stream if stream is not None else sys.stderr
        if enabled is None:
            enabled = bool(getattr(self.out, "isatty", lambda: False)())
        self.enabled = enabled
        self.done = 0
        self.failed = 0
        self.frames = 0
        self.t0 = time.perf_counter()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        per_min = self.done / elapsed * 60.0 if elapsed > 0 else 0.0
        fps = self.frames / elapsed if elapsed > 0 else 0.0
        text = f"batch  {self.done}/{self.total}"
        if self.failed:
            text += f"  {self.failed} failed"
        text += f"  {per_min:.1f} trials/min  {fps:,.0f} frames/s  elapsed {_clock(elapsed)}"
        if 0 < self.done < self.total:
            text += f"  eta {_clock(elapsed / self.done * (self.total - self.done))}"
        return text

    def _draw(self) -> None:
        with self._lock:
            self.out.write(f"\r{self.line()}\x1b[K")
            self.out.flush()

    def advance(self, row: Mapping[str, Any]) -> None:
        """Count one finished trial."""
        self.done += 1
        self.failed += row.get("status") == FAILED
        self.frames += int(row.get("frames") or 0)
        if self.enabled:
            self._draw()

    def __enter__(self) -> TrialProgress:
        self.t0 = time.perf_counter()
        if self.enabled:
            self._thread = threading.Thread(target=self._spin, name="batch-progress",
                                            daemon=True)
            self._thread.start()
        return self

    def _spin(self) -> None:
        while not self._stop.wait(self._PERIOD_S):
            self._draw()

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.enabled:
            self._draw()
            self.out.write("\n")
            self.out.flush()


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


# --- running the tasks ----------------------------------------------------------------------

OnRow = Callable[[dict[str, Any]], None]


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _mp_context() -> multiprocessing.context.BaseContext:
    # spawn: a fresh interpreter per worker (no forked locks or threads, and the same on macOS).
    return multiprocessing.get_context("spawn")


@contextlib.contextmanager
def _worker_environ() -> Iterator[None]:
    """WORKER_ENVIRON in os.environ while worker processes are spawned (they copy it; this
    process's libraries read it at import and are not affected)."""
    added = [k for k in WORKER_ENVIRON if k not in os.environ]
    for k in added:
        os.environ[k] = WORKER_ENVIRON[k]
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _run_local(tasks: Sequence[TrialTask], workers: int, on_row: OnRow) -> None:
    """Run on a pool of `workers` processes. When a worker dies (native crash, killed for
    memory), the pool breaks and every unfinished trial comes back: those are rerun each in a
    process of its own, so only the trial that kills its process fails."""
    with _worker_environ():
        _run_pool(tasks, workers, on_row)


def _stop(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: kill its processes (a trial cut off mid-stage leaves no cache entry,
    only a temporary folder the next writer of that key removes) and drop queued trials."""
    # The executor has no public way to end running calls before Python 3.14.
    processes = getattr(pool, "_processes", None) or {}
    for process in list(processes.values()):
        with contextlib.suppress(OSError, ValueError):  # already gone
            process.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def _run_pool(tasks: Sequence[TrialTask], workers: int, on_row: OnRow) -> None:
    ctx = _mp_context()
    lost: list[TrialTask] = []
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = {pool.submit(run_trial, t): t for t in tasks}
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                row = fut.result()
            except BrokenProcessPool:
                lost.append(task)
                continue
            except Exception as exc:  # e.g. the task could not be sent
                row = failed_row(task, type(exc).__name__, str(exc))
            on_row(row)
    except BaseException:  # Ctrl-C (or a failure in on_row): stop now, not after the queue
        _stop(pool)
        raise
    pool.shutdown(wait=True)
    if lost:
        log.warning("a worker process died; rerunning %d unfinished trials one per process",
                    len(lost))
        _run_isolated(sorted(lost, key=lambda t: t.name), workers, ctx, on_row)


def _run_isolated(tasks: Sequence[TrialTask], workers: int,
                  ctx: multiprocessing.context.BaseContext, on_row: OnRow) -> None:
    queue = deque(tasks)
    running: dict[Future[dict[str, Any]], tuple[TrialTask, ProcessPoolExecutor]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                task = queue.popleft()
                pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
                running[pool.submit(run_trial, task)] = (task, pool)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                task, pool = running.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    row = failed_row(task, WORKER_DIED, "the worker process died while running "
                                     "this trial (a crash in native code, or killed for memory)")
                except Exception as exc:
                    row = failed_row(task, type(exc).__name__, str(exc))
                pool.shutdown(wait=True)
                on_row(row)
    finally:
        for _, pool in running.values():
            _stop(pool)


def _import_dask() -> tuple[Any, Any]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        raise BatchDependencyError(
            f"--scheduler needs dask.distributed ({exc.name or exc} is missing); install it "
            "with `pip install marionette[batch]`") from None
    return Client, as_completed


def _run_dask(tasks: Sequence[TrialTask], address: str, on_row: OnRow,
              connect_timeout_s: float) -> None:
    client_type, dask_as_completed = _import_dask()
    # The client logs connection chatter at INFO; show it only when our log level asks.
    dask_log = logging.getLogger("distributed")
    saved_level = dask_log.level
    dask_log.setLevel(max(dask_log.getEffectiveLevel(), log.getEffectiveLevel()))
    try:
        _submit_all(client_type, dask_as_completed, tasks, address, on_row, connect_timeout_s)
    finally:
        dask_log.setLevel(saved_level)


def _submit_all(client_type: Any, dask_as_completed: Any, tasks: Sequence[TrialTask],
                address: str, on_row: OnRow, connect_timeout_s: float) -> None:
    try:
        client = client_type(address, timeout=connect_timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise PipelineError(f"--scheduler {address}: cannot connect ({exc}); start one with "
                            "`dask scheduler` and workers with `dask worker "
                            f"{address}`") from None
    with client:
        batch_id = uuid.uuid4().hex[:8]
        futures = [client.submit(run_trial, t, key=f"marionette-{t.name}-{batch_id}",
                                 pure=False) for t in tasks]
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        try:
            for fut in dask_as_completed(futures, loop=client.loop):
                task = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:  # KilledWorker (it died), a lost scheduler, ...
                    kind = type(exc).__name__
                    row = failed_row(task, WORKER_DIED if kind == "KilledWorker" else kind,
                                     str(exc) or kind)
                fut.release()
                on_row(row)
        except BaseException:
            client.cancel(futures)
            raise


@dataclass(frozen=True)
class BatchResult:
    """The outcome of `run_batch`.

    Attributes:
        rows: one row per trial (see `run_trial`), sorted by trial name.
        summary_csv, summary_json: the summary files written.
        wall_s: wall time of the batch [s].
        workers: local worker processes used (None on a cluster).
        scheduler: the scheduler address (None for the local pool).
    """

    rows: tuple[Mapping[str, Any], ...]
    summary_csv: Path
    summary_json: Path
    wall_s: float
    workers: int | None
    scheduler: str | None

    @property
    def failed(self) -> tuple[Mapping[str, Any], ...]:
        return tuple(r for r in self.rows if r["status"] != OK)

    @property
    def frames(self) -> int:
        return sum(int(r["frames"] or 0) for r in self.rows if r["status"] == OK)

    @property
    def trials_per_min(self) -> float:
        return len(self.rows) / self.wall_s * 60.0 if self.wall_s > 0 else math.inf

    @property
    def frames_per_s(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else math.inf


def run_batch(tasks: Sequence[TrialTask], out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None,
              stream: TextIO | None = None, connect_timeout_s: float = 10.0) -> BatchResult:
    """Run every task, locally or on a Dask cluster, and write DIR/summary.csv and .json.

    Args:
        tasks: from `make_tasks`.
        out_dir: DIR (where the summary goes; the tasks name their own folders in it).
        workers: local processes (default: the cores this process may use, at most one per
            trial). Not allowed with `scheduler`.
        scheduler: a dask.distributed scheduler address (tcp://host:port). The cache and DIR
            must then be on a filesystem every worker sees, and every worker must be able to
            import marionette and the stage registry.
        progress: show a progress line over trials (default: when `stream` is a terminal).
        stream: where the progress line goes (default: sys.stderr).
        connect_timeout_s: how long to wait for the scheduler [s].

    Returns:
        A BatchResult; failed trials are rows with status "failed", never exceptions.

    Raises:
        PipelineError: bad `workers`, an unreachable scheduler.
        BatchDependencyError: `scheduler` given and dask.distributed is not installed.
        KeyboardInterrupt: after writing the summary of the trials that finished (the rest
            are "not_run"); running the same batch again resumes from the cache.
    """
    if scheduler is not None and workers is not None:
        raise PipelineError("--workers sets the local pool; with --scheduler the cluster's "
                            "workers run the trials (give one of them)")
    if workers is not None and (isinstance(workers, bool) or workers < 1):
        raise PipelineError(f"--workers {workers}: give a number >= 1")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise PipelineError("two tasks have the same trial name; build them with make_tasks")
    n_workers = None if scheduler else min(workers or default_workers(), max(len(tasks), 1))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    next_write = [t0 + SUMMARY_EVERY_S]

    def snapshot() -> list[dict[str, Any]]:
        return [rows.get(t.name) or _base_row(t) for t in sorted(tasks, key=lambda t: t.name)]

    def meta() -> dict[str, Any]:
        return {"wall_s": time.perf_counter() - t0, "workers": n_workers,
                "scheduler": scheduler,
                "cache_dir": tasks[0].cache_dir if tasks else None}

    with TrialProgress(len(tasks), stream, progress) as bar:
        def on_row(row: dict[str, Any]) -> None:
            # Report names repeat in every row: one string object each (a large batch holds
            # hundreds of them per row).
            row["reports"] = {sys.intern(k): v for k, v in row.get("reports", {}).items()}
            rows[row["trial"]] = row
            bar.advance(row)
            now = time.perf_counter()
            if now >= next_write[0]:
                write_summary(out, snapshot(), meta())
                took = time.perf_counter() - now
                next_write[0] = now + max(SUMMARY_EVERY_S, SUMMARY_SLOWDOWN * took)

        try:
            if scheduler is not None:
                _run_dask(tasks, scheduler, on_row, connect_timeout_s)
            elif tasks:
                assert n_workers is not None
                _run_local(tasks, n_workers, on_row)
        except BaseException:
            with contextlib.suppress(Exception):
                write_summary(out, snapshot(), meta())
            raise
    final = snapshot()
    info = meta()
    csv_path, json_path = write_summary(out, final, info)
    return BatchResult(tuple(final), csv_path, json_path, info["wall_s"], n_workers, scheduler)


# --- the summary ----------------------------------------------------------------------------

def _csv_columns(rows: Sequence[Mapping[str, Any]]) -> tuple[list[str], list[str], list[str]]:
    stages: list[str] = []
    reports: set[str] = set()
    for row in rows:
        for name in row.get("stages", {}):
            if name not in stages:
                stages.append(name)
        reports.update(row.get("reports", {}))
    return stages, list(METRIC_KEYS), sorted(reports)


def _cell(value: Any) -> Any:
    return "" if value is None else value


def summary_csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """The CSV form of the rows: trial, status, frames, seconds, executed (stages computed,
    joined by '+'), cache_hits, `<stage>_s` per stage, the METRIC_KEYS metrics, error_stage,
    error_type, error, file, out, worker, then the flattened report scalars (dotted names)."""
    stages, metrics, reports = _csv_columns(rows)
    header = ["trial", "status", "frames", "seconds", "executed", "cache_hits",
              *[f"{s}_s" for s in stages], *metrics, "error_stage", "error_type", "error",
              "file", "out", "worker", *reports]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        st = row.get("stages", {})
        err = row.get("error") or {}
        writer.writerow([_cell(v) for v in [
            row["trial"], row["status"], row.get("frames"), row.get("seconds"),
            "+".join(row.get("executed", [])),
            sum(1 for s in st.values() if s.get("cache_hit")) if st else None,
            *[st[s]["seconds"] if s in st else None for s in stages],
            *[row.get("metrics", {}).get(m) for m in metrics],
            err.get("stage"), err.get("type"), err.get("message"),
            row.get("file"), row.get("out"), row.get("worker"),
            *[row.get("reports", {}).get(r) for r in reports]]])
    return buf.getvalue()


def write_summary(out_dir: str | Path, rows: Sequence[Mapping[str, Any]],
                  info: Mapping[str, Any] | None = None) -> tuple[Path, Path]:
    """Write DIR/summary.csv and DIR/summary.json atomically; returns their paths.

    summary.json is `{"schema": 1, "trials": M, "ok": K, "failed": N, "not_run": R,
    "frames": F, ...info, "rows": [...]}` with the rows as `run_trial` returns them, one
    compact line per row (a database's summary stays a fraction of its indented size).
    """
    out = Path(out_dir)
    counts = {s: sum(1 for r in rows if r["status"] == s) for s in (OK, FAILED, NOT_RUN)}
    head = {"schema": SUMMARY_SCHEMA, "trials": len(rows), **counts,
            "frames": sum(int(r.get("frames") or 0) for r in rows if r["status"] == OK),
            **dict(info or {})}
    json_path = out / SUMMARY_JSON
    head_text = json.dumps(jsonable(head, str(json_path)), indent=2, sort_keys=True,
                           allow_nan=False)
    lines = [json.dumps(jsonable(r, f"{json_path} row {r.get('trial')}"), sort_keys=True,
                        allow_nan=False) for r in rows]
    text = (head_text[:-2] + ',\n  "rows": [\n    ' + ",\n    ".join(lines) + "\n  ]\n}\n")
    cli.write_atomic(json_path, text.encode("utf-8"))
    csv_path = out / SUMMARY_CSV
    cli.write_atomic(csv_path, summary_csv_text(rows).encode("utf-8"))
    return csv_path, json_path


def format_result(result: BatchResult) -> str:
    """What `marionette batch` prints: counts, throughput, each failure, the summary files."""
    rows = result.rows
    ok = [r for r in rows if r["status"] == OK]
    cached = sum(1 for r in ok if not r["executed"])
    where = (f"on {result.scheduler}" if result.scheduler
             else f"on {result.workers} local worker{'s' if result.workers != 1 else ''}")
    lines = [f"{len(rows)} trials {where} in {result.wall_s:.1f} s: {len(ok)} ok "
             f"({cached} entirely from the cache), {len(result.failed)} failed; "
             f"{result.trials_per_min:.1f} trials/min, {result.frames_per_s:,.0f} frames/s"]
    for r in result.failed:
        err = r.get("error") or {}
        stage = err.get("stage") or ("not run" if r["status"] == NOT_RUN else "before any stage")
        lines.append(f"  failed  {r['trial']}  ({r['file']})  {stage}: "
                     f"{err.get('type', '')}: {err.get('message', '')}")
    if result.failed:
        lines.append(f"{len(result.failed)} of {len(rows)} trials failed")
    lines.append(f"wrote {result.summary_csv} and {result.summary_json}")
    return "\n".join(lines)


def exit_status(result: BatchResult) -> int:
    """0 when every trial succeeded, else EXIT_TRIALS_FAILED (1)."""
    return EXIT_TRIALS_FAILED if result.failed else 0


def registry_name(registry: Any) -> str:
    """The name workers import a registry module by (`pipeline.stages`, or the module a test
    put in its place)."""
    name = getattr(registry, "__name__", None)
    if not isinstance(name, str) or name == "__main__":
        raise PipelineError(f"stage registry {registry!r} has no importable module name; "
                            "workers import it by name")
    try:
        importlib.import_module(name)
    except ImportError:
        raise PipelineError(f"stage registry {name!r} cannot be imported by name; workers "
                            "import it by name") from None
    return name
