"""Check a marker set against a trial: per segment the markers it has, how rigid they stay,
markers that slide or swap, and segments left without a frame (`marionette markers check`).

Pure functions on a `MarkerSet` and a `MarkerTrial` (no file I/O): `check_markers` gives a
frozen `MarkerCheck`, `format_check` the plain text the command prints.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap.markers import MarkerSet, MarkerTrial

__all__ = [
    "MarkerCheck",
    "PairSpread",
    "SegmentCheck",
    "Swap",
    "check_markers",
    "format_check",
]

# A segment needs three markers seen to have a frame of its own (two fix a line, not a turn
# about it).
FRAME_MARKERS = 3
# Spread of a pair's distance: its 5-95 percentile range, robust to a few glitch frames.
SPREAD_PERCENTILES = (5.0, 95.0)
# A pair seen together on fewer frames than this gives no spread (too few to tell).
MIN_PAIR_FRAMES = 10
# Typical pair spread [mm] of a segment, by which it is called rigid / soft: markers on a bone
# under noise of about 1 mm and skin motion spread 3-8 mm (CMU 01_01: feet 7, forearms 5); the
# CMU thorax (sternum against spine, breathing) spreads 10-20 mm; more than SOFT is a cluster
# on more than one bone, or bad labels.
RIGID_SPREAD_MM = 8.0
SOFT_SPREAD_MM = 15.0
# A marker slides when the median spread of its pairs exceeds SLIDE_SPREAD_MM and is more than
# SLIDE_RATIO times the typical spread of the segment's pairs without it: a 30 mm move of one
# marker for a tenth of the trial spreads its pairs by about 30 mm while a rigid cluster's
# pairs spread < 5 mm; soft clusters (all pairs spread alike) do not count as sliding.
SLIDE_SPREAD_MM = 10.0
SLIDE_RATIO = 2.5
# Swaps: from one frame to the next, marker A lands nearer B's predicted position than its own
# and B nearer A's (predicted at constant velocity from the two frames before: a wrist moves
# 30-50 mm per frame at 120 Hz, as far as its neighbour is). To be told from noise, each of
# the two must land more than MIN_SWAP_JUMP_M off its own prediction and within SWAP_MARGIN
# of that from the other's.
MIN_SWAP_JUMP_M = 0.010
SWAP_MARGIN = 0.5
# Frames per block of the swap search (bounds memory to ~ block * markers^2).
_SWAP_BLOCK = 256
# Names shown per list in the text, then "and N more".
MOST_NAMES = 10


@dataclass(frozen=True)
class PairSpread:
    """How much the distance of two markers of one segment varies over the trial.

    Attributes:
        a, b: the markers.
        n_frames: frames both were seen.
        spread_mm: 5-95 percentile range of their distance [mm].
        median_mm: median distance [mm].
    """

    a: str
    b: str
    n_frames: int
    spread_mm: float
    median_mm: float


@dataclass(frozen=True)
class Swap:
    """Two markers that exchange places for a run of frames.

    Attributes:
        a, b: the markers.
        frames: (start, stop) runs [frame index, exclusive stop] where they are exchanged; a
            run with no swap back ends at the trial's end.
    """

    a: str
    b: str
    frames: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class SegmentCheck:
    """One segment of the marker set, as the trial shows it.

    Attributes:
        segment: the segment's name.
        markers: the set's markers on it.
        present: those the trial has (seen or not).
        absent: those the trial lacks.
        seen_percent: per marker of `present`, the frames it is seen in [%].
        pairs: spread of every pair seen together on enough frames.
        typical_spread_mm: median pair spread [mm]; None without a pair.
        sliding: (marker, median spread of its pairs [mm]) of markers that slide.
        framed_percent: frames with >= 3 of its markers seen at once [%].
        frame: "own" (>= 3 markers seen), "lost" (the set gives it >= 3, the trial fewer) or
            "joints" (the set gives it fewer than 3: the skeleton's joints frame it).
        fixes: for a segment without its own frame, what would give it one.
    """

    segment: str
    markers: tuple[str, ...]
    present: tuple[str, ...]
    absent: tuple[str, ...]
    seen_percent: tuple[tuple[str, float], ...]
    pairs: tuple[PairSpread, ...]
    typical_spread_mm: float | None
    sliding: tuple[tuple[str, float], ...]
    framed_percent: float
    frame: str
    fixes: tuple[str, ...]

    @property
    def rigidity(self) -> str:
        """"rigid", "soft", "loose" or "-" (no pair), from the typical spread."""
        if self.typical_spread_mm is None:
            return "-"
        if self.typical_spread_mm < RIGID_SPREAD_MM:
            return "rigid"
        return "soft" if self.typical_spread_mm < SOFT_SPREAD_MM else "loose"


@dataclass(frozen=True)
class MarkerCheck:
    """What `check_markers` found.

    Attributes:
        set_name: the marker set's name.
        source: the trial's source.
        n_frames: frames of the trial.
        rate_hz: its rate [Hz].
        segments: one check per segment of the set, in the set's order.
        ignored: the trial's markers the set does not name.
        missing: the set's markers the trial lacks.
        swaps: pairs of markers that swap places.
    """

    set_name: str
    source: str
    n_frames: int
    rate_hz: float
    segments: tuple[SegmentCheck, ...]
    ignored: tuple[str, ...]
    missing: tuple[str, ...]
    swaps: tuple[Swap, ...]

    def segment(self, name: str) -> SegmentCheck:
        """The check of segment `name` (KeyError if the set has no such segment)."""
        for s in self.segments:
            if s.segment == name:
                return s
        raise KeyError(name)

    @property
    def sliding(self) -> tuple[str, ...]:
        return tuple(m for s in self.segments for m, _ in s.sliding)

    @property
    def lost_frames(self) -> tuple[str, ...]:
        """Segments the set frames on their own that the trial leaves without a frame."""
        return tuple(s.segment for s in self.segments if s.frame == "lost")


def _spread(pos: np.ndarray, i: int, j: int, a: str, b: str) -> PairSpread | None:
    d = np.linalg.norm(pos[:, i] - pos[:, j], axis=1)
    d = d[np.isfinite(d)]
    if d.size < MIN_PAIR_FRAMES:
        return None
    lo, hi = np.percentile(d, SPREAD_PERCENTILES)
    return PairSpread(a, b, int(d.size), float(hi - lo) * 1e3, float(np.median(d)) * 1e3)


def _sliding(names: Sequence[str], pairs: Sequence[PairSpread]) -> tuple[tuple[str, float], ...]:
    out = []
    for m in names:
        mine = [p.spread_mm for p in pairs if m in (p.a, p.b)]
        rest = [p.spread_mm for p in pairs if m not in (p.a, p.b)]
        if len(mine) < 2 or not rest:  # needs two others to tell which of a pair moved
            continue
        own, typical = float(np.median(mine)), float(np.median(rest))
        if own > SLIDE_SPREAD_MM and own > SLIDE_RATIO * typical:
            out.append((m, own))
    return tuple(out)


def _fixes(marker_set: MarkerSet, segment: str, present_seen: Sequence[str],
           absent: Sequence[str], static: MarkerTrial | None) -> tuple[str, ...]:
    fixes = []
    if absent:
        in_static = [m for m in absent if static is not None and m in static.names]
        if in_static:
            fixes.append(f"the static trial has {_few(in_static)}: --static carries them in")
        others = [m for m in absent if m not in in_static]
        if others:
            fixes.append(f"a static trial (--static) with {_few(others)} carries them in")
    rules = marker_set.rules_for(segment)
    seen = set(present_seen)
    usable = [r for r in rules if all(m in seen for m in r.markers if m)]
    if usable:
        fixes.append("its [joints] rule places the joint centre as a further point: "
                     + "; ".join(r.source for r in usable))
    else:
        for r in rules:
            lacking = [m for m in r.markers if m and m not in seen]
            fixes.append(f"its [joints] rule {r.source} needs {_few(lacking)}")
        if not rules and len(present_seen) >= 1:
            a = present_seen[0]
            b = present_seen[1] if len(present_seen) > 1 else "B"
            fixes.append(f"a [joints] rule adds the joint centre, e.g. {segment} = "
                         f"{{ midpoint = [\"{a}\", \"{b}\"] }}")
    return tuple(fixes)


def _segment_check(marker_set: MarkerSet, trial: MarkerTrial, segment: str,
                   visible: np.ndarray, static: MarkerTrial | None) -> SegmentCheck:
    markers = tuple(m.name for m in marker_set.markers if m.segment == segment)
    present = tuple(m for m in markers if m in trial.names)
    absent = tuple(m for m in markers if m not in trial.names)
    cols = [trial.names.index(m) for m in present]
    n = max(trial.n_frames, 1)
    seen_percent = tuple((m, 100.0 * float(visible[:, c].sum()) / n)
                         for m, c in zip(present, cols, strict=True))
    seen = [m for m, pct in seen_percent if pct > 0]
    pairs = []
    for k, (a, i) in enumerate(zip(present, cols, strict=True)):
        for b, j in zip(present[k + 1:], cols[k + 1:], strict=True):
            p = _spread(trial.positions_m, i, j, a, b)
            if p is not None:
                pairs.append(p)
    typical = float(np.median([p.spread_mm for p in pairs])) if pairs else None
    framed = 100.0 * float((visible[:, cols].sum(axis=1) >= FRAME_MARKERS).sum()) / n \
        if cols else 0.0
    if len(seen) >= FRAME_MARKERS:
        frame = "own"
    elif len(markers) >= FRAME_MARKERS:
        frame = "lost"
    else:
        frame = "joints"
    lacking = tuple(m for m in markers if m not in seen)
    fixes = () if frame == "own" else _fixes(marker_set, segment, seen, lacking, static)
    return SegmentCheck(segment, markers, present, absent, seen_percent, tuple(pairs), typical,
                        _sliding(present, pairs), framed, frame, fixes)


def _predicted(pos: np.ndarray) -> np.ndarray:
    """(T, M, 3) each frame's position predicted from the two before at constant velocity
    (from the one before where the earlier is not seen; NaN on frame 0)."""
    pred = np.full_like(pos, np.nan)
    pred[1:] = pos[:-1]
    if pos.shape[0] > 2:
        moved = 2 * pos[1:-1] - pos[:-2]
        pred[2:] = np.where(np.isnan(moved), pos[1:-1], moved)
    return pred


def _swaps(trial: MarkerTrial, names: Sequence[str]) -> tuple[Swap, ...]:
    cols = [trial.names.index(m) for m in names]
    pos = trial.positions_m[:, cols]
    pred = _predicted(pos)
    t_total = pos.shape[0]
    crossings: dict[tuple[int, int], list[int]] = {}
    for start in range(1, t_total, _SWAP_BLOCK):
        stop = min(start + _SWAP_BLOCK, t_total)
        cur, want = pos[start:stop], pred[start:stop]
        jump = np.linalg.norm(cur - want, axis=2)  # (t, m): off its own prediction
        cross = np.linalg.norm(cur[:, :, None] - want[:, None, :], axis=3)  # (t, a, b)
        with np.errstate(invalid="ignore"):
            near = (cross < SWAP_MARGIN * jump[:, :, None]) & (jump[:, :, None] > MIN_SWAP_JUMP_M)
        both = near & near.transpose(0, 2, 1)
        for t, a, b in zip(*np.nonzero(np.triu(both, k=1)), strict=True):
            crossings.setdefault((int(a), int(b)), []).append(start + int(t))
    out = []
    for (a, b), frames in sorted(crossings.items()):
        runs = tuple((frames[k], frames[k + 1] if k + 1 < len(frames) else t_total)
                     for k in range(0, len(frames), 2))
        out.append(Swap(names[a], names[b], runs))
    return tuple(out)


def check_markers(marker_set: MarkerSet, trial: MarkerTrial,
                  static: MarkerTrial | None = None) -> MarkerCheck:
    """Check `marker_set` against `trial`.

    Args:
        marker_set: the set (markers per segment, `[joints]` rules).
        trial: the capture (NaN where a marker is occluded).
        static: a static trial of the same subject, if there is one: markers the motion trial
            lacks that it has are named as the fix of a segment without a frame.

    Returns:
        The frozen report; problems (sliding, swaps, lost frames) are findings in it.
    """
    visible = trial.visible()
    segments = tuple(_segment_check(marker_set, trial, seg, visible, static)
                     for seg in marker_set.segments())
    ignored = tuple(n for n in trial.names if n not in marker_set.names)
    missing = tuple(n for n in marker_set.names if n not in trial.names)
    present = [n for n in marker_set.names if n in trial.names]
    return MarkerCheck(marker_set.name, trial.source, trial.n_frames, trial.rate_hz, segments,
                       ignored, missing, _swaps(trial, present) if present else ())


def _few(names: Sequence[str], most: int = MOST_NAMES) -> str:
    """At most `most` names, then how many more."""
    names = list(names)
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


def _runs(frames: Sequence[tuple[int, int]], most: int = 5) -> str:
    text = ", ".join(f"{a}-{b - 1}" for a, b in frames[:most])
    return text + (f" and {len(frames) - most} more" if len(frames) > most else "")


def format_check(check: MarkerCheck) -> str:
    """The report as plain text: a table per segment, then a summary."""
    lines = [f"marker set {check.set_name!r} on {check.source or 'the trial'}: "
             f"{check.n_frames} frames at {check.rate_hz:g} Hz",
             f"(spread: {SPREAD_PERCENTILES[0]:g}-{SPREAD_PERCENTILES[1]:g} percentile range "
             "of a pair's distance over the trial)", ""]
    for s in check.segments:
        spread = "-" if s.typical_spread_mm is None else f"{s.typical_spread_mm:.1f} mm"
        lines.append(f"{s.segment}: {len(s.present)}/{len(s.markers)} markers, frame "
                     f"{s.frame} ({s.framed_percent:.0f} % of frames with >= {FRAME_MARKERS} "
                     f"seen), typical spread {spread} ({s.rigidity})")
        sliding = dict(s.sliding)
        lines.append(f"  {'marker':<10} {'seen %':>7} {'spread mm':>10}  note")
        for m, pct in s.seen_percent:
            mine = [p.spread_mm for p in s.pairs if m in (p.a, p.b)]
            med = f"{np.median(mine):.1f}" if mine else "-"
            note = "slides" if m in sliding else ("never seen" if pct == 0 else "")
            lines.append(f"  {m:<10} {pct:>7.1f} {med:>10}  {note}".rstrip())
        for m in s.absent:
            lines.append(f"  {m:<10} {'-':>7} {'-':>10}  not in the trial")
        if s.frame == "lost":
            lines.append(f"  without a frame: fewer than {FRAME_MARKERS} markers seen")
            lines.extend(f"  fix: {f}" for f in s.fixes)
        lines.append("")
    lines.append("summary:")
    rigid = [s.segment for s in check.segments if s.rigidity == "rigid"]
    loose = [s.segment for s in check.segments if s.rigidity in ("soft", "loose")]
    lines.append(f"  rigid segments: {_few(rigid) or 'none'}")
    if loose:
        lines.append("  soft or loose: " + _few(
            [f"{s.segment} {s.typical_spread_mm:.0f} mm" for s in check.segments
             if s.rigidity in ("soft", "loose")]))
    slides = [f"{m} ({s.segment}, {v:.0f} mm)" for s in check.segments for m, v in s.sliding]
    lines.append(f"  sliding markers: {_few(slides) or 'none'}")
    swaps = [f"{w.a}/{w.b} frames {_runs(w.frames)}" for w in check.swaps]
    lines.append(f"  swapping markers: {'; '.join(swaps[:MOST_NAMES]) or 'none'}"
                 + (f" and {len(swaps) - MOST_NAMES} more" if len(swaps) > MOST_NAMES else ""))
    lost = check.lost_frames
    lines.append(f"  segments without a frame: {_few(lost) or 'none'}")
    by_joints = [s.segment for s in check.segments if s.frame == "joints"]
    if by_joints:
        lines.append(f"  framed by their joints (the set gives them < {FRAME_MARKERS} "
                     f"markers): {_few(by_joints)}")
    lines.append(f"  trial markers the set does not name (ignored): "
                 f"{_few(check.ignored) or 'none'}")
    lines.append(f"  set markers the trial lacks: {_few(check.missing) or 'none'}")
    return "\n".join(lines)
