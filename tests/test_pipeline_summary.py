"""Stage headlines: fixed, named figures read from stored reports, for the run summary table
and the batch summary's columns."""

from __future__ import annotations

import math

import pytest

import estimate
import retarget
import simulate
from mocap import Figure, MarionetteError
from pipeline.summary import headline_columns, headline_lines

STAGE_HEADLINES = {"estimate": estimate.headline, "retarget": retarget.headline,
                   "simulate": simulate.headline}


def test_figures_are_named_and_finite() -> None:
    assert Figure("x_mm", "x", math.nan, "mm").value is None
    assert Figure("x_mm", "x", 1.25, "mm", ".1f").formatted() == "1.2"
    assert Figure("n", "n", None).formatted() == ""
    with pytest.raises(MarionetteError, match="figure name"):
        Figure("x.mm", "x", 1.0)


@pytest.mark.parametrize("stage", sorted(STAGE_HEADLINES))
def test_a_headline_has_the_same_names_whatever_the_report(stage: str) -> None:
    headline = STAGE_HEADLINES[stage]
    empty = headline({})
    assert empty and all(f.value is None for f in empty)
    names = [f.name for f in empty]
    assert len(set(names)) == len(names)
    # Wrong types and missing tables give None too, never an exception.
    odd = headline({"residuals": [1, 2], "marker_error_mm": "big", "character": 3,
                    "limb_reach_deg": {"left_knee": None}, "frames_per_s": True})
    assert [f.name for f in odd] == names and all(f.value is None for f in odd)


def test_headlines_read_the_stored_reports() -> None:
    reports = {
        "estimate": {"residuals": {"median_frame_rms_m": 0.0031, "p95_frame_rms_m": 0.0062},
                     "fit": {"status": "converged"}, "pass_one": {"frames_per_s": 1234.4}},
        "retarget": {"character": "toon", "leg_ratio": 0.8125, "floor_height_m": -0.0123},
        "simulate": {"method": "physics", "marker_error_mm": {"mean": 2.04, "p95": 4.5},
                     "skate_mm_per_frame": {"mean": 0.123, "p95": 0.5},
                     "penetration_mm": {"p95": 1.0, "max": 2.25}, "jitter_m_per_s3": 1500.0,
                     "frames_per_s": 99.6,
                     "limb_reach_deg": {"right_knee": {"output_markers_deg": 170.0,
                                                       "data_markers_deg": 172.5}}},
    }
    heads = [(s, STAGE_HEADLINES[s](reports[s])) for s in ("estimate", "retarget", "simulate")]
    assert headline_lines(heads) == [
        ("estimate", "marker residual, median frame RMS", "3.1 mm"),
        ("estimate", "marker residual, p95 frame RMS", "6.2 mm"),
        ("estimate", "skeleton fit", "converged"),
        ("estimate", "pass one frames/s", "1,234"),
        ("retarget", "character", "toon"),
        ("retarget", "leg-length ratio", "0.81"),
        ("retarget", "floor height", "-12.3 mm"),
        ("simulate", "method", "physics"),
        ("simulate", "marker error mean / p95", "2.0 / 4.5 mm"),
        ("simulate", "planted-foot skate mean / p95", "0.12 / 0.50 mm/frame"),
        ("simulate", "floor penetration p95 / max", "1.0 / 2.2 mm"),
        ("simulate", "jitter (landmark jerk)", "1,500 m/s^3"),
        ("simulate", "frames/s", "100"),
        ("simulate", "right knee reach, output / data", "170.0 / 172.5 deg"),
    ]
    columns = headline_columns(heads)
    assert columns["simulate.marker_error_mean_mm"] == 2.04
    assert columns["retarget.floor_height_mm"] == pytest.approx(-12.3)
    assert columns["simulate.left_knee_reach_deg"] is None
    assert list(columns)[:2] == ["estimate.residual_median_frame_rms_mm",
                                 "estimate.residual_p95_frame_rms_mm"]


def test_undetermined_key_joints_are_named_with_the_fixes() -> None:
    from pipeline.summary import undetermined_joints, undetermined_warning

    report = {"joint_centres": {
        "l_shank": {"fell_back": True, "detail": "too little range of motion"},
        "r_shank": {"fell_back": False, "detail": "sphere fit"},
        "l_hand": {"fell_back": True, "detail": "no seen marker on or below this segment"},
        "lumbar": {"fell_back": True, "detail": "split"},
    }}
    assert undetermined_joints(report) == ["left knee"]
    warning = undetermined_warning(report)
    assert warning is not None and "left knee" in warning
    assert "--static" in warning and "calibrate" in warning and "[joints]" in warning
    assert undetermined_warning({"joint_centres": {}}) is None


def test_rejected_samples_are_named_with_their_frames() -> None:
    from pipeline.summary import estimate_warnings, rejected_warning

    report = {"residuals": {"rejected": {"beyond_m": 0.04, "samples": 300, "per_marker": {
        "RFHD": {"samples": 260, "frames": [[948, 963], [998, 1078], [1174, 1214]]},
        "CLAV": {"samples": 40, "frames": [[1143, 1182]]}}}}}
    warning = rejected_warning(report)
    assert warning is not None
    assert warning.index("RFHD (260 in frames 948-963 998-1078 1174-1214)") < warning.index(
        "CLAV (40 in frames 1143-1182)")
    assert "40 mm" in warning and "markers check" in warning
    assert rejected_warning({"residuals": {"rejected": {"per_marker": {}}}}) is None
    assert estimate_warnings({}) == []


def test_a_robot_run_headline_gives_its_checks() -> None:
    report = {"method": "physics", "robot": {
        "joint_limits": {"violation_frames": 0}, "joint_speed": {"frames_above": 590},
        "self_penetration_mm": {"max": 44.19}, "torque": {"frames_within_fraction": 0.445}}}
    lines = {label: value for _, label, value in headline_lines([("simulate",
                                                                   simulate.headline(report))])}
    assert lines["robot: frames past a joint limit"] == "0"
    assert lines["robot: frames above the joint-speed limit"] == "590"
    assert lines["robot: self-penetration max"] == "44.2 mm"
    assert lines["robot: frames within the torque ranges"] == "44%"
    # A human character's run shows none of them.
    human = headline_lines([("simulate", simulate.headline({"method": "physics"}))])
    assert not any(label.startswith("robot") for _, label, _ in human)


def test_an_implausible_skeleton_is_a_warning_naming_the_checks() -> None:
    from pipeline.summary import estimate_warnings, implausible_warning

    issues = ["the actor stands 3.21 m tall (a person: 0.8-2.5 m)"]
    warning = implausible_warning({"plausibility": {"issues": issues}})
    assert warning is not None and issues[0] in warning
    assert "markers check" in warning and "--units" in warning and "--prefix" in warning
    assert implausible_warning({"plausibility": {"issues": []}}) is None
    assert estimate_warnings({"plausibility": {"issues": issues}}) == [warning]
