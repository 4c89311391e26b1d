"""The reading rules every marker-file reader shares: units, occlusion, labels, up axis.

Readers (`mocap.io.c3d`, `mocap.io.trc`) hand their raw labels and positions (in the file's
length unit and axes) to `assemble_trial`, which applies the one set of rules below, so a C3D
and a TRC of the same capture give the same `MarkerTrial`. `mocap.io.trial` chooses the reader
by the file's suffix and re-exports these names; this module imports no reader.
Units. `LENGTH_UNITS_M` lists the accepted unit names; `parse_length_unit` also accepts the
spelled-out and truncated forms files use ("meters", "mete", "millimetres", "cent"...). A file
that states no unit is refused unless the caller gives one (`units=`, the CLI's `--units`).

Occlusion. NaN, as readers report it, and samples at exactly (0, 0, 0), which many writers use
for "not seen", are occluded (NaN in the trial).

Labels. Subject prefixes are trimmed (`Male:LFWT` -> `LFWT`), unless trimming makes two
markers of different subjects collide (two actors with the same marker set): then every marker
of the subjects involved keeps its prefixed name. Unlabelled points (`*0`, `*12`) are dropped.
An empty label becomes `POINT_<index in file>`. Repeated labels get `_2`, `_3`, ... in file
order. A trajectory fragment `NAME-<k>` (what some labelling tools write when a marker's track
was split, e.g. `RBAC-1` in CMU 01_01) is merged into `NAME` when both tracks agree where they
overlap (median distance below `FRAGMENT_MATCH_M`): it fills `NAME`'s gaps and is dropped.
Every such change is logged (logging, INFO) and counted in the trial's metadata.

Up axis. Inside Marionette Z is up. A file's up axis is, in order of precedence: the `up=`
argument; an explicit tag the file carries (our own writers record it); else it is inferred by
`detect_up_axis`. A Y-up file maps (x, y, z) -> (x, -z, y) and an X-up file maps
(x, y, z) -> (y, z, x); both are proper rotations (det +1), so handedness is kept. Only the axis
is inferred, not its sign: a file whose up direction is -X, -Y or -Z needs its own handling.
"""

from __future__ import annotations

import logging
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import ConfigError, FileFormatError, format_choices
from mocap.markers import MarkerTrial

__all__ = [
    "FRAGMENT_MATCH_M",
    "LENGTH_UNITS_M",
    "UP_AXES",
    "assemble_trial",
    "check_units_argument",
    "check_up_argument",
    "detect_up_axis",
    "from_z_up",
    "parse_length_unit",
    "to_z_up",
]

log = logging.getLogger(__name__)

LENGTH_UNITS_M: Mapping[str, float] = {"mm": 0.001, "cm": 0.01, "m": 1.0, "in": 0.0254}
UP_AXES = ("x", "y", "z")

# A fragment track NAME-k is the same marker as NAME when they agree this well [m] where both
# are seen (CMU 01_01's RBAC-1 sits 2-5 mm from RBAC); a different marker is centimetres away.
FRAGMENT_MATCH_M = 0.02
# The vertical body extent must beat the next axis by this factor to decide the up axis alone.
# Standing humans give 1.6-3.3; a person rolling on the floor 1.36; lower-body gait sets 1.3.
UP_SPREAD_RATIO = 1.4
# A lab floor at the origin puts the lowest markers (feet) within this [m] of zero.
FLOOR_NEAR_ZERO_M = 0.15

# Spelled-out unit names, matched by their first four letters or more ("mete", "millim").
_UNIT_WORDS = {
    "millimeters": "mm", "millimetres": "mm", "centimeters": "cm", "centimetres": "cm",
    "meters": "m", "metres": "m", "inches": "in",
}
_UNLABELLED = re.compile(r"^\*\d+$")
_FRAGMENT = re.compile(r"^(.+)-(\d+)$")

# (x, y, z) in the file -> Z-up coordinates: column order and signs per file up axis.
_TO_Z_UP = {
    "z": ((0, 1, 2), (1.0, 1.0, 1.0)),
    "y": ((0, 2, 1), (1.0, -1.0, 1.0)),   # (x, y, z) -> (x, -z, y)
    "x": ((1, 2, 0), (1.0, 1.0, 1.0)),    # (x, y, z) -> (y, z, x)
}


