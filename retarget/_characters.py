"""Characters to retarget onto: built-in specs, TOML specs, MuJoCo humanoids, BVH skeletons.

A character is either

- a `CharacterSpec`: scale factors and bone lengths *relative to the actor*, resolved against
  the estimated actor when the stage runs (`actor`, `child`, `giant`, `toon` and user TOML
  files), so `actor` (no factors) is the actor itself; or
- a `Skeleton` of its own (from an MJCF file or a BVH file's skeleton), whose segments are
  matched to the actor's by name or through `RetargetConfig.segment_map`.

TOML spec form (every key optional; unknown keys are an error listing the valid ones)::

    name = "toon"
    description = "big head, long arms, short legs"
    [scale]            # factors, applied in the order all -> group -> segment
    all = 1.0
    head = 1.6         # groups: arms, feet, hands, head, legs, torso
    l_thigh = 0.7      # or any segment name of the human template
    [length_m]         # absolute bone lengths [m]; factor = length / the actor's bone length
    r_shank = 0.40

Groups: `torso` = pelvis, lumbar, thorax, neck and both clavicles (the shoulder girdle); `head`
= the head (group and segment alike); `arms` = upper arms and forearms; `hands` = hands; `legs`
= thighs and shanks; `feet` = feet and toes. A factor scales the segment's bone, capsule and
the landmarks on it; the joints of its children move with it (`Skeleton.scaled`).
"""

from __future__ import annotations

import difflib
import logging
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from mocap._frozen import frozen_mapping
from mocap.errors import RetargetError, format_choices
from mocap.skeleton import JointType, Segment, Skeleton, human_template
from retarget.config import ReadOnlyDict

__all__ = [
    "BUILTIN_CHARACTERS",
    "SCALE_GROUPS",
    "CharacterSpec",
    "builtin_character_names",
    "character_from_mjcf",
    "character_from_skeleton",
    "character_from_toml",
    "load_character",
]

log = logging.getLogger(__name__)

SCALE_GROUPS: Mapping[str, tuple[str, ...]] = frozen_mapping({
    "torso": ("pelvis", "lumbar", "thorax", "neck", "l_clavicle", "r_clavicle"),
    "head": ("head",),
    "arms": ("l_upperarm", "r_upperarm", "l_forearm", "r_forearm"),
    "hands": ("l_hand", "r_hand"),
    "legs": ("l_thigh", "r_thigh", "l_shank", "r_shank"),
    "feet": ("l_foot", "r_foot", "l_toes", "r_toes"),
})
_ALL_KEY = "all"
_TOP_LEVEL_KEYS = ("description", "length_m", "name", "scale")
_TEMPLATE_SEGMENTS = human_template().segment_names
BUILTIN_CHARACTERS = ("actor", "child", "giant", "toon")

# Capsule radius of a body without shapes [m] (the Segment default).
_DEFAULT_RADIUS_M = 0.04
# A body welded to its parent (no joint) becomes a ball joint that may not turn beyond this.
_WELDED_RANGE_RAD = 1e-6


def _where(source: str, name: str) -> str:
    return source or f"character {name!r}"


