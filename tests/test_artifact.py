"""Every vocabulary type survives npz (arrays, no pickle) + JSON (structure) files unchanged."""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

import mocap
from mocap.io.artifact import (
    load_json,
    load_npz,
    marker_set_from_dict,
    marker_set_to_dict,
    motion_from_arrays,
    motion_to_arrays,
    save_json,
    save_npz,
    skeleton_from_dict,
    skeleton_to_dict,
    trial_from_arrays,
    trial_to_arrays,
)
from mocap.units import axis_angle_to_quat

# Motion re-normalises its quaternions on construction, which can move a unit quaternion by
# one ulp (2.2e-16); everything else in an artifact round trip is bit-exact.
RENORMALISE_ATOL = 4.5e-16


def _assert_motions_equal(a: mocap.Motion, b: mocap.Motion) -> None:
    assert a.rate_hz == b.rate_hz
    assert a.segment_names == b.segment_names
    np.testing.assert_array_equal(a.root_position_m, b.root_position_m)
    np.testing.assert_allclose(a.joint_rotations, b.joint_rotations, rtol=0,
                               atol=RENORMALISE_ATOL)


def _assert_trials_equal(a: mocap.MarkerTrial, b: mocap.MarkerTrial) -> None:
    assert a.names == b.names
    assert a.rate_hz == b.rate_hz
    assert a.source == b.source
    assert dict(a.metadata) == dict(b.metadata)
    np.testing.assert_array_equal(a.positions_m, b.positions_m)  # NaN == NaN here


def _rich_skeleton() -> mocap.Skeleton:
    """The template plus every optional field: a ranged hinge, a ranged ball, a missing mass."""
    sk = mocap.human_template()
    segments = []
    for s in sk.segments:
        if s.name == "l_shank":
            s = dataclasses.replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.0, 1.0, 0.0]),
                                    range_rad=(-2.6, 0.05))
        elif s.name == "head":
            s = dataclasses.replace(s, range_rad=(0.0, 1.1), mass_kg=None)
        segments.append(s)
    return sk.with_segments(segments)


def test_skeleton_round_trip(tmp_path: Path) -> None:
    sk = _rich_skeleton()
    path = tmp_path / "skeleton.json"
    save_json(path, skeleton_to_dict(sk))
    back = skeleton_from_dict(load_json(path), source=str(path))
    assert back == sk
    assert back.segment("l_shank").joint is mocap.JointType.HINGE
    assert back.segment("head").mass_kg is None
    assert back.segment("pelvis").capsule_m is not None
    assert back.segment("lumbar").capsule_m is None
    # A value that does not survive float -> JSON text -> float would break equality above;
    # check one irrational-looking value explicitly.
    tall = mocap.human_template(height_m=1.8123456789)
    save_json(path, skeleton_to_dict(tall))
    assert skeleton_from_dict(load_json(path)) == tall


def test_landmark_order_survives_sorted_json(tmp_path: Path) -> None:
    """Landmark order is the column order of landmark arrays; sorted JSON keys must not lose it."""
    sk = mocap.human_template()
    assert list(sk.landmark_names) != sorted(sk.landmark_names)
    path = tmp_path / "skeleton.json"
    save_json(path, skeleton_to_dict(sk))
    assert skeleton_from_dict(load_json(path)).landmark_names == sk.landmark_names
    doc = load_json(path)
    del doc["landmark_order"]  # a document from before the order list: still readable
    assert set(skeleton_from_dict(doc).landmark_names) == set(sk.landmark_names)
    doc["landmark_order"] = ["LFHD"]
    with pytest.raises(mocap.FileFormatError, match="actor.json.*landmark_order"):
        skeleton_from_dict(doc, source="actor.json")


def test_json_is_canonical(tmp_path: Path) -> None:
    path = tmp_path / "a.json"
    save_json(path, {"b": 1, "a": [1.5, None]})
    text = path.read_text(encoding="utf-8")
    assert text == json.dumps({"a": [1.5, None], "b": 1}, indent=2, sort_keys=True) + "\n"
    with pytest.raises(ValueError):
        save_json(path, {"x": float("nan")})  # JSON has no NaN: refused, not written as NaN
    assert load_json(path) == {"a": [1.5, None], "b": 1}  # the failed write left the old file


def test_motion_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    sk = mocap.human_template()
    n = 7
    rot = axis_angle_to_quat(rng.normal(size=(n, len(sk.segments), 3)))
    motion = mocap.Motion(60.0, sk.segment_names, rng.normal(size=(n, 3)), rot)
    path = tmp_path / "motion.npz"
    save_npz(path, motion_to_arrays(motion))
    _assert_motions_equal(motion_from_arrays(load_npz(path)), motion)


def test_trial_with_nan_round_trip(tmp_path: Path, rng: np.random.Generator) -> None:
    positions = rng.normal(size=(9, 3, 3))
    positions[2:5, 1] = np.nan
    trial = mocap.MarkerTrial(("LFHD", "RFHD", "C7"), positions, 120.0, source="walk.c3d",
                              metadata={"units": "mm", "first_frame": 3, "up": "y"})
    path = tmp_path / "trial.npz"
    save_npz(path, trial_to_arrays(trial))
    back = trial_from_arrays(load_npz(path))
    _assert_trials_equal(back, trial)
    assert np.isnan(back.positions_m).sum() == 9
    assert not back.positions_m.flags.writeable


