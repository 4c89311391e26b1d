"""Rotation maths of mocap/units.py: seeded property tests, scipy as the reference, known answers.

scipy's Rotation stores quaternions as xyzw (scalar last); ours are wxyz.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap import units

N_SAMPLES = 500
# Every function is a few float64 operations per element: round-off is ~1e-15.
ROUND_OFF_ATOL = 1e-12
# Euler angles near gimbal lock lose accuracy as 1/cos(middle angle); samples avoid that zone.
EULER_ATOL_RAD = 1e-9
EULER_MIDDLE_MARGIN_RAD = 0.05
# A rotation vector near pi loses its accuracy through arccos-like sensitivity: with the
# angle pi - 1e-6 the axis still comes back to ~1e-10.
NEAR_PI_ATOL = 1e-9

ORDERS = ("xyz", "xzy", "yxz", "yzx", "zxy", "zyx")


def _random_quats(rng: np.random.Generator, n: int = N_SAMPLES) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _wxyz(xyzw: np.ndarray) -> np.ndarray:
    return np.roll(xyzw, 1, axis=-1)


def _xyzw(wxyz: np.ndarray) -> np.ndarray:
    return np.roll(wxyz, -1, axis=-1)


def _same_rotation(a: np.ndarray, b: np.ndarray, atol: float = ROUND_OFF_ATOL) -> None:
    """a and b are quaternions of the same rotations (q and -q are one rotation)."""
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    np.testing.assert_allclose(a, sign * b, rtol=0, atol=atol)


def test_conventions_are_stated() -> None:
    assert units.QUATERNION_ORDER == "wxyz"
    assert units.UP_AXIS == "z"
    assert units.MM_PER_M == 1000.0


def test_identity() -> None:
    q = units.quat_identity((2, 3))
    assert q.shape == (2, 3, 4)
    np.testing.assert_array_equal(units.quat_to_matrix(q), np.broadcast_to(np.eye(3), (2, 3, 3, 3)))


def test_quaternion_matrix_round_trip(rng: np.random.Generator) -> None:
    q = units.quat_normalize(_random_quats(rng))
    m = units.quat_to_matrix(q)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape),
                               rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(np.linalg.det(m), 1.0, rtol=0, atol=ROUND_OFF_ATOL)
    back = units.matrix_to_quat(m)
    assert np.all(back[:, 0] >= 0.0)
    np.testing.assert_allclose(back, q, rtol=0, atol=ROUND_OFF_ATOL)  # both have w >= 0


def test_matrix_conversions_match_scipy(rng: np.random.Generator) -> None:
    q = _random_quats(rng)
    ref = Rotation.from_quat(_xyzw(q))
    np.testing.assert_allclose(units.quat_to_matrix(q), ref.as_matrix(), rtol=0,
                               atol=ROUND_OFF_ATOL)
    _same_rotation(units.matrix_to_quat(ref.as_matrix()), q)


def test_matrix_to_quat_every_branch() -> None:
    """Rotations by pi about x, y, z and the identity each take one branch of Shepperd's method."""
    for rotvec in ([0.0, 0.0, 0.0], [np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi],
                   [3.0, 0.1, -0.1], [0.1, -3.0, 0.1], [-0.1, 0.1, 3.0]):
        m = Rotation.from_rotvec(rotvec).as_matrix()
        _same_rotation(units.matrix_to_quat(m), _wxyz(Rotation.from_rotvec(rotvec).as_quat()))
        np.testing.assert_allclose(units.quat_to_matrix(units.matrix_to_quat(m)), m, rtol=0,
                                   atol=ROUND_OFF_ATOL)


def test_vectorised_over_leading_dimensions(rng: np.random.Generator) -> None:
    q = _random_quats(rng, 24).reshape(2, 3, 4, 4)
    m = units.quat_to_matrix(q)
    assert m.shape == (2, 3, 4, 3, 3)
    assert units.matrix_to_quat(m).shape == (2, 3, 4, 4)
    assert units.quat_to_axis_angle(q).shape == (2, 3, 4, 3)
    assert units.matrix_to_euler(m, "zxy").shape == (2, 3, 4, 3)
    np.testing.assert_allclose(m[1, 2, 3], units.quat_to_matrix(q[1, 2, 3]), rtol=0,
                               atol=ROUND_OFF_ATOL)