@dataclass(frozen=True)
class CharacterSpec:
    """A character described relative to the actor it will be retargeted from.

    Factors apply in the order uniform -> group -> segment; a [length_m] entry sets that
    segment's factor to the length over the actor's bone length.

    Attributes:
        name: the character's name.
        uniform_scale: factor of every segment (dimensionless, > 0).
        scale_by_group: factor per group of `SCALE_GROUPS` (applied to the group's segments
            the actor has).
        scale_by_segment: factor per segment.
        length_m_by_segment: absolute bone length per segment [m] (> 0).
        description: free text.
        source: where the spec came from (file path or built-in name).
    """

    name: str
    uniform_scale: float = 1.0
    scale_by_group: Mapping[str, float] = field(default_factory=dict)
    scale_by_segment: Mapping[str, float] = field(default_factory=dict)
    length_m_by_segment: Mapping[str, float] = field(default_factory=dict)
    description: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        where = _where(self.source, self.name)
        if not isinstance(self.name, str) or not self.name:
            raise RetargetError(f"{where}: a character needs a non-empty name")
        object.__setattr__(self, "uniform_scale",
                           _check_positive(self.uniform_scale, f"{where}: uniform scale"))
        unknown = sorted(set(self.scale_by_group) - set(SCALE_GROUPS))
        if unknown:
            raise RetargetError(
                f"{where}: unknown groups {unknown}; groups: {format_choices(SCALE_GROUPS)}")
        for table, values in (("scale", self.scale_by_group), ("scale", self.scale_by_segment),
                              ("length_m", self.length_m_by_segment)):
            for key, value in values.items():
                _check_positive(value, f"{where}: [{table}] {key}")
        both = sorted(set(self.scale_by_segment) & set(self.length_m_by_segment))
        if both:
            raise RetargetError(
                f"{where}: segments {both} are given both a [scale] factor and a [length_m]; "
                "give each segment one of them")
        for attr in ("scale_by_group", "scale_by_segment", "length_m_by_segment"):
            object.__setattr__(self, attr, ReadOnlyDict(
                (k, float(v)) for k, v in sorted(getattr(self, attr).items())))

    def factors(self, actor: Skeleton) -> dict[str, float]:
        """Scale factor of every actor segment (dimensionless).

        Raises:
            RetargetError: the spec names a segment the actor lacks, a group none of whose
                segments the actor has, or a [length_m] segment whose actor bone has zero
                length.
        """
        where = _where(self.source, self.name)
        names = actor.segment_names
        named = sorted(set(self.scale_by_segment) | set(self.length_m_by_segment))
        missing = [s for s in named if s not in names]
        if missing:
            raise RetargetError(
                f"{where} scales segments {missing}, which actor {actor.name!r} lacks; the "
                f"actor has: {format_choices(names)}")
        factors = {s: self.uniform_scale for s in names}
        for group, k in self.scale_by_group.items():
            members = [s for s in SCALE_GROUPS[group] if s in factors]
            if not members:
                raise RetargetError(
                    f"{where} scales group {group!r} ({list(SCALE_GROUPS[group])}), but actor "
                    f"{actor.name!r} has none of its segments; the actor has: "
                    f"{format_choices(names)} (name its segments in [scale] instead)")
            factors.update({s: k for s in members})
        factors.update(self.scale_by_segment)
        lengths = actor.bone_lengths_m()
        for seg, length in self.length_m_by_segment.items():
            if lengths[seg] <= 0.0:
                raise RetargetError(
                    f"{where}: [length_m] {seg} cannot be met: the actor's {seg!r} bone has "
                    "zero length; use a [scale] factor instead")
            factors[seg] = float(length) / lengths[seg]
        return factors

    def resolve(self, actor: Skeleton) -> Skeleton:
        """The character's skeleton: the actor scaled segment by segment (landmarks dropped;
        the stage carries them over from the actor)."""
        return actor.scaled(self.factors(actor), name=self.name).with_landmarks(())

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (for cache keys and reports)."""
        return {"name": self.name, "uniform_scale": self.uniform_scale,
                "scale_by_group": dict(self.scale_by_group),
                "scale_by_segment": dict(self.scale_by_segment),
                "length_m_by_segment": dict(self.length_m_by_segment),
                "description": self.description}


def _check_positive(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or value <= 0:
        raise RetargetError(f"{what} must be a finite number > 0; got {value!r}")
    return float(value)


# --- TOML specs -------------------------------------------------------------------------------

def character_from_toml(doc: Mapping[str, Any] | str, *, name: str | None = None,
                        source: str = "") -> CharacterSpec:
    """A character spec from TOML text or an already parsed TOML table.

    Args:
        doc: TOML text, or its parsed table (see the module docstring for the form).
        name: the character's name when the table has no `name` key.
        source: where it came from, for error messages.

    Raises:
        RetargetError: invalid TOML, unknown keys (the message lists the valid ones), or a
            value that is not a finite number > 0.
    """
    where = source or "character spec"
    if isinstance(doc, str):
        try:
            doc = tomllib.loads(doc)
        except tomllib.TOMLDecodeError as exc:
            raise RetargetError(f"{where}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - set(_TOP_LEVEL_KEYS))
    if unknown:
        raise RetargetError(
            f"{where}: unknown keys {unknown}; valid top-level keys: "
            f"{format_choices(_TOP_LEVEL_KEYS)}")
    spec_name = doc.get("name", name)
    if not isinstance(spec_name, str) or not spec_name:
        raise RetargetError(f"{where}: needs a `name = \"...\"` (a non-empty string)")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise RetargetError(f"{where}: description must be a string; got {description!r}")
    scale_table = _table(doc, "scale", where)
    length_table = _table(doc, "length_m", where)

    groups = sorted(SCALE_GROUPS)
    scale_keys = (_ALL_KEY, *groups, *_TEMPLATE_SEGMENTS)
    for key in scale_table:
        if key not in scale_keys:
            raise RetargetError(
                f"{where}: [scale] key {key!r} is neither a group nor a segment"
                f"{_close(key, scale_keys)}; valid keys: {_ALL_KEY!r}, groups {groups}, segments "
                f"{format_choices(_TEMPLATE_SEGMENTS)}")
    for key in length_table:
        if key not in _TEMPLATE_SEGMENTS:
            raise RetargetError(
                f"{where}: [length_m] key {key!r} is not a segment"
                f"{_close(key, _TEMPLATE_SEGMENTS)}; valid keys (segments): "
                f"{format_choices(_TEMPLATE_SEGMENTS)}")
    values = {k: _check_positive(v, f"{where}: [scale] {k}") for k, v in scale_table.items()}
    lengths = {k: _check_positive(v, f"{where}: [length_m] {k}") for k, v in length_table.items()}

    for seg in lengths:
        if seg in values:
            raise RetargetError(
                f"{where}: segment {seg!r} is in both [scale] and [length_m]; keep one")
    return CharacterSpec(
        spec_name,
        uniform_scale=values.get(_ALL_KEY, 1.0),
        scale_by_group={k: v for k, v in values.items() if k in SCALE_GROUPS},
        scale_by_segment={k: v for k, v in values.items()
                          if k in _TEMPLATE_SEGMENTS and k not in SCALE_GROUPS},
        length_m_by_segment=lengths, description=description, source=source)


def _table(doc: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    table = doc.get(key, {})
    if not isinstance(table, Mapping):
        raise RetargetError(f"{where}: {key!r} must be a table ([{key}]); got {table!r}")
    return table


def _close(key: str, choices: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(key, choices, n=3)
    return f" (did you mean {', '.join(repr(c) for c in close)}?)" if close else ""


def builtin_character_names() -> tuple[str, ...]:
    """Names of the characters shipped in retarget/characters (`<name>.toml`)."""
    files = resources.files("retarget") / "characters"
    return tuple(sorted(p.name.removesuffix(".toml") for p in files.iterdir()
                        if p.name.endswith(".toml")))


def load_character(name_or_path: str | Path) -> CharacterSpec | Skeleton:
    """A built-in character by name, or a character file by path.

    Args:
        name_or_path: "actor", "child", "giant", "toon", or the path of a `.toml` spec or a
            MuJoCo `.xml`/`.mjcf` humanoid. A BVH file's skeleton is read by the pipeline
            (`mocap.io.bvh.read_bvh`) and passed through `character_from_skeleton`.

    Raises:
        RetargetError: unknown name, unreadable or invalid file.
    """
    text = str(name_or_path)
    if text in builtin_character_names():
        resource = resources.files("retarget") / "characters" / f"{text}.toml"
        return character_from_toml(resource.read_text(encoding="utf-8"), name=text,
                                   source=f"built-in character {text!r}")
    path = Path(text)
    suffix = path.suffix.lower()
    if suffix == ".toml":
        try:
            body = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise RetargetError(f"cannot read character {path}: {exc.strerror or exc}") from None
        return character_from_toml(body, name=path.stem, source=str(path))
    if suffix in (".xml", ".mjcf"):
        return character_from_mjcf(path)
    if suffix == ".bvh":
        raise RetargetError(
            f"{path}: read BVH characters with mocap.io.bvh.read_bvh and pass the skeleton to "
            "retarget.character_from_skeleton (the retarget stage reads no BVH itself)")
    raise RetargetError(
        f"unknown character {text!r}; built-in characters: "
        f"{format_choices(builtin_character_names())} (or the path of a .toml spec or a MuJoCo "
        ".xml file)")


# --- skeletons of their own -------------------------------------------------------------------

def character_from_skeleton(skeleton: Skeleton, *, name: str | None = None) -> Skeleton:
    """A character from any skeleton (e.g. a BVH file's, read by `mocap.io.bvh.read_bvh`).

    The skeleton's rest pose is its pose with every joint rotation at identity; its landmarks
    are dropped (the stage carries the actor's over). Segments are matched to the actor's by
    name or through `RetargetConfig.segment_map`.
    """
    if not isinstance(skeleton, Skeleton):
        raise RetargetError(f"character_from_skeleton needs a Skeleton; got {type(skeleton)}")
    return replace(skeleton, name=name or skeleton.name, landmarks=())


def _volume_m3(kind: int, size: np.ndarray) -> float:
    r = float(size[0])
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return 4.0 / 3.0 * math.pi * r**3
    if kind == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
        return math.pi * r**2 * 2.0 * float(size[1]) + 4.0 / 3.0 * math.pi * r**3
    if kind == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        return math.pi * r**2 * 2.0 * float(size[1])
    if kind == int(mujoco.mjtGeom.mjGEOM_BOX):
        return 8.0 * float(np.prod(size[:3]))
    if kind == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return 4.0 / 3.0 * math.pi * float(np.prod(size[:3]))
    return 0.0


def _geom_capsule(kind: int, size: np.ndarray, centre: np.ndarray, rot: np.ndarray
                  ) -> tuple[np.ndarray, float]:
    """Capsule end points (world, at qpos0) and radius approximating one geom."""
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return np.stack([centre, centre]), float(size[0])
    if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        half = float(size[1]) * rot[:, 2]
        return np.stack([centre - half, centre + half]), float(size[0])
    # Box or ellipsoid: a capsule along the longest half-size, as thick as the thinnest one
    # (so a foot box keeps its sole where it is).
    half_sizes = np.asarray(size[:3], dtype=float)
    k = int(np.argmax(half_sizes))
    radius = float(np.min(half_sizes))
    half = max(float(half_sizes[k]) - radius, 0.0) * rot[:, k]
    return np.stack([centre - half, centre + half]), radius


_SHAPES = tuple(int(k) for k in (
    mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID))


def character_from_mjcf(source: str | Path, *, name: str | None = None,
                        root_body: str | None = None) -> Skeleton:
    """A character skeleton from a MuJoCo humanoid (MJCF), one segment per body.

    The model is compiled by MuJoCo and read at `qpos0`, which is taken as the rest pose:
    segment frames are parallel to the world there (so a body's `quat` is folded into the
    offsets and hinge axes). Per body: the offset is its origin relative to its parent's, the
    joint is FREE for the root, HINGE for one hinge (axis and range from the file), BALL for a
    ball joint or two or three hinges, and a near-locked BALL for a body welded to its parent;
    the bone end is the origin of the child with the largest subtree (a leaf's: the far tip of
    its shape); the capsule and radius come from its largest geom (spheres, capsules,
    cylinders; boxes and ellipsoids as a capsule along their longest axis); the mass is the
    body's mass.

    Args:
        source: MJCF text (starting with "<") or the path of an MJCF file.
        name: the character's name (default: the file name, or "mjcf").
        root_body: the body that is the character's root (default: the only body with a free
            joint among the world's children, or the world's only child).

    Raises:
        RetargetError: the file cannot be read or compiled, a body has no name, a joint kind is
            unsupported (slide, or a free joint below the root), or the root is ambiguous.
    """
    is_text = isinstance(source, str) and source.lstrip().startswith("<")
    where = "MJCF text" if is_text else str(source)
    try:
        model = (mujoco.MjModel.from_xml_string(str(source)) if is_text
                 else mujoco.MjModel.from_xml_path(str(source)))
    except (ValueError, OSError) as exc:
        raise RetargetError(f"{where}: MuJoCo cannot load it: {exc}") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    body_names = [model.body(i).name for i in range(model.nbody)]
    parents = np.asarray(model.body_parentid, dtype=int)
    world_children = [i for i in range(1, model.nbody) if parents[i] == 0]
    root = _mjcf_root(model, body_names, world_children, root_body, where)
    included = [root]
    for i in range(root + 1, model.nbody):  # MuJoCo numbers bodies depth first
        if parents[i] in included:
            included.append(i)
    for i in included:
        if not body_names[i]:
            raise RetargetError(
                f"{where}: body #{i} (child of {body_names[parents[i]] or 'an unnamed body'!r}) "
                "has no name; name every body of the character")

    subtree = {i: 1 for i in included}
    for i in reversed(included[1:]):
        subtree[int(parents[i])] += subtree[i]
    xpos = np.array(data.xpos)
    xmat = np.array(data.xmat).reshape(-1, 3, 3)
    geom_xpos = np.array(data.geom_xpos)
    geom_xmat = np.array(data.geom_xmat).reshape(-1, 3, 3)

    segments = []
    for i in included:
        origin = xpos[i]
        children = [c for c in included if parents[c] == i]
        capsule: np.ndarray | None = None
        radius = 0.0
        geoms = [g for g in range(model.ngeom)
                 if model.geom_bodyid[g] == i and int(model.geom_type[g]) in _SHAPES]
        if geoms:
            g = max(geoms, key=lambda k: _volume_m3(int(model.geom_type[k]), model.geom_size[k]))
            ends, radius = _geom_capsule(int(model.geom_type[g]), model.geom_size[g],
                                         geom_xpos[g], geom_xmat[g])
            capsule = ends - origin
        if children:
            main = max(children, key=lambda c: subtree[c])  # first of the largest on ties
            end = xpos[main] - origin
        elif capsule is not None:
            far = capsule[int(np.argmax(np.linalg.norm(capsule, axis=1)))]
            norm = float(np.linalg.norm(far))
            end = far * (1.0 + radius / norm) if norm > 1e-9 else np.zeros(3)
        else:
            end = np.zeros(3)
        joint, axis, rng = _mjcf_joint(model, i, xmat[i], is_root=i == root,
                                       body_name=body_names[i], where=where)
        mass = float(model.body_mass[i])
        segments.append(Segment(
            name=body_names[i],
            parent=None if i == root else body_names[int(parents[i])],
            offset_m=origin if i == root else origin - xpos[int(parents[i])],
            end_m=end,
            joint=joint,
            axis=axis,
            range_rad=rng,
            radius_m=radius if radius > 0 else _DEFAULT_RADIUS_M,
            capsule_m=capsule,
            mass_kg=mass if mass > 0 else None,
        ))
    default_name = "mjcf" if is_text else Path(str(source)).stem
    return Skeleton(name or default_name, tuple(segments))


def _mjcf_root(model: mujoco.MjModel, body_names: list[str], world_children: list[int],
               root_body: str | None, where: str) -> int:
    if root_body is not None:
        if root_body not in body_names[1:]:
            raise RetargetError(
                f"{where}: no body {root_body!r}; bodies: {format_choices(body_names[1:])}")
        return body_names.index(root_body)
    free = [i for i in world_children
            if any(int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)
                   for j in range(model.njnt) if model.jnt_bodyid[j] == i)]
    if len(free) == 1:
        return free[0]
    if len(world_children) == 1:
        return world_children[0]
    if not world_children:
        raise RetargetError(f"{where}: the model has no bodies")
    raise RetargetError(
        f"{where}: cannot tell which body is the character's root; pass root_body= one of "
        f"{format_choices(body_names[i] for i in world_children)}")


def _mjcf_joint(model: mujoco.MjModel, body_id: int, rot: np.ndarray, *, is_root: bool,
                body_name: str, where: str
                ) -> tuple[JointType, np.ndarray, tuple[float, float] | None]:
    """Joint type, hinge axis (segment frame = world axes at qpos0) and range of one body."""
    joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body_id]
    kinds = [int(model.jnt_type[j]) for j in joints]
    free, ball, slide, hinge = (int(k) for k in (
        mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_SLIDE,
        mujoco.mjtJoint.mjJNT_HINGE))
    default_axis = np.array([0.0, 1.0, 0.0])
    if is_root:
        return JointType.FREE, default_axis, None
    if free in kinds:
        raise RetargetError(
            f"{where}: body {body_name!r} has a free joint but is not the root; a character is "
            "one tree with a single free root")
    if slide in kinds:
        raise RetargetError(
            f"{where}: body {body_name!r} has a slide joint; characters have rotational joints "
            "only (hinge or ball)")
    if not joints:
        log.info("%s: body %r is welded to its parent; it becomes a locked ball joint", where,
                 body_name)
        return JointType.BALL, default_axis, (0.0, _WELDED_RANGE_RAD)
    if kinds == [hinge]:
        j = joints[0]
        axis = rot @ np.asarray(model.jnt_axis[j], dtype=float)
        rng = None
        if model.jnt_limited[j]:
            lo, hi = (float(v) for v in model.jnt_range[j])
            rng = (lo, hi) if lo < hi else None
        return JointType.HINGE, axis, rng
    if kinds == [ball] and model.jnt_limited[joints[0]]:
        hi = float(model.jnt_range[joints[0]][1])
        return JointType.BALL, default_axis, (0.0, hi) if hi > 0 else None
    return JointType.BALL, default_axis, None
