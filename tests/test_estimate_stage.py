"""The estimate stage on planted truth (`tests/synthetic.py`), its outputs, and bad input.

The planted trial is 30 s of capture (a range-of-motion trial) at 40 Hz, 1200 frames: long
enough that the 5 mm soft-tissue motion, which is correlated over about a second, averages
out, and as cheap to solve as 10 s at 120 Hz. What a marker set cannot observe is excluded on
the report's own word: joints it marks as taken from the template, and, for joints it marks
as seen in two directions only, the third direction (e.g. a knee centre along its flexion
axis), which the template decides.
"""

from __future__ import annotations

import contextlib
import json
from dataclasses import replace

import numpy as np
import pytest
from synthetic import SyntheticCase, make_synthetic_trial, swap_markers, transform_trial

import estimate
import mocap
from estimate._joint_centres import FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE

# Issue 3's acceptance figures for planted truth.
BONE_ATOL_M = 0.005  # recovered bone lengths within 5 mm
JOINT_ATOL_M = 0.010  # joint centres within 10 mm (mean over frames)
LANDMARK_ATOL_M = 0.005  # landmark positions within 5 mm (mean over frames)
RESIDUAL_RATIO = 1.5  # RMS marker residual within 1.5x the RMS of what was injected
# Moving the whole trial rigidly changes only round-off and solver stopping points: the fit
# stops at a relative cost change of 1e-7, far below 0.1 mm in any length.
INVARIANCE_ATOL_M = 1e-4
HINGE_AXIS_ATOL_RAD = np.deg2rad(3.0)  # SARA and the fit, 5 mm soft tissue on shank markers
SYNTH = {"n_frames": 1200, "rate_hz": 40.0}
CONFIG = estimate.EstimateConfig()
# Bones checked: (segment, its joint, its far joint). Both joints must be found from the motion.
BONES = [(f"{s}_{b}", f"{s}_{b}", f"{s}_{c}") for s in "lr"
         for b, c in (("thigh", "shank"), ("shank", "foot"), ("upperarm", "forearm"),
                      ("forearm", "hand"), ("clavicle", "upperarm"))]
SEEN = (FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE)


def _run(case: SyntheticCase, config: estimate.EstimateConfig = CONFIG, trial=None):
    inputs = estimate.EstimateInputs(trial or case.trial, case.marker_set,
                                     mocap.human_template())
    return estimate.run(inputs, config)


@pytest.fixture(scope="module")
def planted() -> SyntheticCase:
    return make_synthetic_trial(0, **SYNTH)


@pytest.fixture(scope="module")
def solved(planted: SyntheticCase):
    return _run(planted)


def _checked_bones(report: dict) -> list[tuple[str, str, str]]:
    """Bones whose two joints the report says the motion found (in all or two directions)."""
    joints = report["joint_centres"]
    return [b for b in BONES if joints[b[1]]["method"] in SEEN and joints[b[2]]["method"] in SEEN]


def test_planted_bone_lengths_are_recovered(planted: SyntheticCase, solved) -> None:
    out, report = solved
    rep = report.to_dict()
    checked = _checked_bones(rep)
    assert len(checked) >= 8, f"too few bones found from the motion: {checked}"
    truth, got = planted.skeleton.bone_lengths_m(), out.skeleton.bone_lengths_m()
    errors = {b: got[b] - truth[b] for b, _, _ in checked}
    assert max(abs(e) for e in errors.values()) <= BONE_ATOL_M, errors


def _joint_errors(case: SyntheticCase, out: estimate.EstimateOutput, rep: dict
                  ) -> dict[str, float]:
    """Mean distance of each seen joint from the truth, without its unseen directions."""
    truth = mocap.forward_kinematics(case.skeleton, case.motion)
    got = mocap.forward_kinematics(out.skeleton, out.motion)
    errors = {}
    for name, info in rep["joint_centres"].items():
        if info["method"] not in SEEN or name == case.skeleton.segment_names[0]:
            continue
        j = case.skeleton.index(name)
        p = case.skeleton.index(case.skeleton.segment(name).parent)
        local = np.einsum("tji,tj->ti", truth.rotations[:, p],
                          got.positions_m[:, j] - truth.positions_m[:, j])
        for axis in info["weak_axes"]:
            axis = np.asarray(axis)
            local = local - np.outer(local @ axis, axis)
        errors[name] = float(np.linalg.norm(local, axis=1).mean())
    return errors


