"""TRC (OpenSim text) reading and writing: an OpenSim-layout fixture, round trips, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.errors import ConfigError, FileFormatError
from mocap.io.trc import read_trc, write_trc

ROOT = Path(__file__).resolve().parents[1]
CMU = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"

# We write 10 significant digits: in mm a coordinate below 10 m keeps 1e-6 mm (1e-9 m).
TEXT_ROUND_TRIP_ATOL_M = 1e-6
# Reading the fixture's decimal millimetres: float64 round-off only.
DECIMAL_ATOL_M = 1e-12

# OpenSim's layout, as its TRCFileAdapter writes it and as exported from Vicon/Cortex: tabs,
# each marker name followed by two empty cells, a blank line, Y up, a gap as empty cells.
OPENSIM_TRC = (
    "PathFileType\t4\t(X/Y/Z)\tsubject01_walk1.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\t"
    "OrigNumFrames\n"
    "60.00\t60.00\t3\t5\tmm\t60.00\t1\t3\n"
    "Frame#\tTime\tTop.Head\t\t\tR.ASIS\t\t\tL.ASIS\t\t\tV.Sacral\t\t\tR.Heel\t\t\t\n"
    "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\tX3\tY3\tZ3\tX4\tY4\tZ4\tX5\tY5\tZ5\t\n"
    "\n"
    "1\t0.000\t100.5\t1702.25\t3.0\t180.0\t951.0\t125.5\t182.0\t949.0\t-124.0\t20.0\t980.0\t"
    "1.0\t120.0\t61.5\t90.0\n"
    "2\t0.017\t112.5\t1701.00\t2.5\t192.0\t950.0\t126.0\t194.0\t950.5\t-125.0\t31.5\t981.0\t"
    "0.5\t\t\t\n"
    "3\t0.033\t124.0\t1699.75\t2.0\t204.5\t949.5\t125.0\t206.0\t951.0\t-126.5\t43.0\t979.5\t"
    "0.0\t121.0\t62.0\t91.0\n"
)


def _fixture_file_mm() -> np.ndarray:
    """The fixture's coordinates (3, 5, 3) in file axes [mm], NaN for the gap."""
    rows = [line.split("\t")[2:] for line in OPENSIM_TRC.splitlines()[6:]]
    return np.array([[float(c) if c else np.nan for c in r[:15]] for r in rows]).reshape(3, 5, 3)


def test_reads_opensim_layout_y_up_in_mm(tmp_path: Path) -> None:
    path = tmp_path / "subject01_walk1.trc"
    path.write_text(OPENSIM_TRC, encoding="utf-8")
    trial = read_trc(path)
    assert trial.names == ("Top.Head", "R.ASIS", "L.ASIS", "V.Sacral", "R.Heel")
    assert trial.rate_hz == 60.0 and trial.n_frames == 3
    meta = trial.metadata
    assert meta["reader"] == "trc" and meta["units_in_file"] == "mm"
    assert meta["up_axis_in_file"] == "y" and meta["up_axis_detected"] is True
    assert meta["first_frame"] == 1
    file_mm = _fixture_file_mm()
    # Y up: file (x, y, z) -> ours (x, -z, y), millimetres -> metres.
    expected = np.stack([file_mm[..., 0], -file_mm[..., 2], file_mm[..., 1]], axis=-1) / 1000.0
    np.testing.assert_allclose(trial.positions_m, expected, atol=DECIMAL_ATOL_M, equal_nan=True)
    assert np.isnan(trial.positions_m[1, 4]).all() and trial.visible().sum() == 14
    head = trial.positions_m[0, 0]
    np.testing.assert_allclose(head, [0.1005, -0.003, 1.70225], atol=DECIMAL_ATOL_M)


def test_up_and_units_arguments(tmp_path: Path) -> None:
    path = tmp_path / "w.trc"
    path.write_text(OPENSIM_TRC, encoding="utf-8")
    z = read_trc(path, up="z", units="m")
    np.testing.assert_allclose(z.positions_m, _fixture_file_mm(), equal_nan=True)
    assert z.metadata["up_axis_detected"] is False
    assert z.metadata["units_in_file"] == "mm" and z.metadata["units_used"] == "m"
    with pytest.raises(ConfigError, match="up must be one of"):
        read_trc(path, up="-y")
    no_units = OPENSIM_TRC.replace("\tmm\t", "\t\t", 1).replace("Units\t", "", 1)
    path.write_text(no_units, encoding="utf-8")
    with pytest.raises(FileFormatError, match=r"w\.trc.*--units mm\|m"):
        read_trc(path)
    assert read_trc(path, units="mm").n_frames == 3


@pytest.mark.parametrize("units", ["mm", "m", "cm"])
def test_write_read_round_trip(tmp_path: Path, units: str) -> None:
    from synthetic import make_synthetic_trial

    truth = make_synthetic_trial(5, n_frames=90, gap_fraction=0.15).trial
    path = tmp_path / "round.trc"
    write_trc(path, truth, units=units)
    back = read_trc(path)
    assert back.names == truth.names and back.rate_hz == truth.rate_hz
    np.testing.assert_array_equal(back.visible(), truth.visible())
    np.testing.assert_allclose(back.positions_m, truth.positions_m, atol=TEXT_ROUND_TRIP_ATOL_M,
                               equal_nan=True)
    assert back.metadata["up_axis_source"] == "file tag"
    assert back.metadata["units_in_file"] == units


