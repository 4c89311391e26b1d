"""Acclaim ASF (skeleton) and AMC (motion) files: the Vicon solves shipped with CMU and HDM05.

`read_asf` and `read_amc` give the files' content as written (ASF world axes, ASF length units,
angles converted to radians); `asf_amc_to_skeleton_motion` expresses them in Marionette's
vocabulary so an ASF/AMC solve can be compared with our own skeleton and motion.

Conventions (those of the CMU viewer and of the CMU/HDM05 files; checked in the tests against
the C3D markers of the same trial, `tests/test_io_asf_amc.py`):

- Lengths: `:units length L` means one ASF length unit is 1/L inches, so
  ``length_m = value / L * 0.0254`` (CMU's FAQ). The AMC root translation uses the same unit.
  Angles are in degrees (`angle deg`) or radians (`angle rad`; an AMC `:RADIANS` line overrides).
- A bone's `axis ax ay az ORDER` defines its axis frame C: the three values are angles about the
  axes named by ORDER, the first letter applied first, so `XYZ` gives C = Rz Ry Rx.
- A bone's motion rotation from its AMC values is M = Rz(rz) Ry(ry) Rx(rx), whatever the order
  of the `dof` list (missing dofs are 0); the root's is the same with its RX RY RZ channels.
- The rotation of a bone relative to its parent, expressed in the (rest-aligned) ASF world
  axes, is L = C M C^-1; world rotations compose as W_child = W_parent L_child, a bone starts
  at its parent's end (the root's children at the root) and ends at
  start + W_child direction length. At rest (M = I) every W is the identity, which is exactly
  Marionette's rule that every segment frame is parallel to the world at rest.
- The ASF world is Y up; ASF coordinates (x, y, z) are C3D world (z, x, y), i.e.
  p_c3d = P p_asf with P = [[0, 0, 1], [1, 0, 0], [0, 1, 0]] (a proper rotation, det +1).
  Rotations map as P R P^T.
- The AMC root translation is the root's world position (the ASF `:root position` is its rest
  position and is not added).

Segments of the converted skeleton are named after the ASF bones, with the root called
"root". A bone with one rotational dof becomes a hinge about P C e_k with the file's limits as
its range; bones with 0, 2 or 3 dofs become ball joints (their motion stays in the subspace the
AMC spans; the ball range is left unset). Masses are None, radii a default. Note for
comparisons: CMU's `lwrist` is collinear with `lradius` (the anatomical wrist is at the end of
`lwrist`), so the ASF forearm is `lradius` + `lwrist`.

Both formats are CRLF text; AMC headers may hold Latin-1 bytes, so files are read as Latin-1.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap._frozen import frozen_mapping, readonly_array
from mocap.errors import FileFormatError, format_choices
from mocap.motion import Motion
from mocap.skeleton import JointType, Segment, Skeleton
from mocap.units import INCH_M, euler_to_matrix, matrix_to_quat

__all__ = [
    "ASF_TO_WORLD",
    "AmcMotion",
    "AsfBone",
    "AsfSkeleton",
    "asf_amc_to_skeleton_motion",
    "bone_lengths_m",
    "read_amc",
    "read_asf",
]

# p_world (Z up, C3D) = ASF_TO_WORLD @ p_asf (Y up): ASF (x, y, z) lands at (z, x, y).
ASF_TO_WORLD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
ASF_TO_WORLD.setflags(write=False)

ROOT_NAME = "root"
DEFAULT_RADIUS_M = 0.04
_ROTATION_DOFS = ("rx", "ry", "rz")
_ROOT_CHANNELS = ("tx", "ty", "tz", "rx", "ry", "rz")


@dataclass(frozen=True, eq=False)
class AsfBone:
    """One `:bonedata` entry of an ASF file.

    Attributes:
        name: bone name.
        parent: parent bone name (`"root"` for the root's children).
        direction: (3,) unit vector of the bone in the ASF world at rest (Y up).
        length: bone length in ASF length units (see `AsfSkeleton.length_unit_m`).
        axis_rad: (3,) angles of the bone's axis frame [rad], about the axes of `axis_order`.
        axis_order: e.g. "XYZ": the first axis is applied first (C = Rz Ry Rx).
        dof: rotational degrees of freedom in the order the AMC lists their values
            (a subset of "rx", "ry", "rz").
        limits_rad: one (lo, hi) range [rad] per dof (may be infinite); empty if not given.
    """

    name: str
    parent: str
    direction: np.ndarray
    length: float
    axis_rad: np.ndarray
    axis_order: str
    dof: tuple[str, ...]
    limits_rad: tuple[tuple[float, float], ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "direction", readonly_array(self.direction, (3,), "direction"))
        object.__setattr__(self, "axis_rad", readonly_array(self.axis_rad, (3,), "axis_rad"))

    @property
    def axis_matrix(self) -> np.ndarray:
        """(3, 3) the bone's axis frame C in ASF world coordinates."""
        return _axis_frame(self.axis_rad, self.axis_order)


@dataclass(frozen=True, eq=False)
class AsfSkeleton:
    """The content of an ASF file (ASF world axes, Y up; lengths in ASF units).

    Attributes:
        name: the `:name` entry.
        source: the file it was read from.
        length_unit_m: metres per ASF length unit (0.0254 / the `:units length` value).
        angles_in_degrees: whether the file's angles were in degrees (`:units angle`).
        root_order: the AMC root channels in file order, e.g. ("tx", "ty", "tz", "rx", ...).
        root_axis_order: the root's `axis` order, e.g. "XYZ".
        root_position: (3,) rest position of the root, ASF units.
        root_orientation_rad: (3,) the root's axis angles [rad] (about `root_axis_order`).
        bones: every bone, parents before children (root's children first).
        units: the raw `:units` entries.
    """

    name: str
    source: str
    length_unit_m: float
    angles_in_degrees: bool
    root_order: tuple[str, ...]
    root_axis_order: str
    root_position: np.ndarray
    root_orientation_rad: np.ndarray
    bones: tuple[AsfBone, ...]
    units: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "root_position",
                           readonly_array(self.root_position, (3,), "root_position"))
        object.__setattr__(self, "root_orientation_rad",
                           readonly_array(self.root_orientation_rad, (3,), "root_orientation"))
        object.__setattr__(self, "bones", tuple(self.bones))
        object.__setattr__(self, "units", frozen_mapping(self.units))

    @property
    def bone_names(self) -> tuple[str, ...]:
        return tuple(b.name for b in self.bones)

    def bone(self, name: str) -> AsfBone:
        for b in self.bones:
            if b.name == name:
                return b
        raise KeyError(f"ASF {self.source} has no bone {name!r}; bones: "
                       f"{format_choices(self.bone_names)}")


