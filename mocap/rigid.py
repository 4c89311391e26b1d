"""Rigid-body maths shared by the stages: rotations, weighted Kabsch, hinge angles.

Every function takes leading batch dimensions: rotations are (..., 3, 3), vectors (..., 3),
quaternions (..., 4) wxyz, point sets (..., N, 3) with weights (..., N) (0 = missing point).
"""

from __future__ import annotations

import numpy as np

from mocap.units import matrix_to_quat, quat_to_axis_angle, quat_to_matrix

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
# Newton's method on Horn's characteristic polynomial (`_kabsch_rotation`): at most this many
# steps (from the upper bound it takes 5-12 on marker clusters), stopping once no step moves
# a root by more than this fraction of it.
_NEWTON_ITERATIONS = 60
_NEWTON_REL_STEP = 1e-15
# The largest eigenvalue counts as repeated where its adjugate column is below this fraction of
# the eigenvalue cubed (a simple root with a gap g to the next leaves a column of order g l^2).
_SIMPLE_ROOT_RATIO = 1e-9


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
    return _kabsch_rotation(np.asarray(cross_covariance, dtype=float))


def _det3(m: np.ndarray) -> np.ndarray:
    """Determinants of (..., 3, 3) matrices, written out (no LAPACK call per matrix)."""
    return (m[..., 0, 0] * (m[..., 1, 1] * m[..., 2, 2] - m[..., 1, 2] * m[..., 2, 1])
            - m[..., 0, 1] * (m[..., 1, 0] * m[..., 2, 2] - m[..., 1, 2] * m[..., 2, 0])
            + m[..., 0, 2] * (m[..., 1, 0] * m[..., 2, 1] - m[..., 1, 1] * m[..., 2, 0]))


def _horn_matrix(h: np.ndarray) -> np.ndarray:
    """Horn's (1987) symmetric 4x4 matrix N of H: q^T N q = tr(R(q) H) for unit quaternions
    q (wxyz), so the best rotation is the eigenvector of N's largest eigenvalue."""
    sxx, sxy, sxz = h[..., 0, 0], h[..., 0, 1], h[..., 0, 2]
    syx, syy, syz = h[..., 1, 0], h[..., 1, 1], h[..., 1, 2]
    szx, szy, szz = h[..., 2, 0], h[..., 2, 1], h[..., 2, 2]
    n = np.empty((*h.shape[:-2], 4, 4))
    n[..., 0, 0] = sxx + syy + szz
    n[..., 1, 1] = sxx - syy - szz
    n[..., 2, 2] = -sxx + syy - szz
    n[..., 3, 3] = -sxx - syy + szz
    n[..., 0, 1] = n[..., 1, 0] = syz - szy
    n[..., 0, 2] = n[..., 2, 0] = szx - sxz
    n[..., 0, 3] = n[..., 3, 0] = sxy - syx
    n[..., 1, 2] = n[..., 2, 1] = sxy + syx
    n[..., 1, 3] = n[..., 3, 1] = szx + sxz
    n[..., 2, 3] = n[..., 3, 2] = syz + szy
    return n


_OTHERS = [[k for k in range(4) if k != i] for i in range(4)]


def _adjugate4(a: np.ndarray) -> np.ndarray:
    """(..., 4, 4) adjugates: adj[i, j] = (-1)^(i + j) det(a without row j and column i)."""
    out = np.empty(a.shape)
    for i in range(4):
        for j in range(4):
            minor = a[..., _OTHERS[j], :][..., :, _OTHERS[i]]
            out[..., i, j] = (-1.0) ** (i + j) * _det3(minor)
    return out


