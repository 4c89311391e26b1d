"""A database of one subject end to end: one calibration, the trials on its skeleton, on 1 and
2 workers; and the issue-12 figures of one trial (a whole run with `--skeleton`, `make demo`).

    .venv/bin/python bench/database.py [--trials N] [--workers 1 2] [--source FILE.c3d]
                                       [--skip-run-figures]

Every command is a `marionette` process (`python -m pipeline.cli`, from the checkout) on a
fresh cache, timed from process start to exit.

1. One trial (the source, CMU 01_01 by default) onto `toon`: `marionette calibrate` on it,
   then a whole `run` with `--skeleton` and `--set export.preview=false` on a cold cache,
   against its simulate stage's time (issue: <= 3x); the same with the stick preview on
   (the export's growth against the simulate stage, issue: <= 0.5x); and `marionette run
   --demo` cold (its pipeline time, run.lock.json's total; issue: <= 5 s).
2. The database: the source cut into N contiguous slices, named `01_sliceK.c3d` (one subject
   "01": the bundled data has one trial of subject 01, so its slices stand in for its trials),
   run by `marionette batch --subject '(\\d+)_slice\\d+'` (one calibration over the slices,
   then every slice on that skeleton; no preview, batch's default) on 1 and 2 workers:
   frames/s end to end per core, with the simulate stage's own frames/s beside it.

Timings on a shared machine are noisy: compare the figures of one run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
sys.path.insert(0, str(ROOT))

CLI = [sys.executable, "-m", "pipeline.cli"]


def marionette(*argv: str) -> float:
    """Run one `marionette` command; its wall clock [s], process start to exit."""
    t0 = time.perf_counter()
    done = subprocess.run([*CLI, *argv], cwd=ROOT, capture_output=True, text=True,
                          check=False)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"marionette {' '.join(argv)} failed ({done.returncode}):\n"
                         f"{done.stdout[-2000:]}\n{done.stderr[-3000:]}")
    return seconds


def lock_timings(out: Path) -> tuple[dict[str, float], float]:
    """Per stage seconds and the pipeline total of OUT/run.lock.json."""
    this_run = json.loads((out / "run.lock.json").read_text())["this_run"]
    return ({k: float(v["seconds"]) for k, v in this_run["stages"].items()},
            float(this_run["total_s"]))


def run_figures(source: Path, tmp: Path) -> None:
    cal = tmp / "cal"
    cal_s = marionette("calibrate", "--markers", str(source), "--out", str(cal),
                       "--cache", str(tmp / "cal-cache"))
    skeleton = cal / "actor_skeleton.json"
    print(f"marionette calibrate on {source.name}: {cal_s:.2f} s (gives --skeleton)")
    rows = []
    for label, extra in (("preview off", ["--set", "export.preview=false"]),
                         ("stick preview", [])):
        out = tmp / f"run-{label.split()[0]}"
        wall = marionette("run", "--markers", str(source), "--character", "toon",
                          "--skeleton", str(skeleton), "--out", str(out),
                          "--cache", str(tmp / f"run-cache-{label.split()[0]}"), *extra)
        stages, total = lock_timings(out)
        rows.append((label, wall, total, stages))
    print(f"whole run of {source.name} onto toon with --skeleton, cold cache "
          "(process start to exit):")
    print(f"  {'':<14}{'wall s':>8}{'pipeline s':>12}{'estimate':>10}{'simulate':>10}"
          f"{'export':>8}{'wall / simulate':>17}")
    for label, wall, total, st in rows:
        print(f"  {label:<14}{wall:>8.2f}{total:>12.2f}{st.get('estimate', 0):>10.2f}"
              f"{st.get('simulate', 0):>10.2f}{st.get('export', 0):>8.2f}"
              f"{wall / st['simulate']:>16.2f}x")
    (_, _, _, off), (_, _, _, on) = rows
    grow = on["export"] - off["export"]
    print(f"  the stick preview grows the export by {grow:.2f} s = "
          f"{grow / off['simulate']:.2f}x the simulate stage (issue: <= 0.5x)")
    demo_out = tmp / "demo"
    wall = marionette("run", "--demo", "--out", str(demo_out), "--cache", str(tmp / "demo-cache"))
    stages, total = lock_timings(demo_out)
    print(f"marionette run --demo, cold: pipeline {total:.2f} s (issue: <= 5 s), wall "
          f"{wall:.2f} s; " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))


def cut_slices(source: Path, folder: Path, n: int) -> list[Path]:
    from mocap.io.c3d import read_c3d, write_c3d

    trial = read_c3d(source)
    edges = [round(i * trial.n_frames / n) for i in range(n + 1)]
    paths = []
    for k in range(n):
        path = folder / f"01_slice{k + 1}.c3d"
        write_c3d(path, trial.frames(edges[k], edges[k + 1]))
        paths.append(path)
    return paths


def database(paths: list[Path], workers: int, tmp: Path) -> dict[str, Any]:
    out, cache = tmp / f"db-{workers}", tmp / f"db-cache-{workers}"
    wall = marionette("batch", "--markers", *map(str, paths), "--subject", r"(\d+)_slice\d+",
                      "--character", "toon", "--workers", str(workers), "--out", str(out),
                      "--cache", str(cache))
    doc = json.loads((out / "summary.json").read_text())
    rows = [r for r in doc["rows"] if r["status"] == "ok"]
    if len(rows) != len(paths):
        raise SystemExit(f"batch on {workers} workers: {len(paths) - len(rows)} trials failed")
    frames = sum(int(r["frames"]) for r in rows)
    simulate_s = sum(float(r["stages"]["simulate"]["seconds"]) for r in rows)
    estimate_s = sum(float(r["stages"]["estimate"]["seconds"]) for r in rows)
    cal_out = next((out / "subjects").iterdir())
    _, cal_s = lock_timings(cal_out)
    return {"workers": workers, "wall_s": wall, "frames": frames, "calibrate_s": cal_s,
            "simulate_s": simulate_s, "estimate_s": estimate_s}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="slices of the source (default 4)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--source", type=Path, default=SOURCE)
    parser.add_argument("--skip-run-figures", action="store_true",
                        help="only the database (section 2)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        if not args.skip_run_figures:
            run_figures(args.source, tmp)
        folder = tmp / "trials"
        folder.mkdir()
        paths = cut_slices(args.source, folder, args.trials)
        results = [database(paths, w, tmp) for w in args.workers]
    print(f"database: {args.trials} slices of {args.source.name} as the trials of subject 01 "
          "(the only CMU subject-01 trial bundled), one calibration, the rest on its skeleton; "
          "marionette batch --subject, no preview")
    print(f"  {'workers':>7}{'wall s':>9}{'calibrate s':>13}{'frames':>8}"
          f"{'end-to-end f/s/core':>21}{'trials only f/s/core':>22}{'simulate f/s':>14}")
    for r in results:
        per_core = r["frames"] / r["wall_s"] / r["workers"]
        trials_only = r["frames"] / max(r["wall_s"] - r["calibrate_s"], 1e-9) / r["workers"]
        print(f"  {r['workers']:>7}{r['wall_s']:>9.2f}{r['calibrate_s']:>13.2f}{r['frames']:>8}"
              f"{per_core:>21,.0f}{trials_only:>22,.0f}"
              f"{r['frames'] / r['simulate_s']:>14,.0f}")
    print("  (trials only: the wall clock less the calibration's pipeline time; simulate "
          "f/s: the trials' frames over their simulate stages' summed time, one core each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
