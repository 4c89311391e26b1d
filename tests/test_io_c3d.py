"""C3D reading and writing: real files of every flavour, planted synthetic files, bad files.

Synthetic files are written with ezc3d (`_write_raw`), so each rule of the reader (units, axes,
occlusion, labels) is checked against a known answer. Every C3D in ../shared/data is read and
checked against its PROVENANCE.md row; the unreadable ones must fail cleanly. A fuzz test runs
the reader on corrupted files in a child process, so a crash or hang in ezc3d fails the test
instead of killing the test run.
"""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import mocap
from mocap.errors import ConfigError, FileFormatError
from mocap.io.c3d import read_c3d, write_c3d
from mocap.io.trial import from_z_up

ezc3d = pytest.importorskip("ezc3d")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
CMU = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
HDM = ROOT / "examples" / "data" / "hdm05" / "HDM_mm_01-02_03_120.c3d"

# Float32 storage of millimetre coordinates: |x| <= 5000 mm has a spacing of 4.9e-4 mm
# (4.9e-7 m), so a write/read round trip differs by at most half of that.
FLOAT32_MM_ATOL_M = 1e-6
# The same data stored as Intel, DEC and SGI/MIPS floats decode to identical float32 values;
# float64 round-off of the unit conversion is the only difference.
SAME_DATA_ATOL_M = 1e-9
# Integer files: py-c3d multiplies by POINT:SCALE in float32 and ezc3d in double; seen 1.2e-7 m.
INT_READERS_ATOL_M = 5e-7
# sample_02's dec_int.c3d itself holds 59 samples one integer step (POINT:SCALE = 0.281 mm)
# away from pc_int.c3d (py-c3d reads the two files the same way); a file difference, not ours.
DEC_INT_STEP_M = 0.29e-3
# "Head-ish" markers of a standing or walking person sit at least this much above the feet [m].
HEAD_ABOVE_FEET_M = 0.3
FUZZ_MUTANTS = 400
FUZZ_TIMEOUT_S = 120


# --- helpers ----------------------------------------------------------------------------------

def _write_raw(path: Path, labels: list[str], points_mm: np.ndarray, *, rate_hz: float = 100.0,
               units: str | None = "mm", residuals: np.ndarray | None = None,
               analog_channels: int = 0, extra: tuple[tuple[str, str, str], ...] = ()) -> Path:
    """A C3D written by ezc3d with exactly these labels, (T, M, 3) points and parameters."""
    n_frames, n_markers, _ = points_mm.shape
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate_hz]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = [] if units is None else [units]
    pts = np.zeros((4, n_markers, n_frames))
    pts[:3] = np.transpose(points_mm, (2, 1, 0))
    pts[3] = 1.0
    c["data"]["points"] = pts
    if residuals is not None:
        c["data"]["meta_points"] = {
            "residuals": residuals.T[None].astype(float),
            "camera_masks": np.zeros((7, n_markers, n_frames), dtype=bool),
        }
    if analog_channels:
        c["parameters"]["ANALOG"]["RATE"]["value"] = [2 * rate_hz]
        c["parameters"]["ANALOG"]["LABELS"]["value"] = [f"A{k}" for k in range(analog_channels)]
        c["data"]["analogs"] = np.sin(np.arange(analog_channels * 2 * n_frames, dtype=float)
                                      ).reshape(1, analog_channels, 2 * n_frames)
    for group, name, value in extra:
        c.add_parameter(group, name, value)
    c.write(str(path))
    return path


