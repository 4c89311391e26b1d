"""Benchmark of subject calibration and reuse (issue 10 item 4), on one core.

1. `estimate.calibrate` over three trials of one subject: a subject of
   `../shared/data/cmu_mocap` with three or more trials when there is one, else three slices
   (thirds) of the bundled CMU 01_01. Target: <= 10 s. The time is the first call in the
   process (what `marionette calibrate` pays, CasADi's function build included), the trials
   already read.
2. The first 240 frames of 01_01 with the skeleton of a full-trial run given (`--skeleton`:
   pass one only) against a fresh fit of the same frames, as a ratio of the estimate's time
   (each the fastest of `REPEATS` runs, after a warm-up, so both find CasADi's functions
   built). Target: <= 40 %.

Run: `.venv/bin/python bench/calibrate.py`. Timings on a shared machine drift; the ratio
measured in one run is the figure to quote.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

# One core: BLAS threads off before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]

import time  # noqa: E402

import estimate  # noqa: E402
import mocap  # noqa: E402
from mocap.io.trial import read_trial  # noqa: E402

CMU_TRIAL = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
SHARED_CMU = ROOT.parent / "shared" / "data" / "cmu_mocap"
CMU_SUBJECT = re.compile(r"(\d+)_\d+")
TRIALS = 3
FIRST_FRAMES = 240
REPEATS = 3
CALIBRATE_TARGET_S = 10.0  # issue 10
RATIO_TARGET = 0.40  # issue 10


def _subject_trials() -> tuple[str, list[mocap.MarkerTrial]]:
    """Three trials of one subject: real ones when the shared folder has them, else slices."""
    if SHARED_CMU.is_dir():
        by_subject: dict[str, list[Path]] = {}
        for path in sorted(SHARED_CMU.glob("*.c3d")):
            m = CMU_SUBJECT.search(path.name)
            if m:
                by_subject.setdefault(m.group(1), []).append(path)
        for subject, paths in sorted(by_subject.items()):
            if len(paths) >= TRIALS:
                return (f"CMU subject {subject}: {', '.join(p.name for p in paths[:TRIALS])}",
                        [read_trial(p) for p in paths[:TRIALS]])
    trial = read_trial(CMU_TRIAL)
    edges = [round(k * trial.n_frames / TRIALS) for k in range(TRIALS + 1)]
    return (f"three slices of {CMU_TRIAL.name} (frames {edges}; the shared folder has no "
            f"subject with {TRIALS} trials)",
            [trial.frames(a, b) for a, b in zip(edges, edges[1:], strict=False)])


def _timed(fn):  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    value = fn()
    return time.perf_counter() - t0, value


def main() -> None:
    marker_set, template = mocap.load_marker_set("cmu"), mocap.human_template()
    config = estimate.EstimateConfig()

    what, trials = _subject_trials()
    print(f"calibrate over {what}: {sum(t.n_frames for t in trials)} frames")
    seconds, (_, report) = _timed(lambda: estimate.calibrate(
        estimate.CalibrateInputs(tuple(trials), marker_set, template), config))
    steps = ", ".join(f"{k} {v:.2f}" for k, v in report.timings_s.items() if k != "total")
    print(f"  calibrate: {seconds:.2f} s on one core (target <= {CALIBRATE_TARGET_S:g} s); "
          f"steps [s]: {steps}")
    for t in report.trials:
        print(f"    {t['frames']} frames, {t['fit_frames']} fitted, residual "
              f"{t['median_frame_rms_m'] * 1e3:.2f} mm (median frame RMS of its fit frames)")

    full = read_trial(CMU_TRIAL)
    first = full.frames(0, FIRST_FRAMES)
    out, _ = estimate.run(estimate.EstimateInputs(full, marker_set, template), config)
    fresh_inputs = estimate.EstimateInputs(first, marker_set, template)
    given_inputs = estimate.EstimateInputs(first, marker_set, template, skeleton=out.skeleton)
    estimate.run(fresh_inputs, config)  # warm-up (CasADi's functions for this topology)
    fresh = min(_timed(lambda: estimate.run(fresh_inputs, config))[0] for _ in range(REPEATS))
    given_runs = [_timed(lambda: estimate.run(given_inputs, config)) for _ in range(REPEATS)]
    given = min(s for s, _ in given_runs)
    g_report = given_runs[0][1][1]
    ratio = given / fresh
    print(f"first {FIRST_FRAMES} frames of {CMU_TRIAL.name}: fresh fit {fresh:.2f} s, with the "
          f"full trial's skeleton given {given:.3f} s: {ratio:.1%} of a fresh fit "
          f"(target <= {RATIO_TARGET:.0%}); residual "
          f"{g_report.residuals['median_frame_rms_m'] * 1e3:.2f} mm median frame RMS")


if __name__ == "__main__":
    main()
