"""The estimate on planted truth with a gait lab's layout (issue 10, Done when: "thigh/shank
clusters, no knee marker in the dynamic trial, epicondyle/malleolus markers in a synthetic static
trial: joint centres within 10 mm, knee flexion within 2 deg RMS").

The truth is CMU subject 01's Vicon solve wearing a lab cluster set (`gait_lab_planted`): four
pelvis markers placed so Harrington 2007 gives the true hips, a rigid four-marker plate per thigh
and shank, three foot markers, femoral epicondyles and malleoli in the static trial only; 1 mm
noise, 5 mm slow soft-tissue wobble on the walk. The estimate runs with the static trial and
the set's `[joints]` (hips harrington2007, knees and ankles midpoints), read from a TOML file.

Measured (01_01 frames 1860-2400, seed 0; median over frames of |ours - truth|, mm):

    plates      hip L/R    knee L/R   ankle L/R   knee flexion RMS L/R
    rigid       7.5 / 7.7  3.1 / 3.4  2.8 / 2.5   0.84 / 1.05 deg
    independent 7.5 / 7.2  2.2 / 2.6  2.1 / 2.7   0.74 / 0.90 deg

(seeds 1-3 alike: hips 6.5-8.1, knees 2.2-3.8, ankles 2.1-3.1 mm, knees 0.55-1.12 deg). The
Harrington centres themselves are 3 mm from the truth; the hips' 7 mm is the fit's left/right
bone-length symmetry (`symmetry_weight`) at work: the ASF femurs differ by 15 mm (404 / 420 mm),
and the fit moves the left hip up and the right hip down by ~6 mm each to even the thighs
(with `symmetry_weight = 0` the hips are 2.1-2.6 mm off, and exact without noise and wobble).
Without the static trial the knees and ankles fall back (template or one-axis functional
centres) 32-89 mm off.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gait_lab_planted import (
    CMU_DATA,
    LAB_JOINTS,
    STATIC_ONLY,
    LabCase,
    lab_case,
    lab_marker_set,
    lab_marker_set_toml,
)
from gait_references import hip_knee_ankle_flexion_deg

import estimate
import mocap
from estimate import _rules
from mocap import MarkerSet

pytestmark = pytest.mark.skipif(
    not all((CMU_DATA / f).is_file() for f in ("01.asf", "01_01.amc", "01_01.c3d")),
    reason=f"the CMU subject-01 solve under {CMU_DATA} is absent (not part of the repository)")

JOINT_CENTRE_MAX_M = 0.010  # issue 10: joint centres within 10 mm (median over frames)
KNEE_FLEXION_RMS_MAX_DEG = 2.0  # issue 10: knee flexion within 2 deg RMS
# The planted layout is exact: on noiseless markers the Harrington regression and the
# midpoints give the ASF centres to round-off.
EXACT_M = 1e-9
SIDES = ("l", "r")


def _marker_set(tmp: Path) -> MarkerSet:
    path = tmp / "gait_lab.markers.toml"
    path.write_text(lab_marker_set_toml(), encoding="utf-8")
    return MarkerSet.from_toml(path, "gait_lab_planted")


def _run(case: LabCase, marker_set: MarkerSet, static: bool
         ) -> tuple[estimate.EstimateOutput, estimate.EstimateReport]:
    inputs = estimate.EstimateInputs(case.trial, marker_set, mocap.human_template(),
                                     static=case.static if static else None)
    return estimate.run(inputs, estimate.EstimateConfig())


def _ours(out: estimate.EstimateOutput) -> dict[str, np.ndarray]:
    """Our hip, knee and ankle centres: the joints (frame origins) of thigh, shank and foot."""
    pos = mocap.forward_kinematics(out.skeleton, out.motion).positions_m
    return {f"{s}_{joint}": pos[:, out.skeleton.index(f"{s}_{segment}")]
            for s in SIDES for joint, segment in LAB_JOINTS.items()}


@pytest.fixture(scope="module", params=["rigid", "independent"])
def calibrated(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
               ) -> tuple[LabCase, dict[str, np.ndarray], estimate.EstimateReport]:
    case = lab_case(plate_wobble=request.param)
    out, report = _run(case, _marker_set(tmp_path_factory.mktemp("lab")), static=True)
    return case, _ours(out), report


def test_the_planted_layout_is_exact(tmp_path: Path) -> None:
    case = lab_case(noise_m=0.0, wobble_m=0.0)
    assert _marker_set(tmp_path) == lab_marker_set()
    assert not set(STATIC_ONLY) & set(case.trial.names)
    assert case.static.names == case.marker_set.names
    # Harrington 2007 on the walk's pelvis markers gives the ASF hips.
    points, _ = _rules.evaluate(case.marker_set.restricted_to(case.trial.names)[0],
                                case.trial.names, case.trial.positions_m, mocap.human_template(),
                                {})
    for s in SIDES:
        hip = points[f"{s}_thigh"][0].points_m
        assert np.abs(hip - case.joint_centres_m[f"{s}_hip"]).max() < EXACT_M
    # In the static trial the condyles' and malleoli's midpoints are the ASF knee and ankle.
    poses = mocap.forward_kinematics(case.skeleton, case.static_motion).positions_m
    st = case.static
    for s in SIDES:
        up = s.upper()
        for pair, bone in (((f"{up}LFC", f"{up}MFC"), f"{s}tibia"),
                           ((f"{up}LMA", f"{up}MMA"), f"{s}foot")):
            a, b = (st.positions_m[:, st.index(m)] for m in pair)
            mid = 0.5 * (a + b)
            assert np.abs(mid - poses[:, case.skeleton.index(bone)]).max() < EXACT_M
        # Standing straight: the knee is below the hip, flexion 0.
        hip, knee, ankle = (poses[0, case.skeleton.index(f"{s}{b}")]
                            for b in ("femur", "tibia", "foot"))
        assert hip_knee_ankle_flexion_deg(hip, knee, ankle) == pytest.approx(0.0, abs=1e-6)
        assert np.linalg.norm((hip - knee)[:2]) < EXACT_M


def test_lab_case_is_seeded() -> None:
    a, b = lab_case(seed=5), lab_case(seed=5, plate_wobble="independent")
    np.testing.assert_array_equal(a.trial.positions_m, lab_case(seed=5).trial.positions_m)
    assert not np.array_equal(a.trial.positions_m, b.trial.positions_m)
    # A rigid plate's markers share one wobble.
    k = [a.trial.index(f"LTH{i}") for i in range(1, 5)]
    plate = np.asarray(a.wobble_m)[:, k]
    np.testing.assert_allclose(plate, plate[:, :1].repeat(4, axis=1), atol=1e-15)
    assert np.linalg.norm(a.wobble_m, axis=2).max() <= 0.005 + 1e-12


def test_joint_centres_with_the_static_trial(calibrated) -> None:
    case, ours, report = calibrated
    print(f"\n{case.name}: median |ours - truth| [mm]")
    errors = {}
    for key, truth in case.joint_centres_m.items():
        errors[key] = float(np.median(np.linalg.norm(ours[key] - truth, axis=1)))
        print(f"  {key:8s} {errors[key] * 1e3:5.1f}")
    for s in SIDES:
        for joint, segment in LAB_JOINTS.items():
            assert report.joint_centres[f"{s}_{segment}"]["method"] == "anatomical", \
                (s, joint, report.joint_centres[f"{s}_{segment}"])
    for key, err in errors.items():
        assert err <= JOINT_CENTRE_MAX_M, (key, err)


def test_knee_flexion_with_the_static_trial(calibrated) -> None:
    case, ours, _ = calibrated
    for s in SIDES:
        flexion = hip_knee_ankle_flexion_deg(ours[f"{s}_hip"], ours[f"{s}_knee"],
                                             ours[f"{s}_ankle"])
        truth = case.knee_flexion_deg[s]
        rms = float(np.sqrt(np.mean((flexion - truth) ** 2)))
        print(f"\n{case.name}: {s} knee flexion RMS {rms:.2f} deg (truth "
              f"{truth.min():.0f}-{truth.max():.0f} deg)")
        assert rms <= KNEE_FLEXION_RMS_MAX_DEG, (s, rms)


def test_without_the_static_trial_knees_and_ankles_are_not_anatomical(tmp_path: Path) -> None:
    case = lab_case()
    out, report = _run(case, _marker_set(tmp_path), static=False)
    ours = _ours(out)
    for s in SIDES:
        for joint, segment in (("knee", "shank"), ("ankle", "foot")):
            entry = report.joint_centres[f"{s}_{segment}"]
            err = np.median(np.linalg.norm(ours[f"{s}_{joint}"] - case.joint_centres_m[
                f"{s}_{joint}"], axis=1))
            print(f"\nwithout static: {s}_{joint} {err * 1e3:.0f} mm ({entry['method']})")
            assert entry["method"] != "anatomical", (s, segment, entry)
    said = " ".join(report.fell_back)
    for name in STATIC_ONLY:
        assert name in said, (name, report.fell_back)