def _standing_person(rng: np.random.Generator, n_frames: int = 60) -> tuple[list[str],
                                                                           np.ndarray]:
    """Markers [m] of a person 1.75 m tall walking along +X, Z up: (names, (T, M, 3))."""
    body = {  # x forward, y left, z up [m]
        "LFHD": (0.08, 0.06, 1.72), "RFHD": (0.08, -0.06, 1.72), "C7": (-0.06, 0.0, 1.48),
        "LSHO": (0.0, 0.19, 1.43), "RSHO": (0.0, -0.19, 1.43), "LWRA": (0.05, 0.24, 0.85),
        "RWRA": (0.05, -0.24, 0.85), "LFWT": (0.08, 0.12, 1.0), "RFWT": (0.08, -0.12, 1.0),
        "LKNE": (0.03, 0.1, 0.5), "RKNE": (0.03, -0.1, 0.5), "LANK": (-0.02, 0.09, 0.08),
        "RANK": (-0.02, -0.09, 0.08), "LTOE": (0.14, 0.09, 0.03), "RTOE": (0.14, -0.09, 0.03),
    }
    names = list(body)
    rest = np.array([body[n] for n in names])
    t = np.arange(n_frames)[:, None, None]
    walk = np.zeros((n_frames, 1, 3))
    walk[..., 0] = 0.012 * t[..., 0]
    swing = 0.15 * np.sin(0.2 * t) * np.array([1.0, 0.0, 0.0])
    swing = swing * np.array([[0.0], [0.0], [0.0], [0.0], [0.0], [1.0], [-1.0], [0.0], [0.0],
                              [1.0], [-1.0], [1.0], [-1.0], [1.0], [-1.0]])[None]
    pos = rest[None] + walk + swing + rng.normal(scale=0.002, size=(n_frames, len(names), 3))
    return names, pos


def _provenance() -> dict[str, dict[str, str]]:
    """PROVENANCE.md rows of the C3D files: file -> {rate, frames, units, up, reader}."""
    rows = {}
    for line in (SHARED_DATA / "PROVENANCE.md").read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 10 and cells[0].lower().endswith(".c3d"):
            rows[cells[0]] = {"rate": cells[3], "frames": cells[4], "units": cells[6],
                              "up": cells[8], "reader": cells[9]}
    return rows


PROVENANCE = _provenance() if (SHARED_DATA / "PROVENANCE.md").is_file() else {}
SHARED_C3D = sorted(PROVENANCE)
# Where this reader's up axis differs from PROVENANCE's "likely up" heuristic, and why.
UP_DIFFERS_FROM_PROVENANCE = {
    "c3d_org_samples/sample_00/pyCGM2_lower_limb_CGM24_Walking01.c3d":
        "z: the heuristic counted 63 model outputs (angles, forces, powers) stored as points",
    "c3d_org_samples/sample_03/gait-pig.c3d": "z: the heuristic counted 28 model outputs",
    "c3d_org_samples/sample_04/sub_labels.c3d": "z: the heuristic counted 28 model outputs",
    "c3d_org_samples/sample_26/Walking_Hybrid_2.c3d":
        "z: the heuristic counted samples at (0, 0, 0) (9 %) as positions",
    "c3d_org_samples/sample_32/vicon_zerowire.c3d":
        "z: the heuristic counted 16 unlabelled points (*N) far from the subject",
    "c3d_org_samples/sample_37/ART-Human_2persons_integer.c3d":
        "z: two people side by side; the extent is measured on one subject",
    "ezc3d_samples/Vicon.c3d":
        "z: a seated upper-body subject (ASIS 0.18 m, sternum 0.63 m); the extents tie and "
        "POINT:Y_SCREEN says +Z",
    "numediart/03_rolling.c3d":
        "z: a person rolling on the floor (heights 0-0.5 m); POINT:Y_SCREEN says Z",
}
# Files whose units are missing: read only with units given (PROVENANCE: "(none)").
UNITS_FOR_FILES_WITHOUT = {
    "c3d_org_samples/sample_16/basketball.c3d": "m",  # c3d.org readme: "scaled in meters"
    "c3d_org_samples/sample_28/standing.C3D": "mm",  # ASIS at 927, ankle at 67 (mm, Y up)
}
# Standing/walking captures excluded from the head-above-feet check.
NOT_UPRIGHT = {
    "numediart/03_rolling.c3d": "rolling on the floor",
    "c3d_org_samples/sample_28/standing.C3D": "BTS file whose later frames hold samples with "
                                              "one coordinate exactly 0",
}
_HEAD = re.compile(r"HEAD|HD|C7|SHO|ACR|CLAV|HEA$", re.IGNORECASE)
_FOOT = re.compile(r"TOE|HEE|ANK|MT[15H]|MALL|MET|FOO|CAL|FM[15]|FT[123]", re.IGNORECASE)


