"""The G1 (../shared/robots/g1_collision.xml) on the shared full-body trials: physics against IK
on the same robot, in one run, with the robot checks of issue 13.

    .venv/bin/python bench/robot.py [--trials cmu_01_01 ...]

The trials: CMU 01_01 and 85_02, HDM05 bd and mm (the `cmu` marker set) and numediart
03_rolling (its own set, examples/markers/numediart.markers.toml, z up).

Each trial runs `marionette run --character g1_collision.xml --config examples/g1.toml` twice
(physics, then `--set simulate.method=ik`, sharing the cached estimate and retarget) and prints
one row per method: marker error, sole skate, joint-limit violation frames, frames above the
joint speed limit, self-penetration, floor penetration, frames within the torque ranges and the
frame loop's speed (one core: OpenBLAS and MuJoCo run single-threaded here), then the ratios
physics / IK the issue's "Done when" names.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.cli import main as cli_main  # noqa: E402

SHARED = ROOT.parent / "shared"
ROBOT = SHARED / "robots" / "g1_collision.xml"
TRIALS = {
    "cmu_01_01": SHARED / "data/cmu_mocap/01_01.c3d",
    "cmu_85_02": SHARED / "data/cmu_mocap/85_02.c3d",
    "hdm_bd": SHARED / "data/hdm05/HDM_bd_05-01_01_120.c3d",
    "hdm_mm": SHARED / "data/hdm05/HDM_mm_01-02_03_120.c3d",
    "numediart": SHARED / "data/numediart/03_rolling.c3d",
}
# Trials whose markers are not the `cmu` set's, and how they are read.
TRIAL_OPTIONS = {
    "numediart": ["--marker-set", str(ROOT / "examples/markers/numediart.markers.toml"),
                  "--up", "z"],
}


def run(markers: Path, method: str, tmp: Path, options: list[str]) -> dict:
    out = tmp / method
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = cli_main(["run", "--markers", str(markers), "--character", str(ROBOT),
                         "--config", str(ROOT / "examples/g1.toml"), "--out", str(out),
                         "--cache", str(tmp / "cache"), "--set", f"simulate.method={method}",
                         "--set", "export.preview=false", *options])
    if code != 0:
        return {"failed": code}
    sim = json.loads((out / "report.json").read_text())["simulate"]
    return sim.get("report", sim)


def row(name: str, method: str, r: dict) -> str:
    if "failed" in r:
        return f"{name:10s} {method:8s} FAILED (exit {r['failed']})"
    rb = r["robot"]
    return (f"{name:10s} {method:8s} {r['marker_error_mm']['mean']:7.1f} "
            f"{rb['sole_skate_mm_per_frame']['mean']:7.3f} "
            f"{rb['joint_limits']['violation_frames']:6d} {rb['joint_limits']['worst_rad']:6.3f} "
            f"{rb['joint_speed']['frames_above']:6d} {rb['self_penetration_mm']['max']:7.1f} "
            f"{rb['floor_penetration_mm']['max']:7.1f} "
            f"{rb['torque']['frames_within_fraction']:6.2f} {r['frames_per_s']:9.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", nargs="*", default=list(TRIALS))
    args = parser.parse_args()
    print(f"{'trial':10s} {'method':8s} {'err mm':>7s} {'skate':>7s} {'limfr':>6s} "
          f"{'limrad':>6s} {'spdfr':>6s} {'self mm':>7s} {'floor':>7s} {'tau ok':>6s} "
          f"{'frames/s':>9s}")
    for name in args.trials:
        markers = TRIALS[name]
        if not markers.is_file():
            print(f"{name}: skipped, {markers} is absent")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            options = TRIAL_OPTIONS.get(name, [])
            phys = run(markers, "physics", Path(tmp), options)
            ik = run(markers, "ik", Path(tmp), options)
        print(row(name, "physics", phys))
        print(row(name, "ik", ik))
        if "failed" not in phys and "failed" not in ik:
            skate = phys["robot"]["sole_skate_mm_per_frame"]["mean"] / max(
                ik["robot"]["sole_skate_mm_per_frame"]["mean"], 1e-9)
            err = phys["marker_error_mm"]["mean"] / max(ik["marker_error_mm"]["mean"], 1e-9)
            print(f"{name:10s} ratios   skate {skate:.2f}x (<= 0.5)  marker error {err:.2f}x "
                  f"(<= 1.25)  speed physics / ik {phys['frames_per_s'] / ik['frames_per_s']:.2f}")


if __name__ == "__main__":
    main()