def test_multiply_matches_matrix_product(rng: np.random.Generator) -> None:
    a, b = _random_quats(rng), _random_quats(rng)
    ab = units.quat_multiply(a, b)
    np.testing.assert_allclose(np.linalg.norm(ab, axis=1), 1.0, rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_to_matrix(ab),
                               units.quat_to_matrix(a) @ units.quat_to_matrix(b), rtol=0,
                               atol=ROUND_OFF_ATOL)
    ref = Rotation.from_quat(_xyzw(a)) * Rotation.from_quat(_xyzw(b))
    _same_rotation(ab, _wxyz(ref.as_quat()))


def test_conjugate_is_inverse(rng: np.random.Generator) -> None:
    q = _random_quats(rng)
    _same_rotation(units.quat_multiply(q, units.quat_conjugate(q)),
                   units.quat_identity((N_SAMPLES,)))


def test_rotate_matches_matrix_times_vector(rng: np.random.Generator) -> None:
    q = _random_quats(rng)
    v = rng.normal(size=(N_SAMPLES, 3))
    want = np.einsum("nij,nj->ni", units.quat_to_matrix(q), v)
    np.testing.assert_allclose(units.quat_rotate(q, v), want, rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_rotate(q, v), Rotation.from_quat(_xyzw(q)).apply(v),
                               rtol=0, atol=ROUND_OFF_ATOL)


def test_normalize(rng: np.random.Generator) -> None:
    q = _random_quats(rng) * rng.uniform(0.1, 10.0, size=(N_SAMPLES, 1))
    n = units.quat_normalize(q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=0, atol=ROUND_OFF_ATOL)
    assert np.all(n[:, 0] >= 0.0)
    _same_rotation(n, q / np.linalg.norm(q, axis=1, keepdims=True))
    with pytest.raises(ValueError, match="zero quaternion"):
        units.quat_normalize([0.0, 0.0, 0.0, 0.0])


