"""`marionette markers draft`: agreement with the `cmu` set and drafting time (issue 14).

On the CMU and HDM05 trials of ../shared/data the draft is made from the unlabelled positions
(markers shuffled and renamed M00, M01, ...; the names are used only to score), and each
marker's drafted segment is compared with the `cmu` set's. Printed per trial: whole, every
2 s slice, and with unlabelled extra points (the HDM05 files' own `*0 *1 *2` and synthetic
ghosts: a point still in the room, a random walk, a flicker seen on 5 % of the frames, a marker
that falls off a foot; "kept": the synthetic ghosts the draft kept). Then the time to draft
a 2,000-frame trial (CMU 01_01's first 2,000 frames; best of 3).

`--end-to-end`: the layouts Marionette has no set for (Qualisys, Walk1, Walking_Hybrid_2,
numediart 03_rolling) drafted with their names, as `marionette markers draft` does, and the
draft, unedited, run to the estimate: its residual (median / p95 of the per-frame RMS, mm;
issue 14: <= 6 / 12 mm; then over all samples, those the estimate rejects as mislabels
included), the largest left/right difference of a bone's length (issue 14:
<= 3 %) and the segments drafted.

`--wrong`: for every 2 s slice under 95 %, its markers on another segment than `cmu`'s
(NAME drafted/cmu's) and the draft's notes.

    python bench/marker_draft.py [--quick] [--wrong] [--end-to-end]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

from draft_eval import (  # noqa: E402
    GHOST_PREFIX,
    cmu_segments,
    ghosts_kept,
    hidden,
    score,
    synthetic_ghosts,
    with_raw_unlabelled,
)

from mocap.draft import draft_marker_set  # noqa: E402
from mocap.io.trial import read_trial  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
TRIALS = ("cmu_mocap/01_01.c3d", "cmu_mocap/85_02.c3d", "hdm05/HDM_bd_05-01_01_120.c3d",
          "hdm05/HDM_mm_01-02_03_120.c3d")
SLICE_S = 2.0
TARGET = 0.95  # issue 14: >= 95 % of markers on the `cmu` set's segment
END_TO_END = ("ezc3d_samples/Qualisys.c3d", "c3d_org_samples/sample_00/Walk1.c3d",
              "c3d_org_samples/sample_26/Walking_Hybrid_2.c3d", "numediart/03_rolling.c3d")
PAIRED = ("clavicle", "upperarm", "forearm", "hand", "thigh", "shank", "foot")


def _agreement(trial, seed: int = 0, wrong: str = "") -> float:
    """The share of `trial`'s markers drafted (names hidden) on `cmu`'s segment; with `wrong`
    (a label for the trial) and under TARGET, its wrong markers are printed."""
    anonymous, truth = hidden(trial, np.random.default_rng(seed))
    draft = draft_marker_set(anonymous, use_names=False)
    agreement = score(draft, truth, cmu_segments())
    if wrong and agreement < TARGET:
        want = cmu_segments()
        got = {m.name: m.segment for m in draft.markers}
        bad = [f"{t} {got.get(f'M{k:02d}', 'left-out')}/{want[t]}" for k, t in enumerate(truth)
               if t in want and got.get(f"M{k:02d}") != want[t]]
        print(f"  {wrong} {100 * agreement:.1f}%: {', '.join(bad)}")
        for note in draft.notes:
            print(f"      note: {note}")
    return agreement


def end_to_end() -> None:
    """Draft each END_TO_END file, run the draft unedited to the estimate, print the figures."""
    import contextlib
    import io
    import json
    import tempfile

    from mocap.draft import format_draft
    from pipeline.cli import main as cli

    print(f"{'trial':48s} {'median':>6s} {'p95':>6s}  {'all samples':>11s}  {'L/R':>5s}  "
          "segments (markers)")
    with tempfile.TemporaryDirectory() as tmp:
        for rel in END_TO_END:
            path = DATA / rel
            draft = draft_marker_set(read_trial(path), name=path.stem)
            toml = Path(tmp) / f"{path.stem}.toml"
            toml.write_text(format_draft(draft))
            out = Path(tmp) / path.stem
            with contextlib.redirect_stdout(io.StringIO()), \
                    contextlib.redirect_stderr(io.StringIO()):
                rc = cli(["run", "--markers", str(path), "--marker-set", str(toml), "--until",
                          "estimate", "--out", str(out), "--cache", str(Path(tmp) / "cache")])
            segs = ", ".join(f"{k} {len(v)}" for k, v in sorted(draft.segments().items()))
            if rc != 0:
                print(f"{rel:48s} estimate failed (exit {rc}); {segs}")
                continue
            res = json.loads((out / "report.json").read_text())["estimate"]["residuals"]
            bones = json.loads((out / "actor_skeleton.json").read_text())["bone_lengths_m"]
            lr = max(abs(bones[f"l_{b}"] - bones[f"r_{b}"]) * 2 /
                     (bones[f"l_{b}"] + bones[f"r_{b}"]) for b in PAIRED)
            every = res["all_samples"]
            print(f"{rel:48s} {1000 * res['median_frame_rms_m']:6.1f} "
                  f"{1000 * res['p95_frame_rms_m']:6.1f}  {1000 * every['median_frame_rms_m']:5.1f}"
                  f" {1000 * every['p95_frame_rms_m']:5.1f}  {100 * lr:4.1f}%  {segs}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="every third slice only")
    parser.add_argument("--wrong", action="store_true",
                        help="list the wrong markers of every slice under 95 %%")
    parser.add_argument("--end-to-end", action="store_true",
                        help="the unknown layouts' drafts run to the estimate instead")
    args = parser.parse_args()
    if not DATA.is_dir():
        print(f"{DATA} is absent: nothing to measure")
        return 0
    if args.end_to_end:
        end_to_end()
        return 0
    print(f"{'trial':34s} {'whole':>6s} {'ghosts':>7s} {'kept':>4s}  2 s slices: n, >= 95 %, "
          "median, worst")
    for rel in TRIALS:
        path = DATA / rel
        trial = read_trial(path)
        whole = _agreement(trial)
        ghosts = with_raw_unlabelled(trial, path)
        ghosts = synthetic_ghosts(ghosts, np.random.default_rng(1))
        anonymous, truth = hidden(ghosts, np.random.default_rng(0))
        draft = draft_marker_set(anonymous, use_names=False)
        with_ghosts = score(draft, truth, cmu_segments())
        kept = [g for g in ghosts_kept(draft, truth) if g.startswith(GHOST_PREFIX)]
        n = int(round(SLICE_S * trial.rate_hz))
        starts = list(range(0, trial.n_frames - n + 1, n))[:: 3 if args.quick else 1]
        slices = []
        for s in starts:
            try:
                slices.append(_agreement(trial.frames(s, s + n),
                                         wrong=f"{path.stem} [{s}:{s + n}]" if args.wrong
                                         else ""))
            except Exception as exc:  # a slice the draft refuses counts as 0
                print(f"  {rel} [{s}:{s + n}]: {exc}")
                slices.append(0.0)
        ok = sum(a >= TARGET for a in slices)
        print(f"{rel:34s} {100 * whole:5.1f}% {100 * with_ghosts:6.1f}% {len(kept):4d}  "
              f"{len(slices)}, {ok}, "
              f"{100 * float(np.median(slices)):.1f}%, {100 * min(slices):.1f}%")
    trial = read_trial(DATA / TRIALS[0]).frames(0, 2000)
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        draft_marker_set(trial)
        times.append(time.perf_counter() - t0)
    print(f"drafting {trial.n_frames} frames x {trial.n_markers} markers: {min(times):.2f} s "
          f"(best of 3; issue 14: <= 5 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