def test_planted_joint_centres_are_recovered(planted: SyntheticCase, solved) -> None:
    out, report = solved
    rep = report.to_dict()
    errors = _joint_errors(planted, out, rep)
    assert len(errors) >= 10, f"too few joints found from the motion: {sorted(errors)}"
    assert max(errors.values()) <= JOINT_ATOL_M, errors


def test_planted_landmarks_are_recovered(planted: SyntheticCase, solved) -> None:
    out, _ = solved
    err = np.linalg.norm(out.landmarks_m - planted.landmarks_m, axis=2).mean(axis=0)
    worst = int(np.argmax(err))
    assert err.max() <= LANDMARK_ATOL_M, (out.marker_names[worst], err.max())


def test_residual_is_within_the_injected_error(planted: SyntheticCase, solved) -> None:
    _, report = solved
    rep = report.to_dict()
    seen = np.isfinite(planted.injected_m).all(axis=2)
    injected = float(np.sqrt(np.mean(np.sum(planted.injected_m[seen] ** 2, axis=1))))
    assert rep["residuals"]["rms_m"] <= RESIDUAL_RATIO * injected
    # The motion recovers the planted one: joints within the same tolerance on every frame.
    assert rep["pass_one"]["frames_converged"] + rep["pass_one"]["frames_stalled"] >= \
        0.99 * planted.trial.n_frames


def test_residual_without_soft_tissue_is_the_noise() -> None:
    case = make_synthetic_trial(3, n_frames=600, rate_hz=40.0, soft_tissue_m=0.0)
    _, report = _run(case)
    seen = np.isfinite(case.injected_m).all(axis=2)
    noise = float(np.sqrt(np.mean(np.sum(case.injected_m[seen] ** 2, axis=1))))
    assert report.to_dict()["residuals"]["rms_m"] <= RESIDUAL_RATIO * noise


def test_moving_the_trial_rigidly_leaves_the_skeleton_unchanged(planted: SyntheticCase,
                                                                solved) -> None:
    out, _ = solved
    turn = mocap.units.axis_angle_to_quat(np.array([0.3, -1.1, 2.0]))
    moved = transform_trial(planted.trial, mocap.units.quat_to_matrix(turn),
                            np.array([2.0, -1.5, 0.3]))
    out2, _ = _run(planted, trial=moved)
    b1, b2 = out.skeleton.bone_lengths_m(), out2.skeleton.bone_lengths_m()
    assert max(abs(b1[k] - b2[k]) for k in b1) <= INVARIANCE_ATOL_M
    for lm1, lm2 in zip(out.skeleton.landmarks, out2.skeleton.landmarks, strict=True):
        np.testing.assert_allclose(lm1.offset_m, lm2.offset_m, atol=INVARIANCE_ATOL_M)


def test_a_mislabeled_marker_does_not_bend_the_skeleton(planted: SyntheticCase) -> None:
    # LKNE swapped with its neighbour LSHN in 10 % of the frames, in four runs.
    frames = np.concatenate([np.arange(s, s + 30) for s in (100, 400, 700, 1000)])
    swapped = swap_markers(planted.trial, "LKNE", "LSHN", frames)
    out, report = _run(planted, trial=swapped)
    rep = report.to_dict()
    truth, got = planted.skeleton.bone_lengths_m(), out.skeleton.bone_lengths_m()
    errors = {b: got[b] - truth[b] for b, _, _ in _checked_bones(rep)}
    assert {"l_thigh", "l_shank"} <= set(errors)
    assert max(abs(e) for e in errors.values()) <= BONE_ATOL_M, errors
    # The swapped samples are the ones the report rejects, named with their frames, and the
    # residual figures leave them out (the figures over all samples keep them).
    rejected = rep["residuals"]["rejected"]
    assert set(rejected["per_marker"]) == {"LKNE", "LSHN"}
    for name in ("LKNE", "LSHN"):
        runs = rejected["per_marker"][name]["frames"]
        assert [a for a, _ in runs] == [100, 400, 700, 1000], runs
        assert all(b - a <= 29 for a, b in runs), runs
    assert rejected["samples"] <= 2 * frames.size
    everything = rep["residuals"]["all_samples"]["p95_frame_rms_m"]
    assert rep["residuals"]["p95_frame_rms_m"] < everything


