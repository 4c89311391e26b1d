"""Throughput of `marionette batch`: trials/min and frames/s at 1 and 2 workers, on the local
process pool and on a Dask LocalCluster, the speedup of 2 workers over 1, and the cost of a
re-run that finds everything in the cache.

Run: .venv/bin/python bench/batch.py [--clips 8] [--clip-s 2.0] [--workers 1 2] [--stand-in]

The trials are short clips cut from examples/data/cmu/01_01.c3d (mocap.io.c3d.read_c3d, then
write_c3d into a temporary folder); each configuration starts with a fresh, empty cache, so
every trial is computed. The stages are whatever `pipeline.stages.STAGES` is when this runs.
When that module is missing or cannot be imported yet, the bench falls back to the stand-in
stages of tests/stand_in_stages.py (on one number per frame of each clip) and says so: those
do almost no work, so by default they sleep --stand-in-sleep-s in their first stage, and the
figures then measure the batch machinery (spawning, scheduling, the shared cache), not the
real pipeline. Wall times include starting the pool's processes (and, for both backends, each
worker importing the stages), not starting the LocalCluster (printed apart).
Timings on a shared machine are noisy; compare the ratios of one run, not absolute times.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline import batch  # noqa: E402


def load_registry(force_stand_in: bool) -> tuple[ModuleType, str | None]:
    """(registry, why the stand-ins are used or None)."""
    if not force_stand_in:
        try:
            return importlib.import_module("pipeline.stages"), None
        except Exception as exc:  # missing, or half-written while the stages are being built
            why = f"pipeline.stages cannot be imported ({type(exc).__name__}: {exc})"
    else:
        why = "--stand-in was given"
    sys.path.insert(0, str(ROOT / "tests"))  # spawned workers inherit sys.path
    return importlib.import_module("stand_in_stages"), why


def cut_clips(folder: Path, n: int, clip_s: float, stand_in: bool) -> tuple[list[Path], int]:
    """n clips of clip_s seconds from SOURCE, spread evenly over it; (paths, frames per clip)."""
    from mocap.io.c3d import read_c3d, write_c3d

    trial = read_c3d(SOURCE)
    frames = int(round(clip_s * trial.rate_hz))
    if frames > trial.n_frames:
        raise SystemExit(f"--clip-s {clip_s}: {SOURCE.name} has only {trial.duration_s:.1f} s")
    starts = np.linspace(0, trial.n_frames - frames, n).round().astype(int)
    paths = []
    for i, start in enumerate(starts):
        clip = trial.frames(int(start), int(start) + frames)
        if stand_in:  # the stand-ins read one number per line: the mean marker height
            path = folder / f"clip_{i:02d}.txt"
            heights = np.nan_to_num(np.nanmean(clip.positions_m[:, :, 2], axis=1))
            path.write_text("".join(f"{float(h)!r}\n" for h in heights))
        else:
            path = folder / f"clip_{i:02d}.c3d"
            write_c3d(path, clip)
        paths.append(path)
    return paths, frames


def one_config(backend: str, workers: int, clips: list[Path], registry: ModuleType,
               tmp: Path, args: argparse.Namespace) -> dict[str, Any]:
    tag = f"{backend}-{workers}"
    out, cache = tmp / f"out-{tag}", tmp / f"cache-{tag}"
    tasks = batch.make_tasks(clips, out, registry=batch.registry_name(registry),
                             cache_dir=cache, marker_set=args.marker_set,
                             character=args.character)
    row: dict[str, Any] = {"backend": backend, "workers": workers}
    if backend == "pool":
        result = batch.run_batch(tasks, out, workers=workers, progress=False)
        again = batch.run_batch(tasks, out, workers=workers, progress=False)
    else:
        from dask.distributed import LocalCluster

        t0 = time.perf_counter()
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          silence_logs=logging.ERROR, dashboard_address=":0") as cluster:
            row["cluster_start_s"] = time.perf_counter() - t0
            result = batch.run_batch(tasks, out, scheduler=cluster.scheduler_address,
                                     progress=False)
            again = batch.run_batch(tasks, out, scheduler=cluster.scheduler_address,
                                    progress=False)
    failed = [f"{r['trial']}: {(r.get('error') or {}).get('message')}" for r in result.failed]
    row.update(wall_s=result.wall_s, trials_per_min=result.trials_per_min,
               frames_per_s=result.frames_per_s, failed=failed,
               rerun_wall_s=again.wall_s,
               rerun_executed=sum(len(r["executed"]) for r in again.rows),
               hashes={r["trial"]: tuple(sorted((s, v["content_hash"])
                                                for s, v in r["stages"].items()))
                       for r in result.rows})
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clips", type=int, default=8, help="number of clips (default 8)")
    parser.add_argument("--clip-s", type=float, default=2.0, help="clip length [s] (default 2)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                        help="worker counts to compare (default: 1 2)")
    parser.add_argument("--backends", nargs="+", default=["pool", "dask"],
                        choices=["pool", "dask"], help="default: pool dask")
    parser.add_argument("--marker-set", default=None, help="marker set (default: cmu)")
    parser.add_argument("--character", default=None,
                        help="character (default: the registry's DEFAULT_CHARACTER)")
    parser.add_argument("--stand-in", action="store_true",
                        help="use the stand-in stages even if the real ones import")
    parser.add_argument("--stand-in-sleep-s", type=float, default=1.0,
                        help="with the stand-ins: seconds their first stage sleeps, standing "
                             "in for work (default 1; 0 measures the bare overhead)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if "dask" in args.backends:  # importing distributed sets its loggers to INFO: undo that
        import distributed  # noqa: F401

        logging.getLogger("distributed").setLevel(logging.ERROR)

    registry, why = load_registry(args.stand_in)
    stand_in = why is not None
    if stand_in:
        print(f"STAND-IN STAGES: {why}; using tests/stand_in_stages.py instead.")
        if args.stand_in_sleep_s > 0:
            # Spawned pool processes and LocalCluster workers inherit the environment.
            os.environ["STAND_IN_SLEEP"] = f"scale:{args.stand_in_sleep_s}"
            print(f"  Their first stage sleeps {args.stand_in_sleep_s} s per trial (not "
                  "CPU-bound): the figures measure the batch machinery, not the pipeline.")
        else:
            print("  No sleep: the figures measure the per-trial overhead of the machinery.")
    else:
        print(f"real stages: {', '.join(s.name for s in registry.STAGES)}")
    print(f"cores available: {batch.default_workers()}")

    with tempfile.TemporaryDirectory(prefix="marionette-bench-batch-") as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "clips").mkdir()
        clips, frames = cut_clips(tmp / "clips", args.clips, args.clip_s, stand_in)
        print(f"{len(clips)} clips of {args.clip_s:g} s ({frames} frames each) cut from "
              f"{SOURCE.relative_to(ROOT)}; a fresh cache per configuration\n")
        rows = []
        for backend in args.backends:
            for workers in args.workers:
                rows.append(one_config(backend, workers, clips, registry, tmp, args))
                r = rows[-1]
                print(f"  done: {backend} x{workers} in {r['wall_s']:.1f} s", file=sys.stderr)

    names = {"pool": "local pool", "dask": "LocalCluster"}
    print(f"{'backend':<13} {'workers':>7} {'wall_s':>8} {'trials/min':>11} {'frames/s':>9} "
          f"{'speedup':>8} {'re-run_s':>9} {'failed':>6}")
    for r in rows:
        base = next(b for b in rows if b["backend"] == r["backend"])
        speedup = base["wall_s"] / r["wall_s"]
        print(f"{names[r['backend']]:<13} {r['workers']:>7} {r['wall_s']:>8.2f} "
              f"{r['trials_per_min']:>11.1f} {r['frames_per_s']:>9.0f} {speedup:>7.2f}x "
              f"{r['rerun_wall_s']:>9.2f} {len(r['failed']):>6}")
    print(f"(speedup: wall time of the first worker count of that backend, "
          f"{args.workers[0]}, over this one; re-run: the same batch again, all cached)")
    for r in rows:
        if "cluster_start_s" in r:
            print(f"LocalCluster x{r['workers']} started in {r['cluster_start_s']:.1f} s "
                  "(not in wall_s)")
        for f in r["failed"]:
            print(f"FAILED ({names[r['backend']]} x{r['workers']}): {f}")
    executed = sum(r["rerun_executed"] for r in rows)
    print(f"stages executed by the re-runs: {executed} (0 expected)")
    same = all(r["hashes"] == rows[0]["hashes"] for r in rows)
    print(f"results (artifact and file hashes) identical across the {len(rows)} configurations: "
          f"{'yes' if same else 'NO'}")
    return 0 if same and executed == 0 and not any(r["failed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
