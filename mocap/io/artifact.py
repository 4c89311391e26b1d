"""Artifacts: every vocabulary type as plain arrays (npz, no pickle) and JSON-able dicts.

Arrays go through `save_npz`/`load_npz` (always `allow_pickle=False`); structure goes through
JSON. `*_to_arrays(x, prefix)` returns a flat name -> array dict so several objects can share
one npz file; `*_from_arrays(arrays, prefix)` reads them back.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import FileFormatError
from mocap.io.atomic import atomic_write
from mocap.markers import MarkerSet, MarkerTrial
from mocap.motion import Motion
from mocap.skeleton import JointType, Landmark, Segment, Skeleton

__all__ = [
    "load_json",
    "load_npz",
    "marker_set_from_dict",
    "marker_set_to_dict",
    "motion_from_arrays",
    "motion_to_arrays",
    "save_json",
    "save_npz",
    "skeleton_from_dict",
    "skeleton_to_dict",
    "trial_from_arrays",
    "trial_to_arrays",
]

SKELETON_SCHEMA = 1


def _reordered(items: tuple[Any, ...], order: Any, key: Any, source: str, what: str
               ) -> tuple[Any, ...]:
    # Documents written before the order list existed keep their (key-sorted) order.
    if order is None:
        return items
    by_name = {key(item): item for item in items}
    if (not isinstance(order, list | tuple) or not all(isinstance(n, str) for n in order)
            or len(order) != len(by_name) or sorted(by_name) != sorted(order)):
        raise FileFormatError(
            f"{source}: {what} {order!r} does not list exactly the names "
            f"{sorted(by_name)}")
    return tuple(by_name[name] for name in order)


def _names_array(names: tuple[str, ...]) -> np.ndarray:
    # Fixed-width unicode keeps npz pickle-free.
    return np.array(list(names), dtype=str) if names else np.zeros(0, dtype="<U1")


# --- Skeleton -------------------------------------------------------------------------------

def skeleton_to_dict(skeleton: Skeleton) -> dict[str, Any]:
    """A JSON-able description of a skeleton (metres, radians)."""
    return {
        "schema": SKELETON_SCHEMA,
        "name": skeleton.name,
        "segments": [
            {
                "name": s.name,
                "parent": s.parent,
                "offset_m": s.offset_m.tolist(),
                "end_m": s.end_m.tolist(),
                "joint": s.joint.value,
                "axis": s.axis.tolist(),
                "range_rad": None if s.range_rad is None else list(s.range_rad),
                "radius_m": s.radius_m,
                "capsule_m": None if s.capsule_m is None else s.capsule_m.tolist(),
                "mass_kg": s.mass_kg,
            }
            for s in skeleton.segments
        ],
        "bone_lengths_m": skeleton.bone_lengths_m(),
        "landmarks": {
            lm.marker: {"segment": lm.segment, "offset_m": lm.offset_m.tolist()}
            for lm in skeleton.landmarks
        },
        # save_json sorts keys, so the landmarks' order (which is the column order of every
        # (T, M, 3) landmark array) is kept in a list.
        "landmark_order": list(skeleton.landmark_names),
    }


def skeleton_from_dict(doc: Mapping[str, Any], source: str = "skeleton") -> Skeleton:
    """Inverse of `skeleton_to_dict`; raises FileFormatError naming `source` on bad input."""
    try:
        if doc.get("schema", SKELETON_SCHEMA) != SKELETON_SCHEMA:
            raise FileFormatError(
                f"{source}: skeleton schema {doc.get('schema')!r}; this version reads "
                f"{SKELETON_SCHEMA}")
        segments = tuple(
            Segment(
                name=s["name"],
                parent=s["parent"],
                offset_m=s["offset_m"],
                end_m=s["end_m"],
                joint=JointType(s.get("joint", "ball")),
                axis=s.get("axis", [0.0, 1.0, 0.0]),
                range_rad=None if s.get("range_rad") is None else tuple(s["range_rad"]),
                radius_m=s.get("radius_m", 0.04),
                capsule_m=s.get("capsule_m"),
                mass_kg=s.get("mass_kg"),
            )
            for s in doc["segments"]
        )
        landmarks = tuple(
            Landmark(marker, v["segment"], v["offset_m"])
            for marker, v in doc.get("landmarks", {}).items()
        )
        landmarks = _reordered(landmarks, doc.get("landmark_order"), lambda lm: lm.marker,
                               source, "landmark_order")
        return Skeleton(doc.get("name", "skeleton"), segments, landmarks)
    except (KeyError, TypeError, ValueError) as exc:
        raise FileFormatError(f"{source}: not a valid skeleton description ({exc!r})") from None


# --- Motion ---------------------------------------------------------------------------------

def motion_to_arrays(motion: Motion, prefix: str = "") -> dict[str, np.ndarray]:
    return {
        f"{prefix}rate_hz": np.array(motion.rate_hz),
        f"{prefix}segment_names": _names_array(motion.segment_names),
        f"{prefix}root_position_m": np.asarray(motion.root_position_m),
        f"{prefix}joint_rotations": np.asarray(motion.joint_rotations),
    }


def motion_from_arrays(arrays: Mapping[str, np.ndarray], prefix: str = "") -> Motion:
    return Motion(
        rate_hz=float(arrays[f"{prefix}rate_hz"]),
        segment_names=tuple(str(n) for n in arrays[f"{prefix}segment_names"]),
        root_position_m=arrays[f"{prefix}root_position_m"],
        joint_rotations=arrays[f"{prefix}joint_rotations"],
    )


# --- MarkerTrial ----------------------------------------------------------------------------

def trial_to_arrays(trial: MarkerTrial, prefix: str = "") -> dict[str, np.ndarray]:
    return {
        f"{prefix}names": _names_array(trial.names),
        f"{prefix}positions_m": np.asarray(trial.positions_m),
        f"{prefix}rate_hz": np.array(trial.rate_hz),
        f"{prefix}source": np.array(trial.source),
        f"{prefix}metadata_json": np.array(json.dumps(dict(trial.metadata), sort_keys=True,
                                                      default=str)),
    }


def trial_from_arrays(arrays: Mapping[str, np.ndarray], prefix: str = "") -> MarkerTrial:
    meta_key = f"{prefix}metadata_json"
    return MarkerTrial(
        names=tuple(str(n) for n in arrays[f"{prefix}names"]),
        positions_m=arrays[f"{prefix}positions_m"],
        rate_hz=float(arrays[f"{prefix}rate_hz"]),
        source=str(arrays.get(f"{prefix}source", "")),
        metadata=json.loads(str(arrays[meta_key])) if meta_key in arrays else {},
    )


# --- MarkerSet ------------------------------------------------------------------------------

def marker_set_to_dict(marker_set: MarkerSet) -> dict[str, Any]:
    """The TOML form as a dict: {"name": ..., "markers": {name: {segment, weight, offset_m}}},
    plus "order": the marker names in order (save_json sorts keys; read by
    `marker_set_from_dict`)."""
    markers: dict[str, Any] = {}
    for m in marker_set.markers:
        entry: dict[str, Any] = {"segment": m.segment, "weight": m.weight}
        if m.offset_m is not None:
            entry["offset_m"] = list(m.offset_m)
        markers[m.name] = entry
    return {"name": marker_set.name, "markers": markers, "order": list(marker_set.names)}


def marker_set_from_dict(doc: Mapping[str, Any], source: str = "") -> MarkerSet:
    doc = dict(doc)
    order = doc.pop("order", None)
    name = str(doc.get("name", "markers"))
    marker_set = MarkerSet.from_dict(doc, name, source=source)
    markers = _reordered(marker_set.markers, order, lambda m: m.name,
                         source or f"marker set {name!r}", "order")
    return MarkerSet(marker_set.name, markers)


# --- files ----------------------------------------------------------------------------------

def save_npz(path: str | Path, arrays: Mapping[str, np.ndarray]) -> None:
    """Write arrays to an uncompressed npz atomically (no object arrays allowed)."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise FileFormatError(f"{path}: array {k!r} has dtype object; npz artifacts hold no "
                                  "pickles")
    atomic_write(path,
                 lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))  # type: ignore[arg-type]  # numpy's stub types **kwds as its bool flag


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read every array of an npz file (pickles refused)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise FileFormatError(f"cannot read artifact {path}: {exc}") from None


def save_json(path: str | Path, doc: Any) -> None:
    """Write canonical JSON (sorted keys, 2-space indent) atomically."""
    text = json.dumps(doc, sort_keys=True, indent=2, allow_nan=False) + "\n"
    atomic_write(path, text.encode("utf-8"))


def load_json(path: str | Path) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise FileFormatError(f"cannot read JSON {path}: {exc}") from None
