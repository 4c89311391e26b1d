"""Joint angles (mocap.angles) on planted truth: motions of the template with known rotations.

Every expected value here is built from a joint rotation we chose, so the tests check the
sequence and the signs, not only a round trip. One test is independent of the decomposition:
knee flexion against the 3D hip-knee-ankle angle of the forward-kinematics joint positions.
And one is against Plug-in Gait itself: its stored segment frames (O/A/L/P points) of the shared
gait captures, put through `joint_angles_from_rotations_deg`, give the hip, knee and pelvis
angles the same files store (LHipAngles, ...), signs and sides included.
"""

from __future__ import annotations

import numpy as np
import pytest
from gait_references import GAIT_CASES, SHARED_DATA, load_case

import mocap
from mocap.angles import (
    ANGLE_NAMES,
    JointAngles,
    cardan_yxz_rad,
    joint_angles_deg,
    joint_angles_from_rotations_deg,
)
from mocap.errors import MotionError
from mocap.units import (
    axis_angle_to_quat,
    axis_rotation_matrix,
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quat,
)

RATE_HZ = 100.0
# float64 round-off through quaternion -> matrix -> products -> atan2 is ~1e-14 deg; 1e-9 deg
# leaves margin and still catches any wrong axis, order or sign (errors of whole degrees).
ANGLE_ATOL_DEG = 1e-9
# The hip-knee-ankle angle goes through positions and arccos: ~1e-12 deg of round-off near
# 30 deg (arccos is well conditioned away from 0 and 180 deg).
GEOMETRY_ATOL_DEG = 1e-7
# Random Cardan triples stay inside human range and away from gimbal lock (b = +-90 deg).
MAX_FLEXION_DEG, MAX_SECOND_DEG, MAX_ROTATION_DEG = 120.0, 60.0, 60.0
# Plug-in Gait's stored frame points are float32 positions 100 mm from their origin, so the
# frames rebuilt from them are ~1e-3 rad off; measured 0.00-0.07 deg RMS on all three files.
PIG_AGREEMENT_RMS_DEG = 0.15

SIDE_SIGN = {"l": -1.0, "r": 1.0}  # second/third Cardan angle -> anatomical angle
# Cardan (a) -> anatomical flexion for each joint of the leg.
FLEXION_SIGN = {"hip": -1.0, "knee": 1.0, "ankle": -1.0}
DISTAL = {"hip": "thigh", "knee": "shank", "ankle": "foot"}
WORDS = {"hip": ("flexion", "adduction", "internal_rotation"),
         "knee": ("flexion", "adduction", "internal_rotation"),
         "ankle": ("dorsiflexion", "inversion", "internal_rotation")}


@pytest.fixture(scope="module")
def template() -> mocap.Skeleton:
    return mocap.human_template()


def _motion(skeleton: mocap.Skeleton, local: dict[str, np.ndarray], n_frames: int = 1
            ) -> mocap.Motion:
    """Rest pose with the given joint rotations ((T, 3, 3) or (3, 3) matrices) planted."""
    rest = mocap.Motion.rest(skeleton, n_frames, RATE_HZ)
    q = rest.joint_rotations.copy()
    for name, matrix in local.items():
        q[:, skeleton.index(name)] = matrix_to_quat(np.broadcast_to(matrix, (n_frames, 3, 3)))
    return mocap.Motion(RATE_HZ, skeleton.segment_names, rest.root_position_m, q)


def _rot(axis: str, deg: float) -> np.ndarray:
    return axis_rotation_matrix(axis, np.radians(deg))


def _only(angles: JointAngles, expected: dict[str, float]) -> None:
    """Frame 0 has the expected columns and every other column is zero."""
    want = np.array([expected.get(n, 0.0) for n in angles.names])
    np.testing.assert_allclose(angles.degrees[0], want, atol=ANGLE_ATOL_DEG, rtol=0,
                               err_msg=str(dict(zip(angles.names, angles.degrees[0], strict=True))))


