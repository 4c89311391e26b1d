"""Draft a marker set for a trial of an unknown layout (`marionette markers draft`).

From the positions alone: markers grouped into rigid clusters by how constant their pairwise
distances stay (`_clusters`, spectral clustering after Kirk et al. 2005), the clusters joined
into a tree by the joints between them (`_joints`, `_tree`), the tree's parts named after the
template's segments (`_label`: legs and arms as the two pairs of alike limbs, pelvis and
thorax where they hang, the head beyond the thorax; left and right from the body's own axes
and, when allowed, from the names; bones along each limb by where their markers lie and what
they stay rigid with). Points seen too rarely, still in the room, rigid with nothing, or
outside the body (below the floor, near no marker) are left out with a note; clusters and
drafted segments are kept rigid (a marker far less rigid with its segment than the segment is
within itself moves to the one it is rigid with, `_clusters.loose_members`). A trial of
several subjects (name prefixes `Human1:` `Human2:`, or bodies far apart) is refused unless
`prefix` picks one. `format_draft` writes the result as a marker-set TOML with a comment
per marker (segment, evidence, confidence; REVIEW below `REVIEW_BELOW`).

Pure functions (no file I/O): `draft_marker_set(trial, static) -> MarkerDraft`.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from mocap.draft._names import common_prefix, subject_prefixes
from mocap.draft._toml import format_draft
from mocap.draft._types import REVIEW_BELOW, DraftedMarker, LeftOut, MarkerDraft
from mocap.errors import MarkerSetError
from mocap.markers import MarkerTrial

if TYPE_CHECKING:
    from mocap.draft._distances import PairStats
    from mocap.draft._label import Choice

__all__ = [
    "MIN_FRAMES",
    "MIN_MARKERS",
    "REVIEW_BELOW",
    "DraftedMarker",
    "LeftOut",
    "MarkerDraft",
    "common_prefix",
    "draft_marker_set",
    "format_draft",
    "subject_prefixes",
]

# Frames a trial needs: the spread of a distance needs poses to spread over (10 frames is
# 0.1 s at 100 Hz; a joint has to move in them).
MIN_FRAMES = 10
# Markers a trial needs seen: two legs of one marker each and a pelvis of three.
MIN_MARKERS = 6
# A marker seen on fewer than this fraction of the frames (or fewer than MIN_FRAMES of the
# frames sampled) is left out: too little to tell what it moves with.
MIN_SEEN = 0.10
# A marker whose most rigid partner spreads more than this [m] is rigid with nothing (a ghost,
# a dropped wand): body markers keep one partner within 5-20 mm (finger to wrist, acromion to
# sternum); a point still in the room spreads by the body's whole travel.
GHOST_SPREAD_M = 0.04
# ... unless it spreads at most GHOST_ON_BODY_SPREAD_M [m] to that partner and stays on the
# body: its nearest marker within ON_BODY_M [m] on 95 % of the frames. An acromion rides the
# shoulder girdle's shrug over a roll on the floor (numediart 03_rolling: LRAC 55 mm against
# the upper arm and the thorax, LLAC 44 mm) but never leaves them (nearest marker 134 mm at
# the 95th percentile); the ghosts leave the body (a random walk, a marker fallen off a foot,
# a reflection: nearest marker 191-1540 mm at the 95th percentile in the bench's trials) or
# spread more (a flicker by a foot: 89-113 mm, left out as seen too rarely anyway).
GHOST_ON_BODY_SPREAD_M = 0.08
ON_BODY_M = 0.15
# A marker whose distances to the others spread less than this fraction of the trial's
# markers' (medians over partners) was seen only while the body held still: rigid with
# everything, the motion cannot tell what it moves with (numediart 03_rolling: LR_FME and
# LR_FM5, seen on 18 % of the frames, spread 12-15 mm to every marker, the trial's markers
# 377 mm; the least moving trial of the bench, HDM05 bd, spreads 62 mm, its least moving
# point 40 mm). Only where the trial's markers spread more than BODY_MOVES_M.
STILL_SEEN_RATIO = 0.2
# A marker that moves less than this [m] (95th percentile distance from its median place)
# while the trial's markers move more than BODY_MOVES_M is still in the room.
STILL_IN_ROOM_M = 0.005
BODY_MOVES_M = 0.05
# ... unless two other still markers stay within this distance [m] of it (median): a planted
# foot (its heel, ankle and toe markers lie 5-20 cm apart) keeps still through a short trial
# while the arms move; a reflection in the room lies apart from the body, a marker fallen by
# a foot stays still while the foot moves on.
PLANTED_NEAR_M = 0.25
# A planted foot's markers move less than this [m] (95th percentile from their median place:
# skin and noise), a foot that steps on moves by its step.
PLANTED_MOVES_M = 0.02
# Two markers this close [m] on every frame (median and spread) are one point recorded twice
# (HDM05's `*0`-`*2` repeat LFWT, CLAV, LFHD; hybrid systems record each marker once per
# system).
COPY_M = 0.001
# A point whose nearest other marker lies farther than this [m] (median distance) is near no
# body part: on a body every marker has a neighbour within 5-15 cm (foot to foot, knee to
# thigh, a lone head marker to the clavicles 20-25 cm ...)
OUTSIDE_NEAR_M = 0.20
# ... and when it also lies this much [m] (median height) below the floor, it is under it: a
# computed point (Plug-in Gait's LTIA, a tibia axis point 186 mm below the floor in c3d.org
# sample_04), not a marker on the skin. A sole marker lies at most 1-2 cm below the floor.
BELOW_FLOOR_M = 0.05
# The floor [m]: the lab's z = 0, or the lowest marker that has a neighbour where that lies
# lower (a lab whose origin is above its floor). Not the lowest marker alone: a sparse set's
# feet lie 20-25 cm from every other marker (c3d.org sample_24: 8 markers, feet 242 mm from
# the nearest, the lowest with a neighbour the knees 0.57 m up).
LAB_FLOOR_M = 0.0
# Markers whose median distance is at most this [m] are on one body (a body's markers lie
# 5-40 cm from their nearest neighbour: a lone head marker 20-25 cm from the clavicles, a foot
# 30-40 cm from the knee in a sparse set) ...
SAME_BODY_M = 0.6
# ... and groups of this many markers or more that no such link joins are separate bodies
# (as `_names.SUBJECT_MIN_MARKERS`: a body's worth of markers).
BODY_MIN_MARKERS = 12
# A marker only the static trial has takes the segment of its nearest drafted marker when it
# is at most this far [m] from it (in the static trial's median pose).
STATIC_NEAREST_M = 0.15


def _where(trial: MarkerTrial) -> str:
    return trial.source or "the trial"


def draft_marker_set(trial: MarkerTrial, static: MarkerTrial | None = None, *,
                     use_names: bool = True, name: str = "draft", prefix: str | None = None
                     ) -> MarkerDraft:
    """Propose which template segment each marker of `trial` is on.

    Args:
        trial: a motion trial (the joints must move: a walk, a jump, a range of motion).
        static: a standing trial of the same subject and layout; markers only it has join the
            segment of their nearest drafted marker (for review).
        use_names: let the names' left/right conventions vote on sides (the body's own axes
            decide alone when False).
        name: the drafted set's name.
        prefix: draft only the markers whose names start with this (one subject of a file
            that holds several, `Human1:`); the draft lists only those, under their full names.

    Raises:
        MarkerSetError: too few frames or markers, no pair of limbs found in the motion,
            several subjects in the trial and no `prefix`, or no marker with the `prefix`.
    """
    if prefix:
        trial, static, note = _one_subject(trial, static, prefix)
    else:
        _refuse_several_subjects(trial)
    with warnings.catch_warnings():
        # Markers unseen on a frame make NaN means and medians there: expected, not news.
        warnings.simplefilter("ignore", RuntimeWarning)
        draft = _draft(trial, static, use_names, name)
    if prefix:
        draft = replace(draft, notes=(note, *draft.notes))
    return draft


def _one_subject(trial: MarkerTrial, static: MarkerTrial | None, prefix: str
                 ) -> tuple[MarkerTrial, MarkerTrial | None, str]:
    """The trial (and the static trial) cut to the markers named with `prefix`."""
    names = [n for n in trial.names if n.startswith(prefix)]
    if not names:
        found = subject_prefixes(trial.names)
        raise MarkerSetError(
            f"{_where(trial)}: no marker name starts with --prefix {prefix!r}; "
            + (f"the subjects' prefixes are {', '.join(map(repr, found))}" if found else
               f"its names carry no subject prefix ({', '.join(trial.names[:4])}, ...)"))
    others = trial.n_markers - len(names)
    cut = trial.select(names)
    if static is not None:
        static = static.select([n for n in static.names if n.startswith(prefix)])
    rest = [p for p in subject_prefixes(trial.names) if p != prefix]
    note = (f"only the {len(names)} markers named {prefix}*: {others} other markers of the "
            "trial not drafted" + (f" (subjects {', '.join(rest)})" if rest else ""))
    return cut, static, note


def _refuse_several_subjects(trial: MarkerTrial) -> None:
    found = subject_prefixes(trial.names)
    if len(found) < 2:
        return
    counts = {p: sum(n.startswith(p) for n in trial.names) for p in found}
    raise MarkerSetError(
        f"{_where(trial)}: {len(found)} subjects in one trial (marker-name prefixes "
        + ", ".join(f"{p!r} ({counts[p]} markers)" for p in found)
        + "); a marker set drafts one body: choose one with --prefix "
        f"(`marionette markers draft TRIAL --prefix {found[0]}`, or prefix= in "
        "draft_marker_set) and draft each subject on its own")


def _draft(trial: MarkerTrial, static: MarkerTrial | None, use_names: bool, name: str
           ) -> MarkerDraft:
    from mocap.draft._distances import pair_stats
    from mocap.draft._names import name_sides

    where = _where(trial)
    if trial.n_frames < MIN_FRAMES:
        raise MarkerSetError(f"{where}: {trial.n_frames} frames; drafting a marker set needs "
                             f">= {MIN_FRAMES} frames of motion (joints moving)")
    stats = pair_stats(trial.positions_m)
    left_out: dict[int, str] = {}
    sampled_seen = np.isfinite(stats.positions_m).all(axis=2).sum(axis=0)
    for i, n in enumerate(trial.names):
        if use_names and n.startswith("*"):
            left_out[i] = "unlabelled point (its name starts with '*')"
        elif stats.seen[i] < MIN_SEEN or sampled_seen[i] < MIN_FRAMES:
            left_out[i] = (f"seen on {100 * stats.seen[i]:.0f} % of the frames (< "
                           f"{100 * MIN_SEEN:.0f} %): too little to tell what it moves with")
    _still_in_room(trial, left_out)
    _seen_still(stats, [i for i in range(trial.n_markers) if i not in left_out], left_out)
    kept = [i for i in range(trial.n_markers) if i not in left_out]
    spread = stats.spread_m.copy()
    np.fill_diagonal(spread, np.inf)
    on_body = _nearest_p95_m(stats, kept)
    for k, i in enumerate(kept):
        partners = [j for j in kept if j != i]
        best = float(np.min(spread[i, partners])) if partners else np.inf
        if best > GHOST_SPREAD_M and not (best <= GHOST_ON_BODY_SPREAD_M and
                                          on_body[k] <= ON_BODY_M):
            left_out[i] = ("rigid with no other marker (its most rigid partner's distance "
                           f"spreads {best * 1000:.0f} mm > {GHOST_SPREAD_M * 1000:.0f} mm): "
                           "a ghost or a dropped marker")
    kept = [i for i in range(trial.n_markers) if i not in left_out]
    _outside_body(trial, stats, kept, left_out)
    kept = [i for i in range(trial.n_markers) if i not in left_out]
    if len(kept) < MIN_MARKERS:
        raise MarkerSetError(
            f"{where}: {len(kept)} markers usable of {trial.n_markers}; drafting a marker set "
            f"needs >= {MIN_MARKERS} markers seen on >= {100 * MIN_SEEN:.0f} % of the frames "
            "and moving with the body")
    _refuse_separate_bodies(trial, stats, kept)
    twins = _copies(stats, kept)
    choices, notes = _choose(trial, stats, [i for i in kept if i not in twins], use_names)
    for i in kept:
        if i not in choices and i not in twins:
            left_out[i] = "on no limb or trunk part of the cluster tree"
    markers = []
    for i in kept:
        if i in choices:
            c = choices[i]
            markers.append(DraftedMarker(trial.names[i], c.segment, c.evidence, c.confidence))
        elif i in twins and twins[i] in choices:
            c = choices[twins[i]]
            markers.append(DraftedMarker(trial.names[i], c.segment,
                                         f"a copy of {trial.names[twins[i]]} (the same point "
                                         "on every frame)", c.confidence))
    if use_names:
        markers = _mirror_consistent(markers)
    markers = _rigid_segments(trial, stats, markers)
    if not use_names:
        notes.append("names not used: sides from the body's own axes only")
    else:
        sides = name_sides(trial.names)
        if not any(sides):
            notes.append("no left/right names found: sides from the body's own axes only")
    if static is not None:
        markers += _static_only(static, markers)
    return MarkerDraft(name, trial.source, tuple(markers),
                       tuple(LeftOut(trial.names[i], r) for i, r in sorted(left_out.items())),
                       tuple(notes), trial.n_frames)


def _seen_still(stats: PairStats, kept: list[int], left_out: dict[int, str]) -> None:
    """Markers rigid with every other (STILL_SEEN_RATIO of the trial's spread) are left out:
    seen only on frames where the body held still, their spreads say nothing."""
    if len(kept) < MIN_MARKERS:
        return
    s = stats.spread_m[np.ix_(kept, kept)].copy()
    np.fill_diagonal(s, np.nan)
    s[~np.isfinite(s)] = np.nan
    with np.errstate(all="ignore"):
        per = np.nanmedian(s, axis=1)
    typical = _nanmedian(per)
    if not np.isfinite(typical) or typical < BODY_MOVES_M:
        return
    for k, i in enumerate(kept):
        if np.isfinite(per[k]) and per[k] < STILL_SEEN_RATIO * typical:
            left_out[i] = (f"seen only while the body held still ({100 * stats.seen[i]:.0f} % "
                           f"of the frames): its distances to the other markers spread "
                           f"{per[k] * 1000:.0f} mm (median), the trial's markers' "
                           f"{typical * 1000:.0f} mm; the motion cannot tell what it moves with")


def _nanmedian(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else float("nan")


def _nearest_p95_m(stats: PairStats, kept: list[int]) -> np.ndarray:
    """(K,) per marker of `kept`, its distance [m] to its nearest other marker of `kept`, 95th
    percentile over the sampled frames that see it (inf: never seen with another)."""
    p = stats.positions_m[:, kept]
    d = np.linalg.norm(p[:, :, None] - p[:, None], axis=3)
    d[:, np.arange(len(kept)), np.arange(len(kept))] = np.nan
    with np.errstate(all="ignore"):
        near = np.nanmin(d, axis=2)
        out = np.nanpercentile(near, 95, axis=0)
    return np.where(np.isfinite(out), out, np.inf)


def _refuse_separate_bodies(trial: MarkerTrial, stats: PairStats, kept: list[int]) -> None:
    """Two groups of a body's worth of markers far apart on every frame (SAME_BODY_M) are two
    subjects: an error naming a few markers of each."""
    from scipy.sparse.csgraph import connected_components

    near = stats.median_m[np.ix_(kept, kept)] <= SAME_BODY_M
    n, label = connected_components(near, directed=False)
    groups = [[kept[k] for k in np.flatnonzero(label == g)] for g in range(n)]
    bodies = [g for g in groups if len(g) >= BODY_MIN_MARKERS]
    if len(bodies) < 2:
        return
    named = "; ".join(f"{len(g)} markers ({', '.join(trial.names[i] for i in g[:4])}, ...)"
                      for g in bodies)
    raise MarkerSetError(
        f"{_where(trial)}: {len(bodies)} groups of markers more than {SAME_BODY_M} m apart "
        f"throughout: {named}; that is several subjects and a marker set drafts one body: "
        "draft each from a trial of its own, or, when their names carry a subject prefix, "
        "choose one with --prefix")


def _copies(stats: PairStats, kept: list[int]) -> dict[int, int]:
    """Markers that are copies of another (the same point, within COPY_M, on every frame
    seen together) -> the first of their kind: they take its segment and stay out of the
    clustering."""
    out: dict[int, int] = {}
    for k, i in enumerate(kept):
        if i in out:
            continue
        for j in kept[k + 1:]:
            if j not in out and stats.median_m[i, j] < COPY_M and stats.spread_m[i, j] < COPY_M:
                out[j] = i
    return out


def _mirror_consistent(markers: list[DraftedMarker]) -> list[DraftedMarker]:
    """Mirror-named pairs (L_FTC and R_FTC) on mirror segments: where the two sides' drafts
    differ, both take the more confident side's bone (for review)."""
    from mocap.draft._names import common_prefix, name_side

    names = [m.name for m in markers]
    prefix = common_prefix(names)
    by_name = {m.name: k for k, m in enumerate(markers)}
    out = list(markers)

    def bone(segment: str) -> str:
        return segment[2:] if segment[:2] in ("l_", "r_") else segment

    def stem(name: str) -> str:
        short = name[len(prefix):]
        side = name_side(short)
        if not side:
            return ""
        for token in ("Left", "Right", "left", "right", "LEFT", "RIGHT"):
            if short.startswith(token):
                return "<" + short[len(token):]
            if short.endswith(token):
                return short[: -len(token)] + ">"
        if short[:1] in "LRlr" and name_side(short[:1] + "X" + short[1:]) and \
                not short.rstrip("LRlr").endswith(("_", ".", "-", " ")):
            return "<" + short[1:]
        return short[:-1] + ">" if short[-1:] in "LRlr" else "<" + short[1:]

    stems: dict[str, dict[str, int]] = {}
    for n in names:
        s = stem(n)
        if s:
            stems.setdefault(s, {})[name_side(n[len(prefix):])] = by_name[n]
    for pair in stems.values():
        if set(pair) != {"l", "r"}:
            continue
        a, b = out[pair["l"]], out[pair["r"]]
        if bone(a.segment) == bone(b.segment) or not (a.segment[:2] in ("l_", "r_") or
                                                       b.segment[:2] in ("l_", "r_")):
            continue
        keep, other = (a, b) if a.confidence >= b.confidence else (b, a)
        seg = bone(keep.segment)
        side = "l" if other is a else "r"
        new = f"{side}_{seg}" if keep.segment[:2] in ("l_", "r_") else seg
        out[by_name[other.name]] = DraftedMarker(
            other.name, new, f"as its mirror {keep.name} ({keep.segment}); the motion alone "
            f"said {other.segment}: {other.evidence}", min(0.65, other.confidence))
    return out


# Confidence of a marker the rigidity check moved to another segment, or found rigid with no
# drafted segment: below REVIEW_BELOW (review it).
LOOSE_CONFIDENCE = 0.5


def _rigid_segments(trial: MarkerTrial, stats: PairStats, markers: list[DraftedMarker]
                    ) -> list[DraftedMarker]:
    """Every drafted segment rigid: a marker whose distances to its segment's other markers
    spread far more than theirs do among themselves (`_clusters.loose_members`: an arm marker
    drafted onto a thigh, a toe marker onto the shank) moves to the segment it is clearly
    (LOOSE_RATIO times) more rigid with (`_clusters.rigid_with`), or, with none, stays for
    review."""
    from mocap.draft._clusters import loose_members, rigid_with

    col = {n: i for i, n in enumerate(trial.names)}
    by_segment: dict[str, list[int]] = {}
    for m in markers:
        by_segment.setdefault(m.segment, []).append(col[m.name])
    loose = {i: (seg, to, own) for seg, cols in by_segment.items()
             for i, to, own in loose_members(stats.spread_m, cols)}
    if not loose:
        return markers
    segs = list(by_segment)
    rigid = [[c for c in by_segment[s] if c not in loose] for s in segs]
    out = []
    for m in markers:
        i = col[m.name]
        if i not in loose:
            out.append(m)
            continue
        seg, to, own = loose[i]
        why = (f"moves {to * 1000:.0f} mm against the other {seg} markers (they: "
               f"{own * 1000:.0f} mm)")
        home = rigid_with(stats.spread_m, i, rigid, to)
        if home is not None and segs[home] != seg:
            near_mm = 1000 * float(np.median(stats.spread_m[i, rigid[home]]))
            out.append(DraftedMarker(
                m.name, segs[home], f"rigid with the {segs[home]} markers ({near_mm:.0f} mm); "
                f"the motion said {seg} but it {why}", min(LOOSE_CONFIDENCE, m.confidence)))
        else:
            out.append(DraftedMarker(m.name, m.segment, f"{m.evidence}; but it {why} and is "
                                     "rigid with no drafted segment",
                                     min(LOOSE_CONFIDENCE, m.confidence)))
    return out


def _outside_body(trial: MarkerTrial, stats: PairStats, kept: list[int],
                  left_out: dict[int, str]) -> None:
    """Points far outside the body (below the floor, near no marker) are left out: computed
    points a lab exports beside its markers (a segment axis's end), not markers to fit."""
    if len(kept) < 2:
        return
    near = stats.median_m[np.ix_(kept, kept)].copy()
    np.fill_diagonal(near, np.inf)
    nearest = near.min(axis=1)
    with np.errstate(all="ignore"):
        height = np.nanmedian(stats.positions_m[:, kept, 2], axis=0)
    body = (nearest <= OUTSIDE_NEAR_M) & np.isfinite(height)
    if not body.any():
        return
    floor = min(LAB_FLOOR_M, float(np.min(height[body])))
    for k, i in enumerate(kept):
        if not body[k] and np.isfinite(height[k]) and height[k] < floor - BELOW_FLOOR_M:
            left_out[i] = (f"outside the body: {1000 * (floor - height[k]):.0f} mm below the "
                           f"floor and {1000 * nearest[k]:.0f} mm from the nearest marker (> "
                           f"{OUTSIDE_NEAR_M * 1000:.0f} mm): a computed point, not a marker on "
                           "the skin")


def _still_in_room(trial: MarkerTrial, left_out: dict[int, str]) -> None:
    from mocap.draft._distances import sample_frames

    p = trial.positions_m
    with np.errstate(all="ignore"):
        centre = np.nanmedian(p, axis=0)
        moved = np.linalg.norm(p - centre, axis=2)
        p95 = np.nanpercentile(moved, 95, axis=0)
    fin = np.isfinite(p95)
    if not fin.any() or np.nanmedian(p95) < BODY_MOVES_M:
        return
    still = np.flatnonzero(fin & (p95 < STILL_IN_ROOM_M))
    if not still.size:
        return
    q = p[sample_frames(p.shape[0])]
    with np.errstate(all="ignore"):
        near = np.nanmedian(np.linalg.norm(q[:, still, None] - q[:, None], axis=3), axis=0)
    planted = np.flatnonzero(fin & (p95 < PLANTED_MOVES_M))
    for k, i in enumerate(still):
        # Two planted markers beside it: a planted foot (a ghost still beside a foot that
        # moves on other frames, or alone in the room, stays out).
        if np.sum(near[k, planted] < PLANTED_NEAR_M) >= 3:  # itself and two others
            continue
        left_out.setdefault(int(i), f"still in the room (moves {p95[i] * 1000:.1f} mm while "
                                    "the body moves): not on the subject")


def _choose(trial: MarkerTrial, stats: PairStats, kept: list[int], use_names: bool
           ) -> tuple[dict[int, Choice], list[str]]:
    from mocap.draft._clusters import rigid_clusters
    from mocap.draft._label import label_tree
    from mocap.draft._names import name_mirrored, name_sides
    from mocap.draft._tree import cluster_tree

    clusters = rigid_clusters(stats.spread_m, kept)
    sides = name_sides(trial.names) if use_names else None
    mirrored = name_mirrored(trial.names) if use_names else None
    tree = cluster_tree(stats.positions_m, stats.spread_m, clusters, sides, mirrored)
    try:
        choices, notes = label_tree(stats.positions_m, stats.spread_m, tree, sides)
    except ValueError as exc:
        raise MarkerSetError(f"{_where(trial)}: cannot draft a marker set: {exc}; the trial "
                             "must show a body moving its joints (a walk, a jump)") from None
    return dict(choices), list(notes)


def _static_only(static: MarkerTrial, drafted: list[DraftedMarker]) -> list[DraftedMarker]:
    """Markers only the static trial has, on the segment of their nearest drafted marker."""
    have = {m.name: m for m in drafted}
    with np.errstate(all="ignore"):
        pose = np.nanmedian(static.positions_m, axis=0)
    out = []
    for i, n in enumerate(static.names):
        if n in have or n.startswith("*") or not np.isfinite(pose[i]).all():
            continue
        best, dist = None, np.inf
        for j, m in enumerate(static.names):
            if m in have and np.isfinite(pose[j]).all():
                d = float(np.linalg.norm(pose[i] - pose[j]))
                if d < dist:
                    best, dist = m, d
        if best is not None and dist <= STATIC_NEAREST_M:
            out.append(DraftedMarker(n, have[best].segment,
                                     f"only in the static trial {static.source or ''}: beside "
                                     f"{best} ({dist * 1000:.0f} mm)".replace("  ", " "), 0.5))
    return out
