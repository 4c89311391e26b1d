"""Wall time of the whole demo, cold (empty cache) and warm (everything cached), and the
frames/s of each stage.

    .venv/bin/python bench/pipeline.py [--markers FILE] [--character NAME] [--frames N]

Prints a table; the warm run should execute zero stages.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mocap.io.c3d import read_c3d, write_c3d  # noqa: E402
from pipeline.cli import main as cli_main  # noqa: E402
from pipeline.lock import read_lock  # noqa: E402


def run_once(markers: Path, character: str, out: Path, cache: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the run's own summary table
        code = cli_main(["run", "--markers", str(markers), "--character", character,
                         "--out", str(out), "--cache", str(cache)])
    wall_s = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"marionette run failed with exit code {code}")
    lock = read_lock(out / "run.lock.json")
    return wall_s, {name: t for name, t in lock.timings.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markers", default=str(ROOT / "examples/data/cmu/01_01.c3d"))
    parser.add_argument("--character", default="toon")
    parser.add_argument("--frames", type=int, default=0,
                        help="use only the first N frames (0: all)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        markers = Path(args.markers)
        trial = read_c3d(markers)
        if args.frames:
            trial = trial.frames(0, args.frames)
            markers = tmp_path / "clip.c3d"
            write_c3d(markers, trial)
        n_frames = trial.n_frames
        cache = tmp_path / "cache"
        cold_s, cold = run_once(markers, args.character, tmp_path / "cold", cache)
        warm_s, warm = run_once(markers, args.character, tmp_path / "warm", cache)
    print(f"trial: {args.markers} ({n_frames} frames, {n_frames / trial.rate_hz:.1f} s), "
          f"character {args.character}")
    print(f"{'stage':<14}{'cold s':>10}{'frames/s':>12}{'warm s':>10}{'warm hit':>10}")
    for name, t in cold.items():
        w = warm[name]
        fps = n_frames / t.seconds if t.seconds > 0 else float("inf")
        print(f"{name:<14}{t.seconds:>10.3f}{fps:>12.0f}{w.seconds:>10.4f}{str(w.cache_hit):>10}")
    print(f"{'total (wall)':<14}{cold_s:>10.3f}{n_frames / cold_s:>12.0f}{warm_s:>10.4f}")
    print(f"warm/cold wall-time ratio: {warm_s / cold_s:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
