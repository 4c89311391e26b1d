"""A rest pose far from the template's turned onto its bone directions (estimate/_rest_pose.py),
and where markers the template does not know start for a subject who lies (estimate/_unknown.py).

Planted truth: the template walking (`test_estimate_twist._walk`), its upper arm and shank
frames turned so that at rest the arm folds 120 deg and the shank points forward (as a fit
started from a rolling subject's frame leaves them); straightening must put both bones back on
the template's directions and move no pose. A standing skeleton is left as it is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_estimate_twist import POSE_ATOL_M, _walk

import estimate
import mocap
from estimate._gauge import turn_frames
from estimate._rest_pose import straighten_rest_pose
from estimate._unknown import left_right_pairs
from mocap.io.trial import read_trial
from mocap.units import axis_rotation_matrix

ROLLING = Path(__file__).resolve().parents[2] / "shared" / "data" / "numediart" / "03_rolling.c3d"
NUMEDIART_SET = Path(__file__).resolve().parents[1] / "examples" / "markers" / \
    "numediart.markers.toml"
# Directions compare to round-off of one rotation [rad].
DIRECTION_ATOL = 1e-9


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def test_bent_rest_bones_are_turned_onto_the_template() -> None:
    template = mocap.human_template()
    motion = _walk(template)
    folded = {"l_upperarm": axis_rotation_matrix("z", np.radians(120.0)),
              "r_shank": axis_rotation_matrix("y", np.radians(-85.0))}
    skeleton, bent = turn_frames(template, motion, folded)
    straight, out, report = straighten_rest_pose(skeleton, bent, template)
    assert set(report) == {"l_upperarm", "r_shank"}
    assert report["l_upperarm"] == pytest.approx(120.0, abs=1e-6)
    for name in ("l_upperarm", "r_shank"):
        np.testing.assert_allclose(_unit(straight.segment(name).end_m),
                                   _unit(template.segment(name).end_m), atol=DIRECTION_ATOL)
    np.testing.assert_allclose(mocap.landmark_positions(straight, out),
                               mocap.landmark_positions(template, motion), atol=POSE_ATOL_M,
                               rtol=0)


def test_a_standing_rest_pose_is_left_as_it_is() -> None:
    template = mocap.human_template()
    motion = _walk(template)
    # 25 deg off is still a standing body's (a valgus thigh): not turned; nor a markerless
    # segment however far off (the fit alone places the neck).
    skeleton, leaning = turn_frames(template, motion,
                                    {"l_thigh": axis_rotation_matrix("x", np.radians(25.0)),
                                     "neck": axis_rotation_matrix("x", np.radians(80.0))})
    same, out, report = straighten_rest_pose(skeleton, leaning, template)
    assert report == {} and same is skeleton and out is leaning


def test_names_sharing_a_prefix_pair_left_with_right() -> None:
    assert left_right_pairs(["LL_IAS", "LR_IAS", "LLFHD", "LRFHD", "LCLAV"]) == [
        ("LL_IAS", "LR_IAS"), ("LLFHD", "LRFHD")]
    assert left_right_pairs(["LASI", "RASI", "C7"]) == [("LASI", "RASI")]


@pytest.mark.skipif(not ROLLING.exists(), reason=f"{ROLLING} is absent (../shared data)")
def test_a_rolling_subject_gets_a_standing_rest_pose() -> None:
    trial = read_trial(ROLLING, up="z")
    out, report = estimate.run(
        estimate.EstimateInputs(trial, mocap.load_marker_set(NUMEDIART_SET),
                                mocap.human_template()), estimate.EstimateConfig())
    rest = out.skeleton.rest_positions_m()
    height = {n: rest[out.skeleton.index(n)][2] for n in out.skeleton.segment_names}
    side = {n: rest[out.skeleton.index(n)][1] for n in out.skeleton.segment_names}
    # Feet lowest, head highest, each hand and foot on its own side.
    assert max(height["l_foot"], height["r_foot"]) < min(height["l_hand"], height["r_hand"])
    assert height["head"] == max(height.values())
    assert side["l_hand"] > 0 > side["r_hand"] and side["l_foot"] > side["r_foot"]
    assert report.rest_pose, "the folded limbs of the reference frame were straightened"


WALK1 = Path(__file__).resolve().parents[2] / "shared" / "data" / "c3d_org_samples" / \
    "sample_00" / "Walk1.c3d"


@pytest.mark.skipif(not WALK1.exists(), reason=f"{WALK1} is absent (../shared data)")
def test_a_drafted_layout_gets_its_feet_on_their_sides() -> None:
    """c3d.org's Walk1 with its drafted set: the left thigh was fitted 37 deg off at rest, its
    knee across the midline, and retarget could not find the left foot."""
    from mocap.contacts import feet
    from mocap.draft import draft_marker_set

    trial = read_trial(WALK1)
    out, report = estimate.run(
        estimate.EstimateInputs(trial, draft_marker_set(trial).marker_set(),
                                mocap.human_template()), estimate.EstimateConfig())
    assert "l_thigh" in report.rest_pose
    rest = out.skeleton.rest_positions_m()
    assert rest[out.skeleton.index("l_foot")][1] > 0 > rest[out.skeleton.index("r_foot")][1]
    left, right = feet(out.skeleton)
    assert left.ankle_segment == "l_foot" and right.ankle_segment == "r_foot"


def test_a_shorter_actors_unknown_leg_markers_start_on_legs_of_its_length() -> None:
    """Markers the template does not know start where the data put them relative to the
    template's rest joints; on the template's legs a shorter actor's leg markers stood for
    knees and ankles 6-13 cm too far below its hips (drafted gait sets: ankles under the
    floor). With the legs stretched to the actor's (the depth of its lowest marker below its
    root markers), each marker's segment joint lies where the actor's does below its hip."""
    from estimate._unknown import data_offsets

    template = mocap.human_template()
    actor = mocap.human_template(height_m=0.85 * template.height_m())
    rest = actor.rest_positions_m()
    landmarks = actor.rest_landmarks_m()
    names = [f"X{lm.marker}" for lm in actor.landmarks]  # names the template does not know
    marker_set = mocap.MarkerSet("renamed", tuple(
        mocap.MarkerSpec(n, lm.segment) for n, lm in zip(names, actor.landmarks, strict=True)))
    offsets = data_offsets(template, marker_set, names, names, np.tile(landmarks, (3, 1, 1)))

    def joint_from(marker: str) -> np.ndarray:
        # The marker's segment joint as its starting offset places it (in the data's frame).
        return landmarks[names.index(marker)] - offsets[marker]

    hip = joint_from("XLTHI")
    for marker, segment in (("XLKNE", "l_thigh"), ("XLSHN", "l_shank"), ("XLANK", "l_shank"),
                            ("XLHEE", "l_foot"), ("XLTOE", "l_foot")):
        got = joint_from(marker) - hip
        want = rest[actor.index(segment)] - rest[actor.index("l_thigh")]
        np.testing.assert_allclose(got, want, atol=1e-3, err_msg=marker)
