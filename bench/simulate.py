"""Frames per second of the simulate stage on one core: the physical mapping (native and,
with --explicit, the paper's explicit-force form) against per-frame IK on the same character
and the same targets, printed as a ratio.

Run: .venv/bin/python bench/simulate.py [--seconds 4] [--repeats 3] [--explicit]
     [--real FILE.c3d ...] [--no-real]

Characters: the built-in 21-segment template (66 DOF) and the ~45-DOF character of the issue
(the template with neck, clavicles, hands and toes merged into their parents: 14 segments,
6 + 13 x 3 = 45 DOF, the same 41 markers). Targets: the synthetic walk of
tests/synthetic_scenes.py (1 mm noise). frames/s counts the frame loop (the stage's
`frames_per_s`); the best of the repeats is shown. BLAS is held to one thread and the process
to one core, as the target (>= 5,000 frames/s) is stated for one core. Timings on a shared
machine are noisy: compare the ratios of one run, not absolute numbers.

Real captures (`--real`, default the shared CMU 85_02, jumps and flips, and HDM05 bd): each is
estimated and retargeted onto the actor once (`marionette run --until retarget`, cached under
runs/bench_simulate), then its simulate inputs are mapped by physics and by IK in this
process, with the frames/s of both and the frames the recovery ladder recovered.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import contextlib  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402
import synthetic_scenes  # noqa: E402

import mocap  # noqa: E402
import retarget  # noqa: E402
import simulate  # noqa: E402
from mocap.markers import load_marker_set  # noqa: E402
from pipeline.cache import DOC_ARRAY, load_npz  # noqa: E402
from pipeline.cli import main as cli_main  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
REAL_TRIALS = (SHARED / "cmu_mocap/85_02.c3d", SHARED / "hdm05/HDM_bd_05-01_01_120.c3d")

MERGED_FOR_45_DOF = ("neck", "l_clavicle", "r_clavicle", "l_hand", "r_hand", "l_toes", "r_toes")


def merge_segments(character: mocap.Skeleton, names: tuple[str, ...]) -> mocap.Skeleton:
    """The character with each named segment merged into its parent: its children hang from
    the parent (rest frames are parallel, so offsets add), its landmarks move to the parent
    and its mass is added to the parent's."""
    segments = {s.name: s for s in character.segments}
    landmarks = list(character.landmarks)
    order = [s.name for s in character.segments]
    for name in names:
        seg = segments.pop(name)
        parent = segments[seg.parent]  # type: ignore[index]
        segments[parent.name] = replace(parent, mass_kg=(parent.mass_kg or 0.0)
                                        + (seg.mass_kg or 0.0))
        for child in [s for s in segments.values() if s.parent == name]:
            segments[child.name] = replace(child, parent=parent.name,
                                           offset_m=seg.offset_m + child.offset_m)
        landmarks = [replace(lm, segment=parent.name, offset_m=seg.offset_m + lm.offset_m)
                     if lm.segment == name else lm for lm in landmarks]
        order.remove(name)
    return mocap.Skeleton(f"{character.name}_45dof", tuple(segments[n] for n in order),
                          tuple(landmarks))


def best_fps(inputs: simulate.SimulateInputs, config: simulate.SimulateConfig, repeats: int
             ) -> tuple[float, simulate.SimulateReport]:
    best, report = 0.0, None
    for _ in range(repeats):
        _, report = simulate.run(inputs, config)
        best = max(best, report.frames_per_s)
    assert report is not None
    return best, report


