"""Biovision BVH files: skeletal motion in the form Blender and MotionBuilder import.

Axes. BVH is Y up; Marionette is Z up with characters facing +X, left towards +Y. At this
boundary a point maps as ``p_bvh = Q p`` with ``Q = [[0, 1, 0], [0, 0, 1], [1, 0, 0]]``, i.e.
ours (x, y, z) -> BVH (y, z, x): our forward (+X) becomes BVH +Z, our left (+Y) becomes BVH
+X and our up (+Z) becomes BVH +Y. Q is a proper rotation (a cyclic permutation, det +1), so
rotations map as ``R_bvh = Q R Q^T`` and handedness is kept. A character facing +Z in a Y-up
BVH is what MotionBuilder's characterisation and Blender's importer (which turns BVH Y up into
its Z up, the character then facing its front view, -Y) expect. `read_bvh` applies exactly the
inverse of `write_bvh`.

Lengths. BVH carries no unit and has no comment syntax, so the unit is an argument of both
functions: centimetres by default (what MotionBuilder expects for humans); pass the same
`units` to `read_bvh` that the file was written with ("m", "cm", "mm" or "in").

Rotations. Euler angles in degrees. A joint's rotation channels compose in the order listed,
the first listed outermost: channels "Zrotation Xrotation Yrotation" mean
``M = Rz @ Rx @ Ry`` acting on column vectors, and a joint's world transform is its parent's
times Translate(OFFSET) times M. `write_bvh` writes every joint with "Zrotation Xrotation
Yrotation" (the root also with "Xposition Yposition Zposition" first); `read_bvh` reads any
order and any subset of rotation channels. Near gimbal lock (Xrotation = +-90 deg) the angles
are ill-conditioned but the rotation they encode is exact.

Root. Files we write put the ROOT at OFFSET 0 0 0 and its position channels hold its world
position, so readers that add OFFSET to the channels (the format's description) and readers that
take the channels as absolute (Blender) agree. `read_bvh` takes a root's position channels as
its world position (as Blender does) and the ROOT OFFSET as the skeleton's rest position. The
skeleton's rest root position is therefore not stored: a read skeleton's root offset_m is 0.

Not in BVH. Joint types and ranges, hinge axes, masses, capsule radii and shapes, landmarks
and the bone end (`end_m`) of segments with children are not stored. `read_bvh` returns a free
root and ball joints everywhere, a default radius, masses None, no landmarks; a leaf's `end_m`
comes from its End Site, a segment with children gets its first child's offset as `end_m`
(`write_bvh` writes first the child whose joint lies at `end_m`, so such ends survive a round
trip). Segments come back in the file's depth-first order. Non-root joints with position
channels are read when those channels are constant (they replace the OFFSET); moving ones are
rejected, since a Motion has no per-joint translation.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.errors import ConfigError, FileFormatError, format_choices
from mocap.motion import Motion
from mocap.skeleton import JointType, Segment, Skeleton
from mocap.units import axis_rotation_matrix, matrix_to_euler, matrix_to_quat, quat_to_matrix

__all__ = [
    "BVH_FROM_WORLD",
    "DEFAULT_UNITS",
    "LENGTH_UNITS_M",
    "read_bvh",
    "write_bvh",
]

# p_bvh = BVH_FROM_WORLD @ p_world: ours (x, y, z) -> BVH (y, z, x).
BVH_FROM_WORLD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
BVH_FROM_WORLD.setflags(write=False)

LENGTH_UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
DEFAULT_UNITS = "cm"
DEFAULT_RADIUS_M = 0.04

_WRITE_ORDER = "zxy"  # every joint: Zrotation Xrotation Yrotation
_AXIS_NAME = {"x": "X", "y": "Y", "z": "Z"}
_CHANNEL_RE = re.compile(r"^([xyz])(position|rotation)$", re.IGNORECASE)
# A non-root joint's position channels count as constant within this [m] (text round-off).
_CONSTANT_TRANSLATION_M = 1e-5


def _unit_m(units: str) -> float:
    try:
        return LENGTH_UNITS_M[units]
    except KeyError:
        raise ConfigError(f"BVH units must be one of {format_choices(LENGTH_UNITS_M)}; "
                          f"got {units!r}") from None


def _fmt(values: np.ndarray, decimals: int) -> str:
    return " ".join(f"{v:.{decimals}f}" for v in np.asarray(values, dtype=float) + 0.0)


def _fmt_rows(table: np.ndarray, decimals: int) -> list[str]:
    """`_fmt` of every row of a (T, C) table, the same text, with one `%` per row (3x as
    fast as formatting each number on its own)."""
    table = np.asarray(table, dtype=float) + 0.0  # -0.0 -> 0.0, as _fmt
    row = " ".join([f"%.{decimals}f"] * table.shape[1])
    return [row % tuple(values) for values in table.tolist()]


# --- writing ----------------------------------------------------------------------------------

def _write_order(skeleton: Skeleton) -> tuple[list[int], dict[int, list[int]]]:
    """Depth-first segment order, each segment's child at its `end_m` first."""
    children: dict[int, list[int]] = {j: [] for j in range(len(skeleton.segments))}
    parents = skeleton.parent_indices()
    for j in range(1, len(skeleton.segments)):
        children[int(parents[j])].append(j)
    for j, kids in children.items():
        end = skeleton.segments[j].end_m
        main = [k for k in kids if np.allclose(skeleton.segments[k].offset_m, end,
                                               rtol=0.0, atol=1e-12)]
        if main:
            kids.remove(main[0])
            kids.insert(0, main[0])
    order: list[int] = []
    stack = [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return order, children


def write_bvh(path: str | Path, skeleton: Skeleton, motion: Motion, *,
              units: str = DEFAULT_UNITS, decimals: int = 6) -> None:
    """Write a skeleton and its motion as a BVH file (Y up, see the module docstring).

    Args:
        path: the .bvh file to write (replaced if it exists).
        skeleton: the skeleton; segment names must not contain whitespace or braces.
        motion: its motion (segments in the skeleton's order).
        units: length unit of the file: "m", "cm" (default), "mm" or "in".
        decimals: digits after the decimal point for lengths and angles [deg].

    Raises:
        ConfigError: unknown units.
        MotionError: the motion does not fit the skeleton.
        FileFormatError: a segment name cannot be written in BVH, or the file cannot be written.
    """
    path = Path(path)
    text = _format_bvh(skeleton, motion, _unit_m(units), decimals)
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise FileFormatError(f"cannot write {path}: {exc.strerror or exc}") from None


def _format_bvh(skeleton: Skeleton, motion: Motion, unit_m: float, decimals: int) -> str:
    motion.check_skeleton(skeleton)
    for seg in skeleton.segments:
        if re.search(r"[\s{}]", seg.name):
            raise FileFormatError(f"segment name {seg.name!r} cannot be written to BVH: it "
                                  "contains whitespace or braces")
    Q = BVH_FROM_WORLD
    order, children = _write_order(skeleton)
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        seg = skeleton.segments[j]
        pad = "  " * depth
        if j == 0:
            lines.append(f"ROOT {seg.name}")
            offset = np.zeros(3)  # the root's world position lives in its channels only
            channels = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"
        else:
            lines.append(f"{pad}JOINT {seg.name}")
            offset = Q @ seg.offset_m / unit_m
            channels = "3 Zrotation Xrotation Yrotation"
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {_fmt(offset, decimals)}")
        lines.append(f"{pad}  CHANNELS {channels}")
        for k in children[j]:
            emit(k, depth + 1)
        if not children[j]:
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {_fmt(Q @ seg.end_m / unit_m, decimals)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    n_frames = motion.n_frames
    lines += ["MOTION", f"Frames: {n_frames}", f"Frame Time: {1.0 / motion.rate_hz:.10g}"]
    if n_frames:
        local_bvh = Q @ quat_to_matrix(motion.joint_rotations[:, order]) @ Q.T
        with warnings.catch_warnings():
            # Gimbal lock only makes the angles non-unique; the rotation stays exact.
            warnings.simplefilter("ignore", UserWarning)
            angles_deg = np.rad2deg(matrix_to_euler(local_bvh, _WRITE_ORDER))  # (T, J, 3)
        root_bvh = motion.root_position_m @ Q.T / unit_m
        table = np.concatenate([root_bvh, angles_deg.reshape(n_frames, -1)], axis=1)
        lines.extend(_fmt_rows(table, decimals))
    return "\n".join(lines) + "\n"


# --- reading ----------------------------------------------------------------------------------

@dataclass
class _Node:
    name: str
    parent: int
    line: int
    offset: np.ndarray | None = None
    channels: list[str] = field(default_factory=list)
    end_site: np.ndarray | None = None
    children: list[int] = field(default_factory=list)


class _Tokens:
    """Whitespace tokens of the hierarchy with their line numbers; braces split off."""

    def __init__(self, lines: list[str], path: Path) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        self.motion_line = -1
        for i, raw in enumerate(lines):
            if raw.strip().upper() == "MOTION":
                self.motion_line = i
                break
            spaced = raw.replace("{", " { ").replace("}", " } ")
            self.items.extend((t, i + 1) for t in spaced.split())
        self.pos = 0

    def error(self, message: str, line: int | None = None) -> FileFormatError:
        if line is None:
            line = self.items[min(self.pos, len(self.items) - 1)][1] if self.items else 1
        return FileFormatError(f"{self.path}, line {line}: {message}")

    def peek(self) -> str:
        return self.items[self.pos][0] if self.pos < len(self.items) else ""

    def take(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"file ends where {what} was expected")
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.take(repr(word))
        if tok.upper() != word.upper():
            raise self.error(f"expected {word!r}, found {tok!r}", line)
        return line

    def numbers(self, n: int, what: str) -> np.ndarray:
        out = []
        for _ in range(n):
            tok, line = self.take(what)
            try:
                out.append(float(tok))
            except ValueError:
                raise self.error(f"{what} must be {n} numbers; found {tok!r}", line) from None
        arr = np.array(out)
        if not np.all(np.isfinite(arr)):
            raise self.error(f"{what} must be finite")
        return arr

    def name_on_line(self, line: int) -> str:
        parts = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line \
                and self.items[self.pos][0] != "{":
            parts.append(self.items[self.pos][0])
            self.pos += 1
        if not parts:
            raise self.error("joint name missing", line)
        return " ".join(parts)


def _parse_hierarchy(tokens: _Tokens) -> list[_Node]:
    nodes: list[_Node] = []
    if tokens.peek().upper() != "HIERARCHY":
        raise tokens.error("a BVH file starts with HIERARCHY", 1)
    tokens.take("HIERARCHY")
    word, line = tokens.take("ROOT")
    if word.upper() != "ROOT":
        raise tokens.error(f"expected ROOT, found {word!r}", line)

    def parse_node(parent: int, line: int) -> None:
        node = _Node(tokens.name_on_line(line), parent, line)
        index = len(nodes)
        nodes.append(node)
        if parent >= 0:
            nodes[parent].children.append(index)
        tokens.expect("{")
        while True:
            word, line = tokens.take("'}'")
            key = word.upper()
            if key == "}":
                break
            if key == "OFFSET":
                node.offset = tokens.numbers(3, f"OFFSET of {node.name!r}")
            elif key == "CHANNELS":
                count_tok, count_line = tokens.take("a channel count")
                if not count_tok.isdigit():
                    raise tokens.error(f"CHANNELS needs a count; found {count_tok!r}", count_line)
                for _ in range(int(count_tok)):
                    channel, ch_line = tokens.take("a channel name")
                    if not _CHANNEL_RE.match(channel):
                        raise tokens.error(
                            f"unknown channel {channel!r} of {node.name!r}; channels are "
                            "Xposition, Yposition, Zposition, Xrotation, Yrotation, Zrotation",
                            ch_line)
                    node.channels.append(channel.lower())
            elif key == "JOINT":
                parse_node(index, line)
            elif key == "END":
                tokens.expect("Site")
                tokens.expect("{")
                tokens.expect("OFFSET")
                node.end_site = tokens.numbers(3, f"End Site OFFSET of {node.name!r}")
                tokens.expect("}")
            elif key == "ROOT":
                raise tokens.error("only one ROOT (one skeleton per file) is supported", line)
            else:
                raise tokens.error(f"unexpected {word!r} in joint {node.name!r}; expected "
                                   "OFFSET, CHANNELS, JOINT, End Site or '}'", line)
        if node.offset is None:
            raise tokens.error(f"joint {node.name!r} has no OFFSET", node.line)

    parse_node(-1, line)
    if tokens.pos != len(tokens.items):
        raise tokens.error(f"unexpected {tokens.peek()!r} after the ROOT joint; expected MOTION")
    names = [n.name for n in nodes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise FileFormatError(f"{tokens.path}: duplicate joint names {dupes}")
    return nodes


def _parse_motion(lines: list[str], start: int, n_channels: int, path: Path
                  ) -> tuple[np.ndarray, float]:
    """The (T, C) channel table and the frame time [s]; `start` is the MOTION line index."""
    i = start + 1
    header: dict[str, tuple[str, int]] = {}
    while i < len(lines) and len(header) < 2:
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        low = line.lower()
        if low.startswith("frames:"):
            header["frames"] = (line.split(":", 1)[1].strip(), i)
        elif low.startswith("frame time:"):
            header["time"] = (line.split(":", 1)[1].strip(), i)
        else:
            raise FileFormatError(f"{path}, line {i}: expected 'Frames:' and 'Frame Time:' "
                                  f"after MOTION; found {line[:40]!r}")
    if len(header) < 2:
        raise FileFormatError(f"{path}: MOTION needs 'Frames:' and 'Frame Time:' lines")
    frames_text, frames_line = header["frames"]
    time_text, time_line = header["time"]
    if not frames_text.isdigit():
        raise FileFormatError(f"{path}, line {frames_line}: Frames: must be a whole number; "
                              f"got {frames_text!r}")
    n_frames = int(frames_text)
    try:
        frame_time_s = float(time_text)
    except ValueError:
        frame_time_s = float("nan")
    if not frame_time_s > 0 or not np.isfinite(frame_time_s):
        raise FileFormatError(f"{path}, line {time_line}: Frame Time: must be a positive "
                              f"number of seconds; got {time_text!r}")
    data_lines = [(j + 1, ln) for j, ln in enumerate(lines[i:], start=i) if ln.strip()]
    try:
        values = np.array(" ".join(ln for _, ln in data_lines).split(), dtype=float)
    except ValueError:
        for line_no, ln in data_lines:
            for tok in ln.split():
                try:
                    float(tok)
                except ValueError:
                    raise FileFormatError(f"{path}, line {line_no}: motion values must be "
                                          f"numbers; found {tok!r}") from None
        raise FileFormatError(f"{path}: motion values must be numbers") from None
    if values.size != n_frames * n_channels:
        for k, (line_no, ln) in enumerate(data_lines):
            if len(ln.split()) != n_channels:
                raise FileFormatError(
                    f"{path}, line {line_no}: frame {k} has {len(ln.split())} values; the "
                    f"hierarchy has {n_channels} channels")
        raise FileFormatError(f"{path}: Frames: says {n_frames} but the file holds "
                              f"{len(data_lines)} frame lines")
    if not np.all(np.isfinite(values)):
        raise FileFormatError(f"{path}: motion values must be finite")
    return values.reshape(n_frames, n_channels), frame_time_s


def read_bvh(path: str | Path, *, units: str = DEFAULT_UNITS, name: str | None = None,
             radius_m: float = DEFAULT_RADIUS_M) -> tuple[Skeleton, Motion]:
    """Read a BVH file into a skeleton and its motion (Z up, metres; see the module docstring).

    Args:
        path: the .bvh file.
        units: the file's length unit: "m", "cm" (default), "mm" or "in".
        name: the skeleton's name (default: the file name without extension).
        radius_m: capsule radius given to every segment [m] (BVH has no shapes).

    Returns:
        (skeleton, motion): segments in the file's depth-first order, root FREE, other joints
        BALL, masses None, no landmarks; motion rate 1 / Frame Time.

    Raises:
        ConfigError: unknown units.
        FileFormatError: the file is missing or malformed (names the file and line).
    """
    path = Path(path)
    unit_m = _unit_m(units)
    try:
        text = path.read_text(encoding="latin-1")
    except OSError as exc:
        raise FileFormatError(f"cannot read {path}: {exc.strerror or exc}") from None
    lines = text.splitlines()
    tokens = _Tokens(lines, path)
    nodes = _parse_hierarchy(tokens)
    if tokens.motion_line < 0:
        raise FileFormatError(f"{path}: no MOTION section after the hierarchy")
    n_channels = sum(len(n.channels) for n in nodes)
    table, frame_time_s = _parse_motion(lines, tokens.motion_line, n_channels, path)
    n_frames = table.shape[0]

    Q = BVH_FROM_WORLD
    offsets = [np.array(n.offset) for n in nodes]
    rotations_bvh = np.tile(np.eye(3), (n_frames, len(nodes), 1, 1))
    root_position = np.tile(offsets[0], (n_frames, 1))
    column = 0
    for j, node in enumerate(nodes):
        position = np.tile(offsets[j], (n_frames, 1))
        moved = False
        for channel in node.channels:
            axis, kind = channel[0], channel[1:]
            values = table[:, column]
            column += 1
            if kind == "position":
                position[:, "xyz".index(axis)] = values
                moved = True
            else:
                rotations_bvh[:, j] = rotations_bvh[:, j] @ axis_rotation_matrix(
                    axis, np.deg2rad(values))
        if j == 0:
            root_position = position
        elif moved and n_frames:
            spread_m = float(np.max(np.ptp(position, axis=0))) * unit_m
            if spread_m > _CONSTANT_TRANSLATION_M:
                raise FileFormatError(
                    f"{path}: joint {node.name!r} (line {node.line}) has position channels "
                    f"that move by {spread_m:.4g} m; only the root may translate")
            offsets[j] = position[0]

    segments = []
    for j, node in enumerate(nodes):
        if node.end_site is not None:
            end = node.end_site
        elif node.children:
            end = offsets[node.children[0]]
        else:
            end = np.zeros(3)
        parent = None if node.parent < 0 else nodes[node.parent].name
        segments.append(Segment(
            name=node.name, parent=parent, offset_m=Q.T @ offsets[j] * unit_m,
            end_m=Q.T @ end * unit_m, joint=JointType.FREE if parent is None else JointType.BALL,
            radius_m=radius_m))
    skeleton = Skeleton(name if name is not None else path.stem, tuple(segments))
    local = Q.T @ rotations_bvh @ Q
    quats = matrix_to_quat(local) if n_frames else np.zeros((0, len(nodes), 4))
    motion = Motion(1.0 / frame_time_s, skeleton.segment_names,
                    root_position @ Q * unit_m, quats)
    return skeleton, motion