@dataclass(frozen=True, eq=False)
class AmcMotion:
    """The content of an AMC file.

    Attributes:
        source: the file it was read from.
        frame_numbers: (T,) the frame numbers as written (CMU starts at 1).
        root_position: (T, 3) root translation (tx, ty, tz) in ASF length units, ASF axes.
        root_rotation_rad: (T, 3) root rotation angles (rx, ry, rz) [rad].
        bone_angles_rad: bone name -> (T, k) dof values [rad] in the bone's `dof` order;
            every bone of the ASF with dofs, zeros for a bone the file never lists.
    """

    source: str
    frame_numbers: np.ndarray
    root_position: np.ndarray
    root_rotation_rad: np.ndarray
    bone_angles_rad: Mapping[str, np.ndarray]

    def __post_init__(self) -> None:
        frames = np.array(self.frame_numbers, dtype=np.int64, copy=True)
        frames.setflags(write=False)
        object.__setattr__(self, "frame_numbers", frames)
        object.__setattr__(self, "root_position",
                           readonly_array(self.root_position, (3,), "root_position"))
        object.__setattr__(self, "root_rotation_rad",
                           readonly_array(self.root_rotation_rad, (3,), "root_rotation_rad"))
        angles = {}
        for name, values in self.bone_angles_rad.items():
            arr = np.array(values, dtype=float, copy=True).reshape(len(frames), -1)
            arr.setflags(write=False)
            angles[name] = arr
        object.__setattr__(self, "bone_angles_rad", frozen_mapping(angles))

    @property
    def n_frames(self) -> int:
        return int(self.frame_numbers.shape[0])