# --- units and axes ---------------------------------------------------------------------------

def parse_length_unit(text: str) -> str | None:
    """The canonical unit name ("mm", "cm", "m", "in") of a unit string, or None if unknown.

    Accepts the short names in any case, the spelled-out forms ("meters", "millimetres"), and
    those truncated to four letters or more ("mete", as C3D files with 4-character units have).
    """
    t = text.strip().lower().rstrip(".")
    if t in LENGTH_UNITS_M:
        return t
    if len(t) >= 4:
        for word, unit in _UNIT_WORDS.items():
            if word.startswith(t):
                return unit
    return None


def check_units_argument(units: str | None) -> str | None:
    """The canonical name of a `units=` argument (None stays None); ConfigError if unknown."""
    if units is None:
        return None
    canonical = parse_length_unit(str(units))
    if canonical is None:
        raise ConfigError(f"units must be one of {format_choices(LENGTH_UNITS_M)}; got {units!r}")
    return canonical


def check_up_argument(up: str | None) -> str | None:
    """The lower-case axis of an `up=` argument (None stays None); ConfigError if invalid."""
    if up is None:
        return None
    axis = str(up).strip().lower()
    if axis not in UP_AXES:
        raise ConfigError(f"up must be one of {format_choices(UP_AXES)}; got {up!r}")
    return axis


def to_z_up(positions: np.ndarray, up: str) -> np.ndarray:
    """Positions (..., 3) of a file whose up axis is `up`, in the Z-up convention.

    Y up: (x, y, z) -> (x, -z, y) (a +90 deg turn about X). X up: (x, y, z) -> (y, z, x).
    """
    cols, signs = _TO_Z_UP[up]
    return np.asarray(positions, dtype=float)[..., list(cols)] * np.array(signs)


def from_z_up(positions: np.ndarray, up: str) -> np.ndarray:
    """The inverse of `to_z_up`: Z-up positions (..., 3) expressed with `up` as the up axis."""
    cols, signs = _TO_Z_UP[up]
    out = np.empty_like(np.asarray(positions, dtype=float))
    out[..., list(cols)] = np.asarray(positions, dtype=float) * np.array(signs)
    return out


def detect_up_axis(positions_m: np.ndarray, groups: Sequence[str] | None = None,
                   hint: str | None = None) -> tuple[str, str]:
    """Infer which file axis points up from the markers of a (mostly) upright subject.

    The main cue is the median per-frame extent of the body along each axis: a standing or
    walking person is taller than wide or deep. It is measured on the largest subject (the
    group with most markers; `groups` holds each marker's subject prefix), so a second actor
    beside the first or a prop does not widen it. When the tallest axis does not beat the next
    by `UP_SPREAD_RATIO` (lying, rolling, lower-body-only sets), the file's hint decides (C3D's
    POINT:Y_SCREEN; TRC's OpenSim convention, Y), else the axis on which the lowest markers sit
    near zero (a lab floor at the origin), else the tallest axis.

    Args:
        positions_m: (T, M, 3) positions [m] in the file's axes, NaN where occluded.
        groups: optional subject label per marker (M,).
        hint: optional axis ("x", "y" or "z") the file suggests.

    Returns:
        (axis, how): the up axis and which cue decided it ("marker spread", "file hint",
        "floor level", "marker spread (weak)", or "default" when no frame has 3 markers seen).
    """
    pos = np.asarray(positions_m, dtype=float)
    n_markers = pos.shape[1] if pos.ndim == 3 else 0
    labels = list(groups) if groups is not None else [""] * n_markers
    members: dict[str, list[int]] = {}
    for i, g in enumerate(labels):
        members.setdefault(g, []).append(i)
    spread = None
    for idx in sorted(members.values(), key=len, reverse=True):
        spread = _median_extent(pos[:, idx])
        if spread is not None:
            break
    if spread is None:
        return (hint or "z"), "default"
    order = np.argsort(spread)[::-1]
    best, second = int(order[0]), int(order[1])
    if spread[best] >= UP_SPREAD_RATIO * spread[second]:
        return UP_AXES[best], "marker spread"
    if hint in UP_AXES:
        return str(hint), "file hint"
    with np.errstate(all="ignore"):
        low = np.nanpercentile(pos.reshape(-1, 3), 1.0, axis=0)
    floor = [a for a in range(3) if abs(low[a]) <= FLOOR_NEAR_ZERO_M]
    if floor:
        return UP_AXES[max(floor, key=lambda a: spread[a])], "floor level"
    return UP_AXES[best], "marker spread (weak)"


