"""Marker trials (what a capture recorded) and marker sets (what each marker is stuck to)."""

from __future__ import annotations

import logging
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mocap._frozen import frozen_mapping, readonly_array
from mocap.errors import MarkerSetError, TrialError, format_choices

__all__ = [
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


@dataclass(frozen=True)
class MarkerSet:
    """Which segment each marker of a capture protocol is stuck to."""

    name: str
    markers: tuple[MarkerSpec, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "markers", tuple(self.markers))
        names = [m.name for m in self.markers]
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise MarkerSetError(f"marker set {self.name!r}: duplicate markers {dupes}")
        if not self.markers:
            raise MarkerSetError(f"marker set {self.name!r} has no markers")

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
        Markers of the set that the trial lacks are an error listing them and what the trial has.
        """
        missing = [n for n in self.names if n not in trial.names]
        if missing:
            raise MarkerSetError(
                f"marker set {self.name!r} names markers missing from "
                f"{trial.source or 'the trial'}: {missing}; the trial has: "
                f"{format_choices(trial.names)}")
        ignored = [n for n in trial.names if n not in self.names]
        if ignored:
            log.info("ignoring %d markers not in marker set %r: %s", len(ignored), self.name,
                     ", ".join(ignored))
        return self, trial.select(self.names)

    @classmethod
    def from_toml(cls, path: str | Path, name: str | None = None) -> MarkerSet:
        """Read a marker set file.

        Form: a `[markers]` table whose entries are `LFHD = "head"` or
        `RKNE = { segment = "r_thigh", weight = 2.0, offset_m = [0.0, -0.05, 0.0] }`.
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
        unknown = sorted(set(doc) - {"markers", "name"})
        if unknown:
            raise MarkerSetError(f"{where}: unknown tables {unknown}; valid: ['markers', 'name']")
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
        return cls(str(doc.get("name", name)), tuple(specs))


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
