"""The preview video: the stick figure (vectorised drawing), the MuJoCo render and its
fallback, and `[export] preview`/`preview_style`."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mocap.errors import ConfigError
from pipeline import export
from pipeline.preview import PreviewScene, preview_frames, render_preview
from pipeline.preview_render import RenderUnavailable, render_character_preview

BONE_BGR = np.array([60, 200, 255])


def two_bone_scene(n_frames: int = 60) -> PreviewScene:
    """A pelvis at 1 m with a leg to the floor, walking along +X; both feet planted."""
    t = np.arange(n_frames) / 120.0
    root = np.stack([0.5 * t, np.zeros_like(t), np.ones_like(t)], axis=1)
    joints = np.stack([root, root - [0, 0, 0.5], root - [0, 0, 1.0]], axis=1)
    ends = joints + [0.0, 0.0, -0.05]
    targets = joints + [0.05, 0.0, 0.0]
    targets[:, 1] = np.nan  # a target that is missing: not drawn
    return PreviewScene(joint_positions_m=joints, parents=np.array([-1, 0, 1]),
                        bone_ends_m=ends, targets_m=targets,
                        planted=np.ones((n_frames, 2), dtype=bool), foot_indices=(2, 2),
                        floor_height_m=0.0, rate_hz=120.0, title="stick")


def read_frame(path: Path, index: int) -> np.ndarray:
    cap = cv2.VideoCapture(str(path))
    cap.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, img = cap.read()
    cap.release()
    assert ok
    return img


def test_preview_frames_resample_to_the_video_rate() -> None:
    assert preview_frames(12, 120.0, 30.0).tolist() == [0, 4, 8]
    assert preview_frames(3, 30.0, 60.0).tolist() == [0, 1, 2]


def test_stick_preview_draws_the_bones_in_both_views(tmp_path: Path) -> None:
    path = tmp_path / "p.mp4"
    frames = render_preview(path, two_bone_scene(), fps=30.0, view_size_px=(160, 200))
    assert frames == 15 and path.is_file()
    img = read_frame(path, 5)
    assert img.shape == (200, 320, 3)
    bone = np.abs(img.astype(int) - BONE_BGR).sum(axis=2) < 60
    for view in (bone[:, :160], bone[:, 160:]):
        rows = np.flatnonzero(view.any(axis=1))
        assert rows.size and rows.max() - rows.min() > 60  # the leg, pelvis to floor
        cols = np.flatnonzero(view.any(axis=0))
        assert abs(cols.mean() - 80) < 10  # the camera follows the root: centred
    assert (img[0:150, :] < 60).mean() > 0.9  # the background stays dark


def render_model() -> str:
    return ("<mujoco><worldbody><geom name='floor' type='plane' size='0 0 0.05'/>"
            "<body name='pelvis' pos='0 0 1'><freejoint/>"
            "<geom type='capsule' size='0.1 0.4' rgba='0.7 0.6 0.5 1'/></body>"
            "</worldbody></mujoco>")


def test_render_preview_draws_the_character_or_says_why_not(tmp_path: Path) -> None:
    n = 24
    qpos = np.zeros((n, 7))
    qpos[:, 0] = np.linspace(0, 0.2, n)
    qpos[:, 2] = 1.0
    qpos[:, 3] = 1.0
    targets = np.zeros((n, 1, 3)) + [0.2, 0.0, 1.0]
    try:
        frames = render_character_preview(tmp_path / "r.mp4", render_model(), qpos, targets,
                                          120.0, fps=30.0, view_size_px=(120, 160))
    except RenderUnavailable as exc:
        pytest.skip(f"no OpenGL here: {exc}")
    assert frames == 6
    img = read_frame(tmp_path / "r.mp4", 3)
    assert img.shape == (160, 240, 3)
    body = (img[..., 2].astype(int) - img[..., 0]) > 20  # the warm capsule, not the floor
    assert body[:, :120].any() and body[:, 120:].any()


def test_render_falls_back_to_the_stick_figure_with_a_note(monkeypatch, tmp_path: Path,
                                                           caplog) -> None:
    import pipeline.preview_render as pr

    def no_gl(*_: object) -> None:
        raise RenderUnavailable("no OpenGL backend for MuJoCo's renderer (test)")

    monkeypatch.setattr(pr, "_gl_context", no_gl)
    called = {}

    def stick(path: Path, *args: object) -> int:
        called["path"] = path
        return 7

    monkeypatch.setattr(export, "_stick_preview", stick)
    monkeypatch.setattr(export, "write_bvh", lambda *a, **k: None)
    monkeypatch.setattr(export, "save_npz", lambda *a, **k: None)

    class Sim:
        mjcf_xml = render_model()
        qpos = np.zeros((4, 7))
        targets_m = landmarks_m = joint_positions_m = np.zeros((4, 0, 3))
        marker_names: tuple[str, ...] = ()
        planted = np.zeros((4, 2), dtype=bool)
        motion = type("M", (), {"rate_hz": 120.0})()

    class Rt:
        character = type("C", (), {"name": "c", "segment_names": ()})()

    _, report = export.run_export({"retarget": Rt(), "simulate": Sim()},
                                  export.ExportConfig(preview_style="render"), tmp_path)
    doc = report.to_dict()
    assert doc["preview_style"] == "stick" and doc["preview_frames"] == 7
    assert "fell back to 'stick'" in doc["preview_note"]
    assert called["path"] == tmp_path / "preview.mp4"
    assert any("fell back" in r.getMessage() for r in caplog.records)


def test_preview_settings_are_checked() -> None:
    assert export.ExportConfig().preview_style == "stick"
    with pytest.raises(ConfigError, match="preview_style"):
        export.ExportConfig(preview_style="raytrace")


def test_batch_draws_no_preview_unless_asked(tmp_path: Path) -> None:
    from pipeline import cli, setup, stages

    def preview(source: Path | None, overrides: list[str]) -> bool:
        config = setup.load_run_config(source, overrides, stages.STAGES,
                                       defaults=cli.BATCH_DEFAULTS)
        return bool(config["export"].preview)

    assert setup.load_run_config(None, [], stages.STAGES)["export"].preview  # run: drawn
    assert not preview(None, [])
    assert preview(None, ["export.preview=true"])
    toml = tmp_path / "run.toml"
    toml.write_text("[export]\npreview = true\n")
    assert preview(toml, [])


def test_the_background_encoder_writes_the_same_file_as_direct_writes(tmp_path, monkeypatch
                                                                      ) -> None:
    from pipeline import preview

    scene = two_bone_scene(90)
    render_preview(tmp_path / "threaded.mp4", scene)

    class Direct:
        def __init__(self, writer) -> None:
            self.writer = writer

        def blank(self, background):
            return background.copy()

        def write(self, frame) -> None:
            self.writer.write(frame)

        def close(self) -> None:
            pass

    monkeypatch.setattr(preview, "_BackgroundWriter", Direct)
    render_preview(tmp_path / "direct.mp4", scene)
    assert (tmp_path / "threaded.mp4").read_bytes() == (tmp_path / "direct.mp4").read_bytes()


def test_an_encoder_error_reaches_the_caller_and_leaves_no_file(tmp_path) -> None:
    from pipeline.preview import _BackgroundWriter

    class Failing:
        def write(self, frame) -> None:
            raise OSError("disk full")

    writer = _BackgroundWriter(Failing())
    writer.write(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(OSError, match="disk full"):
        writer.close()

    def broken_draw(*args, **kwargs):
        raise RuntimeError("drawing failed")

    import pipeline.preview as preview

    original = preview._draw_view
    preview._draw_view = broken_draw
    try:
        with pytest.raises(RuntimeError, match="drawing failed"):
            render_preview(tmp_path / "half.mp4", two_bone_scene(10))
    finally:
        preview._draw_view = original
    assert list(tmp_path.iterdir()) == []


def test_a_segment_ending_at_its_childs_joint_is_drawn_once() -> None:
    from pipeline.preview import _view

    scene = two_bone_scene()
    frames = np.arange(0, 60, 4)
    # Ends 5 cm below each joint: three segments of their own beside the two bones.
    assert _view(scene, frames, 0, False, 200.0, 160, 200).bones.shape[1] == 2 + 3
    ends = scene.bone_ends_m.copy()
    ends[:, 0], ends[:, 1] = scene.joint_positions_m[:, 1], scene.joint_positions_m[:, 2]
    joined = PreviewScene(**{**scene.__dict__, "bone_ends_m": ends})
    view = _view(joined, frames, 0, False, 200.0, 160, 200)
    assert view.bones.shape[1] == 2 + 1  # the pelvis and thigh segments are the two bones
    np.testing.assert_array_equal(view.bones[:, 2, 0], view.bones[:, 1, 1])  # the leaf's own


def test_the_preview_reads_back_with_its_frames_and_size(tmp_path: Path) -> None:
    path = tmp_path / "p.mp4"
    frames = render_preview(path, two_bone_scene(90))  # the default 2 x 360 x 400 px
    cap = cv2.VideoCapture(str(path))
    size = (cap.get(cv2.CAP_PROP_FRAME_WIDTH), cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    assert size == (720, 400) and cap.get(cv2.CAP_PROP_FRAME_COUNT) == frames == 23
    read = 0
    while cap.read()[0]:
        read += 1
    cap.release()
    assert read == frames


def test_aligned_frames_are_drawable_and_meet_opencvs_alignment() -> None:
    from pipeline.preview import _PAGE_BYTES, _SIMD_OVERRUN_BYTES, _aligned_frame

    for height, width in [(400, 720)] * 20 + [(7, 13), (200, 320)]:
        frame = _aligned_frame(height, width)
        assert frame.shape == (height, width, 3) and frame.dtype == np.uint8
        step = frame.strides[0]
        assert step % 32 == 0 and step >= 3 * width and frame.ctypes.data % 32 == 0
        end = frame.ctypes.data + height * step
        assert (end - _SIMD_OVERRUN_BYTES) // _PAGE_BYTES == \
            (end + _SIMD_OVERRUN_BYTES) // _PAGE_BYTES
        frame[...] = 0
        cv2.line(frame, (0, 0), (width - 1, height - 1), (255, 255, 255), 1)
        assert frame[0, 0].tolist() == [255, 255, 255]  # drawn in place, not on a copy


def test_frames_are_reused_only_once_the_encoder_has_written_them() -> None:
    import time

    from pipeline.preview import _BackgroundWriter

    class Slow:
        def __init__(self) -> None:
            self.values: list[int] = []

        def write(self, frame) -> None:
            time.sleep(0.002)  # slower than the drawer: the queue fills, frames come back
            self.values.append(int(frame[0, 0, 0]))
            assert (frame == frame[0, 0, 0]).all()

    slow, background = Slow(), np.zeros((6, 10, 3), np.uint8)
    writer = _BackgroundWriter(slow, depth=3)
    for i in range(40):
        frame = writer.blank(background)
        assert (frame == 0).all()
        frame[...] = i
        writer.write(frame)
    writer.close()
    assert slow.values == list(range(40))
    assert len(writer._frames) <= 3 + 2  # the queue's, the encoder's and the drawer's
