"""Every C3D in ../shared/data through `markers draft` and the estimate, as a new user would.

For each file: read it (`mocap.io.trial.read_trial`), draft a marker set from it
(`mocap.draft.draft_marker_set`, names allowed; a file holding several subjects, marker-name
prefixes `Human1:` `Human2:`, is drafted once per subject with `prefix=`, as
`marionette markers draft --prefix` does, one row each), and run the estimate stage with that draft
unedited. Prints per file the frames, markers, markers drafted, the residual (median / p95 of
the per-frame RMS, rejected samples left out) and the outcome: "ok", a clear refusal (a
`MarionetteError`: the file, marker or setting it names), or CRASH (any other exception: a bug).
Exits 1 when anything crashed.

`--end-to-end` also runs retarget (onto the default character, the actor itself) and simulate
(the physical mapping, default settings) on each file the estimate took, as `marionette run`
would, and prints their outcome (ok / the stage that refused, and why / CRASH), the sole depth
(max / p95 over foot-frames of the lowest contact-box corner below the floor, as
`bench/sweep.py` measures it), the planted feet's float (p95 of the lowest corner's height on
planted frames), the planted-foot skate and the simulate's mean marker error.
`--only TEXT ...` keeps the files whose path under DIR contains one of the texts (the captures
that stopped in retarget: `--only sample_02/ sub_labels test1 2persons`).

    .venv/bin/python bench/all_captures.py [--data DIR] [--json OUT] [--end-to-end]
                                           [--only TEXT ...]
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
sys.path.insert(1, str(ROOT / "bench"))  # bench/sweep.py's sole figures

import estimate  # noqa: E402
import mocap  # noqa: E402
import retarget  # noqa: E402
import simulate  # noqa: E402
from mocap.draft import draft_marker_set, subject_prefixes  # noqa: E402
from mocap.errors import MarionetteError  # noqa: E402
from mocap.io.character import load_character  # noqa: E402
from mocap.io.trial import read_trial  # noqa: E402

# The character the end-to-end runs map onto: `marionette run`'s default.
CHARACTER = "actor"

# The fewest fit frames the estimate accepts by default, lowered for the shortest samples.
MIN_FIT_FRAMES = 50


def end_to_end(trial: mocap.MarkerTrial, marker_set: mocap.MarkerSet,
               est: estimate.EstimateOutput, row: dict) -> None:
    """Retarget and simulate one estimate as `marionette run` does; its figures into `row`."""
    import mujoco
    from sweep import sole_figures_of

    stage = "retarget"
    try:
        rt, _ = retarget.run(retarget.RetargetInputs(est.skeleton, est.motion, est.landmarks_m,
                                                     trial, load_character(CHARACTER)),
                             retarget.RetargetConfig())
        stage = "simulate"
        weights = {m.name: m.weight for m in marker_set.markers
                   if m.name in rt.character.landmark_names}
        sim, report = simulate.run(
            simulate.SimulateInputs(character=rt.character, targets=rt.targets,
                                    marker_weights=weights, planted=rt.planted,
                                    floor_height_m=rt.floor_height_m),
            simulate.SimulateConfig())
        figures = sole_figures_of(mujoco.MjModel.from_xml_string(sim.mjcf_xml), sim.qpos,
                                  sim.planted)
        row["sole_depth_mm"] = [figures.sole_depth_max_mm, figures.sole_depth_p95_mm]
        row["skate_mm_per_frame"] = figures.skate_mm_per_frame
        row["float_p95_mm"] = figures.float_p95_mm
        row["marker_error_mm"] = report.marker_error_mm.mean
        row["end_to_end"] = "ok"
    except MarionetteError as exc:
        row["end_to_end"] = f"refused in {stage}: {type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a crash is what this bench looks for
        row["end_to_end"] = f"CRASH in {stage} {type(exc).__name__}: {exc}"
        row["trace"] = traceback.format_exc()


def subjects(path: Path) -> list[str | None]:
    """The subject prefixes to draft `path` with: [None] for a file of one subject."""
    try:
        found = subject_prefixes(read_trial(path).names)
    except Exception:  # noqa: BLE001 - `one` reports the file's failure
        return [None]
    return list(found) if len(found) > 1 else [None]


def one(path: Path, run_end_to_end: bool = False, prefix: str | None = None) -> dict:
    row: dict = {"file": str(path)}
    if prefix:
        row["prefix"] = prefix
    t0 = time.perf_counter()
    try:
        trial = read_trial(path)
        row.update(frames=trial.n_frames, markers=trial.n_markers)
        marker_set = draft_marker_set(trial, prefix=prefix).marker_set()
        row["drafted"] = len(marker_set.markers)
        config = estimate.EstimateConfig(
            min_fit_frames=min(MIN_FIT_FRAMES, max(1, trial.n_frames // 2)))
        est, report = estimate.run(estimate.EstimateInputs(trial, marker_set,
                                                           mocap.human_template()), config)
        res = report.residuals
        row["residual_mm"] = [1e3 * res["median_frame_rms_m"], 1e3 * res["p95_frame_rms_m"]]
        row["outcome"] = "ok"
        row["implausible"] = report.plausibility["issues"]
    except MarionetteError as exc:
        row["outcome"] = f"refused: {type(exc).__name__}: {exc}"
    except Exception as exc:  # noqa: BLE001 - a crash is what this bench looks for
        row["outcome"] = f"CRASH {type(exc).__name__}: {exc}"
        row["trace"] = traceback.format_exc()
    if run_end_to_end and row["outcome"] == "ok":
        end_to_end(trial, marker_set, est, row)
    row["seconds"] = time.perf_counter() - t0
    return row


def _implausible_text(r: dict) -> str:
    issues = r.get("implausible")
    return f" (looks like no person's: {'; '.join(issues)})" if issues else ""


def _end_to_end_text(r: dict) -> str:
    if "end_to_end" not in r:
        return ""
    if r["end_to_end"] != "ok":
        return f"  -> {r['end_to_end'].replace(r['file'] + ': ', '')[:150]}"
    depth = r["sole_depth_mm"]
    return (f"  -> ok: sole depth {depth[0]:5.1f} /{depth[1]:5.1f} mm, planted float p95 "
            f"{r['float_p95_mm']:6.1f} mm, skate {r['skate_mm_per_frame']:5.2f} mm/frame, "
            f"marker error {r['marker_error_mm']:5.1f} mm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    parser.add_argument("--end-to-end", action="store_true",
                        help="also retarget and simulate each estimate (sole depth, skate)")
    parser.add_argument("--only", nargs="+", default=None, metavar="TEXT",
                        help="only the files whose path under --data contains one of these")
    args = parser.parse_args(argv)
    files = sorted(args.data.rglob("*.c3d"))
    if args.only:
        files = [f for f in files if any(t in str(f.relative_to(args.data)) for t in args.only)]
    if not files:
        print(f"no C3D files under {args.data}")
        return 0
    logging.disable(logging.WARNING)
    warnings.filterwarnings("ignore")
    rows = []
    print(f"{'file':58s} {'frames':>6s} {'mk':>4s} {'draft':>5s} {'residual mm':>12s}  outcome")
    for path, prefix in [(f, p) for f in files for p in subjects(f)]:
        r = one(path, args.end_to_end, prefix)
        rows.append(r)
        res = r.get("residual_mm")
        res_text = f"{res[0]:5.1f} /{res[1]:5.1f}" if res else ""
        name = str(path.relative_to(args.data)) + (f" [{prefix}]" if prefix else "")
        print(f"{name:58s} {r.get('frames', ''):>6} "
              f"{r.get('markers', ''):>4} {r.get('drafted', ''):>5} {res_text:>12s}  "
              f"{r['outcome'][:90]}{_implausible_text(r)}{_end_to_end_text(r)}", flush=True)
    ok = sum(r["outcome"] == "ok" for r in rows)
    crashed = [r for r in rows if r["outcome"].startswith("CRASH")
               or r.get("end_to_end", "").startswith("CRASH")]
    print(f"\n{ok} of {len(rows)} files drafted and estimated "
          f"({sum(bool(r.get('implausible')) for r in rows)} with a skeleton no person has); "
          f"{len(rows) - ok - sum(r['outcome'].startswith('CRASH') for r in rows)} refused "
          f"with a clear error; {len(crashed)} crashed")
    if args.end_to_end:
        through = sum(r.get("end_to_end") == "ok" for r in rows)
        print(f"{through} of {ok} estimated files ran retarget and simulate; "
              f"{sum(r.get('end_to_end', '').startswith('refused') for r in rows)} refused")
    for r in crashed:
        print(f"\n{r['file']}:\n{r['trace']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 1 if crashed else 0


if __name__ == "__main__":
    raise SystemExit(main())