# --- real files -------------------------------------------------------------------------------

def test_cmu_01_01_reads_as_the_cmu_marker_set_in_metres_z_up() -> None:
    trial = read_c3d(CMU)
    cmu = mocap.load_marker_set("cmu")
    assert trial.n_frames == 2751 and trial.rate_hz == 120.0
    assert sorted(trial.names) == sorted(cmu.names) and trial.n_markers == 41
    assert trial.source == str(CMU)
    meta = trial.metadata
    assert meta["reader"] == "ezc3d" and meta["units_in_file"] == "mm"
    assert meta["up_axis_in_file"] == "z" and meta["up_axis_detected"] is True
    assert meta["first_frame"] == 40
    assert "analog_rate_hz" not in meta  # ANALOG:RATE is 600 but ANALOG:USED is 0
    # The file's 42nd track, RBAC-1 (99.7 % missing, 2-5 mm from RBAC where both are seen), is
    # a fragment of RBAC: it counts for 2.37 of PROVENANCE's 2.4 % gaps; the 41 markers miss 30
    # samples (0.027 %).
    assert meta["fragments_merged"] == 1
    assert int(np.isnan(trial.positions_m[..., 0]).sum()) == 30
    pelvis = [np.nanmedian(trial.positions_m[:, trial.index(n), 2])
              for n in ("LFWT", "RFWT", "LBWT", "RBWT")]
    assert all(0.9 < z < 1.1 for z in pelvis), pelvis
    head = np.nanmedian(trial.positions_m[:, trial.index("LFHD"), 2])
    toe = np.nanmedian(trial.positions_m[:, trial.index("LTOE"), 2])
    assert 1.55 < head < 1.85 and 0.0 < toe < 0.12


def test_hdm05_prefixes_trimmed_and_unlabelled_points_dropped(
        caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="mocap.io._trial_rules"):
        trial = read_c3d(HDM)
    assert trial.n_frames == 3990 and trial.rate_hz == 120.0
    assert sorted(trial.names) == sorted(mocap.load_marker_set("cmu").names)
    assert not any(":" in n or n.startswith("*") for n in trial.names)
    assert trial.metadata["unlabelled_dropped"] == 3
    assert trial.metadata["prefixes_trimmed"] == 41
    assert "unlabelled" in caplog.text and "*0" in caplog.text


@pytest.fixture
def shared() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data folder {SHARED_DATA} is absent (it is not part of the repository)")
    return SHARED_DATA


@pytest.mark.parametrize("name", SHARED_C3D or ["(no shared data)"])
def test_every_shared_c3d_reads_or_fails_cleanly(shared: Path, name: str) -> None:
    row = PROVENANCE[name]
    path = shared / name
    if "unreadable" in row["reader"]:
        with pytest.raises(FileFormatError, match=re.escape(str(path))):
            read_c3d(path)
        return
    units = None
    if name in UNITS_FOR_FILES_WITHOUT:
        with pytest.raises(FileFormatError, match="--units mm|m"):
            read_c3d(path)
        units = UNITS_FOR_FILES_WITHOUT[name]
    trial = read_c3d(path, units=units)
    assert trial.n_frames == int(row["frames"])
    assert trial.rate_hz == pytest.approx(float(row["rate"]), rel=1e-5)
    assert trial.positions_m.shape == (trial.n_frames, trial.n_markers, 3)
    assert trial.n_markers > 0 and len(set(trial.names)) == trial.n_markers
    want = row["up"].strip().lower()
    if name in UP_DIFFERS_FROM_PROVENANCE:
        want = UP_DIFFERS_FROM_PROVENANCE[name][0]
    if want in ("x", "y", "z"):
        assert trial.metadata["up_axis_in_file"] == want
    expected_reader = "c3d" if row["reader"].startswith("c3d") else "ezc3d"
    assert trial.metadata["reader"] == expected_reader
    json.dumps(dict(trial.metadata))  # JSON-able, for artifacts and `inspect`
    heads = [i for i, n in enumerate(trial.names) if _HEAD.search(n)]
    feet = [i for i, n in enumerate(trial.names) if _FOOT.search(n) and not _HEAD.search(n)]
    if heads and feet and name not in NOT_UPRIGHT:
        z = trial.positions_m[..., 2]
        assert np.nanmedian(z[:, heads]) > np.nanmedian(z[:, feet]) + HEAD_ABOVE_FEET_M


