"""OpenSim .mot angle tables (mocap.io.mot): round trips, the header, bad files, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import mocap
from mocap.angles import ANGLE_NAMES, JointAngles, joint_angles_deg
from mocap.errors import ConfigError, FileFormatError
from mocap.io import mot
from mocap.io.mot import read_mot, write_mot

# Values and times are printed with 8 decimals: half a unit in the last place, plus the
# float64 error of the decimal value itself (~1e-14 for numbers below 1000).
PRINTED_ATOL = 0.5e-8 + 1e-12
RATE_HZ = 120.0

# OpenSim's own layout (as its Storage writes IK results), hand-written.
OPENSIM_MOT = (
    "Coordinates\n"
    "version=1\n"
    "nRows=3\n"
    "nColumns=3\n"
    "inDegrees=yes\n"
    "\n"
    "Units are S.I. units (second, meters, Newtons, ...)\n"
    "endheader\n"
    "time\tknee_angle_r\tankle_angle_r\n"
    "      0.00000000\t     -5.25000000\t      3.50000000\n"
    "      0.00833333\t     -6.00000000\t      nan\n"
    "      0.01666667\t     -7.12500000\t      4.00000000\n"
)


def _angles(rng: np.random.Generator, n_frames: int = 40) -> JointAngles:
    values = rng.uniform(-150.0, 150.0, size=(n_frames, len(ANGLE_NAMES)))
    values[3, 5] = np.nan
    values[:, -3:] = np.nan  # a joint the skeleton lacked
    return JointAngles(ANGLE_NAMES, values)


def test_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    angles = _angles(rng)
    path = tmp_path / "actor_angles.mot"
    write_mot(path, angles, RATE_HZ)
    names, time_s, values = read_mot(path)
    assert names == angles.names
    np.testing.assert_allclose(time_s, np.arange(40) / RATE_HZ, atol=PRINTED_ATOL, rtol=0)
    np.testing.assert_allclose(values, angles.degrees, atol=PRINTED_ATOL, rtol=0,
                               equal_nan=True)
    np.testing.assert_array_equal(np.isnan(values), np.isnan(angles.degrees))
    # Nothing else was left in the folder (no temporary file).
    assert [p.name for p in tmp_path.iterdir()] == ["actor_angles.mot"]


def test_header_and_layout(tmp_path: Path) -> None:
    skeleton = mocap.human_template()
    angles = joint_angles_deg(skeleton, mocap.Motion.rest(skeleton, 2, RATE_HZ))
    path = tmp_path / "walk.mot"
    write_mot(path, angles, RATE_HZ)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[:6] == ["walk", "version=1", "nRows=2", f"nColumns={len(ANGLE_NAMES) + 1}",
                         "inDegrees=yes", "endheader"]
    assert lines[6].split("\t") == ["time", *ANGLE_NAMES]
    assert lines[8].split("\t")[:2] == [f"{1 / RATE_HZ:.8f}", "0.00000000"]
    assert len(lines) == 9
    write_mot(path, angles, RATE_HZ, name="subject 01 walk")
    assert path.read_text(encoding="utf-8").splitlines()[0] == "subject 01 walk"


def test_reads_opensim_layout(tmp_path: Path) -> None:
    path = tmp_path / "ik.mot"
    path.write_text(OPENSIM_MOT, encoding="utf-8")
    names, time_s, values = read_mot(path)
    assert names == ("knee_angle_r", "ankle_angle_r")
    np.testing.assert_array_equal(time_s, [0.0, 0.00833333, 0.01666667])
    np.testing.assert_array_equal(values, [[-5.25, 3.5], [-6.0, np.nan], [-7.125, 4.0]])


def test_empty_table_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "empty.mot"
    write_mot(path, JointAngles(("a", "b"), np.zeros((0, 2))), RATE_HZ)
    names, time_s, values = read_mot(path)
    assert names == ("a", "b") and time_s.shape == (0,) and values.shape == (0, 2)


@pytest.mark.parametrize(("text", "message"), [
    ("angles\nversion=1\ntime\ta\n0.0\t1.0\n", r"no 'endheader' line"),
    ("angles\nendheader\n", r"line 2: no column labels"),
    ("angles\nendheader\nframe\ta\n0\t1\n", r"line 3: the first column must be 'time'"),
    ("angles\nendheader\ntime\ta\tb\n0.0\t1.0\t2.0\n0.1\t1.0\n",
     r"line 5: 2 values, expected 3"),
    ("angles\nendheader\ntime\ta\n0.0\t1.0\n0.1\tabc\n",
     r"line 5: column 'a': 'abc' is not a number"),
    ("angles\nnRows=3\nendheader\ntime\ta\n0.0\t1.0\n", r"line 2: nRows=3 but the table has 1"),
    ("angles\nnColumns=3\nendheader\ntime\ta\n0.0\t1.0\n",
     r"line 2: nColumns=3 but line 4 has 2 labels"),
    ("angles\nnRows=x\nendheader\ntime\ta\n0.0\t1.0\n", r"line 2: nRows must be an integer"),
    ("angles\ninDegrees=no\nendheader\ntime\ta\n0.0\t1.0\n", r"line 2: inDegrees=no"),
])
def test_malformed_files_name_the_file_and_line(tmp_path: Path, text: str,
                                                message: str) -> None:
    path = tmp_path / "bad.mot"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(FileFormatError, match=message) as info:
        read_mot(path)
    assert str(path) in str(info.value)


def test_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(FileFormatError, match="missing.mot: cannot read"):
        read_mot(tmp_path / "missing.mot")
    binary = tmp_path / "binary.mot"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(FileFormatError, match="binary.mot: cannot read"):
        read_mot(binary)


def test_write_refuses_bad_input_and_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "out.mot"
    good = JointAngles(("a",), np.zeros((2, 1)))
    with pytest.raises(FileFormatError, match="tabs, line breaks"):
        write_mot(path, JointAngles(("a\tb",), np.zeros((2, 1))), RATE_HZ)
    with pytest.raises(FileFormatError, match="'time'"):
        write_mot(path, JointAngles(("time",), np.zeros((2, 1))), RATE_HZ)
    for rate in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="rate_hz"):
            write_mot(path, good, rate)
    with pytest.raises(FileFormatError, match="cannot write"):
        write_mot(tmp_path / "no_such_folder" / "out.mot", good, RATE_HZ)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_leaves_nothing_and_keeps_the_old_file(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "out.mot"
    real_replace = os.replace  # mot.os is the os module: patching it patches os.replace

    def failing_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(mot.os, "replace", failing_replace)
    angles = JointAngles(("a",), np.ones((3, 1)))
    with pytest.raises(FileFormatError, match="out.mot: cannot write: No space left"):
        write_mot(path, angles, RATE_HZ)
    assert list(tmp_path.iterdir()) == []  # neither the file nor a temporary one
    # An existing file stays as it was when replacing it fails.
    monkeypatch.setattr(mot.os, "replace", real_replace)
    write_mot(path, angles, RATE_HZ)
    before = path.read_bytes()
    monkeypatch.setattr(mot.os, "replace", failing_replace)
    with pytest.raises(FileFormatError):
        write_mot(path, JointAngles(("a",), np.zeros((5, 1))), RATE_HZ)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["out.mot"]


def test_interrupted_write_leaves_nothing(tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """An exception other than OSError (e.g. KeyboardInterrupt) mid-write also cleans up."""
    path = tmp_path / "out.mot"

    def interrupted(src: str, dst: str) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(mot.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_mot(path, JointAngles(("a",), np.ones((3, 1))), RATE_HZ)
    assert list(tmp_path.iterdir()) == []
