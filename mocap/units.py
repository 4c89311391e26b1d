"""The one convention used everywhere inside Marionette, and rotation maths in it.

Inside the package every quantity is in SI units: metres, seconds, radians, kilograms.
Quaternions are unit quaternions in **wxyz** order (MuJoCo's). The world is right-handed with
**Z up**; the built-in characters face +X with their left side towards +Y. Conversions from
other conventions (millimetres, Y-up files, degrees, xyzw) happen only in `mocap.io` readers and
writers.

All functions here are vectorised over leading dimensions: a quaternion array has shape
(..., 4) and a rotation-matrix array has shape (..., 3, 3).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

UP_AXIS = "z"
QUATERNION_ORDER = "wxyz"
GRAVITY_M_PER_S2 = 9.81

MM_PER_M = 1000.0
INCH_M = 0.0254

__all__ = [
    "GRAVITY_M_PER_S2",
    "INCH_M",
    "MM_PER_M",
    "QUATERNION_ORDER",
    "UP_AXIS",
    "axis_angle_to_quat",
    "axis_rotation_matrix",
    "euler_to_matrix",
    "matrix_to_euler",
    "matrix_to_quat",
    "quat_conjugate",
    "quat_identity",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_axis_angle",
    "quat_to_matrix",
]


def quat_identity(shape: tuple[int, ...] = ()) -> np.ndarray:
    """Identity rotations of the given leading shape, (..., 4) wxyz."""
    q = np.zeros((*shape, 4))
    q[..., 0] = 1.0
    return q


def quat_normalize(q: npt.ArrayLike) -> np.ndarray:
    """Unit quaternions with a non-negative w (one sign per rotation)."""
    arr = np.asarray(q, dtype=float)
    norm = np.linalg.norm(arr, axis=-1, keepdims=True)
    if np.any(norm == 0.0):
        raise ValueError("cannot normalise a zero quaternion")
    unit = arr / norm
    return np.where(unit[..., :1] < 0.0, -unit, unit)


def quat_conjugate(q: npt.ArrayLike) -> np.ndarray:
    """The inverse of unit quaternions."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: npt.ArrayLike, b: npt.ArrayLike) -> np.ndarray:
    """Hamilton product a * b (apply b first, then a)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) wxyz."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.empty((*q.shape[:-1], 3, 3))
    m[..., 0, 0] = 1 - 2 * (y * y + z * z)
    m[..., 0, 1] = 2 * (x * y - w * z)
    m[..., 0, 2] = 2 * (x * z + w * y)
    m[..., 1, 0] = 2 * (x * y + w * z)
    m[..., 1, 1] = 1 - 2 * (x * x + z * z)
    m[..., 1, 2] = 2 * (y * z - w * x)
    m[..., 2, 0] = 2 * (x * z - w * y)
    m[..., 2, 1] = 2 * (y * z + w * x)
    m[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return m


def matrix_to_quat(m: npt.ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4) wxyz, w >= 0, of rotation matrices (..., 3, 3).

    Uses the largest-diagonal branch (Shepperd's method) so it is accurate for every rotation.
    """
    m = np.asarray(m, dtype=float)
    flat = m.reshape(-1, 3, 3)
    q = np.empty((flat.shape[0], 4))
    trace = np.trace(flat, axis1=1, axis2=2)
    diag = np.stack([flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]], axis=1)
    branch = np.argmax(np.concatenate([trace[:, None], diag], axis=1), axis=1)
    for k in range(4):
        sel = branch == k
        if not np.any(sel):
            continue
        r = flat[sel]
        if k == 0:
            s = 2.0 * np.sqrt(1.0 + trace[sel])
            q[sel] = np.stack(
                [0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                 (r[:, 1, 0] - r[:, 0, 1]) / s], axis=1)
        elif k == 1:
            s = 2.0 * np.sqrt(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2])
            q[sel] = np.stack(
                [(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                 (r[:, 0, 2] + r[:, 2, 0]) / s], axis=1)
        elif k == 2:
            s = 2.0 * np.sqrt(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2])
            q[sel] = np.stack(
                [(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s,
                 (r[:, 1, 2] + r[:, 2, 1]) / s], axis=1)
        else:
            s = 2.0 * np.sqrt(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1])
            q[sel] = np.stack(
                [(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                 (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], axis=1)
    return quat_normalize(q).reshape(*m.shape[:-2], 4)


def quat_rotate(q: npt.ArrayLike, v: npt.ArrayLike) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def axis_angle_to_quat(rotvec: npt.ArrayLike) -> np.ndarray:
    """Quaternions (..., 4) of rotation vectors (..., 3) (axis times angle [rad])."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x -> 1/2 as x -> 0; the series keeps small angles exact to round-off.
    small = angle < 1e-8
    scale = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(half), rotvec * scale], axis=-1)


def quat_to_axis_angle(q: npt.ArrayLike) -> np.ndarray:
    """Rotation vectors (..., 3), angle in [0, pi], of unit quaternions (..., 4)."""
    q = quat_normalize(q)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    small = sin_half < 1e-12
    scale = np.where(small, 2.0, angle / np.where(small, 1.0, sin_half))
    return q[..., 1:] * scale


_AXES = {"x": 0, "y": 1, "z": 2}


def axis_rotation_matrix(axis: str, angle_rad: npt.ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the named axis ("x", "y" or "z") by angle_rad."""
    if axis not in _AXES:
        raise ValueError(f"axis must be 'x', 'y' or 'z'; got {axis!r}")
    angle_rad = np.asarray(angle_rad, dtype=float)
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    m = np.zeros((*np.shape(angle_rad), 3, 3))
    i = _AXES[axis]
    j, k = (i + 1) % 3, (i + 2) % 3
    m[..., i, i] = 1.0
    m[..., j, j] = c
    m[..., k, k] = c
    m[..., k, j] = s
    m[..., j, k] = -s
    return m


def euler_to_matrix(angles_rad: npt.ArrayLike, order: str) -> np.ndarray:
    """Rotation matrices from intrinsic Euler angles.

    Args:
        angles_rad: (..., 3) angles [rad], the i-th about the axis named by order[i].
        order: three axis letters, e.g. "zxy" for M = Rz @ Rx @ Ry (the BVH channel order:
            the first named rotation is outermost).
    """
    angles_rad = np.asarray(angles_rad, dtype=float)
    order = order.lower()
    if len(order) != 3 or any(a not in _AXES for a in order):
        raise ValueError(f"Euler order must be three of 'x', 'y', 'z'; got {order!r}")
    m = axis_rotation_matrix(order[0], angles_rad[..., 0])
    m = m @ axis_rotation_matrix(order[1], angles_rad[..., 1])
    return m @ axis_rotation_matrix(order[2], angles_rad[..., 2])


# Below this cos of the middle angle the first and last axes line up (gimbal lock; 1e-9 is
# 0.2 mdeg from it): the split between the first and the last angle is then a convention.
_GIMBAL_COS = 1e-9


def matrix_to_euler(m: npt.ArrayLike, order: str) -> np.ndarray:
    """Inverse of `euler_to_matrix` for orders with three distinct axes ((..., 3) [rad]).

    For M = R_i(a) R_j(b) R_k(c) (axes i, j, k; s = +1 when they are an even permutation of
    x, y, z, else -1): sin b = s M[i,k], tan a = -s M[j,k] / M[k,k], tan c = -s M[i,j] / M[i,i];
    a, c in (-pi, pi], b in [-pi/2, pi/2]. At gimbal lock (cos b below `_GIMBAL_COS`) only
    a + c or a - c is defined: c = 0 and a from the matrix's column j (R_i(a) e_j), so the
    angles still give the same rotation. Written out in numpy (scipy's `Rotation` costs a
    second of imports in every run that writes a BVH).
    """
    m = np.asarray(m, dtype=float)
    order = order.lower()
    if len(order) != 3 or len(set(order)) != 3 or any(a not in _AXES for a in order):
        raise ValueError(f"Euler order must be a permutation of 'xyz'; got {order!r}")
    i, j, k = ("xyz".index(a) for a in order)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    cos_b = np.hypot(m[..., i, i], m[..., i, j])
    b = np.arctan2(s * m[..., i, k], cos_b)
    locked = cos_b < _GIMBAL_COS
    a = np.where(locked, np.arctan2(s * m[..., k, j], m[..., j, j]),
                 np.arctan2(-s * m[..., j, k], m[..., k, k]))
    c = np.where(locked, 0.0, np.arctan2(-s * m[..., i, j], m[..., i, i]))
    return np.stack([a, b, c], axis=-1)