def _median_extent(pos: np.ndarray) -> np.ndarray | None:
    """Median over frames of the (max - min) marker coordinate per axis, (3,) or None.

    Only frames that see at least 3 markers and half as many as the best frame count.
    """
    if pos.shape[1] < 3:
        return None
    counts = (~np.isnan(pos).any(axis=2)).sum(axis=1)
    need = max(3, math.ceil(0.5 * counts.max(initial=0)))
    frames = counts >= need
    if not frames.any():
        return None
    p = pos[frames]
    extent = np.nanmax(p, axis=1) - np.nanmin(p, axis=1)
    return np.median(extent, axis=0)


# --- labels -----------------------------------------------------------------------------------

def _tidy_labels(labels: Sequence[str], where: str) -> tuple[list[int], list[str], list[str],
                                                              dict[str, int]]:
    """Apply the label rules of the module docstring.

    Returns the kept columns, their names, their subject prefixes, and counts of what changed.
    """
    kept: list[int] = []
    trimmed: list[str] = []
    prefixes: list[str] = []
    unlabelled: list[str] = []
    placeholders: list[str] = []
    for i, raw in enumerate(labels):
        label = str(raw).strip()
        prefix, _, short = label.rpartition(":")
        if _UNLABELLED.match(short):
            unlabelled.append(label)
            continue
        if not short:
            short = f"POINT_{i:02d}"
            placeholders.append(short)
        kept.append(i)
        trimmed.append(short)
        prefixes.append(prefix)
    if unlabelled:
        log.info("%s: dropped %d unlabelled points: %s", where, len(unlabelled),
                 ", ".join(unlabelled))
    if placeholders:
        log.info("%s: %d points have an empty label; named %s", where, len(placeholders),
                 ", ".join(placeholders))

    # Prefixes whose trimmed names collide with another subject's keep their prefixes.
    owners: dict[str, set[str]] = {}
    for short, prefix in zip(trimmed, prefixes, strict=True):
        owners.setdefault(short, set()).add(prefix)
    clashing = {p for ps in owners.values() if len(ps) > 1 for p in ps if p}
    names = [f"{p}:{s}" if p in clashing else s for s, p in zip(trimmed, prefixes, strict=True)]
    if clashing:
        log.info("%s: subjects %s share marker names; their markers keep the subject prefix",
                 where, sorted(clashing))
    n_trimmed = sum(1 for p in prefixes if p and p not in clashing)

    seen: set[str] = set()
    renamed: list[str] = []
    taken = set(names)
    for k, name in enumerate(names):
        if name in seen:
            n = 2
            while f"{name}_{n}" in taken:
                n += 1
            names[k] = f"{name}_{n}"
            taken.add(names[k])
            renamed.append(f"{name} -> {names[k]}")
        seen.add(names[k])
    if renamed:
        log.info("%s: repeated labels renamed: %s", where, ", ".join(renamed))
    counts = {"unlabelled_dropped": len(unlabelled), "empty_labels_named": len(placeholders),
              "prefixes_trimmed": n_trimmed, "duplicate_labels_renamed": len(renamed)}
    return kept, names, prefixes, counts


