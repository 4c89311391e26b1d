"""`robot.npz`: a robot's motion as a controller or a policy reads it (root pose, joint angles and
speeds in the model's joint order), at the capture rate or resampled to `[export] rate_hz`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["resample", "robot_arrays"]


def _slerp_rows(q0: np.ndarray, q1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """(N, 4) wxyz quaternions between rows of q0 and q1 (normalised lerp on the short arc)."""
    q1 = np.where(np.sum(q0 * q1, axis=1, keepdims=True) < 0.0, -q1, q1)
    out = (1.0 - frac)[:, None] * q0 + frac[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def resample(times_s: np.ndarray, values: np.ndarray, new_times_s: np.ndarray,
             quaternion: bool = False) -> np.ndarray:
    """(T', ...) values at `new_times_s` [s], linear between samples (quaternions: nlerp)."""
    idx = np.clip(np.searchsorted(times_s, new_times_s, side="right") - 1, 0,
                  len(times_s) - 2) if len(times_s) > 1 else np.zeros(len(new_times_s), int)
    if len(times_s) == 1:
        return np.repeat(values[:1], len(new_times_s), axis=0)
    span = times_s[idx + 1] - times_s[idx]
    frac = np.clip((new_times_s - times_s[idx]) / span, 0.0, 1.0)
    if quaternion:
        return _slerp_rows(values[idx], values[idx + 1], frac)
    f = frac.reshape(-1, *([1] * (values.ndim - 1)))
    return (1.0 - f) * values[idx] + f * values[idx + 1]


def robot_arrays(qpos: np.ndarray, layout: Mapping[str, Any], rate_hz: float,
                 out_rate_hz: float | None) -> dict[str, np.ndarray]:
    """The arrays of `robot.npz` from (T, nq) qpos of the robot's model.

    Returns root_pos_m (T', 3) [m], root_quat_wxyz (T', 4), dof_pos (T', n) [rad] and dof_vel
    (T', n) [rad/s] (central differences at the capture rate, then resampled), dof_names (n,)
    (the hinge joints in the model's order), rate_hz, time_s (T',) [s]; T' frames at
    `out_rate_hz` over the capture's span (the capture's own frames when None). A model
    without a free root has the root at the origin, unturned.
    """
    n_frames = qpos.shape[0]
    root = int(layout["root_qpos_adr"])
    if root >= 0:
        root_pos, root_quat = qpos[:, root:root + 3], qpos[:, root + 3:root + 7]
    else:
        root_pos = np.zeros((n_frames, 3))
        root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_frames, 1))
    dof_pos = qpos[:, np.asarray(layout["dof_qpos_adr"], dtype=int)]
    dof_vel = np.gradient(dof_pos, 1.0 / rate_hz, axis=0) if n_frames > 1 \
        else np.zeros_like(dof_pos)
    times = np.arange(n_frames) / rate_hz
    rate = rate_hz
    if out_rate_hz is not None and out_rate_hz != rate_hz:
        rate = float(out_rate_hz)
        new = np.arange(int(np.floor(times[-1] * rate + 1e-9)) + 1) / rate
        root_pos = resample(times, root_pos, new)
        root_quat = resample(times, root_quat, new, quaternion=True)
        dof_pos = resample(times, dof_pos, new)
        dof_vel = resample(times, dof_vel, new)
        times = new
    return {"root_pos_m": np.asarray(root_pos, dtype=float),
            "root_quat_wxyz": np.asarray(root_quat, dtype=float),
            "dof_pos": np.asarray(dof_pos, dtype=float),
            "dof_vel": np.asarray(dof_vel, dtype=float),
            "dof_names": np.array(list(layout["dof_names"]), dtype=str),
            "rate_hz": np.array(rate), "time_s": np.asarray(times, dtype=float)}
