"""Characters to retarget onto, as vocabulary: a spec relative to the actor, or a skeleton.

A character is either

- a `CharacterSpec`: scale factors and bone lengths *relative to the actor*, resolved against
  the estimated actor when the retarget stage runs (the built-in `actor`, `child`, `giant`,
  `toon` and user TOML files), so `actor` (no factors) is the actor itself; or
- a `Skeleton` of its own (from an MJCF file or a BVH file's skeleton), whose segments are
  matched to the actor's by name or through `RetargetConfig.segment_map`.

This module reads no file: `mocap.io.character.load_character` finds and reads character files
(built-in names included) and returns what is defined here.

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
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from mocap._frozen import ReadOnlyDict, frozen_mapping
from mocap.errors import RetargetError, format_choices
from mocap.skeleton import Skeleton, human_template

__all__ = [
    "SCALE_GROUPS",
    "CharacterSpec",
    "character_from_skeleton",
    "character_from_toml",
]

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


def character_from_skeleton(skeleton: Skeleton, *, name: str | None = None) -> Skeleton:
    """A character from any skeleton (e.g. a BVH file's, read by `mocap.io.bvh.read_bvh`).

    The skeleton's rest pose is its pose with every joint rotation at identity; its landmarks
    are dropped (the stage carries the actor's over). Segments are matched to the actor's by
    name or through `RetargetConfig.segment_map`.
    """
    if not isinstance(skeleton, Skeleton):
        raise RetargetError(f"character_from_skeleton needs a Skeleton; got {type(skeleton)}")
    return replace(skeleton, name=name or skeleton.name, landmarks=())

