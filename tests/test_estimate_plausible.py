"""The estimate's plausibility check: a skeleton no person has is reported (issue 10 item 5,
"an honest report"), with the numbers that show it."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import mocap
from estimate._plausible import LEFT_RIGHT_MAX_FRACTION, PLAUSIBLE_HEIGHT_M, plausibility


def test_the_template_is_a_person() -> None:
    report = plausibility(mocap.human_template())
    assert report["issues"] == []
    assert report["height_m"] == pytest.approx(mocap.human_template().height_m())
    assert set(report["left_right_difference"]) >= {"thigh", "shank", "upperarm", "forearm"}
    assert max(report["left_right_difference"].values()) < 1e-9


@pytest.mark.parametrize("height_m", [0.6, 3.2])
def test_a_height_no_person_has_is_an_issue(height_m: float) -> None:
    low, high = PLAUSIBLE_HEIGHT_M
    report = plausibility(mocap.human_template(height_m=height_m))
    assert report["height_m"] == pytest.approx(height_m, rel=0.02)
    assert len(report["issues"]) == 1
    assert f"stands {report['height_m']:.2f} m tall (a person: {low:g}-{high:g} m)" in \
        report["issues"][0]
    for ok in (low + 0.05, high - 0.05):  # within the range: no issue
        assert plausibility(mocap.human_template(height_m=ok))["issues"] == []


def test_uneven_legs_are_an_issue_with_both_lengths() -> None:
    template = mocap.human_template()

    def with_shank(factor: float) -> mocap.Skeleton:
        segments = tuple(replace(s, end_m=s.end_m * factor) if s.name == "r_shank" else s
                         for s in template.segments)
        return template.with_segments(segments)

    lengths = template.bone_lengths_m()
    long = with_shank(1.25)
    report = plausibility(long)
    diff = report["left_right_difference"]["shank"]
    assert diff == pytest.approx(0.25 / 1.125)
    assert diff > LEFT_RIGHT_MAX_FRACTION
    assert any(f"left and right shank differ by {100 * diff:.0f} %" in i and
               f"{1e3 * lengths['l_shank']:.0f} / {1e3 * 1.25 * lengths['r_shank']:.0f} mm" in i
               for i in report["issues"])
    # A difference within the limit is no issue.
    assert plausibility(with_shank(1.05))["issues"] == []
    assert np.isfinite(report["height_m"])


def test_a_hip_above_the_other_is_an_issue_but_a_turned_pelvis_is_not() -> None:
    template = mocap.human_template()
    assert plausibility(template)["left_above_right_m"]["thigh"] == pytest.approx(0.0)

    def moved(shift: list[float]) -> mocap.Skeleton:
        return template.with_segments(tuple(
            replace(s, offset_m=s.offset_m + shift) if s.name == "r_thigh" else s
            for s in template.segments))

    report = plausibility(moved([0.0, 0.0, 0.05]))
    assert report["left_above_right_m"]["thigh"] == pytest.approx(-0.05)
    assert any("left thigh joint sits 50 mm below the right one at rest" in i
               for i in report["issues"])
    # The same hip moved forward (a drafted pelvis frame turned about the vertical): no issue.
    assert plausibility(moved([0.08, 0.0, 0.0]))["issues"] == []


def _standing(skeleton: mocap.Skeleton, n_frames: int = 4) -> mocap.Motion:
    rot = np.zeros((n_frames, len(skeleton.segments), 4))
    rot[..., 0] = 1.0
    root = np.tile(skeleton.segments[0].offset_m, (n_frames, 1))
    return mocap.Motion(100.0, skeleton.segment_names, root, rot)


def test_an_ankle_below_its_foot_markers_is_an_issue() -> None:
    template = mocap.human_template()
    report = plausibility(template, _standing(template))
    # The template's ankle sits 50 mm above its lowest foot marker (the toe's).
    assert report["ankle_above_foot_markers_m"]["left"] == pytest.approx(0.05)
    assert report["issues"] == []
    # The left foot's markers 80 mm higher on the foot: its ankle now 30 mm below them (as an
    # ankle placed from a marker on the wrong bone is), named with the marker.
    raised = template.with_landmarks(tuple(
        replace(lm, offset_m=lm.offset_m + [0.0, 0.0, 0.08]) if lm.segment in ("l_foot", "l_toes")
        else lm for lm in template.landmarks))
    report = plausibility(raised, _standing(raised))
    above = report["ankle_above_foot_markers_m"]["left"]
    assert above == pytest.approx(-0.03)
    assert any("its left ankle sits 30 mm below" in i and "the lowest marker on its left foot"
               in i for i in report["issues"])
    assert not any("right ankle" in i for i in report["issues"])
    # Without the motion there is no such check (a rest pose does not fix a foot's tilt).
    assert "left" not in plausibility(raised)["ankle_above_foot_markers_m"]
