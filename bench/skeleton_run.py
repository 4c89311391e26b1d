"""Wall clock of a whole `marionette run` with the skeleton given, against its simulate stage.

    .venv/bin/python bench/skeleton_run.py [--repeat N] [--markers FILE] [--character NAME]

Issue 12: with the skeleton given (`--skeleton`, e.g. from `calibrate`) and the preview off, a
whole `run` of CMU 01_01 onto `toon`, process start to exit with a cold cache, costs <= 3x its
simulate stage. First one `run --until estimate` writes the trial's own `actor_skeleton.json`
(the skeleton a calibration of this subject gives); then `--repeat` times, each a fresh
process (`python -m pipeline.cli`) with an empty cache: `run --skeleton that.json --set
export.preview=false`. Prints per run the wall clock, each stage's time from its
`run.lock.json`, and the wall clock over the simulate stage; the median ratio is the figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_cli(argv: list[str]) -> float:
    """Wall clock [s] of one `python -m pipeline.cli` process."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", *argv], cwd=ROOT,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                          check=False)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"marionette {' '.join(argv)} failed ({done.returncode}): "
                         f"{done.stderr[-2000:]}")
    return seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--markers", default=str(ROOT / "examples/data/cmu/01_01.c3d"))
    parser.add_argument("--character", default="toon")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        first = tmp_path / "first"
        run_cli(["run", "--markers", args.markers, "--character", args.character,
                 "--out", str(first), "--cache", str(tmp_path / "cache0"),
                 "--until", "estimate"])
        skeleton = first / "actor_skeleton.json"
        rows = []
        for k in range(args.repeat):
            out, cache = tmp_path / f"out{k}", tmp_path / f"cache{k + 1}"
            wall = run_cli(["run", "--markers", args.markers, "--character", args.character,
                            "--skeleton", str(skeleton), "--set", "export.preview=false",
                            "--out", str(out), "--cache", str(cache)])
            lock = json.loads((out / "run.lock.json").read_text())
            stages = {name: float(t["seconds"])
                      for name, t in lock["this_run"]["stages"].items()}
            rows.append((wall, stages))
    print(f"trial {args.markers} onto {args.character}, --skeleton (the trial's own), preview "
          f"off, cold cache, {args.repeat} fresh processes")
    names = list(rows[0][1])
    print(f"{'run':>4} {'wall s':>8} " + " ".join(f"{n:>13}" for n in names)
          + f" {'x simulate':>11}")
    ratios = []
    for k, (wall, stages) in enumerate(rows):
        ratio = wall / stages["simulate"]
        ratios.append(ratio)
        print(f"{k:>4} {wall:>8.2f} " + " ".join(f"{stages[n]:>13.2f}" for n in names)
              + f" {ratio:>11.2f}")
    print(f"median: wall {statistics.median(r[0] for r in rows):.2f} s = "
          f"{statistics.median(ratios):.2f}x the simulate stage "
          f"({statistics.median(r[1]['simulate'] for r in rows):.2f} s); target <= 3x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
