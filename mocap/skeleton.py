"""Skeletons: a tree of rigid segments joined by joints, with landmarks (body-fixed marker points).

Frames: every segment has a frame at its joint. In the rest pose (all joint rotations identity)
every segment frame is parallel to the world frame, so rest offsets, hinge axes and landmark
offsets read directly in world directions (X forward, Y left, Z up) at rest.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from mocap._frozen import readonly_array
from mocap.errors import SkeletonError, format_choices

__all__ = [
    "JointType",
    "Landmark",
    "Segment",
    "Skeleton",
    "TEMPLATE_HEIGHT_M",
    "TEMPLATE_MASS_KG",
    "human_template",
]


class JointType(enum.Enum):
    """How a segment moves relative to its parent."""

    FREE = "free"  # the root: 3 translations + 3 rotations in the world
    BALL = "ball"  # 3 rotational degrees of freedom
    HINGE = "hinge"  # 1 rotational degree of freedom about `Segment.axis`


def _vec3(value: npt.ArrayLike, what: str) -> np.ndarray:
    try:
        arr = readonly_array(value, (3,), what)
    except ValueError as exc:
        raise SkeletonError(str(exc)) from None
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SkeletonError(f"{what} must be three finite numbers; got {value!r}")
    return arr


@dataclass(frozen=True, eq=False)
class Segment:
    """One rigid body of a skeleton.

    Attributes:
        name: unique segment name.
        parent: parent segment name; None for the root.
        offset_m: joint position in the parent frame at rest [m]; for the root, its rest
            position in the world.
        end_m: the bone's far end in this segment's frame [m] (the main child's joint, or the
            tip of a leaf); `Skeleton.bone_lengths_m` is its norm.
        joint: joint type (the root is FREE, others BALL or HINGE).
        axis: hinge axis in the segment frame (unit; used when joint is HINGE).
        range_rad: optional joint range: (lo, hi) angle about the axis for a hinge,
            (0, max) swing-twist angle for a ball joint.
        radius_m: capsule radius of the segment's shape [m].
        capsule_m: (2, 3) capsule end points in the segment frame [m]; None means from the
            joint to `end_m`.
        mass_kg: segment mass [kg], None when unknown.
    """

    name: str
    parent: str | None
    offset_m: np.ndarray
    end_m: np.ndarray
    joint: JointType = JointType.BALL
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    range_rad: tuple[float, float] | None = None
    radius_m: float = 0.04
    capsule_m: np.ndarray | None = None
    mass_kg: float | None = None

    def __post_init__(self) -> None:
        where = f"segment {self.name!r}"
        if not self.name:
            raise SkeletonError("segment name must not be empty")
        object.__setattr__(self, "offset_m", _vec3(self.offset_m, f"{where} offset_m"))
        object.__setattr__(self, "end_m", _vec3(self.end_m, f"{where} end_m"))
        axis = _vec3(self.axis, f"{where} axis")
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:
            raise SkeletonError(f"{where}: hinge axis must be non-zero")
        axis = np.array(axis / norm)
        axis.setflags(write=False)
        object.__setattr__(self, "axis", axis)
        if not isinstance(self.joint, JointType):
            try:
                object.__setattr__(self, "joint", JointType(self.joint))
            except ValueError:
                raise SkeletonError(
                    f"{where}: joint must be one of {[j.value for j in JointType]}; "
                    f"got {self.joint!r}") from None
        if (self.parent is None) != (self.joint is JointType.FREE):
            raise SkeletonError(f"{where}: the root (no parent) and only the root has a free joint")
        if self.range_rad is not None:
            lo, hi = (float(v) for v in self.range_rad)
            if not lo < hi:
                raise SkeletonError(f"{where}: range_rad must be (lo, hi) with lo < hi")
            object.__setattr__(self, "range_rad", (lo, hi))
        if not self.radius_m > 0:
            raise SkeletonError(f"{where}: radius_m must be > 0; got {self.radius_m}")
        object.__setattr__(self, "radius_m", float(self.radius_m))
        if self.capsule_m is not None:
            try:
                cap = readonly_array(self.capsule_m, (2, 3), f"{where} capsule_m")
            except ValueError as exc:
                raise SkeletonError(str(exc)) from None
            if cap.shape != (2, 3):
                raise SkeletonError(f"{where}: capsule_m must be (2, 3); got {cap.shape}")
            object.__setattr__(self, "capsule_m", cap)
        if self.mass_kg is not None:
            if not self.mass_kg > 0:
                raise SkeletonError(f"{where}: mass_kg must be > 0; got {self.mass_kg}")
            object.__setattr__(self, "mass_kg", float(self.mass_kg))

    @property
    def capsule_ends_m(self) -> np.ndarray:
        """(2, 3) capsule end points in the segment frame [m]."""
        if self.capsule_m is not None:
            return self.capsule_m
        return np.stack([np.zeros(3), self.end_m])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Segment):
            return NotImplemented
        arrays_equal = all(
            np.array_equal(getattr(self, k), getattr(other, k))
            for k in ("offset_m", "end_m", "axis"))
        caps_equal = (self.capsule_m is None and other.capsule_m is None) or (
            self.capsule_m is not None and other.capsule_m is not None
            and np.array_equal(self.capsule_m, other.capsule_m))
        return (arrays_equal and caps_equal and self.name == other.name
                and self.parent == other.parent and self.joint == other.joint
                and self.range_rad == other.range_rad and self.radius_m == other.radius_m
                and self.mass_kg == other.mass_kg)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class Landmark:
    """A body-fixed point that a marker is mapped to.

    Attributes:
        marker: the marker's name.
        segment: the segment it is fixed to.
        offset_m: its position in the segment frame [m].
    """

    marker: str
    segment: str
    offset_m: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "offset_m", _vec3(self.offset_m, f"landmark {self.marker!r}"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Landmark):
            return NotImplemented
        return (self.marker == other.marker and self.segment == other.segment
                and np.array_equal(self.offset_m, other.offset_m))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Skeleton:
    """A tree of segments, root first and every parent before its children, with landmarks."""

    name: str
    segments: tuple[Segment, ...]
    landmarks: tuple[Landmark, ...] = ()

    def __post_init__(self) -> None:
        segments = tuple(self.segments)
        landmarks = tuple(self.landmarks)
        object.__setattr__(self, "segments", segments)
        object.__setattr__(self, "landmarks", landmarks)
        if not segments:
            raise SkeletonError(f"skeleton {self.name!r} has no segments")
        seen: list[str] = []
        for i, seg in enumerate(segments):
            if seg.name in seen:
                raise SkeletonError(f"skeleton {self.name!r}: duplicate segment {seg.name!r}")
            if i == 0 and seg.parent is not None:
                raise SkeletonError(
                    f"skeleton {self.name!r}: the first segment ({seg.name!r}) must be the root")
            if i > 0 and seg.parent not in seen:
                raise SkeletonError(
                    f"skeleton {self.name!r}: segment {seg.name!r} has parent {seg.parent!r}, "
                    f"which is not an earlier segment; earlier: {format_choices(seen)}")
            seen.append(seg.name)
        markers = [lm.marker for lm in landmarks]
        if len(set(markers)) != len(markers):
            dupes = sorted({m for m in markers if markers.count(m) > 1})
            raise SkeletonError(f"skeleton {self.name!r}: duplicate landmarks {dupes}")
        for lm in landmarks:
            if lm.segment not in seen:
                raise SkeletonError(
                    f"skeleton {self.name!r}: landmark {lm.marker!r} is on segment "
                    f"{lm.segment!r}, which does not exist; segments: {format_choices(seen)}")

    # --- lookup -------------------------------------------------------------------------
    @property
    def segment_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.segments)

    @property
    def landmark_names(self) -> tuple[str, ...]:
        return tuple(lm.marker for lm in self.landmarks)

    @property
    def root(self) -> Segment:
        return self.segments[0]

    def index(self, segment_name: str) -> int:
        """Position of a segment; raises SkeletonError listing the valid names."""
        for i, s in enumerate(self.segments):
            if s.name == segment_name:
                return i
        raise SkeletonError(
            f"skeleton {self.name!r} has no segment {segment_name!r}; segments: "
            f"{format_choices(self.segment_names)}")

    def segment(self, segment_name: str) -> Segment:
        return self.segments[self.index(segment_name)]

    def landmark(self, marker: str) -> Landmark:
        for lm in self.landmarks:
            if lm.marker == marker:
                return lm
        raise SkeletonError(
            f"skeleton {self.name!r} has no landmark {marker!r}; landmarks: "
            f"{format_choices(self.landmark_names)}")

    def parent_indices(self) -> np.ndarray:
        """(J,) int: index of each segment's parent, -1 for the root."""
        names = self.segment_names
        return np.array([-1 if s.parent is None else names.index(s.parent)
                         for s in self.segments], dtype=int)

    def children(self, segment_name: str) -> tuple[str, ...]:
        self.index(segment_name)
        return tuple(s.name for s in self.segments if s.parent == segment_name)

    def subtree_names(self, segment_name: str) -> tuple[str, ...]:
        """The segment and all its descendants, in the skeleton's order."""
        inside = {segment_name}
        self.index(segment_name)
        for s in self.segments:
            if s.parent in inside:
                inside.add(s.name)
        return tuple(s.name for s in self.segments if s.name in inside)

    # --- geometry -----------------------------------------------------------------------
    def offsets_m(self) -> np.ndarray:
        """(J, 3) rest offsets of each joint in its parent frame [m] (root: rest position)."""
        return np.stack([s.offset_m for s in self.segments])

    def bone_lengths_m(self) -> dict[str, float]:
        """Each segment's joint-to-far-end (child joint or tip) distance [m], by name."""
        return {s.name: float(np.linalg.norm(s.end_m)) for s in self.segments}

    def rest_positions_m(self) -> np.ndarray:
        """(J, 3) world positions of every joint in the rest pose [m]."""
        parents = self.parent_indices()
        out = np.zeros((len(self.segments), 3))
        for j, seg in enumerate(self.segments):
            out[j] = seg.offset_m if parents[j] < 0 else out[parents[j]] + seg.offset_m
        return out

    def rest_landmarks_m(self) -> np.ndarray:
        """(M, 3) world positions of every landmark in the rest pose [m]."""
        joints = self.rest_positions_m()
        return np.array([joints[self.index(lm.segment)] + lm.offset_m
                         for lm in self.landmarks]).reshape(-1, 3)

    def rest_bottoms_m(self) -> np.ndarray:
        """(J,) height of the lowest point of each segment's capsule in the rest pose [m]."""
        joints = self.rest_positions_m()
        return np.array([(joints[j] + s.capsule_ends_m)[:, 2].min() - s.radius_m
                         for j, s in enumerate(self.segments)]).reshape(-1)

    def sole_height_m(self, segments: Iterable[str] | None = None) -> float:
        """Rest height of the lowest capsule point of the named segments (all by default) [m]:
        where the soles are when the skeleton stands in its rest pose.

        Raises:
            SkeletonError: a name is not a segment, or `segments` is empty.
        """
        bottoms = self.rest_bottoms_m()
        if segments is None:
            return float(bottoms.min())
        picked = [self.index(name) for name in segments]
        if not picked:
            raise SkeletonError(f"skeleton {self.name!r}: sole_height_m of no segments")
        return float(bottoms[picked].min())

    def height_m(self) -> float:
        """Rest-pose standing height: top of the highest capsule minus bottom of the lowest [m]."""
        joints = self.rest_positions_m()
        top = max((joints[j] + s.capsule_ends_m)[:, 2].max() + s.radius_m
                  for j, s in enumerate(self.segments))
        return float(top - self.sole_height_m())

    def total_mass_kg(self) -> float | None:
        masses = [s.mass_kg for s in self.segments if s.mass_kg is not None]
        return float(sum(masses)) if len(masses) == len(self.segments) else None

    # --- derived skeletons ----------------------------------------------------------------
    def with_landmarks(self, landmarks: Iterable[Landmark]) -> Skeleton:
        return replace(self, landmarks=tuple(landmarks))

    def with_segments(self, segments: Iterable[Segment]) -> Skeleton:
        return replace(self, segments=tuple(segments))

    def scaled(self, scale_by_segment: Mapping[str, float] | float, name: str | None = None
               ) -> Skeleton:
        """Each segment's geometry (its far end, capsule, the joints and landmarks on it)
        scaled by that segment's factor; masses scale with volume.

        A child's joint offset lives in its parent's frame, so it scales with the parent.
        """
        if isinstance(scale_by_segment, int | float):
            factors = {s.name: float(scale_by_segment) for s in self.segments}
        else:
            unknown = sorted(set(scale_by_segment) - set(self.segment_names))
            if unknown:
                raise SkeletonError(
                    f"scale factors name unknown segments {unknown}; segments: "
                    f"{format_choices(self.segment_names)}")
            factors = {s.name: float(scale_by_segment.get(s.name, 1.0)) for s in self.segments}
        bad = {k: v for k, v in factors.items() if not v > 0}
        if bad:
            raise SkeletonError(f"scale factors must be > 0; got {bad}")
        segments = []
        for s in self.segments:
            k = factors[s.name]
            k_parent = factors[s.parent] if s.parent is not None else k
            segments.append(replace(
                s,
                offset_m=s.offset_m * k_parent,
                end_m=s.end_m * k,
                radius_m=s.radius_m * k,
                capsule_m=None if s.capsule_m is None else s.capsule_m * k,
                mass_kg=None if s.mass_kg is None else s.mass_kg * k**3,
            ))
        landmarks = [replace(lm, offset_m=lm.offset_m * factors[lm.segment])
                     for lm in self.landmarks]
        return Skeleton(name or self.name, tuple(segments), tuple(landmarks))


