"""Marker trials (validation, read-only arrays) and marker sets (TOML forms, errors, fitting)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

import mocap
from mocap import MarkerSet, MarkerSpec, MarkerTrial, load_marker_set

CMU_MARKERS = (
    "LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAC LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA RELB "
    "RFRM RWRA RWRB RFIN LFWT RFWT LBWT RBWT LTHI LKNE LSHN LANK LHEE LTOE LMT5 RTHI RKNE RSHN "
    "RANK RHEE RTOE RMT5"
).split()


def _trial(names: tuple[str, ...] = ("A", "B", "C"), n_frames: int = 4,
           rate_hz: float = 100.0, rng: np.random.Generator | None = None) -> MarkerTrial:
    rng = rng or np.random.default_rng(0)
    return MarkerTrial(names, rng.normal(size=(n_frames, len(names), 3)), rate_hz, source="t.c3d")


# --- MarkerTrial ------------------------------------------------------------------------------

def test_trial_holds_a_read_only_copy(rng: np.random.Generator) -> None:
    positions = rng.normal(size=(5, 2, 3))
    positions[2, 1] = np.nan
    trial = MarkerTrial(("A", "B"), positions, 120, source="x.c3d", metadata={"units": "mm"})
    assert trial.names == ("A", "B")
    assert trial.n_frames == 5 and trial.n_markers == 2
    assert trial.rate_hz == 120.0 and isinstance(trial.rate_hz, float)
    assert trial.duration_s == pytest.approx(5 / 120)
    positions[0, 0, 0] = 99.0  # the caller's array is not shared
    assert trial.positions_m[0, 0, 0] != 99.0
    assert not trial.positions_m.flags.writeable
    with pytest.raises(ValueError):
        trial.positions_m[0, 0, 0] = 1.0
    with pytest.raises(TypeError):
        trial.metadata["units"] = "m"  # type: ignore[index]
    np.testing.assert_array_equal(trial.visible()[2], [True, False])
    assert trial.visible().sum() == 9


def test_duplicate_names_are_refused() -> None:
    with pytest.raises(mocap.TrialError, match=r"duplicate marker names \['B'\]"):
        _trial(("A", "B", "C", "B"))


@pytest.mark.parametrize(("shape", "match"), [
    ((4, 3), r"\(4, 3\)"),
    ((4, 3, 2), r"\(4, 3, 2\)"),
    ((4, 2, 3), "3 names but positions_m has 2 markers"),
    ((2, 4, 3, 3), r"\(2, 4, 3, 3\)"),
])
def test_wrong_shapes_are_refused(shape: tuple[int, ...], match: str) -> None:
    with pytest.raises(mocap.TrialError, match=match):
        MarkerTrial(("A", "B", "C"), np.zeros(shape), 100.0, source="t.c3d")


@pytest.mark.parametrize("rate_hz", [0.0, -120.0, float("nan"), float("inf")])
def test_bad_rates_are_refused(rate_hz: float) -> None:
    with pytest.raises(mocap.TrialError, match=f"rate_hz must be > 0; got {rate_hz}"):
        _trial(rate_hz=rate_hz)


def test_infinite_positions_are_refused() -> None:
    positions = np.zeros((2, 1, 3))
    positions[1, 0, 2] = np.inf
    with pytest.raises(mocap.TrialError, match="infinite"):
        MarkerTrial(("A",), positions, 100.0)


def test_trial_errors_name_the_source() -> None:
    with pytest.raises(mocap.TrialError, match="t.c3d"):
        _trial(rate_hz=-1.0)


def test_select_frames_and_index(rng: np.random.Generator) -> None:
    trial = _trial(("A", "B", "C"), n_frames=6, rng=rng)
    sub = trial.select(["C", "A"])
    assert sub.names == ("C", "A")
    np.testing.assert_array_equal(sub.positions_m, trial.positions_m[:, [2, 0]])
    assert trial.frames(1, 3).n_frames == 2
    np.testing.assert_array_equal(trial.frames(1, 3).positions_m, trial.positions_m[1:3])
    assert trial.index("B") == 1
    with pytest.raises(mocap.MarkerSetError, match=r"'Z'.*it has: A, B, C"):
        trial.index("Z")
    with pytest.raises(mocap.MarkerSetError, match=r"\['Z'\].*A, B, C"):
        trial.select(["A", "Z"])


# --- MarkerSet from TOML ----------------------------------------------------------------------

def _write(tmp_path: Path, text: str, name: str = "set.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_toml_both_forms(tmp_path: Path) -> None:
    path = _write(tmp_path, """