def _joint_position(skeleton: mocap.Skeleton, motion: mocap.Motion, name: str) -> np.ndarray:
    return mocap.forward_kinematics(skeleton, motion).positions_m[:, skeleton.index(name)]


def test_names_and_rest_pose_all_zero(template: mocap.Skeleton) -> None:
    angles = joint_angles_deg(template, mocap.Motion.rest(template, 3, RATE_HZ))
    assert angles.names == ANGLE_NAMES and len(ANGLE_NAMES) == 27
    for name in ("l_hip_flexion", "r_hip_adduction", "l_hip_internal_rotation",
                 "l_knee_flexion", "r_knee_adduction", "r_knee_internal_rotation",
                 "l_ankle_dorsiflexion", "r_ankle_inversion", "l_ankle_internal_rotation",
                 "pelvis_tilt", "pelvis_obliquity", "pelvis_rotation", "trunk_flexion",
                 "trunk_lateral_flexion", "trunk_rotation", "trunk_lab_flexion",
                 "trunk_lab_lateral_flexion", "trunk_lab_rotation"):
        assert name in angles.names
    assert angles.degrees.shape == (3, 27) and angles.n_frames == 3
    np.testing.assert_array_equal(angles.degrees, 0.0)
    assert not angles.degrees.flags.writeable


@pytest.mark.parametrize("side", ["l", "r"])
def test_pure_knee_flexion(template: mocap.Skeleton, side: str) -> None:
    # The shank turns about the lateral (Y) axis so that the foot moves backward.
    motion = _motion(template, {f"{side}_shank": _rot("y", 30.0)})
    ankle = _joint_position(template, motion, f"{side}_foot")[0]
    knee = _joint_position(template, motion, f"{side}_shank")[0]
    assert ankle[0] < knee[0]  # the foot is behind the knee: flexed, not hyperextended
    _only(joint_angles_deg(template, motion), {f"{side}_knee_flexion": 30.0})


@pytest.mark.parametrize("side", ["l", "r"])
def test_hip_flexion_moves_the_thigh_forward(template: mocap.Skeleton, side: str) -> None:
    motion = _motion(template, {f"{side}_thigh": _rot("y", -25.0)})
    knee = _joint_position(template, motion, f"{side}_shank")[0]
    hip = _joint_position(template, motion, f"{side}_thigh")[0]
    assert knee[0] > hip[0] + 0.1  # the knee is in front of the hip
    _only(joint_angles_deg(template, motion), {f"{side}_hip_flexion": 25.0})


def test_hip_abduction_is_negative_adduction_on_both_sides(template: mocap.Skeleton) -> None:
    # Left leg abducted: its foot moves to +Y (away from the midline).
    left = _motion(template, {"l_thigh": _rot("x", 20.0)})
    assert _joint_position(template, left, "l_foot")[0, 1] > template.rest_positions_m()[
        template.index("l_foot"), 1] + 0.1
    _only(joint_angles_deg(template, left), {"l_hip_adduction": -20.0})
    # The mirror image: right leg abducted, its foot to -Y; the same anatomical value.
    right = _motion(template, {"r_thigh": _rot("x", -20.0)})
    assert _joint_position(template, right, "r_foot")[0, 1] < template.rest_positions_m()[
        template.index("r_foot"), 1] - 0.1
    _only(joint_angles_deg(template, right), {"r_hip_adduction": -20.0})


