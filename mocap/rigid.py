"""Rigid-body maths shared by the stages: rotations, weighted Kabsch, hinge angles.

Every function takes leading batch dimensions: rotations are (..., 3, 3), vectors (..., 3),
quaternions (..., 4) wxyz, point sets (..., N, 3) with weights (..., N) (0 = missing point).
"""

from __future__ import annotations

import numpy as np

from mocap.units import matrix_to_quat, quat_to_axis_angle

__all__ = [
    "hinge_angle_rad",
    "kabsch",
    "kabsch_rotation",
    "min_rotation",
    "quat_hinge_angle_rad",
    "rotation_power",
    "skew",
    "so3_exp",
    "so3_log",
]

# Below this angle [rad] the Rodrigues coefficients use their Taylor series (exact to round-off).
_SMALL_ANGLE_RAD = 1e-6
# A weighted point set whose second singular value is below this fraction of the first is
# (nearly) collinear: the rotation about that line is not determined.
_COLLINEAR_RATIO = 1e-3


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices: skew(a) @ b == cross(a, b)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def so3_exp(w: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of rotation vectors w (..., 3) [rad] (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    k = skew(w)
    return np.eye(3) + a * k + b * (k @ k)


def so3_log(r: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vectors [rad], angle in [0, pi], of rotation matrices (..., 3, 3)."""
    r = np.asarray(r, dtype=float)
    # The quaternion route is accurate near both 0 and pi (Shepperd's branch choice).
    return quat_to_axis_angle(matrix_to_quat(r))


def rotation_power(r: np.ndarray, fraction: float) -> np.ndarray:
    """The rotation about the same axis by `fraction` of the angle (e.g. 0.5: the half rotation)."""
    return so3_exp(fraction * so3_log(r))


def kabsch_rotation(cross_covariance: np.ndarray) -> np.ndarray:
    """(..., 3, 3) proper rotations R maximising tr(R H) for cross-covariances H = sum a b^T
    (..., 3, 3) of centred point pairs (a in the body, b in the world): the core of `kabsch`
    for callers that centre and weight the points themselves."""
    return _kabsch_rotation(np.asarray(cross_covariance, dtype=float))[0]


def _kabsch_rotation(h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation of `kabsch_rotation` and the singular values (..., 3) of H."""
    u, s, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ np.swapaxes(u, -1, -2)))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones((*d.shape, 3))
    diag[..., 2] = d
    return np.swapaxes(vt, -1, -2) @ (diag[..., :, None] * np.swapaxes(u, -1, -2)), s


def kabsch(ref: np.ndarray, obs: np.ndarray, weights: np.ndarray,
           with_translation: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted rigid transform taking reference points onto observed points.

    Minimises sum_i w_i |R ref_i + t - obs_i|^2 per batch entry.

    Args:
        ref: (..., N, 3) or (N, 3) points in the body frame [m].
        obs: (..., N, 3) observed points in the world [m]; NaN allowed where the weight is 0.
        weights: (..., N) non-negative weights (0 = point missing).
        with_translation: False fits a rotation about the origin only (t = 0), e.g. when the
            body's origin (a joint) is pinned at the world origin of `obs`.

    Returns:
        R (..., 3, 3), t (..., 3) and ok (...) bool: False where the weighted points do not
        determine a rotation (fewer than three points off one line, counting the origin when
        `with_translation` is False); R is identity and t the weighted centroid (or 0) there.
    """
    obs = np.asarray(obs, dtype=float)
    w = np.asarray(weights, dtype=float)
    ref = np.broadcast_to(np.asarray(ref, dtype=float), obs.shape)
    w = np.where(np.isfinite(obs).all(axis=-1), w, 0.0)
    obs0 = np.where(w[..., None] > 0, obs, 0.0)
    wsum = w.sum(axis=-1)
    safe_sum = np.where(wsum > 0, wsum, 1.0)
    if with_translation:
        mu_ref = np.einsum("...n,...ni->...i", w, ref) / safe_sum[..., None]
        mu_obs = np.einsum("...n,...ni->...i", w, obs0) / safe_sum[..., None]
    else:
        mu_ref = np.zeros((*obs.shape[:-2], 3))
        mu_obs = np.zeros((*obs.shape[:-2], 3))
    a = ref - mu_ref[..., None, :]
    b = obs0 - mu_obs[..., None, :]
    h = np.einsum("...n,...ni,...nj->...ij", w, a, b)  # sum w a b^T
    rot, s = _kabsch_rotation(h)
    # Conditioning from the reference geometry alone: its second principal spread.
    spread = np.einsum("...n,...ni,...nj->...ij", w, a, a)
    ev = np.linalg.eigvalsh(spread)
    ok = (ev[..., 1] > _COLLINEAR_RATIO**2 * np.maximum(ev[..., 2], 1e-300)) & (ev[..., 2] > 0)
    ok &= s[..., 1] > 0
    rot = np.where(ok[..., None, None], rot, np.eye(3))
    t = mu_obs - np.einsum("...ij,...j->...i", rot, mu_ref)
    return rot, t, ok


def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(..., 3, 3) smallest rotations taking directions a onto directions b (..., 3).

    a and b need not be unit length (they must not be zero); opposite directions give a half
    turn about an axis perpendicular to a.
    """
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    sin = np.linalg.norm(axis, axis=-1)
    cos = np.einsum("...i,...i->...", a, b)
    angle = np.arctan2(sin, cos)
    unit = axis / np.where(sin > 1e-12, sin, 1.0)[..., None]
    # Antiparallel directions: turn by pi about any axis perpendicular to a.
    anti = (sin <= 1e-12) & (cos < 0)
    if np.any(anti):
        helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]),
                          np.array([0.0, 1.0, 0.0]))
        perp = np.cross(a, helper)
        perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
        unit = np.where(anti[..., None], perp, unit)
    return so3_exp(unit * angle[..., None])


def quat_hinge_angle_rad(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle [rad] of the twist of rotations q (..., 4) wxyz about a unit axis (3,)
    (the part of the rotation about other axes is dropped)."""
    return 2.0 * np.arctan2(q[..., 1:] @ axis, q[..., 0])


def hinge_angle_rad(r: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed angle [rad] of the twist of rotations r (..., 3, 3) about a unit axis (3,)."""
    return quat_hinge_angle_rad(matrix_to_quat(r), axis)
