"""C3D marker files: read any of the common flavours into a `MarkerTrial`, write our own.

Reading takes three steps:

1. `_scan` reads the 512-byte header and walks the parameter section in pure Python, checking
   every record against the section's bounds, and checks that the file holds as many bytes as
   its header's frames need. A file that fails is reported as a `FileFormatError` naming what
   is wrong. This runs first because ezc3d (C++, 1.7) loops for a long time or forever on some
   corrupt parameter sections, crashes the process (segfault) on others that are well formed
   but lack what it indexes (found by fuzzing; `_ezc3d_can_read` lists the checks), and reads
   a truncated data section without a word, returning fewer frames. A data section that ends
   inside a frame is an error; one that ends on a frame boundary before the header's last
   frame is read as far as it goes, with a warning and `frames_in_header` in the metadata
   (ezc3d's own Optotrak sample is such a file).
2. The point data are read with ezc3d; files it refuses (SGI/MIPS byte order, files whose
   ANALOG:OFFSET is stored as a float, ...) or that `_scan` finds unsafe for it are read with
   the pure-Python `c3d` package.
3. `mocap.io._trial_rules.assemble_trial` applies the shared rules: units (POINT:UNITS, or the
   `units=` argument), occlusion (negative residual, NaN or exactly (0, 0, 0)), label tidying
   (prefixes, `*N` points, empty and repeated labels, `NAME-k` fragments) and the up axis.

Parameters (labels, units, rates) always come from `_scan`'s own parse, so both readers see
the same labels; LABELS2, LABELS3, ... continue LABELS for files with more than 255 points.
Points that POINT:ANGLES, FORCES, MOMENTS, POWERS, SCALARS or REACTIONS name (model outputs
that Vicon stores as points: degrees, newtons, watts) are not markers and are dropped, and so
are those POINT:MODELED_MARKERS names (a model's joint centres) and a model's segment axes
(`segment_axis_points`: Plug-in Gait's `PELO`/`PELA`/`PELL`/`PELP`, ...) unless
`model_outputs=True`.

Up axis. POINT:Y_SCREEN (the axis the default view shows as up) is only a hint: files get it
wrong (ART files say +Y for Z-up data, Phoenix files +Z for X-up data); see
`mocap.io._trial_rules.detect_up_axis`. `write_c3d` records the axis in a MARIONETTE:UP_AXIS
parameter, which `read_c3d` trusts.

Metadata of a read trial: `units_in_file`, `units_used`, `up_axis_in_file`,
`up_axis_detected` (False only when `up=` was given), `up_axis_source`, `first_frame` (the
header's first frame number, 1-based as stored), `reader` ("ezc3d" or "c3d"), `processor`
("intel", "dec" or "mips"), `analog_rate_hz` (when the file has analog channels),
`non_marker_points_dropped`, `subject` (the subject measurements of Vicon's PROCESSING group
that a model reads: leg lengths, knee/ankle/elbow/wrist widths, shoulder offsets, inter-ASIS
distance, height [m] and body mass [kg], when the file has them) and the label counts of
`assemble_trial`
(`unlabelled_dropped`, ...).
"""

from __future__ import annotations

import logging
import math
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import FileFormatError
from mocap.io._trial_rules import (
    LENGTH_UNITS_M,
    UP_AXES,
    assemble_trial,
    check_units_argument,
    check_up_argument,
    parse_length_unit,
)
from mocap.markers import SUBJECT_LENGTHS, SUBJECT_MASSES, MarkerTrial

__all__ = ["read_c3d", "write_c3d"]

log = logging.getLogger(__name__)

HEADER_BYTES = 512
BLOCK_BYTES = 512
C3D_KEY = 0x50
_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_TYPE_BYTES = {-1: 1, 1: 1, 2: 2, 4: 4}
_NON_MARKER_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")
# Subject measurements that Vicon Nexus stores in the PROCESSING group (millimetres, the mass
# in kilograms), read into metadata["subject"] in metres. Only these inputs of a model are
# read, never its results (joint centres, angles, calibrated offsets stored beside them).
SUBJECT_LENGTHS_MM = SUBJECT_LENGTHS
SUBJECT_MASSES_KG = SUBJECT_MASSES
_MAX_DIMS = 7  # the C3D limit on a parameter's dimensions