def _merge_fragments(names: list[str], positions: np.ndarray, where: str
                     ) -> tuple[list[str], np.ndarray, list[str]]:
    """Fold `NAME-k` fragment tracks into `NAME` (see the module docstring)."""
    merged: list[str] = []
    drop: list[int] = []
    index = {n: i for i, n in enumerate(names)}
    for j, name in enumerate(names):
        m = _FRAGMENT.match(name)
        if not m or m.group(1) not in index:
            continue
        i = index[m.group(1)]
        a, b = positions[:, i], positions[:, j]
        seen_a = ~np.isnan(a).any(axis=1)
        seen_b = ~np.isnan(b).any(axis=1)
        both = seen_a & seen_b
        if both.any() and np.median(np.linalg.norm(a[both] - b[both], axis=1)) > FRAGMENT_MATCH_M:
            continue
        fill = seen_b & ~seen_a
        positions[fill, i] = b[fill]
        drop.append(j)
        merged.append(name)
    if merged:
        log.info("%s: merged fragment tracks into their markers: %s", where, ", ".join(merged))
        keep = [k for k in range(len(names)) if k not in drop]
        return [names[k] for k in keep], positions[:, keep], merged
    return names, positions, merged


def assemble_trial(path: str | Path, labels: Sequence[str], positions: np.ndarray,
                   rate_hz: float, *, file_units: str | None, units: str | None,
                   up: str | None, up_in_file: str | None = None, up_hint: str | None = None,
                   metadata: Mapping[str, Any] | None = None) -> MarkerTrial:
    """Build a Z-up, metre `MarkerTrial` from a reader's raw labels and positions.

    Args:
        path: the file (for messages and `source`).
        labels: (M,) labels as stored in the file.
        positions: (T, M, 3) positions in the file's unit and axes; NaN where occluded.
            Samples at exactly (0, 0, 0) also count as occluded.
        rate_hz: sample rate [Hz].
        file_units: the unit string the file states (None or blank if it states none).
        units: the caller's override of the file's unit (already checked), or None.
        up: the caller's up axis (already checked), or None to use the file's or detect.
        up_in_file: the up axis the file records explicitly (our own writers), or None.
        up_hint: an axis the file suggests, used only when the data do not decide.
        metadata: reader facts to add (reader, first_frame, ...).

    Raises:
        FileFormatError: the file states no unit (and none was given) or an unknown one, its
            rate is not positive, or it has no labelled marker.
    """
    where = str(path)
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise FileFormatError(f"{where}: the sample rate must be > 0 Hz; the file says {rate_hz}")
    stated = (file_units or "").strip()
    if units is not None:
        unit = units
    elif not stated:
        raise FileFormatError(
            f"{where}: the file does not state its length unit; pass it with --units mm|m "
            f"(or units='mm'|'cm'|'m'|'in' when reading in Python)")
    else:
        found = parse_length_unit(stated)
        if found is None:
            raise FileFormatError(
                f"{where}: unknown length unit {stated!r}; valid: "
                f"{format_choices(LENGTH_UNITS_M)} (also spelled out, e.g. 'meters'); "
                "pass --units to override")
        unit = found

    kept, names, prefixes, counts = _tidy_labels(labels, where)
    if not kept:
        raise FileFormatError(
            f"{where}: holds no labelled markers ({len(labels)} points, "
            f"{counts['unlabelled_dropped']} of them unlabelled)")
    pos = np.array(np.asarray(positions, dtype=float)[:, kept], dtype=float)
    with np.errstate(invalid="ignore"):
        pos[(pos == 0.0).all(axis=2)] = np.nan
    pos *= LENGTH_UNITS_M[unit]

    if up is not None:
        axis, how = up, "argument"
    elif up_in_file is not None:
        axis, how = up_in_file, "file tag"
    else:
        axis, how = detect_up_axis(pos, prefixes, up_hint)
        if how in ("marker spread (weak)", "default"):
            log.warning("%s: up axis unclear (taken as %s from %s); pass --up x|y|z if wrong",
                        where, axis.upper(), how)
    pos = to_z_up(pos, axis)
    names, pos, merged = _merge_fragments(names, pos, where)

    meta: dict[str, Any] = dict(metadata or {})
    meta.update({
        "units_in_file": stated,
        "units_used": unit,
        "up_axis_in_file": axis,
        "up_axis_detected": up is None,
        "up_axis_source": how,
        **counts,
        "fragments_merged": len(merged),
    })
    return MarkerTrial(tuple(names), pos, float(rate_hz), where, meta)
