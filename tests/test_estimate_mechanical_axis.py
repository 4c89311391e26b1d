"""Knees on the leg's mechanical axis: planted truth from a real CMU solve (issue 10).

A knee seen through one or two shank markers (the `cmu` set) turns about its flexion axis, and
the motion cannot say where along that axis its centre lies. The estimate puts it midway,
along the axis, between the hip and the ankle (`estimate._joint_centres._mechanical_axes`):
on subject 11's solve (`tests/cmu_planted_truth.py`, 1 mm noise, 5 mm soft-tissue wobble) the
template's place along the axis was 22-37 mm off sideways (measured before the change: knee
centres 34.3 / 22.2 mm median); on the mechanical axis they are 7.0 / 13.3 mm.
"""

from __future__ import annotations

import numpy as np
import pytest
from cmu_planted_truth import CMU_DATA, JOINT_SEGMENTS, planted_trial, subject_11

import estimate
import mocap

# Median knee-centre error [m]: the 10 mm target for the joint centres plus the
# 5 mm soft-tissue wobble the planted markers carry (measured 7.0 / 13.3 mm).
KNEE_MEDIAN_MAX_M = 0.015
# The sideways (along the flexion axis) error alone [m], the direction the convention
# decides (measured 4.7 / 6.7 mm; the template's was 22-37 mm).
KNEE_SIDEWAYS_MAX_M = 0.010


@pytest.fixture(scope="module")
def solved():
    if not (CMU_DATA / "11.asf").exists():
        pytest.skip(f"{CMU_DATA} is absent (the shared CMU captures)")
    case = planted_trial(subject_11(), 0, None, 0)
    out, report = estimate.run(
        estimate.EstimateInputs(case.trial, case.marker_set, mocap.human_template()),
        estimate.EstimateConfig())
    return case, out, report


@pytest.mark.parametrize("side", ["l", "r"])
def test_knee_centre_on_the_mechanical_axis(solved, side: str) -> None:
    case, out, report = solved
    shank = f"{side}_{JOINT_SEGMENTS['knee']}"
    ours = mocap.forward_kinematics(out.skeleton, out.motion).positions_m[
        :, out.skeleton.index(shank)]
    truth = case.joint_centres_m[f"{side}_knee"]
    error = ours - truth
    median = float(np.median(np.linalg.norm(error, axis=1)))
    # Sideways in the true thigh's frame (the ASF femur's y axis is the flexion axis).
    poses = mocap.forward_kinematics(case.skeleton, case.motion)
    femur = poses.rotations[:, case.skeleton.index(f"{side}femur")]
    sideways = float(abs(np.median(np.einsum("tji,tj->ti", femur, error)[:, 1])))
    print(f"\n{side} knee: median {1000 * median:.1f} mm, sideways {1000 * sideways:.1f} mm")
    assert median <= KNEE_MEDIAN_MAX_M
    assert sideways <= KNEE_SIDEWAYS_MAX_M
    assert "mechanical axis" in report.joint_centres[shank]["detail"]


VICON_ZEROWIRE = CMU_DATA.parent / "c3d_org_samples" / "sample_32" / "vicon_zerowire.c3d"
# Left/right forearms of the drafted vicon_zerowire capture: within the 3 % the estimate
# holds pairs to on real captures (measured 234 / 231 mm; 180 / 204 mm, 13 % apart, when the
# mechanical axis was applied to its left elbow too).
FOREARM_PAIR_RTOL = 0.03


def test_elbows_stay_off_the_mechanical_axis() -> None:
    # An elbow's carrying angle puts it off the shoulder-wrist line: only legs take the rule.
    if not VICON_ZEROWIRE.exists():
        pytest.skip(f"{VICON_ZEROWIRE} is absent (the shared c3d.org samples)")
    from mocap.draft import draft_marker_set
    from mocap.io.trial import read_trial

    trial = read_trial(VICON_ZEROWIRE)
    marker_set = draft_marker_set(trial).marker_set()
    _, report = estimate.run(estimate.EstimateInputs(trial, marker_set, mocap.human_template()),
                             estimate.EstimateConfig())
    for segment in ("l_forearm", "r_forearm", "l_hand", "r_hand"):
        assert "mechanical axis" not in report.joint_centres[segment]["detail"], segment
    left, right = report.bone_lengths_m["l_forearm"], report.bone_lengths_m["r_forearm"]
    assert abs(left - right) <= FOREARM_PAIR_RTOL * max(left, right), (left, right)
