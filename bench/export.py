"""The export stage's time with and without the preview video, against the simulate stage's
time, measured in one process on one trial (issue 12: the stick preview adds <= 0.5x the
simulate stage).

    .venv/bin/python bench/export.py [--markers FILE] [--character NAME] [--repeat N]
                                     [--render] [--breakdown] [--preview-fps HZ]

Runs the pipeline up to simulate once into a temporary cache, then times, interleaved,
`--repeat` times each: the simulate stage itself (its `run`, from the cached retarget
output), the export stage with `preview = false`, with the stick figure, and (`--render`)
with MuJoCo's render. Prints medians [s], CPU seconds of this process beside them, and the
preview's growth of the export as a share of the simulate stage. `--breakdown` also times the
stick preview's two halves apart: its drawing alone (frames drawn and dropped) and its
encoding alone (the same frames, drawn beforehand and held in memory, written by the
preview's writer, and as many copies of its first frame: what the encoder costs for a still
picture), with the video's size. `--preview-fps` times the previews at another
`[export] preview_fps` than the default.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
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
    parser.add_argument("--breakdown", action="store_true",
                        help="also time the stick preview's drawing and encoding apart")
    parser.add_argument("--preview-fps", type=float, default=export.ExportConfig().preview_fps,
                        help="[export] preview_fps of the timed previews [Hz]")
    args = parser.parse_args()
    with_preview = export.ExportConfig(preview_fps=args.preview_fps)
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

        def stick_export() -> Any:
            stick_out.append(fresh(tmp_path))
            return export.run_export(deps, with_preview, stick_out[-1])

        cases: dict[str, Callable[[], Any]] = {
            "simulate stage": lambda: sim_stage.run(sim_inputs, sim_config),
            "export, preview off": lambda: export.run_export(
                deps, export.ExportConfig(preview=False), fresh(tmp_path)),
            "export, stick preview": stick_export,
        }
        if args.render:
            cases["export, render preview"] = lambda: export.run_export(
                deps, dataclasses.replace(with_preview, preview_style="render"), fresh(tmp_path))
        if args.breakdown:
            cases.update(breakdown_cases(deps, with_preview, tmp_path))
        for fn in cases.values():  # warm-up: imports, first-call costs
            fn()
        wall: dict[str, list[float]] = {k: [] for k in cases}
        cpu: dict[str, list[float]] = {k: [] for k in cases}
        for _ in range(args.repeat):
            for name, fn in cases.items():
                w, c = timed(fn)
                wall[name].append(w)
                cpu[name].append(c)
        video = stick_out[-1] / "preview.mp4"
        about_video = describe_video(video)
        if args.breakdown:
            same = encoded_out[-1].read_bytes() == video.read_bytes()
            about_video += f"; encoding only wrote the same bytes: {same}"
    n_frames = sim.qpos.shape[0]
    print(f"trial {args.markers} onto {args.character}: {n_frames} frames; medians of "
          f"{args.repeat}, interleaved; preview at {args.preview_fps:g} fps")
    print(f"{'':<26}{'wall s':>9}{'cpu s':>9}")
    med = {k: statistics.median(v) for k, v in wall.items()}
    for name in cases:
        print(f"{name:<26}{med[name]:>9.3f}{statistics.median(cpu[name]):>9.3f}")
    base, simulate_s = med["export, preview off"], med["simulate stage"]
    for name in cases:
        if name.startswith("export, ") and name != "export, preview off":
            grow = med[name] - base
            print(f"{name}: grows the export by {grow:.3f} s = {grow / simulate_s:.2f}x the "
                  "simulate stage")
    print(f"stick preview.mp4: {about_video}")
    return 0


stick_out: list[Path] = []  # the stick cases' output folders, the last one read back
encoded_out: list[Path] = []


def breakdown_cases(deps: dict[str, Any], config: export.ExportConfig, tmp_path: Path
                    ) -> dict[str, Callable[[], Any]]:
    """The stick preview's drawing alone and its encoding alone, on the trial's scene."""
    from pipeline import preview

    scenes: list[Any] = []
    real_render = preview.render_preview

    def capture(path: Path, scene: Any, **kwargs: Any) -> int:
        scenes.append((scene, kwargs))
        return 0

    preview.render_preview = capture  # export._stick_preview imports it when called
    try:
        export.run_export(deps, config, fresh(tmp_path))
    finally:
        preview.render_preview = real_render
    scene, kwargs = scenes[0]
    frames: list[Any] = []
    size: list[tuple[int, int]] = []

    class Sink:
        def __init__(self, keep: bool) -> None:
            self.keep = keep

        def blank(self, background: Any) -> Any:
            return background.copy()

        def write(self, frame: Any) -> None:
            if self.keep:
                frames.append(frame)

    @contextlib.contextmanager
    def sink_writer(path: Path, fps: float, size_px: tuple[int, int], keep: bool = False
                    ) -> Any:
        size.append(size_px)
        yield Sink(keep)

    def draw_only(keep: bool = False) -> None:
        real_writer = preview.video_writer
        preview.video_writer = lambda *a: sink_writer(*a, keep=keep)  # type: ignore[assignment]
        try:
            real_render(tmp_path / "unused.mp4", scene, **kwargs)
        finally:
            preview.video_writer = real_writer

    draw_only(keep=True)  # the frames the encoding case writes
    fps = kwargs.get("fps", 30.0)

    def encode_only() -> None:
        out = fresh(tmp_path) / "preview.mp4"
        with preview.video_writer(out, fps, size[0]) as writer:
            for frame in frames:
                writer.write(frame)
        encoded_out.append(out)

    def encode_still() -> None:  # the same number of frames, all the first one
        with preview.video_writer(fresh(tmp_path) / "preview.mp4", fps, size[0]) as writer:
            for _ in frames:
                writer.write(frames[0])

    return {"stick: drawing only": draw_only, "stick: encoding only": encode_only,
            "stick: encoding, still": encode_still}


def describe_video(path: Path) -> str:
    """Its size, and the frames and picture size OpenCV reads back from it."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("ascii", "replace")
    n_read = 0
    while cap.read()[0]:
        n_read += 1
    cap.release()
    return (f"{path.stat().st_size / 1e6:.2f} MB, {fourcc}, {n_read} frames of "
            f"{width}x{height} px read back")


def fresh(tmp_path: Path) -> Path:
    out = Path(tempfile.mkdtemp(dir=tmp_path, prefix="export-"))
    return out


def setup_marker_set() -> Any:
    from mocap import load_marker_set

    return load_marker_set("cmu")


if __name__ == "__main__":
    sys.exit(main())
