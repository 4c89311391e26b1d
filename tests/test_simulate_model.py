"""The simulate stage's MuJoCo model: kinematics against the reference FK, qpos <-> Motion,
masses, feet and limbs, the exported MJCF."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

import mocap
from mocap.units import axis_angle_to_quat
from simulate import _model

# MuJoCo and numpy FK compose the same rotations in a different order: float64 round-off.
FK_ATOL_M = 1e-9
ROTATION_ATOL = 1e-9
MASS_RTOL = 1e-12  # exact arithmetic up to round-off
XML_RTOL = 1e-5  # MjSpec.to_xml writes 6 significant digits


def params(**overrides: object) -> _model.ModelParams:
    base: dict[str, object] = dict(
        timestep_s=1.0 / 120.0, servo_frequency_hz=3.0, servo_damping_ratio=1.0,
        body_damping_per_s=0.0, total_mass_kg=None, contact_time_constant_s=0.01,
        contact_damping_ratio=1.0, friction_sliding=0.05, joint_limits=False)
    base.update(overrides)
    return _model.ModelParams(**base)  # type: ignore[arg-type]


def hinge_knees(character: mocap.Skeleton, range_rad: tuple[float, float] | None = None
                ) -> mocap.Skeleton:
    """The template with hinge knees about +Y (positive = flexion)."""
    segments = [replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.0, 1.0, 0.0]),
                        range_rad=range_rad) if s.name.endswith("_shank") else s
                for s in character.segments]
    return character.with_segments(segments)


def random_motion(character: mocap.Skeleton, rng: np.random.Generator, n: int = 5
                  ) -> mocap.Motion:
    rotvec = rng.normal(0.0, 0.6, (n, len(character.segments), 3))
    for j, seg in enumerate(character.segments):
        if seg.joint is mocap.JointType.HINGE:
            rotvec[:, j] = rng.normal(0.0, 0.6, (n, 1)) * seg.axis
    root = rng.normal(0.0, 0.5, (n, 3)) + character.root.offset_m
    return mocap.Motion(120.0, character.segment_names, root, axis_angle_to_quat(rotvec))


@pytest.mark.parametrize("knees", ["ball", "hinge"])
def test_mujoco_kinematics_match_reference_fk(knees: str, rng: np.random.Generator) -> None:
    character = mocap.human_template()
    if knees == "hinge":
        character = hinge_knees(character)
    cm = _model.build_character(character, 0.0, params())
    motion = random_motion(character, rng)
    qpos = cm.qpos_from_motion(motion)
    poses = mocap.forward_kinematics(character, motion)
    landmarks = mocap.landmark_positions(character, motion, poses)
    data = mujoco.MjData(cm.model)
    for t in range(motion.n_frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(cm.model, data)
        np.testing.assert_allclose(data.xpos[cm.body_ids], poses.positions_m[t], atol=FK_ATOL_M)
        np.testing.assert_allclose(data.xmat[cm.body_ids].reshape(-1, 3, 3), poses.rotations[t],
                                   atol=ROTATION_ATOL)
        np.testing.assert_allclose(data.site_xpos[cm.site_ids], landmarks[t], atol=FK_ATOL_M)


@pytest.mark.parametrize("knees", ["ball", "hinge"])
def test_qpos_motion_round_trip(knees: str, rng: np.random.Generator) -> None:
    character = mocap.human_template()
    if knees == "hinge":
        character = hinge_knees(character)
    cm = _model.build_character(character, 0.0, params())
    motion = random_motion(character, rng)
    back = cm.motion_from_qpos(cm.qpos_from_motion(motion), motion.rate_hz)
    np.testing.assert_allclose(back.root_position_m, motion.root_position_m, atol=1e-12)
    # q and -q are the same rotation; Motion stores w >= 0.
    np.testing.assert_allclose(back.joint_rotations, motion.joint_rotations, atol=1e-12)
    assert cm.model.nq == (87 if knees == "ball" else 81)  # 7 + 4 per ball, 1 per hinge


def test_names_follow_the_skeleton_not_mujoco_order() -> None:
    character = mocap.human_template()
    cm = _model.build_character(character, 0.0, params())
    model = cm.model
    assert [model.body(int(b)).name for b in cm.body_ids] == list(character.segment_names)
    assert [model.site(int(s)).name for s in cm.site_ids] == list(character.landmark_names)
    # MuJoCo orders bodies depth-first, the skeleton lists both legs after the arms; the
    # name-based maps must not assume the same order.
    assert list(cm.body_ids) != sorted(cm.body_ids)


def test_masses_are_anthropometric_and_scaled() -> None:
    character = mocap.human_template()
    own = np.array([s.mass_kg for s in character.segments])
    np.testing.assert_allclose(_model.segment_masses_kg(character, None), own, rtol=MASS_RTOL)
    scaled = _model.segment_masses_kg(character, 60.0)
    np.testing.assert_allclose(scaled, own * 60.0 / own.sum(), rtol=MASS_RTOL)
    # Without masses: de Leva fractions by name at BMI 24.5 reproduce the template's own
    # (de Leva) masses, which are 75 kg at 1.75 m.
    bare = character.with_segments(replace(s, mass_kg=None) for s in character.segments)
    np.testing.assert_allclose(_model.segment_masses_kg(bare, None), own, rtol=1e-3)
    cm = _model.build_character(character, 0.0, params(total_mass_kg=60.0))
    assert cm.model.body_mass.sum() == pytest.approx(60.0, rel=MASS_RTOL)


def test_feet_and_limbs_of_the_template() -> None:
    left, right = _model.find_feet(mocap.human_template())
    assert (left.ankle_segment, left.toe_segment, left.heel_marker, left.toe_marker) == \
        ("l_foot", "l_toes", "LHEE", "LTOE")
    assert (right.segments, right.heel_marker) == (("r_foot", "r_toes"), "RHEE")
    limbs = _model.find_limbs(mocap.human_template(), (left, right))
    assert {(lb.name, lb.middle) for lb in limbs} == {
        ("left_knee", "l_shank"), ("right_knee", "r_shank"),
        ("left_elbow", "l_forearm"), ("right_elbow", "r_forearm")}
    assert _model.observed_segments(mocap.human_template()) == \
        set(mocap.human_template().segment_names) - {"l_toes", "r_toes"}


def test_servo_gains_scale_with_inertia_and_frequency() -> None:
    character = mocap.human_template()
    slow = _model.build_character(character, 0.0, params(servo_frequency_hz=3.0))
    fast = _model.build_character(character, 0.0, params(servo_frequency_hz=6.0))
    np.testing.assert_allclose(fast.servo_stiffness, 4.0 * slow.servo_stiffness, rtol=1e-12)
    np.testing.assert_allclose(fast.servo_damping, 2.0 * slow.servo_damping, rtol=1e-12)
    # Heavier subtrees get stiffer servos: the lumbar carries the upper body, a hand itself.
    k = dict(zip(character.segment_names, slow.servo_stiffness, strict=True))
    assert k["lumbar"] > k["l_upperarm"] > k["l_hand"] > 0.0
    # The springs' rest pose is the skeleton's rest pose (identity joint rotations).
    np.testing.assert_array_equal(slow.model.qpos_spring[7:], slow.model.qpos0[7:])


def test_mjcf_text_compiles_to_the_same_character() -> None:
    character = mocap.human_template()
    cm = _model.build_character(character, -0.03, params())
    model = mujoco.MjModel.from_xml_string(cm.mjcf_xml)
    assert (model.nq, model.nv, model.nsite) == (cm.model.nq, cm.model.nv, len(character.landmarks))
    assert model.geom("floor").pos[2] == pytest.approx(-0.03)
    np.testing.assert_allclose(model.jnt_stiffness, cm.model.jnt_stiffness, rtol=XML_RTOL)
    np.testing.assert_allclose(model.body_mass, cm.model.body_mass, rtol=XML_RTOL)
    for name in character.segment_names:
        assert model.body(name).id >= 0


def test_joint_limits_from_the_skeleton_only_when_asked() -> None:
    character = hinge_knees(mocap.human_template(), range_rad=(-0.1, 2.5))
    off = _model.build_character(character, 0.0, params())
    on = _model.build_character(character, 0.0, params(joint_limits=True))
    knee = on.model.joint("l_shank").id
    assert not off.model.jnt_limited[knee]
    assert on.model.jnt_limited[knee]
    np.testing.assert_allclose(on.model.jnt_range[knee], (-0.1, 2.5))


def test_character_without_landmarks_is_refused() -> None:
    bare = mocap.human_template().with_landmarks(())
    with pytest.raises(mocap.SimulateError, match="no landmarks"):
        _model.build_character(bare, 0.0, params())


def test_sole_pins_stay_out_of_the_character_and_sit_on_the_sole() -> None:
    character = mocap.human_template()
    cm = _model.build_character(character, 0.0, params())
    nq = cm.model.nq
    _model.add_foot_pins(cm, 0.01, 1.0, (0.99, 0.999, 0.001))
    assert cm.nq_character == nq and cm.model.nq == nq + 4  # one slider per pin, after
    assert mujoco.MjModel.from_xml_string(cm.mjcf_xml).nq == nq  # the export has no pins
    assert not cm.model.eq_active0[cm.pin_eq_ids].any()  # off until the stage pins a point
    # The landmark sites were renumbered by the new ones: names still match.
    for sid, lm in zip(cm.site_ids, character.landmarks, strict=True):
        assert cm.model.site(int(sid)).name == lm.marker
    data = mujoco.MjData(cm.model)
    mujoco.mj_forward(cm.model, data)
    rest = character.rest_positions_m()
    for side, foot in enumerate(cm.feet):
        j = character.index(foot.ankle_segment)
        seg = character.segment(foot.ankle_segment)
        sole_z = rest[j, 2] + float((seg.capsule_ends_m[:, 2] - seg.radius_m).min())
        pins = cm.pin_site_ids[cm.pin_side == side]
        np.testing.assert_allclose(data.site_xpos[pins, 2], sole_z, atol=FK_ATOL_M)
