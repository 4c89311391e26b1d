"""The estimate stage on real captures: CMU 01_01 (with its Vicon ASF skeleton) and HDM05.

Targets (issue 3): median per-frame RMS marker residual <= 6 mm and 95th percentile <= 12 mm on
both trials; left and right bone lengths within 3 % of each other; femur, tibia and humerus
within 5 % of the ASF's for the same subject. The trials are read with `mocap.io.trial` and
solved whole (pass one runs on every frame). Our bone lengths are printed beside the ASF's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import estimate
import mocap
from mocap.io.asf_amc import bone_lengths_m, read_asf
from mocap.io.trial import read_trial

DATA = Path(__file__).resolve().parents[1] / "examples" / "data"
CMU_TRIAL = DATA / "cmu" / "01_01.c3d"
CMU_ASF = DATA / "cmu" / "01.asf"
HDM_TRIAL = DATA / "hdm05" / "HDM_mm_01-02_03_120.c3d"

MEDIAN_RMS_MAX_M = 0.006  # issue 3: median per-frame RMS marker residual
P95_RMS_MAX_M = 0.012  # issue 3: 95th percentile of the per-frame RMS
LEFT_RIGHT_RTOL = 0.03  # issue 3: left/right bone lengths within 3 %
ASF_RTOL = 0.05  # issue 3: femur, tibia, humerus within 5 % of the ASF's
PAIRED = ("clavicle", "upperarm", "forearm", "thigh", "shank", "foot")
# Our segment -> the ASF bones that span the same joints (the ASF forearm is radius + wrist).
ASF_BONES = {"l_thigh": ("lfemur",), "r_thigh": ("rfemur",), "l_shank": ("ltibia",),
             "r_shank": ("rtibia",), "l_upperarm": ("lhumerus",), "r_upperarm": ("rhumerus",),
             "l_forearm": ("lradius", "lwrist"), "r_forearm": ("rradius", "rwrist")}
# Issue 10: CMU 01_01 stays at <= 4 / 7 mm (median / p95 per-frame RMS) over the accepted
# samples; the rejected ones (farther than `rejected_beyond_m` from their landmark) are the
# capture's own mislabels: RFHD in frames 995-1079 and RBHD in 945-965 sit 8-10 cm from the
# other head markers' layout there. 107 of 112,761 samples were rejected when measured.
CMU_MEDIAN_RMS_MAX_M = 0.004
CMU_P95_RMS_MAX_M = 0.007
CMU_REJECTED_FRACTION_MAX = 0.002
ASF_CHECKED = ("l_thigh", "r_thigh", "l_shank", "r_shank", "l_upperarm", "r_upperarm")


def _solve(path: Path) -> tuple[estimate.EstimateOutput, dict]:
    if not path.exists():
        pytest.skip(f"{path} is absent (bundled sample data)")
    trial = read_trial(path)
    inputs = estimate.EstimateInputs(trial, mocap.load_marker_set("cmu"), mocap.human_template())
    out, report = estimate.run(inputs, estimate.EstimateConfig())
    return out, report.to_dict()


@pytest.fixture(scope="module")
def cmu() -> tuple[estimate.EstimateOutput, dict]:
    return _solve(CMU_TRIAL)


@pytest.fixture(scope="module")
def hdm() -> tuple[estimate.EstimateOutput, dict]:
    return _solve(HDM_TRIAL)


def _check_fit(report: dict, name: str) -> None:
    res = report["residuals"]
    print(f"\n{name}: median per-frame RMS {res['median_frame_rms_m'] * 1000:.2f} mm, "
          f"p95 {res['p95_frame_rms_m'] * 1000:.2f} mm; fit {report['fit']['status']} "
          f"({report['fit']['iterations']} iterations), pass one {report['pass_one']['status']}")
    assert res["median_frame_rms_m"] <= MEDIAN_RMS_MAX_M
    assert res["p95_frame_rms_m"] <= P95_RMS_MAX_M
    bones = report["bone_lengths_m"]
    for part in PAIRED:
        left, right = bones[f"l_{part}"], bones[f"r_{part}"]
        assert abs(left - right) <= LEFT_RIGHT_RTOL * max(left, right), (part, left, right)


def test_cmu_01_01_residual_with_its_mislabels_rejected(cmu) -> None:
    _, report = cmu
    res = report["residuals"]
    assert res["median_frame_rms_m"] <= CMU_MEDIAN_RMS_MAX_M
    assert res["p95_frame_rms_m"] <= CMU_P95_RMS_MAX_M
    rejected = res["rejected"]
    assert rejected["fraction"] <= CMU_REJECTED_FRACTION_MAX
    assert {"RFHD", "RBHD"} <= set(rejected["per_marker"])
    assert res["all_samples"]["p95_frame_rms_m"] > res["p95_frame_rms_m"]


def test_cmu_01_01_fits_its_markers(cmu) -> None:
    _check_fit(cmu[1], "CMU 01_01")


def test_hdm05_fits_its_markers(hdm) -> None:
    _check_fit(hdm[1], "HDM05 mm 01-02_03")


def test_cmu_bone_lengths_match_the_vicon_skeleton(cmu) -> None:
    if not CMU_ASF.exists():
        pytest.skip(f"{CMU_ASF} is absent (bundled sample data)")
    asf = bone_lengths_m(read_asf(CMU_ASF))
    ours = cmu[1]["bone_lengths_m"]
    print("\nsegment       ours [mm]   ASF [mm]   ratio")
    for segment, parts in ASF_BONES.items():
        theirs = sum(asf[p] for p in parts)
        print(f"{segment:12s} {ours[segment] * 1000:9.1f} {theirs * 1000:10.1f} "
              f"{ours[segment] / theirs:7.3f}  ({' + '.join(parts)})")
    for segment in ASF_CHECKED:
        theirs = sum(asf[p] for p in ASF_BONES[segment])
        assert ours[segment] == pytest.approx(theirs, rel=ASF_RTOL), segment


def test_real_outputs_are_whole(cmu) -> None:
    out, report = cmu
    assert out.motion.n_frames == report["residuals"]["frames_without_samples"] + len(
        [v for v in report["residuals"]["per_frame_rms_m"] if v > 0])
    assert np.isfinite(out.landmarks_m).all()
    assert report["preprocessing"]["markers_never_seen"] == []
