"""Our forward kinematics against MuJoCo's `mj_kinematics` on the model written from the skeleton.

Both sides compute the same exact maths in float64, so they must agree to round-off. The qpos
conversions are checked by round trips, and by MuJoCo's own FK on the converted qpos (which
proves that qpos entries land on the right joints, whatever order MuJoCo puts them in).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

import mocap
from mocap.io.mjcf import (
    body_name,
    joint_name,
    motion_from_qpos,
    qpos_from_motion,
    site_name,
    skeleton_to_mjspec,
)
from mocap.units import (
    axis_angle_to_quat,
    matrix_to_quat,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)

# float64 FK round-off over a 6-deep chain of ~1 m offsets is ~1e-15 m; 1e-10 leaves margin
# while still catching any wrong offset, frame or joint order (errors of centimetres).
POSITION_ATOL_M = 1e-10
# Same round-off argument for rotation matrix entries and quaternion components (unitless).
ROTATION_ATOL = 1e-10
# motion -> qpos -> motion goes through normalisation and atan2 only.
ROUND_TRIP_ATOL = 1e-12

N_FRAMES = 25
MAX_JOINT_ANGLE_RAD = np.pi / 2  # random joint rotations up to 90 deg
RATE_HZ = 120.0


def _random_rotations(rng: np.random.Generator, shape: tuple[int, ...],
                      max_angle_rad: float) -> np.ndarray:
    axes = rng.normal(size=(*shape, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    angles = rng.uniform(0.0, max_angle_rad, size=(*shape, 1))
    return axis_angle_to_quat(axes * angles)


def _random_motion(skeleton: mocap.Skeleton, rng: np.random.Generator) -> mocap.Motion:
    """Random joint rotations (hinges about their axis) and a random root pose."""
    n_seg = len(skeleton.segments)
    rotations = _random_rotations(rng, (N_FRAMES, n_seg), MAX_JOINT_ANGLE_RAD)
    root_q = rng.normal(size=(N_FRAMES, 4))  # uniform over all orientations
    rotations[:, 0] = root_q / np.linalg.norm(root_q, axis=1, keepdims=True)
    for j, seg in enumerate(skeleton.segments):
        if seg.joint is mocap.JointType.HINGE:
            angle = rng.uniform(-MAX_JOINT_ANGLE_RAD, MAX_JOINT_ANGLE_RAD, size=(N_FRAMES, 1))
            rotations[:, j] = axis_angle_to_quat(seg.axis * angle)
    root = skeleton.root.offset_m + rng.normal(scale=0.5, size=(N_FRAMES, 3))
    return mocap.Motion(RATE_HZ, skeleton.segment_names, root, rotations)


def _hinge_knee_skeleton() -> mocap.Skeleton:
    sk = mocap.human_template()
    segments = tuple(
        dataclasses.replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.0, 1.0, 0.0]))
        if s.name == "l_shank" else s
        for s in sk.segments)
    return sk.with_segments(segments)


def _mujoco_fk(model: mujoco.MjModel, qpos: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(T, nbody, 3) xpos, (T, nbody, 4) xquat, (T, nbody, 3, 3) xmat, (T, nsite, 3) site_xpos."""
    data = mujoco.MjData(model)
    xpos, xquat, xmat, sites = [], [], [], []
    for row in qpos:
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        xpos.append(data.xpos.copy())
        xquat.append(data.xquat.copy())
        xmat.append(data.xmat.reshape(-1, 3, 3).copy())
        sites.append(data.site_xpos.copy())
    return np.array(xpos), np.array(xquat), np.array(xmat), np.array(sites)


def _body_ids(model: mujoco.MjModel, skeleton: mocap.Skeleton) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body_name(s.name))
                     for s in skeleton.segments])


def _site_ids(model: mujoco.MjModel, skeleton: mocap.Skeleton) -> np.ndarray:
    return np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name(lm.marker))
                     for lm in skeleton.landmarks])


