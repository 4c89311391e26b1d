"""Captures of other marker sets run the whole pipeline, not only the estimate: the stages
after it must not expect the CMU names (feet and hands come from the actor's skeleton)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.cli import main

SAMPLE00 = Path(__file__).resolve().parents[2] / "shared/data/c3d_org_samples/sample_00"
LAB_SET = Path(__file__).resolve().parents[1] / "examples/markers/sample00_lab.markers.toml"
needs_shared = pytest.mark.skipif(not SAMPLE00.is_dir(),
                                  reason="../shared/data (c3d.org sample 00) is absent")


def _run(tmp_path: Path, *args: str) -> dict:
    out = tmp_path / "out"
    code = main(["run", *args, "--out", str(out), "--cache", str(tmp_path / "cache"),
                 "--set", "export.preview=false"])
    assert code == 0
    return json.loads((out / "report.json").read_text())


@needs_shared
def test_plug_in_gait_lower_body_runs_onto_a_character(tmp_path: Path) -> None:
    report = _run(tmp_path, "--markers",
                  str(SAMPLE00 / "pyCGM2_lower_limb_CGM24_Walking01.c3d"),
                  "--marker-set", "plug_in_gait", "--character", "child")
    limbs = report["retarget"]["limbs"]
    assert set(limbs) == {"left_foot", "right_foot"}  # no hand markers: no hand contacts
    assert report["simulate"]["status"] in ("ok", "recovered")


@needs_shared
def test_the_labs_static_and_walk_run_onto_a_character(tmp_path: Path) -> None:
    report = _run(tmp_path, "--markers", str(SAMPLE00 / "Gait_with_EMG.c3d"),
                  "--static", str(SAMPLE00 / "Static_Pose.c3d"), "--marker-set", str(LAB_SET),
                  "--character", "toon", "--set", "estimate.min_fit_frames=50")
    assert {"left_foot", "right_foot"} <= set(report["retarget"]["limbs"])
    assert report["estimate"]["joint_centres"]["l_shank"]["method"] == "anatomical"
