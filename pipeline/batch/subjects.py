"""`marionette batch --subject REGEX`: the trials' subjects and one calibration per subject.

The subject of a trial is the first group of REGEX searched in its file name (`(\\d+)_\\d+`
gives "01" for CMU's `01_01.c3d`; `HDM_([a-z]+)_` gives "bd" for HDM05's `HDM_bd_01-01_01_120.c3d`).
Every file must match: a file that does not is an error that lists the files and names the fix
(nothing runs then), so no trial silently goes without its subject's skeleton.

Each subject is calibrated once, over all its trials, by `run_calibration(CalibrateTask)`: the
cached `marionette calibrate` stages (`pipeline.setup.calibrate_stages`) into
`DIR/subjects/<subject>/`, which then holds `actor_skeleton.json`, `report.json` and
`run.lock.json`. The subject's trials run with that skeleton (`--skeleton` semantics: the
estimate runs pass one only). `--static` may contain `{subject}`; it is the calibration's
static trial.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap.errors import MarionetteError, PipelineError, format_choices
from pipeline import setup
from pipeline._blas import pin_blas_threads
from pipeline.batch.worker import (
    FAILED,
    NOT_RUN,
    OK,
    SUBJECTS_DIR,
    _error,
    _plain_config,
    _tracking,
    _worker_id,
    content_hash,
    split_force,
)
from pipeline.cache import jsonable, resolve_cache_dir
from pipeline.engine import _check_force
from pipeline.engine import run as run_pipeline
from pipeline.summary import headline_columns, headlines

__all__ = [
    "SKELETON_NAME",
    "SUBJECTS_DIR",
    "CalibrateTask",
    "calibration_base_row",
    "calibration_failed_row",
    "make_calibrations",
    "run_calibration",
    "subjects_of",
]

SKELETON_NAME = "actor_skeleton.json"
SUBJECT_PLACEHOLDER = "{subject}"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


@dataclass(frozen=True)
class CalibrateTask:
    """Everything a worker needs to calibrate one subject; plain, picklable values only.

    Attributes:
        name: `subject-<subject>` (the task's name on a cluster).
        subject: the subject (the regex's first group, made safe for a folder name).
        markers: the subject's marker files (absolute).
        out_dir: `DIR/subjects/<subject>` (absolute).
        cache_dir, registry, config, marker_set, units, up: as for a `TrialTask`.
        static: the subject's static trial ({subject} already filled in), or None.
        force: the calibrate stages to recompute.
    """

    name: str
    subject: str
    markers: tuple[str, ...]
    out_dir: str
    cache_dir: str
    registry: str = setup.REGISTRY
    config: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    marker_set: str | None = None
    units: str | None = None
    up: str | None = None
    static: str | None = None
    force: tuple[str, ...] = ()

    @property
    def skeleton(self) -> str:
        """Where the calibration writes the subject's skeleton."""
        return str(Path(self.out_dir) / SKELETON_NAME)


def subjects_of(paths: Sequence[str | Path], regex: str) -> dict[Path, str]:
    """Each file's subject: the first group of `regex` searched in its file name.

    Raises:
        PipelineError: a bad regex, one without a group, or files it does not match (listed).
    """
    try:
        pattern = re.compile(regex)
    except re.error as exc:
        raise PipelineError(f"--subject {regex!r}: not a regular expression ({exc})") from None
    if pattern.groups < 1:
        raise PipelineError(f"--subject {regex!r} has no group: its first group is the "
                            r"subject, e.g. '(\d+)_\d+' (CMU) or 'HDM_([a-z]+)_' (HDM05)")
    out: dict[Path, str] = {}
    unmatched = []
    for p in paths:
        path = Path(p)
        m = pattern.search(path.name)
        if m is None or not m.group(1):
            unmatched.append(path.name)
        else:
            out[path] = m.group(1)
    if unmatched:
        what = "matches none of the files" if not out else \
            f"does not match {len(unmatched)} of the {len(paths)} files"
        raise PipelineError(
            f"--subject {regex!r} {what} (searched in each file name; its first group is the "
            f"subject): {format_choices(unmatched)}; fix the regex, or leave those files out "
            "of --markers")
    return out


def _folder(subject: str) -> str:
    return _UNSAFE.sub("_", subject)


def make_calibrations(paths: Sequence[str | Path], out_dir: str | Path, *, subject: str,
                      static: str | None = None, registry: str = setup.REGISTRY,
                      config: Mapping[str, Any] | None = None,
                      cache_dir: str | Path | None = None, marker_set: str | None = None,
                      units: str | None = None, up: str | None = None,
                      force: Sequence[str] = ()) -> list[CalibrateTask]:
    """One CalibrateTask per subject (its trials in path order), checking the options once.

    Args:
        paths: the marker files (`find_trials`).
        out_dir: DIR; subject S is calibrated into `DIR/subjects/S/`.
        subject: the regex (see `subjects_of`).
        static: the static trial; `{subject}` in it is replaced by each subject.
        registry, config, cache_dir, marker_set, units, up: as for `make_tasks`.
        force: as for `marionette batch` (only the calibrate stages' names and "all" apply).

    Raises:
        PipelineError: see `subjects_of`; a subject's static file is missing; the registry
            cannot calibrate; a bad option.
    """
    by_path = subjects_of(paths, subject)
    module = setup.load_registry(registry)
    cal_stages = setup.calibrate_stages(module)
    run_names = [s.name for s in setup.registry_stages(module)]
    _, cal_force = split_force(force, run_names, [s.name for s in cal_stages])
    _check_force(cal_stages, cal_force)
    plain = _plain_config(config)
    setup.load_run_config(plain, (), setup.config_stages(module))
    groups: dict[str, list[Path]] = {}
    for path, name in by_path.items():
        groups.setdefault(name, []).append(Path(path).absolute())
    folders: dict[str, str] = {}
    for name in groups:
        other = folders.setdefault(_folder(name).casefold(), name)
        if other != name:
            raise PipelineError(f"--subject: subjects {other!r} and {name!r} would share the "
                                f"folder {SUBJECTS_DIR}/{_folder(name)}")
    root = Path(out_dir).absolute()
    cache = str(resolve_cache_dir(cache_dir))
    tasks = []
    for name in sorted(groups):
        files = sorted(groups[name], key=str)
        path_static = None
        if static is not None:
            path_static = static.replace(SUBJECT_PLACEHOLDER, name)
            if not Path(path_static).is_file():
                raise PipelineError(f"--static {static!r} for subject {name!r}: {path_static}: "
                                    "no such file")
            path_static = str(Path(path_static).absolute())
        # The marker set (and the static file's form) fail here, once.
        setup.calibrate_inputs(files, marker_set=marker_set, units=units, up=up,
                               registry=module, static=path_static)
        tasks.append(CalibrateTask(
            name=f"subject-{_folder(name)}", subject=name, markers=tuple(str(f) for f in files),
            out_dir=str(root / SUBJECTS_DIR / _folder(name)), cache_dir=cache,
            registry=registry, config=plain, marker_set=marker_set, units=units, up=up,
            static=path_static, force=cal_force))
    return tasks


def calibration_base_row(task: CalibrateTask) -> dict[str, Any]:
    """The row of a calibration that has not run (yet)."""
    return {"subject": task.subject, "files": list(task.markers), "out": task.out_dir,
            "skeleton": task.skeleton, "static": task.static, "status": NOT_RUN,
            "seconds": None, "executed": [], "stages": {}, "headline": {}, "error": None,
            "worker": None}


def calibration_failed_row(task: CalibrateTask, error_type: str, message: str,
                           stage: str | None = None) -> dict[str, Any]:
    """The row of a calibration whose worker never returned one."""
    row = calibration_base_row(task)
    row.update(status=FAILED, error={"stage": stage, "type": error_type, "message": message,
                                     "traceback": None})
    return row


def run_calibration(task: CalibrateTask) -> dict[str, Any]:
    """Calibrate one subject (in a worker) and describe the outcome as a JSON-able row.

    Never raises for a failing calibration (as `run_trial`).

    Returns:
        {"subject", "files", "out", "skeleton" (the file its trials use), "static", "status",
        "seconds", "executed" (stages computed), "stages": {name: {"seconds", "cache_hit",
        "key", "output_hash", "content_hash"}}, "headline", "error", "worker"}.
    """
    row = calibration_base_row(task)
    row["worker"] = _worker_id()
    current: dict[str, str | None] = {"stage": None}
    t0 = time.perf_counter()
    pin_blas_threads()
    stages: tuple[Any, ...] = ()
    try:
        registry = setup.load_registry(task.registry)
        config = setup.load_run_config(task.config, (), setup.config_stages(registry))
        inputs = setup.calibrate_inputs(list(task.markers), marker_set=task.marker_set,
                                        units=task.units, up=task.up, registry=registry,
                                        static=task.static)
        stages = setup.calibrate_stages(registry, inputs)
        result = run_pipeline(inputs, config, out_dir=task.out_dir, stages=stages,
                              cache_dir=task.cache_dir, force=task.force,
                              progress=lambda name: _tracking(current, name))
    except (Exception, SystemExit) as exc:
        row.update(status=FAILED, seconds=time.perf_counter() - t0,
                   error=_error(current["stage"], exc, not isinstance(exc, MarionetteError)))
        return jsonable(row, f"subject {task.subject}")
    reports = {s.name: dict(s.report) for s in result.stages}
    row.update(status=OK, seconds=time.perf_counter() - t0, executed=list(result.executed),
               stages={s.name: {"seconds": s.seconds, "cache_hit": s.cache_hit, "key": s.key,
                                "output_hash": s.output_hash,
                                "content_hash": content_hash(task.cache_dir, s.name, s.key)}
                       for s in result.stages},
               headline=headline_columns(headlines(stages, reports, all_stages=True)))
    return jsonable(row, f"subject {task.subject}")