def _same_rotation_quats(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b with each quaternion's sign flipped to match a (q and -q are one rotation)."""
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    return b * sign


SKELETONS = {"template": mocap.human_template, "hinge_knee": _hinge_knee_skeleton}


@pytest.mark.parametrize("which", sorted(SKELETONS))
def test_fk_matches_mujoco(which: str, rng: np.random.Generator) -> None:
    skeleton = SKELETONS[which]()
    motion = _random_motion(skeleton, rng)
    model = skeleton_to_mjspec(skeleton).compile()
    xpos, xquat, xmat, site_xpos = _mujoco_fk(model, qpos_from_motion(skeleton, motion, model))

    poses = mocap.forward_kinematics(skeleton, motion)
    bodies = _body_ids(model, skeleton)
    np.testing.assert_allclose(xpos[:, bodies], poses.positions_m, rtol=0, atol=POSITION_ATOL_M)
    np.testing.assert_allclose(xmat[:, bodies], poses.rotations, rtol=0, atol=ROTATION_ATOL)
    ours_q = matrix_to_quat(poses.rotations)
    np.testing.assert_allclose(_same_rotation_quats(ours_q, xquat[:, bodies]), ours_q,
                               rtol=0, atol=ROTATION_ATOL)
    np.testing.assert_allclose(site_xpos[:, _site_ids(model, skeleton)],
                               mocap.landmark_positions(skeleton, motion, poses),
                               rtol=0, atol=POSITION_ATOL_M)
    # The motion moves things far from rest, so agreement is not the trivial rest-pose one.
    rest = mocap.forward_kinematics(skeleton, mocap.Motion.rest(skeleton, N_FRAMES, RATE_HZ))
    assert np.max(np.abs(poses.positions_m - rest.positions_m)) > 0.3


def test_qpos_order_is_mujocos_not_ours() -> None:
    """MuJoCo orders joints depth-first; ours interleaves l_/r_, so a name lookup is needed."""
    skeleton = mocap.human_template()
    model = skeleton_to_mjspec(skeleton).compile()
    mj_order = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(model.njnt)]
    ours = [joint_name(s) for s in skeleton.segment_names]
    assert sorted(mj_order) == sorted(ours)
    assert mj_order != ours


def test_hinge_qpos_is_the_angle(rng: np.random.Generator) -> None:
    skeleton = _hinge_knee_skeleton()
    motion = _random_motion(skeleton, rng)
    model = skeleton_to_mjspec(skeleton).compile()
    qpos = qpos_from_motion(skeleton, motion, model)
    adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                              joint_name("l_shank"))]
    angle = mocap.hinge_angles_rad(skeleton, motion)["l_shank"]
    np.testing.assert_allclose(qpos[:, adr], angle, rtol=0, atol=ROUND_TRIP_ATOL)
    # The knee's rotation matrix is a rotation by that angle about +Y.
    j = skeleton.index("l_shank")
    c, s = np.cos(angle), np.sin(angle)
    ry = np.zeros((N_FRAMES, 3, 3))
    ry[:, 0, 0], ry[:, 0, 2], ry[:, 1, 1], ry[:, 2, 0], ry[:, 2, 2] = c, s, 1.0, -s, c
    np.testing.assert_allclose(quat_to_matrix(motion.joint_rotations[:, j]), ry,
                               rtol=0, atol=ROTATION_ATOL)
    assert model.nq == 7 + 4 * (len(skeleton.segments) - 2) + 1


@pytest.mark.parametrize("which", sorted(SKELETONS))
def test_motion_qpos_round_trip(which: str, rng: np.random.Generator) -> None:
    skeleton = SKELETONS[which]()
    drawn = _random_motion(skeleton, rng)
    # Each rotation's quaternion with w >= 0, the sign motion_from_qpos gives back.
    motion = mocap.Motion(RATE_HZ, drawn.segment_names, drawn.root_position_m,
                          quat_normalize(drawn.joint_rotations))
    model = skeleton_to_mjspec(skeleton).compile()
    qpos = qpos_from_motion(skeleton, motion, model)
    assert qpos.shape == (N_FRAMES, model.nq)
    back = motion_from_qpos(skeleton, qpos, RATE_HZ, model)
    assert back.segment_names == motion.segment_names
    assert back.rate_hz == RATE_HZ
    np.testing.assert_allclose(back.root_position_m, motion.root_position_m, rtol=0,
                               atol=ROUND_TRIP_ATOL)
    # motion_from_qpos gives each rotation's quaternion with w >= 0 (`quat_normalize`).
    np.testing.assert_allclose(back.joint_rotations, quat_normalize(motion.joint_rotations),
                               rtol=0, atol=ROUND_TRIP_ATOL)
    np.testing.assert_allclose(qpos_from_motion(skeleton, back, model), qpos, rtol=0,
                               atol=ROUND_TRIP_ATOL)
    # Without a model argument the same model is compiled inside.
    np.testing.assert_array_equal(qpos_from_motion(skeleton, motion), qpos)