@dataclass(frozen=True)
class _Param:
    """One parameter record: its C3D type (-1 char, 1 byte, 2 int16, 4 float), dims, bytes."""

    type: int
    dims: tuple[int, ...]
    raw: bytes


@dataclass(frozen=True)
class _Layout:
    """What `_scan` learnt from a file's header and parameter section."""

    processor: str
    params: dict[str, _Param]
    n_points: int
    n_frames: int
    frames_in_header: int
    first_frame: int
    is_float: bool
    header_rate_hz: float
    # False for files ezc3d mishandles (found by fuzzing): a record with group id 0, a last
    # record whose offset points past the section, a character parameter without dimensions,
    # a group defined twice or never, or parameters it reads with an unexpected type or size
    # (see `_ezc3d_can_read`).
    ezc3d_safe: bool

    def strings(self, key: str) -> list[str]:
        p = self.params.get(key)
        if p is None or p.type != -1:
            return []
        if len(p.dims) <= 1:
            return [_decode(p.raw)]
        width = p.dims[0]
        return [_decode(p.raw[k:k + width]) for k in range(0, len(p.raw), width)] if width else []

    def numbers(self, key: str) -> np.ndarray:
        p = self.params.get(key)
        if p is None or p.type == -1:
            return np.zeros(0)
        if p.type == 1:
            return np.frombuffer(p.raw, dtype=np.int8).astype(float)
        if p.type == 2:
            return np.frombuffer(p.raw, dtype=">i2" if self.processor == "mips" else "<i2"
                                 ).astype(float)
        return _floats(p.raw, self.processor)


def _decode(raw: bytes) -> str:
    return raw.decode("latin-1").replace("\x00", " ").strip()


def _floats(raw: bytes, processor: str) -> np.ndarray:
    """32-bit floats in the processor's format (DEC F_floating is IEEE with swapped words, x4)."""
    n = len(raw) // 4
    if processor == "mips":
        return np.frombuffer(raw[:4 * n], dtype=">f4").astype(float)
    if processor == "intel":
        return np.frombuffer(raw[:4 * n], dtype="<f4").astype(float)
    b = np.frombuffer(raw[:4 * n], dtype=np.uint8).reshape(-1, 4)[:, [2, 3, 0, 1]]
    return np.ascontiguousarray(b).view("<f4").ravel().astype(float) / 4.0


def _header_word(header: bytes, word: int, processor: str) -> int:
    """The 1-based 16-bit header word, unsigned, in the processor's byte order."""
    return int(struct.unpack_from(">H" if processor == "mips" else "<H", header,
                                  2 * (word - 1))[0])


def _fail(path: Path, what: str) -> FileFormatError:
    return FileFormatError(f"{path}: {what}")


# --- structure check and parameter parse ------------------------------------------------------

