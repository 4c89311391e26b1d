"""Debug pictures for `marionette show STAGE`: drawn with OpenCV from a stage's output alone.

- estimate: the actor skeleton at rest (front and side) with its landmarks;
- retarget: the character at rest, and a timeline of the contact schedule;
- simulate: timelines of each foot's height above the floor (planted frames shaded) and of the
  landmark-to-target error.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from mocap import Skeleton

__all__ = ["estimate_images", "retarget_images", "rest_pose_image", "simulate_images",
           "timeline_image"]

_BG = 24
_COLOURS = ((60, 200, 255), (90, 220, 90), (255, 160, 60), (200, 120, 255))
_TEXT = (230, 230, 230)


def rest_pose_image(skeleton: Skeleton, size_px: tuple[int, int] = (360, 420)) -> np.ndarray:
    """Front (Y-Z) and side (X-Z) views of a skeleton's rest pose with its landmarks."""
    width, height = size_px
    joints = skeleton.rest_positions_m()
    ends = joints + np.stack([s.end_m for s in skeleton.segments])
    marks = skeleton.rest_landmarks_m()
    pts = np.concatenate([joints, ends, marks])
    z0, z1 = pts[:, 2].min(), pts[:, 2].max()
    span = max(z1 - z0, np.ptp(pts[:, 1]), np.ptp(pts[:, 0]), 0.1)
    scale = 0.9 * min(width, height) / span
    img = np.full((height, 2 * width, 3), _BG, np.uint8)
    parents = skeleton.parent_indices()
    for view, (axis, flip) in enumerate(((1, True), (0, False))):
        cx = width * view + width / 2

        def uv(p: np.ndarray, axis: int = axis, flip: bool = flip, cx: float = cx) -> tuple:
            h = -p[axis] if flip else p[axis]
            centre = pts[:, axis].mean() * (-1 if flip else 1)
            return (int(round(cx + (h - centre) * scale)),
                    int(round(height - 20 - (p[2] - z0) * scale)))

        for j, p in enumerate(parents):
            if p >= 0:
                cv2.line(img, uv(joints[p]), uv(joints[j]), _COLOURS[0], 2, cv2.LINE_AA)
            cv2.line(img, uv(joints[j]), uv(ends[j]), _COLOURS[0], 2, cv2.LINE_AA)
        for m in marks:
            cv2.circle(img, uv(m), 3, _COLOURS[1], -1, cv2.LINE_AA)
        cv2.putText(img, ("front", "side")[view], (width * view + 8, 18),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.5, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(img, f"{skeleton.name}: rest pose, {len(marks)} landmarks", (8, height - 4),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, _TEXT, 1, cv2.LINE_AA)
    return img


def timeline_image(series: Mapping[str, np.ndarray], rate_hz: float, *, title: str,
                   unit: str, shading: Sequence[np.ndarray] = (),
                   size_px: tuple[int, int] = (900, 260)) -> np.ndarray:
    """Line plot of named (T,) series against time; `shading` rows mark bool (T,) spans."""
    width, height = size_px
    img = np.full((height, width, 3), _BG, np.uint8)
    left, right, top, bottom = 60, 10, 24, 30
    values = np.concatenate([np.asarray(v, float).ravel() for v in series.values()])
    finite = values[np.isfinite(values)]
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if hi - lo < 1e-12:
        lo, hi = lo - 0.5, hi + 0.5
    n = max(len(next(iter(series.values()))), 2)
    x = left + np.arange(n) / (n - 1) * (width - left - right)

    def y(v: np.ndarray) -> np.ndarray:
        return top + (hi - v) / (hi - lo) * (height - top - bottom)

    band = (height - top - bottom) / max(len(shading), 1)
    for k, mask in enumerate(shading):
        mask = np.asarray(mask, bool)
        y0, y1 = int(top + k * band), int(top + (k + 1) * band)
        for t in np.flatnonzero(mask):
            cv2.line(img, (int(x[t]), y0), (int(x[t]), y1), (55, 55, 90), 1)
    for k, (name, v) in enumerate(series.items()):
        v = np.asarray(v, float)
        ok = np.isfinite(v)
        pts = np.stack([x[: len(v)], y(v)], axis=1)[ok].astype(np.int32)
        if len(pts) > 1:
            cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, _COLOURS[k % len(_COLOURS)], 1,
                          cv2.LINE_AA)
        cv2.putText(img, name, (left + 10 + 150 * k, top - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    _COLOURS[k % len(_COLOURS)], 1, cv2.LINE_AA)
    cv2.rectangle(img, (left, top), (width - right, height - bottom), (90, 90, 90), 1)
    for tick in (lo, hi):
        cv2.putText(img, f"{tick:.1f}", (4, int(y(np.array(tick))) + 4),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, _TEXT, 1, cv2.LINE_AA)
    cv2.putText(img, f"{title} [{unit}] over {n / rate_hz:.1f} s", (left, height - 8),
                cv2.FONT_HERSHEY_SIMPLEX, 0.45, _TEXT, 1, cv2.LINE_AA)
    return img


def estimate_images(output: Any) -> dict[str, np.ndarray]:
    return {"actor_rest_pose": rest_pose_image(output.skeleton)}


def retarget_images(output: Any) -> dict[str, np.ndarray]:
    out = output  # RetargetOutput
    planted = np.asarray(out.planted, bool)
    rate = out.targets.rate_hz
    return {
        "character_rest_pose": rest_pose_image(out.character),
        "contacts": timeline_image(
            {"left foot": planted[:, 0].astype(float), "right foot": planted[:, 1].astype(float)},
            rate, title="planted (shaded: left, then right)", unit="0/1",
            shading=(planted[:, 0], planted[:, 1])),
    }


def simulate_images(output: Any) -> dict[str, np.ndarray]:
    out = output  # SimulateOutput
    motion = out.motion
    names = list(motion.segment_names)
    joints = np.asarray(out.joint_positions_m)
    floor = float(out.floor_height_m)
    planted = np.asarray(out.planted, bool)
    images = {}
    if "l_foot" in names and "r_foot" in names:
        heights = {side: (joints[:, names.index(f"{side[0]}_foot"), 2] - floor) * 1e3
                   for side in ("left", "right")}
        images["ankle_heights"] = timeline_image(
            {"left ankle": heights["left"], "right ankle": heights["right"]}, motion.rate_hz,
            title="ankle height above the floor (shaded: planted left, then right)", unit="mm",
            shading=(planted[:, 0], planted[:, 1]))
    err = np.linalg.norm(np.asarray(out.landmarks_m) - np.asarray(out.targets_m), axis=-1)
    with np.errstate(invalid="ignore"):
        per_frame = np.nanmean(err, axis=1) * 1e3
    images["marker_error"] = timeline_image({"mean landmark error": per_frame}, motion.rate_hz,
                                            title="landmark-to-target error", unit="mm")
    return images
