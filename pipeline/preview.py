"""A stick-figure preview video drawn with OpenCV: front and side views side by side.

The character's bones are drawn from joint to child joint, its marker targets as dots, and a
planted foot as a filled square on the floor line. The camera follows the root horizontally.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from mocap.errors import FileFormatError
from mocap.io.atomic import atomic_path

__all__ = ["PreviewScene", "preview_frames", "render_preview", "video_writer"]

_BONE_BGR = (60, 200, 255)
_TARGET_BGR = (90, 220, 90)
_PLANTED_BGR = (40, 40, 230)
_FLOOR_BGR = (120, 120, 120)
_TEXT_BGR = (230, 230, 230)


@dataclass(frozen=True)
class PreviewScene:
    """What the preview draws.

    Attributes:
        joint_positions_m: (T, J, 3) world joint positions [m].
        parents: (J,) parent index of each joint, -1 for the root.
        bone_ends_m: (T, J, 3) far end of each segment (drawn for leaves); may equal joints.
        targets_m: (T, M, 3) marker targets [m]; NaN ones are not drawn.
        planted: (T, 2) bool left/right foot contact.
        foot_indices: (left, right) joint index of each foot.
        floor_height_m: floor height [m].
        rate_hz: frame rate of the data [Hz].
        title: text drawn in the corner.
    """

    joint_positions_m: np.ndarray
    parents: np.ndarray
    bone_ends_m: np.ndarray
    targets_m: np.ndarray
    planted: np.ndarray
    foot_indices: tuple[int, int]
    floor_height_m: float
    rate_hz: float
    title: str = ""


def _project(points_m: np.ndarray, horizontal_axis: int, flip: bool, centre_m: np.ndarray,
             floor_m: float, px_per_m: float, width: int, height: int) -> np.ndarray:
    """Pixel (u, v) of points (F, N, 3) [m], each frame about its own centre (F,) [m]."""
    h = points_m[..., horizontal_axis] - centre_m[:, None]
    if flip:
        h = -h
    u = width / 2 + h * px_per_m
    v = height - 30 - (points_m[..., 2] - floor_m) * px_per_m
    return np.stack([u, v], axis=-1)


def _pixels(uv: np.ndarray) -> np.ndarray:
    """Rounded int32 pixels; points far off the picture are clamped (OpenCV clips lines to
    the picture itself, and its coordinates must fit in int32)."""
    return np.round(np.clip(uv, -1e6, 1e6)).astype(np.int32)


@dataclass(frozen=True)
class _View:
    """One view's pixels for every drawn frame, computed at once."""

    bones: np.ndarray    # (F, B, 2, 2) int32: each bone's two ends
    targets: np.ndarray  # (F, M, 2, 2) int32: each target twice (a dot); NaN ones: not drawn
    seen: np.ndarray     # (F, M) bool: target drawn
    feet_u: np.ndarray   # (F, 2) int32: u of each foot's joint


def _view(scene: PreviewScene, frames: np.ndarray, horizontal_axis: int, flip: bool,
          px_per_m: float, width: int, height: int) -> _View:
    joints = scene.joint_positions_m[frames]
    centre = joints[:, 0, horizontal_axis]
    args = (horizontal_axis, flip, centre, scene.floor_height_m, px_per_m, width, height)
    pj = _pixels(_project(joints, *args))
    pe = _pixels(_project(scene.bone_ends_m[frames], *args))
    parents = np.asarray(scene.parents)
    child = np.flatnonzero(parents >= 0)
    # Joint to child joint, then each joint to its segment's far end where that is another
    # line: a segment ending at one of its children's joints in every drawn frame (same
    # pixels) is that bone already, and drawing it twice only darkens its anti-aliased edge.
    ends_at_child = np.zeros(len(parents), dtype=bool)
    for c in child:
        ends_at_child[parents[c]] |= bool((pe[:, parents[c]] == pj[:, c]).all())
    own = np.flatnonzero(~ends_at_child)
    bones = np.concatenate([np.stack([pj[:, parents[child]], pj[:, child]], axis=2),
                            np.stack([pj[:, own], pe[:, own]], axis=2)], axis=1)
    targets = scene.targets_m[frames]
    seen = ~np.isnan(targets).any(axis=2)
    pt = _pixels(_project(np.where(seen[..., None], targets, 0.0), *args))
    return _View(bones, np.stack([pt, pt], axis=2), seen,
                 pj[:, list(scene.foot_indices), 0])


