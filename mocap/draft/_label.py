"""Template segments for the clusters of a cluster tree: trunk, head, limbs, sides, bones.

- Limbs come in pairs: two branches at one node of the tree that hold alike numbers of
  markers and reach alike far (>= MIN_LIMB_REACH_M). The two best disjoint pairs are the legs
  and the arms; the legs are the pair whose far ends are lower (the higher of the two: both
  feet stand low, one hand can reach the floor; or, when the body lies, the pair that reaches
  farther: hip to toe is longer than shoulder to finger). The legs' node is
  the pelvis, the arms' node the thorax; what hangs off the thorax away from the pelvis and
  the arms is the head; the rest of the trunk is pelvis or thorax by which is nearer.
- Left and right: the body's own axes on every frame (up: pelvis to thorax, or feet to
  pelvis; forward: the feet's heel-to-toe direction), left = up x forward; the side of each
  limb of a pair is where its root joint lies on that axis, on most frames. Names
  (LASI/RASI, L_IAS, Knee_L, ...) are a second opinion.
- Within a limb, its bones by where each marker lies along it: its distance from the limb's
  root joint (hip, shoulder centre) in the limb's stretched poses, as a fraction of the
  farthest marker's, against the template's proportions (`LEG_EDGES`, `ARM_EDGES`). About a
  joint, where proportions cannot tell, rigidity decides: a marker goes to the bone whose sure
  markers it keeps its distances to; a joint marker, about as rigid with both (LKNE, LANK),
  goes to the bone above, whose end it marks; the elbow marker is the one at the elbow centre
  fitted from the forearm. The arm's nearest marker is the clavicle's (the acromion), and
  thorax markers at the shoulders too; markers well above the shoulders are the head's.
- Pairs of markers named as mirrors (L_FTC, R_FTC) are made to agree (`mocap.draft`).
- Where the motion does not separate the bones (no pair found; a lone pair ending above the
  knees, the arms; no arms apart from the thorax) an upright body is drafted from its geometry
  (`_body.still_labels`), and an upright body's forward comes from its feet (`_body`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mocap.draft._body import (
    MIDLINE_MARKERS,
    SHOULDER_MEDIAL,
    BodyFrame,
    body_frame,
    is_upright,
    line_direction,
    midline,
    shoulder_like,
    still_labels,
    template_geometry,
)
from mocap.draft._tree import ClusterTree

# A limb reaches at least this far [m] from its root joint (a leg about 0.9 m, an arm from
# the shoulder 0.6 m; the head 0.2-0.3 m).
MIN_LIMB_REACH_M = 0.35
# The two branches of a limb pair: marker counts and reaches within these ratios.
PAIR_COUNT_RATIO = 0.5
PAIR_REACH_RATIO = 0.7
# The clusters a pair hangs from: at most this many along the tree (one, or two touching, or
# three in a row).
HUB_SPAN = 3
# The head's clusters: within this much [m] of the farthest cluster from the pelvis of the
# branch the head is on (what lies lower on it, C7 and CLAV clustered apart, is thorax).
HEAD_DEPTH_M = 0.12
# Without a head cluster, thorax markers this far [m] above the shoulder centres (along the
# body's up axis) are the head's (template: head markers 0.26 m above, C7 0.05 m, CLAV 0).
HEAD_ABOVE_SHOULDERS_M = 0.12
# Candidate pairs weighed against each other (best first): enough for every pairing of a
# body's branches, few enough to stay quick.
MAX_PAIRS = 40
# Far ends this much lower [m] (median height, the higher of the pair's two) make a pair the
# legs.
LEGS_LOWER_M = 0.15
# About a joint, a marker goes to the bone above when it is at most this many times less rigid
# with that bone's sure markers than with the bone below's (median spreads): a joint marker is
# about as rigid with both.
JOINT_MARKER_RATIO = 1.1
# A knee that did not bend in the trial keeps a marker's distances to both bones within this
# [m] (skin and noise: HDM05 bd [1200:1440]'s LKNE 3 mm to the thigh, 2 mm to the shank; a
# bending knee moves a shank marker's distances by centimetres): rigidity cannot tell, and a
# marker about the knee goes to the thigh, whose end the knee marker marks (as ties do).
KNEE_STILL_M = 0.005
# A shoulder (acromion) marker lies this far [m] or more to the side of the thorax's midline
# (template: 0.19 m; a back marker such as RBAC 0.09 m).
SHOULDER_LATERAL_M = 0.13

LEG_SEGMENTS = ("thigh", "shank", "foot")
ARM_SEGMENTS = ("clavicle", "upperarm", "forearm", "hand")


@dataclass(frozen=True)
class Choice:
    """The segment drafted for one marker.

    Attributes:
        segment: template segment name.
        evidence: why, in a few words.
        confidence: 0-1.
    """

    segment: str
    evidence: str
    confidence: float


@dataclass
class _Limb:
    hub: int
    root: int
    nodes: list[int]
    reach_m: float
    end_height_m: float
    side: str = ""
    side_confidence: float = 0.0
    side_evidence: str = ""
    kind: str = ""


def _centroid(p: np.ndarray, cols: list[int]) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.nanmean(p[:, cols], axis=1) if cols else np.full((p.shape[0], 3), np.nan)


def _nanmedian(x: np.ndarray, default: float = np.inf) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else default


def _markers(tree: ClusterTree, nodes: list[int]) -> list[int]:
    return sorted(c for n in nodes for c in tree.clusters[n])


def _reach(p: np.ndarray, tree: ClusterTree, hub: int, root: int,
           percentile: float = 50.0) -> float:
    """How far [m] the branch's farthest marker lies from its root joint (a percentile over
    frames: the median, or the 90th for the branch stretched)."""
    centre = tree.joint(hub, root).centre_m
    cols = _markers(tree, tree.subtree(root, hub))
    d = np.linalg.norm(p[:, cols] - centre[:, None], axis=2)
    with np.errstate(all="ignore"):
        far = np.nanmax(np.where(np.isnan(d), -np.inf, d), axis=1)
    far = far[np.isfinite(far)]
    return float(np.percentile(far, percentile)) if far.size else 0.0


def _limb_pairs(p: np.ndarray, tree: ClusterTree) -> list[tuple[float, _Limb, _Limb]]:
    """Candidate limb pairs, best first (score: the shorter reach).

    The two limbs of a pair hang from one cluster or from clusters at most HUB_SPAN apart
    (a soft thorax falls into pieces, each arm hanging from its own).
    """
    branches = []
    for hub in range(len(tree.clusters)):
        for v in tree.neighbours(hub):
            # A limb reaches MIN_LIMB_REACH_M when stretched (arms bent through a roll reach
            # 0.31 m on the median frame, 0.4 m and more stretched).
            if _reach(p, tree, hub, v, STRETCHED_PERCENTILE) < MIN_LIMB_REACH_M:
                continue
            reach = _reach(p, tree, hub, v)
            nodes = tree.subtree(v, hub)
            cols = _markers(tree, nodes)
            low = float(np.min(np.nan_to_num(np.nanmedian(p[:, cols, 2], axis=0), nan=np.inf)))
            branches.append(_Limb(hub, v, nodes, reach, low))
    out = []
    for i, la in enumerate(branches):
        for lb in branches[i + 1:]:
            if set(la.nodes) & set(lb.nodes):
                continue
            path = tree.path(la.hub, lb.hub)
            if len(path) > HUB_SPAN or set(path) & (set(la.nodes) | set(lb.nodes)):
                continue
            na, nb = len(_markers(tree, la.nodes)), len(_markers(tree, lb.nodes))
            if min(na, nb) < PAIR_COUNT_RATIO * max(na, nb):
                continue
            if min(la.reach_m, lb.reach_m) < PAIR_REACH_RATIO * max(la.reach_m, lb.reach_m):
                continue
            out.append((min(la.reach_m, lb.reach_m) / len(path), la, lb))
    out.sort(key=lambda x: -x[0])
    return out


def _hubs(tree: ClusterTree, pair: tuple[float, _Limb, _Limb]) -> list[int]:
    return tree.path(pair[1].hub, pair[2].hub)


def _disjoint(tree: ClusterTree, x: tuple[float, _Limb, _Limb],
              y: tuple[float, _Limb, _Limb]) -> bool:
    a = set(x[1].nodes) | set(x[2].nodes)
    b = set(y[1].nodes) | set(y[2].nodes)
    return not (a & b) and not (set(_hubs(tree, x)) & (b | set(_hubs(tree, y)))) and \
        not (set(_hubs(tree, y)) & a)


def label_tree(p: np.ndarray, spread_m: np.ndarray, tree: ClusterTree,
               sides_from_names: list[str] | None = None
               ) -> tuple[dict[int, Choice], list[str]]:
    """Segments for the markers of the tree (by column), and notes for the draft's header.

    Args:
        p: (F, M, 3) sampled positions [m].
        spread_m: (M, M) pair spreads [m].
        tree: the cluster tree.
        sides_from_names: per column 'l', 'r' or '' from the names (None: names not used).

    Raises:
        ValueError: no pair of limbs found.
    """
    choices, notes, legs_frame = _label_by_motion(p, spread_m, tree, sides_from_names)
    if choices and legs_frame is not None:
        # Legs and arms found: the tree's head or pelvis may not be the body's (a trunk the
        # tree broke). The upright body's frame: its left axis from the legs' hips (quicker
        # than the mirror planes), its floor and feet from the body's own markers (the points
        # left out, ghosts still in the room, would move them).
        frame = body_frame(p[:, sorted(choices)], legs_frame.left)
        if frame is None:
            return choices, notes
        geo = _from_geometry(p, list(choices), frame)
        lost = _trunk_part_lost(choices, geo)
        if lost is None:
            return choices, notes
        part, shared, n = lost
        return geo, [f"the cluster tree's {part} holds {shared} of the {n} markers the upright "
                     f"body's geometry puts on the {part} (a trunk the tree broke): every "
                     "marker drafted from the geometry (review all)"]
    if LEGS_ONLY_NOTE not in notes or not choices:
        return choices, notes
    # One pair of limbs, taken as the legs: the tree may be broken. Its body frame from the
    # body's own markers (the points left out, ghosts still in the room, would bend its
    # midplane and feet).
    frame = body_frame(p[:, sorted(choices)])
    if frame is None:
        return choices, notes
    geo = _from_geometry(p, list(choices), frame)
    same = sum(_bone(geo[c].segment) == _bone(ch.segment) for c, ch in choices.items()
               if c in geo)
    if same >= BROKEN_TREE_AGREE * len(choices):
        return choices, notes
    return geo, [f"the cluster tree's limbs put {len(choices) - same} of {len(choices)} "
                 "markers on other bones than the upright body's geometry does (a tree the "
                 "still joints of a short trial broke): every marker drafted from the "
                 "geometry (review all)"]


# Where the tree gave one pair of limbs (taken as the legs), the drafted bones agree with the
# upright body's geometry on at least this fraction of the markers, or the tree is broken (its
# limbs are not the body's: a back marker clustered with a thigh, the trunk hung from a leg)
# and the geometry drafts the body. Measured on the 2 s slices of CMU 01_01 and HDM05 bd and
# mm: 58-100 % where the motion drafts >= 90 % right (the arms' bones the geometry misses when
# they move), 24-51 % where it fails; HDM05 mm [120:360] (a slice off the bench's grid), its
# trunk hung from the left thigh, 54 % once the still trunk's hands were drafted (49 % before).
BROKEN_TREE_AGREE = 0.56
LEGS_ONLY_NOTE = "one pair of limbs found: taken as the legs"
# Where the tree gave two pairs of limbs, its head and its pelvis each share at least this
# fraction of the markers the upright body's geometry puts there (head: above the neck, by the
# midline; pelvis: waist height), or of their own where they hold fewer, or the trunk is broken
# and the geometry drafts the body: CMU 01_01 [960:1200], turning (the head's markers hung on
# the thorax and the left arm, CLAV taken for the head: 0 shared) and [1920:2160] (the legs
# hang from a thigh cluster, the pelvis's markers taken for the thorax: 0 shared). Measured on
# the 2 s slices of CMU 01_01, 85_02 and HDM05 bd and mm: all shared on every other slice
# (the hands by the hips add to the geometry's pelvis, not the tree's).
TRUNK_PART_SHARED = 0.5
# The geometry's part holds at least this many markers to weigh against the tree's (one
# marker above the neck can be a raised hand's: HDM05 bd [5280:5520], bent over, where the
# tree's head is right); the template's head and pelvis have 4 each.
TRUNK_PART_MIN_MARKERS = 2
TRUNK_PARTS = ("head", "pelvis")


def _trunk_part_lost(choices: dict[int, Choice], geo: dict[int, Choice]
                     ) -> tuple[str, int, int] | None:
    """The first of TRUNK_PARTS whose tree and geometry share under TRUNK_PART_SHARED of the
    smaller one's markers (the geometry's of at least TRUNK_PART_MIN_MARKERS): (part, shared,
    the geometry's count); None when each is shared."""
    for part in TRUNK_PARTS:
        # (Not the markers the tree put on a forearm or a hand: hands raised over the head lie
        # above the neck by the midline, HDM05 bd [5280:5520]; a head the tree hangs on an arm
        # lies at the shoulder, on the upper arm.)
        by_geo = {c for c, g in geo.items() if g.segment == part and
                  not choices[c].segment.endswith(("_forearm", "_hand"))}
        by_tree = {c for c, ch in choices.items() if ch.segment == part}
        if len(by_geo) < TRUNK_PART_MIN_MARKERS:
            continue
        shared = len(by_geo & by_tree)
        if shared < TRUNK_PART_SHARED * min(len(by_geo), len(by_tree)):
            return part, shared, len(by_geo)
    return None


def _bone(segment: str) -> str:
    return segment[2:] if segment[:2] in ("l_", "r_") else segment


def _label_by_motion(p: np.ndarray, spread_m: np.ndarray, tree: ClusterTree,
                     sides_from_names: list[str] | None
                     ) -> tuple[dict[int, Choice], list[str], BodyFrame | None]:
    """`label_tree` from the tree's limbs (and the geometry where they are missing); and
    where two pairs of limbs (legs and arms) were found, the upright body's frame from the
    legs (None when not upright, or not two pairs)."""
    notes: list[str] = []
    pairs = _limb_pairs(p, tree)
    every = _markers(tree, list(range(len(tree.clusters))))
    if not pairs:
        still = body_frame(p)
        if still is None:
            raise ValueError("no pair of limbs found (two alike branches of the cluster tree "
                             f"reaching >= {MIN_LIMB_REACH_M} m) and the body is not upright "
                             "with its feet on the floor (its geometry cannot stand in)")
        notes.append("no pair of limbs moved apart from the trunk: every marker drafted from "
                     "the still body's geometry (review all)")
        return _from_geometry(p, every, still, _moved_arms(p, tree, still)), notes, None
    # Legs and arms: the two disjoint pairs that score best together (a branch that holds
    # the trunk, the head and both arms can pair with a leg when the legs move as one: with
    # it no second pair is left, with the two legs the arms are).
    combos = [(x[0] + y[0], x, y) for i, x in enumerate(pairs[:MAX_PAIRS])
              for y in pairs[i + 1:MAX_PAIRS] if _disjoint(tree, x, y)]
    first, second = (pairs[0], None) if not combos else max(combos, key=lambda c: c[0])[1:]
    legs, arms = first, second
    if second is not None:
        # Both feet stand low; one hand can reach as low (a crouch, a hand to the floor).
        h1 = max(first[1].end_height_m, first[2].end_height_m)
        h2 = max(second[1].end_height_m, second[2].end_height_m)
        if h2 < h1 - LEGS_LOWER_M or (abs(h2 - h1) <= LEGS_LOWER_M and
                                      min(second[1].reach_m, second[2].reach_m) >
                                      min(first[1].reach_m, first[2].reach_m)):
            legs, arms = second, first
    else:
        lone = _arms_alone(p, tree, first)
        if lone is not None:
            return (*_arms_on_still_body(p, spread_m, tree, first, lone, every, notes), None)
        notes.append(LEGS_ONLY_NOTE)
    pelvis = _hubs(tree, legs)
    thorax = _hubs(tree, arms) if arms is not None else []
    limbs = [legs[1], legs[2]] + ([arms[1], arms[2]] if arms is not None else [])
    for limb in limbs[:2]:
        limb.kind = "leg"
    for limb in limbs[2:]:
        limb.kind = "arm"
    arm_spurs = [_head_spur(p, tree, limb, pelvis) for limb in limbs[2:]]

    choices: dict[int, Choice] = {}
    in_limbs = {n for limb in limbs for n in limb.nodes}
    pelvis_cols = _markers(tree, pelvis)
    thorax_cols = _markers(tree, thorax)
    for c in pelvis_cols:
        choices[c] = Choice("pelvis", "the cluster both legs hang from", 0.95)
    head_nodes: set[int] = set()
    if thorax:
        between = tree.path(thorax[0], pelvis[0])
        spurs = [tree.subtree(v, t) for t in thorax for v in tree.neighbours(t)
                 if v not in in_limbs and v not in thorax and v not in between]
        spurs += [b for b in arm_spurs if b]
        if spurs:
            branch = max(spurs, key=lambda b: len(_markers(tree, b)))
            pel = _centroid(p, _markers(tree, pelvis))
            up = {n: _nanmedian(np.linalg.norm(_centroid(p, list(tree.clusters[n])) - pel,
                                               axis=1), 0.0) for n in branch}
            top = max(up.values())
            head_nodes.update(n for n in branch if up[n] >= top - HEAD_DEPTH_M)
        for c in thorax_cols:
            if c not in choices:
                choices[c] = Choice("thorax", "the cluster both arms hang from", 0.9)
    pel_c = _centroid(p, pelvis_cols)
    tho_c = _centroid(p, thorax_cols) if thorax else None
    for n in range(len(tree.clusters)):
        if n in in_limbs or n in pelvis or n in thorax:
            continue
        if n in head_nodes:
            seg, why, conf = "head", "beyond the thorax, away from the pelvis and the arms", 0.85
        elif tho_c is None:
            seg, why, conf = "thorax", "on the trunk above the pelvis (no arms found)", 0.5
        else:
            here = _centroid(p, list(tree.clusters[n]))
            d_p = _nanmedian(np.linalg.norm(here - pel_c, axis=1))
            d_t = _nanmedian(np.linalg.norm(here - tho_c, axis=1))
            seg = "thorax" if d_t <= d_p else "pelvis"
            why, conf = f"on the trunk, nearer the {seg} cluster", 0.75
        for c in tree.clusters[n]:
            choices[c] = Choice(seg, why, conf)
    if thorax and not head_nodes:
        notes.append("no head cluster found")

    frame = _upright_frame(p, tree, limbs[:2])
    left = _sides(p, tree, limbs, pel_c, tho_c, sides_from_names, frame)
    if arms is None and frame is not None:
        # The arms did not move apart from the trunk: the trunk's markers by the still body's
        # geometry (head above the neck, arms beyond the shoulders).
        trunk = [c for c, ch in choices.items() if ch.segment in ("thorax", "head")]
        geo = _from_geometry(p, trunk, frame)
        moved = {c: g for c, g in geo.items() if not g.segment.endswith(LEG_SEGMENTS)}
        choices.update(moved)
        if any(g.segment != choices[c].segment for c, g in moved.items()):
            notes.append("no arms moved apart from the trunk: its markers drafted from the "
                         "still body's geometry (review)")
    notes += _mirror_roots(p, tree, limbs[:2], left, pel_c, tho_c)
    heads = _heads_in_arms(p, tree, limbs[2:], pel_c, thorax_cols, left, frame, choices)
    if heads and "no head cluster found" in notes:
        notes.remove("no head cluster found")
    for limb in limbs:
        _segment_limb(p, spread_m, tree, limb, choices, thorax_cols, heads,
                      frame.scale if frame is not None else 1.0)
    _trochanters(spread_m, limbs[:2], choices)
    if frame is not None:
        notes += _still_hips(p, tree, limbs[:2], frame, choices)
    if thorax:
        left = _trunk_left(p, thorax_cols, pel_c, left)
        _trunk_fixes(p, spread_m, tree, limbs[2:], thorax_cols, left, choices)
        if not head_nodes and _head_above(p, tree, limbs[2:], pel_c, choices) and \
                "no head cluster found" in notes:
            notes.remove("no head cluster found")
        _acromia(p, tree, limbs[2:], pel_c, left, frame.scale if frame else 1.0,
                 choices)
    return choices, notes, frame if arms is not None else None


# A side branch off an arm's main chain (from its root to its farthest cluster) holding at
# least this many markers, whose farthest cluster from the pelvis lies HEAD_DEPTH_M farther
# from it than the arm's root cluster, is the head the tree hung on the arm (CMU 85_02
# [480:720]: C7 and the head's four markers off the cluster of CLAV, T10 and LSHO the left arm
# hangs from); the head's markers move as one, an arm's loose marker hangs alone.
HEAD_SPUR_MARKERS = 3


def _head_spur(p: np.ndarray, tree: ClusterTree, limb: _Limb, pelvis: list[int]) -> list[int]:
    """The nodes of the largest side branch off the arm's main chain that holds the head
    (HEAD_SPUR_MARKERS): taken out of the arm's nodes and returned ([] when none)."""
    chain = _chain(tree, limb, p)
    pel = _centroid(p, _markers(tree, pelvis))

    def from_pelvis(n: int) -> float:
        return _nanmedian(np.linalg.norm(_centroid(p, list(tree.clusters[n])) - pel, axis=1),
                          0.0)

    root_m = from_pelvis(limb.root)
    best: list[int] = []
    for c in chain:
        for v in tree.neighbours(c):
            if v in chain or v not in limb.nodes:
                continue
            sub = tree.subtree(v, c)
            size = len(_markers(tree, sub))
            if size >= HEAD_SPUR_MARKERS and size > len(_markers(tree, best)) and \
                    max(from_pelvis(n) for n in sub) > root_m + HEAD_DEPTH_M:
                best = sub
    if best:
        limb.nodes = [n for n in limb.nodes if n not in best]
    return best


# A marker is above the thorax's top, as the head's are, when it lies at least this fraction of
# the template's gap between the thorax's highest marker and the head's lowest above the
# thorax's highest (template: C7 1.44 m, the head's markers 1.65 m), on HEAD_FRAMES of the
# frames that see it; a hand held over the head leaves the midline or comes down within 2 s.
HEAD_GAP = 0.5
HEAD_FRAMES = 0.95


def _trunk_up_forward(centre: np.ndarray, pel: np.ndarray, left: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The trunk's up axis (from the pelvis to `centre`, made square to `left`) and its
    forward axis, (F, 3) each (NaN on frames that lack them)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        up = centre - pel
        up -= np.sum(up * left, axis=1, keepdims=True) * left
        up /= np.linalg.norm(up, axis=1, keepdims=True)
    return up, np.cross(left, up)


def _heads_in_arms(p: np.ndarray, tree: ClusterTree, arms: list[_Limb], pel: np.ndarray,
                   thorax: list[int], left: np.ndarray, frame: BodyFrame | None,
                   choices: dict[int, Choice]) -> frozenset[int]:
    """Head markers that the tree hung on an arm (a head still against an arm through a short
    trial): an arm's markers above the top of the thorax (HEAD_GAP) and beside its midline
    (within the template's clavicle cut) on nearly every frame are the head's; returned, to
    be left out of the arm's bones."""
    if not thorax or not arms:
        return frozenset()
    t = template_geometry()
    k = frame.scale if frame is not None else 1.0
    centre = _centroid(p, thorax)
    up, _ = _trunk_up_forward(centre, pel, left)
    with np.errstate(invalid="ignore", divide="ignore"):
        top = np.nanmax(np.sum((p[:, thorax] - centre[:, None]) * up[:, None], axis=2), axis=1)
        mid = np.nanmedian(np.sum((p[:, thorax] - centre[:, None]) * left[:, None], axis=2),
                           axis=1)
    gap = HEAD_GAP * k * t.head_gap_m
    found = []
    for arm in arms:
        for c in _markers(tree, arm.nodes):
            d = p[:, c] - centre
            with np.errstate(invalid="ignore"):
                above = np.sum(d * up, axis=1) - top
                lateral = np.abs(np.sum(d * left, axis=1) - mid)
                ok = np.isfinite(above) & np.isfinite(lateral)
                head = (above > gap) & (lateral < k * t.clavicle_lateral_m)
            if ok.sum() >= 10 and float(np.mean(head[ok])) >= HEAD_FRAMES:
                found.append(c)
                choices[c] = Choice("head", (
                    f"hung on the {arm.side} arm by the tree, but above the thorax's top "
                    f"(by {_nanmedian(above, 0.0) * 1000:.0f} mm) and beside its midline on "
                    f"{100 * float(np.mean(head[ok])):.0f} % of frames"), 0.6)
    return frozenset(found)


def _head_above(p: np.ndarray, tree: ClusterTree, arms: list[_Limb], pel: np.ndarray,
                choices: dict[int, Choice]) -> bool:
    """Thorax markers well above the shoulders are the head's (a head that moved little with
    respect to the thorax clusters with it); True when some were found."""
    shoulders = np.nanmean(np.stack([tree.joint(a.hub, a.root).centre_m for a in arms]), axis=0)
    up = shoulders - pel
    clavicles = [c for c, ch in choices.items() if ch.segment.endswith("_clavicle")]
    if clavicles:
        acromia = _centroid(p, clavicles)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = up / np.linalg.norm(up, axis=1, keepdims=True)
        lift = _nanmedian(np.sum((acromia - shoulders) * u, axis=1), 0.0)
        if lift > 0:
            shoulders = shoulders + lift * u
    with np.errstate(invalid="ignore", divide="ignore"):
        up /= np.linalg.norm(up, axis=1, keepdims=True)
    found = False
    for c, choice in list(choices.items()):
        if choice.segment != "thorax":
            continue
        above = _nanmedian(np.sum((p[:, c] - shoulders) * up, axis=1), 0.0)
        if above > HEAD_ABOVE_SHOULDERS_M:
            choices[c] = Choice("head", f"{above * 1000:.0f} mm above the shoulder centres "
                                "(clustered with the thorax)", 0.7)
            found = True
    return found


# The thorax's own left axis may turn this far [rad] from the body's (the hips'): in a deep
# crouch the hips fit poorly and their axis lies 47-58 deg off the thorax's (HDM05 mm
# [2640:2880], [2880:3120]). Within the thorax's cluster no four markers line up across the
# body (the template's clavicle marker lies 7 cm ahead of the line between the acromia), so
# the midline found there is no frontal line.
THORAX_TURN_RAD = 5 * np.pi / 12
# ... and is taken only where it turns at least this much [rad] (median over frames): the
# hips' axis is then off. On the other 2 s slices of CMU 01_01, 85_02 and HDM05 bd and mm it
# turns 0-31 deg and the hips' axis drafts the shoulders (the midline's markers lie 3-5 cm
# off one sagittal line, up to 12 deg; HDM05 bd [1200:1440] turned by 11 deg puts RBAC, a
# back marker, 143 mm to the side: a shoulder's by SHOULDER_LATERAL_M).
THORAX_OFF_RAD = 2 * np.pi / 9


def _trunk_left(p: np.ndarray, thorax: list[int], pel: np.ndarray, left: np.ndarray
                ) -> np.ndarray:
    """The thorax's own left axis (F, 3) where the thorax's cluster holds its midline markers
    (`_body.midline` on their median places across and along the body): across the plane
    through them and the trunk's up (pelvis to thorax), on every frame that sees them and
    where it turns at most THORAX_TURN_RAD from `left`, when it turns THORAX_OFF_RAD or more
    on most; `left` elsewhere. A crouch's left
    axis from the hips can lie 50 deg and more off the thorax's (HDM05 mm [2640:2880]: T10
    98 mm to the left of the thorax's centre, STRN 88 mm to the right), putting a back marker
    by the other shoulder."""
    if len(thorax) < MIDLINE_MARKERS:
        return left
    centre = _centroid(p, thorax)
    up, fwd = _trunk_up_forward(centre, pel, left)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = p[:, thorax] - centre[:, None]
        xy = np.stack([np.nanmedian(np.einsum("fki,fi->fk", rel, left), axis=0),
                       np.nanmedian(np.einsum("fki,fi->fk", rel, fwd), axis=0)], axis=1)
    if not np.isfinite(xy).all():
        return left
    mid = midline(xy, THORAX_TURN_RAD)
    if mid is None:
        return left
    cols = [thorax[i] for i in mid]
    q = p[:, cols] - _centroid(p, cols)[:, None]
    q -= np.sum(q * up[:, None], axis=2, keepdims=True) * up[:, None]
    seen = np.isfinite(q).all(axis=(1, 2)) & np.isfinite(up).all(axis=1)
    out = left.copy()
    turns = []
    for f in np.flatnonzero(seen):
        # The midline's direction in the frame's horizontal (across up) plane, forward.
        d = q[f] @ np.stack([left[f], fwd[f]], axis=1)  # (K, 2): across, along
        along = line_direction(d)
        turned = along[1] * left[f] - along[0] * fwd[f]  # the normal, towards left
        turn = float(np.arccos(np.clip(float(turned @ left[f]), -1.0, 1.0)))
        turns.append(turn)
        if turn <= THORAX_TURN_RAD:
            out[f] = turned
    return out if turns and float(np.median(turns)) >= THORAX_OFF_RAD else left


def _trunk_fixes(p: np.ndarray, spread_m: np.ndarray, tree: ClusterTree, arms: list[_Limb],
                 thorax: list[int], left: np.ndarray, choices: dict[int, Choice]) -> None:
    """Shoulder markers are the clavicle's wherever they were clustered: a thorax (or head)
    marker that lies SHOULDER_LATERAL_M or more to one side of
    the thorax's midline; an arm's nearest marker nearer the midline is the thorax's (a back
    marker clustered with a shoulder marker)."""
    centre = _centroid(p, [c for c in thorax if choices[c].segment == "thorax"] or thorax)
    by_side = {arm.side: arm for arm in arms}

    def lateral(c: int) -> float:
        return _nanmedian(np.sum((p[:, c] - centre) * left, axis=1), 0.0)

    for c, choice in list(choices.items()):
        seg = choice.segment
        if seg == "thorax" or seg.endswith("_clavicle"):
            x = lateral(c)
            side = "l" if x > 0 else "r"
            if seg == "thorax" and abs(x) >= SHOULDER_LATERAL_M and side in by_side:
                arm = by_side[side]
                choices[c] = Choice(f"{side}_clavicle",
                                    f"{abs(x) * 1000:.0f} mm to the {side} of the thorax's "
                                    f"midline, at the shoulder; {arm.side_evidence}",
                                    round(0.75 * arm.side_confidence, 2))
            elif seg.endswith("_clavicle") and abs(x) < SHOULDER_LATERAL_M:
                choices[c] = Choice("thorax", f"{abs(x) * 1000:.0f} mm from the thorax's "
                                    "midline, too near it for a shoulder", 0.5)
    sure = [c for c in thorax if choices[c].segment == "thorax"]
    for arm in arms:
        # An upper-arm marker near the midline that moves with the thorax better than with
        # the rest of the upper arm is a back marker (HDM05's RBAC) clustered with the arm.
        upper = [c for c in _markers(tree, arm.nodes) if choices[c].segment ==
                 f"{arm.side}_upperarm"]
        for c in upper:
            to_thorax = _across(spread_m, [c], sure)
            if abs(lateral(c)) < SHOULDER_LATERAL_M and \
                    to_thorax < _across(spread_m, [c], [d for d in upper if d != c]):
                choices[c] = Choice("thorax", f"{abs(lateral(c)) * 1000:.0f} mm from the "
                                    "thorax's midline, moving with it (distance spread "
                                    f"{to_thorax * 1000:.0f} mm): a back marker", 0.6)
    for arm in arms:
        if any(ch.segment == f"{arm.side}_clavicle" for ch in choices.values()):
            continue
        # The arm's clavicle marker was a back marker: the shoulder's is the upper-arm marker
        # at the shoulder (lateral enough) that moves with the thorax better than with the
        # rest of the upper arm.
        upper = [c for c in _markers(tree, arm.nodes) if choices[c].segment ==
                 f"{arm.side}_upperarm"]
        best = None
        for c in upper:
            to_thorax = _across(spread_m, [c], sure)
            to_arm = _across(spread_m, [c], [d for d in upper if d != c])
            if abs(lateral(c)) >= SHOULDER_LATERAL_M and to_thorax < to_arm and \
                    (best is None or to_thorax < best[0]):
                best = (to_thorax, c)
        if best is not None:
            choices[best[1]] = Choice(
                f"{arm.side}_clavicle", f"at the shoulder, moving with the thorax (distance "
                f"spread {best[0] * 1000:.0f} mm to it); {arm.side_evidence}",
                round(0.6 * arm.side_confidence, 2))


def _acromia(p: np.ndarray, tree: ClusterTree, arms: list[_Limb], pel: np.ndarray,
             left: np.ndarray, scale: float, choices: dict[int, Choice]) -> None:
    """One clavicle marker per arm: of a side's candidates (its clavicle markers and the
    thorax's markers to that side; a still shoulder leaves the arm's nearest marker taken for
    the clavicle's beside a shoulder marker clustered with the thorax, or the shoulder marker
    with the thorax and no clavicle), the acromion is the one nearest the thorax's centre of
    those that lie where the template's acromion does rather than its back marker
    (`_body.shoulder_like`; an upper-arm marker lies beyond the acromion: template LUPA 0.35 m
    from the thorax's centre, LSHO 0.22 m; HDM05 puts LUPA at the shoulder's height, 12 cm
    farther out). The others go to the upper arm (an arm's marker, or one farther out than the
    acromion: no thorax marker is) or the thorax."""
    thorax = [c for c, ch in choices.items() if ch.segment == "thorax"]
    if not thorax:
        return
    t = template_geometry()
    centre = _centroid(p, thorax)
    up, fwd = _trunk_up_forward(centre, pel, left)
    with np.errstate(all="ignore"):
        # The midline: most thorax markers lie on it (C7, T10, CLAV, STRN), a shoulder or back
        # marker clustered with them off it.
        mid = np.nanmedian(np.sum((p[:, thorax] - centre[:, None]) * left[:, None], axis=2),
                           axis=1)

    def place(c: int, sign: float) -> np.ndarray:
        d = p[:, c] - centre
        with np.errstate(all="ignore"):
            return np.nanmedian(np.stack([sign * (np.sum(d * left, axis=1) - mid),
                                          np.sum(d * fwd, axis=1), np.sum(d * up, axis=1)],
                                         axis=1), axis=0)

    for arm in arms:
        sign = 1.0 if arm.side == "l" else -1.0
        in_arm = set(_markers(tree, arm.nodes))
        cands = [c for c, ch in choices.items() if ch.segment == f"{arm.side}_clavicle" or
                 (ch.segment == "thorax" and
                  place(c, sign)[0] >= SHOULDER_MEDIAL * scale * t.clavicle_lateral_m)]
        if not any(choices[c].segment == f"{arm.side}_clavicle" for c in cands):
            # No clavicle marker left (the arm's nearest was a back marker, now the
            # thorax's): the upper-arm markers of the arm's root cluster may hold the
            # acromion (HDM05 bd [4560:4800]: RSHO clustered with RBAC, the arm rooted there).
            cands += [c for c in tree.clusters[arm.root]
                      if choices[c].segment == f"{arm.side}_upperarm"]
        if not cands:
            continue
        at = {c: place(c, sign) for c in cands}
        shoulder = [c for c in cands if shoulder_like(at[c], scale)]
        if not shoulder:
            continue
        dist = {c: float(np.linalg.norm(at[c])) for c in cands}
        best = min(shoulder, key=lambda c: dist[c])
        for c in cands:
            old = choices[c]
            if c == best and not old.segment.endswith("_clavicle"):
                choices[c] = Choice(f"{arm.side}_clavicle", (
                    f"at the {arm.side} shoulder, {dist[c] * 1000:.0f} mm from the thorax's "
                    f"centre, the nearest such marker: the acromion; {arm.side_evidence}"),
                    round(min(0.7, arm.side_confidence), 2))
            elif c != best and old.segment.endswith("_clavicle"):
                out = c in in_arm or at[c][0] > at[best][0]
                seg = f"{arm.side}_upperarm" if out else "thorax"
                choices[c] = Choice(seg, (
                    f"beside the {arm.side} shoulder's marker, "
                    f"{'farther out: the upper arm' if out else 'on the trunk'}"), 0.6)


# --- the still body --------------------------------------------------------------------------

# Confidence of a segment drafted from the still body's geometry (always for review).
STILL_CONFIDENCE = 0.55


def _from_geometry(p: np.ndarray, cols: list[int], frame: BodyFrame,
                   arms: frozenset[int] = frozenset()) -> dict[int, Choice]:
    return {c: Choice(seg, why, STILL_CONFIDENCE)
            for c, (seg, why) in still_labels(p, cols, frame, arms).items()}


# A branch that moved apart from the still body holds at least this many markers to be an arm
# (a forearm's and a hand's: the template's 4); one or two can be a loose marker (a back marker
# on the scapula).
MOVED_ARM_MARKERS = 3


def _moved_arms(p: np.ndarray, tree: ClusterTree, frame: BodyFrame) -> frozenset[int]:
    """Markers that moved apart from the still body (its largest cluster) on branches that
    stay above the knees: an arm's (a leg's branch reaches the foot zone; the head's markers
    stay above the neck, `still_labels` keeps them the head's), though no pair of limbs was
    found (an arm hanging by the side or held to the chest looks like the trunk)."""
    if len(tree.clusters) < 2:
        return frozenset()
    t = template_geometry()
    main = max(range(len(tree.clusters)), key=lambda n: len(tree.clusters[n]))
    with np.errstate(all="ignore"):
        h = np.nanmedian(frame.coordinates(p)[..., 2], axis=0)
    knee = frame.scale * t.cuts_m[("shank", "thigh")]
    out: set[int] = set()
    for v in tree.neighbours(main):
        nodes = tree.subtree(v, main)
        cols = _markers(tree, nodes)
        if len(cols) < MOVED_ARM_MARKERS or \
                not all(np.isfinite(h[c]) and h[c] >= knee for c in cols):
            continue
        # The thorax's cluster moving apart from legs and pelvis is no arm (nor what lies
        # between it and the still body).
        trunk = [n for n in nodes if _trunk_like(p, tree, n, frame)]
        for n in nodes:
            if not any(m in tree.path(v, n)[:-1] or m == n for m in trunk):
                out.update(tree.clusters[n])
    return frozenset(out)


def _trunk_like(p: np.ndarray, tree: ClusterTree, node: int, frame: BodyFrame) -> bool:
    """Whether a cluster is the thorax's (or the head's): TRUNK_CLUSTER_MARKERS of its markers,
    and most, lie where the still body's geometry puts the trunk above the waist."""
    cols = list(tree.clusters[node])
    geo = still_labels(p, cols, frame)
    trunk = ("thorax", "head", "l_clavicle", "r_clavicle")
    on = sum(geo.get(c, ("", ""))[0] in trunk for c in cols)
    return on >= TRUNK_CLUSTER_MARKERS and 2 * on > len(cols)


def _arms_alone(p: np.ndarray, tree: ClusterTree, pair: tuple[float, _Limb, _Limb]
                ) -> BodyFrame | None:
    """The body's frame when the only limb pair found is the arms (an upright body whose pair
    ends above the knees: feet reach the floor); None otherwise."""
    if not is_upright(p):
        return None
    with np.errstate(all="ignore"):
        floor = _nanmedian(np.nanmin(p[..., 2], axis=1), 0.0)
    frame = _upright_frame(p, tree, [pair[1], pair[2]]) or body_frame(p)
    if frame is None:
        return None
    knee = frame.scale * template_geometry().cuts_m[("shank", "thigh")]
    low = min(pair[1].end_height_m, pair[2].end_height_m) - floor
    return frame if low > knee else None


def _arms_on_still_body(p: np.ndarray, spread_m: np.ndarray, tree: ClusterTree,
                        pair: tuple[float, _Limb, _Limb], frame: BodyFrame, every: list[int],
                        notes: list[str]) -> tuple[dict[int, Choice], list[str]]:
    """The arms from the motion, the rest (trunk and still legs, one rigid body) from the
    still body's geometry."""
    a, b = pair[1], pair[2]
    trimmed = [_trunk_off_arm(p, tree, limb, frame) for limb in (a, b)]
    ra = tree.joint(a.hub, a.root).centre_m
    rb = tree.joint(b.hub, b.root).centre_m
    s = np.sum((ra - rb) * frame.left, axis=1)
    s = s[np.isfinite(s) & (s != 0)]
    frac = float(np.mean(s > 0)) if s.size else 0.5
    a.side, b.side = ("l", "r") if frac >= 0.5 else ("r", "l")
    for limb in (a, b):
        limb.kind = "arm"
        limb.side_confidence = 0.5 + 0.5 * abs(2.0 * frac - 1.0)
        limb.side_evidence = (f"body's left-right axis ({100 * max(frac, 1 - frac):.0f} % of "
                              f"frames), forward from the feet "
                              f"({100 * frame.feet_agree:.0f} % of frames)")
    in_arms = set(_markers(tree, a.nodes + b.nodes))
    choices = _from_geometry(p, [c for c in every if c not in in_arms], frame)
    thorax = [c for c, ch in choices.items() if ch.segment == "thorax"]
    for limb in (a, b):
        _segment_limb(p, spread_m, tree, limb, choices, thorax, scale=frame.scale)
    pelvis = [c for c, ch in choices.items() if ch.segment == "pelvis"]
    if pelvis:
        _acromia(p, tree, [a, b], _centroid(p, pelvis), frame.left, frame.scale, choices)
    notes.append("one pair of limbs found, ending above the knees: taken as the arms; the "
                 "legs did not move apart from the trunk, so the trunk and the legs are "
                 "drafted from the still body's geometry (review)")
    if any(trimmed):
        notes.append("an arm's branch held the thorax's cluster (a still shoulder): the arm "
                     "taken from beyond it, the thorax from the geometry")
    return choices, notes


# A cluster is the thorax's when at least this many of its markers, and most, lie where the
# still body's geometry puts the trunk above the waist (thorax, clavicles, head): C7, CLAV,
# STRN and T10 move as one; two markers can be a hand's pair of wrist markers held to the chest.
TRUNK_CLUSTER_MARKERS = 3


def _trunk_off_arm(p: np.ndarray, tree: ClusterTree, limb: _Limb, frame: BodyFrame) -> bool:
    """Where an arm's branch holds the thorax's cluster (the tree hung the trunk and an arm
    on one branch: a shoulder that did not move), the arm starts beyond that cluster, along the
    chain to its farthest node; True when it did."""
    chain = _chain(tree, limb, p)
    cut = -1
    for k, n in enumerate(chain[:-1]):
        if _trunk_like(p, tree, n, frame):
            cut = k
    if cut < 0:
        return False
    limb.hub, limb.root = chain[cut], chain[cut + 1]
    limb.nodes = tree.subtree(limb.root, limb.hub)
    return True


# --- sides -------------------------------------------------------------------------------------

def _chain(tree: ClusterTree, limb: _Limb, p: np.ndarray) -> list[int]:
    """The limb's nodes from its root to its farthest node (its main chain)."""
    centre = tree.joint(limb.hub, limb.root).centre_m
    far, best = limb.root, -1.0
    for n in limb.nodes:
        d = np.linalg.norm(_centroid(p, list(tree.clusters[n])) - centre, axis=1)
        med = _nanmedian(d, -1.0)
        if med > best:
            far, best = n, med
    return tree.path(limb.root, far)


def _sides(p: np.ndarray, tree: ClusterTree, limbs: list[_Limb], pel: np.ndarray,
           tho: np.ndarray | None, names: list[str] | None, frame: BodyFrame | None
           ) -> np.ndarray:
    """Sets each limb's side; returns the body's unit left axis per frame (F, 3)."""
    legs = limbs[:2]
    if tho is not None:
        up = tho - pel
    else:
        ends = [_centroid(p, list(tree.clusters[_chain(tree, leg, p)[-1]])) for leg in legs]
        up = pel - 0.5 * (ends[0] + ends[1])
    forward = np.zeros_like(up)
    for leg in legs:
        chain = _chain(tree, leg, p)
        foot = list(tree.clusters[chain[-1]])
        hip = tree.joint(leg.hub, leg.root).centre_m
        d = np.linalg.norm(p[:, _markers(tree, leg.nodes)] - hip[:, None], axis=2)
        toe = _markers(tree, leg.nodes)[int(np.argmax(np.nanmedian(d, axis=0)))]
        heel_side = _centroid(p, foot)
        if len(chain) >= 2:
            heel_side = tree.joint(chain[-2], chain[-1]).centre_m
        forward += np.nan_to_num(p[:, toe] - heel_side)
    with np.errstate(invalid="ignore", divide="ignore"):
        up_n = up / np.linalg.norm(up, axis=1, keepdims=True)
        forward -= np.sum(forward * up_n, axis=1, keepdims=True) * up_n
        left = np.cross(up_n, forward)
    feet = ""
    if frame is not None:
        # Upright: forward from the feet, across the hips' axis (fitted hip and knee centres
        # of near-still legs can point the heel-to-toe estimate anywhere).
        left = frame.left
        feet = f", forward from the feet ({100 * frame.feet_agree:.0f} % of frames)"
    pairs = [(limbs[0], limbs[1])] + ([(limbs[2], limbs[3])] if len(limbs) == 4 else [])
    for a, b in pairs:
        ra = tree.joint(a.hub, a.root).centre_m
        rb = tree.joint(b.hub, b.root).centre_m
        s = np.sum((ra - rb) * left, axis=1)
        s = s[np.isfinite(s) & (s != 0)]
        frac = float(np.mean(s > 0)) if s.size else 0.5
        geo_conf = abs(2.0 * frac - 1.0)
        a_left = frac >= 0.5
        evidence = (f"body's left-right axis ({100 * max(frac, 1 - frac):.0f} % of frames)"
                    + feet)
        conf = 0.5 + 0.5 * geo_conf
        if names is not None:
            votes = {}
            for limb in (a, b):
                sides = [names[c] for c in _markers(tree, limb.nodes) if names[c]]
                votes[id(limb)] = (sides.count("l") - sides.count("r")) / max(1, len(sides))
            name_a_left = votes[id(a)] > votes[id(b)]
            if votes[id(a)] != votes[id(b)]:
                if name_a_left == a_left:
                    evidence += " and the names"
                    conf = max(conf, 0.95)
                else:
                    evidence = (f"the names (the body's axis says the other side on "
                                f"{100 * max(frac, 1 - frac):.0f} % of frames)")
                    a_left = name_a_left
                    conf = 0.5
        a.side, b.side = ("l", "r") if a_left else ("r", "l")
        a.side_confidence = b.side_confidence = conf
        a.side_evidence = b.side_evidence = evidence
    with np.errstate(invalid="ignore", divide="ignore"):
        return left / np.linalg.norm(left, axis=1, keepdims=True)


def _upright_frame(p: np.ndarray, tree: ClusterTree, pair: list[_Limb]) -> BodyFrame | None:
    """The axes of an upright body whose left-right axis is the line between a limb pair's
    root joints (mirror images of each other), forward from the feet; None when the body is
    not upright or the feet do not agree."""
    ra = tree.joint(pair[0].hub, pair[0].root).centre_m
    rb = tree.joint(pair[1].hub, pair[1].root).centre_m
    return body_frame(p, ra - rb)


# A pair of limbs' root joints (the hips) are mirror images across the body's midplane: when
# their positions along the body's up and forward axes (from the pelvis's centroid) differ by
# more than this [m] (median over frames), the worse fitted one is off and is replaced by the
# other's mirror image. Measured: the hips fitted on the CMU, HDM05, Walk1 and
# Walking_Hybrid_2 trials differ by 2-6 cm in those axes; Qualisys's (a 1.7 s walk) by 19 cm,
# its left hip 13 cm below its right.
ROOT_MIRROR_M = 0.10


# ... unless its first bone's markers keep their distance to the mirror image this many times
# less constant than to the fitted joint (5-95 % spread, median over the root cluster's
# markers): a root joint is a point of the limb's first bone, whose markers keep their distance
# to it. Measured: crouching 2 s slices of HDM05 mm and bd (the pelvis tilted, the hips fitted
# 20-29 cm off each other's mirror images) 5-24 mm to the fitted hip, 120-181 mm (5-36x) to
# the mirror image; Qualisys's walk (its left hip fitted 13 cm low) 28 and 44 mm (1.6x).
ROOT_SPREAD_RATIO = 3.0


def _root_spread(p: np.ndarray, tree: ClusterTree, limb: _Limb, centre_m: np.ndarray) -> float:
    """How much [m] the distances from the limb's root cluster's markers to `centre_m` (F, 3)
    spread over the frames (5-95 %, median over the markers; 0 when unseen)."""
    cols = list(tree.clusters[limb.root])
    d = np.linalg.norm(p[:, cols] - centre_m[:, None], axis=2)
    with np.errstate(all="ignore"):
        spread = np.nanpercentile(d, 95, axis=0) - np.nanpercentile(d, 5, axis=0)
    return _nanmedian(spread, 0.0)


def _mirror_roots(p: np.ndarray, tree: ClusterTree, pair: list[_Limb], left: np.ndarray,
                  pel: np.ndarray, tho: np.ndarray | None) -> list[str]:
    """Replace the worse of a limb pair's root joints by the better one's mirror image when
    the two are not mirror images (ROOT_MIRROR_M) and its limb's first bone keeps its
    distances to that image about as well (ROOT_SPREAD_RATIO); a note when it did."""
    from mocap.draft._joints import Joint

    if len(pair) != 2 or tho is None:
        return []
    up, fwd = _trunk_up_forward(tho, pel, left)
    joints = [tree.joint(limb.hub, limb.root) for limb in pair]
    offs = [j.centre_m - pel for j in joints]

    def along(o: np.ndarray) -> np.ndarray:
        return np.stack([np.sum(o * up, axis=1), np.sum(o * fwd, axis=1)], axis=1)

    gap = _nanmedian(np.linalg.norm(along(offs[0]) - along(offs[1]), axis=1), 0.0)
    if gap <= ROOT_MIRROR_M:
        return []
    good = 0 if joints[0].cost_m <= joints[1].cost_m else 1
    bad = 1 - good
    o = offs[good]
    mirrored = pel + o - 2.0 * np.sum(o * left, axis=1, keepdims=True) * left
    limb = pair[bad]
    fitted_m, mirrored_m = (_root_spread(p, tree, limb, c)
                            for c in (joints[bad].centre_m, mirrored))
    if mirrored_m > ROOT_SPREAD_RATIO * fitted_m:
        return []
    key = (min(limb.hub, limb.root), max(limb.hub, limb.root))
    tree.edges[key] = Joint(joints[bad].cost_m, mirrored)
    return [f"the {pair[bad].side} {pair[bad].kind}'s root joint lay {gap * 1000:.0f} mm off "
            f"the mirror image of the {pair[good].side} one's: taken as that mirror image"]


# A pelvis marker whose distances to the other pelvis markers spread this many times more than
# its distances to a thigh's markers (medians) is the thigh's: a trochanter marker, on the
# femur by the hip, that a short trial left in the pelvis's cluster (Qualisys L_FTC: 17 mm to
# the pelvis, 10 mm to the thigh; the pelvis markers of the CMU, HDM05, Walk1 and
# Walking_Hybrid_2 trials keep their pelvis partners at least 2.7 times better than a thigh).
TROCHANTER_RATIO = 1.3


def _trochanters(spread_m: np.ndarray, legs: list[_Limb], choices: dict[int, Choice]) -> None:
    """Pelvis markers more rigid with a thigh than with the pelvis go to that thigh."""
    pelvis = [c for c, ch in choices.items() if ch.segment == "pelvis"]
    for c in pelvis:
        own = _across(spread_m, [c], [d for d in pelvis if d != c])
        for leg in legs:
            thigh = [d for d, ch in choices.items() if ch.segment == f"{leg.side}_thigh"]
            other = _across(spread_m, [c], thigh)
            if np.isfinite(own) and other * TROCHANTER_RATIO < own:
                choices[c] = Choice(f"{leg.side}_thigh", (
                    f"in the pelvis's cluster but more rigid with the {leg.side} thigh "
                    f"(distance spread {other * 1000:.0f} mm to it, {own * 1000:.0f} mm to the "
                    f"pelvis): a trochanter; {leg.side_evidence}"),
                    round(min(0.75, leg.side_confidence), 2))
                break


# A pelvis marker lies at most this fraction of the template's pelvis-to-thigh gap below the
# pelvis's highest marker (template: its markers 1.02-1.04 m up, the thigh's highest 0.72 m;
# a pelvis tilted forward drops its front markers 5-10 cm below its back ones).
PELVIS_DEPTH = 0.5


def _still_hips(p: np.ndarray, tree: ClusterTree, legs: list[_Limb], frame: BodyFrame,
                choices: dict[int, Choice]) -> list[str]:
    """Thigh markers clustered with the pelvis (hips that did not move in the trial, legs
    that hang from their thighs at the knee): in an upright body, pelvis markers below the
    template's pelvis/thigh cut and well below the pelvis's highest marker are the thigh's,
    and the legs' markers take their bones from the body's geometry (`_body.still_labels`:
    height against the template's knee and foot zone), not from their reach from a root
    joint that is a knee. A note when it did."""
    t = template_geometry()
    k = frame.scale
    pelvis = [c for c, ch in choices.items() if ch.segment == "pelvis"]
    if len(pelvis) < 2:
        return []
    with np.errstate(all="ignore"):
        roots = [_nanmedian(frame.coordinates(tree.joint(leg.hub, leg.root).centre_m[:, None])
                            [:, 0, 2], 0.0) for leg in legs]
    if float(np.mean(roots)) >= k * t.mid_thigh_m:
        # The legs hang from their hips (above the thigh's middle: Walk1's and Qualisys's
        # 0.76-0.81 m), not from the knees (HDM05 mm [480:720], CMU 01_01 [1920:2160]:
        # 0.44-0.53 m): no thigh marker lies in the pelvis's cluster.
        return []
    with np.errstate(all="ignore"):
        h = np.nanmedian(frame.coordinates(p[:, pelvis])[..., 2], axis=0)
    top = float(np.nanmax(h))
    low = [c for c, z in zip(pelvis, h, strict=True) if z < k * t.cuts_m[("thigh", "pelvis")]
           and z < top - PELVIS_DEPTH * k * (t.pelvis_top_m - t.thigh_top_m)]
    if not low or len(low) == len(pelvis):
        return []
    cols = low + [c for leg in legs for c in _markers(tree, leg.nodes)]
    geo = still_labels(p, cols, frame)
    by_side = {leg.side: leg for leg in legs}
    for c, (seg, why) in geo.items():
        side = seg[:1]
        if not seg.endswith(LEG_SEGMENTS) or side not in by_side:
            continue
        leg = by_side[side]
        choices[c] = Choice(seg, f"{why} (the hips did not move: thigh markers clustered with "
                            f"the pelvis); {leg.side_evidence}",
                            round(min(STILL_CONFIDENCE + 0.1, leg.side_confidence), 2))
    return [f"{len(low)} marker(s) clustered with the pelvis lie below it (the hips did not "
            "move): taken as the thighs', the legs' bones drafted from the body's geometry "
            "(review)"]


# --- within a limb -----------------------------------------------------------------------------

# Where the bones of a limb meet, as fractions of the reach of its farthest marker from the
# limb's root joint (the hip; the shoulder centre), in its most stretched poses (90th
# percentile of each distance). Measured on CMU 01_01 and the two HDM05 takes (whole and 2 s):
# from the hip LTHI 0.07-0.25, LKNE 0.42-0.47, LSHN 0.55-0.79, LANK 0.86-0.95, foot 0.89-1;
# from the shoulder LSHO 0.04-0.19, LUPA 0.17-0.40, LELB 0.44-0.58, LFRM 0.55-0.79,
# LWRA/LWRB 0.78-0.95, LFIN 1.
LEG_EDGES = (0.535, 0.90)
ARM_EDGES = (0.56, 0.97)
# The knee's zone: the knee marker (on the femur, at the joint) and markers just below the
# knee (a tibial tuberosity, a fibula head) lie at alike reach fractions; rigidity decides,
# ties to the thigh.
KNEE_ZONE = (0.45, 0.62)
# The ankle's zone: heel, ankle and toe markers lie at alike distances from the hip; only
# their rigidity tells the foot from the shank (each goes to the bone whose sure markers it
# keeps its distances to best; ties to the shank, whose end the ankle marker marks).
ANKLE_ZONE = (0.80, 1.01)
# Markers at least this far (reach fraction) are the foot's core in that comparison.
FOOT_SURE = 0.97
# The elbow's zone: the elbow marker (on the humerus, at the joint) and a forearm marker lie
# at alike reach fractions; the one within ELBOW_NEAR_M of the elbow centre (fitted from a
# forearm of three markers) is the upper arm's.
ELBOW_ZONE = (0.44, 0.66)
ELBOW_NEAR_M = 0.06
# ... unless it lies this far [m] or more beyond the elbow's marker (the arm's marker nearest
# the fitted centre) along the forearm (from the centre towards the forearm's far markers): a
# forearm marker near the joint (HDM05's FRM, 4-6 cm from the centre: measured 64-138 mm
# beyond the elbow's marker along the forearm in the 2 s slices of HDM05 bd and mm), where
# a second marker at the elbow (a medial epicondyle) lies across the forearm, not along it.
ELBOW_BEYOND_M = 0.03
# The arm's nearest marker within this reach fraction is the clavicle's (the acromion).
CLAVICLE_REACH = 0.22
# Percentile of a marker's distance from the root joint that stands for the stretched limb.
STRETCHED_PERCENTILE = 90.0


def _across(spread_m: np.ndarray, a: list[int], b: list[int]) -> float:
    if not a or not b:
        return np.inf
    return _nanmedian(spread_m[np.ix_(a, b)].ravel())


def _knee_zone(spread_m: np.ndarray, cols: list[int], r: np.ndarray, band: np.ndarray,
               conf: np.ndarray, why: list[str]) -> None:
    """Markers about the knee go to the bone whose sure markers they are more rigid with (a
    tibial tuberosity marker just below the knee is the shank's; ties, the knee marker
    itself, to the thigh)."""
    thigh = [cols[j] for j in range(len(cols)) if r[j] < KNEE_ZONE[0]]
    shank = [cols[j] for j in range(len(cols)) if KNEE_ZONE[1] <= r[j] < ANKLE_ZONE[0]]
    anchor = -1
    if not thigh and shank:
        # No marker above the zone (a hip fitted far off squeezes the fractions): the leg's
        # nearest marker stands for the thigh.
        anchor = int(np.argmin(r))
        thigh = [cols[anchor]]
    if not thigh or not shank:
        return
    for i in range(len(cols)):
        if not KNEE_ZONE[0] <= r[i] < KNEE_ZONE[1]:
            continue
        if i == anchor:
            band[i] = 0
            why[i] += ", the leg's nearest marker"
            continue
        a = _across(spread_m, [cols[i]], thigh)
        b = _across(spread_m, [cols[i]], shank)
        if not (np.isfinite(a) and np.isfinite(b)):
            continue
        still = max(a, b) < KNEE_STILL_M
        band[i] = 0 if still or a <= JOINT_MARKER_RATIO * b else 1
        ratio = max(a, b) / max(min(a, b), 1e-6)
        conf[i] = 0.6 if still else float(min(0.9, 0.5 + 0.4 * np.log(ratio) / np.log(2.0)))
        why[i] += (f", at the knee: distance spread {a * 1000:.0f} mm to the thigh, "
                   f"{b * 1000:.0f} mm to the shank" +
                   (" (a still knee: taken as the thigh's end)" if still else ""))


# A marker the reach put on the shank, short of the ankle, is the thigh's when its distance to
# the hip joint (a point of the femur) spreads less than this fraction of the most a shank
# marker's does (the reach's shank: the ankle's included), the knee bent (that most at least
# KNEE_BENDS_M): a thigh marker keeps that distance (skin: the knee markers of HDM05 mm's
# crouching 2 s slices 0.04-0.11 of the most), a shank marker's changes with the knee (a
# tibial tuberosity just below it, Qualisys's R_TTC, 0.22; Walking_Hybrid_2's SHANK_1
# 0.26-0.33; a mid-shin marker 0.35-0.7, HDM05 and CMU 01_01 slices). It matters in a crouch:
# the folded leg's reach puts the knee marker at 48-87 % of it, in the knee's zone or past it.
KNEE_HIP_RATIO = 0.15
KNEE_BENDS_M = 0.05
# ... in a folded leg only: its stretched reach under this fraction of the template's (hip
# joint to its farthest foot marker, 0.92 m) at the body's scale (crouching 2 s slices of
# HDM05 mm 0.58-0.66 m; walking and jumping legs 0.80-0.97 m, and c3d.org sub_labels's
# 0.78 m, whose Plug-in Gait femur and tibia points about the knee stay as the reach and
# rigidity draft them).
FOLDED_REACH = 0.8


@lru_cache(maxsize=1)
def _template_leg_reach_m() -> float:
    """The template's leg reach [m]: from its hip joint to its farthest foot marker."""
    from mocap.skeleton import human_template

    sk = human_template()
    hip = sk.rest_positions_m()[sk.index("l_thigh")]
    marks = sk.rest_landmarks_m()
    return max(float(np.linalg.norm(m - hip)) for lm, m in zip(sk.landmarks, marks, strict=True)
               if lm.segment == "l_foot")


def _on_the_femur(d: np.ndarray, r: np.ndarray, band: np.ndarray, conf: np.ndarray,
                  why: list[str]) -> None:
    """Shank markers short of the ankle whose (F, K) distances `d` to the hip joint stay
    as constant as a thigh's (KNEE_HIP_RATIO) go to the thigh."""
    shank = band == 1
    if not shank.any():
        return
    with np.errstate(all="ignore"):
        spread = np.nanpercentile(d, 95, axis=0) - np.nanpercentile(d, 5, axis=0)
    most = float(np.nanmax(spread[shank])) if np.isfinite(spread[shank]).any() else 0.0
    if most < KNEE_BENDS_M:
        return
    for i in range(len(r)):
        if shank[i] and r[i] < ANKLE_ZONE[0] and spread[i] < KNEE_HIP_RATIO * most:
            band[i] = 0
            conf[i] = 0.7
            why[i] += (f", its distance to the hip spreads {spread[i] * 1000:.0f} mm (the "
                       f"shank's up to {most * 1000:.0f} mm): on the femur")


def _folded_foot(p: np.ndarray, cols: list[int], root: np.ndarray, r: np.ndarray,
                 band: np.ndarray, why: list[str], folded: bool = False) -> None:
    """A leg folded (a crouch) brings its heel nearer the hip than the ankle zone's reach: of
    the markers below the knee in the foot zone (the template's, above the leg's lowest
    marker on each frame), the highest is the ankle's (the shank's end) and those the reach
    left on the shank below it are the foot's. Only while the hip stands above the template's
    knee (a leg on the floor, lying, has no foot zone of its own)."""
    t = template_geometry()
    with np.errstate(all="ignore"):
        low = np.nanmin(p[:, cols, 2], axis=1)
        h = np.nanmedian(p[:, cols, 2] - low[:, None], axis=0)
        hip = _nanmedian(root[:, 2] - low, 0.0)
    if hip < (t.shin_m if folded else t.cuts_m[("shank", "thigh")]):
        return
    zone = [i for i in range(len(cols)) if band[i] >= 1 and r[i] >= KNEE_ZONE[1] and
            np.isfinite(h[i]) and h[i] < t.foot_zone_m]
    if len(zone) < 2:
        return
    above = [cols[i] for i in range(len(cols)) if band[i] == 1 and i not in zone]
    if above:
        # The ankle's marker is the zone's nearest to the shin's (the heel lies 5-7 cm
        # farther, behind and below it; a heel raised off the floor can lie higher).
        def to_shin(i: int) -> float:
            d = np.linalg.norm(p[:, above] - p[:, cols[i]][:, None], axis=2)
            return _nanmedian(np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1))
        top = min(zone, key=to_shin)
    else:
        top = max(zone, key=lambda i: h[i])
    for i in zone:
        if i != top and band[i] == 1 and (folded or r[i] < ANKLE_ZONE[0]):
            band[i] = 2
            why[i] += (f", {h[i] * 1000:.0f} mm up in the foot zone, below its highest marker "
                       "(the ankle's): the foot of a folded leg")


# An arm is folded through the trial when the way from its root joint to its farthest marker
# through one of its markers (the elbow's) is this many times the straight reach or more: an
# arm that stretches keeps that way within 5-15 % of the reach (markers 4-5 cm off the bones);
# arms held bent through a roll on the floor (numediart 03_rolling: hands by the chest)
# squeeze the straight fractions (the elbow's markers at 73-81 % of the reach, the hand's at
# 87-96 %, where ARM_EDGES put the wrist and the hand).
ARM_FOLDED_RATIO = 1.3


def _unfolded(d: np.ndarray, p: np.ndarray, cols: list[int], tip: int, reach: float,
              r: np.ndarray, why: list[str], bent_hand: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
    """The arm's reach fractions, or in an arm folded through the trial (ARM_FOLDED_RATIO)
    or whose hand is bent back (`bent_hand`: `tip`, its chain's end, is not its farthest
    marker from the root joint) each marker's fraction of the way from the root joint to the
    farthest marker through it (distance from the root over that plus its distance to the
    farthest marker: the elbow's halfway however bent the elbow); and each marker's distance
    from the root joint over the unfolded reach (the longest such way; the reach where the arm
    stretches), by which the nearest is the acromion (CLAVICLE_REACH: a folded arm's short
    reach puts the acromion beyond it, numediart 03_rolling's LRAC at 24 % of it, 16 % of the
    unfolded)."""
    with np.errstate(all="ignore"):
        to_tip = np.nanmedian(np.linalg.norm(p[:, cols] - p[:, cols[tip]][:, None], axis=2),
                              axis=0)
        way = np.nanpercentile(d, STRETCHED_PERCENTILE, axis=0) + to_tip
    if not np.isfinite(way).any() or (float(np.nanmax(way)) < ARM_FOLDED_RATIO * reach and
                                      not bent_hand):
        return r, r
    out = np.nan_to_num(r * reach / way, nan=0.0)
    out[tip] = 1.0
    for i in range(len(cols)):
        why[i] = (f"{100 * out[i]:.0f} % of the folded arm's way from its root joint to its "
                  "farthest marker through it")
    return out, r * reach / float(np.nanmax(way))


def _chain_end(p: np.ndarray, tree: ClusterTree, limb: _Limb, cols: list[int], tip: int,
               r: np.ndarray) -> int:
    """The arm's end (an index of `cols`): its farthest marker from the root joint (`tip`), or
    the farthest marker of the limb's deepest clusters when that lies farther from the
    cluster before `tip`'s on the tree (the elbow's side) than `tip` does: a hand bent back
    nearer the shoulder than the wrist (HDM05 bd [4560:4800]'s RFIN, CMU 85_02 [480:720]'s
    LFIN), not a forearm marker the tree hung off the wrists' cluster (CMU 01_01
    [1000:1240]'s RFRM, by the elbow)."""
    node_of = {c: n for n in limb.nodes for c in tree.clusters[n]}
    depth = {n: len(tree.path(limb.root, n)) for n in limb.nodes}
    deep = max(depth[node_of[c]] for c in cols)
    end = max((i for i, c in enumerate(cols) if depth[node_of[c]] == deep), key=lambda i: r[i])
    path = tree.path(limb.root, node_of[cols[tip]])
    if end == tip or len(path) < 2:
        return tip
    before = _centroid(p, list(tree.clusters[path[-2]]))

    def away(i: int) -> float:
        return _nanmedian(np.linalg.norm(p[:, cols[i]] - before, axis=1), 0.0)

    return end if away(end) > away(tip) else tip


def _segment_limb(p: np.ndarray, spread_m: np.ndarray, tree: ClusterTree, limb: _Limb,
                  choices: dict[int, Choice], thorax: list[int],
                  exclude: frozenset[int] = frozenset(), scale: float = 1.0) -> None:
    """Each of the limb's markers on one of its bones (`choices`), `scale` the body's size
    over the template's (1 where no upright body frame gives it)."""
    from mocap.draft._joints import cluster_frames, sphere_joint

    cols = [c for c in _markers(tree, limb.nodes) if c not in exclude]
    root = tree.joint(limb.hub, limb.root).centre_m
    d = np.linalg.norm(p[:, cols] - root[:, None], axis=2)
    with np.errstate(all="ignore"):
        far = np.nanpercentile(d, STRETCHED_PERCENTILE, axis=0)
    reach = float(np.nanmax(far)) if np.isfinite(far).any() else 1.0
    r = np.nan_to_num(far / reach, nan=0.0)
    leg = limb.kind == "leg"
    names = LEG_SEGMENTS if leg else ARM_SEGMENTS[1:]
    band = np.searchsorted(np.array(LEG_EDGES if leg else ARM_EDGES), r, side="right")
    conf = np.full(len(cols), 0.85)
    why = [f"{100 * x:.0f} % of the {limb.kind}'s reach from its root joint" for x in r]
    tip = int(np.argmax(r))
    near_r = r
    if not leg:
        # A folded arm's end is its chain's (a hand bent back lies nearer the shoulder than
        # the wrist: HDM05 bd [4560:4800]'s RFIN, alone in the tree's last cluster): the
        # farthest marker of the limb's deepest clusters.
        end = _chain_end(p, tree, limb, cols, tip, r)
        unfolded, near_r = _unfolded(d, p, cols, end, reach, r, why, end != tip)
        if unfolded is not r:
            if end != tip:
                # The hand bent back: the straight fractions put the wrist past it; the bones
                # by the shares of the way instead (as the elbow's zone is).
                band = np.searchsorted(np.array(ARM_EDGES), unfolded, side="right")
            r, tip = unfolded, end
    band[tip] = len(names) - 1
    why[tip] += " (its farthest marker)"
    if leg:
        _knee_zone(spread_m, cols, r, band, conf, why)
        zone = [i for i in range(len(cols)) if ANKLE_ZONE[0] <= r[i] < ANKLE_ZONE[1] and
                i != tip]
        shank = [cols[i] for i in range(len(cols)) if band[i] == 1 and r[i] < ANKLE_ZONE[0]]
        for i in zone:
            core = shank or [cols[j] for j in range(len(cols)) if band[j] == 1 and j != i]
            foot = [cols[j] for j in range(len(cols)) if (r[j] >= FOOT_SURE or j == tip)
                    and j != i]
            a = _across(spread_m, [cols[i]], core)
            b = _across(spread_m, [cols[i]], foot)
            if not np.isfinite(a) and not np.isfinite(b):
                conf[i] = 0.5
                continue
            band[i] = 1 if a <= JOINT_MARKER_RATIO * b else 2
            ratio = max(a, b) / max(min(a, b), 1e-6)
            conf[i] = float(min(0.9, 0.5 + 0.4 * np.log(ratio) / np.log(2.0)))
            why[i] += (f", at the ankle: distance spread {a * 1000:.0f} mm to the shank, "
                       f"{b * 1000:.0f} mm to the foot")
        # (After the ankle's: the shank's markers by the reach are the core the ankle's and
        # the foot's are told apart by.)
        folded = reach < FOLDED_REACH * scale * _template_leg_reach_m()
        if folded:
            _on_the_femur(d, r, band, conf, why)
        _folded_foot(p, cols, root, r, band, why, folded)
    else:
        zone = [i for i in range(len(cols)) if ELBOW_ZONE[0] <= r[i] < ELBOW_ZONE[1]]
        fore = [cols[i] for i in range(len(cols)) if ELBOW_ZONE[1] <= r[i]]
        upper = [cols[i] for i in range(len(cols)) if r[i] < ELBOW_ZONE[0]]
        frames = cluster_frames(p, fore) if upper else None
        joint = sphere_joint(frames, p, upper) if frames is not None else None
        lowest = min(zone, key=lambda i: r[i]) if len(zone) > 1 else None
        beyond = np.zeros(len(cols))
        if joint is not None:
            to_centre = p[:, cols] - joint.centre_m[:, None]
            near_m = np.array([_nanmedian(np.linalg.norm(to_centre[:, i], axis=1))
                               for i in range(len(cols))])
            # The elbow's marker: of the markers about the elbow (and, when the fitted centre
            # lies in the elbow's zone itself, those short of it: a root joint fitted off
            # squeezes the fractions), the nearest the fitted centre; none within
            # ELBOW_NEAR_M: the fit missed the elbow.
            with np.errstate(all="ignore"):
                at = np.nanpercentile(np.linalg.norm(joint.centre_m - root, axis=1),
                                      STRETCHED_PERCENTILE) / reach
            short = [i for i in range(len(cols)) if r[i] < ELBOW_ZONE[1]] \
                if ELBOW_ZONE[0] <= at < ELBOW_ZONE[1] else zone
            at_elbow = min(short, key=lambda i: near_m[i]) if zone and short else None
            if at_elbow is None or near_m[at_elbow] >= ELBOW_NEAR_M:
                joint = None
            else:
                with np.errstate(invalid="ignore", divide="ignore"):
                    axis = _centroid(p, fore) - joint.centre_m
                    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
                along = np.array([_nanmedian(np.sum(to_centre[:, i] * axis, axis=1), 0.0)
                                  for i in range(len(cols))])
                beyond = along - along[at_elbow]
        for i in zone:
            if joint is None:
                if lowest is not None:
                    band[i] = 0 if i == lowest else 1
                    why[i] += ", the " + ("nearest" if i == lowest else "farther") + \
                        " of the markers about the elbow"
                conf[i] = 0.6
                continue
            near = float(near_m[i])
            band[i] = 0 if near < ELBOW_NEAR_M and beyond[i] < ELBOW_BEYOND_M else 1
            conf[i] = 0.8
            why[i] += f", {near * 1000:.0f} mm from the elbow centre"
            if near < ELBOW_NEAR_M and beyond[i] >= ELBOW_BEYOND_M:
                why[i] += f", {beyond[i] * 1000:.0f} mm beyond the elbow's marker"
    side_conf = limb.side_confidence
    prefix = f"{limb.side}_"
    segs = [names[k] for k in band]
    if not leg:
        first = int(np.argmin(near_r))
        by_shoulder = [i for i in range(len(cols)) if near_r[i] < CLAVICLE_REACH]
        what = "the arm's nearest marker"
        if len(by_shoulder) > 1 and thorax:
            # Of the markers by the shoulder, the acromion's moves with the thorax best (an
            # upper-arm marker can lie as near the shoulder centre).
            first = min(by_shoulder, key=lambda i: _across(spread_m, [cols[i]], thorax))
            what = "of the arm's markers by the shoulder, the one moving with the thorax best"
        if near_r[first] < CLAVICLE_REACH and len(cols) > 2:
            segs[first] = "clavicle"
            why[first] = f"{what} ({100 * near_r[first]:.0f} % of its reach from the shoulder)"
            conf[first] = 0.75
    for i, c in enumerate(cols):
        choices[c] = Choice(prefix + segs[i], f"{why[i]}; {limb.side_evidence}",
                            round(float(min(conf[i], side_conf)), 2))