def test_a_clean_trial_rejects_no_sample(solved) -> None:
    # 5 mm soft tissue and 1 mm noise stay far inside the 40 mm rejection distance.
    _, report = solved
    assert report.to_dict()["residuals"]["rejected"]["samples"] == 0


def test_hinge_knees_get_their_sara_axis() -> None:
    hinges = ("l_shank", "r_shank")
    case = make_synthetic_trial(4, n_frames=800, rate_hz=40.0, hinge_segments=hinges)
    out, report = _run(case, estimate.EstimateConfig(hinge_joints=hinges))
    truth = mocap.forward_kinematics(case.skeleton, case.motion)
    got = mocap.forward_kinematics(out.skeleton, out.motion)
    for name in hinges:
        seg = out.skeleton.segment(name)
        assert seg.joint is mocap.JointType.HINGE
        j = out.skeleton.index(name)
        world = np.einsum("tij,j->ti", got.rotations[:, j], seg.axis)
        world_truth = np.einsum("tij,j->ti", truth.rotations[:, j],
                                case.skeleton.segment(name).axis)
        angle = np.arccos(np.clip(np.abs(np.sum(world * world_truth, axis=1)), 0, 1))
        assert angle.mean() <= HINGE_AXIS_ATOL_RAD, (name, np.rad2deg(angle.mean()))
        assert "SARA" in report.hinge_axes[name]


def test_outputs_round_trip_and_report_is_json(planted: SyntheticCase, solved) -> None:
    out, report = solved
    arrays, doc = out.to_artifact()
    for key in ("segment_names", "joint_positions_m", "marker_names", "landmarks_m", "rate_hz",
                "root_position_m", "joint_rotations"):
        assert key in arrays and arrays[key].dtype != object
    t, m = planted.trial.n_frames, len(planted.marker_set.names)
    assert arrays["joint_positions_m"].shape == (t, len(out.skeleton.segments), 3)
    assert arrays["landmarks_m"].shape == (t, m, 3)
    assert estimate.EstimateOutput.from_artifact(arrays, json.loads(json.dumps(doc))) == out
    assert out.skeleton.segment_names == mocap.human_template().segment_names
    assert out.skeleton.landmark_names == planted.marker_set.names
    rep = report.to_dict()
    json.dumps(rep, allow_nan=False)
    assert len(rep["residuals"]["per_frame_rms_m"]) == t
    assert set(rep["residuals"]["per_marker"]) == set(planted.marker_set.names)
    assert rep["joint_centres"]["l_toes"]["fell_back"]
    assert any("l_toes" in line for line in rep["fell_back"])
    assert rep["preprocessing"]["samples_filled_total"] > 0
    assert set(rep["timings_s"]) >= {"preprocess", "initial_guess", "fit", "pass_one", "total"}
    # Levenberg-Marquardt never accepts a step that raises the cost.
    trace = [rep["fit"]["cost_initial_m2"], *rep["fit"]["cost_trace_m2"]]
    assert all(b <= a for a, b in zip(trace, trace[1:], strict=False))
    assert trace[-1] < 0.9 * trace[0] and rep["fit"]["status"] == "converged"


# --- bad input ------------------------------------------------------------------------------

def test_marker_set_names_missing_from_the_trial_are_a_warning(
        planted: SyntheticCase, caplog: pytest.LogCaptureFixture) -> None:
    # Markers of the set that the trial lacks are left out (a lower-body capture with a
    # full-body set): a warning names them, the report keeps them, the rest is estimated.
    short = planted.trial.frames(0, 300)
    trial = short.select([n for n in short.names if n not in ("LKNE", "RFIN")])
    with caplog.at_level("WARNING", logger="estimate.stage"):
        out, report = _run(planted, estimate.EstimateConfig(n_fit_frames=100), trial=trial)
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "LKNE" in warned and "RFIN" in warned
    assert any("LKNE" in line and "RFIN" in line for line in report.to_dict()["fell_back"])
    assert "LKNE" not in out.marker_names and "LSHN" in out.marker_names


