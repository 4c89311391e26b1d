"""Read every C3D in ../shared/data and print per-file time and frames, the total, and how many
files each reader (ezc3d, or the pure-Python `c3d` fallback) took.

Run: .venv/bin/python bench/io.py
Files that state no length unit are read with units="mm" (marked *; the unit only scales the
result). Files that fail (the deliberately bad ones) are listed with the reason.
Timings on a shared machine are noisy; compare the ratios of one run, not absolute times.
"""

from __future__ import annotations

import logging
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(ROOT))

from mocap.errors import MarionetteError  # noqa: E402
from mocap.io.c3d import read_c3d  # noqa: E402


def main() -> int:
    if not DATA.is_dir():
        print(f"{DATA} is absent: nothing to benchmark")
        return 0
    logging.basicConfig(level=logging.ERROR)
    files = sorted(p for p in DATA.rglob("*") if p.suffix.lower() == ".c3d")
    readers: Counter[str] = Counter()
    total_s = 0.0
    total_frames = 0
    failed = []
    width = max(len(str(p.relative_to(DATA))) + 1 for p in files) if files else 10
    print(f"{'file':<{width}}  {'reader':>6}  {'frames':>6}  {'markers':>7}  {'ms':>8}  "
          f"{'frames/s':>10}")
    for path in files:
        name = str(path.relative_to(DATA))
        mark = ""
        start = time.perf_counter()
        try:
            try:
                trial = read_c3d(path)
            except MarionetteError as exc:
                if "--units" not in str(exc):
                    raise
                mark = "*"
                start = time.perf_counter()
                trial = read_c3d(path, units="mm")
        except MarionetteError as exc:
            failed.append((name, str(exc).removeprefix(f"{path}: ")))
            continue
        elapsed = time.perf_counter() - start
        reader = str(trial.metadata["reader"])
        readers[reader] += 1
        total_s += elapsed
        total_frames += trial.n_frames
        print(f"{name + mark:<{width}}  {reader:>6}  {trial.n_frames:>6}  {trial.n_markers:>7}  "
              f"{1000 * elapsed:8.1f}  {trial.n_frames / elapsed:10.0f}")
    print()
    print(f"read {sum(readers.values())} files, {total_frames} frames in {total_s:.2f} s "
          f"({total_frames / total_s:.0f} frames/s)" if total_s else "read no files")
    print("readers: " + ", ".join(f"{r} {n}" for r, n in sorted(readers.items())))
    if failed:
        print(f"not read ({len(failed)}):")
        for name, why in failed:
            print(f"  {name}: {why[:110]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