def _kabsch_rotation(h: np.ndarray) -> np.ndarray:
    """The rotation of `kabsch_rotation`, by Horn's quaternion method without a LAPACK call
    per matrix (numpy's batched SVD costs ~15 us per 3x3).

    N's largest eigenvalue is the largest root of its characteristic polynomial
    P(l) = l^4 + c2 l^2 + c1 l + c0 (N is traceless: c2 = -2 |H|_F^2, c1 = -8 det H,
    c0 = det N; as in Theobald's QCP, 2005), found by Newton's method from above (from
    sqrt(3) |H|_F, at or above every root, where a polynomial with real roots is increasing
    and convex: the iterates fall monotonically onto the largest root). Its eigenvector is
    the adjugate's column of largest norm of N - l I. Where that column vanishes (the largest
    eigenvalue repeated: H of rank one or zero, a rotation the points do not determine)
    LAPACK's eigh decides. Agrees with the SVD solution to ~1e-12 where the points
    determine the rotation (tested against it, reflections and half turns included).
    """
    n = _horn_matrix(h)
    c2 = (-2.0 * np.sum(h * h, axis=(-2, -1))).reshape(-1)
    c1 = (-8.0 * _det3(h)).reshape(-1)
    c0 = np.linalg.det(n).reshape(-1)
    lam = np.sqrt(np.maximum(-1.5 * c2, 0.0))
    active = np.arange(lam.size)
    for _ in range(_NEWTON_ITERATIONS):
        if active.size == 0:
            break
        x, a2, a1, a0 = lam[active], c2[active], c1[active], c0[active]
        x2 = x * x
        p = (x2 + a2) * x2 + a1 * x + a0
        dp = 4.0 * x2 * x + 2.0 * a2 * x + a1
        step = np.where(dp > 0.0, p / np.where(dp > 0.0, dp, 1.0), 0.0)
        lam[active] = x - step
        # From above the steps only shrink: a step below round-off, or one that round-off
        # turned backwards, ends that matrix's iteration (the others go on).
        active = active[step > _NEWTON_REL_STEP * np.abs(x)]
    lam = lam.reshape(h.shape[:-2])
    adj = _adjugate4(n - lam[..., None, None] * np.eye(4))
    norms2 = np.sum(adj * adj, axis=-2)  # squared norm of each column
    pick = np.argmax(norms2, axis=-1)
    q = np.take_along_axis(adj, pick[..., None, None], axis=-1)[..., 0]
    norm = np.sqrt(np.take_along_axis(norms2, pick[..., None], axis=-1)[..., 0])
    # The adjugate of an (l^2-scaled) 4x4 with a simple root has columns of order l^3.
    repeated = ~(norm > _SIMPLE_ROOT_RATIO * np.maximum(lam * lam, 1e-300) ** 1.5)
    q = q / np.where(repeated, 1.0, norm)[..., None]
    if np.any(repeated):
        q[repeated] = np.linalg.eigh(n[repeated])[1][..., :, -1]
    return quat_to_matrix(q)


def _rank_two(h: np.ndarray) -> np.ndarray:
    """H has rank two or more (its adjugate, the 2x2 minors, is not zero)."""
    c = np.cross(h[..., 1, :], h[..., 2, :])
    d = np.cross(h[..., 2, :], h[..., 0, :])
    e = np.cross(h[..., 0, :], h[..., 1, :])
    return (np.sum(c * c, axis=-1) + np.sum(d * d, axis=-1) + np.sum(e * e, axis=-1)) > 0.0


def _sym3_eigenvalues(a: np.ndarray) -> np.ndarray:
    """Ascending eigenvalues (..., 3) of symmetric 3x3 matrices, in closed form (Smith 1961:
    the trigonometric solution of the characteristic cubic); absolute error ~1e-16 of the
    largest, enough for `kabsch`'s collinearity test."""
    q = (a[..., 0, 0] + a[..., 1, 1] + a[..., 2, 2]) / 3.0
    p1 = a[..., 0, 1] ** 2 + a[..., 0, 2] ** 2 + a[..., 1, 2] ** 2
    p2 = ((a[..., 0, 0] - q) ** 2 + (a[..., 1, 1] - q) ** 2 + (a[..., 2, 2] - q) ** 2
          + 2.0 * p1)
    p = np.sqrt(p2 / 6.0)
    safe = np.where(p > 0.0, p, 1.0)
    b = (a - q[..., None, None] * np.eye(3)) / safe[..., None, None]
    r = np.clip(_det3(b) / 2.0, -1.0, 1.0)
    phi = np.arccos(r) / 3.0
    high = q + 2.0 * p * np.cos(phi)
    low = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    return np.stack([low, 3.0 * q - high - low, high], axis=-1)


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
    rot = _kabsch_rotation(h)
    # Conditioning from the reference geometry alone: its second principal spread.
    spread = np.einsum("...n,...ni,...nj->...ij", w, a, a)
    ev = _sym3_eigenvalues(spread)
    ok = (ev[..., 1] > _COLLINEAR_RATIO**2 * np.maximum(ev[..., 2], 1e-300)) & (ev[..., 2] > 0)
    ok &= _rank_two(h)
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
