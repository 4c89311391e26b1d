"""Shared marker-file rules (units, axes, labels), dispatch on the suffix, and the summary."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mocap import MarkerTrial
from mocap.errors import FileFormatError
from mocap.io._trial_rules import UP_SPREAD_RATIO
from mocap.io.trial import (
    assemble_trial,
    detect_up_axis,
    format_summary,
    from_z_up,
    parse_length_unit,
    read_trial,
    summarize_trial,
    to_z_up,
)

ROOT = Path(__file__).resolve().parents[1]
CMU = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"


def _person(rng: np.random.Generator, n_frames: int = 40, x0_m: float = 0.0) -> np.ndarray:
    """(T, 9, 3) markers [m] of an upright person (Z up) stepping along +X."""
    rest = np.array([[0.05, 0.0, 1.72], [0.0, 0.19, 1.43], [0.0, -0.19, 1.43],
                     [0.05, 0.12, 1.0], [0.05, -0.12, 1.0], [0.0, 0.1, 0.5],
                     [0.0, -0.1, 0.5], [0.1, 0.09, 0.05], [0.1, -0.09, 0.05]])
    t = np.arange(n_frames)[:, None]
    pos = np.repeat(rest[None], n_frames, axis=0)
    pos[..., 0] += x0_m + 0.01 * t
    pos[:, 7:, 0] += 0.2 * np.sin(0.3 * t) * np.array([1.0, -1.0])
    return pos + rng.normal(scale=0.002, size=pos.shape)


# --- axes and units ---------------------------------------------------------------------------

def test_axis_maps_are_proper_rotations_and_inverses(rng: np.random.Generator) -> None:
    v = rng.normal(size=(10, 3))
    for up in ("x", "y", "z"):
        matrix = to_z_up(np.eye(3), up).T  # columns: images of the file's unit vectors
        assert np.linalg.det(matrix) == pytest.approx(1.0)
        np.testing.assert_allclose(to_z_up(v, up), v @ matrix.T)
        np.testing.assert_allclose(from_z_up(to_z_up(v, up), up), v)
        # The file's up axis becomes +Z.
        np.testing.assert_allclose(to_z_up(np.eye(3)["xyz".index(up)], up), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(to_z_up([1.0, 2.0, 3.0], "y"), [1.0, -3.0, 2.0])
    np.testing.assert_allclose(to_z_up([1.0, 2.0, 3.0], "x"), [2.0, 3.0, 1.0])


@pytest.mark.parametrize("up", ["x", "y", "z"])
def test_detects_the_up_axis_of_a_person(rng: np.random.Generator, up: str) -> None:
    axis, how = detect_up_axis(from_z_up(_person(rng), up))
    assert (axis, how) == (up, "marker spread")


def test_two_people_side_by_side_are_measured_one_at_a_time(rng: np.random.Generator) -> None:
    # Two people 1.9 m apart along X: together they are wider than tall.
    both = np.concatenate([_person(rng), _person(rng, x0_m=1.9)], axis=1)
    extent = np.nanmedian(np.nanmax(both, axis=1) - np.nanmin(both, axis=1), axis=0)
    assert extent[0] > extent[2]
    assert detect_up_axis(both)[0] == "x"  # one group: fooled
    groups = ["A"] * 9 + ["B"] * 9
    assert detect_up_axis(both, groups) == ("z", "marker spread")


def test_weak_shapes_fall_back_on_hint_then_floor(rng: np.random.Generator) -> None:
    lying = from_z_up(_person(rng), "x")[..., [0, 2, 1]] * np.array([1.0, 1.0, 0.2])
    # A flat, roughly square cloud lying on the floor (z >= 0): no axis dominates.
    flat = np.stack([rng.uniform(0, 1.0, (30, 12)), rng.uniform(0, 0.9, (30, 12)),
                     rng.uniform(0.0, 0.3, (30, 12))], axis=-1)
    spread = np.median(flat.max(axis=1) - flat.min(axis=1), axis=0)
    assert spread.max() < UP_SPREAD_RATIO * np.sort(spread)[-2]
    assert detect_up_axis(flat, hint="y") == ("y", "file hint")
    flat[..., :2] -= 2.0  # only z keeps its floor at 0
    assert detect_up_axis(flat) == ("z", "floor level")
    assert detect_up_axis(flat + 5.0) == ("x", "marker spread (weak)")
    assert detect_up_axis(np.full((5, 4, 3), np.nan), hint="y") == ("y", "default")
    assert detect_up_axis(lying)[1] in ("marker spread", "floor level", "marker spread (weak)")


@pytest.mark.parametrize(("text", "unit"), [
    ("mm", "mm"), ("MM", "mm"), (" m ", "m"), ("meters", "m"), ("mete", "m"), ("metres", "m"),
    ("cm", "cm"), ("cent", "cm"), ("millimeters", "mm"), ("mill", "mm"), ("in", "in"),
    ("inch", "in"), ("", None), ("me", None), ("ft", None), ("degrees", None)])
def test_unit_names(text: str, unit: str | None) -> None:
    assert parse_length_unit(text) == unit


# --- labels -----------------------------------------------------------------------------------

def _assemble(labels: list[str], pos: np.ndarray) -> MarkerTrial:
    return assemble_trial("t.c3d", labels, pos, 100.0, file_units="m", units=None, up="z")


def test_fragment_tracks_fill_gaps_of_their_marker(rng: np.random.Generator) -> None:
    pos = rng.normal(size=(10, 3, 3))
    pos[4:7, 0] = np.nan                                  # RBAC unseen in frames 4-6
    pos[:, 1] = pos[:, 0] + 0.003                         # RBAC-1: 3 mm from RBAC where seen
    pos[0:5, 1] = np.nan
    pos[4:7, 1] = [[1.0, 2.0, 3.0]] * 3
    pos[:, 2] = pos[:, 0] + 0.5                           # LBAC-1: another marker entirely
    trial = _assemble(["RBAC", "RBAC-1", "LBAC-1"], pos)
    assert trial.names == ("RBAC", "LBAC-1") and trial.metadata["fragments_merged"] == 1
    np.testing.assert_allclose(trial.positions_m[4:7, 0], [[1.0, 2.0, 3.0]] * 3)
    np.testing.assert_allclose(trial.positions_m[:4, 0], pos[:4, 0])  # RBAC's own samples win
    far = pos.copy()
    far[:, 1] = far[:, 0] + 0.05  # 5 cm away: not the same marker, kept
    assert _assemble(["RBAC", "RBAC-1", "X"], far).names == ("RBAC", "RBAC-1", "X")


def test_a_file_of_unlabelled_points_is_refused() -> None:
    with pytest.raises(FileFormatError, match=r"t\.c3d: holds no labelled markers \(2 points"):
        _assemble(["*0", "*1"], np.ones((3, 2, 3)))


def test_unprefixed_name_colliding_with_a_trimmed_one_keeps_the_prefix() -> None:
    pos = np.arange(2 * 3 * 3, dtype=float).reshape(2, 3, 3) + 1.0
    trial = _assemble(["LFHD", "Sub:LFHD", "Sub:RFHD"], pos)
    assert trial.names == ("LFHD", "Sub:LFHD", "Sub:RFHD")


# --- dispatch ---------------------------------------------------------------------------------

def test_read_trial_dispatches_on_the_suffix(tmp_path: Path) -> None:
    upper = tmp_path / "CMU.C3D"
    shutil.copy(CMU, upper)
    trial = read_trial(upper)
    assert trial.n_frames == 2751 and trial.metadata["reader"] == "ezc3d"
    from mocap.io.trc import write_trc

    write_trc(tmp_path / "short.trc", trial.frames(0, 10))
    back = read_trial(tmp_path / "short.trc", units="mm")
    assert back.metadata["reader"] == "trc" and back.n_frames == 10
    (tmp_path / "m.bvh").write_text("HIERARCHY\n", encoding="utf-8")
    with pytest.raises(FileFormatError, match=r"m\.bvh: unsupported .*'\.bvh'.*\.c3d, \.trc"):
        read_trial(tmp_path / "m.bvh")
    with pytest.raises(FileFormatError, match="no such file"):
        read_trial(tmp_path / "gone.c3d")


# --- summary ----------------------------------------------------------------------------------

def test_summary_counts_gaps_exactly() -> None:
    pos = np.zeros((12, 2, 3)) + 0.5
    pos[[2, 3, 4, 8], 0] = np.nan    # gaps of 3 and 1 frames
    pos[11, 1] = np.nan              # a gap at the end
    trial = MarkerTrial(("A", "B"), pos, 4.0, source="planted",
                        metadata={"units_in_file": "mm", "up_axis_in_file": "y",
                                  "up_axis_detected": True, "up_axis_source": "marker spread"})
    s = summarize_trial(trial)
    assert (s["frames"], s["rate_hz"], s["duration_s"], s["n_markers"]) == (12, 4.0, 3.0, 2)
    a, b = s["markers"]
    assert a == {"name": "A", "visible_fraction": 8 / 12, "gaps": 2, "longest_gap_frames": 3,
                 "longest_gap_s": 0.75}
    assert b["gaps"] == 1 and b["longest_gap_frames"] == 1 and b["longest_gap_s"] == 0.25
    assert s["visible_fraction"] == pytest.approx(19 / 24) and s["missing_samples"] == 5
    assert s["up_axis_in_file"] == "y" and s["units_in_file"] == "mm"
    assert json.loads(json.dumps(s)) == s
    text = format_summary(s)
    assert "12 at 4 Hz (3.00 s)" in text and "Y (marker spread)" in text
    assert "3 fr / 0.75 s" in text and "66.7" in text and "79.17% of samples seen (5 missing)" \
        in text


def test_summary_of_a_real_file_reads_well() -> None:
    s = summarize_trial(read_trial(CMU))
    assert s["n_markers"] == 41 and s["reader"] == "ezc3d" and s["first_frame"] == 40
    assert sum(m["gaps"] for m in s["markers"]) > 0
    text = format_summary(s)
    lines = text.splitlines()
    assert lines[0].endswith("01_01.c3d")
    assert "units:     mm in the file, read as mm, converted to metres" in text
    assert len([line for line in lines if line.startswith(("LFHD ", "RBAC "))]) == 2
    # Rows line up: every marker row is as long as the table header.
    table = lines[lines.index("") + 1:]
    assert len({len(line) for line in table}) == 1