def test_motion_from_qpos_normalises_quaternions(rng: np.random.Generator) -> None:
    skeleton = mocap.human_template()
    motion = _random_motion(skeleton, rng)
    model = skeleton_to_mjspec(skeleton).compile()
    qpos = qpos_from_motion(skeleton, motion, model)
    scaled = qpos.copy()
    for j in range(model.njnt):
        adr = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            scaled[:, adr + 3:adr + 7] *= 3.0
        elif model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
            scaled[:, adr:adr + 4] *= 0.5
    back = motion_from_qpos(skeleton, scaled, RATE_HZ, model)
    # motion_from_qpos gives each rotation's quaternion with w >= 0 (`quat_normalize`).
    np.testing.assert_allclose(back.joint_rotations, quat_normalize(motion.joint_rotations),
                               rtol=0, atol=ROUND_TRIP_ATOL)


def test_edited_spec_keeps_the_mapping(rng: np.random.Generator) -> None:
    """A caller may add bodies and joints to the spec; our joints keep their meaning."""
    skeleton = mocap.human_template()
    motion = _random_motion(skeleton, rng)
    spec = skeleton_to_mjspec(skeleton)
    extra = spec.body(body_name("pelvis")).add_body(name="extra", pos=[0.0, 0.0, -0.1])
    extra.add_joint(name="extra_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0.0, 0.0, 1.0])
    extra.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0.0, 0.0])
    model = spec.compile()
    qpos = qpos_from_motion(skeleton, motion, model)
    assert qpos.shape == (N_FRAMES, model.nq)
    xpos, _, _, site_xpos = _mujoco_fk(model, qpos)
    poses = mocap.forward_kinematics(skeleton, motion)
    np.testing.assert_allclose(xpos[:, _body_ids(model, skeleton)], poses.positions_m, rtol=0,
                               atol=POSITION_ATOL_M)
    np.testing.assert_allclose(site_xpos[:, _site_ids(model, skeleton)],
                               mocap.landmark_positions(skeleton, motion, poses), rtol=0,
                               atol=POSITION_ATOL_M)
    back = motion_from_qpos(skeleton, qpos, RATE_HZ, model)
    # motion_from_qpos gives each rotation's quaternion with w >= 0 (`quat_normalize`).
    np.testing.assert_allclose(back.joint_rotations, quat_normalize(motion.joint_rotations),
                               rtol=0, atol=ROUND_TRIP_ATOL)


def test_model_of_another_skeleton_is_refused() -> None:
    skeleton = mocap.human_template()
    tall_model = skeleton_to_mjspec(skeleton.scaled(1.1)).compile()
    rest = mocap.Motion.rest(skeleton, 2, RATE_HZ)
    with pytest.raises(mocap.SkeletonError, match="lumbar"):
        qpos_from_motion(skeleton, rest, tall_model)
    hinge_model = skeleton_to_mjspec(_hinge_knee_skeleton()).compile()
    with pytest.raises(mocap.SkeletonError, match="joint 'l_shank'"):
        qpos_from_motion(skeleton, rest, hinge_model)


def test_bad_qpos_is_refused() -> None:
    skeleton = mocap.human_template()
    model = skeleton_to_mjspec(skeleton).compile()
    qpos = qpos_from_motion(skeleton, mocap.Motion.rest(skeleton, 3, RATE_HZ), model)
    with pytest.raises(mocap.MotionError, match=f"nq={model.nq}"):
        motion_from_qpos(skeleton, qpos[:, :-1], RATE_HZ, model)
    with pytest.raises(mocap.MotionError, match="nq="):
        motion_from_qpos(skeleton, qpos[0], RATE_HZ, model)
    zeroed = qpos.copy()
    adr = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT,
                                              joint_name("head"))]
    zeroed[1, adr:adr + 4] = 0.0
    with pytest.raises(mocap.MotionError, match="frame 1.*joint 'head'"):
        motion_from_qpos(skeleton, zeroed, RATE_HZ, model)
    nan = qpos.copy()
    nan[2, 0] = np.nan
    with pytest.raises(mocap.MotionError, match="NaN"):
        motion_from_qpos(skeleton, nan, RATE_HZ, model)


def test_motion_of_other_skeleton_is_refused() -> None:
    skeleton = mocap.human_template()
    other = mocap.Skeleton("stick", (skeleton.root,))
    with pytest.raises(mocap.MotionError, match="missing"):
        qpos_from_motion(skeleton, mocap.Motion.rest(other, 2, RATE_HZ))


def test_quaternion_composition_matches_mujoco_convention(rng: np.random.Generator) -> None:
    """A ball joint's quat is applied after its parent's: child world = parent world * local."""
    skeleton = mocap.human_template()
    motion = _random_motion(skeleton, rng)
    poses = mocap.forward_kinematics(skeleton, motion)
    j = skeleton.index("lumbar")
    composed = quat_multiply(motion.joint_rotations[:, 0], motion.joint_rotations[:, j])
    np.testing.assert_allclose(quat_to_matrix(composed), poses.rotations[:, j], rtol=0,
                               atol=ROTATION_ATOL)