# --- the built-in human template ------------------------------------------------------------

TEMPLATE_HEIGHT_M = 1.75  # rest-pose height_m() of the template below
TEMPLATE_MASS_KG = 75.0

# Rest pose: a T-pose facing +X, left towards +Y. Joint positions in the world [m].
_JOINTS_M: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, 0.0, 0.94),
    "lumbar": (0.0, 0.0, 1.04),
    "thorax": (0.0, 0.0, 1.19),
    "neck": (0.0, 0.0, 1.44),
    "head": (0.0, 0.0, 1.54),
    "l_clavicle": (0.0, 0.02, 1.39),
    "l_upperarm": (0.0, 0.19, 1.39),
    "l_forearm": (0.0, 0.48, 1.39),
    "l_hand": (0.0, 0.74, 1.39),
    "l_thigh": (0.0, 0.09, 0.94),
    "l_shank": (0.0, 0.09, 0.51),
    "l_foot": (0.0, 0.09, 0.08),
    "l_toes": (0.14, 0.09, 0.02),
}
# (parent, far end in the segment frame, capsule radius, mass fraction (de Leva 1996,
# trunk split over pelvis/lumbar/thorax/clavicles, foot split into foot and toes)).
_SEGMENTS: tuple[tuple[str, str | None, tuple[float, float, float], float, float], ...] = (
    ("pelvis", None, (0.0, 0.0, 0.10), 0.075, 0.1117),
    ("lumbar", "pelvis", (0.0, 0.0, 0.15), 0.085, 0.1633),
    ("thorax", "lumbar", (0.0, 0.0, 0.25), 0.10, 0.1396),
    ("neck", "thorax", (0.0, 0.0, 0.10), 0.05, 0.0100),
    ("head", "neck", (0.0, 0.0, 0.20), 0.09, 0.0594),
    ("l_clavicle", "thorax", (0.0, 0.17, 0.0), 0.04, 0.0100),
    ("l_upperarm", "l_clavicle", (0.0, 0.29, 0.0), 0.045, 0.0271),
    ("l_forearm", "l_upperarm", (0.0, 0.26, 0.0), 0.035, 0.0162),
    ("l_hand", "l_forearm", (0.0, 0.18, 0.0), 0.03, 0.0061),
    ("l_thigh", "pelvis", (0.0, 0.0, -0.43), 0.065, 0.1416),
    ("l_shank", "l_thigh", (0.0, 0.0, -0.43), 0.05, 0.0433),
    ("l_foot", "l_shank", (0.14, 0.0, -0.06), 0.035, 0.0110),
    ("l_toes", "l_foot", (0.05, 0.0, 0.0), 0.02, 0.0027),
)
_CAPSULES_M: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "pelvis": ((0.0, -0.08, 0.0), (0.0, 0.08, 0.0)),
    "thorax": ((0.0, 0.0, 0.05), (0.0, 0.0, 0.18)),
    "head": ((0.01, 0.0, 0.08), (0.01, 0.0, 0.12)),
    "l_foot": ((-0.05, 0.0, -0.045), (0.14, 0.0, -0.045)),
    "l_toes": ((0.0, 0.0, 0.0), (0.05, 0.0, 0.0)),
}
# Rough rest positions of the CMU markers in the world [m]: initial guesses only.
_MARKERS_M: dict[str, tuple[str, tuple[float, float, float]]] = {
    "LFHD": ("head", (0.08, 0.05, 1.65)),
    "LBHD": ("head", (-0.08, 0.05, 1.65)),
    "C7": ("thorax", (-0.07, 0.0, 1.44)),
    "T10": ("thorax", (-0.12, 0.0, 1.22)),
    "CLAV": ("thorax", (0.07, 0.0, 1.39)),
    "STRN": ("thorax", (0.11, 0.0, 1.26)),
    "RBAC": ("thorax", (-0.12, -0.09, 1.30)),
    "LSHO": ("l_clavicle", (0.0, 0.19, 1.44)),
    "LUPA": ("l_upperarm", (-0.04, 0.33, 1.41)),
    "LELB": ("l_upperarm", (-0.03, 0.48, 1.41)),
    "LFRM": ("l_forearm", (0.0, 0.60, 1.42)),
    "LWRA": ("l_forearm", (0.03, 0.74, 1.39)),
    "LWRB": ("l_forearm", (-0.03, 0.74, 1.39)),
    "LFIN": ("l_hand", (0.0, 0.84, 1.41)),
    "LFWT": ("pelvis", (0.07, 0.12, 1.02)),
    "LBWT": ("pelvis", (-0.10, 0.06, 1.04)),
    "LTHI": ("l_thigh", (0.0, 0.16, 0.72)),
    "LKNE": ("l_thigh", (0.0, 0.14, 0.51)),
    "LSHN": ("l_shank", (0.03, 0.14, 0.30)),
    "LANK": ("l_shank", (0.0, 0.13, 0.08)),
    "LHEE": ("l_foot", (-0.07, 0.09, 0.05)),
    "LTOE": ("l_foot", (0.14, 0.09, 0.05)),
    "LMT5": ("l_foot", (0.11, 0.14, 0.03)),
}


