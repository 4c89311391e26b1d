"""Marker trials (what a capture recorded) and marker sets (what each marker is stuck to)."""

from __future__ import annotations

import logging
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mocap._frozen import frozen_mapping, readonly_array
from mocap.errors import MarkerSetError, TrialError, format_choices

__all__ = [
    "JOINT_REGRESSIONS",
    "SUBJECT_LENGTHS",
    "SUBJECT_MASSES",
    "JointRule",
    "MarkerSet",
    "MarkerSpec",
    "MarkerTrial",
    "builtin_marker_set_names",
    "load_marker_set",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MarkerTrial:
    """Labelled 3D marker trajectories of one capture.

    Attributes:
        names: marker labels, unique, subject prefixes already trimmed.
        positions_m: (T, M, 3) positions [m] in the Z-up world; NaN where a marker is occluded.
        rate_hz: sample rate [Hz].
        source: where the trial came from (a file path, or a description).
        metadata: free-form facts about the source (units and up axis in the file, first frame).
    """

    names: tuple[str, ...]
    positions_m: np.ndarray
    rate_hz: float
    source: str = ""
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        object.__setattr__(self, "names", names)
        try:
            positions = readonly_array(self.positions_m, (-1, 3), "positions_m")
        except ValueError as exc:
            raise TrialError(f"{self.source or 'trial'}: {exc}") from None
        if positions.ndim != 3:
            raise TrialError(
                f"{self.source or 'trial'}: positions_m must be (frames, markers, 3); "
                f"got shape {positions.shape}")
        if positions.shape[1] != len(names):
            raise TrialError(
                f"{self.source or 'trial'}: {len(names)} names but positions_m has "
                f"{positions.shape[1]} markers")
        seen: set[str] = set()
        dupes = sorted({n for n in names if n in seen or seen.add(n)})  # type: ignore[func-returns-value]
        if dupes:
            raise TrialError(f"{self.source or 'trial'}: duplicate marker names {dupes}")
        if not np.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise TrialError(f"{self.source or 'trial'}: rate_hz must be > 0; got {self.rate_hz}")
        if np.isinf(positions).any():
            raise TrialError(f"{self.source or 'trial'}: positions_m holds infinite values")
        object.__setattr__(self, "positions_m", positions)
        object.__setattr__(self, "rate_hz", float(self.rate_hz))
        object.__setattr__(self, "metadata", frozen_mapping(self.metadata))

    @property
    def n_frames(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def n_markers(self) -> int:
        return len(self.names)

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.rate_hz

    def index(self, name: str) -> int:
        """Column of marker `name`; raises MarkerSetError listing the trial's markers."""
        try:
            return self.names.index(name)
        except ValueError:
            raise MarkerSetError(
                f"marker {name!r} is not in {self.source or 'the trial'}; "
                f"it has: {format_choices(self.names)}") from None

    def select(self, names: Sequence[str]) -> MarkerTrial:
        """The same trial with only `names`, in that order (all must exist)."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise MarkerSetError(
                f"markers missing from {self.source or 'the trial'}: {missing}; "
                f"the trial has: {format_choices(self.names)}")
        cols = [self.names.index(n) for n in names]
        return MarkerTrial(tuple(names), self.positions_m[:, cols], self.rate_hz, self.source,
                           dict(self.metadata))

    def frames(self, start: int, stop: int) -> MarkerTrial:
        """Frames [start, stop) of this trial."""
        return MarkerTrial(self.names, self.positions_m[start:stop], self.rate_hz, self.source,
                           dict(self.metadata))

    def visible(self) -> np.ndarray:
        """(T, M) bool: True where the marker was seen."""
        return ~np.isnan(self.positions_m).any(axis=2)


@dataclass(frozen=True)
class MarkerSpec:
    """One marker of a marker set: the segment it is stuck to, its weight, an initial offset.

    Attributes:
        name: marker label.
        segment: skeleton segment name the marker moves with.
        weight: relative weight in fits (> 0).
        offset_m: optional initial guess of the marker's position in the segment frame [m].
    """

    name: str
    segment: str
    weight: float = 1.0
    offset_m: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if not self.name or not self.segment:
            raise MarkerSetError(f"marker spec needs a name and a segment; got {self!r}")
        if not np.isfinite(self.weight) or self.weight <= 0:
            raise MarkerSetError(f"marker {self.name!r}: weight must be > 0; got {self.weight}")
        if self.offset_m is not None:
            off = tuple(float(v) for v in self.offset_m)
            if len(off) != 3 or not all(np.isfinite(off)):
                raise MarkerSetError(
                    f"marker {self.name!r}: offset_m must be three finite numbers [m]; "
                    f"got {self.offset_m!r}")
            object.__setattr__(self, "offset_m", off)
        object.__setattr__(self, "weight", float(self.weight))


# Subject measurements (Vicon Nexus names) that `[joints]` rules read: lengths [m] and masses
# [kg]. C3D files written by Nexus carry them in the PROCESSING group (in millimetres there).
SUBJECT_LENGTHS = tuple(
    f"{side}{name}" for name in ("LegLength", "AsisTrocanterDistance", "KneeWidth",
                                 "AnkleWidth", "ShoulderOffset", "ElbowWidth", "WristWidth",
                                 "HandThickness")
    for side in ("L", "R")) + ("InterAsisDistance", "Height", "MarkerDiameter")
SUBJECT_MASSES = ("Bodymass",)

# Published regressions a `[joints]` entry can name, with the pelvis markers they read.
JOINT_REGRESSIONS = ("hara2016", "harrington2007", "davis1991", "rab2002")
# The regressions of the shoulder (the others place the hip from the pelvis markers).
SHOULDER_REGRESSIONS = ("rab2002",)
_DEFAULT_THORAX = {"c7": "C7", "clav": "CLAV", "t10": "T10", "strn": "STRN"}
# Directions an `offset` rule can take, the body's axes (the estimate reads them in the pelvis
# frame); medial and lateral depend on the side of the joint's segment.
OFFSET_DIRECTIONS = ("medial", "lateral", "anterior", "posterior", "up", "down")
_DEFAULT_PELVIS = {"lasi": "LASI", "rasi": "RASI", "lpsi": "LPSI", "rpsi": "RPSI",
                   "sacr": "SACR"}
_RULE_KINDS = ("midpoint", "chord", "offset", "regression")
_RULE_KEYS = {
    "midpoint": {"midpoint", "sigma_m", "fallback"},
    "chord": {"chord", "plane", "width", "distance_m", "fraction", "plus_m", "sigma_m",
              "fallback"},
    "offset": {"offset", "toward", "width", "distance_m", "fraction", "plus_m", "sigma_m",
               "fallback"},
    "regression": {"regression", "pelvis", "acromion", "thorax", "sigma_m", "fallback"},
}
# Default uncertainty [m] of each kind of source (one standard deviation of the centre):
# the midpoint of two palpated landmarks and a measured width are a few millimetres; the hip
# regressions are validated to 1-2 cm against imaging (Harrington et al. 2007, Hara et al.
# 2016; Davis' is the weakest of the three).
DEFAULT_RULE_SIGMA_M = {"midpoint": 0.006, "chord": 0.008, "offset": 0.008,
                        "hara2016": 0.013, "harrington2007": 0.015, "davis1991": 0.020,
                        "rab2002": 0.015}


@dataclass(frozen=True)
class JointRule:
    """One anatomical source for a joint centre, from a marker set's `[joints]` table.

    The entry is keyed by the segment whose (proximal) joint it places: `l_shank` is the
    left knee, `l_foot` the left ankle, `l_thigh` the left hip.

    Attributes:
        segment: the segment whose joint the rule places.
        kind: "midpoint" (of two markers), "chord" (Plug-in Gait's chord: at `distance` from
            a marker, in the plane of the marker, a wand marker and the parent joint's centre,
            at a right angle to the parent joint), "offset" (a marker moved by a distance
            along a body direction, read in the pelvis frame) or "regression" (a published
            hip or shoulder regression).
        markers: the markers it reads: midpoint (a, b); chord (marker, wand); offset (marker,);
            regression: the pelvis markers in the order lasi, rasi, lpsi, rpsi, sacr ("" when
            not named).
        regression: for a regression, its name (`JOINT_REGRESSIONS`): a hip's from the
            pelvis markers, or `rab2002`, the shoulder 17 % of the distance between the
            acromion markers below this side's (Rab et al. 2002), down the thorax's axis from
            the T10/STRN midpoint to the C7/CLAV midpoint (`markers`: this acromion, the other,
            C7, CLAV, T10, STRN).
        toward: for an offset, the direction (`OFFSET_DIRECTIONS`).
        width: the subject measurement giving the distance (e.g. "KneeWidth": the side's
            `LKneeWidth`/`RKneeWidth`, or the name as given), or "" when `distance_m` is.
        distance_m: a fixed distance [m] (None when from `width`).
        fraction: distance = fraction * width + plus_m [-].
        plus_m: added to the distance [m] (e.g. the marker radius, the centre of a marker
            being that far off the skin).
        sigma_m: the uncertainty of the centre it gives [m].
        fallback: used only when no other rule for the joint applies (a population-typical
            distance where the subject's own measurement may be missing, say).
    """

    segment: str
    kind: str
    markers: tuple[str, ...]
    regression: str = ""
    toward: str = ""
    width: str = ""
    distance_m: float | None = None
    fraction: float = 0.5
    plus_m: float = 0.0
    sigma_m: float = 0.01
    fallback: bool = False

    def __post_init__(self) -> None:
        where = f"[joints] {self.segment}"
        if not isinstance(self.fallback, bool):
            raise MarkerSetError(f"{where}: fallback must be true or false; got "
                                 f"{self.fallback!r}")
        if self.kind not in _RULE_KINDS:
            raise MarkerSetError(f"{where}: unknown rule kind {self.kind!r}; valid: "
                                 f"{format_choices(_RULE_KINDS)}")
        for name in ("fraction", "plus_m", "sigma_m"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value):
                raise MarkerSetError(f"{where}: {name} must be a finite number; got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.sigma_m <= 0:
            raise MarkerSetError(f"{where}: sigma_m must be > 0 [m]; got {self.sigma_m}")
        if self.distance_m is not None:
            if not isinstance(self.distance_m, int | float) or not np.isfinite(self.distance_m) \
                    or self.distance_m < 0:
                raise MarkerSetError(f"{where}: distance_m must be a number >= 0 [m]; got "
                                     f"{self.distance_m!r}")
            object.__setattr__(self, "distance_m", float(self.distance_m))
        if self.kind in ("chord", "offset") and (self.distance_m is None) == (not self.width):
            raise MarkerSetError(f"{where}: a {self.kind} rule needs exactly one of width (a "
                                 "subject measurement, e.g. \"KneeWidth\") or distance_m")
        if self.kind == "offset" and self.toward not in OFFSET_DIRECTIONS:
            raise MarkerSetError(f"{where}: toward must be one of "
                                 f"{format_choices(OFFSET_DIRECTIONS)}; got {self.toward!r}")
        if self.kind == "regression" and self.regression not in JOINT_REGRESSIONS:
            raise MarkerSetError(f"{where}: unknown regression {self.regression!r}; valid: "
                                 f"{format_choices(JOINT_REGRESSIONS)}")

    @property
    def source(self) -> str:
        """A short name of the source for reports ("midpoint LKNE LKNM", "hara2016", ...)."""
        if self.kind == "regression":
            return self.regression
        return f"{self.kind} {' '.join(m for m in self.markers if m)}"

    def measurement_names(self) -> tuple[str, ...]:
        """Subject measurements the rule may read, most specific first (side-prefixed name,
        then the name as given); regressions read the leg length and pelvis widths."""
        side = self.segment[:2]
        prefix = {"l_": "L", "r_": "R"}.get(side, "")
        if self.kind == "regression":
            return tuple(n for n in (f"{prefix}LegLength", "LegLength", "InterAsisDistance",
                                     f"{prefix}AsisTrocanterDistance") if n)
        if not self.width:
            return ()
        return tuple(dict.fromkeys(n for n in (prefix + self.width, self.width) if n))


def _roles(value: Mapping[str, Any], key: str, defaults: Mapping[str, str], where: str
           ) -> tuple[str, ...]:
    """The marker names of a regression's roles (`value[key]` renames some of `defaults`), in
    the defaults' order."""
    given = value.get(key, {})
    if not isinstance(given, Mapping) or sorted(set(given) - set(defaults)):
        raise MarkerSetError(f"{where}: {key} maps roles {list(defaults)} to marker names; "
                             f"got {given!r}")
    names = {**defaults, **{k: str(v) for k, v in given.items()}}
    return tuple(names[r] for r in defaults)


def _rule_from_dict(segment: str, value: Mapping[str, Any], where: str) -> JointRule:
    kinds = [k for k in _RULE_KINDS if k in value]
    if len(kinds) != 1:
        raise MarkerSetError(
            f"{where}: [joints] {segment} needs exactly one of {format_choices(_RULE_KINDS)} "
            f"(e.g. {segment} = {{ midpoint = [\"A\", \"B\"] }}); got keys {sorted(value)}")
    kind = kinds[0]
    bad = sorted(set(value) - _RULE_KEYS[kind])
    if bad:
        raise MarkerSetError(f"{where}: [joints] {segment}: unknown keys {bad} for a {kind} "
                             f"rule; valid: {sorted(_RULE_KEYS[kind])}")
    sigma = value.get("sigma_m")
    common: dict[str, Any] = {"fallback": value.get("fallback", False)}
    for key in ("distance_m", "fraction", "plus_m"):
        if key in value:
            common[key] = value[key]
    if "width" in value:
        if not isinstance(value["width"], str) or not value["width"]:
            raise MarkerSetError(f"{where}: [joints] {segment}: width must name a subject "
                                 f"measurement (e.g. \"KneeWidth\"); got {value['width']!r}")
        common["width"] = value["width"]
    if kind == "midpoint":
        pair = value["midpoint"]
        if not isinstance(pair, list | tuple) or len(pair) != 2 or \
                not all(isinstance(m, str) and m for m in pair) or pair[0] == pair[1]:
            raise MarkerSetError(f"{where}: [joints] {segment}: midpoint takes two marker "
                                 f"names; got {pair!r}")
        markers: tuple[str, ...] = (pair[0], pair[1])
        default_sigma = DEFAULT_RULE_SIGMA_M["midpoint"]
    elif kind == "chord":
        marker, wand = value["chord"], value.get("plane")
        if not isinstance(marker, str) or not isinstance(wand, str) or not marker or not wand:
            raise MarkerSetError(f"{where}: [joints] {segment}: a chord rule takes chord = "
                                 "MARKER and plane = WAND_MARKER (two marker names)")
        markers = (marker, wand)
        default_sigma = DEFAULT_RULE_SIGMA_M["chord"]
    elif kind == "offset":
        marker = value["offset"]
        if not isinstance(marker, str) or not marker:
            raise MarkerSetError(f"{where}: [joints] {segment}: offset takes a marker name")
        markers = (marker,)
        common["toward"] = value.get("toward", "")
        default_sigma = DEFAULT_RULE_SIGMA_M["offset"]
    elif value["regression"] in SHOULDER_REGRESSIONS:
        side = "L" if segment.startswith("l_") else "R"
        other = "R" if side == "L" else "L"
        acromion = value.get("acromion", [f"{side}SHO", f"{other}SHO"])
        if not isinstance(acromion, list | tuple) or len(acromion) != 2 or \
                not all(isinstance(m, str) and m for m in acromion):
            raise MarkerSetError(f"{where}: [joints] {segment}: acromion takes this side's and "
                                 f"the other side's acromion markers; got {acromion!r}")
        thorax = _roles(value, "thorax", _DEFAULT_THORAX, f"{where}: [joints] {segment}")
        markers = (acromion[0], acromion[1], *thorax)
        common["regression"] = str(value["regression"])
        default_sigma = DEFAULT_RULE_SIGMA_M[str(value["regression"])]
    else:
        name = value["regression"]
        markers = _roles(value, "pelvis", _DEFAULT_PELVIS, f"{where}: [joints] {segment}")
        common["regression"] = str(name)
        default_sigma = DEFAULT_RULE_SIGMA_M.get(str(name), 0.02)
    return JointRule(segment, kind, markers,
                     sigma_m=default_sigma if sigma is None else sigma, **common)


def _rules_from_table(table: Any, where: str) -> tuple[JointRule, ...]:
    if not isinstance(table, Mapping):
        raise MarkerSetError(f"{where}: [joints] must be a table keyed by segment")
    rules = []
    for segment, value in table.items():
        entries = value if isinstance(value, list) else [value]
        for entry in entries:
            if not isinstance(entry, Mapping):
                raise MarkerSetError(
                    f"{where}: [joints] {segment} must be a table (or a list of tables), e.g. "
                    f"{segment} = {{ midpoint = [\"A\", \"B\"] }}; got {entry!r}")
            rules.append(_rule_from_dict(str(segment), entry, where))
    return tuple(rules)


# How a marker set's thigh and shank frames are turned about their bones (`MarkerSet`).
KNEE_FRAMES = ("markers", "flexion_axis")


@dataclass(frozen=True)
class MarkerSet:
    """Which segment each marker of a capture protocol is stuck to, and the anatomical rules
    that place joint centres from them.

    Attributes:
        name: the set's name.
        markers: one spec per marker.
        joints: rules from the `[joints]` table (several may place one joint: they are
            combined by their uncertainty); every marker they read is one of `markers`.
        knee_frames: how the thigh and shank frames are turned about their bones (which sets
            the knee's and hip's rotation and ab/adduction, not the flexion):
            "markers" as the marker layout has it (Plug-in Gait's thigh wand is placed for
            that: it defines the knee's plane), or "flexion_axis", onto the knee's flexion
            axis found from the motion (for sets whose thigh and shin markers sit anywhere
            round the bone, as CMU's).
    """

    name: str
    markers: tuple[MarkerSpec, ...]
    joints: tuple[JointRule, ...] = ()
    knee_frames: str = "markers"

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        object.__setattr__(self, "joints", tuple(self.joints))
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise MarkerSetError(f"marker set {self.name!r}: duplicate markers {dupes}")
        if not self.markers:
            raise MarkerSetError(f"marker set {self.name!r} has no markers")
        if self.knee_frames not in KNEE_FRAMES:
            raise MarkerSetError(f"marker set {self.name!r}: knee_frames must be one of "
                                 f"{list(KNEE_FRAMES)}; got {self.knee_frames!r}")
        known = set(names)
        for rule in self.joints:
            unknown = [m for m in rule.markers if m and m not in known]
            # A regression's pelvis roles have defaults; only the ones the set has count.
            if unknown and rule.kind != "regression":
                raise MarkerSetError(
                    f"marker set {self.name!r}: [joints] {rule.segment} reads markers "
                    f"{unknown} that its [markers] table does not list")

    def rules_for(self, segment: str) -> tuple[JointRule, ...]:
        """The `[joints]` rules that place `segment`'s joint."""
        return tuple(r for r in self.joints if r.segment == segment)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.markers)

    def __getitem__(self, name: str) -> MarkerSpec:
        for m in self.markers:
            if m.name == name:
                return m
        raise MarkerSetError(
            f"marker {name!r} is not in marker set {self.name!r}; it has: "
            f"{format_choices(self.names)}")

    def segments(self) -> tuple[str, ...]:
        """Segment names that carry at least one marker, in first-seen order."""
        return tuple(dict.fromkeys(m.segment for m in self.markers))

    def fit_to_trial(self, trial: MarkerTrial) -> tuple[MarkerSet, MarkerTrial]:
        """This set and the trial restricted to the markers both have.

        Markers of the trial that the set does not name are ignored with a note in the log.
        Markers of the set that the trial lacks are an error listing them and what the trial has
        (at most 10 names of each).
        """
        missing = [n for n in self.names if n not in trial.names]
        if missing:
            raise MarkerSetError(
                f"marker set {self.name!r} names markers missing from "
                f"{trial.source or 'the trial'}: {_few(missing)}; the trial has: "
                f"{_few(trial.names)} (`marionette markers check` compares a set with a "
                "trial segment by segment)")
        ignored = [n for n in trial.names if n not in self.names]
        if ignored:
            log.info("ignoring %d markers not in marker set %r: %s", len(ignored), self.name,
                     ", ".join(ignored))
        return self, trial.select(self.names)

    def restricted_to(self, available: Sequence[str]) -> tuple[MarkerSet, tuple[str, ...]]:
        """This set with only the markers in `available` (and the `[joints]` rules that can
        still apply: those whose markers all remain; a regression's first two, its other
        roles having alternatives), and the names it lost.

        Raises:
            MarkerSetError: none of the set's markers is available.
        """
        have = set(available)
        kept = tuple(m for m in self.markers if m.name in have)
        lost = tuple(m.name for m in self.markers if m.name not in have)
        if not kept:
            raise MarkerSetError(
                f"marker set {self.name!r} names none of the markers available "
                f"({_few(available)}); its markers: {_few(self.names)}")
        names = {m.name for m in kept}
        # A regression needs its first two markers (the ASIS pair, the acromion pair); its
        # other roles have alternatives (PSIS or sacrum, T10 or STRN).
        rules = tuple(r for r in self.joints
                      if all(m in names for m in (r.markers[:2] if r.kind == "regression"
                                                  else r.markers) if m))
        return replace(self, markers=kept, joints=rules), lost

    @classmethod
    def from_toml(cls, path: str | Path, name: str | None = None) -> MarkerSet:
        """Read a marker set file.

        Form: a `[markers]` table whose entries are `LFHD = "head"` or
        `RKNE = { segment = "r_thigh", weight = 2.0, offset_m = [0.0, -0.05, 0.0] }`, and an
        optional `[joints]` table keyed by the segment whose joint an entry places:
        `l_shank = { midpoint = ["LKNE", "LKNM"] }`,
        `l_shank = { chord = "LKNE", plane = "LTHI", width = "KneeWidth", plus_m = 0.007 }`,
        `l_upperarm = { offset = "LSHO", toward = "down", width = "ShoulderOffset" }`,
        `l_thigh = { regression = "hara2016" }` (or a list of such tables); see `JointRule`.
        """
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise MarkerSetError(f"cannot read marker set {path}: {exc.strerror}") from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise MarkerSetError(f"{path}: not valid TOML: {exc}") from None
        return cls.from_dict(doc, name or path.stem, source=str(path))

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], name: str, source: str = "") -> MarkerSet:
        where = source or f"marker set {name!r}"
        unknown = sorted(set(doc) - {"markers", "name", "joints", "knee_frames"})
        if unknown:
            raise MarkerSetError(f"{where}: unknown tables {unknown}; valid: ['joints', "
                                 "'knee_frames', 'markers', 'name']")
        table = doc.get("markers")
        if not isinstance(table, Mapping) or not table:
            raise MarkerSetError(f"{where}: needs a non-empty [markers] table")
        specs = []
        for marker, value in table.items():
            if isinstance(value, str):
                specs.append(MarkerSpec(marker, value))
            elif isinstance(value, Mapping):
                bad = sorted(set(value) - {"segment", "weight", "offset_m"})
                if bad or "segment" not in value:
                    raise MarkerSetError(
                        f"{where}: marker {marker!r} has keys {sorted(value)}; valid keys: "
                        "segment (required), weight, offset_m")
                specs.append(MarkerSpec(marker, str(value["segment"]),
                                        float(value.get("weight", 1.0)), value.get("offset_m")))
            else:
                raise MarkerSetError(
                    f"{where}: marker {marker!r} must be a segment name or a table; "
                    f"got {value!r}")
        rules = _rules_from_table(doc.get("joints", {}), where)
        knee_frames = doc.get("knee_frames", "markers")
        if knee_frames not in KNEE_FRAMES:
            raise MarkerSetError(f"{where}: knee_frames must be one of {list(KNEE_FRAMES)}; "
                                 f"got {knee_frames!r}")
        return cls(str(doc.get("name", name)), tuple(specs), rules, knee_frames)


def _few(names: Sequence[str], most: int = 10) -> str:
    """At most `most` names, then how many more."""
    names = list(names)
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def builtin_marker_set_names() -> tuple[str, ...]:
    """Names of the marker sets shipped in mocap/data (`<name>.markers.toml`)."""
    files = resources.files("mocap") / "data"
    return tuple(sorted(p.name.removesuffix(".markers.toml") for p in files.iterdir()
                        if p.name.endswith(".markers.toml")))


def load_marker_set(name_or_path: str | Path) -> MarkerSet:
    """A built-in marker set by name (e.g. "cmu") or a marker-set TOML file by path."""
    text = str(name_or_path)
    if text in builtin_marker_set_names():
        with resources.as_file(resources.files("mocap") / "data" / f"{text}.markers.toml") as p:
            return MarkerSet.from_toml(p, text)
    path = Path(text)
    if path.suffix.lower() == ".toml" or path.exists():
        return MarkerSet.from_toml(path)
    raise MarkerSetError(
        f"unknown marker set {text!r}; built-in sets: {format_choices(builtin_marker_set_names())}"
        " (or give the path of a .toml file)")
