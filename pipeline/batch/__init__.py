"""`marionette batch`: one pipeline run per trial, in local processes or on a Dask cluster.

Every trial is one task: `run_trial(TrialTask) -> row`, a top-level function taking a small
picklable description (paths, strings, plain config dicts) and returning a small JSON-able row.
The worker builds its own run inputs and stage list (`pipeline.setup`, from the registry
module named in the task), runs the cached engine into `DIR/<trial>/` and catches whatever goes
wrong, so one bad trial never stops the batch. The tasks go either to a
`concurrent.futures.ProcessPoolExecutor` (spawned processes) or, with a scheduler address, to
a `dask.distributed` cluster; there is no scheduler of our own.

All workers share one content-addressed cache (per-key flock and atomic renames make that
safe), so a re-run executes no stage for the trials that finished and an interrupted batch
resumes where it stopped. Results are the engine's: bit-identical to running a trial alone.

The batch ends by writing `DIR/summary.csv` and `DIR/summary.json` (atomically; also every
`SUMMARY_EVERY_S` while it runs): one row per trial with its status, frames, each stage's
time, the stages' headline figures (`simulate.marker_error_mean_mm`, see `pipeline.summary`)
and every numeric scalar of the reports under dotted names (`simulate.marker_error_mm.max`).

One module per idea:

- `naming`: finding the trials and naming their folders (`find_trials`, `trial_names`);
- `worker`: the task and the row a worker returns (`TrialTask`, `make_tasks`, `run_trial`);
- `subjects`: `--subject`, the trials' subjects and one calibration per subject
  (`subjects_of`, `CalibrateTask`, `make_calibrations`, `run_calibration`), run before the
  trials, which then use the subject's skeleton;
- `executors`: the local pool and the Dask cluster (`default_workers`);
- `summary`: the outcome, its files and what the command prints (`BatchResult`,
  `write_summary`, `format_result`, `exit_status`);
- `run`: `run_batch`, which ties them together;

and the progress line over trials is `pipeline.progress.TrialProgress`, the one progress
display that `marionette run` uses too.
"""

from pipeline.batch.executors import (
    WORKER_ENVIRON,
    BatchDependencyError,
    default_workers,
)
from pipeline.batch.naming import find_trials, trial_names
from pipeline.batch.run import SUMMARY_EVERY_S, run_batch
from pipeline.batch.subjects import (
    CalibrateTask,
    make_calibrations,
    run_calibration,
    subjects_of,
)
from pipeline.batch.summary import (
    EXIT_TRIALS_FAILED,
    BatchResult,
    exit_status,
    format_result,
    summary_csv_text,
    write_summary,
)
from pipeline.batch.worker import (
    WORKER_DIED,
    TrialTask,
    content_hash,
    failed_row,
    flatten_report,
    make_tasks,
    run_trial,
)
from pipeline.progress import TrialProgress
from pipeline.setup import registry_name

__all__ = [
    "EXIT_TRIALS_FAILED",
    "SUMMARY_EVERY_S",
    "WORKER_DIED",
    "WORKER_ENVIRON",
    "BatchDependencyError",
    "BatchResult",
    "CalibrateTask",
    "TrialProgress",
    "TrialTask",
    "content_hash",
    "default_workers",
    "exit_status",
    "failed_row",
    "find_trials",
    "flatten_report",
    "format_result",
    "make_calibrations",
    "make_tasks",
    "registry_name",
    "run_batch",
    "run_calibration",
    "run_trial",
    "subjects_of",
    "summary_csv_text",
    "trial_names",
    "write_summary",
]
