"""`mocap.rigid`'s Kabsch by Horn's quaternion method, against the SVD solution it replaced."""

from __future__ import annotations

import numpy as np
import pytest

from mocap import rigid

# Where the points determine the rotation, both solutions agree to round-off amplified by the
# conditioning (the second singular value of H is >= 1e-2 of the first in these draws).
AGREE_ATOL = 1e-9
# tr(R H) of two optimal rotations: equal to round-off of sums of order 1.
TRACE_ATOL = 1e-12
N_DRAWS = 2000


def _svd_rotation(h: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(h)
    v, ut = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    d = np.sign(np.linalg.det(v @ ut))
    diag = np.ones((*d.shape, 3))
    diag[..., 2] = np.where(d == 0, 1.0, d)
    return v @ (diag[..., :, None] * ut)


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    return q * np.sign(np.linalg.det(q))[:, None, None]


def _cross_cov(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a - a.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    return np.einsum("tni,tnj->tij", a, b)


def _tr(r: np.ndarray, h: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...ji->...", r, h)


@pytest.mark.parametrize("n_points", [3, 4, 8])
def test_horn_agrees_with_the_svd_solution(rng: np.random.Generator, n_points: int) -> None:
    """Noisy marker clusters (three markers give H of rank two), and random H (reflections:
    the best proper rotation)."""
    rot = _rotations(rng, N_DRAWS)
    a = rng.normal(size=(N_DRAWS, n_points, 3))
    b = np.einsum("tij,tnj->tni", rot, a) + rng.normal(scale=0.01, size=a.shape)
    for h in (_cross_cov(a, b), rng.normal(size=(N_DRAWS, 3, 3))):
        s = np.linalg.svd(h, compute_uv=False)
        good = s[:, 1] > 1e-2 * s[:, 0]
        ours, ref = rigid.kabsch_rotation(h), _svd_rotation(h)
        np.testing.assert_allclose(ours[good], ref[good], rtol=0, atol=AGREE_ATOL)
        np.testing.assert_allclose(_tr(ours, h), _tr(ref, h), rtol=0, atol=TRACE_ATOL)
        np.testing.assert_allclose(np.linalg.det(ours), 1.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ours @ np.swapaxes(ours, 1, 2),
                                   np.broadcast_to(np.eye(3), ours.shape), rtol=0, atol=1e-12)


def test_exact_data_half_turns_and_tiny_scales(rng: np.random.Generator) -> None:
    rot = _rotations(rng, N_DRAWS)
    axis = rng.normal(size=(N_DRAWS, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = 2.0 * axis[:, :, None] * axis[:, None, :] - np.eye(3)
    a = rng.normal(size=(N_DRAWS, 5, 3))
    for truth in (rot, half, np.broadcast_to(np.eye(3), rot.shape)):
        h = _cross_cov(a, np.einsum("tij,tnj->tni", truth, a))
        np.testing.assert_allclose(rigid.kabsch_rotation(h), truth, rtol=0, atol=1e-11)
        np.testing.assert_allclose(rigid.kabsch_rotation(1e-12 * h), truth, rtol=0, atol=1e-11)


def test_undetermined_rotations_are_still_optimal_and_flagged(rng: np.random.Generator) -> None:
    """Two points (H of rank one) or none: any rotation carrying the one direction is best;
    `kabsch` says ok = False and returns the identity there, as before."""
    a = rng.normal(size=(200, 2, 3))
    b = np.einsum("tij,tnj->tni", _rotations(rng, 200), a)
    h = _cross_cov(a, b)
    ours = rigid.kabsch_rotation(h)
    np.testing.assert_allclose(_tr(ours, h), _tr(_svd_rotation(h), h), rtol=0, atol=TRACE_ATOL)
    rot, t, ok = rigid.kabsch(a, b, np.ones((200, 2)))
    assert not ok.any() and np.all(rot == np.eye(3))
    rot, _, ok = rigid.kabsch(a[:, :1], b[:, :1], np.ones((200, 1)))
    assert not ok.any()
    none = rigid.kabsch_rotation(np.zeros((3, 3)))
    np.testing.assert_allclose(none @ none.T, np.eye(3), rtol=0, atol=1e-12)
    assert np.linalg.det(none) == pytest.approx(1.0)


def test_collinear_points_are_not_ok_and_three_spread_points_are(rng: np.random.Generator
                                                                  ) -> None:
    line = np.outer(np.linspace(-1, 1, 4), [0.3, -0.2, 0.9])
    near = line + np.array([[0, 0, 0], [1e-5, 0, 0], [0, 0, 0], [0, 1e-5, 0]])
    tri = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.08, 0.01]])
    rot = _rotations(rng, 1)[0]
    for ref, expect in ((line, False), (near, False), (tri, True)):
        _, _, ok = rigid.kabsch(ref, ref @ rot.T, np.ones(len(ref)))
        assert bool(ok) is expect


def test_symmetric_eigenvalues_in_closed_form(rng: np.random.Generator) -> None:
    m = rng.normal(size=(N_DRAWS, 3, 5))
    spd = m @ np.swapaxes(m, 1, 2)
    flat = rng.normal(size=(N_DRAWS, 3, 2))
    rank2 = flat @ np.swapaxes(flat, 1, 2)
    for a in (spd, rank2, np.broadcast_to(2.0 * np.eye(3), spd.shape), np.zeros((3, 3, 3))):
        ours = rigid._sym3_eigenvalues(a)
        ref = np.linalg.eigvalsh(a)
        scale = np.maximum(np.abs(ref).max(axis=-1, keepdims=True), 1.0)
        np.testing.assert_allclose(ours / scale, ref / scale, rtol=0, atol=1e-12)