def test_mips_and_dec_copies_read_as_the_intel_data(shared: Path) -> None:
    """sample_02 stores one capture six ways; the fallback reader must give the same trial."""
    folder = shared / "c3d_org_samples" / "sample_02"
    tolerances = {"sgi_real.c3d": SAME_DATA_ATOL_M, "dec_real.c3d": SAME_DATA_ATOL_M,
                  "sgi_int.c3d": INT_READERS_ATOL_M, "dec_int.c3d": DEC_INT_STEP_M}
    for other, atol in tolerances.items():
        pc = read_c3d(folder / f"pc_{other.split('_')[1]}")
        trial = read_c3d(folder / other)
        assert trial.names == pc.names and trial.n_frames == pc.n_frames == 89
        np.testing.assert_array_equal(np.isnan(trial.positions_m), np.isnan(pc.positions_m))
        np.testing.assert_allclose(trial.positions_m, pc.positions_m, rtol=0, atol=atol,
                                   equal_nan=True)
        expected = ("mips", "c3d") if other.startswith("sgi") else ("dec", "ezc3d")
        assert (trial.metadata["processor"], trial.metadata["reader"]) == expected


def test_parameters_match_ezc3d_on_every_shared_file(shared: Path) -> None:
    """Our own parameter parse (labels, units, rate) against ezc3d's, where ezc3d reads."""
    from mocap.io.c3d import _scan

    compared = 0
    for name in SHARED_C3D:
        path = shared / name
        try:
            layout = _scan(path)  # first: ezc3d takes 17 s over bad_parameter_section.c3d
            ref = ezc3d.c3d(str(path))
        except Exception:  # noqa: BLE001 - refusals are covered by the test above
            continue
        point = ref["parameters"]["POINT"]
        assert [s.strip() for s in point["LABELS"]["value"]] == layout.strings("POINT:LABELS")
        if "UNITS" in point:
            assert [s.strip() for s in point["UNITS"]["value"]] == \
                layout.strings("POINT:UNITS")[:len(point["UNITS"]["value"])]
        rate = layout.numbers("POINT:RATE")  # BTS files omit it; both fall back on the header
        np.testing.assert_allclose(rate if rate.size else [layout.header_rate_hz],
                                   point["RATE"]["value"], rtol=1e-6)
        assert layout.n_points == ref["data"]["points"].shape[1]
        assert layout.n_frames == ref["data"]["points"].shape[2]
        compared += 1
    assert compared >= 30


def test_two_subjects_keep_their_prefixes(shared: Path) -> None:
    trial = read_c3d(shared / "c3d_org_samples" / "sample_37" / "ART-Human_2persons_integer.c3d")
    assert "Human1:HEAD" in trial.names and "Human2:HEAD" in trial.names
    assert all(n.startswith(("Human1:", "Human2:")) for n in trial.names)
    one = read_c3d(shared / "c3d_org_samples" / "sample_37" / "ART-Human_real.c3d")
    assert "HEAD" in one.names and not any(":" in n for n in one.names)


def test_empty_label_gets_a_placeholder(shared: Path) -> None:
    trial = read_c3d(shared / "c3d_org_samples" / "sample_24" / "MotionMonitorC3D.c3d")
    assert trial.names[0] == "POINT_00" and trial.names[1:3] == ("M1", "M2")
    assert trial.metadata["empty_labels_named"] == 1


# --- planted synthetic files ------------------------------------------------------------------

