"""The draft's types: a drafted marker, a point left out, the whole draft."""

from __future__ import annotations

from dataclasses import dataclass

from mocap.markers import MarkerSet, MarkerSpec

# Confidence below which a choice is marked REVIEW in the drafted file.
REVIEW_BELOW = 0.7


@dataclass(frozen=True)
class DraftedMarker:
    """One marker of a draft.

    Attributes:
        name: the trial's label.
        segment: the template segment drafted.
        evidence: why, in words.
        confidence: 0-1 (below REVIEW_BELOW: review it).
    """

    name: str
    segment: str
    evidence: str
    confidence: float

    @property
    def review(self) -> bool:
        return self.confidence < REVIEW_BELOW


@dataclass(frozen=True)
class LeftOut:
    """A point of the trial the draft leaves out, and why."""

    name: str
    reason: str


@dataclass(frozen=True)
class MarkerDraft:
    """A drafted marker set and what it rests on.

    Attributes:
        name: the set's name.
        source: the trial it was drafted from.
        markers: the drafted markers, in the trial's order.
        left_out: the points left out.
        notes: remarks on the whole draft (limbs not found, names not used, ...).
        n_frames: frames of the trial.
    """

    name: str
    source: str
    markers: tuple[DraftedMarker, ...]
    left_out: tuple[LeftOut, ...]
    notes: tuple[str, ...]
    n_frames: int

    def marker_set(self) -> MarkerSet:
        """The draft as a MarkerSet (what the drafted TOML loads as)."""
        return MarkerSet(self.name, tuple(MarkerSpec(m.name, m.segment) for m in self.markers))

    def segments(self) -> dict[str, tuple[str, ...]]:
        """Segment -> its drafted markers."""
        out: dict[str, list[str]] = {}
        for m in self.markers:
            out.setdefault(m.segment, []).append(m.name)
        return {k: tuple(v) for k, v in out.items()}
