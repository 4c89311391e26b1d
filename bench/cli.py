"""Wall clock of the `marionette` command where it computes nothing: `--help`, `status` and a
fully cached `run` of the demo, next to `python -c "import numpy"` measured in the same run.

    .venv/bin/python bench/cli.py [--repeat N] [--markers FILE] [--character NAME]

Each command is a fresh process (`python -m pipeline.cli`, from the checkout), timed process
start to exit; the runs of the commands are interleaved and the median and the best of
`--repeat` are printed, with each median's ratio to numpy's. A first, cold run fills a
temporary cache (its time is printed too; it is not the subject here). Issue 12 asks for
`status` <= 3x `import numpy`.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wall_s(argv: list[str]) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True, check=False)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({done.returncode}): {done.stderr[-2000:]}")
    return seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--markers", default=str(ROOT / "examples/data/cmu/01_01.c3d"))
    parser.add_argument("--character", default="toon")
    args = parser.parse_args()
    py = sys.executable
    cli = [py, "-m", "pipeline.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        out, cache = Path(tmp) / "out", Path(tmp) / "cache"
        run_args = ["--markers", args.markers, "--character", args.character, "--out", str(out),
                    "--cache", str(cache)]
        cold_s = wall_s([*cli, "run", *run_args])
        commands = {
            'python -c "import numpy"': [py, "-c", "import numpy"],
            "marionette --help": [*cli, "--help"],
            "marionette status (cached run)": [*cli, "status", *run_args],
            "marionette run (fully cached)": [*cli, "run", *run_args],
        }
        times: dict[str, list[float]] = {name: [] for name in commands}
        for _ in range(args.repeat):
            for name, argv in commands.items():
                times[name].append(wall_s(argv))
    base = statistics.median(times['python -c "import numpy"'])
    print(f"trial {args.markers} onto {args.character}; cold run (fills the cache) "
          f"{cold_s:.2f} s; {args.repeat} runs each, interleaved")
    print(f"{'command':<34}{'median s':>10}{'best s':>9}{'x numpy':>9}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:<34}{med:>10.3f}{min(ts):>9.3f}{med / base:>9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