def _background(width: int, height: int, labels: tuple[str, ...]) -> np.ndarray:
    """The picture every frame starts from: the views' floor lines and labels."""
    img = np.full((height, len(labels) * width, 3), 24, dtype=np.uint8)
    floor_v = int(round(height - 30))
    for i, label in enumerate(labels):
        view = img[:, i * width:(i + 1) * width]
        cv2.line(view, (0, floor_v), (width, floor_v), _FLOOR_BGR, 1, cv2.LINE_AA)
        cv2.putText(view, label, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT_BGR, 1,
                    cv2.LINE_AA)
    return img


def _draw_view(img: np.ndarray, view: _View, i: int, planted: np.ndarray) -> None:
    """Frame i of a view: all bones in one call, all targets in one call, planted feet."""
    height = img.shape[0]
    floor_v = int(round(height - 30))
    cv2.polylines(img, view.bones[i], False, _BONE_BGR, 2, cv2.LINE_AA)
    dots = view.targets[i][view.seen[i]]
    if len(dots):  # a zero-length thick line: the dot of radius 2 px
        cv2.polylines(img, dots, False, _TARGET_BGR, 4, cv2.LINE_AA)
    for side in range(2):
        if planted[side]:
            u = int(view.feet_u[i, side])
            cv2.rectangle(img, (u - 6, floor_v - 3), (u + 6, floor_v + 3), _PLANTED_BGR, -1)


def preview_frames(n_frames: int, rate_hz: float, fps: float) -> np.ndarray:
    """The data frames a preview at `fps` shows (nearest frame to each video time)."""
    step = max(rate_hz / fps, 1e-9)
    return np.unique(np.clip(np.round(np.arange(0, n_frames, step)).astype(int), 0,
                             n_frames - 1))


# OpenCV's FFmpeg writer copies a frame into an aligned buffer of its own before converting
# it unless its row step is a multiple of 32 bytes and its end lies 32 bytes or more from a
# 4 KiB page boundary (SIMD reads run past the end); a 720 px BGR row is 2160 bytes, so every
# frame of the default preview was copied once more on the encoder's thread.
_ROW_ALIGN_BYTES = 64
_PAGE_BYTES = 4096
_SIMD_OVERRUN_BYTES = 32
# A keyframe every 2 s instead of OpenCV's default of every 12 frames: the picture is the
# same, the demo's video ~9% smaller, and a seeking player decodes at most 2 s to a frame.
_KEYFRAME_INTERVAL_S = 2.0