def test_several_objects_share_one_npz(tmp_path: Path, rng: np.random.Generator) -> None:
    sk = mocap.human_template()
    motion = mocap.Motion.rest(sk, 3, 30.0)
    trial = mocap.MarkerTrial(("A",), rng.normal(size=(3, 1, 3)), 30.0)
    path = tmp_path / "both.npz"
    save_npz(path, {**motion_to_arrays(motion, "actor/"), **trial_to_arrays(trial, "targets/")})
    arrays = load_npz(path)
    _assert_motions_equal(motion_from_arrays(arrays, "actor/"), motion)
    _assert_trials_equal(trial_from_arrays(arrays, "targets/"), trial)


def test_empty_trial_round_trip(tmp_path: Path) -> None:
    trial = mocap.MarkerTrial((), np.zeros((4, 0, 3)), 50.0)
    path = tmp_path / "empty.npz"
    save_npz(path, trial_to_arrays(trial))
    _assert_trials_equal(trial_from_arrays(load_npz(path)), trial)


def test_marker_set_round_trip(tmp_path: Path) -> None:
    cmu = mocap.load_marker_set("cmu")
    specs = list(cmu.markers)
    specs[0] = dataclasses.replace(specs[0], weight=2.5, offset_m=(0.01, -0.02, 0.03))
    ms = mocap.MarkerSet("lab", tuple(specs))
    path = tmp_path / "markers.json"
    save_json(path, marker_set_to_dict(ms))
    back = marker_set_from_dict(load_json(path))
    assert back == ms
    assert back.names == cmu.names
    assert list(cmu.names) != sorted(cmu.names)  # so the order is really kept
    doc = load_json(path)
    doc["order"] = 3
    with pytest.raises(mocap.FileFormatError, match="order"):
        marker_set_from_dict(doc, source="markers.json")


def test_object_arrays_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "bad.npz"
    with pytest.raises(mocap.FileFormatError, match="'names' has dtype object"):
        save_npz(path, {"names": np.array(["a", None], dtype=object)})
    assert not path.exists()
    assert list(tmp_path.iterdir()) == []  # no temporary file left behind


def test_pickled_npz_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "pickled.npz"
    np.savez(path, names=np.array([{"a": 1}], dtype=object))
    with pytest.raises(mocap.FileFormatError, match="pickled.npz"):
        load_npz(path)


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty"])
def test_corrupted_npz_is_a_file_format_error(tmp_path: Path, damage: str,
                                              rng: np.random.Generator) -> None:
    path = tmp_path / "artifact.npz"
    save_npz(path, {"x": rng.normal(size=(100, 3))})
    data = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"this is not a zip file" * 10)
    elif damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    else:
        path.write_bytes(b"")
    with pytest.raises(mocap.FileFormatError, match="artifact.npz"):
        load_npz(path)


def test_corrupted_member_is_a_file_format_error(tmp_path: Path) -> None:
    """A valid zip whose member is not an .npy array."""
    path = tmp_path / "member.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("x.npy", b"\x93NUMPY garbage")
    with pytest.raises(mocap.FileFormatError, match="member.npz"):
        load_npz(path)


def test_missing_files_are_file_format_errors(tmp_path: Path) -> None:
    with pytest.raises(mocap.FileFormatError, match="nope.npz"):
        load_npz(tmp_path / "nope.npz")
    with pytest.raises(mocap.FileFormatError, match="nope.json"):
        load_json(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{not json", encoding="utf-8")
    with pytest.raises(mocap.FileFormatError, match="bad.json"):
        load_json(tmp_path / "bad.json")


def test_bad_skeleton_document_names_the_source() -> None:
    doc = skeleton_to_dict(mocap.human_template())
    del doc["segments"][3]["offset_m"]
    with pytest.raises(mocap.FileFormatError, match="actor.json.*offset_m"):
        skeleton_from_dict(doc, source="actor.json")
    doc = skeleton_to_dict(mocap.human_template())
    doc["schema"] = 99
    with pytest.raises(mocap.FileFormatError, match="schema 99"):
        skeleton_from_dict(doc, source="actor.json")


# --- the atomic writer (mocap.io.atomic) ----------------------------------------------------

def test_atomic_write_replaces_the_whole_file_or_nothing(tmp_path: Path) -> None:
    from mocap.io.atomic import atomic_copy, atomic_path, atomic_write

    path = tmp_path / "sub" / "a.bin"
    assert atomic_write(path, b"one") == path and path.read_bytes() == b"one"
    atomic_write(path, lambda f: f.write(b"two"))
    assert path.read_bytes() == b"two"

    def half_then_fail(f) -> None:
        f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        atomic_write(path, half_then_fail)
    assert path.read_bytes() == b"two"  # the old file stays whole
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.bin"]  # no temporary left
    copy = atomic_copy(path, tmp_path / "b" / "c.bin")
    assert copy.read_bytes() == b"two"
    with atomic_path(tmp_path / "v.mp4", suffix=".mp4") as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".mp4" and tmp.exists()
        tmp.write_bytes(b"video")
    assert (tmp_path / "v.mp4").read_bytes() == b"video" and not tmp.exists()
