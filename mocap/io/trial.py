"""Marker-file trials: `read_trial` chooses the reader by the file's suffix, and the trial
summary printed by `marionette inspect`.

The reading rules every reader shares (units, occlusion, labels, up axis; see
`mocap.io._trial_rules`) are re-exported here, so `mocap.io.trial` stays the one place to
import them from outside `mocap.io`. The readers (`mocap.io.c3d`, `mocap.io.trc`) import the
rules module itself, never this one.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import FileFormatError, format_choices
from mocap.io._trial_rules import (
    FRAGMENT_MATCH_M,
    LENGTH_UNITS_M,
    UP_AXES,
    assemble_trial,
    check_units_argument,
    check_up_argument,
    detect_up_axis,
    from_z_up,
    parse_length_unit,
    to_z_up,
)
from mocap.io.c3d import read_c3d
from mocap.io.trc import read_trc
from mocap.markers import MarkerTrial

__all__ = [
    "FRAGMENT_MATCH_M",
    "LENGTH_UNITS_M",
    "SUPPORTED_SUFFIXES",
    "UP_AXES",
    "assemble_trial",
    "check_units_argument",
    "check_up_argument",
    "detect_up_axis",
    "format_summary",
    "from_z_up",
    "parse_length_unit",
    "read_trial",
    "summarize_trial",
    "to_z_up",
]

SUPPORTED_SUFFIXES = (".c3d", ".trc")


# --- dispatch ---------------------------------------------------------------------------------

def read_trial(path: str | Path, *, units: str | None = None, up: str | None = None
               ) -> MarkerTrial:
    """Read a marker file by its suffix: .c3d (any case) or .trc.

    Args:
        path: the file.
        units: override of the file's length unit ("mm", "cm", "m", "in"); required when the
            file states none.
        up: the file's up axis ("x", "y" or "z") if it should not be inferred.

    Raises:
        FileFormatError: unknown suffix, or the file cannot be read (see the readers).
        ConfigError: invalid `units` or `up`.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".c3d":
        return read_c3d(p, units=units, up=up)
    if suffix == ".trc":
        return read_trc(p, units=units, up=up)
    raise FileFormatError(
        f"{p}: unsupported marker file type {p.suffix or '(no suffix)'!r}; supported: "
        f"{format_choices(SUPPORTED_SUFFIXES)}")


# --- summary ----------------------------------------------------------------------------------

def _gaps(visible: np.ndarray) -> list[int]:
    """Lengths [frames] of the runs of False in a (T,) bool array."""
    hidden = np.concatenate([[False], ~visible, [False]]).astype(np.int8)
    edges = np.diff(hidden)
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return (stops - starts).tolist()


def summarize_trial(trial: MarkerTrial) -> dict[str, Any]:
    """A JSON-able summary of a trial: sizes, file conventions, and per-marker visibility.

    Returns:
        {"source", "frames", "rate_hz", "duration_s", "n_markers", "units_in_file",
        "units_used", "up_axis_in_file", "up_axis_detected", "up_axis_source", "reader",
        "first_frame", "visible_fraction" (all samples), "missing_samples" (marker-frames
        not seen), "markers": [{"name",
        "visible_fraction", "gaps", "longest_gap_frames", "longest_gap_s"}, ...]} in the
        trial's marker order. A gap is a run of consecutive frames where the marker is not
        seen.
    """
    meta = trial.metadata
    visible = trial.visible()
    markers = []
    for k, name in enumerate(trial.names):
        runs = _gaps(visible[:, k])
        longest = max(runs, default=0)
        markers.append({
            "name": name,
            "visible_fraction": float(visible[:, k].mean()) if trial.n_frames else 0.0,
            "gaps": len(runs),
            "longest_gap_frames": int(longest),
            "longest_gap_s": float(longest / trial.rate_hz),
        })

    def plain(value: Any) -> Any:
        return value if isinstance(value, str | int | float | bool) or value is None else str(value)

    return {
        "source": trial.source,
        "frames": trial.n_frames,
        "rate_hz": trial.rate_hz,
        "duration_s": trial.duration_s,
        "n_markers": trial.n_markers,
        "units_in_file": plain(meta.get("units_in_file")),
        "units_used": plain(meta.get("units_used")),
        "up_axis_in_file": plain(meta.get("up_axis_in_file")),
        "up_axis_detected": plain(meta.get("up_axis_detected")),
        "up_axis_source": plain(meta.get("up_axis_source")),
        "reader": plain(meta.get("reader")),
        "first_frame": plain(meta.get("first_frame")),
        "visible_fraction": float(visible.mean()) if visible.size else 0.0,
        "missing_samples": int((~visible).sum()),
        "markers": markers,
    }


def _read_as(unit: Any) -> str:
    return f", read as {unit}, converted to metres" if unit else ""


def format_summary(summary: Mapping[str, Any]) -> str:
    """A text report of `summarize_trial`'s dict: a header block and one row per marker."""
    up = summary.get("up_axis_in_file")
    how = summary.get("up_axis_source")
    up_text = f"{str(up).upper()} ({how})" if up is not None else "?"
    if up is not None and not summary.get("up_axis_detected", True):
        up_text = f"{str(up).upper()} (given)"
    lines = [
        f"file:      {summary.get('source', '')}",
        f"frames:    {summary['frames']} at {summary['rate_hz']:g} Hz "
        f"({summary['duration_s']:.2f} s)",
        f"markers:   {summary['n_markers']}, {100.0 * summary['visible_fraction']:.2f}% of "
        f"samples seen ({summary.get('missing_samples', '?')} missing)",
        f"units:     {summary.get('units_in_file') or '(none stated)'} in the file"
        f"{_read_as(summary.get('units_used'))}",
        f"up axis:   {up_text} in the file (read as Z up)",
    ]
    if summary.get("reader") is not None:
        first = summary.get("first_frame")
        lines.append(f"reader:    {summary['reader']}"
                     + (f", first frame {first}" if first is not None else ""))
    rows = summary.get("markers", [])
    if rows:
        width = max(6, *(len(r["name"]) for r in rows))
        lines.append("")
        lines.append(f"{'marker':<{width}}  {'seen %':>6}  {'gaps':>4}  "
                     f"{'longest gap':>18}")
        for r in rows:
            longest = (f"{r['longest_gap_frames']} fr / {r['longest_gap_s']:.2f} s"
                       if r["gaps"] else "-")
            lines.append(f"{r['name']:<{width}}  {100.0 * r['visible_fraction']:6.1f}  "
                         f"{r['gaps']:>4}  {longest:>18}")
    return "\n".join(lines)