def test_axis_angle_round_trip(rng: np.random.Generator) -> None:
    axes = rng.normal(size=(N_SAMPLES, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = rng.uniform(0.0, np.pi - 1e-3, size=(N_SAMPLES, 1))
    rotvec = axes * angles
    q = units.axis_angle_to_quat(rotvec)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=ROUND_OFF_ATOL)
    _same_rotation(q, _wxyz(Rotation.from_rotvec(rotvec).as_quat()))
    np.testing.assert_allclose(units.quat_to_axis_angle(q), rotvec, rtol=0, atol=ROUND_OFF_ATOL)


@pytest.mark.parametrize("angle_rad", [0.0, 1e-300, 1e-12, 1e-9, 1e-8, 3e-8, 1e-6])
def test_axis_angle_tiny_angles(angle_rad: float, rng: np.random.Generator) -> None:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rotvec = axis * angle_rad
    q = units.axis_angle_to_quat(rotvec)
    # sin(x/2) ~ x/2 and cos(x/2) ~ 1 - x^2/8; relative accuracy of the vector part matters.
    np.testing.assert_allclose(q[1:], rotvec / 2.0, rtol=1e-12, atol=0)
    assert q[0] == pytest.approx(np.cos(angle_rad / 2.0), abs=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_to_axis_angle(q), rotvec, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("gap_rad", [0.0, 1e-9, 1e-6, 1e-3])
def test_axis_angle_near_pi(gap_rad: float, rng: np.random.Generator) -> None:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.pi - gap_rad
    q = units.axis_angle_to_quat(axis * angle)
    back = units.quat_to_axis_angle(q)
    assert np.linalg.norm(back) == pytest.approx(angle, abs=NEAR_PI_ATOL)
    if gap_rad == 0.0:
        # At exactly pi, axis and -axis are the same rotation.
        _same_rotation(units.axis_angle_to_quat(back), q, atol=NEAR_PI_ATOL)
    else:
        np.testing.assert_allclose(back, axis * angle, rtol=0, atol=NEAR_PI_ATOL)
    # Angles just past pi come back as the equivalent rotation the other way, still <= pi.
    over = units.quat_to_axis_angle(units.axis_angle_to_quat(axis * (np.pi + 0.1)))
    np.testing.assert_allclose(over, -axis * (np.pi - 0.1), rtol=0, atol=ROUND_OFF_ATOL)


@pytest.mark.parametrize("order", ORDERS)
def test_euler_round_trip(order: str, rng: np.random.Generator) -> None:
    angles = rng.uniform(-np.pi, np.pi, size=(N_SAMPLES, 3))
    angles[:, 1] = rng.uniform(-np.pi / 2 + EULER_MIDDLE_MARGIN_RAD,
                               np.pi / 2 - EULER_MIDDLE_MARGIN_RAD, size=N_SAMPLES)
    m = units.euler_to_matrix(angles, order)
    np.testing.assert_allclose(units.matrix_to_euler(m, order), angles, rtol=0,
                               atol=EULER_ATOL_RAD)
    # Intrinsic order: M = R_order[0] @ R_order[1] @ R_order[2], as scipy's upper case.
    np.testing.assert_allclose(m, Rotation.from_euler(order.upper(), angles).as_matrix(),
                               rtol=0, atol=ROUND_OFF_ATOL)
    # The same product built from axis-angle rotations about the named axes.
    single = [units.quat_to_matrix(units.axis_angle_to_quat(
        np.eye(3)["xyz".index(axis)] * angles[:, i:i + 1])) for i, axis in enumerate(order)]
    np.testing.assert_allclose(m, single[0] @ single[1] @ single[2], rtol=0, atol=ROUND_OFF_ATOL)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_gives_the_same_rotation(order: str, rng: np.random.Generator) -> None:
    """Any rotation (also near gimbal lock) comes back as angles of the same matrix."""
    m = units.quat_to_matrix(_random_quats(rng))
    back = units.euler_to_matrix(units.matrix_to_euler(m, order), order)
    np.testing.assert_allclose(back, m, rtol=0, atol=EULER_ATOL_RAD)


def test_known_answers() -> None:
    x, y, z = np.eye(3)
    q_z90 = units.axis_angle_to_quat([0.0, 0.0, np.pi / 2])
    np.testing.assert_allclose(q_z90, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], rtol=0,
                               atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_rotate(q_z90, x), y, rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_to_matrix(q_z90) @ x, y, rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.euler_to_matrix([np.pi / 2, 0.0, 0.0], "zxy") @ x, y,
                               rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.euler_to_matrix([np.pi / 2, 0.0, 0.0], "xyz") @ y, z,
                               rtol=0, atol=ROUND_OFF_ATOL)
    # Hamilton product: apply b first. 90 deg about x then 90 deg about z sends y -> z -> z,
    # and z -> -y -> x.
    q_x90 = units.axis_angle_to_quat([np.pi / 2, 0.0, 0.0])
    ab = units.quat_multiply(q_z90, q_x90)
    np.testing.assert_allclose(units.quat_rotate(ab, y), z, rtol=0, atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(units.quat_rotate(ab, z), x, rtol=0, atol=ROUND_OFF_ATOL)


@pytest.mark.parametrize("order", ["xy", "xyw", "xxy", "xyzx"])
def test_bad_euler_orders_are_refused(order: str) -> None:
    with pytest.raises(ValueError, match="order"):
        units.matrix_to_euler(np.eye(3), order)
    if len(order) != 3 or "w" in order:
        with pytest.raises(ValueError, match="order"):
            units.euler_to_matrix([0.0, 0.0, 0.0], order)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_to_euler_at_gimbal_lock_gives_the_same_rotation(order: str) -> None:
    """A middle angle of exactly +-90 deg: the first and last axes line up; the angles still
    rebuild the matrix (the last one is 0 by convention), and agree with scipy's elsewhere."""
    angles = np.array([[0.3, np.pi / 2, 0.4], [-1.2, -np.pi / 2, 0.7], [2.0, np.pi / 2, -3.0]])
    m = units.euler_to_matrix(angles, order)
    back = units.matrix_to_euler(m, order)
    np.testing.assert_allclose(units.euler_to_matrix(back, order), m, rtol=0,
                               atol=ROUND_OFF_ATOL)
    np.testing.assert_allclose(back[:, 1], angles[:, 1], rtol=0, atol=ROUND_OFF_ATOL)
    assert np.all(back[:, 2] == 0.0)
    free = units.quat_to_matrix(units.axis_angle_to_quat([[0.3, -0.5, 1.1]]))
    np.testing.assert_allclose(units.matrix_to_euler(free, order),
                               Rotation.from_matrix(free).as_euler(order.upper()), rtol=0,
                               atol=ROUND_OFF_ATOL)
