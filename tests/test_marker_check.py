"""`mocap.marker_check` and `marionette markers check` on planted trials and CMU 01_01."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mocap
from mocap.marker_check import check_markers, format_check
from pipeline.cli import main
from tests.synthetic import make_synthetic_trial, swap_markers

ROOT = Path(__file__).resolve().parents[1]
CMU_TRIAL = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"

# Planted clusters spread by a few mm at most: 1 mm noise per coordinate gives a distance
# noise of ~1.4 mm std, a 5-95 % range of ~4.7 mm, plus 1 mm soft tissue per marker.
RIGID_TOLERANCE_MM = 6.5
SLIDE_M = 0.030  # the planted slide
SLIDE_FRAMES = slice(200, 320)  # a fifth of the trial
SWAP_FRAMES = np.arange(250, 330)


@pytest.fixture(scope="module")
def case():
    return make_synthetic_trial(3, n_frames=600, soft_tissue_m=0.001, gap_fraction=0.02)


def _with_positions(trial: mocap.MarkerTrial, pos: np.ndarray) -> mocap.MarkerTrial:
    return mocap.MarkerTrial(trial.names, pos, trial.rate_hz, trial.source)


def test_planted_clusters_are_rigid_and_clean(case):
    check = check_markers(case.marker_set, case.trial)
    for seg in check.segments:
        for pair in seg.pairs:
            assert pair.spread_mm < RIGID_TOLERANCE_MM, (seg.segment, pair)
    assert check.sliding == ()
    assert check.swaps == ()
    assert check.lost_frames == ()
    assert check.ignored == () and check.missing == ()
    assert check.segment("head").frame == "own"
    assert check.segment("l_thigh").frame == "joints"  # the CMU set gives it two markers


def test_a_sliding_marker_is_reported(case):
    pos = np.array(case.trial.positions_m)
    pos[SLIDE_FRAMES, case.trial.index("LFHD"), 0] += SLIDE_M
    check = check_markers(case.marker_set, _with_positions(case.trial, pos))
    head = check.segment("head")
    assert [m for m, _ in head.sliding] == ["LFHD"]
    assert dict(head.sliding)["LFHD"] > 20.0
    assert check.swaps == ()
    assert "LFHD (head" in format_check(check)


def test_swapped_markers_are_reported(case):
    # No gap on the swap's edges, so the exchange is seen from one frame to the next.
    pos = np.array(case.trial.positions_m)
    for m in ("LWRA", "LWRB"):
        i = case.trial.index(m)
        pos[:, i] = np.where(np.isnan(pos[:, i]), case.landmarks_m[:, i], pos[:, i])
    trial = swap_markers(_with_positions(case.trial, pos), "LWRA", "LWRB", SWAP_FRAMES)
    check = check_markers(case.marker_set, trial)
    swaps = [(w.a, w.b, w.frames) for w in check.swaps]
    assert swaps == [("LWRA", "LWRB", ((250, 330),))]
    assert "LWRA/LWRB frames 250-329" in format_check(check)


def test_a_segment_missing_two_markers_has_no_frame_and_the_fix_is_named(case):
    keep = [n for n in case.trial.names if n not in ("LFHD", "RFHD")]
    trial = case.trial.select(keep)
    check = check_markers(case.marker_set, trial)
    head = check.segment("head")
    assert head.frame == "lost"
    assert head.absent == ("LFHD", "RFHD")
    assert check.lost_frames == ("head",)
    assert any("--static" in f and "LFHD, RFHD" in f for f in head.fixes)
    assert any("[joints]" in f for f in head.fixes)
    assert check.missing == ("LFHD", "RFHD")
    # With a static trial that has them, the fix says so.
    fixed = check_markers(case.marker_set, trial, static=case.trial)
    assert any(f.startswith("the static trial has LFHD, RFHD") for f in fixed.segment("head").fixes)


def test_lists_show_at_most_ten_names(case):
    names = tuple(f"X{i}" for i in range(13))
    extra = np.zeros((case.trial.n_frames, 13, 3))
    trial = mocap.MarkerTrial(case.trial.names + names,
                              np.concatenate([case.trial.positions_m, extra], axis=1),
                              case.trial.rate_hz)
    text = format_check(check_markers(case.marker_set, trial))
    assert "X0, X1, X2, X3, X4, X5, X6, X7, X8, X9 and 3 more" in text


def test_cli_prints_the_check_of_cmu_01_01(capsys):
    assert main(["markers", "check", "cmu", str(CMU_TRIAL)]) == 0
    out = capsys.readouterr().out
    assert "head: 4/4 markers, frame own" in out
    assert "segments without a frame: none" in out
    assert "set markers the trial lacks: none" in out


def test_cli_bad_input_exits_2(capsys, tmp_path):
    assert main(["markers", "check", "cmu", str(tmp_path / "none.c3d")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no such file" in err
    assert main(["markers", "check", "nosuchset", str(CMU_TRIAL)]) == 2
    assert "unknown marker set" in capsys.readouterr().err
