"""The export stage's time with and without the preview video, against the simulate stage's
time, measured in one process on one trial (issue 12: the stick preview adds <= 0.5x the
simulate stage).

    .venv/bin/python bench/export.py [--markers FILE] [--character NAME] [--repeat N]
                                     [--render]

Runs the pipeline up to simulate once into a temporary cache, then times, interleaved,
`--repeat` times each: the simulate stage itself (its `run`, from the cached retarget
output), the export stage with `preview = false`, with the stick figure, and (`--render`)
with MuJoCo's render. Prints medians [s], CPU seconds of this process beside them, and the
preview's growth of the export as a share of the simulate stage.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import export, stages  # noqa: E402
from pipeline.cli import main as cli_main  # noqa: E402
from pipeline.engine import load_output  # noqa: E402
from pipeline.lock import read_lock  # noqa: E402


def timed(fn: Callable[[], Any]) -> tuple[float, float]:
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--markers", default=str(ROOT / "examples/data/cmu/01_01.c3d"))
    parser.add_argument("--character", default="toon")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--render", action="store_true",
                        help="also time preview_style = 'render' (needs OpenGL, e.g. EGL)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        cache = tmp_path / "cache"
        with contextlib.redirect_stdout(io.StringIO()):
            code = cli_main(["run", "--markers", args.markers, "--character", args.character,
                             "--out", str(tmp_path / "out"), "--cache", str(cache),
                             "--until", "simulate"])
        if code != 0:
            raise SystemExit(f"marionette run failed ({code})")
        lock = read_lock(tmp_path / "out" / "run.lock.json")
        by_name = {s.name: s for s in stages.STAGES}
        rt = load_output(by_name["retarget"], lock.stage("retarget").key, cache)
        sim = load_output(by_name["simulate"], lock.stage("simulate").key, cache)
        marker_set = setup_marker_set()
        sim_stage = by_name["simulate"]
        sim_inputs = sim_stage.build_inputs({"retarget": rt, "marker_set": marker_set})
        sim_config = sim_stage.config_type()
        deps = {"retarget": rt, "simulate": sim}
        cases: dict[str, Callable[[], Any]] = {
            "simulate stage": lambda: sim_stage.run(sim_inputs, sim_config),
            "export, preview off": lambda: export.run_export(
                deps, export.ExportConfig(preview=False), fresh(tmp_path)),
            "export, stick preview": lambda: export.run_export(
                deps, export.ExportConfig(), fresh(tmp_path)),
        }
        if args.render:
            cases["export, render preview"] = lambda: export.run_export(
                deps, export.ExportConfig(preview_style="render"), fresh(tmp_path))
        for fn in cases.values():  # warm-up: imports, first-call costs
            fn()
        wall: dict[str, list[float]] = {k: [] for k in cases}
        cpu: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(args.repeat):
            for name, fn in cases.items():
                w, c = timed(fn)
                wall[name].append(w)
                cpu[name].append(c)
    n_frames = sim.qpos.shape[0]
    print(f"trial {args.markers} onto {args.character}: {n_frames} frames; medians of "
          f"{args.repeat}, interleaved")
    print(f"{'':<26}{'wall s':>9}{'cpu s':>9}")
    med = {k: statistics.median(v) for k, v in wall.items()}
    for name in cases:
        print(f"{name:<26}{med[name]:>9.3f}{statistics.median(cpu[name]):>9.3f}")
    base, simulate_s = med["export, preview off"], med["simulate stage"]
    for name in cases:
        if "preview" in name and name != "export, preview off":
            grow = med[name] - base
            print(f"{name}: grows the export by {grow:.3f} s = {grow / simulate_s:.2f}x the "
                  "simulate stage")
    return 0


def fresh(tmp_path: Path) -> Path:
    out = Path(tempfile.mkdtemp(dir=tmp_path, prefix="export-"))
    return out


def setup_marker_set() -> Any:
    from mocap import load_marker_set

    return load_marker_set("cmu")


if __name__ == "__main__":
    sys.exit(main())
