"""`run_batch`: every task of a batch, on the local pool or a Dask cluster, with a progress
line, and the summary written while it runs and at the end. With the subjects' calibrations
(`batch --subject`), those run first (all of them at once, on the same pool or cluster), then
the trials; a trial whose subject's calibration failed fails without running."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from mocap.errors import PipelineError
from pipeline.batch.executors import default_workers, run_dask, run_local
from pipeline.batch.subjects import CalibrateTask, calibration_base_row
from pipeline.batch.summary import BatchResult, write_summary
from pipeline.batch.worker import OK, TrialTask, base_row, failed_row
from pipeline.progress import TrialProgress

__all__ = ["SUMMARY_EVERY_S", "SUMMARY_SLOWDOWN", "run_batch"]

# While a batch runs, the summary is rewritten at most this often [s] (and once at the end),
# and never more often than SUMMARY_SLOWDOWN times the last write's duration, so that writing
# a large summary takes at most ~1/SUMMARY_SLOWDOWN of the batch's time.
SUMMARY_EVERY_S = 30.0
SUMMARY_SLOWDOWN = 10.0


def run_batch(tasks: Sequence[TrialTask], out_dir: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, progress: bool | None = None,
              stream: TextIO | None = None, connect_timeout_s: float = 10.0,
              calibrations: Sequence[CalibrateTask] = ()) -> BatchResult:
    """Run every task, locally or on a Dask cluster, and write DIR/summary.csv and .json.

    Args:
        tasks: from `make_tasks`.
        calibrations: the subjects' calibrations (`make_calibrations`), run before the
            trials; the summary holds their rows under "calibrations".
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
    n_workers = None if scheduler else min(workers or default_workers(),
                                           max(len(tasks), len(calibrations), 1))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    cal_rows: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    next_write = [t0 + SUMMARY_EVERY_S]

    def snapshot() -> list[dict[str, Any]]:
        return [rows.get(t.name) or base_row(t) for t in sorted(tasks, key=lambda t: t.name)]

    def meta() -> dict[str, Any]:
        info: dict[str, Any] = {"wall_s": time.perf_counter() - t0, "workers": n_workers,
                                "scheduler": scheduler,
                                "cache_dir": tasks[0].cache_dir if tasks else None}
        if calibrations:
            info["calibrations"] = [cal_rows.get(c.subject) or calibration_base_row(c)
                                    for c in calibrations]
        return info

    def execute(todo: Sequence[Any], on_row: Any) -> None:
        if scheduler is not None:
            run_dask(todo, scheduler, on_row, connect_timeout_s)
        elif todo:
            assert n_workers is not None
            run_local(todo, n_workers, on_row)

    with TrialProgress(len(tasks) + len(calibrations), stream, progress) as bar:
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

        def on_calibration(row: dict[str, Any]) -> None:
            cal_rows[row["subject"]] = row
            bar.advance(row)

        try:
            execute(calibrations, on_calibration)
            todo = []
            for t in tasks:
                cal = cal_rows.get(t.subject) if t.subject is not None else None
                if cal is not None and cal["status"] != OK:
                    err = cal.get("error") or {}
                    on_row(failed_row(t, "CalibrationFailed",
                                      f"the calibration of subject {t.subject!r} failed "
                                      f"({err.get('type')}: {err.get('message')}); see "
                                      f"{cal['out']}", stage="calibrate"))
                else:
                    todo.append(t)
            execute(todo, on_row)
        except BaseException:
            with contextlib.suppress(Exception):
                write_summary(out, snapshot(), meta())
            raise
    final = snapshot()
    info = meta()
    csv_path, json_path = write_summary(out, final, info)
    return BatchResult(tuple(final), csv_path, json_path, info["wall_s"], n_workers, scheduler,
                       tuple(info.get("calibrations", ())))
