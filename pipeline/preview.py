"""A stick-figure preview video drawn with OpenCV: front and side views side by side.

The character's bones are drawn from joint to child joint, its marker targets as dots, and a
planted foot as a filled square on the floor line. The camera follows the root horizontally.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mocap.errors import FileFormatError
from mocap.io.atomic import atomic_path

__all__ = ["PreviewScene", "render_preview"]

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


def _project(points_m: np.ndarray, horizontal_axis: int, flip: bool, centre_m: float,
             floor_m: float, px_per_m: float, width: int, height: int) -> np.ndarray:
    h = points_m[..., horizontal_axis] - centre_m
    if flip:
        h = -h
    u = width / 2 + h * px_per_m
    v = height - 30 - (points_m[..., 2] - floor_m) * px_per_m
    return np.stack([u, v], axis=-1)


def _draw_view(img: np.ndarray, scene: PreviewScene, t: int, horizontal_axis: int, flip: bool,
               px_per_m: float, label: str) -> None:
    height, width = img.shape[:2]
    joints = scene.joint_positions_m[t]
    centre = float(joints[0, horizontal_axis])
    floor = scene.floor_height_m
    proj = lambda p: _project(p, horizontal_axis, flip, centre, floor, px_per_m, width, height)  # noqa: E731
    floor_v = int(round(height - 30))
    cv2.line(img, (0, floor_v), (width, floor_v), _FLOOR_BGR, 1, cv2.LINE_AA)
    pj = proj(joints)
    pe = proj(scene.bone_ends_m[t])
    for j, p in enumerate(scene.parents):
        if p >= 0:
            cv2.line(img, tuple(np.round(pj[p]).astype(int)), tuple(np.round(pj[j]).astype(int)),
                     _BONE_BGR, 2, cv2.LINE_AA)
        cv2.line(img, tuple(np.round(pj[j]).astype(int)), tuple(np.round(pe[j]).astype(int)),
                 _BONE_BGR, 2, cv2.LINE_AA)
    targets = scene.targets_m[t]
    seen = ~np.isnan(targets).any(axis=1)
    for uv in proj(targets[seen]):
        cv2.circle(img, tuple(np.round(uv).astype(int)), 2, _TARGET_BGR, -1, cv2.LINE_AA)
    for side, j in enumerate(scene.foot_indices):
        if scene.planted[t, side]:
            u = int(round(pj[j, 0]))
            cv2.rectangle(img, (u - 6, floor_v - 3), (u + 6, floor_v + 3), _PLANTED_BGR, -1)
    cv2.putText(img, label, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT_BGR, 1, cv2.LINE_AA)


def render_preview(path: str | Path, scene: PreviewScene, *, fps: float = 30.0,
                   view_size_px: tuple[int, int] = (360, 400)) -> int:
    """Write an mp4 (front | side view) of the scene, resampled to `fps`; returns frames written.

    The file is written to a temporary name and renamed, so no half-written video is left.
    """
    path = Path(path)
    n_frames = scene.joint_positions_m.shape[0]
    if n_frames == 0:
        raise FileFormatError(f"{path}: nothing to draw (zero frames)")
    width, height = view_size_px
    extent_m = float(np.nanmax(scene.joint_positions_m[..., 2]) - scene.floor_height_m)
    px_per_m = 0.8 * (height - 40) / max(extent_m, 0.2)
    step = max(scene.rate_hz / fps, 1e-9)
    frame_ids = np.unique(np.clip(np.round(np.arange(0, n_frames, step)).astype(int), 0,
                                  n_frames - 1))
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*"mp4v"), fps,
                                 (2 * width, height))
        try:
            if not writer.isOpened():
                raise FileFormatError(f"{path}: OpenCV cannot open an mp4 writer here")
            for t in frame_ids:
                img = np.full((height, 2 * width, 3), 24, dtype=np.uint8)
                # Front view: looking at the character's face (along -X), its left on the
                # image right.
                _draw_view(img[:, :width], scene, int(t), horizontal_axis=1, flip=True,
                           px_per_m=px_per_m, label="front")
                # Side view: looking from the character's right (along +Y), forward to the
                # right.
                _draw_view(img[:, width:], scene, int(t), horizontal_axis=0, flip=False,
                           px_per_m=px_per_m, label="side")
                stamp = f"{scene.title}  t = {t / scene.rate_hz:6.2f} s"
                cv2.putText(img, stamp, (8, height - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            _TEXT_BGR, 1, cv2.LINE_AA)
                writer.write(img)
        finally:
            writer.release()
    return len(frame_ids)