def test_hip_internal_rotation_turns_the_toes_medially(template: mocap.Skeleton) -> None:
    # Knee bent 90 deg so that the rotation about the thigh's long axis shows in the foot's Y.
    bent = _rot("y", 90.0)
    for side, angle in (("l", -15.0), ("r", 15.0)):
        motion = _motion(template, {f"{side}_thigh": _rot("z", angle), f"{side}_shank": bent})
        rest = _motion(template, {f"{side}_shank": bent})
        foot_y = _joint_position(template, motion, f"{side}_foot")[0, 1]
        rest_y = _joint_position(template, rest, f"{side}_foot")[0, 1]
        # With the knee bent the foot points backward, so internal rotation moves it laterally.
        assert (foot_y - rest_y) * SIDE_SIGN[side] < 0
        toes = _joint_position(template, _motion(template, {f"{side}_thigh": _rot("z", angle)}),
                               f"{side}_toes")[0, 1]
        toes_rest = template.rest_positions_m()[template.index(f"{side}_toes"), 1]
        assert abs(toes) < abs(toes_rest)  # straight leg: the toes turn towards the midline
        _only(joint_angles_deg(template, motion),
              {f"{side}_hip_internal_rotation": 15.0, f"{side}_knee_flexion": 90.0})


def test_knee_and_ankle_second_and_third_angles(template: mocap.Skeleton) -> None:
    # Varus (shank towards the midline: -Y on the left) and internal rotation on the left.
    motion = _motion(template, {"l_shank": _rot("x", -7.0), "r_shank": _rot("z", 11.0)})
    _only(joint_angles_deg(template, motion),
          {"l_knee_adduction": 7.0, "r_knee_internal_rotation": 11.0})
    # Inversion: the sole faces the midline (left foot rolled about +X by a negative angle).
    motion = _motion(template, {"l_foot": _rot("x", -12.0), "r_foot": _rot("x", 12.0)})
    _only(joint_angles_deg(template, motion),
          {"l_ankle_inversion": 12.0, "r_ankle_inversion": 12.0})
    motion = _motion(template, {"l_foot": _rot("z", -9.0), "r_foot": _rot("z", 9.0)})
    _only(joint_angles_deg(template, motion),
          {"l_ankle_internal_rotation": 9.0, "r_ankle_internal_rotation": 9.0})


def test_ankle_dorsiflexion_lifts_the_toes(template: mocap.Skeleton) -> None:
    motion = _motion(template, {"l_foot": _rot("y", -15.0), "r_foot": _rot("y", 20.0)})
    toes_z = _joint_position(template, motion, "l_toes")[0, 2]
    assert toes_z > template.rest_positions_m()[template.index("l_toes"), 2]
    _only(joint_angles_deg(template, motion),
          {"l_ankle_dorsiflexion": 15.0, "r_ankle_dorsiflexion": -20.0})


def test_pelvis_angles_relative_to_the_lab(template: mocap.Skeleton) -> None:
    # The root's world rotation; the thorax follows it, so the trunk-in-lab angles do too,
    # and every joint angle (relative) stays zero.
    for local, name, value in ((_rot("y", 10.0), "tilt", 10.0),      # front down: anterior
                               (_rot("x", 6.0), "obliquity", 6.0),   # left side up
                               (_rot("z", -8.0), "rotation", 8.0)):  # left side forward
        motion = _motion(template, {"pelvis": local})
        angles = joint_angles_deg(template, motion)
        lab = {"tilt": "flexion", "obliquity": "lateral_flexion", "rotation": "rotation"}[name]
        _only(angles, {f"pelvis_{name}": value, f"trunk_lab_{lab}": value})
    poses = mocap.forward_kinematics(template, _motion(template, {"pelvis": _rot("z", -8.0)}))
    left_hip = poses.positions_m[0, template.index("l_thigh")]
    assert left_hip[0] > 0.0  # left side forward