def _scan(path: Path) -> _Layout:
    """Check a C3D file's header, parameter section and size; parse its parameters."""
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            header = f.read(HEADER_BYTES)
            start = (header[0] - 1) * BLOCK_BYTES if len(header) >= 2 and header[0] >= 2 else -1
            section = b""
            if len(header) == HEADER_BYTES and header[1] == C3D_KEY and start > 0:
                f.seek(start)
                section = f.read(4)
                if len(section) == 4 and section[3] in _PROCESSORS:
                    # Some writers (Phoenix) undercount the parameter blocks; readers walk on
                    # to the terminating record, which lies before the data section.
                    data_start = _header_word(header, 9, _PROCESSORS[section[3]])
                    blocks = max(section[2], data_start - header[0])
                    section += f.read(blocks * BLOCK_BYTES - 4)
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FileFormatError(f"{path}: is a directory, not a C3D file") from None
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise _fail(path, "the file is empty")
    if len(header) < 2 or header[1] != C3D_KEY:
        got = f"0x{header[1]:02x}" if len(header) >= 2 else "missing"
        raise _fail(path, f"not a C3D file (its second byte is {got}; a C3D file has 0x50)")
    if header[0] < 2:
        raise _fail(path, f"not a C3D file (its parameter section would start in block "
                          f"{header[0]}; it must be block 2 or later)")
    if len(header) < HEADER_BYTES:
        raise _fail(path, f"truncated in its header ({size} bytes; the header has 512)")
    if len(section) < 4:
        raise _fail(path, f"truncated: the parameter section (block {header[0]}) is missing")
    n_blocks, proc_byte = section[2], section[3]
    if proc_byte not in _PROCESSORS:
        raise _fail(path, f"unknown processor type {proc_byte} in the parameter section "
                          "(valid: 84 Intel, 85 DEC, 86 SGI/MIPS)")
    processor = _PROCESSORS[proc_byte]
    if n_blocks == 0:
        raise _fail(path, "its parameter section claims 0 blocks")
    i16 = ">H" if processor == "mips" else "<H"
    n_points = _header_word(header, 2, processor)
    n_analog = _header_word(header, 3, processor)  # analog samples (all channels) per frame
    first, last = _header_word(header, 4, processor), _header_word(header, 5, processor)
    scale = float(_floats(header[12:16], processor)[0])
    data_start = _header_word(header, 9, processor)
    rate = float(_floats(header[20:24], processor)[0])
    if data_start <= header[0]:
        raise _fail(path, f"the header puts the data section in block {data_start}, not after "
                          f"the parameter section (block {header[0]})")
    blocks = max(n_blocks, data_start - header[0])
    params, ezc3d_safe = _walk_parameters(path, section, processor,
                                          truncated=len(section) < blocks * BLOCK_BYTES)
    if n_points == 0:
        raise _fail(path, "it holds no 3D points (the header's point count is 0)")
    if last < first:
        raise _fail(path, f"it holds no frames (the header's frames run from {first} to {last})")

    used = params.get("POINT:USED")
    if used is not None and used.type == 2 and len(used.raw) >= 2:
        n_used = int(struct.unpack_from(i16, used.raw)[0])
        if n_used != n_points:
            raise _fail(path, f"the header says {n_points} points per frame but POINT:USED "
                              f"says {n_used}")
    is_float = scale < 0 if math.isfinite(scale) else False
    frame_bytes = (4 if is_float else 2) * (4 * n_points + n_analog)
    data0 = (data_start - 1) * BLOCK_BYTES
    have = max(0, size - data0) // frame_bytes
    ezc3d_safe = ezc3d_safe and _ezc3d_can_read(params, processor, n_analog)
    promised = last - first + 1
    n_frames = promised
    if have < promised:
        # A data section that stops at a frame boundary is read as far as it goes (ezc3d's
        # Optotrak sample has a header range of 1149 frames over 29 frames of data); one that
        # stops inside a frame has lost bytes.
        if have == 0 or (size - data0) % frame_bytes:
            raise _fail(path, f"truncated: it promises {promised} frames "
                              f"({data0 + promised * frame_bytes} bytes) but has {size} bytes, "
                              f"enough for {have} frames and part of the next")
        log.warning("%s: the header promises %d frames; the file holds %d whole frames, "
                    "which are read", path, promised, have)
        n_frames = have
    return _Layout(processor, params, n_points, n_frames, promised, first, is_float, rate,
                   ezc3d_safe)


def _entries(params: dict[str, _Param], key: str) -> int:
    """How many values (strings for char parameters) a parameter holds; 0 when absent."""
    p = params.get(key)
    if p is None:
        return 0
    if p.type == -1:
        return math.prod(p.dims[1:]) if len(p.dims) > 1 else 1
    return math.prod(p.dims)