def _mirror_name(name: str) -> str:
    if name.startswith("l_"):
        return "r_" + name[2:]
    if name[:1] == "L" and name[1:2].isupper():
        return "R" + name[1:]
    return name


def _mirror(v: Sequence[float]) -> tuple[float, float, float]:
    return (float(v[0]), -float(v[1]), float(v[2]))


def human_template(height_m: float = TEMPLATE_HEIGHT_M, mass_kg: float = TEMPLATE_MASS_KG,
                   name: str = "human") -> Skeleton:
    """The built-in 21-segment human, scaled uniformly to `height_m`, with CMU landmarks.

    Segments: pelvis (root), lumbar, thorax, neck, head, l_/r_clavicle, l_/r_upperarm,
    l_/r_forearm, l_/r_hand, l_/r_thigh, l_/r_shank, l_/r_foot, l_/r_toes; all ball joints.
    """
    if not height_m > 0 or not mass_kg > 0:
        raise SkeletonError(f"template height_m and mass_kg must be > 0; got {height_m}, {mass_kg}")
    k = height_m / TEMPLATE_HEIGHT_M
    rows: list[tuple[str, str | None, tuple[float, float, float], float, float]] = []
    for seg_name, parent, end, radius, frac in _SEGMENTS:
        rows.append((seg_name, parent, end, radius, frac))
        if seg_name.startswith("l_"):
            mirrored_parent = parent if parent is None else _mirror_name(parent)
            rows.append((_mirror_name(seg_name), mirrored_parent, _mirror(end), radius, frac))
    joints = dict(_JOINTS_M)
    joints.update({_mirror_name(n): _mirror(p) for n, p in _JOINTS_M.items() if n.startswith("l_")})
    capsules = dict(_CAPSULES_M)
    capsules.update({_mirror_name(n): (_mirror(a), _mirror(b))
                     for n, (a, b) in _CAPSULES_M.items() if n.startswith("l_")})
    segments = []
    for seg_name, parent, end, radius, frac in rows:
        origin = np.array(joints[seg_name])
        offset = origin if parent is None else origin - np.array(joints[parent])
        cap = capsules.get(seg_name)
        segments.append(Segment(
            name=seg_name,
            parent=parent,
            offset_m=offset * k,
            end_m=np.array(end) * k,
            joint=JointType.FREE if parent is None else JointType.BALL,
            radius_m=radius * k,
            capsule_m=None if cap is None else np.array(cap) * k,
            mass_kg=frac * mass_kg,
        ))
    markers = dict(_MARKERS_M)
    markers.update({_mirror_name(m): (_mirror_name(s), _mirror(p))
                    for m, (s, p) in _MARKERS_M.items() if m.startswith("L")})
    landmarks = [Landmark(m, s, (np.array(p) - np.array(joints[s])) * k)
                 for m, (s, p) in markers.items()]
    order = {n: i for i, n in enumerate(
        "LFHD RFHD LBHD RBHD C7 T10 CLAV STRN RBAC LSHO LUPA LELB LFRM LWRA LWRB LFIN RSHO RUPA "
        "RELB RFRM RWRA RWRB RFIN LFWT RFWT LBWT RBWT LTHI LKNE LSHN LANK LHEE LTOE LMT5 RTHI "
        "RKNE RSHN RANK RHEE RTOE RMT5".split())}
    landmarks.sort(key=lambda lm: order[lm.marker])
    return Skeleton(name, tuple(segments), tuple(landmarks))