def test_y_up_file_maps_to_z_up_exactly(tmp_path: Path, rng: np.random.Generator) -> None:
    names, z_up = _standing_person(rng)
    y_up_mm = from_z_up(z_up, "y") * 1000.0
    # The file's Y is our Z and the file's Z our -Y: a marker at file (x, y, z) is ours
    # (x, -z, y).
    np.testing.assert_allclose(y_up_mm[..., 1], z_up[..., 2] * 1000.0)
    np.testing.assert_allclose(y_up_mm[..., 2], -z_up[..., 1] * 1000.0)
    path = _write_raw(tmp_path / "yup.c3d", names, y_up_mm)
    trial = read_c3d(path)
    assert trial.metadata["up_axis_in_file"] == "y"
    assert trial.metadata["up_axis_detected"] is True
    assert trial.metadata["up_axis_source"] == "marker spread"
    np.testing.assert_allclose(trial.positions_m, z_up, atol=FLOAT32_MM_ATOL_M)
    one = _write_raw(tmp_path / "one.c3d", ["A"] * 1, np.array([[[1.0, 2.0, 3.0]]]))
    np.testing.assert_allclose(read_c3d(one, up="y").positions_m[0, 0], [0.001, -0.003, 0.002])
    np.testing.assert_allclose(read_c3d(one, up="x").positions_m[0, 0], [0.002, 0.003, 0.001])
    np.testing.assert_allclose(read_c3d(one, up="z").positions_m[0, 0], [0.001, 0.002, 0.003])
    assert read_c3d(one, up="Y").metadata["up_axis_detected"] is False


def test_x_up_file_is_detected(tmp_path: Path, rng: np.random.Generator) -> None:
    names, z_up = _standing_person(rng)
    path = _write_raw(tmp_path / "xup.c3d", names, from_z_up(z_up, "x") * 1000.0)
    trial = read_c3d(path)
    assert trial.metadata["up_axis_in_file"] == "x"
    np.testing.assert_allclose(trial.positions_m, z_up, atol=FLOAT32_MM_ATOL_M)
    # The up= argument wins over detection.
    forced = read_c3d(path, up="z")
    np.testing.assert_allclose(forced.positions_m, from_z_up(z_up, "x"), atol=FLOAT32_MM_ATOL_M)


@pytest.mark.parametrize(("units", "metres_per_unit"), [
    ("mm", 0.001), ("m", 1.0), ("meters", 1.0), ("mete", 1.0), ("cm", 0.01), ("MM", 0.001)])
def test_units_from_the_file(tmp_path: Path, units: str, metres_per_unit: float) -> None:
    path = _write_raw(tmp_path / "u.c3d", ["A", "B"], np.full((3, 2, 3), 2.0), units=units)
    trial = read_c3d(path)
    np.testing.assert_allclose(trial.positions_m, 2.0 * metres_per_unit)
    assert trial.metadata["units_in_file"] == units


def test_missing_or_unknown_units(tmp_path: Path) -> None:
    blank = _write_raw(tmp_path / "blank.c3d", ["A"], np.ones((2, 1, 3)), units=None)
    with pytest.raises(FileFormatError, match=r"blank\.c3d.*--units mm\|m"):
        read_c3d(blank)
    np.testing.assert_allclose(read_c3d(blank, units="m").positions_m, 1.0)
    odd = _write_raw(tmp_path / "odd.c3d", ["A"], np.ones((2, 1, 3)), units="ft")
    with pytest.raises(FileFormatError, match=r"odd\.c3d.*'ft'.*cm, in, m, mm"):
        read_c3d(odd)
    # The argument overrides a wrong unit in the file.
    np.testing.assert_allclose(read_c3d(odd, units="mm").positions_m, 0.001)
    with pytest.raises(ConfigError, match="units must be one of"):
        read_c3d(odd, units="furlong")
    with pytest.raises(ConfigError, match="up must be one of"):
        read_c3d(odd, units="mm", up="w")


def test_occluded_samples_become_nan(tmp_path: Path) -> None:
    pts = np.arange(4 * 3 * 3, dtype=float).reshape(4, 3, 3) + 1.0
    pts[1, 0] = 0.0  # exactly the origin: a "not seen" sample in many writers
    residuals = np.zeros((4, 3))
    residuals[2, 1] = -1.0  # invalid by residual, coordinates kept
    trial = read_c3d(_write_raw(tmp_path / "occ.c3d", ["A", "B", "C"], pts, residuals=residuals))
    seen = trial.visible()
    expected = np.ones((4, 3), dtype=bool)
    expected[1, 0] = expected[2, 1] = False
    np.testing.assert_array_equal(seen, expected)
    np.testing.assert_allclose(trial.positions_m[seen], pts[seen] / 1000.0)


