"""What a batch worker runs: `run_trial(TrialTask) -> row`, and the rows themselves.

A task is a small picklable description of one trial (paths, strings, plain config dicts); the
worker builds its own run inputs and stage list through `pipeline.setup` (from the registry
module named in the task), runs the cached engine into `DIR/<trial>/` and catches whatever
goes wrong, so one bad trial never stops the batch. The row it returns is small and JSON-able:
status, frames, each stage's time and hashes, the stages' headline figures
(`pipeline.summary`) and every numeric scalar of the reports under dotted names.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import socket
import time
import traceback
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap.errors import MarionetteError, PipelineError
from mocap.report import number
from pipeline import setup
from pipeline._blas import pin_blas_threads
from pipeline.batch.naming import trial_names
from pipeline.cache import META_NAME, Cache, jsonable, output_hash, resolve_cache_dir
from pipeline.config import config_to_dict
from pipeline.engine import RunInput, StageDef, _check_force, _select
from pipeline.engine import run as run_pipeline
from pipeline.summary import headline_columns, headlines

__all__ = [
    "FAILED",
    "NOT_RUN",
    "OK",
    "SUBJECTS_DIR",
    "WORKER_DIED",
    "TrialTask",
    "base_row",
    "content_hash",
    "failed_row",
    "flatten_report",
    "make_tasks",
    "run_trial",
    "split_force",
]

# Row status values.
OK, FAILED, NOT_RUN = "ok", "failed", "not_run"
# The worker process that ran the trial died (a crash in native code, killed for memory).
WORKER_DIED = "WorkerDied"
# The reports that state the trial's frame count (`n_frames`), used when the trial itself was
# not loaded (every stage came from the cache): SimulateReport and RetargetReport.
FRAME_REPORTS = ("simulate", "retarget")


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
        skeleton, static: as `--skeleton` and `--static` of `marionette run` (absolute).
        subject: the trial's subject (`batch --subject`), whose calibration wrote `skeleton`.
    """

    name: str
    markers: str
    out_dir: str
    cache_dir: str
    registry: str = setup.REGISTRY
    config: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    marker_set: str | None = None
    character: str | None = None
    units: str | None = None
    up: str | None = None
    until: str | None = None
    force: tuple[str, ...] = ()
    skeleton: str | None = None
    static: str | None = None
    subject: str | None = None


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
               registry: str = setup.REGISTRY, stages: Sequence[StageDef] | None = None,
               config: Mapping[str, Any] | None = None, cache_dir: str | Path | None = None,
               marker_set: str | None = None, character: str | None = None,
               units: str | None = None, up: str | None = None, until: str | None = None,
               force: Sequence[str] = (), skeleton: str | Path | None = None,
               static: str | Path | None = None, calibrations: Sequence[Any] = ()
               ) -> list[TrialTask]:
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
        marker_set, character, units, up, until, force, skeleton, static: as for
            `marionette run` (the same for every trial).
        calibrations: the subjects' `CalibrateTask`s (`make_calibrations`, `batch
            --subject`): each trial runs with its subject's skeleton; `force` names of the
            calibrate stages are theirs.

    Raises:
        PipelineError, ConfigError, MarkerSetError: a bad option (nothing is run then).
    """
    if not paths:
        raise PipelineError("no marker files to run")
    module = setup.load_registry(registry)
    all_stages = tuple(stages) if stages is not None else setup.registry_stages(module)
    _select(all_stages, until)
    if calibrations:
        calibrate_names = [s.name for s in setup.calibrate_stages(module)]
        force, _ = split_force(force, [s.name for s in all_stages], calibrate_names)
    _check_force(all_stages, force)
    plain = _plain_config(config)
    config_stages = setup.config_stages(module) if calibrations else all_stages
    setup.load_run_config(plain, (), config_stages)  # unknown sections and bad values fail
    # Marker set, character, skeleton and static are the same for every trial: a bad one
    # fails here, once (and so does a registry whose stages read no --skeleton/--static).
    checked = setup.run_inputs(paths[0], marker_set=marker_set, character=character,
                               units=units, up=up, registry=module, skeleton=skeleton,
                               static=static)
    if calibrations:
        checked.append(RunInput("skeleton", lambda: None))
    setup.registry_stages(module, checked)
    subject_of = {Path(m): c for c in calibrations for m in c.markers}
    root = Path(out_dir).absolute()
    cache = str(resolve_cache_dir(cache_dir))
    names = trial_names(paths)
    if calibrations and SUBJECTS_DIR.casefold() in {n.casefold() for n in names}:
        raise PipelineError(f"a trial is named {SUBJECTS_DIR!r}, the folder of the "
                            "subjects' calibrations: rename its file")
    tasks = []
    for p, name in zip(paths, names, strict=True):
        cal = subject_of.get(Path(p).absolute())
        if calibrations and cal is None:
            raise PipelineError(f"{p}: no subject's calibration includes it")
        tasks.append(TrialTask(
            name=name, markers=str(Path(p).absolute()), out_dir=str(root / name),
            cache_dir=cache, registry=registry, config=plain, marker_set=marker_set,
            character=character, units=units, up=up, until=until, force=tuple(force),
            skeleton=cal.skeleton if cal is not None else
            (str(Path(skeleton).absolute()) if skeleton is not None else None),
            static=str(Path(static).absolute()) if static is not None else None,
            subject=cal.subject if cal is not None else None))
    return tasks


# The folder of `batch --subject`'s calibrations: DIR/subjects/<subject>/.
SUBJECTS_DIR = "subjects"


def split_force(force: Sequence[str], run_names: Sequence[str], calibrate_names: Sequence[str]
                ) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """`--force` of a batch with --subject, split into the run's and the calibration's stages
    ("all" goes to both).

    Raises:
        PipelineError: a name that is neither.
    """
    known = set(run_names) | set(calibrate_names)
    unknown = sorted(set(force) - known - {"all"})
    if unknown:
        raise PipelineError(f"--force {unknown[0]!r}: no such stage; stages: "
                            f"{', '.join([*run_names, *calibrate_names])} (or 'all')")
    return (tuple(f for f in force if f == "all" or f in run_names),
            tuple(f for f in force if f == "all" or f in calibrate_names))


def _frames_of(trial: Any) -> int | None:
    n = getattr(trial, "n_frames", None)
    if isinstance(n, int):
        return n
    shape = getattr(getattr(trial, "positions_m", trial), "shape", None)
    if shape:
        return int(shape[0])
    return None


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
            elif number(report, key) is not None:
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
    """The engine's `output_hash` of a cache entry (its artifact and exported files only),
    read back from the entry itself; None when the entry cannot be read."""
    try:
        meta = json.loads((Cache(cache_dir).entry_dir(stage, key) / META_NAME).read_text())
        if "artifact_sha256" not in meta:
            return None
        return output_hash(meta)
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _error(stage: str | None, exc: BaseException, with_traceback: bool) -> dict[str, Any]:
    return {"stage": stage, "type": type(exc).__name__, "message": str(exc) or repr(exc),
            "traceback": traceback.format_exc() if with_traceback else None}


def base_row(task: TrialTask) -> dict[str, Any]:
    """The row of a trial that has not run (yet)."""
    return {"trial": task.name, "file": task.markers, "out": task.out_dir,
            "subject": task.subject, "status": NOT_RUN,
            "frames": None, "seconds": None, "executed": [], "stages": {},
            "headline": {}, "reports": {}, "error": None,
            "worker": None}


def failed_row(task: TrialTask, error_type: str, message: str,
               stage: str | None = None) -> dict[str, Any]:
    """The row of a trial whose worker never returned one (it died, or the task was lost)."""
    row = base_row(task)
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
        "headline": {"<stage>.<figure>": value or None} (every figure of every stage with a
        headline, `pipeline.summary.headline_columns`), "reports": {dotted name: scalar}
        (`flatten_report`), "error", "worker" (host:pid)}.
    """
    row = base_row(task)
    row["worker"] = _worker_id()
    current: dict[str, str | None] = {"stage": None}
    loaded: dict[str, Any] = {}
    t0 = time.perf_counter()
    pin_blas_threads()  # whatever this worker imported before (a Dask worker: numpy)
    stages: tuple[StageDef, ...] = ()
    try:
        registry = setup.load_registry(task.registry)
        stages = setup.registry_stages(registry)
        config = setup.load_run_config(
            task.config, (), setup.config_stages(registry) if task.subject else stages)
        inputs = setup.run_inputs(task.markers, marker_set=task.marker_set,
                                  character=task.character, units=task.units, up=task.up,
                                  registry=registry, skeleton=task.skeleton,
                                  static=task.static)
        stages = setup.registry_stages(registry, inputs)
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
        row["headline"] = headline_columns(headlines(stages, {}, all_stages=True))
        return jsonable(row, f"trial {task.name}")
    reports = {s.name: dict(s.report) for s in result.stages}
    frames = _frames_of(loaded["trial"]) if "trial" in loaded else None
    for stage in FRAME_REPORTS:
        if frames is None:
            n = number(reports.get(stage), "n_frames")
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
               headline=headline_columns(headlines(stages, reports, all_stages=True)),
               reports=flat)
    return jsonable(row, f"trial {task.name}")
