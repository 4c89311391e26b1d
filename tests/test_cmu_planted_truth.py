"""Planted truth from the CMU Vicon solves (`cmu_planted_truth`): the fit of the virtual markers
to the real ones, the generator's errors and seeding, and the truth joint centres and bones.

Measured on 01_01 (2751 frames): the fitted virtual markers sit 12.1 mm (median over all
samples; p95 34 mm) from the real ones, per marker 1.2 mm (LANK/RANK) to 18.4 mm (RFRM).
"""

from __future__ import annotations

import numpy as np
import pytest
from cmu_planted_truth import (
    CMU_DATA,
    SIDES,
    PlantedCase,
    SubjectModel,
    fit_report,
    planted_trial,
    subject_01,
    subject_11,
)

from mocap import forward_kinematics

pytestmark = pytest.mark.skipif(
    not all((CMU_DATA / f).is_file() for f in ("01.asf", "01_01.amc", "01_01.c3d", "11.asf",
                                                "11_01.amc")),
    reason=f"the CMU solves under {CMU_DATA} are absent (not part of the repository)")

FIT_MEDIAN_M = (0.005, 0.02)  # all samples (measured 12.1 mm; the solve's own error ~15 mm)
FIT_MARKER_MEDIAN_MAX_M = 0.025  # every marker (worst measured 18.4 mm)
NOISE_M = 0.001
WOBBLE_M = 0.005
FK_ATOL_M = 1e-9


@pytest.fixture(scope="module")
def s01() -> SubjectModel:
    return subject_01()


@pytest.fixture(scope="module")
def whole(s01: SubjectModel) -> PlantedCase:
    return planted_trial(s01, seed=3)


def test_virtual_markers_fit_the_real_ones(s01: SubjectModel) -> None:
    report = fit_report(s01)
    print(f"fit: median {1000 * report.median_m:.1f} mm, p95 {1000 * report.p95_m:.1f} mm")
    assert FIT_MEDIAN_M[0] <= report.median_m <= FIT_MEDIAN_M[1]
    assert len(report.markers) == 41
    for name, p in report.markers.items():
        assert p.median_fit_m is not None and p.median_fit_m <= FIT_MARKER_MEDIAN_MAX_M, name
        assert p.samples > 2500, name
    bones = report.bones
    assert bones["pelvis"] == "root" and bones["thorax"] == "thorax"
    assert bones["l_forearm"] == "lwrist" and bones["r_thigh"] == "rfemur"
    assert bones["l_foot"] == "lfoot" and bones["head"] == "head"


def test_generator_is_seeded(s01: SubjectModel) -> None:
    a = planted_trial(s01, 100, 400, seed=7, gap_fraction=0.05)
    b = planted_trial(s01, 100, 400, seed=7, gap_fraction=0.05)
    c = planted_trial(s01, 100, 400, seed=8, gap_fraction=0.05)
    np.testing.assert_array_equal(a.trial.positions_m, b.trial.positions_m)
    assert not np.array_equal(a.trial.positions_m, c.trial.positions_m, equal_nan=True)
    np.testing.assert_array_equal(a.virtual_m, c.virtual_m)


def test_noise_and_wobble_amplitudes(whole: PlantedCase) -> None:
    noise, wobble = whole.noise_m, whole.wobble_m
    assert noise.std() == pytest.approx(NOISE_M, rel=0.02)
    assert abs(noise.mean()) < 1e-4
    size = np.linalg.norm(wobble, axis=2)
    assert size.max() <= WOBBLE_M + 1e-12
    assert np.percentile(size.max(axis=0), 10) >= 0.9 * WOBBLE_M  # reached on a 23 s trial
    np.testing.assert_allclose(whole.trial.positions_m, whole.virtual_m + wobble + noise,
                               atol=1e-15)
    assert np.isfinite(whole.trial.positions_m).all()  # no gaps unless asked for