[markers]
LFHD = "head"
RKNE = { segment = "r_thigh", weight = 2.0, offset_m = [0.0, -0.05, 0.0] }
""", "lab.toml")
    ms = load_marker_set(path)
    assert ms.name == "lab"  # the file's stem when the file has no name
    assert ms.names == ("LFHD", "RKNE")
    assert ms["LFHD"] == MarkerSpec("LFHD", "head", 1.0, None)
    assert ms["RKNE"].segment == "r_thigh"
    assert ms["RKNE"].weight == 2.0
    assert ms["RKNE"].offset_m == (0.0, -0.05, 0.0)
    assert ms.segments() == ("head", "r_thigh")
    assert MarkerSet.from_toml(path, name="other").name == "other"


def test_toml_name_key(tmp_path: Path) -> None:
    path = _write(tmp_path, 'name = "vicon"\n[markers]\nA = "pelvis"\n')
    assert load_marker_set(path).name == "vicon"


def test_unknown_marker_keys_are_named(tmp_path: Path) -> None:
    path = _write(tmp_path, '[markers]\nRKNE = { segment = "r_thigh", wieght = 2.0 }\n')
    with pytest.raises(mocap.MarkerSetError, match=r"RKNE.*\['segment', 'wieght'\].*weight"):
        load_marker_set(path)


def test_unknown_tables_are_named(tmp_path: Path) -> None:
    path = _write(tmp_path, '[markers]\nA = "pelvis"\n[extras]\nB = 1\n')
    with pytest.raises(mocap.MarkerSetError, match=r"unknown tables \['extras'\]"):
        load_marker_set(path)


@pytest.mark.parametrize(("text", "match"), [
    ('[markers]\nA = { weight = 2.0 }\n', "segment \\(required\\)"),
    ('[markers]\nA = 3\n', "'A' must be a segment name or a table"),
    ('[markers]\nA = { segment = "head", weight = -1.0 }\n', "'A': weight must be > 0"),
    ('[markers]\nA = { segment = "head", offset_m = [0.0, 1.0] }\n', "'A': offset_m"),
    ('name = "x"\n', "non-empty \\[markers\\]"),
    ('[markers\nA = "head"\n', "not valid TOML"),
])
def test_bad_toml_is_explained(tmp_path: Path, text: str, match: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(mocap.MarkerSetError, match=match):
        load_marker_set(path)


def test_missing_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(mocap.MarkerSetError, match="cannot read marker set"):
        load_marker_set(tmp_path / "nope.toml")
    with pytest.raises(mocap.MarkerSetError, match="unknown marker set 'nope'.*cmu"):
        load_marker_set("nope")


def test_duplicate_markers_in_a_set() -> None:
    with pytest.raises(mocap.MarkerSetError, match=r"duplicate markers \['A'\]"):
        MarkerSet("s", (MarkerSpec("A", "head"), MarkerSpec("A", "thorax")))


# --- fitting a set to a trial -----------------------------------------------------------------

def test_fit_to_trial_lists_missing_markers() -> None:
    ms = MarkerSet("s", (MarkerSpec("A", "head"), MarkerSpec("Q", "head"),
                         MarkerSpec("R", "head")))
    with pytest.raises(mocap.MarkerSetError,
                       match=r"missing from t.c3d: Q, R; the trial has: A, B, C \(`marionette "
                             r"markers check`"):
        ms.fit_to_trial(_trial(("A", "B", "C")))


def test_fit_to_trial_ignores_extra_markers(caplog: pytest.LogCaptureFixture,
                                            rng: np.random.Generator) -> None:
    ms = MarkerSet("s", (MarkerSpec("C", "head"), MarkerSpec("A", "pelvis")))
    trial = _trial(("A", "B", "C", "D"), rng=rng)
    with caplog.at_level(logging.INFO, logger="mocap.markers"):
        fitted_set, fitted = ms.fit_to_trial(trial)
    assert fitted_set == ms
    assert fitted.names == ("C", "A")  # the set's order
    np.testing.assert_array_equal(fitted.positions_m, trial.positions_m[:, [2, 0]])
    assert "B, D" in caplog.text


# --- the built-in CMU set ---------------------------------------------------------------------

def test_builtin_cmu_set() -> None:
    assert "cmu" in mocap.builtin_marker_set_names()
    ms = load_marker_set("cmu")
    assert ms.name == "cmu"
    assert len(ms.markers) == 41
    assert list(ms.names) == CMU_MARKERS
    template = mocap.human_template()
    assert set(ms.segments()) <= set(template.segment_names)
    for spec in ms.markers:
        template.segment(spec.segment)  # raises if missing
    # The template carries a landmark for every CMU marker, on the same segment.
    assert set(template.landmark_names) == set(CMU_MARKERS)
    for spec in ms.markers:
        assert template.landmark(spec.name).segment == spec.segment, spec.name


def test_fit_to_trial_lists_at_most_ten_names_a_side() -> None:
    names = tuple(f"M{k:02d}" for k in range(25))
    ms = MarkerSet("s", tuple(MarkerSpec(n, "head") for n in names))
    with pytest.raises(mocap.MarkerSetError) as info:
        ms.fit_to_trial(_trial(("A", "B", "C")))
    text = str(info.value)
    assert "M09" in text and "M10" not in text and "and 15 more" in text