def test_trunk_relative_to_pelvis_goes_through_the_lumbar(template: mocap.Skeleton) -> None:
    motion = _motion(template, {"lumbar": _rot("y", 12.0), "thorax": _rot("y", 8.0)})
    _only(joint_angles_deg(template, motion), {"trunk_flexion": 20.0, "trunk_lab_flexion": 20.0})
    # Pelvis tilted forward 10 deg, trunk straightened back relative to it: upright in the lab.
    motion = _motion(template, {"pelvis": _rot("y", 10.0), "lumbar": _rot("y", -10.0)})
    _only(joint_angles_deg(template, motion), {"pelvis_tilt": 10.0, "trunk_flexion": -10.0})
    # Lateral flexion + is "left side up" (bending to the right), rotation + left shoulder fwd.
    motion = _motion(template, {"thorax": _rot("x", 5.0) @ _rot("z", -4.0)})
    _only(joint_angles_deg(template, motion),
          {"trunk_lateral_flexion": 5.0, "trunk_rotation": 4.0, "trunk_lab_lateral_flexion": 5.0,
           "trunk_lab_rotation": 4.0})


def _random_cardan_deg(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack([rng.uniform(-MAX_FLEXION_DEG, MAX_FLEXION_DEG, n),
                     rng.uniform(-MAX_SECOND_DEG, MAX_SECOND_DEG, n),
                     rng.uniform(-MAX_ROTATION_DEG, MAX_ROTATION_DEG, n)], axis=1)


def test_combined_rotations_recovered_through_the_cardan_sequence(
        template: mocap.Skeleton, rng: np.random.Generator) -> None:
    n = 50
    planted = {f"{s}_{j}": _random_cardan_deg(rng, n) for s in "lr" for j in DISTAL}
    local = {}
    for key, cardan in planted.items():
        side, joint = key.split("_")
        local[f"{side}_{DISTAL[joint]}"] = euler_to_matrix(np.radians(cardan), "yxz")
    pelvis = _random_cardan_deg(rng, n)
    local["pelvis"] = euler_to_matrix(np.radians(pelvis), "yxz")
    motion = _motion(template, local, n_frames=n)
    angles = joint_angles_deg(template, motion)
    for key, cardan in planted.items():
        side, joint = key.split("_")
        signs = (FLEXION_SIGN[joint], SIDE_SIGN[side], SIDE_SIGN[side])
        for k, word in enumerate(WORDS[joint]):
            np.testing.assert_allclose(angles.column(f"{side}_{joint}_{word}"),
                                       signs[k] * cardan[:, k], atol=ANGLE_ATOL_DEG, rtol=0)
    for k, (word, sign) in enumerate((("tilt", 1), ("obliquity", 1), ("rotation", -1))):
        np.testing.assert_allclose(angles.column(f"pelvis_{word}"), sign * pelvis[:, k],
                                   atol=ANGLE_ATOL_DEG, rtol=0)
    # The lumbar and thorax are at rest: the trunk follows the pelvis in the lab.
    np.testing.assert_allclose(angles.column("trunk_lab_flexion"), angles.column("pelvis_tilt"),
                               atol=ANGLE_ATOL_DEG, rtol=0)
    np.testing.assert_allclose(angles.column("trunk_flexion"), 0.0, atol=ANGLE_ATOL_DEG)


def test_cardan_matches_the_units_decomposition(rng: np.random.Generator) -> None:
    m = euler_to_matrix(np.radians(_random_cardan_deg(rng, 200)), "yxz")
    np.testing.assert_allclose(cardan_yxz_rad(m), matrix_to_euler(m, "yxz"),
                               atol=np.radians(ANGLE_ATOL_DEG), rtol=0)


@pytest.mark.parametrize("side", ["l", "r"])
def test_knee_flexion_equals_the_hip_knee_ankle_angle(template: mocap.Skeleton,
                                                      side: str) -> None:
    """Independent of the decomposition: the angle between thigh and shank from positions."""
    flexion_deg = np.linspace(5.0, 110.0, 12)  # arccos loses digits near 0
    local = {f"{side}_shank": euler_to_matrix(
        np.stack([np.radians(flexion_deg), np.zeros(12), np.zeros(12)], axis=1), "yxz"),
        # Hip and pelvis moved too: the knee angle must not depend on them.
        f"{side}_thigh": _rot("y", -30.0) @ _rot("x", 10.0), "pelvis": _rot("z", 40.0)}
    motion = _motion(template, local, n_frames=12)
    poses = mocap.forward_kinematics(template, motion)
    hip, knee, ankle = (poses.positions_m[:, template.index(f"{side}_{s}")]
                        for s in ("thigh", "shank", "foot"))
    thigh, shank = knee - hip, ankle - knee
    cos = np.sum(thigh * shank, axis=1) / (np.linalg.norm(thigh, axis=1)
                                           * np.linalg.norm(shank, axis=1))
    geometric_deg = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    angles = joint_angles_deg(template, motion)
    np.testing.assert_allclose(angles.column(f"{side}_knee_flexion"), geometric_deg,
                               atol=GEOMETRY_ATOL_DEG, rtol=0)
    np.testing.assert_allclose(angles.column(f"{side}_knee_flexion"), flexion_deg,
                               atol=ANGLE_ATOL_DEG, rtol=0)


def test_missing_segments_give_nan_columns(template: mocap.Skeleton) -> None:
    # A lower body without feet, thorax or lumbar (the legs hang from the pelvis).
    keep = {"pelvis", "l_thigh", "l_shank", "r_thigh", "r_shank"}
    skeleton = mocap.Skeleton("lower", tuple(s for s in template.segments if s.name in keep),
                              tuple(lm for lm in template.landmarks if lm.segment in keep))
    motion = _motion(skeleton, {"l_shank": _rot("y", 40.0)}, n_frames=4)
    angles = joint_angles_deg(skeleton, motion)
    missing = [n for n in angles.names if n.split("_")[1] == "ankle" or n.startswith("trunk")]
    assert len(missing) == 12
    for name in angles.names:
        column = angles.column(name)
        if name in missing:
            assert np.isnan(column).all(), name
        else:
            assert np.isfinite(column).all(), name
    np.testing.assert_allclose(angles.column("l_knee_flexion"), 40.0, atol=ANGLE_ATOL_DEG)
    # No segment at all that a joint uses: all NaN, still the full table.
    empty = joint_angles_from_rotations_deg({}, 2)
    assert empty.names == ANGLE_NAMES and np.isnan(empty.degrees).all()


def test_from_world_rotations_equals_the_motion_path(template: mocap.Skeleton,
                                                     rng: np.random.Generator) -> None:
    n = 10
    q = rng.normal(size=(n, len(template.segments), 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    motion = mocap.Motion(RATE_HZ, template.segment_names,
                          np.tile(template.root.offset_m, (n, 1)), q)
    poses = mocap.forward_kinematics(template, motion)
    world = {name: poses.rotations[:, j] for j, name in enumerate(template.segment_names)}
    np.testing.assert_array_equal(joint_angles_from_rotations_deg(world, n).degrees,
                                  joint_angles_deg(template, motion).degrees)


def test_joint_angles_checks(template: mocap.Skeleton) -> None:
    angles = JointAngles(("a", "b"), np.zeros((3, 2)))
    with pytest.raises(MotionError, match="no joint angle 'c'; angles: a, b"):
        angles.column("c")
    with pytest.raises(MotionError, match="unique"):
        JointAngles(("a", "a"), np.zeros((3, 2)))
    with pytest.raises(MotionError, match=r"\(T, 2\)"):
        JointAngles(("a", "b"), np.zeros((3, 3)))
    with pytest.raises(MotionError, match="must be \\(2, 3, 3\\)"):
        joint_angles_from_rotations_deg({"pelvis": np.eye(3)}, 2)
    other = template.with_landmarks(()).with_segments(template.segments[:5])
    with pytest.raises(MotionError, match="do not match"):
        joint_angles_deg(other, mocap.Motion.rest(template, 1, RATE_HZ))
    # Quaternion input built from rotation vectors gives the same angles as from matrices.
    q_motion = mocap.Motion.rest(template, 1, RATE_HZ)
    q = q_motion.joint_rotations.copy()
    q[0, template.index("l_shank")] = axis_angle_to_quat(np.array([0.0, np.radians(30.0), 0.0]))
    q_motion = mocap.Motion(RATE_HZ, template.segment_names, q_motion.root_position_m, q)
    assert joint_angles_deg(template, q_motion).column("l_knee_flexion")[0] == pytest.approx(
        30.0, abs=ANGLE_ATOL_DEG)


def _pig_rotation(positions: dict[str, np.ndarray], code: str, foot: bool = False
                  ) -> np.ndarray:
    """(T, 3, 3) world rotation of a Plug-in Gait segment in Marionette's axes; NaN if unseen.

    PiG writes each segment as points O (origin) and A, L, P at 100 mm along its X (anterior),
    Y (left, both sides) and Z (proximal) axes; its foot's Z points from the toe back to the
    ankle and its X up, so our foot frame (X forward, Z up) is (-Z, Y, X) of PiG's.
    """
    origin = positions[code + "O"]
    a, lat, p = (positions[code + s] - origin for s in "ALP")
    m = np.stack([-p, lat, a] if foot else [a, lat, p], axis=-1)
    bad = ~np.isfinite(m).all(axis=(1, 2))
    m[bad] = np.eye(3)
    u, _, vt = np.linalg.svd(m)  # the nearest rotation (the points are rounded)
    r = u @ vt
    r[bad] = np.nan
    return r


@pytest.mark.parametrize("case", sorted(GAIT_CASES))
def test_agrees_with_plug_in_gait_on_its_own_segment_frames(case: str) -> None:
    if not (SHARED_DATA / GAIT_CASES[case]).is_file():
        pytest.skip(f"the shared gait capture {GAIT_CASES[case]} is absent")
    ref = load_case(case)
    trial = ref.trial
    positions = {n: trial.positions_m[:, trial.index(n)] for n in trial.names}
    world = {"pelvis": _pig_rotation(positions, "PEL")}
    for side in "lr":
        for segment, code in (("thigh", "FE"), ("shank", "TI"), ("foot", "FO")):
            world[f"{side}_{segment}"] = _pig_rotation(positions, side.upper() + code,
                                                       foot=segment == "foot")
    # PiG's pelvis angles are relative to the walking direction, one of the lab's horizontal
    # axes: turn the lab so that the pelvis faces +X (the nearest quarter turn).
    heading = np.arctan2(np.nanmedian(world["pelvis"][:, 1, 0]),
                         np.nanmedian(world["pelvis"][:, 0, 0]))
    lab = axis_rotation_matrix("z", -np.round(heading / (np.pi / 2)) * np.pi / 2)
    seen = np.all([np.isfinite(r).all(axis=(1, 2)) for r in world.values()], axis=0)
    angles = joint_angles_from_rotations_deg(
        {k: np.where(seen[:, None, None], lab @ r, np.eye(3)) for k, r in world.items()},
        trial.n_frames)
    checks = [(f"{side.upper()}{word}Angles", [f"{side}_{joint}_{w}" for w in WORDS[joint]],
               np.ones(3)) for side in "lr" for joint, word in (("hip", "Hip"), ("knee", "Knee"))]
    names = ["pelvis_tilt", "pelvis_obliquity", "pelvis_rotation"]
    checks += [("LPelvisAngles", names, np.ones(3)),
               ("RPelvisAngles", names, np.array([1.0, -1.0, -1.0]))]  # the right side's reading
    for label, columns, signs in checks:
        stored = ref.angles_deg[label]
        ok = seen & np.isfinite(stored).all(axis=1)
        assert ok.sum() > 100, label
        ours = np.stack([angles.column(c) for c in columns], axis=1) * signs
        rms = np.sqrt(np.mean((ours[ok] - stored[ok]) ** 2, axis=0))
        assert np.all(rms < PIG_AGREEMENT_RMS_DEG), f"{case} {label}: RMS {rms} deg"
