"""OpenSim motion files (.mot) of joint angles: write and read.

Layout (what OpenSim's Storage reads; tab-separated table)::

    <name>
    version=1
    nRows=<T>
    nColumns=<K + 1>
    inDegrees=yes
    endheader
    time  <angle 1>  <angle 2> ...
    0.00000000  12.34567890  nan ...

Values are written with 8 decimals (OpenSim's own precision), a missing value as `nan`.
`write_mot` writes atomically: a temporary file in the target's folder, then `os.replace`, so
a failure leaves neither a partial file nor a changed old one.

`read_mot` reads such files back (header keys other than nRows/nColumns/inDegrees are ignored;
tabs or, when a line has none, runs of blanks separate cells). It raises `FileFormatError`
naming the file and line for a missing `endheader`, a table without a `time` column, a row
with the wrong number of cells, a value that is not a number, or a count that disagrees with
nRows/nColumns. It reads tables in degrees only (`inDegrees=no` is refused).
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from pathlib import Path

import numpy as np

from mocap.angles import JointAngles
from mocap.errors import ConfigError, FileFormatError

__all__ = ["read_mot", "write_mot"]

_DECIMALS = 8  # printed precision of time and values: 0.5e-8 s and 0.5e-8 deg
_BAD_NAME = re.compile(r"[\t\r\n]")


def write_mot(path: str | Path, angles: JointAngles, rate_hz: float, *,
              name: str | None = None) -> None:
    """Write joint angles as an OpenSim .mot table (time from 0 at `rate_hz`).

    Args:
        path: the .mot file to write (replaced if it exists; its folder must exist).
        angles: the angles [deg]; column names must have no tabs, line breaks or blanks only.
        rate_hz: frame rate [Hz]: row t is at time t / rate_hz [s].
        name: the header's first line; default the file name without its suffix.

    Raises:
        ConfigError: rate_hz is not a positive number.
        FileFormatError: a name cannot be written, or the file cannot be written (nothing
            is left behind).
    """
    path = Path(path)
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"{path}: rate_hz must be a positive number; got {rate_hz!r}")
    title = path.stem if name is None else name
    bad = [n for n in (title, *angles.names) if _BAD_NAME.search(n) or not n.strip()]
    if bad:
        raise FileFormatError(f"{path}: names with tabs, line breaks or only blanks cannot be "
                              f"written to a .mot file: {bad}")
    if "time" in (n.lower() for n in angles.names):
        raise FileFormatError(f"{path}: an angle column may not be called 'time'")
    n_rows, n_cols = angles.degrees.shape
    lines = [title, "version=1", f"nRows={n_rows}", f"nColumns={n_cols + 1}", "inDegrees=yes",
             "endheader", "\t".join(("time", *angles.names))]
    # One `%` per row: the same text as formatting each cell (`%.8f` writes nan as "nan").
    row = "\t".join([f"%.{_DECIMALS}f"] * (n_cols + 1))
    table = np.column_stack([np.arange(n_rows) / rate_hz,
                             np.asarray(angles.degrees, dtype=float).reshape(n_rows, n_cols)])
    lines.extend(row % tuple(values) for values in table.tolist())
    text = "\n".join(lines) + "\n"
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise FileFormatError(f"{path}: cannot write: {exc.strerror or exc}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _cells(line: str) -> list[str]:
    text = line.rstrip("\r\n")
    cells = text.split("\t") if "\t" in text else text.split()
    return [c.strip() for c in cells]


def _header_int(path: Path, header: dict[str, tuple[int, str]], key: str) -> int | None:
    if key not in header:
        return None
    line_no, value = header[key]
    try:
        return int(value)
    except ValueError:
        raise FileFormatError(f"{path}: line {line_no}: {key} must be an integer; "
                              f"got {value!r}") from None


def read_mot(path: str | Path) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """Read a .mot table of angles.

    Args:
        path: the .mot (or .sto) file.

    Returns:
        (names, time_s, values): the column names after `time`, (T,) times [s] and (T, K)
        values [deg] (NaN where the file says `nan`).

    Raises:
        FileFormatError: the file cannot be read or is malformed (names the file and line).
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
        raise FileFormatError(f"{path}: cannot read: {reason}") from None
    header: dict[str, tuple[int, str]] = {}
    end = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        if stripped.lower() == "endheader":
            end = i
            break
        key, sep, value = stripped.partition("=")
        if sep:
            header[key.strip()] = (i + 1, value.strip())
    if end is None:
        raise FileFormatError(f"{path}: no 'endheader' line in its {len(lines)} lines; "
                              "not a .mot file")
    degrees = header.get("inDegrees", (0, "yes"))
    if degrees[1].lower() != "yes":
        raise FileFormatError(f"{path}: line {degrees[0]}: inDegrees={degrees[1]}; only "
                              "tables of angles in degrees are read")
    rows = [(i + 1, line) for i, line in enumerate(lines[end + 1:], start=end + 1)
            if line.strip()]
    if not rows:
        raise FileFormatError(f"{path}: line {end + 1}: no column labels after endheader")
    label_line, label_text = rows[0]
    labels = _cells(label_text)
    if not labels or labels[0].lower() != "time":
        raise FileFormatError(f"{path}: line {label_line}: the first column must be 'time'; "
                              f"got {labels[:1]}")
    if any(not c for c in labels):
        raise FileFormatError(f"{path}: line {label_line}: empty column label")
    values = np.empty((len(rows) - 1, len(labels)))
    for r, (line_no, text) in enumerate(rows[1:]):
        cells = _cells(text)
        if len(cells) != len(labels):
            raise FileFormatError(f"{path}: line {line_no}: {len(cells)} values, expected "
                                  f"{len(labels)} (time and {len(labels) - 1} columns)")
        for c, cell in enumerate(cells):
            try:
                values[r, c] = float(cell)
            except ValueError:
                raise FileFormatError(f"{path}: line {line_no}: column {labels[c]!r}: "
                                      f"{cell!r} is not a number") from None
    n_rows = _header_int(path, header, "nRows")
    if n_rows is not None and n_rows != values.shape[0]:
        raise FileFormatError(f"{path}: line {header['nRows'][0]}: nRows={n_rows} but the "
                              f"table has {values.shape[0]} rows")
    n_cols = _header_int(path, header, "nColumns")
    if n_cols is not None and n_cols != len(labels):
        raise FileFormatError(f"{path}: line {header['nColumns'][0]}: nColumns={n_cols} but "
                              f"line {label_line} has {len(labels)} labels")
    return tuple(labels[1:]), values[:, 0].copy(), values[:, 1:].copy()