# Parameters ezc3d (1.x) reads itself: their C3D type, and whether they must hold a value.
# Fuzzing showed that ezc3d crashes the process, or loops, when one of these has another type
# or no value, or when a per-channel analog parameter is shorter than ANALOG:USED.
_EZC3D_PARAMETERS: dict[str, tuple[tuple[int, ...], bool]] = {
    "POINT:USED": ((2,), True), "POINT:SCALE": ((4,), True), "POINT:RATE": ((4,), True),
    "POINT:DATA_START": ((2,), True), "POINT:FRAMES": ((2, 4), True),
    "POINT:LABELS": ((-1,), False), "POINT:DESCRIPTIONS": ((-1,), False),
    "POINT:UNITS": ((-1,), False),
    "ANALOG:USED": ((2,), True), "ANALOG:RATE": ((4,), True), "ANALOG:GEN_SCALE": ((4,), True),
    "ANALOG:BITS": ((2,), False), "ANALOG:UNITS": ((-1,), False),
    "ANALOG:FORMAT": ((-1,), False),
    "FORCE_PLATFORM:USED": ((2,), True), "FORCE_PLATFORM:TYPE": ((2,), False),
    "FORCE_PLATFORM:ZERO": ((2,), False), "FORCE_PLATFORM:CHANNEL": ((2,), False),
    "FORCE_PLATFORM:CORNERS": ((4,), False), "FORCE_PLATFORM:ORIGIN": ((4,), False),
    "FORCE_PLATFORM:CAL_MATRIX": ((4,), False),
}


def _ezc3d_can_read(params: dict[str, _Param], processor: str, n_analog: int) -> bool:
    """Whether the parameters ezc3d relies on are there, typed and sized as it expects.

    Files that fail go to the pure-Python reader (which raises Python errors instead).
    """
    if "POINT:USED" not in params:
        return False
    for key, (types, needs_value) in _EZC3D_PARAMETERS.items():
        p = params.get(key)
        if p is not None and (p.type not in types or (needs_value and _entries(params, key) < 1)):
            return False
    used = params.get("ANALOG:USED")
    channels = 0
    if used is not None and len(used.raw) >= 2:
        channels = int(struct.unpack_from(">H" if processor == "mips" else "<H", used.raw)[0])
    if n_analog and (not channels or n_analog % channels):
        return False
    if channels:
        # Per-channel parameters, read only when there are channels (files without analog data
        # store odd ones, e.g. an int16 ANALOG:SCALE). Real files lack ANALOG:UNITS or
        # POINT:DESCRIPTIONS entries and ezc3d copes.
        for name, ptype in (("LABELS", -1), ("DESCRIPTIONS", -1), ("SCALE", 4), ("OFFSET", 2)):
            p = params.get(f"ANALOG:{name}")
            if p is None or p.type != ptype or _entries(params, f"ANALOG:{name}") < channels:
                return False
    return True


