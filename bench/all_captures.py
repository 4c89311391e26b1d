"""Every C3D in ../shared/data through `markers draft` and the estimate, as a new user would.

For each file: read it (`mocap.io.trial.read_trial`), draft a marker set from it
(`mocap.draft.draft_marker_set`, names allowed), and run the estimate stage with that draft
unedited. Prints per file the frames, markers, markers drafted, the residual (median / p95 of
the per-frame RMS, rejected samples left out) and the outcome: "ok", a clear refusal (a
`MarionetteError`: the file, marker or setting it names), or CRASH (any other exception: a bug).
Exits 1 when anything crashed.

    .venv/bin/python bench/all_captures.py [--data DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
import traceback
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import estimate  # noqa: E402
import mocap  # noqa: E402
from mocap.draft import draft_marker_set  # noqa: E402
from mocap.errors import MarionetteError  # noqa: E402
from mocap.io.trial import read_trial  # noqa: E402

# The fewest fit frames the estimate accepts by default, lowered for the shortest samples.
MIN_FIT_FRAMES = 50


def one(path: Path) -> dict:
    row: dict = {"file": str(path)}
    t0 = time.perf_counter()
    try:
        trial = read_trial(path)
        row.update(frames=trial.n_frames, markers=trial.n_markers)
        marker_set = draft_marker_set(trial).marker_set()
        row["drafted"] = len(marker_set.markers)
        config = estimate.EstimateConfig(
            min_fit_frames=min(MIN_FIT_FRAMES, max(1, trial.n_frames // 2)))
        _, report = estimate.run(estimate.EstimateInputs(trial, marker_set,
                                                         mocap.human_template()), config)
        res = report.residuals
        row["residual_mm"] = [1e3 * res["median_frame_rms_m"], 1e3 * res["p95_frame_rms_m"]]
        row["outcome"] = "ok"
    except MarionetteError as exc:
        row["outcome"] = f"refused: {type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a crash is what this bench looks for
        row["outcome"] = f"CRASH {type(exc).__name__}: {exc}"
        row["trace"] = traceback.format_exc()
    row["seconds"] = time.perf_counter() - t0
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    files = sorted(args.data.rglob("*.c3d"))
    if not files:
        print(f"no C3D files under {args.data}")
        return 0
    logging.disable(logging.WARNING)
    warnings.filterwarnings("ignore")
    rows = []
    print(f"{'file':58s} {'frames':>6s} {'mk':>4s} {'draft':>5s} {'residual mm':>12s}  outcome")
    for path in files:
        r = one(path)
        rows.append(r)
        res = r.get("residual_mm")
        res_text = f"{res[0]:5.1f} /{res[1]:5.1f}" if res else ""
        print(f"{str(path.relative_to(args.data)):58s} {r.get('frames', ''):>6} "
              f"{r.get('markers', ''):>4} {r.get('drafted', ''):>5} {res_text:>12s}  "
              f"{r['outcome'][:90]}")
    ok = sum(r["outcome"] == "ok" for r in rows)
    crashed = [r for r in rows if r["outcome"].startswith("CRASH")]
    print(f"\n{ok} of {len(rows)} files drafted and estimated; "
          f"{len(rows) - ok - len(crashed)} refused with a clear error; {len(crashed)} crashed")
    for r in crashed:
        print(f"\n{r['file']}:\n{r['trace']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 1 if crashed else 0


if __name__ == "__main__":
    raise SystemExit(main())