def test_written_file_has_opensim_layout(tmp_path: Path) -> None:
    from mocap import MarkerTrial

    pos = np.array([[[0.1, 0.2, 1.5], [np.nan, np.nan, np.nan]],
                    [[0.11, 0.2, 1.5], [0.3, -0.1, 0.05]]])
    trial = MarkerTrial(("HEAD TOP", "RHEE"), pos, 50.0, metadata={"first_frame": 7})
    path = tmp_path / "two.trc"
    write_trc(path, trial)
    lines = path.read_text(encoding="utf-8").split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\ttwo.trc\tUpAxis=Z"
    assert lines[1].split("\t") == ["DataRate", "CameraRate", "NumFrames", "NumMarkers",
                                    "Units", "OrigDataRate", "OrigDataStartFrame",
                                    "OrigNumFrames"]
    assert lines[2].split("\t") == ["50", "50", "2", "2", "mm", "50", "7", "2"]
    assert lines[3] == "Frame#\tTime\tHEAD TOP\t\t\tRHEE\t\t\t"
    assert lines[4] == "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\t"
    assert lines[5] == ""
    assert lines[6] == "7\t0\t100\t200\t1500\t\t\t\t"
    assert lines[7] == "8\t0.02\t110\t200\t1500\t300\t-100\t50\t"
    back = read_trc(path)
    assert back.names == trial.names and back.metadata["first_frame"] == 7


def test_c3d_and_its_trc_give_the_same_trial(tmp_path: Path) -> None:
    from mocap.io.c3d import read_c3d

    c3d_trial = read_c3d(CMU).frames(0, 240)
    write_trc(tmp_path / "cmu.trc", c3d_trial)
    trc_trial = read_trc(tmp_path / "cmu.trc")
    assert trc_trial.names == c3d_trial.names
    np.testing.assert_allclose(trc_trial.positions_m, c3d_trial.positions_m,
                               atol=TEXT_ROUND_TRIP_ATOL_M, equal_nan=True)


def test_short_rows_are_padded_and_prefixes_trimmed(tmp_path: Path) -> None:
    text = OPENSIM_TRC.replace("Top.Head", "Subj:HEAD").replace("\t0.0\t121.0\t62.0\t91.0\n",
                                                                "\t0.0\n")
    path = tmp_path / "short.trc"
    path.write_text(text, encoding="utf-8")
    trial = read_trc(path, up="y")
    assert trial.names[0] == "HEAD"
    assert np.isnan(trial.positions_m[2, 4]).all()
    assert not np.isnan(trial.positions_m[2, 3]).any()


def _bad(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "bad.trc"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: "", r"bad\.trc: the file is empty"),
    (lambda t: t.replace("PathFileType", "PathType", 1), r"line 1: a TRC file starts with"),
    (lambda t: "\n".join(t.splitlines()[:3]), r"line 3: the header needs 5 lines"),
    (lambda t: t.replace("60.00\t60.00\t3", "60.00\t3", 1), r"line 3: 7 header values for 8"),
    (lambda t: t.replace("\t3\t5\tmm", "\t3\t6\tmm", 1), r"line 4: 5 marker names but NumMarkers"),
    (lambda t: t.replace("60.00\t60.00", "fast\t60.00", 1), r"line 3: DataRate must be a number"),
    (lambda t: t.replace("60.00\t60.00", "0\t60.00", 1), r"line 3: DataRate must be > 0"),
    (lambda t: t.replace("\tZ5\t", "\t", 1), r"line 5: 14 coordinate labels"),
    (lambda t: t.replace("1702.25", "17o2.25", 1), r"line 7: Y of marker 'Top.Head' is not a"),
    (lambda t: t.replace("\t90.0\n", "\t90.0\t1.0\n", 1), r"line 7: 18 cells"),
    (lambda t: "\n".join(t.splitlines()[:6]), r"no data rows"),
    (lambda t: t.replace("Frame#\tTime", "Time\tFrame#", 1), r"line 4: the column line"),
])
def test_malformed_files_name_the_file_and_line(tmp_path: Path, edit, message: str) -> None:
    path = _bad(tmp_path, edit(OPENSIM_TRC))
    with pytest.raises(FileFormatError, match=message):
        read_trc(path)


def test_missing_file_and_bad_write_arguments(tmp_path: Path) -> None:
    from mocap import MarkerTrial

    with pytest.raises(FileFormatError, match="no such file"):
        read_trc(tmp_path / "nope.trc")
    trial = MarkerTrial(("A\tB",), np.zeros((1, 1, 3)), 10.0)
    with pytest.raises(FileFormatError, match="tabs"):
        write_trc(tmp_path / "x.trc", trial)
    ok = MarkerTrial(("A",), np.ones((1, 1, 3)), 10.0)
    with pytest.raises(ConfigError, match="units must be one of"):
        write_trc(tmp_path / "x.trc", ok, units="yd")
    with pytest.raises(FileFormatError, match="cannot write"):
        write_trc(tmp_path / "no_such_dir" / "x.trc", ok)
