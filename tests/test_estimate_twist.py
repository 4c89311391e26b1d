"""Thigh and shank frames turned onto the knee's flexion axis (estimate/_twist.py).

Planted truth: the template walks with hinge knees about their frames' Y axis (flexion 5-65
deg), hips swinging in flexion and a little rotation. Its thigh and shank frames are then
turned about their bones by known angles (as a fit whose marker layout sits elsewhere round
the bone leaves them), which makes the straight-standing knee read tens of degrees of rotation;
`align_knee_twist` must find the turns back from the motion alone and leave every world pose
where it was. On the CMU Vicon solves (planted truth, `cmu` set; hinge knees in the solve) the
knee's rotation must then read near zero.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from cmu_planted_truth import CMU_DATA, planted_trial, subject_01

import estimate
import mocap
from estimate._gauge import turn_frames
from estimate._twist import align_knee_twist
from mocap.angles import joint_angles_deg
from mocap.errors import MarkerSetError
from mocap.units import axis_rotation_matrix, matrix_to_quat

RATE_HZ = 100.0
# Float round-off of re-expressing every pose through one 3x3 product [m].
POSE_ATOL_M = 1e-12
# A clean hinge is found back to the precision of the SARA solve on exact data [deg].
ANGLE_ATOL_DEG = 1e-6
# CMU planted truth (hinge knees in the Vicon solve, 1 mm noise and 5 mm wobble, 2 s): knee
# rotation RMS was 6.0 / 5.7 deg (left / right) when measured, 18 / 37 with the frames as the
# marker layout leaves them.
CMU_KNEE_ROTATION_RMS_MAX_DEG = 9.0


def _walk(skeleton: mocap.Skeleton, n_frames: int = 400) -> mocap.Motion:
    t = np.arange(n_frames) / RATE_HZ
    rest = mocap.Motion.rest(skeleton, n_frames, RATE_HZ)
    q = rest.joint_rotations.copy()
    for side, phase in (("l", 0.0), ("r", np.pi)):
        knee = np.radians(35.0 + 30.0 * np.sin(2 * np.pi * t + phase))
        hip_flex = np.radians(20.0 * np.sin(2 * np.pi * t + phase + 0.5))
        hip_rot = np.radians(5.0 * np.sin(2 * np.pi * 0.7 * t))
        hip = np.einsum("tij,tjk->tik", axis_rotation_matrix("y", -hip_flex),
                        axis_rotation_matrix("z", hip_rot))
        q[:, skeleton.index(f"{side}_thigh")] = matrix_to_quat(hip)
        q[:, skeleton.index(f"{side}_shank")] = matrix_to_quat(axis_rotation_matrix("y", knee))
    return mocap.Motion(RATE_HZ, skeleton.segment_names, rest.root_position_m, q)


def _column(motion_angles, name: str) -> np.ndarray:
    return motion_angles.degrees[:, motion_angles.names.index(name)]


def _misturned(turn_deg: dict[str, float]) -> tuple[mocap.Skeleton, mocap.Motion,
                                                    mocap.Skeleton, mocap.Motion]:
    truth = mocap.human_template()
    motion = _walk(truth)
    # Every thigh and shank bone of the template runs along -Z: turn about Z.
    turns = {name: axis_rotation_matrix("z", np.radians(deg)) for name, deg in turn_deg.items()}
    skeleton, twisted = turn_frames(truth, motion, turns)
    return truth, motion, skeleton, twisted


TURNS_DEG = {"l_thigh": 35.0, "l_shank": -50.0, "r_thigh": -20.0, "r_shank": 40.0}


def test_turning_frames_moves_no_pose() -> None:
    truth, motion, skeleton, twisted = _misturned(TURNS_DEG)
    np.testing.assert_allclose(mocap.landmark_positions(skeleton, twisted),
                               mocap.landmark_positions(truth, motion), atol=POSE_ATOL_M, rtol=0)
    np.testing.assert_allclose(mocap.forward_kinematics(skeleton, twisted).positions_m,
                               mocap.forward_kinematics(truth, motion).positions_m,
                               atol=POSE_ATOL_M, rtol=0)
    # ...but the knee now reads rotation it does not have.
    knee_rot = _column(joint_angles_deg(skeleton, twisted), "l_knee_internal_rotation")
    assert np.abs(knee_rot).max() > 40.0


def test_the_flexion_axis_turns_the_frames_back() -> None:
    truth, motion, skeleton, twisted = _misturned(TURNS_DEG)
    aligned, out, report = align_knee_twist(skeleton, twisted)
    assert all(entry["applied"] for entry in report.values()), report
    for name, deg in TURNS_DEG.items():
        side = name[0]
        key = "thigh_turn_deg" if name.endswith("thigh") else "shank_turn_deg"
        # Undoing a turn of deg about +Z is a turn of deg about the bone (-Z, distal).
        assert report[f"{side}_shank"][key] == pytest.approx(deg, abs=ANGLE_ATOL_DEG)
    want, got = joint_angles_deg(truth, motion), joint_angles_deg(aligned, out)
    np.testing.assert_allclose(got.degrees, want.degrees, atol=ANGLE_ATOL_DEG, rtol=0)
    np.testing.assert_allclose(mocap.landmark_positions(aligned, out),
                               mocap.landmark_positions(truth, motion), atol=POSE_ATOL_M, rtol=0)
    # Aligning again changes nothing.
    again, out2, report2 = align_knee_twist(aligned, out)
    assert all(abs(r["thigh_turn_deg"]) < ANGLE_ATOL_DEG for r in report2.values())
    np.testing.assert_allclose(out2.joint_rotations, out.joint_rotations, atol=1e-9, rtol=0)


def test_a_knee_that_barely_bends_keeps_its_frames() -> None:
    skeleton = mocap.human_template()
    rest = mocap.Motion.rest(skeleton, 200, RATE_HZ)
    q = rest.joint_rotations.copy()
    t = np.arange(200) / RATE_HZ
    q[:, skeleton.index("l_shank")] = matrix_to_quat(
        axis_rotation_matrix("y", np.radians(3.0 * np.sin(2 * np.pi * t))))
    motion = mocap.Motion(RATE_HZ, skeleton.segment_names, rest.root_position_m, q)
    aligned, out, report = align_knee_twist(skeleton, motion)
    assert not report["l_shank"]["applied"]
    assert "flexes over" in report["l_shank"]["reason"]
    assert aligned is skeleton and out is motion


def test_marker_sets_say_how_their_knee_frames_turn(tmp_path) -> None:
    assert mocap.load_marker_set("cmu").knee_frames == "flexion_axis"
    assert mocap.load_marker_set("plug_in_gait").knee_frames == "markers"
    cmu = mocap.load_marker_set("cmu")
    kept, _ = cmu.restricted_to(cmu.names[:20])
    assert kept.knee_frames == "flexion_axis"
    bad = tmp_path / "bad.markers.toml"
    bad.write_text('knee_frames = "epicondyles"\n[markers]\nA = "pelvis"\n')
    with pytest.raises(MarkerSetError, match=r"knee_frames must be one of \['markers', "
                                             r"'flexion_axis'\]; got 'epicondyles'"):
        mocap.load_marker_set(bad)


@pytest.mark.skipif(not CMU_DATA.exists(), reason=f"{CMU_DATA} is absent (../shared data)")
def test_cmu_hinge_knees_read_little_rotation() -> None:
    case = planted_trial(subject_01(), 0, 240, seed=0)
    rms = {}
    for knee_frames in ("markers", "flexion_axis"):
        marker_set = dataclasses.replace(case.marker_set, knee_frames=knee_frames)
        out, report = estimate.run(
            estimate.EstimateInputs(case.trial, marker_set, mocap.human_template()),
            estimate.EstimateConfig())
        angles = joint_angles_deg(out.skeleton, out.motion)
        rms[knee_frames] = {s: float(np.sqrt(np.mean(
            _column(angles, f"{s}_knee_internal_rotation") ** 2))) for s in "lr"}
        if knee_frames == "flexion_axis":
            assert all(e["applied"] for e in report.knee_frames.values()), report.knee_frames
    assert max(rms["flexion_axis"].values()) <= CMU_KNEE_ROTATION_RMS_MAX_DEG, rms
    assert max(rms["markers"].values()) > 2 * CMU_KNEE_ROTATION_RMS_MAX_DEG, rms