# --- maths ------------------------------------------------------------------------------------

def _axis_frame(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """C for `axis a0 a1 a2 ORDER`: rotations about ORDER's axes, the first applied first."""
    # euler_to_matrix composes R_{o0} R_{o1} R_{o2} (first outermost), so reverse both.
    return euler_to_matrix(np.asarray(angles_rad)[..., ::-1], order.lower()[::-1])


def _xyz_rotation(angles_xyz_rad: np.ndarray) -> np.ndarray:
    """M = Rz Ry Rx for (..., 3) angles (rx, ry, rz) [rad]."""
    return euler_to_matrix(np.asarray(angles_xyz_rad)[..., ::-1], "zyx")


def bone_lengths_m(asf: AsfSkeleton) -> dict[str, float]:
    """Each bone's length in metres, by bone name."""
    return {b.name: b.length * asf.length_unit_m for b in asf.bones}


# --- ASF parsing ------------------------------------------------------------------------------

def _read_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding="latin-1")
    except OSError as exc:
        raise FileFormatError(f"cannot read {path}: {exc.strerror or exc}") from None
    return text.splitlines()


def _floats(tokens: list[str], n: int, path: Path, line_no: int, what: str) -> list[float]:
    if len(tokens) < n:
        raise FileFormatError(f"{path}, line {line_no}: {what} needs {n} numbers; "
                              f"got {' '.join(tokens) or '(nothing)'}")
    try:
        return [float(t) for t in tokens[:n]]
    except ValueError:
        raise FileFormatError(f"{path}, line {line_no}: {what} must be numbers; "
                              f"got {' '.join(tokens[:n])}") from None


def _check_order(order: str, path: Path, line_no: int) -> str:
    if len(order) != 3 or sorted(order.upper()) != ["X", "Y", "Z"]:
        raise FileFormatError(f"{path}, line {line_no}: axis order must be a permutation of "
                              f"XYZ; got {order!r}")
    return order.upper()