def real_inputs(markers: Path, work: Path) -> simulate.SimulateInputs:
    """The simulate inputs of a capture retargeted onto the actor (the pipeline's, cached)."""
    out, cache = work / markers.stem, work / "cache"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = cli_main(["run", "--markers", str(markers), "--character", "actor",
                         "--until", "retarget", "--out", str(out), "--cache", str(cache)])
    if code != 0:
        raise SystemExit(f"marionette run on {markers} failed with exit code {code}")
    lock = json.loads((out / "run.lock.json").read_text())
    key = next(st["key"] for st in lock["stages"] if st["name"] == "retarget")
    arrays = load_npz(cache / "retarget" / key[:2] / key / "artifact.npz")
    doc = json.loads(str(arrays.pop(DOC_ARRAY)))
    rt = retarget.RetargetOutput.from_artifact(arrays, doc)
    weights = {m.name: m.weight for m in load_marker_set("cmu").markers
               if m.name in rt.character.landmark_names}
    return simulate.SimulateInputs(rt.character, rt.targets, weights, rt.planted,
                                   rt.floor_height_m)


def bench_real(paths: list[Path], repeats: int) -> bool:
    """Physics and IK frames/s on real captures onto the actor; True when every physics run
    reached 5,000 frames/s."""
    ok = True
    print(f"{'real capture, actor':<34} {'frames':>6} {'physics f/s':>11} {'ik f/s':>7} "
          f"{'vs ik':>6} {'err mm':>6} {'recovered':>9}")
    for path in paths:
        if not path.is_file():
            print(f"{path.name}: skipped, {path} is absent")
            continue
        inputs = real_inputs(path, ROOT / "runs" / "bench_simulate")
        fps, report = best_fps(inputs, simulate.SimulateConfig(), repeats)
        ik_fps, _ = best_fps(inputs, simulate.SimulateConfig(method="ik"), repeats)
        ok &= fps >= 5000.0
        print(f"{path.name:<34} {report.n_frames:>6} {fps:>11.0f} {ik_fps:>7.0f} "
              f"{fps / ik_fps:>6.2f} {report.marker_error_mm.mean:>6.2f} "
              f"{len(getattr(report, 'recovered_frames', ())):>9}")
    return ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0, help="walk length [s]")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--explicit", action="store_true", help="also time the explicit form")
    parser.add_argument("--real", nargs="+", type=Path, default=list(REAL_TRIALS),
                        help="real captures to time onto the actor")
    parser.add_argument("--no-real", action="store_true", help="the synthetic walk only")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})

    scene = synthetic_scenes.walk(duration_s=args.seconds)
    template = scene.character
    characters = {"template (66 DOF)": template,
                  "45-DOF": merge_segments(template, MERGED_FOR_45_DOF)}
    configs = {"physics native": simulate.SimulateConfig(),
               "ik": simulate.SimulateConfig(method="ik")}
    if args.explicit:
        configs["physics explicit"] = simulate.SimulateConfig(physics_form="explicit")

    print(f"synthetic walk, {scene.targets.n_frames} frames at {scene.targets.rate_hz:.0f} Hz, "
          f"{len(template.landmarks)} markers, 1 mm noise; best of {args.repeats}")
    print(f"{'character':<18} {'method':<17} {'nv':>3} {'frames/s':>9} {'vs ik':>6} "
          f"{'err mm':>7} {'skate mm/f':>10} {'jerk m/s3':>10}")
    for label, character in characters.items():
        inputs = simulate.SimulateInputs(character, scene.targets)
        nv = 6 + sum(3 if s.joint is mocap.JointType.BALL else 1
                     for s in character.segments[1:])
        results = {name: best_fps(inputs, cfg, args.repeats) for name, cfg in configs.items()}
        ik_fps = results["ik"][0]
        for name, (fps, rep) in results.items():
            print(f"{label:<18} {name:<17} {nv:>3} {fps:>9.0f} {fps / ik_fps:>6.2f} "
                  f"{rep.marker_error_mm.mean:>7.2f} {rep.skate_mm_per_frame.mean:>10.3f} "
                  f"{rep.jitter_m_per_s3:>10.0f}")
    print("target: physics native >= 5,000 frames/s on one core for the 45-DOF character")
    if not args.no_real:
        print()
        bench_real(args.real, args.repeats)
        print("target: physics >= 5,000 frames/s on one core on real captures onto the actor")
    return 0 if np.isfinite(ik_fps) else 1


if __name__ == "__main__":
    sys.exit(main())
