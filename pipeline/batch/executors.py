"""Where a batch's tasks run: a local pool of spawned processes, or a Dask cluster.

Both take the tasks and an `on_row(row)` callback called in this process as each trial
finishes; neither is a scheduler of our own. The tasks are `TrialTask`s (`run_trial`) or the
subjects' `CalibrateTask`s (`run_calibration`, `batch --subject`). A local worker that dies
breaks its pool: the unfinished trials are then rerun each in a process of its own, so only
the trial that kills its process fails (`WorkerDied`). On Dask the scheduler retries a task
whose worker died and gives up with `KilledWorker`, recorded as `WorkerDied` too.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, as_completed, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from mocap.errors import PipelineError
from pipeline._blas import THREAD_VARIABLES
from pipeline.batch.subjects import CalibrateTask, calibration_failed_row, run_calibration
from pipeline.batch.worker import WORKER_DIED, TrialTask, failed_row, run_trial

__all__ = [
    "WORKER_ENVIRON",
    "BatchDependencyError",
    "OnRow",
    "default_workers",
    "run_dask",
    "run_local",
]

log = logging.getLogger("pipeline.batch")

# The environment of local worker processes, as dask's nanny sets it for its workers
# (distributed.nanny.pre-spawn-environ): one thread per BLAS/OpenMP pool, since the processes
# are the parallelism. Values the user set win.
WORKER_ENVIRON: Mapping[str, str] = dict.fromkeys(THREAD_VARIABLES, "1")


class BatchDependencyError(PipelineError, ImportError):
    """The optional Dask packages that `--scheduler` needs are not installed."""


OnRow = Callable[[dict[str, Any]], None]
Task = TrialTask | CalibrateTask


def _work(task: Task) -> dict[str, Any]:
    """What a worker runs for a task (a top-level function: it is pickled by name)."""
    if isinstance(task, CalibrateTask):
        return run_calibration(task)
    return run_trial(task)


def _failed(task: Task, error_type: str, message: str) -> dict[str, Any]:
    if isinstance(task, CalibrateTask):
        return calibration_failed_row(task, error_type, message)
    return failed_row(task, error_type, message)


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


def run_local(tasks: Sequence[Task], workers: int, on_row: OnRow) -> None:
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


def _run_pool(tasks: Sequence[Task], workers: int, on_row: OnRow) -> None:
    ctx = _mp_context()
    lost: list[Task] = []
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        futures = {pool.submit(_work, t): t for t in tasks}
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                row = fut.result()
            except BrokenProcessPool:
                lost.append(task)
                continue
            except Exception as exc:  # e.g. the task could not be sent
                row = _failed(task, type(exc).__name__, str(exc))
            on_row(row)
    except BaseException:  # Ctrl-C (or a failure in on_row): stop now, not after the queue
        _stop(pool)
        raise
    pool.shutdown(wait=True)
    if lost:
        log.warning("a worker process died; rerunning %d unfinished trials one per process",
                    len(lost))
        _run_isolated(sorted(lost, key=lambda t: t.name), workers, ctx, on_row)


def _run_isolated(tasks: Sequence[Task], workers: int,
                  ctx: multiprocessing.context.BaseContext, on_row: OnRow) -> None:
    queue = deque(tasks)
    running: dict[Future[dict[str, Any]], tuple[Task, ProcessPoolExecutor]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                task = queue.popleft()
                pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx)
                running[pool.submit(_work, task)] = (task, pool)
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in done:
                task, pool = running.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool:
                    row = _failed(task, WORKER_DIED, "the worker process died while running "
                                     "this trial (a crash in native code, or killed for memory)")
                except Exception as exc:
                    row = _failed(task, type(exc).__name__, str(exc))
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


def run_dask(tasks: Sequence[Task], address: str, on_row: OnRow,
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


def _submit_all(client_type: Any, dask_as_completed: Any, tasks: Sequence[Task],
                address: str, on_row: OnRow, connect_timeout_s: float) -> None:
    try:
        client = client_type(address, timeout=connect_timeout_s, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise PipelineError(f"--scheduler {address}: cannot connect ({exc}); start one with "
                            "`dask scheduler` and workers with `dask worker "
                            f"{address}`") from None
    with client:
        batch_id = uuid.uuid4().hex[:8]
        futures = [client.submit(_work, t, key=f"marionette-{t.name}-{batch_id}",
                                 pure=False) for t in tasks]
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        try:
            for fut in dask_as_completed(futures, loop=client.loop):
                task = by_key[fut.key]
                try:
                    row = fut.result()
                except Exception as exc:  # KilledWorker (it died), a lost scheduler, ...
                    kind = type(exc).__name__
                    row = _failed(task, WORKER_DIED if kind == "KilledWorker" else kind,
                                     str(exc) or kind)
                fut.release()
                on_row(row)
        except BaseException:
            client.cancel(futures)
            raise