def test_label_rules(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    labels = ["Bob:LFHD", "Bob:RFHD", "*0", "*12", "", "C7", "C7", "Sam:RFHD", "Box:lid"]
    pts = np.arange(2 * len(labels) * 3, dtype=float).reshape(2, len(labels), 3) + 1.0
    with caplog.at_level(logging.INFO, logger="mocap.io._trial_rules"):
        trial = read_c3d(_write_raw(tmp_path / "labels.c3d", labels, pts))
    # Bob and Sam both have RFHD: both keep their prefixes; Box's lid is unique.
    assert trial.names == ("Bob:LFHD", "Bob:RFHD", "POINT_04", "C7", "C7_2", "Sam:RFHD", "lid")
    meta = trial.metadata
    assert meta["unlabelled_dropped"] == 2 and meta["empty_labels_named"] == 1
    assert meta["duplicate_labels_renamed"] == 1 and meta["prefixes_trimmed"] == 1
    np.testing.assert_allclose(trial.positions_m[:, 2], pts[:, 4] / 1000.0)  # POINT_04 = col 4
    assert "C7 -> C7_2" in caplog.text and "*12" in caplog.text


def test_analog_rate_is_recorded(tmp_path: Path, rng: np.random.Generator) -> None:
    names, pos = _standing_person(rng, n_frames=10)
    trial = read_c3d(_write_raw(tmp_path / "emg.c3d", names, pos * 1000.0, rate_hz=100.0,
                                analog_channels=3))
    assert trial.metadata["analog_rate_hz"] == 200.0
    assert trial.metadata["reader"] == "ezc3d"


def test_model_outputs_stored_as_points_are_dropped(tmp_path: Path) -> None:
    pts = np.ones((2, 3, 3))
    path = _write_raw(tmp_path / "angles.c3d", ["LKNE", "LKneeAngles", "LHipPower"], pts,
                      extra=(("POINT", "ANGLES", "LKneeAngles"), ("POINT", "POWERS", "LHipPower")))
    trial = read_c3d(path)
    assert trial.names == ("LKNE",) and trial.metadata["non_marker_points_dropped"] == 2


def test_a_models_segment_axes_are_dropped_and_look_alike_markers_kept(tmp_path: Path) -> None:
    # Plug-in Gait writes each segment as four points (origin, anterior, lateral, proximal)
    # that no POINT group lists; RCLA and LTHAP end in those letters but have no other three.
    labels = ["Matt:PELO", "Matt:PELA", "Matt:PELL", "Matt:PELP", "Matt:RCLA", "Matt:LTHAP",
              "Matt:LASI", "Matt:LFEO", "Matt:LFEA", "Matt:LFEL"]
    pts = np.arange(2 * len(labels) * 3, dtype=float).reshape(2, len(labels), 3) + 1.0
    path = _write_raw(tmp_path / "pig.c3d", labels, pts)
    trial = read_c3d(path)
    # LFEO/LFEA/LFEL lack LFEP: not a whole segment, so they stay (a raw marker could be one).
    assert trial.names == ("RCLA", "LTHAP", "LASI", "LFEO", "LFEA", "LFEL")
    assert trial.metadata["non_marker_points_dropped"] == 4
    kept = read_c3d(path, model_outputs=True)
    assert kept.names[:4] == ("PELO", "PELA", "PELL", "PELP") and kept.n_markers == len(labels)


def test_y_screen_breaks_a_tie(tmp_path: Path) -> None:
    """A cube of markers has no tallest axis: POINT:Y_SCREEN decides, its sign ignored."""
    corners = np.array([[x, y, z] for x in (0, 500) for y in (0, 500) for z in (0, 500)], float)
    cube = np.repeat(corners[None] + 100.0, 5, axis=0)
    path = _write_raw(tmp_path / "cube.c3d", [f"P{k}" for k in range(8)], cube,
                      extra=(("POINT", "Y_SCREEN", "-Y"),))
    assert read_c3d(path).metadata["up_axis_in_file"] == "y"
    assert read_c3d(path).metadata["up_axis_source"] == "file hint"


@pytest.mark.filterwarnings("ignore:No analog data found:UserWarning")
def test_write_read_round_trip(tmp_path: Path) -> None:
    from synthetic import make_synthetic_trial

    truth = make_synthetic_trial(3, n_frames=120, gap_fraction=0.1).trial
    path = tmp_path / "round.c3d"
    write_c3d(path, truth)
    back = read_c3d(path)
    assert back.names == truth.names and back.rate_hz == truth.rate_hz
    np.testing.assert_array_equal(np.isnan(back.positions_m), np.isnan(truth.positions_m))
    np.testing.assert_allclose(back.positions_m, truth.positions_m, atol=FLOAT32_MM_ATOL_M,
                               equal_nan=True)
    assert back.metadata["up_axis_source"] == "file tag"
    assert back.metadata["units_in_file"] == "mm"
    # Other readers see the same samples (the pure-Python package reads our files too).
    import c3d as py_c3d

    with path.open("rb") as f:
        frames = [p for _, p, _ in py_c3d.Reader(f).read_frames()]
    assert len(frames) == truth.n_frames
    invalid = np.array([p[:, 3] < 0 for p in frames])
    np.testing.assert_array_equal(invalid, ~truth.visible())


def test_round_trip_of_a_lying_capture_keeps_z(tmp_path: Path, rng: np.random.Generator) -> None:
    """A trial whose shape says "X up" comes back unrotated: the file records Z."""
    names, z_up = _standing_person(rng)
    lying = mocap.MarkerTrial(tuple(names), from_z_up(z_up, "x"), 100.0)
    write_c3d(tmp_path / "lying.c3d", lying)
    np.testing.assert_allclose(read_c3d(tmp_path / "lying.c3d").positions_m, lying.positions_m,
                               atol=FLOAT32_MM_ATOL_M)


# --- bad files --------------------------------------------------------------------------------

def test_bad_files_raise_file_format_errors(tmp_path: Path) -> None:
    good = CMU.read_bytes()
    frame_bytes = 42 * 4 * 4
    cases = {
        "empty.c3d": (b"", "empty"),
        "text.c3d": (b"PathFileType\t4\t(X/Y/Z)\n" * 40, "not a C3D file"),
        "tiny.c3d": (good[:100], "truncated in its header"),
        "no_params.c3d": (good[:512], "parameter section"),
        "cut_params.c3d": (good[:1500], "corrupt parameter section"),
        "cut_data.c3d": (good[:len(good) // 2 + 7], "truncated"),
        "one_byte_short.c3d": (good[:-1], "truncated"),
    }
    for name, (data, what) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(FileFormatError, match=re.escape(str(tmp_path / name)) + ".*" + what):
            read_c3d(tmp_path / name)
    with pytest.raises(FileFormatError, match="no such file"):
        read_c3d(tmp_path / "missing.c3d")
    with pytest.raises(FileFormatError, match="directory"):
        read_c3d(tmp_path)
    # A data section that ends on a frame boundary is read as far as it goes.
    short = tmp_path / "short.c3d"
    short.write_bytes(good[:len(good) - 10 * frame_bytes])
    trial = read_c3d(short)
    assert trial.n_frames == 2741 and trial.metadata["frames_in_header"] == 2751


def test_ezc3d_hang_input_is_caught_before_ezc3d(tmp_path: Path) -> None:
    """Garbage in the first parameter block makes ezc3d 1.7 loop forever; we refuse it."""
    data = bytearray(CMU.read_bytes())
    rng = np.random.default_rng(0)
    for i in range(520, 2000, 7):
        data[i] = int(rng.integers(0, 256))
    (tmp_path / "garbled.c3d").write_bytes(bytes(data))
    with pytest.raises(FileFormatError, match="corrupt parameter section"):
        read_c3d(tmp_path / "garbled.c3d")


_FUZZ_CHILD = textwrap.dedent("""
    import json
    import struct
    import sys
    from pathlib import Path
    import numpy as np
    from mocap.errors import FileFormatError
    from mocap.io.c3d import read_c3d

    src = Path(sys.argv[1]).read_bytes()
    out = Path(sys.argv[2])
    start = (src[0] - 1) * 512
    end = start + src[start + 2] * 512
    records = []  # (offset, name length) of every parameter or group record
    pos = start + 4
    while src[pos] != 0:
        n = abs(struct.unpack_from("b", src, pos)[0])
        records.append((pos, n))
        step = struct.unpack_from("<H", src, pos + 2 + n)[0]
        if step == 0:
            break
        pos += 2 + n + step
    outcomes = {"read": 0, "refused": 0}
    for seed in range(int(sys.argv[3])):
        rng = np.random.default_rng(seed)
        data = bytearray(src)
        if seed % 2:  # random bytes anywhere in the parameter section (and the header)
            for _ in range(int(rng.integers(1, 12))):
                data[int(rng.integers(start, end))] = int(rng.integers(0, 256))
            if seed % 5 == 0:
                data[int(rng.integers(2, 24))] = int(rng.integers(0, 256))
        else:  # one field of a record's head: name length, group id, offset, type, dims
            at, n = records[int(rng.integers(len(records)))]
            field = at + int(rng.choice([0, 1, 2 + n, 3 + n, 4 + n, 5 + n, 6 + n, 7 + n]))
            data[field] = int(rng.choice([0, 1, 2, 4, 127, 128, 254, 255, rng.integers(256)]))
        out.write_bytes(bytes(data))
        try:
            read_c3d(out, units="mm", up="z")
            outcomes["read"] += 1
        except FileFormatError:
            outcomes["refused"] += 1
    print(json.dumps(outcomes))
""")


def test_corrupted_files_never_crash_or_hang(tmp_path: Path, rng: np.random.Generator) -> None:
    """Byte errors in the header and parameter section: a trial or FileFormatError, always.

    Before the checks in `mocap.io.c3d._scan`, about 1 in 100 such files crashed the process
    inside ezc3d (segfault) and some made it loop.
    """
    names, pos = _standing_person(rng, n_frames=20)
    src = _write_raw(tmp_path / "src.c3d", names, pos * 1000.0, analog_channels=4)
    script = tmp_path / "fuzz.py"
    script.write_text(_FUZZ_CHILD, encoding="utf-8")
    done = subprocess.run(
        [sys.executable, str(script), str(src), str(tmp_path / "mutant.c3d"), str(FUZZ_MUTANTS)],
        capture_output=True, text=True, timeout=FUZZ_TIMEOUT_S, cwd=ROOT)
    assert done.returncode == 0, f"reader crashed (rc {done.returncode}): {done.stderr[-2000:]}"
    outcomes = json.loads(done.stdout.strip().splitlines()[-1])
    assert sum(outcomes.values()) == FUZZ_MUTANTS
    assert outcomes["refused"] > 0 and outcomes["read"] > 0


def test_a_models_joint_centres_are_not_read_as_markers() -> None:
    path = Path(__file__).resolve().parents[2] / "shared/data/c3d_org_samples/sample_00/" \
        "pyCGM2_lower_limb_CGM24_Walking01.c3d"
    if not path.is_file():
        pytest.skip(f"{path} (shared data) is absent")
    trial = read_c3d(path)
    # POINT:MODELED_MARKERS lists the CGM joint centres (its segment points it does not list).
    assert "LKNE" in trial.names and "LKJC_CGM_2.4" not in trial.names
    # Nor its segment axes (PELO ... RTOP, PELVIS_CGM_2.4O ...): 28 raw markers are left.
    assert "LFEO" not in trial.names and "PELVIS_CGM_2.4O" not in trial.names
    assert trial.n_markers == 28 and "LTHAP" in trial.names
    kept = read_c3d(path, model_outputs=True)
    assert "LKJC_CGM_2.4" in kept.names
    np.testing.assert_array_equal(kept.positions_m[:, kept.index("LKNE")],
                                  trial.positions_m[:, trial.index("LKNE")])
