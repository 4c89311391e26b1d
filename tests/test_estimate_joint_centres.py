"""Functional joint centres and axes of the estimate stage on planted rigid motions.

Noise-free planted motions must be recovered to round-off; motions that only turn about one
axis must report that axis as unseen and keep the template's position along it.
"""

from __future__ import annotations

import numpy as np

from estimate import _frames, _joint_centres
from estimate._joint_centres import sara_axis, score_centre, sphere_centre

EXACT_ATOL_M = 1e-9  # noise-free least squares: round-off only
AXIS_ATOL = 1e-9
N_FRAMES = 400


def _random_rotations(rng: np.random.Generator, n: int, std_rad: float,
                      axis: np.ndarray | None = None) -> np.ndarray:
    if axis is None:
        w = rng.normal(scale=std_rad, size=(n, 3))
    else:
        w = rng.normal(scale=std_rad, size=(n, 1)) * axis
    return _frames.so3_exp(w)


def test_score_recovers_a_planted_centre(rng: np.random.Generator) -> None:
    c_a, c_b = np.array([0.02, -0.05, 0.3]), np.array([-0.01, 0.04, -0.2])
    rot_a = _random_rotations(rng, N_FRAMES, 1.0)
    org_a = rng.normal(size=(N_FRAMES, 3))
    rel = _random_rotations(rng, N_FRAMES, 0.6)
    rot_b = rot_a @ rel
    centre = org_a + np.einsum("tij,j->ti", rot_a, c_a)
    org_b = centre - np.einsum("tij,j->ti", rot_b, c_b)
    got_a, got_b, weak, used = score_centre(rot_a, org_a, rot_b, org_b,
                                            np.ones(N_FRAMES, bool), c_a + 0.05, c_b - 0.05)
    # The ridge toward the (wrong) prior moves a well-seen centre by a negligible amount.
    np.testing.assert_allclose(got_a, c_a, atol=1e-4)
    np.testing.assert_allclose(got_b, c_b, atol=1e-4)
    assert weak.shape == (0, 3) and used == N_FRAMES


def test_score_of_a_hinge_motion_reports_its_axis_and_keeps_the_prior_along_it(
        rng: np.random.Generator) -> None:
    axis = np.array([0.0, 1.0, 0.0])
    c_a, c_b = np.array([0.0, 0.0, -0.4]), np.zeros(3)
    rot_a = _random_rotations(rng, N_FRAMES, 1.0)
    org_a = rng.normal(size=(N_FRAMES, 3))
    rot_b = rot_a @ _random_rotations(rng, N_FRAMES, 0.8, axis)
    centre = org_a + np.einsum("tij,j->ti", rot_a, c_a)
    org_b = centre - np.einsum("tij,j->ti", rot_b, c_b)
    prior_a = c_a + np.array([0.01, 0.03, 0.0])
    got_a, _, weak, _ = score_centre(rot_a, org_a, rot_b, org_b, np.ones(N_FRAMES, bool),
                                     prior_a, c_b + np.array([0.0, 0.03, 0.0]))
    assert weak.shape == (1, 3)
    assert abs(abs(weak[0] @ axis) - 1.0) < 1e-6
    # Along the axis the template's value (0.03) stays; across it the data win.
    assert abs(got_a[1] - 0.03) < 1e-3
    np.testing.assert_allclose(got_a[[0, 2]], c_a[[0, 2]], atol=1e-3)


def test_sphere_fit_recovers_a_planted_centre_and_flags_a_small_arc(
        rng: np.random.Generator) -> None:
    centre = np.array([0.05, 0.1, -0.02])
    offsets = np.array([[0.0, 0.0, -0.4], [0.05, 0.03, -0.2]])
    rot = _random_rotations(rng, N_FRAMES, 0.6)
    points = centre + np.einsum("tij,kj->tki", rot, offsets)
    got, weak, used = sphere_centre(points, np.ones((N_FRAMES, 2), bool), centre + 0.02)
    np.testing.assert_allclose(got, centre, atol=EXACT_ATOL_M)
    assert weak.shape == (0, 3) and used == 2 * N_FRAMES
    # A 3-degree wobble of one marker at 0.15 m: only its tangent plane is seen.
    rot_small = _random_rotations(rng, N_FRAMES, np.deg2rad(3.0))
    small = centre + np.einsum("tij,j->ti", rot_small, np.array([0.0, 0.15, 0.0]))[:, None, :]
    prior = centre + np.array([0.0, 0.02, 0.0])
    got, weak, _ = sphere_centre(small, np.ones((N_FRAMES, 1), bool), prior,
                                 frames_per_sample=30.0)
    assert weak.shape[0] >= 1
    assert any(abs(abs(w[1]) - 1.0) < 0.05 for w in weak), "the radial direction is unseen"
    assert abs(got[1] - prior[1]) < 1e-3


def test_sara_recovers_a_planted_hinge_axis(rng: np.random.Generator) -> None:
    axis = np.array([0.2, 0.9, -0.1])
    axis /= np.linalg.norm(axis)
    rot_a = _random_rotations(rng, N_FRAMES, 1.0)
    rot_b = rot_a @ _random_rotations(rng, N_FRAMES, 0.7, axis)
    a_a, a_b, ratio = sara_axis(rot_a, rot_b, np.ones(N_FRAMES, bool))
    assert abs(abs(a_a @ axis) - 1.0) < AXIS_ATOL and abs(abs(a_b @ axis) - 1.0) < AXIS_ATOL
    assert ratio < 1e-6


def test_symmetric_turn_finds_the_mid_sagittal_plane(rng: np.random.Generator) -> None:
    # A mirror-symmetric layout (two pairs, two mid-plane points), turned and shifted sideways.
    layout = np.array([[0.1, 0.12, 0.1], [0.1, -0.12, 0.1], [-0.1, 0.05, 0.12],
                       [-0.1, -0.05, 0.12], [0.0, 0.0, 0.3], [0.12, 0.0, 0.2]])
    mid, pairs = _joint_centres.symmetry_of(layout)
    assert mid == [4, 5] and sorted(pairs) == [(0, 1), (2, 3)]
    turn = _frames.so3_exp(np.array([0.15, -0.1, 0.2]))
    moved = layout @ turn.T + np.array([0.0, 0.04, 0.0])
    fix = _joint_centres._symmetric_turn(moved, mid, pairs)
    back = moved @ fix.T
    # Symmetric again about some plane y = const: mid points share y, pairs mirror it.
    y0 = back[4, 1]
    assert abs(back[5, 1] - y0) < 1e-9
    for a, b in pairs:
        np.testing.assert_allclose(back[a, [0, 2]], back[b, [0, 2]], atol=1e-9)
        assert abs(back[a, 1] + back[b, 1] - 2 * y0) < 1e-9