def _walk_parameters(path: Path, section: bytes, processor: str, truncated: bool
                     ) -> tuple[dict[str, _Param], bool]:
    """Parse every group and parameter record, checking each lies inside the section."""
    u16 = ">H" if processor == "mips" else "<H"
    end = len(section)
    pos = 4
    group_names: dict[int, str] = {}
    raw_params: list[tuple[int, str, _Param]] = []
    ezc3d_safe = True

    def broken(what: str) -> FileFormatError:
        hint = " (the file is truncated)" if truncated else ""
        return _fail(path, f"corrupt parameter section: {what} at byte {pos} of the "
                           f"section{hint}")

    while pos + 2 <= end:
        name_len = struct.unpack_from("b", section, pos)[0]
        gid = struct.unpack_from("b", section, pos + 1)[0]
        if name_len == 0:
            break
        if gid == 0:
            # py-c3d reads this as the end of the section; ezc3d indexes group -1 with it.
            ezc3d_safe = False
            break
        off_pos = pos + 2 + abs(name_len)
        if off_pos + 2 > end:
            raise broken("a record runs past the end of the section")
        name = _decode(section[pos + 2:off_pos]).upper()
        offset = struct.unpack_from(u16, section, off_pos)[0]
        body = off_pos + 2
        if offset == 0:
            nxt, limit = None, end
        else:
            nxt = off_pos + offset
            if nxt < body:
                raise broken(f"record {name!r} points back to byte {nxt}")
            if nxt > end:
                # py-c3d takes such a record as the last; ezc3d would seek into the data.
                nxt, limit, ezc3d_safe = None, end, False
            else:
                limit = nxt
        if gid < 0:
            if body + 1 > limit or body + 1 + section[body] > limit:
                raise broken(f"group {name!r} has a description longer than its record")
            if section[body] > 127:
                ezc3d_safe = False  # ezc3d reads description lengths as signed bytes
            if -gid in group_names or gid == -128:
                ezc3d_safe = False  # a group defined twice (ezc3d renames and merges)
            group_names[-gid] = name
        else:
            if body + 2 > limit:
                raise broken(f"parameter {name!r} has no type")
            ptype = struct.unpack_from("b", section, body)[0]
            ndims = section[body + 1]
            if ptype not in _TYPE_BYTES:
                raise broken(f"parameter {name!r} has data type {ptype} (valid: -1, 1, 2, 4)")
            if ndims > _MAX_DIMS:
                raise broken(f"parameter {name!r} has {ndims} dimensions (at most 7)")
            dims = tuple(section[body + 2:body + 2 + ndims])
            if body + 2 + ndims > limit or len(dims) != ndims:
                raise broken(f"parameter {name!r} has dimensions past its record")
            n_bytes = _TYPE_BYTES[ptype] * math.prod(dims)
            data0 = body + 2 + ndims
            if data0 + n_bytes + 1 > limit:
                raise broken(f"parameter {name!r} needs {n_bytes} data bytes past its record")
            if data0 + n_bytes + 1 + section[data0 + n_bytes] > limit:
                raise broken(f"parameter {name!r} has a description longer than its record")
            if section[data0 + n_bytes] > 127:
                ezc3d_safe = False  # ezc3d reads description lengths as signed bytes
            if ptype == -1 and ndims == 0:
                ezc3d_safe = False  # ezc3d 1.7 crashes on a character scalar
            raw_params.append((gid, name, _Param(ptype, dims, section[data0:data0 + n_bytes])))
        if nxt is None:
            break
        pos = nxt
    if any(g not in group_names for g, _, _ in raw_params):
        ezc3d_safe = False  # a parameter of a group that is never defined
    params = {f"{group_names.get(g, f'GROUP{g}')}:{n}": p for g, n, p in raw_params}
    return params, ezc3d_safe


# --- point data -------------------------------------------------------------------------------