def _aligned_frame(height: int, width: int) -> np.ndarray:
    """An uninitialised (height, width, 3) uint8 frame that OpenCV's writer encodes in place."""
    step = -(-3 * width // _ROW_ALIGN_BYTES) * _ROW_ALIGN_BYTES
    raw = np.empty(height * step + 2 * _PAGE_BYTES, dtype=np.uint8)
    start = -raw.ctypes.data % _ROW_ALIGN_BYTES
    end = raw.ctypes.data + start + height * step
    if (end + _SIMD_OVERRUN_BYTES) % _PAGE_BYTES < 2 * _SIMD_OVERRUN_BYTES:
        start += _ROW_ALIGN_BYTES  # the end moves off the page boundary
    frame: np.ndarray = np.lib.stride_tricks.as_strided(
        raw[start:], shape=(height, width, 3), strides=(step, 3, 1), writeable=True)
    return frame


class _BackgroundWriter:
    """Hands frames to an OpenCV writer running on its own thread (OpenCV drops the GIL while
    it encodes), so drawing the next frame overlaps encoding this one; frames keep their order.
    `write` re-raises the writer thread's error, `close` waits for the last frame.

    `blank(background)` gives the drawer a frame to draw on: one the encoder has written (at
    most `depth` + 2 exist), or a new one, aligned so that OpenCV does not copy it again."""

    def __init__(self, writer: Any, depth: int = 8) -> None:
        self._writer = writer
        self._queue: queue.Queue[np.ndarray | None] = queue.Queue(maxsize=depth)
        self._spare: queue.SimpleQueue[np.ndarray] = queue.SimpleQueue()
        self._frames: list[np.ndarray] = []  # those `blank` made, reused once written
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._drain, name="preview-encoder",
                                        daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while (frame := self._queue.get()) is not None:
            if self._error is None:
                try:
                    self._writer.write(frame)
                except BaseException as exc:  # re-raised on the caller's thread
                    self._error = exc
            if any(frame is own for own in self._frames):
                self._spare.put(frame)

    def blank(self, background: np.ndarray) -> np.ndarray:
        """A frame holding a copy of `background` (height, width, 3), to draw on and `write`."""
        try:
            frame = self._spare.get_nowait()
        except queue.Empty:
            frame = _aligned_frame(*background.shape[:2])
            self._frames.append(frame)
        np.copyto(frame, background)
        return frame

    def write(self, frame: np.ndarray) -> None:
        if self._error is not None:
            raise self._error
        self._queue.put(frame)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error


@contextlib.contextmanager
def video_writer(path: Path, fps: float, size_px: tuple[int, int]) -> Iterator[Any]:
    """An mp4 writer (`write(bgr_frame)`, `blank(background)`) to a temporary name, renamed
    into `path` when the block ends without an error, so no half-written video is left.
    Frames are encoded (MPEG-4 part 2, `mp4v`, a keyframe every 2 s) on a second thread
    while the caller draws the next (`_BackgroundWriter`).

    OpenCV runs on one thread per call meanwhile: its colour conversion spread over threads
    costs ~1.6x the CPU time for the same wall time on two cores (and a batch worker has one).
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    keyframe_every = max(1, round(_KEYFRAME_INTERVAL_S * fps))
    try:
        with atomic_path(path, suffix=".mp4") as tmp:
            writer = cv2.VideoWriter(str(tmp), cv2.CAP_FFMPEG, cv2.VideoWriter.fourcc(*"mp4v"),
                                     fps, size_px,
                                     [cv2.VIDEOWRITER_PROP_GOP_SIZE, keyframe_every])
            try:
                if not writer.isOpened():
                    raise FileFormatError(f"{path}: OpenCV cannot open an mp4 writer here")
                background = _BackgroundWriter(writer)
                try:
                    yield background
                finally:
                    background.close()
            finally:
                writer.release()
    finally:
        cv2.setNumThreads(threads)


def render_preview(path: str | Path, scene: PreviewScene, *, fps: float = 30.0,
                   view_size_px: tuple[int, int] = (360, 400)) -> int:
    """Write an mp4 (front | side view) of the scene, resampled to `fps`; returns frames written.

    The background (floor lines, labels) is drawn once; per frame, each view's bones are one
    `cv2.polylines` call and its marker targets another. The file is written to a temporary
    name and renamed, so no half-written video is left.
    """
    path = Path(path)
    n_frames = scene.joint_positions_m.shape[0]
    if n_frames == 0:
        raise FileFormatError(f"{path}: nothing to draw (zero frames)")
    width, height = view_size_px
    extent_m = float(np.nanmax(scene.joint_positions_m[..., 2]) - scene.floor_height_m)
    px_per_m = 0.8 * (height - 40) / max(extent_m, 0.2)
    frame_ids = preview_frames(n_frames, scene.rate_hz, fps)
    # Front view: looking at the character's face (along -X), its left on the image right.
    # Side view: looking from the character's right (along +Y), forward to the right.
    views = (_view(scene, frame_ids, 1, True, px_per_m, width, height),
             _view(scene, frame_ids, 0, False, px_per_m, width, height))
    background = _background(width, height, ("front", "side"))
    planted = np.asarray(scene.planted, dtype=bool)[frame_ids]
    with video_writer(path, fps, (2 * width, height)) as writer:
        for i, t in enumerate(frame_ids):
            img = writer.blank(background)
            for k, view in enumerate(views):
                _draw_view(img[:, k * width:(k + 1) * width], view, i, planted[i])
            stamp = f"{scene.title}  t = {t / scene.rate_hz:6.2f} s"
            cv2.putText(img, stamp, (8, height - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        _TEXT_BGR, 1, cv2.LINE_AA)
            writer.write(img)
    return len(frame_ids)