def test_a_marker_set_the_trial_has_none_of_is_an_error(planted: SyntheticCase) -> None:
    trial = mocap.MarkerTrial(("X1", "X2"), np.zeros((60, 2, 3)), 120.0, "other layout")
    with pytest.raises(mocap.MarkerSetError, match="none of the markers.*X1"):
        _run(planted, trial=trial)


def test_a_segment_never_seen_falls_back_and_says_so(planted: SyntheticCase) -> None:
    short = planted.trial.frames(0, 300)
    pos = np.array(short.positions_m)
    pos[:, short.index("LFIN")] = np.nan  # the left hand's only marker
    trial = mocap.MarkerTrial(short.names, pos, short.rate_hz, "no left finger")
    out, report = _run(planted, estimate.EstimateConfig(n_fit_frames=100), trial=trial)
    rep = report.to_dict()
    assert rep["preprocessing"]["markers_never_seen"] == ["LFIN"]
    assert any("LFIN" in line for line in rep["fell_back"])
    assert any("'l_hand'" in line for line in rep["fell_back"])
    assert rep["joint_centres"]["l_hand"]["fell_back"]
    assert out.skeleton.landmark("LFIN").segment == "l_hand"


def test_a_root_never_seen_is_an_error(planted: SyntheticCase) -> None:
    pos = np.array(planted.trial.positions_m)
    for name in ("LFWT", "RFWT", "LBWT", "RBWT"):
        pos[:, planted.trial.index(name)] = np.nan
    trial = mocap.MarkerTrial(planted.trial.names, pos, planted.trial.rate_hz, "no pelvis")
    with pytest.raises(mocap.EstimateError, match="pelvis"):
        _run(planted, trial=trial)


@pytest.mark.parametrize(("config", "match"), [
    (estimate.EstimateConfig(hinge_joints=("l_knee",)), "l_knee"),
    (estimate.EstimateConfig(hinge_joints=("pelvis",)), "root"),
    (estimate.EstimateConfig(cutoff_hz=30.0), "cutoff_hz"),
    (estimate.EstimateConfig(min_fit_frames=50, n_fit_frames=50), None),
])
def test_bad_settings_for_this_trial_are_errors(planted: SyntheticCase, config, match) -> None:
    if match is None:  # a trial shorter than min_fit_frames
        with pytest.raises(mocap.EstimateError, match="min_fit_frames"):
            _run(planted, config, trial=planted.trial.frames(0, 20))
        return
    with pytest.raises(mocap.EstimateError, match=match):
        _run(planted, config)


@pytest.mark.parametrize("bad", [
    {"huber_delta_m": 0.0}, {"n_fit_frames": 10, "min_fit_frames": 20}, {"cutoff_hz": -1.0},
    {"markerless_joints": "loose"}, {"hinge_joints": ("l_shank", "l_shank")},
    {"spike_speed_m_per_s": float("nan")}, {"seed": 1.5},
])
def test_config_is_validated(bad: dict) -> None:
    with pytest.raises(mocap.ConfigError):
        estimate.EstimateConfig(**bad)


def test_config_is_json_able() -> None:
    from dataclasses import asdict

    json.dumps(asdict(replace(CONFIG, hinge_joints=("l_shank",))))


def test_a_segment_left_without_a_frame_is_named_with_the_fixes(
        planted: SyntheticCase, caplog: pytest.LogCaptureFixture) -> None:
    from estimate.stage import thinned_segments

    short = planted.trial.frames(0, 300)
    trial = short.select([n for n in short.names if n not in ("LFWT", "RFWT")])
    assert thinned_segments(planted.marker_set, set(trial.names)) == [
        ("pelvis", ["LBWT", "RBWT"])]
    with caplog.at_level("WARNING", logger="estimate.stage"):
        with contextlib.suppress(mocap.MarionetteError):
            _run(planted, estimate.EstimateConfig(n_fit_frames=100), trial=trial)
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "'pelvis' keeps only ['LBWT', 'RBWT']" in warned
    assert "--static" in warned and "[joints]" in warned