def test_wobble_is_fixed_in_the_bone_frame(s01: SubjectModel, whole: PlantedCase) -> None:
    poses = forward_kinematics(whole.skeleton, whole.motion)
    k = whole.trial.index("LKNE")
    j = whole.skeleton.index(s01.placements[k].bone)
    local = np.einsum("tji,tj->ti", poses.rotations[:, j], whole.wobble_m[:, k])
    # Three orthogonal sines of 0.5-2 Hz: the bone-frame wobble has no power above 2 Hz.
    spectrum = np.abs(np.fft.rfft(local, axis=0))
    freq = np.fft.rfftfreq(local.shape[0], 1.0 / whole.trial.rate_hz)
    assert spectrum[freq > 2.5].max() < 0.05 * spectrum.max()
    # Slow: at most 2 Hz, so a step of 1/120 s moves it by <= 2 pi 2 Hz 5 mm / 120.
    step = np.linalg.norm(np.diff(local, axis=0), axis=1)
    assert step.max() <= 2 * np.pi * 2.0 * WOBBLE_M / whole.trial.rate_hz


def test_gaps(s01: SubjectModel) -> None:
    case = planted_trial(s01, 0, 600, seed=1, gap_fraction=0.05)
    missing = ~case.trial.visible()
    assert 0.05 <= missing.mean() < 0.06


def test_frame_ranges_cut_the_same_motion(s01: SubjectModel, whole: PlantedCase) -> None:
    part = planted_trial(s01, 500, 740, seed=0)
    assert part.trial.n_frames == 240
    np.testing.assert_allclose(part.virtual_m, whole.virtual_m[500:740], atol=FK_ATOL_M)
    np.testing.assert_allclose(part.joint_centres_m["l_knee"],
                               whole.joint_centres_m["l_knee"][500:740], atol=FK_ATOL_M)


def test_joint_centres_are_at_the_bone_starts(whole: PlantedCase) -> None:
    sk = whole.skeleton
    poses = forward_kinematics(sk, whole.motion)

    def start(bone: str) -> np.ndarray:
        return poses.positions_m[:, sk.index(bone)]

    def end(bone: str) -> np.ndarray:
        j = sk.index(bone)
        return poses.positions_m[:, j] + poses.rotations[:, j] @ sk.segments[j].end_m

    c = whole.joint_centres_m
    for s in SIDES:
        np.testing.assert_allclose(c[f"{s}_hip"], start(f"{s}femur"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_hip"], end(f"{s}hipjoint"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_knee"], end(f"{s}femur"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_ankle"], end(f"{s}tibia"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_shoulder"], end(f"{s}clavicle"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_elbow"], end(f"{s}humerus"), atol=FK_ATOL_M)
        np.testing.assert_allclose(c[f"{s}_wrist"], start(f"{s}hand"), atol=FK_ATOL_M)
        lengths = whole.bone_lengths_m
        for seg, (a, b) in (("thigh", ("hip", "knee")), ("shank", ("knee", "ankle")),
                            ("upperarm", ("shoulder", "elbow")), ("forearm", ("elbow", "wrist"))):
            d = np.linalg.norm(c[f"{s}_{a}"] - c[f"{s}_{b}"], axis=1)
            np.testing.assert_allclose(d, lengths[f"{s}_{seg}"], atol=1e-9)
    assert 0.38 <= whole.bone_lengths_m["l_thigh"] <= 0.45
    assert 0.25 <= whole.bone_lengths_m["l_forearm"] <= 0.33


def test_subject_11_carries_the_placements_over(s01: SubjectModel) -> None:
    s11 = subject_11()
    assert s11.n_frames == 597 and s11.fit_distances_m is None
    for p01, p11 in zip(s01.placements, s11.placements, strict=True):
        assert p01.marker == p11.marker and p01.bone == p11.bone
        if p01.bone != "root":
            ratio = s11.asf_lengths_m[p01.bone] / s01.asf_lengths_m[p01.bone]
            np.testing.assert_allclose(p11.offset_m, ratio * p01.offset_m, rtol=1e-12)
    case = planted_trial(s11, seed=0)
    assert case.trial.n_frames == 597 and case.trial.names == s01.marker_set.names
    # The ankle marker stays its scaled distance from the ankle centre.
    k = case.trial.index("LANK")
    d = np.linalg.norm(case.virtual_m[:, k] - case.joint_centres_m["l_ankle"], axis=1)
    assert 0.03 <= np.median(d) <= 0.07
    assert case.bone_lengths_m["l_upperarm"] == pytest.approx(s11.asf_lengths_m["lhumerus"])
