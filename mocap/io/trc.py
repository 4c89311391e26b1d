"""TRC marker files (OpenSim's tab-separated text format): read and write.

Layout (tab-separated; what OpenSim's TRCFileAdapter reads and writes)::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  ...
    <the eight values>                          (the last key is OrigNumFrames)
    Frame#  Time  M1  <tab><tab>M2 ...          (each marker name, then two empty cells)
    <tab><tab>X1  Y1  Z1  X2  Y2  Z2 ...
    <blank line, optional>
    1  0.000  x  y  z  x  y  z ...              (a missing sample is three empty cells)

Reading. Units come from the Units value (or the `units=` argument). A marker with any empty or
"nan" coordinate in a row is missing in that row, as in OpenSim. Rows shorter than the header
promises (exporters drop trailing empty cells) are padded with missing samples; longer rows,
unparsable numbers and header mismatches raise `FileFormatError` naming the file and line.
Labels go through the same rules as C3D labels (`mocap.io._trial_rules`).

Up axis. OpenSim files are Y up by convention, but TRC has no field for it. `write_trc` writes
Marionette's Z-up coordinates unchanged and records the axis as an extra token `UpAxis=Z` on the
first line (OpenSim reads only that line's first token, so the file still opens there; it shows
Z as up, i.e. the subject lying on its back in OpenSim's Y-up view). `read_trc` trusts that
token; without it the axis is inferred (`mocap.io._trial_rules.detect_up_axis`) with Y as the hint
when the body's shape does not decide, or is given with `up=`.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import ConfigError, FileFormatError, format_choices
from mocap.io._trial_rules import (
    LENGTH_UNITS_M,
    UP_AXES,
    assemble_trial,
    check_units_argument,
    check_up_argument,
)
from mocap.markers import MarkerTrial

__all__ = ["TRC_KEYS", "read_trc", "write_trc"]

TRC_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
            "OrigDataStartFrame", "OrigNumFrames")
_UP_TOKEN = re.compile(r"^UpAxis=([XYZxyz])$")
_MISSING = {"", "nan", "-nan", "NaN", "NAN"}


def _fields(line: str) -> list[str]:
    """Tab-separated cells of a line (without its line ending)."""
    return line.rstrip("\r\n").split("\t")


def _nonempty(line: str) -> list[str]:
    cells = [c.strip() for c in _fields(line)]
    cells = [c for c in cells if c]
    if len(cells) <= 1:  # some writers separate header cells with spaces
        cells = line.split()
    return cells


def read_trc(path: str | Path, *, units: str | None = None, up: str | None = None
             ) -> MarkerTrial:
    """Read a TRC file as a Z-up trial in metres.

    Args:
        path: the .trc file.
        units: the file's length unit ("mm", "cm", "m", "in") to use instead of its Units.
        up: the file's up axis ("x", "y" or "z"); None uses the file's UpAxis token or infers it.

    Returns:
        The trial; metadata: `units_in_file`, `units_used`, `up_axis_in_file`,
        `up_axis_detected`, `up_axis_source`, `first_frame` (the first Frame# value),
        `reader` ("trc"), and the label counts of `mocap.io._trial_rules.assemble_trial`.

    Raises:
        FileFormatError: the file is missing or malformed (the message names the line).
        ConfigError: invalid `units` or `up`.
    """
    units = check_units_argument(units)
    up = check_up_argument(up)
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FileFormatError(f"{path}: is a directory, not a TRC file") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    lines = text.splitlines()

    def fail(line_no: int, what: str) -> FileFormatError:
        return FileFormatError(f"{path}, line {line_no}: {what}")

    if not lines or not lines[0].strip():
        raise FileFormatError(f"{path}: the file is empty")
    first = _nonempty(lines[0])
    if first[0] != "PathFileType":
        raise fail(1, f"a TRC file starts with 'PathFileType'; found {lines[0][:40]!r}")
    if len(lines) < 5:
        raise fail(len(lines), f"the header needs 5 lines; the file has {len(lines)}")
    tag = next((m.group(1).lower() for t in first if (m := _UP_TOKEN.match(t))), None)

    keys, values = _nonempty(lines[1]), _nonempty(lines[2])
    if len(keys) != len(values):
        raise fail(3, f"{len(values)} header values for {len(keys)} keys on line 2")
    header = dict(zip(keys, values, strict=True))
    for key in ("DataRate", "NumMarkers"):
        if key not in header:
            raise fail(2, f"missing header key {key!r}; expected keys: {' '.join(TRC_KEYS)}")
    try:
        rate_hz = float(header["DataRate"])
    except ValueError:
        raise fail(3, f"DataRate must be a number; got {header['DataRate']!r}") from None
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise fail(3, f"DataRate must be > 0 Hz; got {header['DataRate']!r}")
    try:
        n_markers = int(header["NumMarkers"])
    except ValueError:
        raise fail(3, f"NumMarkers must be an integer; got {header['NumMarkers']!r}") from None

    columns = _nonempty(lines[3])
    if columns[:2] != ["Frame#", "Time"]:
        raise fail(4, f"the column line starts with 'Frame#' and 'Time'; found {columns[:2]}")
    labels = columns[2:]
    if len(labels) != n_markers:
        raise fail(4, f"{len(labels)} marker names but NumMarkers is {n_markers}")
    components = _nonempty(lines[4])
    if len(components) != 3 * n_markers:
        raise fail(5, f"{len(components)} coordinate labels (X1 Y1 Z1 ...) for "
                      f"{n_markers} markers; expected {3 * n_markers}")

    width = 2 + 3 * n_markers
    rows: list[list[float]] = []
    frame_numbers: list[str] = []
    for k in range(5, len(lines)):
        line = lines[k]
        if not line.strip():
            continue
        cells = [c.strip() for c in _fields(line)]
        while len(cells) > width and cells[-1] == "":
            cells.pop()
        if len(cells) > width:
            raise fail(k + 1, f"{len(cells)} cells; Frame#, Time and {n_markers} markers x 3 "
                              f"make {width}")
        cells += [""] * (width - len(cells))
        values_row = []
        for c, cell in enumerate(cells[2:]):
            if cell in _MISSING:
                values_row.append(math.nan)
                continue
            try:
                values_row.append(float(cell))
            except ValueError:
                marker = labels[c // 3]
                raise fail(k + 1, f"{'XYZ'[c % 3]} of marker {marker!r} is not a number: "
                                  f"{cell[:20]!r}") from None
        rows.append(values_row)
        frame_numbers.append(cells[0])
    if not rows:
        raise fail(len(lines), "no data rows after the header")
    positions = np.array(rows, dtype=float).reshape(len(rows), n_markers, 3)
    # A marker with any missing coordinate is missing in that frame (OpenSim's rule).
    positions[np.isnan(positions).any(axis=2)] = np.nan
    if not np.isfinite(positions[~np.isnan(positions)]).all():
        raise FileFormatError(f"{path}: holds infinite coordinates")

    meta: dict[str, Any] = {"reader": "trc"}
    try:
        meta["first_frame"] = int(float(frame_numbers[0]))
    except ValueError:
        pass
    expected = header.get("NumFrames")
    if expected is not None and expected.isdigit() and int(expected) != len(rows):
        meta["frames_in_header"] = int(expected)
    return assemble_trial(path, labels, positions, rate_hz, file_units=header.get("Units"),
                          units=units, up=up, up_in_file=tag if tag in UP_AXES else None,
                          up_hint="y", metadata=meta)


def write_trc(path: str | Path, trial: MarkerTrial, *, units: str = "mm") -> None:
    """Write a trial as a TRC file (Z-up coordinates, `UpAxis=Z` token; see module docstring).

    Args:
        path: the .trc file to write (replaced if it exists).
        trial: the trial; marker names must not contain tabs or line breaks.
        units: length unit of the file: "mm" (default), "cm", "m" or "in".

    Raises:
        ConfigError: unknown units.
        FileFormatError: a marker name cannot be written, or the file cannot be written.
    """
    path = Path(path)
    unit = check_units_argument(units)
    if unit is None:
        raise ConfigError(f"units must be one of {format_choices(LENGTH_UNITS_M)}; got None")
    bad = [n for n in trial.names if re.search(r"[\t\r\n]", n) or not n.strip()]
    if bad:
        raise FileFormatError(f"{path}: marker names with tabs, line breaks or only blanks "
                              f"cannot be written to TRC: {bad}")
    scale = 1.0 / LENGTH_UNITS_M[unit]
    rate = f"{trial.rate_hz:.12g}"
    start = trial.metadata.get("first_frame", 1)
    start = start if isinstance(start, int) else 1
    out = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}\tUpAxis=Z",
        "\t".join(TRC_KEYS),
        "\t".join([rate, rate, str(trial.n_frames), str(trial.n_markers), unit, rate,
                   str(start), str(trial.n_frames)]),
        "Frame#\tTime\t" + "".join(f"{n}\t\t\t" for n in trial.names),
        "\t\t" + "".join(f"X{i}\tY{i}\tZ{i}\t" for i in range(1, trial.n_markers + 1)),
        "",
    ]
    pos = np.asarray(trial.positions_m, dtype=float) * scale
    for t in range(trial.n_frames):
        cells = [str(start + t), f"{t / trial.rate_hz:.12g}"]
        for m in range(trial.n_markers):
            p = pos[t, m]
            cells += ["", "", ""] if np.isnan(p).any() else [f"{v:.10g}" for v in p]
        out.append("\t".join(cells) + "\t")
    try:
        path.write_text("\n".join(out) + "\n", encoding="utf-8")
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot write: {exc.strerror or exc}") from None