_LIMIT_RE = re.compile(r"\(\s*([^\s()]+)\s+([^\s()]+)\s*\)")


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an Acclaim ASF skeleton file.

    The steps: parse the sections (`_parse_asf`), read the units, link the hierarchy, order
    the bones depth first, and check and convert each bone (`_asf_bone`).

    Args:
        path: the .asf file.

    Returns:
        The skeleton as written, angles converted to radians.

    Raises:
        FileFormatError: the file is missing or malformed (names the file and line).
    """
    path = Path(path)
    text = _parse_asf(path, _read_lines(path))
    length_scale, angle_unit = _asf_units(path, text.units)
    to_rad = math.pi / 180.0 if angle_unit == "deg" else 1.0
    by_name, parent_of = _asf_parents(path, text)
    ordered = _depth_first(path, text.hierarchy, by_name)
    bones = [_asf_bone(path, bone_name, by_name[bone_name], parent_of[bone_name], to_rad)
             for bone_name in ordered]
    return AsfSkeleton(
        name=text.name,
        source=str(path),
        length_unit_m=INCH_M / length_scale,
        angles_in_degrees=angle_unit == "deg",
        root_order=text.root_order,
        root_axis_order=text.root_axis,
        root_position=np.array(text.root_position),
        root_orientation_rad=np.array(text.root_orientation) * to_rad,
        bones=tuple(bones),
        units=text.units,
    )


@dataclass
class _AsfText:
    """What an ASF file's sections say, before the cross-checks (angles in the file's unit).

    Attributes:
        name: the skeleton's name (`:name`, else the file name).
        units: the `:units` entries, lower-case keys.
        root_order, root_axis, root_position, root_orientation: the `:root` section.
        raw_bones: one dict per `:bonedata` block (name, direction, length, axis, dof, limits
            as (text, line) pairs, and the block's first line).
        hierarchy: (line, parent, children) per `:hierarchy` line.
    """

    name: str
    units: dict[str, str] = field(default_factory=dict)
    root_order: tuple[str, ...] = _ROOT_CHANNELS
    root_axis: str = "XYZ"
    root_position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    root_orientation: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    raw_bones: list[dict] = field(default_factory=list)
    hierarchy: list[tuple[int, str, list[str]]] = field(default_factory=list)


def _parse_asf(path: Path, lines: list[str]) -> _AsfText:
    """The sections of an ASF file, line by line (comments and blank lines skipped).

    Raises:
        FileFormatError: a malformed line or bone block, or no bones at all.
    """
    text = _AsfText(name=path.stem)
    section = ""
    bone: dict | None = None
    limits_key = False  # inside a bone's multi-line `limits`
    for line_no, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        key = tokens[0].lower()
        if key.startswith(":"):
            if bone is not None:
                raise FileFormatError(f"{path}, line {line_no}: bone block not closed by 'end' "
                                      f"before {tokens[0]}")
            section = key
            if section == ":name" and len(tokens) > 1:
                text.name = " ".join(tokens[1:])
            elif section == ":units" and len(tokens) > 1:  # `:units` may carry one pair inline
                text.units[tokens[1].lower()] = " ".join(tokens[2:])
            continue
        if section == ":units":
            text.units[key] = " ".join(tokens[1:])
        elif section == ":root":
            _root_line(text, key, tokens, line, path, line_no)
        elif section == ":bonedata":
            bone, limits_key = _bonedata_line(text, bone, limits_key, key, tokens, line, path,
                                              line_no)
        elif section == ":hierarchy":
            if key in ("begin", "end"):
                continue
            text.hierarchy.append((line_no, tokens[0], tokens[1:]))
        # :version, :documentation and unknown sections are skipped.
    if bone is not None:
        raise FileFormatError(f"{path}: bone block starting at line {bone['line']} has no 'end'")
    if not text.raw_bones:
        raise FileFormatError(f"{path}: no :bonedata bones found (is this an ASF file?)")
    return text


def _root_line(text: _AsfText, key: str, tokens: list[str], line: str, path: Path,
               line_no: int) -> None:
    """One line of the `:root` section (order, axis, position, orientation)."""
    if key == "order":
        text.root_order = tuple(t.lower() for t in tokens[1:])
        bad = sorted(set(text.root_order) - set(_ROOT_CHANNELS))
        if bad or len(set(text.root_order)) != len(text.root_order):
            raise FileFormatError(
                f"{path}, line {line_no}: root order must list distinct channels of "
                f"{', '.join(c.upper() for c in _ROOT_CHANNELS)}; got {line}")
    elif key == "axis":
        if len(tokens) < 2:
            raise FileFormatError(f"{path}, line {line_no}: root axis needs an order")
        text.root_axis = _check_order(tokens[1], path, line_no)
    elif key == "position":
        text.root_position = _floats(tokens[1:], 3, path, line_no, "root position")
    elif key == "orientation":
        text.root_orientation = _floats(tokens[1:], 3, path, line_no, "root orientation")


def _bonedata_line(text: _AsfText, bone: dict | None, limits_key: bool, key: str,
                   tokens: list[str], line: str, path: Path, line_no: int
                   ) -> tuple[dict | None, bool]:
    """One line of the `:bonedata` section: opens, fills or closes a bone block.

    Returns the open bone block (None outside one) and whether a multi-line `limits` goes on.
    """
    if key == "begin":
        if bone is not None:
            raise FileFormatError(f"{path}, line {line_no}: 'begin' inside a bone block")
        return {"line": line_no, "dof": (), "limits": [], "axis": None}, False
    if bone is None:
        raise FileFormatError(f"{path}, line {line_no}: {tokens[0]!r} outside a "
                              "begin/end bone block")
    if key == "end":
        for need in ("name", "direction", "length"):
            if need not in bone:
                raise FileFormatError(
                    f"{path}, bone starting at line {bone['line']}: missing {need!r}")
        text.raw_bones.append(bone)
        return None, limits_key
    if key.startswith("(") and limits_key:
        bone["limits"].append((line, line_no))
        return bone, True
    _bone_field(bone, key, tokens, line, path, line_no)
    return bone, key == "limits"


def _bone_field(bone: dict, key: str, tokens: list[str], line: str, path: Path,
                line_no: int) -> None:
    """One field of a bone block (name, direction, length, axis, dof, limits)."""
    if key == "name":
        if len(tokens) < 2:
            raise FileFormatError(f"{path}, line {line_no}: bone name missing")
        bone["name"] = tokens[1]
    elif key == "direction":
        bone["direction"] = _floats(tokens[1:], 3, path, line_no, "direction")
    elif key == "length":
        bone["length"] = _floats(tokens[1:], 1, path, line_no, "length")[0]
    elif key == "axis":
        values = _floats(tokens[1:], 3, path, line_no, "axis")
        order = _check_order(tokens[4], path, line_no) if len(tokens) > 4 else "XYZ"
        bone["axis"] = (values, order)
    elif key == "dof":
        dof = tuple(t.lower() for t in tokens[1:])
        bad = [d for d in dof if d not in _ROTATION_DOFS]
        if bad or len(set(dof)) != len(dof):
            raise FileFormatError(
                f"{path}, line {line_no}: dof must list distinct rotations of "
                f"rx, ry, rz (bone translations tx/ty/tz/l are not supported); "
                f"got {line}")
        bone["dof"] = dof
    elif key == "limits":
        bone["limits"].append((line[len(tokens[0]):], line_no))
    # id, bodymass, cofmass and other bone fields are not needed.


def _asf_units(path: Path, units: Mapping[str, str]) -> tuple[float, str]:
    """The `:units` length factor (a file length over it is in inches) and the angle unit
    ("deg" or "rad").

    Raises:
        FileFormatError: a length that is not a number > 0, or an unknown angle unit.
    """
    try:
        length_scale = float(units.get("length", "1.0").split()[0])
    except (ValueError, IndexError):
        raise FileFormatError(f"{path}: :units length must be a number; "
                              f"got {units.get('length')!r}") from None
    if not length_scale > 0:
        raise FileFormatError(f"{path}: :units length must be > 0; got {length_scale}")
    angle_unit = units.get("angle", "deg").split()[0].lower() if units.get("angle") else "deg"
    if angle_unit not in ("deg", "rad"):
        raise FileFormatError(f"{path}: :units angle must be deg or rad; got {angle_unit!r}")
    return length_scale, angle_unit


def _asf_parents(path: Path, text: _AsfText) -> tuple[dict[str, dict], dict[str, str]]:
    """The bone blocks by name and each bone's parent from the `:hierarchy`.

    Raises:
        FileFormatError: duplicate names, unknown bones, two parents, or bones left out.
    """
    by_name: dict[str, dict] = {}
    for b in text.raw_bones:
        if b["name"] == ROOT_NAME or b["name"] in by_name:
            raise FileFormatError(f"{path}, line {b['line']}: duplicate bone name {b['name']!r}")
        by_name[b["name"]] = b
    parent_of: dict[str, str] = {}
    for line_no, parent, children in text.hierarchy:
        if parent != ROOT_NAME and parent not in by_name:
            raise FileFormatError(f"{path}, line {line_no}: hierarchy names unknown bone "
                                  f"{parent!r}; bones: {format_choices(by_name)}")
        for child in children:
            if child not in by_name:
                raise FileFormatError(f"{path}, line {line_no}: hierarchy names unknown bone "
                                      f"{child!r}; bones: {format_choices(by_name)}")
            if child in parent_of:
                raise FileFormatError(f"{path}, line {line_no}: bone {child!r} has two parents")
            parent_of[child] = parent
    orphans = sorted(set(by_name) - set(parent_of))
    if orphans:
        raise FileFormatError(f"{path}: bones {orphans} are not in the :hierarchy section")
    return by_name, parent_of


def _depth_first(path: Path, hierarchy: list[tuple[int, str, list[str]]],
                 by_name: Mapping[str, dict]) -> list[str]:
    """The bone names depth first from the root in hierarchy order (parents before children).

    Raises:
        FileFormatError: a cycle, or bones not connected to the root.
    """
    children_of: dict[str, list[str]] = {}
    for _, parent, children in hierarchy:
        children_of.setdefault(parent, []).extend(children)
    ordered: list[str] = []
    stack = list(reversed(children_of.get(ROOT_NAME, [])))
    while stack:
        bone_name = stack.pop()
        if bone_name in ordered:
            raise FileFormatError(f"{path}: the hierarchy has a cycle through {bone_name!r}")
        ordered.append(bone_name)
        stack.extend(reversed(children_of.get(bone_name, [])))
    unreachable = sorted(set(by_name) - set(ordered))
    if unreachable:
        raise FileFormatError(f"{path}: bones {unreachable} are not connected to the root")
    return ordered


def _asf_bone(path: Path, bone_name: str, b: dict, parent: str, to_rad: float) -> AsfBone:
    """One bone block checked and converted (unit direction, angles in radians).

    Raises:
        FileFormatError: a negative length, a zero direction on a bone with length, or bad
            limits.
    """
    where = f"{path}, bone {bone_name!r} (line {b['line']})"
    direction = np.array(b["direction"])
    norm = float(np.linalg.norm(direction))
    if b["length"] < 0 or not np.isfinite(b["length"]):
        raise FileFormatError(f"{where}: length must be >= 0; got {b['length']}")
    if norm < 1e-9:
        if b["length"] > 0:
            raise FileFormatError(f"{where}: direction must be non-zero")
        direction = np.array([0.0, 1.0, 0.0])
    else:
        direction = direction / norm
    axis_values, axis_order = b["axis"] if b["axis"] is not None else ([0.0] * 3, "XYZ")
    limits = _asf_limits(path, b["limits"], to_rad)
    if limits and len(limits) != len(b["dof"]):
        raise FileFormatError(f"{where}: {len(limits)} limits for {len(b['dof'])} dofs")
    return AsfBone(
        name=bone_name,
        parent=parent,
        direction=direction,
        length=float(b["length"]),
        axis_rad=np.array(axis_values) * to_rad,
        axis_order=axis_order,
        dof=b["dof"],
        limits_rad=tuple(limits),
    )


def _asf_limits(path: Path, lines: list[tuple[str, int]], to_rad: float
                ) -> list[tuple[float, float]]:
    """A bone's `(lo hi)` limit pairs [rad] from its limits lines ((text, line) pairs)."""
    limits = []
    for text, line_no in lines:
        pairs = _LIMIT_RE.findall(text)
        if not pairs and text.strip():
            raise FileFormatError(f"{path}, line {line_no}: limits must be written "
                                  f"(lo hi); got {text.strip()}")
        for lo, hi in pairs:
            try:
                limits.append((float(lo) * to_rad, float(hi) * to_rad))
            except ValueError:
                raise FileFormatError(f"{path}, line {line_no}: limits must be numbers; "
                                      f"got ({lo} {hi})") from None
    return limits


# --- AMC parsing ------------------------------------------------------------------------------

def read_amc(path: str | Path, asf: AsfSkeleton) -> AmcMotion:
    """Read an Acclaim AMC motion file of the given skeleton.

    Every frame must list the same bones (a bone with dofs that no frame lists is taken as 0).

    Args:
        path: the .amc file.
        asf: its skeleton (gives each bone's dof count and the root channel order).

    Returns:
        The motion as written, angles in radians, root translation in ASF units.

    Raises:
        FileFormatError: the file is missing or malformed (names the file and line).
    """
    path = Path(path)
    lines = _read_lines(path)
    n_dof = {b.name: len(b.dof) for b in asf.bones}
    n_dof[ROOT_NAME] = len(asf.root_order)
    degrees = asf.angles_in_degrees
    values: dict[str, list[list[float]]] = {}
    frame_numbers: list[int] = []
    expected: set[str] | None = None  # the bones the first frame lists
    seen: set[str] = set()
    frame_line = 0

    def close_frame(next_line: int) -> None:
        nonlocal expected
        if not frame_numbers:
            return
        if expected is None:
            expected = set(seen)
            if ROOT_NAME not in expected:
                raise FileFormatError(f"{path}, frame {frame_numbers[-1]} (line {frame_line}): "
                                      "no 'root' line")
        elif seen != expected:
            missing = sorted(expected - seen)
            extra = sorted(seen - expected)
            raise FileFormatError(
                f"{path}, frame {frame_numbers[-1]} (lines {frame_line}-{next_line - 1}): "
                f"bones differ from the first frame: missing {missing}, extra {extra}")

    for line_no, raw in enumerate(lines, start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith(":"):
            word = line.split()[0].upper()
            if word == ":RADIANS":
                degrees = False
            elif word == ":DEGREES":
                degrees = True
            continue
        tokens = line.split()
        if len(tokens) == 1 and tokens[0].lstrip("-").isdigit():
            close_frame(line_no)
            frame_numbers.append(int(tokens[0]))
            seen = set()
            frame_line = line_no
            continue
        bone_name = tokens[0]
        if not frame_numbers:
            raise FileFormatError(f"{path}, line {line_no}: data before the first frame number")
        if bone_name not in n_dof:
            raise FileFormatError(
                f"{path}, line {line_no}: unknown bone {bone_name!r}; the ASF "
                f"({asf.source}) has: {format_choices([ROOT_NAME, *asf.bone_names])}")
        if bone_name in seen:
            raise FileFormatError(f"{path}, line {line_no}: bone {bone_name!r} listed twice in "
                                  f"frame {frame_numbers[-1]}")
        if len(tokens) - 1 != n_dof[bone_name]:
            raise FileFormatError(f"{path}, line {line_no}: bone {bone_name!r} needs "
                                  f"{n_dof[bone_name]} values; got {len(tokens) - 1}")
        try:
            row = [float(t) for t in tokens[1:]]
        except ValueError:
            raise FileFormatError(f"{path}, line {line_no}: values must be numbers; "
                                  f"got {line}") from None
        if not all(math.isfinite(v) for v in row):
            raise FileFormatError(f"{path}, line {line_no}: values must be finite; got {line}")
        seen.add(bone_name)
        values.setdefault(bone_name, []).append(row)
    close_frame(len(lines) + 1)
    if not frame_numbers:
        raise FileFormatError(f"{path}: no frames found (is this an AMC file?)")

    n_frames = len(frame_numbers)
    to_rad = math.pi / 180.0 if degrees else 1.0
    root = np.array(values[ROOT_NAME]).reshape(n_frames, -1)
    column = {c: i for i, c in enumerate(asf.root_order)}
    root_position = np.zeros((n_frames, 3))
    root_rotation = np.zeros((n_frames, 3))
    for k, axis in enumerate("xyz"):
        if "t" + axis in column:
            root_position[:, k] = root[:, column["t" + axis]]
        if "r" + axis in column:
            root_rotation[:, k] = root[:, column["r" + axis]] * to_rad
    angles = {}
    for b in asf.bones:
        if b.dof:
            rows = values.get(b.name)
            angles[b.name] = (np.zeros((n_frames, len(b.dof))) if rows is None
                              else np.array(rows).reshape(n_frames, -1) * to_rad)
    return AmcMotion(source=str(path), frame_numbers=np.array(frame_numbers),
                     root_position=root_position, root_rotation_rad=root_rotation,
                     bone_angles_rad=angles)


# --- conversion to Marionette's vocabulary ----------------------------------------------------

def asf_amc_to_skeleton_motion(asf: AsfSkeleton, amc: AmcMotion, rate_hz: float = 120.0,
                               radius_m: float = DEFAULT_RADIUS_M) -> tuple[Skeleton, Motion]:
    """Express an ASF/AMC solve as a Skeleton and Motion (metres, Z up, C3D world axes).

    Args:
        asf: the skeleton file's content.
        amc: the motion file's content (of this skeleton).
        rate_hz: the frame rate [Hz]; AMC files do not state it (CMU and HDM05 use 120).
        radius_m: capsule radius given to every segment [m] (ASF has no shapes).

    Returns:
        (skeleton, motion): segment "root" (free) then one segment per bone, named after it,
        parents before children; motion rotations as described in the module docstring.

    Raises:
        FileFormatError: the AMC lists bones the ASF lacks or the wrong number of values.
    """
    P = ASF_TO_WORLD
    unit_m = asf.length_unit_m
    wrong = sorted(set(amc.bone_angles_rad) - set(asf.bone_names))
    if wrong:
        raise FileFormatError(f"AMC {amc.source} has bones {wrong} that ASF {asf.source} lacks")
    n_frames = amc.n_frames
    end_asf = {b.name: b.direction * b.length for b in asf.bones}
    end_asf[ROOT_NAME] = np.zeros(3)

    segments = [Segment(
        name=ROOT_NAME, parent=None, offset_m=P @ asf.root_position * unit_m,
        end_m=np.zeros(3), joint=JointType.FREE, radius_m=radius_m)]
    rotations = np.empty((n_frames, len(asf.bones) + 1, 3, 3))
    c_root = _axis_frame(asf.root_orientation_rad, asf.root_axis_order)
    w_root = c_root @ _xyz_rotation(amc.root_rotation_rad) @ c_root.T
    rotations[:, 0] = P @ w_root @ P.T
    for j, b in enumerate(asf.bones, start=1):
        c = b.axis_matrix
        angles_xyz = np.zeros((n_frames, 3))
        values = amc.bone_angles_rad.get(b.name)
        if values is not None:
            if values.shape != (n_frames, len(b.dof)):
                raise FileFormatError(f"AMC {amc.source}: bone {b.name!r} has "
                                      f"{values.shape[-1]} values per frame; the ASF gives it "
                                      f"{len(b.dof)} dofs")
            for k, d in enumerate(b.dof):
                angles_xyz[:, _ROTATION_DOFS.index(d)] = values[:, k]
        local = c @ _xyz_rotation(angles_xyz) @ c.T
        rotations[:, j] = P @ local @ P.T
        offset = end_asf[b.parent] * unit_m
        kind, axis, rng = JointType.BALL, np.array([0.0, 1.0, 0.0]), None
        if len(b.dof) == 1:
            kind = JointType.HINGE
            axis = P @ c[:, _ROTATION_DOFS.index(b.dof[0])]
            if b.limits_rad and b.limits_rad[0][0] < b.limits_rad[0][1]:
                rng = b.limits_rad[0]
        segments.append(Segment(
            name=b.name, parent=b.parent, offset_m=P @ offset, end_m=P @ end_asf[b.name] * unit_m,
            joint=kind, axis=axis, range_rad=rng, radius_m=radius_m))
    skeleton = Skeleton(Path(asf.source).stem or asf.name, tuple(segments))
    motion = Motion(rate_hz, skeleton.segment_names, amc.root_position @ P.T * unit_m,
                    matrix_to_quat(rotations))
    return skeleton, motion