def _points_ezc3d(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(T, N, 3) positions (NaN when invalid) and (T, N) residuals, read by ezc3d."""
    import ezc3d

    c = ezc3d.c3d(str(path))
    pts = np.asarray(c["data"]["points"], dtype=float)
    res = np.asarray(c["data"]["meta_points"]["residuals"], dtype=float)
    xyz = np.transpose(pts[:3], (2, 1, 0))
    residual = res[0].T if res.size else np.zeros(xyz.shape[:2])
    return xyz, residual


def _points_py_c3d(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(T, N, 3) positions and (T, N) residuals (-1 when invalid), read by the `c3d` package."""
    import c3d

    frames = []
    with path.open("rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(f)
        for _, points, _ in reader.read_frames(copy=True):
            frames.append(points[:, :4])
    if not frames:
        return np.zeros((0, 0, 3)), np.zeros((0, 0))
    data = np.stack(frames).astype(float)
    return data[:, :, :3], data[:, :, 3]


def _read_points(path: Path, layout: _Layout) -> tuple[np.ndarray, str]:
    """(T, N, 3) positions, NaN where the file marks a sample invalid, and the reader used."""
    errors = []
    readers = ([("ezc3d", _points_ezc3d)] if layout.ezc3d_safe else []) + [("c3d", _points_py_c3d)]
    for name, read in readers:
        try:
            xyz, residual = read(path)
        except Exception as exc:  # noqa: BLE001 - any library failure means "try the next"
            errors.append(f"{name}: {type(exc).__name__}: {str(exc)[:160]}")
            continue
        if xyz.shape[:2] != (layout.n_frames, layout.n_points):
            errors.append(f"{name}: read {xyz.shape[0]} frames of {xyz.shape[1]} points, the "
                          f"header says {layout.n_frames} of {layout.n_points}")
            continue
        xyz = np.array(xyz, dtype=float)
        xyz[residual < 0] = np.nan
        if errors:
            log.info("%s: read with %s (%s)", path, name, "; ".join(errors))
        return xyz, name
    raise _fail(path, "no C3D reader could read it: " + "; ".join(errors))


# --- reading ----------------------------------------------------------------------------------

# The suffixes of a model segment's axis points: origin, anterior, lateral (left), proximal.
_SEGMENT_AXIS_SUFFIXES = ("O", "A", "L", "P")


def segment_axis_points(labels: list[str]) -> set[str]:
    """The labels that are a model's segment axes rather than markers.

    Plug-in Gait and CGM store each segment they compute as four points named by one stem and
    the suffixes O, A, L, P (`PELO`, `PELA`, `PELL`, `PELP`; `LFEMUR_CGM_2.4O`, ...), listed in
    no POINT group. A label counts only when the file holds all four points of its stem, so a
    raw marker that merely ends in one of the letters (`RCLA`, `LTHAP`) stays a marker. Labels
    are compared without a subject prefix (`Matt:PELO`).
    """
    short = {lab: lab.rsplit(":", 1)[-1] for lab in labels if lab}
    present = set(short.values())
    out = set()
    for lab, name in short.items():
        stem = name[:-1]
        if (len(name) >= 2 and name[-1] in _SEGMENT_AXIS_SUFFIXES
                and all(stem + k in present for k in _SEGMENT_AXIS_SUFFIXES)):
            out.add(lab)
    return out


def read_c3d(path: str | Path, *, units: str | None = None, up: str | None = None,
             model_outputs: bool = False) -> MarkerTrial:
    """Read a C3D file's labelled markers as a Z-up trial in metres.

    Args:
        path: the .c3d file.
        units: the file's length unit ("mm", "cm", "m", "in") if POINT:UNITS is missing or
            wrong; overrides the file.
        up: the file's up axis ("x", "y" or "z"); None infers it (see the module docstring).
        model_outputs: also keep the points POINT:MODELED_MARKERS lists and the model segment
            axes (another program's results, e.g. CGM's joint centres `LHJC_CGM_2.4`,
            Plug-in Gait's `LFEO`); by default they are dropped like the angles, so that no
            stage reads what it is compared with.

    Returns:
        The trial; `source` is str(path), metadata as listed in the module docstring.

    Raises:
        FileFormatError: the file is missing, not a C3D file, corrupt or truncated, states no
            unit (and `units` is None) or an unknown one.
        ConfigError: invalid `units` or `up`.
    """
    units = check_units_argument(units)
    up = check_up_argument(up)
    path = Path(path)
    layout = _scan(path)
    xyz, reader = _read_points(path, layout)

    labels: list[str] = []
    for key in ["POINT:LABELS"] + [f"POINT:LABELS{k}" for k in range(2, 100)]:
        if key not in layout.params:
            break
        labels += layout.strings(key)
    labels = (labels + [""] * layout.n_points)[:layout.n_points]

    groups = _NON_MARKER_GROUPS if model_outputs else (*_NON_MARKER_GROUPS, "MODELED_MARKERS")
    non_marker = {s for g in groups for s in layout.strings(f"POINT:{g}") if s}
    if not model_outputs:
        non_marker |= segment_axis_points(labels)
    keep = [i for i, lab in enumerate(labels) if lab not in non_marker]
    if len(keep) < len(labels):
        log.info("%s: dropped %d model outputs stored as points (angles, forces, segment "
                 "axes, ...)", path, len(labels) - len(keep))

    stated = list(dict.fromkeys(u for u in layout.strings("POINT:UNITS") if u))
    if len({parse_length_unit(u) or u for u in stated}) > 1 and units is None:
        raise _fail(path, f"POINT:UNITS names several units {stated}; pass --units to choose")
    rate = layout.numbers("POINT:RATE")
    rate_hz = float(rate[0]) if rate.size and rate[0] > 0 else layout.header_rate_hz

    tag = next(iter(layout.strings("MARIONETTE:UP_AXIS")), "").lower()
    screen = next(iter(layout.strings("POINT:Y_SCREEN")), "").lower().lstrip("+-")
    meta: dict[str, Any] = {
        "reader": reader,
        "processor": layout.processor,
        "first_frame": layout.first_frame,
        "non_marker_points_dropped": len(labels) - len(keep),
    }
    if layout.frames_in_header != layout.n_frames:
        meta["frames_in_header"] = layout.frames_in_header
    analog_used = layout.numbers("ANALOG:USED")
    analog_rate = layout.numbers("ANALOG:RATE")
    if analog_used.size and analog_used[0] > 0 and analog_rate.size and analog_rate[0] > 0:
        meta["analog_rate_hz"] = float(analog_rate[0])
    subject = _subject_measurements(layout)
    if subject:
        meta["subject"] = subject
    return assemble_trial(
        path, [labels[i] for i in keep], xyz[:, keep], rate_hz,
        file_units=stated[0] if stated else None, units=units, up=up,
        up_in_file=tag if tag in UP_AXES else None,
        up_hint=screen if screen in UP_AXES else None, metadata=meta)


def _subject_measurements(layout: _Layout) -> dict[str, float]:
    """The PROCESSING group's subject measurements [m, kg]; zeros (Nexus' "not set") left out."""
    out: dict[str, float] = {}
    for name in SUBJECT_LENGTHS_MM + SUBJECT_MASSES_KG:
        values = layout.numbers(f"PROCESSING:{name.upper()}")
        if values.size and np.isfinite(values[0]) and values[0] > 0:
            scale = 1.0 if name in SUBJECT_MASSES_KG else 1e-3
            out[name] = float(values[0]) * scale
    return out


# --- writing ----------------------------------------------------------------------------------

def write_c3d(path: str | Path, trial: MarkerTrial) -> None:
    """Write a trial as a C3D file: float points in millimetres, Z up, occluded samples with
    residual -1 (and coordinates 0), POINT:X_SCREEN/Y_SCREEN "+X"/"+Z" for viewers and
    MARIONETTE:UP_AXIS "Z" for `read_c3d`.

    Names are written as they are; `read_c3d` applies its label rules on the way back, so names
    that look like `Subject:NAME`, `*N` or `NAME-k` do not survive a round trip unchanged.

    Raises:
        FileFormatError: the file cannot be written.
    """
    import ezc3d

    path = Path(path)
    pos_mm = np.asarray(trial.positions_m, dtype=float) / LENGTH_UNITS_M["mm"]
    hidden = np.asarray(np.isnan(pos_mm).any(axis=2))  # (T, M)
    points = np.zeros((4, trial.n_markers, trial.n_frames))
    points[:3] = np.transpose(np.where(hidden[..., None], 0.0, pos_mm), (2, 1, 0))
    points[3] = 1.0
    residuals = np.where(hidden.T, -1.0, 0.0)[None]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(trial.rate_hz)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(trial.names)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c["data"]["points"] = points
    c["data"]["meta_points"] = {
        "residuals": residuals,
        "camera_masks": np.zeros((7, trial.n_markers, trial.n_frames), dtype=bool),
    }
    c.add_parameter("POINT", "X_SCREEN", "+X")
    c.add_parameter("POINT", "Y_SCREEN", "+Z")
    c.add_parameter("MARIONETTE", "UP_AXIS", "Z")
    try:
        c.write(str(path))
    except Exception as exc:  # noqa: BLE001 - ezc3d raises several types for I/O failures
        raise _fail(path, f"cannot write: {exc}") from None
    if not path.is_file():
        raise _fail(path, "cannot write (ezc3d reported no error but wrote no file)")
