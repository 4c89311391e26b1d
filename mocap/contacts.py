"""Feet, soles, the floor and foot contacts, derived from a skeleton and its landmarks.

The feet (`feet`) are found from the tree: on each side (+Y is left) the leaf segment reaching
lowest at rest, with its parent when the leaf is a toe segment; segment names only break ties.
A segment's sole is the lowest point of its capsule at rest (`Skeleton.sole_height_m`).

Detection of foot contacts and of the floor (`detect_feet_and_floor`, the retarget stage's,
also used by simulate when it is given no contact schedule). A foot marker's *lift* is its
height above its planted height, the 5th percentile of its height over the frames it is slow.
A foot is in contact from a frame where one of its markers is low and slow (`contact_height_m`,
`contact_speed_m_per_s`; speeds are central differences) until none is below the looser release
thresholds (hysteresis); a contact starts as early as the speed *after* each frame says the
foot had landed (a central difference smears the landing speed); short contacts are dropped and
short breaks closed. The floor is the median over the held markers of (planted height - the
marker's rest height above the sole of the contact segment), so a flat foot on the floor has
its sole at the floor.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap.errors import SkeletonError
from mocap.skeleton import Skeleton

__all__ = [
    "ContactMarkers",
    "Foot",
    "FootContactThresholds",
    "clean",
    "detect_feet_and_floor",
    "duration_frames",
    "end_marker_names",
    "feet",
    "foot_contact_markers",
    "foot_marker_names",
    "hand_segments",
    "heights_above_sole_m",
    "hysteresis",
    "intervals",
    "planted_heights_m",
    "speeds_m_per_s",
    "still_speeds_m_per_s",
]

# Percentile of a marker's height over its slow frames taken as its planted height.
_PLANTED_PERCENTILE = 5.0
# Fewer slow frames than this and the planted height comes from all frames.
_MIN_SLOW_FRAMES = 10
# A leaf whose joint sits within this fraction of the standing height above the sole is a toe
# segment (toe joints sit at ~1%, ankles at ~4.5% of the height).
_TOE_JOINT_HEIGHT_FRACTION = 0.025
# A foot's lowest point must come within this fraction of the height of the skeleton's sole.
_FOOT_REACH_FRACTION = 0.05
# Words of segment names that break ties between equally low leaves, most foot-like first.
_FOOT_WORDS = ("toe", "foot", "ankle")


@dataclass(frozen=True)
class Foot:
    """One foot of a skeleton, found from its tree and rest geometry (`feet`).

    Attributes:
        side: "left" or "right".
        segments: the foot's segments (ankle segment first, then toes if any).
        ankle_segment: the segment whose joint is the ankle.
        toe_segment: the segment whose joint is the toe point (the toes' joint, or the ankle
            segment itself when the foot has no toes; see `toe_offset_m`).
        toe_offset_m: the toe point in `toe_segment`'s frame [m].
        heel_marker: the foot landmark furthest back at rest, or None.
        toe_marker: the foot landmark furthest forward at rest, or None.
    """

    side: str
    segments: tuple[str, ...]
    ankle_segment: str
    toe_segment: str
    toe_offset_m: tuple[float, float, float]
    heel_marker: str | None
    toe_marker: str | None


def _name_rank(name: str) -> int:
    low = name.lower()
    return next((k for k, word in enumerate(_FOOT_WORDS) if word in low), len(_FOOT_WORDS))


def _chain_heights(skeleton: Skeleton, joints: np.ndarray, leaf: int) -> str:
    """The heights of the joints from the root's child down to `leaf` at rest ("r_thigh
    0.893, r_shank 0.494, ... m"): where a leg that does not reach the ground is short or
    hangs from a high hip."""
    parents = skeleton.parent_indices()
    chain, j = [], leaf
    while j > 0:
        chain.append(j)
        j = int(parents[j])
    return ", ".join(f"{skeleton.segments[i].name} {joints[i, 2]:.3f}"
                     for i in reversed(chain)) + " m"


def feet(skeleton: Skeleton) -> tuple[Foot, Foot]:
    """The left and right feet: on each side, the leaf segment reaching lowest at rest.

    Where the lower of the two lowest leaves' joints sits within 2.5% of the standing height
    above the sole, both are toe segments (their parents' joints are the ankles); otherwise
    each leaf is the whole foot and its far end is the toe point. Leaves that reach equally
    low are told apart by their names ("toe", then "foot", then "ankle"), then by the
    skeleton's order.

    Raises:
        SkeletonError: a side has no leaf segment, or its lowest leaf does not reach the ground
            at rest.
    """
    joints = skeleton.rest_positions_m()
    parents = skeleton.parent_indices()
    height = skeleton.height_m()
    has_child = np.zeros(len(skeleton.segments), dtype=bool)
    has_child[parents[parents >= 0]] = True
    lows = skeleton.rest_bottoms_m()
    sole_z = float(lows.min())
    leaves_of = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        leaves = [j for j in range(len(skeleton.segments))
                  if not has_child[j] and sign * joints[j, 1] > 1e-6]
        if not leaves:
            raise SkeletonError(
                f"skeleton {skeleton.name!r}: no leaf segment on the {side} side (+Y is left), "
                "so no foot can be found")
        leaf = min(leaves, key=lambda j: (lows[j], _name_rank(skeleton.segments[j].name)))
        leaves_of.append((side, leaf))
    for k, (side, leaf) in enumerate(leaves_of):
        if lows[leaf] - sole_z > _FOOT_REACH_FRACTION * height:
            other_side, other = leaves_of[1 - k]
            raise SkeletonError(
                f"skeleton {skeleton.name!r}: the lowest {side} leaf "
                f"{skeleton.segments[leaf].name!r} does not reach the ground at rest: its "
                f"bottom is {1e3 * (lows[leaf] - sole_z):.0f} mm above the skeleton's sole "
                f"(at most {1e3 * _FOOT_REACH_FRACTION * height:.0f} mm, "
                f"{100 * _FOOT_REACH_FRACTION:.0f} % of its height {height:.3f} m); "
                f"joint heights at rest, {side}: {_chain_heights(skeleton, joints, leaf)}; "
                f"{other_side}: {_chain_heights(skeleton, joints, other)}")
    # Toes or not is one decision for both feet: a foot whose toe joint an estimate put a
    # little high (CMU 85_02's left, 52 mm against the right's 22) is still a foot with toes.
    with_toes = min(joints[leaf, 2] for _, leaf in leaves_of) - sole_z \
        < _TOE_JOINT_HEIGHT_FRACTION * height
    found = []
    for side, leaf in leaves_of:
        seg = skeleton.segments[leaf]
        if with_toes and parents[leaf] > 0:
            ankle = skeleton.segments[parents[leaf]]
            segments: tuple[str, ...] = (ankle.name, seg.name)
            toe_segment, toe_offset = seg.name, (0.0, 0.0, 0.0)
        else:
            ankle = seg
            segments = (seg.name,)
            end = seg.end_m
            toe_segment, toe_offset = seg.name, (float(end[0]), float(end[1]), float(end[2]))
        on_foot = [(lm.marker, joints[skeleton.index(lm.segment)] + lm.offset_m)
                   for lm in skeleton.landmarks if lm.segment in segments]
        heel = min(on_foot, key=lambda m: m[1][0])[0] if on_foot else None
        toe = max(on_foot, key=lambda m: m[1][0])[0] if on_foot else None
        found.append(Foot(side, segments, ankle.name, toe_segment, toe_offset, heel, toe))
    return found[0], found[1]


@dataclass(frozen=True)
class ContactMarkers:
    """The landmarks that detect one limb's contacts.

    Attributes:
        name: the limb's name ("left_foot", ...).
        markers: indices of its contact markers in the skeleton's landmark order (detection).
        held: positions within `markers` of those on the contact segment or below it (a
            marker on the shank, like the ankle's, turns about the planted foot).
        end_segment: the segment the contact is on.
    """

    name: str
    markers: tuple[int, ...]
    held: tuple[int, ...]
    end_segment: str

    @property
    def held_markers(self) -> tuple[int, ...]:
        """Landmark indices of the held markers."""
        return tuple(self.markers[k] for k in self.held)


def foot_contact_markers(skeleton: Skeleton, foot: Foot) -> ContactMarkers | None:
    """The contact markers of a foot: the landmarks on its segments, all held (None when the
    foot carries no landmark)."""
    idx = tuple(i for i, lm in enumerate(skeleton.landmarks) if lm.segment in foot.segments)
    if not idx:
        return None
    return ContactMarkers(f"{foot.side}_foot", idx, tuple(range(len(idx))), foot.ankle_segment)


# A landmark of the segment above a foot or hand (shank, forearm) counts as one of its markers
# when it sits in the last quarter of that segment's bone, measured along the bone at rest: the
# lateral malleolus (ANK) and the wrist bar (WRA/WRB) do, whatever their sideways offset; a shin
# or forearm marker half-way along does not.
END_MARKER_FRACTION = 0.75


def end_marker_names(skeleton: Skeleton, segment: str) -> tuple[str, ...]:
    """The markers of a limb's end (a foot, a hand): the landmarks on `segment`'s subtree (or
    on its parent's, when it carries none: an unmarked toe segment), in the skeleton's order,
    then those of the segment above in the last part of its bone (`END_MARKER_FRACTION`, along
    the bone at rest); () when there are none."""

    def marked(name: str) -> bool:
        return any(lm.segment == name for lm in skeleton.landmarks)

    carrier: str | None = segment
    if not marked(segment):
        carrier = skeleton.segment(segment).parent  # one up at most: toes -> foot
        if carrier is None or not marked(carrier):
            return ()
    assert carrier is not None
    below = set(skeleton.subtree_names(carrier))
    on_end = tuple(lm.marker for lm in skeleton.landmarks if lm.segment in below)
    above = skeleton.segment(carrier).parent
    if above is None:
        return on_end
    joints = skeleton.rest_positions_m()
    start, end = joints[skeleton.index(above)], joints[skeleton.index(carrier)]
    bone = end - start
    length2 = float(bone @ bone)
    if length2 <= 0.0:
        return on_end
    rest = skeleton.rest_landmarks_m()
    at_joint = tuple(lm.marker for i, lm in enumerate(skeleton.landmarks)
                     if lm.segment == above
                     and float((rest[i] - start) @ bone) / length2 >= END_MARKER_FRACTION)
    return on_end + at_joint


def foot_marker_names(skeleton: Skeleton, foot: Foot) -> tuple[str, ...]:
    """The markers that tell whether a foot stands on the floor (`end_marker_names` of its
    ankle segment: LHEE, LTOE, LMT5, LANK with the CMU set)."""
    return end_marker_names(skeleton, foot.ankle_segment)


def hand_segments(skeleton: Skeleton) -> tuple[str | None, str | None]:
    """The left and right hand: on each side (+Y is left), the leaf segment furthest from the
    root at rest outside the legs (`feet`); None on a side that has no such leaf."""
    joints = skeleton.rest_positions_m()
    parents = skeleton.parent_indices()
    has_child = np.zeros(len(skeleton.segments), dtype=bool)
    has_child[parents[parents >= 0]] = True
    legs: set[str] = set()
    for foot in feet(skeleton):
        hip: str | None = foot.ankle_segment
        while hip is not None and skeleton.segment(hip).parent not in (None,
                                                                       skeleton.segment_names[0]):
            hip = skeleton.segment(hip).parent
        if hip is not None:
            legs.update(skeleton.subtree_names(hip))
    found: list[str | None] = []
    for sign in (1.0, -1.0):
        leaves = [j for j in range(len(skeleton.segments))
                  if not has_child[j] and sign * joints[j, 1] > 1e-6
                  and skeleton.segments[j].name not in legs]
        far = max(leaves, key=lambda j: float(np.linalg.norm(joints[j] - joints[0])),
                  default=None)
        found.append(None if far is None else skeleton.segments[far].name)
    return found[0], found[1]


@dataclass(frozen=True)
class FootContactThresholds:
    """Settings of `detect_feet_and_floor` (the retarget stage's defaults; see
    `retarget.RetargetConfig` for their meaning).

    Attributes:
        contact_height_m: lift below which a contact starts [m] ...
        release_height_m: ... and below which it lasts [m].
        contact_speed_m_per_s: speed below which a contact starts [m/s] ...
        release_speed_m_per_s: ... and below which it lasts [m/s].
        speed_window_s: speeds are central differences over this window [s].
        min_contact_s: shorter contacts are dropped [s].
        min_gap_s: shorter breaks between two contacts are closed [s].
    """

    contact_height_m: float = 0.02
    release_height_m: float = 0.04
    contact_speed_m_per_s: float = 0.2
    release_speed_m_per_s: float = 0.4
    speed_window_s: float = 0.05
    min_contact_s: float = 0.05
    min_gap_s: float = 0.03


def heights_above_sole_m(skeleton: Skeleton, segment: str, landmark_indices: tuple[int, ...]
                         ) -> np.ndarray:
    """Rest heights of landmarks above the lowest capsule point of a segment's subtree [m]."""
    sole = skeleton.sole_height_m(skeleton.subtree_names(segment))
    rest = skeleton.rest_landmarks_m()
    return np.array([rest[i][2] - sole for i in landmark_indices])


def speeds_m_per_s(positions_m: np.ndarray, rate_hz: float, window_s: float) -> np.ndarray:
    """(T, K) speeds [m/s] of (T, K, 3) paths: central differences over `window_s` (narrower
    at the ends)."""
    n = positions_m.shape[0]
    if n < 2:
        return np.zeros(positions_m.shape[:2])
    half = max(1, int(round(0.5 * window_s * rate_hz)))
    idx = np.arange(n)
    hi, lo = np.minimum(idx + half, n - 1), np.maximum(idx - half, 0)
    dt = (hi - lo) / rate_hz
    return np.linalg.norm(positions_m[hi] - positions_m[lo], axis=-1) / dt[:, None]


def still_speeds_m_per_s(positions_m: np.ndarray, rate_hz: float, window_s: float
                         ) -> np.ndarray:
    """(T, K) the smaller of the backward and the forward speed over half `window_s` [m/s]:
    a foot reads still from the frame it lands to the frame it lifts off (a central difference
    would smear its landing speed over the first frames of the contact)."""
    n = positions_m.shape[0]
    if n < 2:
        return np.zeros(positions_m.shape[:2])
    half = max(1, int(round(0.5 * window_s * rate_hz)))
    idx = np.arange(n)
    ahead, behind = np.minimum(idx + half, n - 1), np.maximum(idx - half, 0)
    forward = np.linalg.norm(positions_m[ahead] - positions_m, axis=-1)
    backward = np.linalg.norm(positions_m - positions_m[behind], axis=-1)
    speed_f = np.where((ahead > idx)[:, None],
                       forward * rate_hz / np.maximum(ahead - idx, 1)[:, None], np.inf)
    speed_b = np.where((behind < idx)[:, None],
                       backward * rate_hz / np.maximum(idx - behind, 1)[:, None], np.inf)
    return np.minimum(speed_f, speed_b)


def hysteresis(enter: np.ndarray, stay: np.ndarray) -> np.ndarray:
    """On where `enter` holds, and on after it for as long as `stay` holds."""
    out = np.zeros(enter.shape, dtype=bool)
    on = False
    for t in range(enter.shape[0]):
        on = bool(enter[t]) or (on and bool(stay[t]))
        out[t] = on
    return out


def intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) frame intervals where a (T,) bool mask is on."""
    padded = np.concatenate([[False], mask.astype(bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(s), int(e)) for s, e in zip(edges[::2], edges[1::2], strict=True)]


def clean(mask: np.ndarray, min_frames: int, min_gap_frames: int) -> np.ndarray:
    """Close breaks shorter than `min_gap_frames`, then drop runs shorter than `min_frames`."""
    out = mask.astype(bool).copy()
    runs = intervals(out)
    for (_, e0), (s1, _) in zip(runs, runs[1:], strict=False):
        if s1 - e0 < min_gap_frames:
            out[e0:s1] = True
    for s, e in intervals(out):
        if e - s < min_frames:
            out[s:e] = False
    return out


def planted_heights_m(z_m: np.ndarray, speed: np.ndarray, slow_m_per_s: float) -> np.ndarray:
    """(K,) planted height of each marker: a low percentile of its height while slow [m]."""
    out = np.empty(z_m.shape[1])
    for k in range(z_m.shape[1]):
        slow = speed[:, k] < slow_m_per_s
        values = z_m[slow, k] if np.count_nonzero(slow) >= _MIN_SLOW_FRAMES else z_m[:, k]
        out[k] = np.percentile(values, _PLANTED_PERCENTILE)
    return out


def detect_feet_and_floor(skeleton: Skeleton, positions_m: np.ndarray, rate_hz: float,
                          feet: Sequence[ContactMarkers], *, contact_height_m: float,
                          release_height_m: float, contact_speed_m_per_s: float,
                          release_speed_m_per_s: float, speed_window_s: float,
                          min_contact_s: float, min_gap_s: float, floor_height_m: float | None
                          ) -> tuple[float, bool, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Floor height, whether it was estimated, and per foot its contacts and planted heights
    (see the module docstring; the thresholds are `FootContactThresholds`'s).

    Args:
        skeleton: the skeleton the landmarks are of (their rest heights above the soles).
        positions_m: (T, M, 3) finite landmark paths in the skeleton's landmark order [m].
        rate_hz: frame rate [Hz].
        feet: the feet's contact markers.
        floor_height_m: the floor [m], or None to estimate it.

    Returns:
        The floor [m] (0 when there is nothing to estimate it from), whether it was estimated,
        and by foot name: the (T,) bool contact mask and the (K,) planted heights of its
        markers [m].
    """
    masks: dict[str, np.ndarray] = {}
    bases: dict[str, np.ndarray] = {}
    floor_votes = []
    for foot in feet:
        pts = positions_m[:, list(foot.markers)]
        speed = speeds_m_per_s(pts, rate_hz, speed_window_s)
        base = planted_heights_m(pts[..., 2], speed, contact_speed_m_per_s)
        lift = pts[..., 2] - base
        enter = np.any((lift < contact_height_m) & (speed < contact_speed_m_per_s), axis=1)
        stay = np.any((lift < release_height_m) & (speed < release_speed_m_per_s), axis=1)
        mask = hysteresis(enter, stay)
        # A central difference smears the landing speed over the first frames on the floor;
        # the speed after a frame tells when the foot really arrived.
        after = still_speeds_m_per_s(pts, rate_hz, speed_window_s)
        landed = np.any((lift < contact_height_m) & (after < contact_speed_m_per_s), axis=1)
        reach = max(1, int(round(0.5 * speed_window_s * rate_hz)))
        for s, _ in intervals(mask):
            k = s
            while k > 0 and s - k < reach and landed[k - 1]:
                k -= 1
            mask[k:s] = True
        masks[foot.name] = clean(mask, duration_frames(min_contact_s, rate_hz),
                                 duration_frames(min_gap_s, rate_hz))
        bases[foot.name] = base
        held = list(foot.held)
        floor_votes.extend(base[held] - heights_above_sole_m(skeleton, foot.end_segment,
                                                             foot.held_markers))
    if floor_height_m is not None:
        return float(floor_height_m), False, masks, bases
    if not floor_votes:
        return 0.0, False, masks, bases
    return float(np.median(floor_votes)), True, masks, bases


def duration_frames(seconds: float, rate_hz: float) -> int:
    """The fewest whole frames lasting at least `seconds` at `rate_hz` [Hz]."""
    return int(math.ceil(seconds * rate_hz - 1e-9))


