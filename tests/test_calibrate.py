"""Subject calibration and reuse, estimate side (issue 10 item 4), on the bundled CMU 01_01.

- `run` with a given skeleton (`EstimateInputs.skeleton`) on the first 240 frames, with the
  skeleton of a full-trial run: identical bone lengths, median frame RMS residual <= 6 mm, and
  pass one only (no fit). Its time against a fresh fit is measured in `bench/calibrate.py`.
- `calibrate` over three slices gives one skeleton (the template's tree, a landmark for every
  marker) and a report per trial.
- A given skeleton whose markers or segments do not match is a clear error naming them and
  the fix; a static trial is refused until static calibration lands.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import estimate
import mocap
from mocap.errors import EstimateError, MarkerSetError
from mocap.io.trial import read_trial

DATA = Path(__file__).resolve().parents[1] / "examples" / "data"
CMU_TRIAL = DATA / "cmu" / "01_01.c3d"

FIRST_FRAMES = 240  # issue 10: "its first 240 frames"
GIVEN_MEDIAN_RMS_MAX_M = 0.006  # issue 10: "residual <= 6 mm" with --skeleton
CALIBRATED_MEDIAN_RMS_MAX_M = 0.006  # fitted frames of a calibration, as for a run (issue 3)
SLICES = ((0, 800), (800, 1600), (1600, 2400))


@pytest.fixture(scope="module")
def trial() -> mocap.MarkerTrial:
    if not CMU_TRIAL.exists():
        pytest.skip(f"{CMU_TRIAL} is absent (bundled sample data)")
    return read_trial(CMU_TRIAL)


@pytest.fixture(scope="module")
def full(trial) -> estimate.EstimateOutput:
    """A full-trial run (the skeleton that the slice reuses)."""
    inputs = estimate.EstimateInputs(trial, mocap.load_marker_set("cmu"), mocap.human_template())
    out, _ = estimate.run(inputs, estimate.EstimateConfig())
    return out


def _given(trial, skeleton, **kw) -> tuple[estimate.EstimateOutput, dict]:
    inputs = estimate.EstimateInputs(trial.frames(0, FIRST_FRAMES), mocap.load_marker_set("cmu"),
                                     mocap.human_template(), skeleton=skeleton, **kw)
    out, report = estimate.run(inputs, estimate.EstimateConfig())
    return out, report.to_dict()


def test_a_given_skeleton_runs_pass_one_only_with_identical_bones(trial, full) -> None:
    out, report = _given(trial, full.skeleton)
    res = report["residuals"]
    print(f"\n--skeleton on the first {FIRST_FRAMES} frames: median frame RMS "
          f"{res['median_frame_rms_m'] * 1e3:.2f} mm, p95 {res['p95_frame_rms_m'] * 1e3:.2f} mm; "
          f"{report['timings_s']['total']:.2f} s")
    assert out.skeleton == full.skeleton  # the given skeleton, landmarks included
    assert out.skeleton.bone_lengths_m() == full.skeleton.bone_lengths_m()
    assert report["bone_lengths_m"] == full.skeleton.bone_lengths_m()
    assert res["median_frame_rms_m"] <= GIVEN_MEDIAN_RMS_MAX_M
    assert report["fit"]["status"] == "given"
    assert "fit" not in report["timings_s"] and "initial_guess" not in report["timings_s"]
    assert out.motion.n_frames == FIRST_FRAMES and out.landmarks_m.shape[0] == FIRST_FRAMES
    assert out.marker_names == mocap.load_marker_set("cmu").names
    # The output reloads like any estimate output (same artifact keys).
    assert estimate.EstimateOutput.from_artifact(*out.to_artifact()) == out


def test_a_given_skeleton_with_its_landmarks_in_another_order_is_reordered(trial, full) -> None:
    shuffled = full.skeleton.with_landmarks(reversed(full.skeleton.landmarks))
    out, _ = _given(trial, shuffled)
    assert out.skeleton.landmark_names == mocap.load_marker_set("cmu").names
    assert out.skeleton == full.skeleton


def test_a_skeleton_whose_markers_do_not_match_names_them_and_the_fix(trial, full) -> None:
    lms = tuple(lm for lm in full.skeleton.landmarks if lm.marker not in ("LFHD", "RKNE"))
    with pytest.raises(MarkerSetError, match=r"no landmark for markers \['LFHD', 'RKNE'\]"
                       r".*marionette calibrate.*--marker-set cmu"):
        _given(trial, full.skeleton.with_landmarks(lms))
    moved = tuple(replace(lm, segment="l_shank") if lm.marker == "LTHI" else lm
                  for lm in full.skeleton.landmarks)
    with pytest.raises(MarkerSetError, match=r"LTHI: l_shank vs l_thigh"):
        _given(trial, full.skeleton.with_landmarks(moved))


def test_a_skeleton_of_another_tree_names_the_segments(trial, full) -> None:
    segs = tuple(replace(s, parent="thorax") if s.name == "head" else s
                 for s in full.skeleton.segments)
    with pytest.raises(EstimateError, match=r"head: thorax vs neck.*actor_skeleton.json"):
        _given(trial, full.skeleton.with_segments(segs))


def test_a_static_trial_goes_to_run_and_calibrate(trial, full) -> None:
    # A static trial of the same layout (here: the trial's first frames, no static-only
    # markers) is accepted everywhere; with a given skeleton there is nothing to calibrate.
    static = trial.frames(0, 60)
    given, _ = _given(trial, full.skeleton, static=static)
    assert given.skeleton.bone_lengths_m() == full.skeleton.bone_lengths_m()
    inputs = estimate.EstimateInputs(trial.frames(0, FIRST_FRAMES), mocap.load_marker_set("cmu"),
                                     mocap.human_template(), static=static)
    out, _ = estimate.run(inputs, estimate.EstimateConfig())
    assert out.motion.n_frames == FIRST_FRAMES
    cal = estimate.CalibrateInputs((trial.frames(0, FIRST_FRAMES),), mocap.load_marker_set("cmu"),
                                   mocap.human_template(), static=static)
    calibrated, _ = estimate.calibrate(cal, estimate.EstimateConfig())
    assert calibrated.skeleton.segment_names == out.skeleton.segment_names


def test_calibrate_over_slices_gives_one_skeleton_and_a_report_per_trial(trial) -> None:
    marker_set, template = mocap.load_marker_set("cmu"), mocap.human_template()
    trials = tuple(trial.frames(a, b) for a, b in SLICES)
    out, report = estimate.calibrate(estimate.CalibrateInputs(trials, marker_set, template),
                                     estimate.EstimateConfig())
    doc = report.to_dict()
    sk = out.skeleton
    assert sk.segment_names == template.segment_names
    assert [s.parent for s in sk.segments] == [s.parent for s in template.segments]
    assert sk.landmark_names == marker_set.names
    assert [t["frames"] for t in doc["trials"]] == [b - a for a, b in SLICES]
    # The fit frames come from every slice (chosen across them for range of motion).
    assert all(t["fit_frames"] > 0 for t in doc["trials"])
    assert sum(t["fit_frames"] for t in doc["trials"]) == doc["fit"]["n_frames"]
    for t in doc["trials"]:
        print(f"\n{t['fit_frames']} fitted frames of {t['frames']}: median frame RMS "
              f"{t['median_frame_rms_m'] * 1e3:.2f} mm")
        assert t["median_frame_rms_m"] <= CALIBRATED_MEDIAN_RMS_MAX_M
    assert doc["bone_lengths_m"] == sk.bone_lengths_m()
    assert len(doc["preprocessing"]) == len(SLICES)
    assert estimate.CalibrateOutput.from_artifact(*out.to_artifact()) == out
    # The calibrated skeleton is usable as a given skeleton.
    again, rep = _given(trial, sk)
    assert again.skeleton == sk
    assert rep["residuals"]["median_frame_rms_m"] <= GIVEN_MEDIAN_RMS_MAX_M


def test_calibrate_checks_its_trials(trial) -> None:
    marker_set, template = mocap.load_marker_set("cmu"), mocap.human_template()
    with pytest.raises(EstimateError, match="at least one trial"):
        estimate.calibrate(estimate.CalibrateInputs((), marker_set, template),
                           estimate.EstimateConfig())
    short = (trial.frames(0, 20), trial.frames(20, 40))
    with pytest.raises(EstimateError, match="40 frames together"):
        estimate.calibrate(estimate.CalibrateInputs(short, marker_set, template),
                           estimate.EstimateConfig())
    # A marker one trial lacks is left out of the calibration (a warning, as in `run`).
    lacking = trial.frames(100, 200).select([n for n in trial.names if n != "LFHD"])
    out, _ = estimate.calibrate(estimate.CalibrateInputs((trial.frames(0, 100), lacking),
                                                         marker_set, template),
                                estimate.EstimateConfig(n_fit_frames=100))
    assert "LFHD" not in out.skeleton.landmark_names and "RFHD" in out.skeleton.landmark_names


def test_a_single_trial_calibration_is_the_run_s_skeleton(trial) -> None:
    """`run` and `calibrate` share the fit (`fit_trials`): on one trial they agree exactly."""
    marker_set, template = mocap.load_marker_set("cmu"), mocap.human_template()
    part = trial.frames(0, 600)
    out, _ = estimate.run(estimate.EstimateInputs(part, marker_set, template),
                          estimate.EstimateConfig())
    cal, _ = estimate.calibrate(estimate.CalibrateInputs((part,), marker_set, template),
                                estimate.EstimateConfig())
    assert cal.skeleton == out.skeleton
    assert np.array_equal(np.array(list(cal.skeleton.bone_lengths_m().values())),
                          np.array(list(out.skeleton.bone_lengths_m().values())))
