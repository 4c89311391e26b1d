"""Pass two's mapping: the actor's landmarks carried onto a character, posed like the actor.

Correspondence. Each actor segment maps to the character segment of the same name, or to the
one `segment_map` names. Actor segments that carry landmarks (and the root) must map; others
may be left out (dropped with a note). Several actor segments may map onto one character
segment (a robot's torso stands for the actor's thorax, head and clavicles): the one nearest
the actor's root (first in the actor's order) drives it, and the others ride on it: their
landmarks are measured from the driver's joint, so they keep their offsets from it, in the
character segment's frame.

Pivots. A character segment no actor segment maps to keeps its rest pose relative to its
parent. With `unmapped_links = "child"` (robots), one with a single child between mapped ones
(the pitch and roll links of a robot's three-hinge shoulder above the yaw link the upper arm
maps to) turns with the segment below it instead, so the chain pivots where its top joint is,
as the actor's shoulder does: a mapped segment's pivot is the top of that chain of unmapped
links above it (itself when there is none). The actor's joint corresponds to the pivot.

Rest alignment. At rest every segment frame of either skeleton is parallel to the world, but
the bones may point differently (a character in an A-pose, an actor in a T-pose). For each
mapped actor segment `a` with character segment `c`, A_a is the smallest rotation taking the
character's bone direction to the actor's (identity when they agree, as for every character
made by scaling the actor). The character's segment then turns as R_c(t) = R_a(t) A_a in the
world, so its bone points where the actor's does; a character segment without an actor
counterpart keeps its rest pose relative to its parent.

Length ratio. k_a = |character bone| / |actor bone|, the bone running from the segment's joint
to the joint of the first mapped segment down its chain of main children (the child at
`end_m`), or for a leaf to the far end of its capsule. A zero-length bone (e.g. an ASF root)
takes the size ratio of its mapped descendants about its joint (RMS distance), and failing that
its parent's ratio.

Landmarks. A landmark at world offset d(t) from its actor segment's joint lands at offset
k_a d(t) from the character segment's joint: its position expressed in the actor segment's
frame, scaled by k_a and read in the character segment's frame (R_c A_a^T = R_a makes the two
the same). The character skeleton's static landmarks are the actor's offsets so carried.

Root. The world is scaled about the ground point under the actor's root at the first frame,
g0 = (x_root(0), y_root(0), floor), by the leg-length ratio r (the root joint's rest height
above the skeleton's lowest point, character over actor): the character's root joint follows
S(p) = g0 + r (p - g0), which scales root height and horizontal travel alike.
"""

from __future__ import annotations

import difflib
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from mocap.errors import RetargetError, format_choices
from mocap.motion import Motion, SegmentPoses
from mocap.rigid import min_rotation
from mocap.skeleton import Landmark, Segment, Skeleton
from mocap.units import matrix_to_quat

log = logging.getLogger(__name__)

# Bones shorter than this [m] have no direction or length to compare.
_MIN_BONE_M = 1e-9


@dataclass(frozen=True)
class CharacterMapping:
    """How an actor's segments, landmarks and root map onto a character.

    Attributes:
        actor: the actor skeleton.
        character: the character skeleton, with the actor's landmarks carried over.
        segment_of: actor segment -> character segment (mapped segments only).
        ratio: actor segment -> length ratio k (character over actor).
        alignment: actor segment -> (3, 3) rest alignment A (R_c = R_a A).
        leg_ratio: leg-length ratio r (character over actor).
        anchor_of: actor segment -> the actor segment whose joint its landmarks are measured
            from: the driver of its character segment (itself, unless it rides on another).
        pivot_of: character segment -> its pivot (see the module docstring); segments not
            listed pivot at their own joint.
    """

    actor: Skeleton
    character: Skeleton
    segment_of: Mapping[str, str]
    ratio: Mapping[str, float]
    alignment: Mapping[str, np.ndarray]
    leg_ratio: float
    anchor_of: Mapping[str, str] = field(default_factory=dict)
    pivot_of: Mapping[str, str] = field(default_factory=dict)

    def anchor(self, actor_segment: str) -> str:
        """The actor segment whose joint `actor_segment`'s landmarks are measured from."""
        return self.anchor_of.get(actor_segment, actor_segment)

    def character_ratios(self) -> dict[str, float]:
        """Character segment -> length ratio, for mapped segments."""
        return {self.segment_of[a]: k for a, k in self.ratio.items()}


def correspondence(actor: Skeleton, character: Skeleton,
                   segment_map: Mapping[str, str]) -> dict[str, str]:
    """Actor segment -> character segment, by name or through `segment_map`.

    Raises:
        RetargetError: `segment_map` names segments neither skeleton has, or an actor segment
            that carries landmarks (or the root) has no counterpart (the message lists the
            character's segments, closest first).
    """
    actor_names, char_names = actor.segment_names, character.segment_names
    unknown = sorted(set(segment_map) - set(actor_names))
    if unknown:
        raise RetargetError(
            f"segment_map names actor segments {unknown} that actor {actor.name!r} lacks; "
            f"actor segments: {format_choices(actor_names)}")
    wrong = sorted({v for v in segment_map.values() if v not in char_names})
    if wrong:
        raise RetargetError(
            f"segment_map names character segments {wrong} that character "
            f"{character.name!r} lacks; character segments: {format_choices(char_names)}")
    needed = {lm.segment for lm in actor.landmarks} | {actor.root.name}
    out: dict[str, str] = {}
    dropped = []
    for a in actor_names:
        c = segment_map.get(a, a if a in char_names else None)
        if c is None:
            if a in needed:
                carried = [lm.marker for lm in actor.landmarks if lm.segment == a]
                why = f"carries landmarks {carried}" if carried else "is the actor's root"
                hint = _closest(a, char_names)
                raise RetargetError(
                    f"actor segment {a!r} {why} but character {character.name!r} has no "
                    f"segment of that name; add it to RetargetConfig.segment_map, e.g. "
                    f"segment_map={{{a!r}: '<character segment>'}}{hint}; candidates: "
                    f"{format_choices(char_names)}")
            dropped.append(a)
            continue
        out[a] = c
    if dropped and segment_map:
        log.info("actor segments %s have no counterpart on %r and carry no markers: dropped",
                 dropped, character.name)
    return out


def drivers(actor: Skeleton, seg_of: Mapping[str, str]) -> dict[str, str]:
    """Character segment -> the actor segment that drives it: of those mapped onto it, the
    first in the actor's order (parents come first: the one nearest the root)."""
    out: dict[str, str] = {}
    for a in actor.segment_names:
        if a in seg_of:
            out.setdefault(seg_of[a], a)
    return out


def pivots(character: Skeleton, mapped: set[str]) -> dict[str, str]:
    """Character segment -> its pivot, for the mapped segments below a chain of unmapped,
    single-child links (see the module docstring); the others are left out."""
    names = character.segment_names
    parents = character.parent_indices()
    n_children = np.bincount(parents[parents >= 0], minlength=len(names))
    out: dict[str, str] = {}
    for c in mapped:
        j = character.index(c)
        p = int(parents[j])
        while p >= 0 and parents[p] >= 0 and names[p] not in mapped and n_children[p] == 1:
            j, p = p, int(parents[p])
        if names[j] != c:
            out[c] = names[j]
    return out


def _closest(name: str, choices: tuple[str, ...]) -> str:
    """' (likely: ...)' naming the choices that contain the name (case aside) or look like it."""
    low = name.lower()
    lowered = {c.lower(): c for c in choices}
    likely = [c for c in choices if low in c.lower() or c.lower() in low]
    for match in difflib.get_close_matches(low, list(lowered), n=3, cutoff=0.5):
        if lowered[match] not in likely:
            likely.append(lowered[match])
    return f" (likely: {likely[:3]})" if likely else ""


def _main_child(skeleton: Skeleton, name: str) -> str | None:
    """The child whose joint sits at the segment's bone end (None for a leaf)."""
    seg = skeleton.segment(name)
    best, best_d = None, np.inf
    for child in skeleton.children(name):
        d = float(np.linalg.norm(skeleton.segment(child).offset_m - seg.end_m))
        if d < best_d:
            best, best_d = child, d
    scale = max(float(np.linalg.norm(seg.end_m)), 1e-3)
    return best if best is not None and best_d <= 1e-6 * scale else None


def _far_end(segment: Segment) -> np.ndarray:
    """The capsule end point farthest from the joint, in the segment frame [m]."""
    ends = segment.capsule_ends_m
    return ends[int(np.argmax(np.linalg.norm(ends, axis=1)))]


def _subtree_ratio(actor: Skeleton, character: Skeleton, seg_of: Mapping[str, str], name: str,
                   a_rest: np.ndarray, c_rest: np.ndarray,
                   pivot_of: Mapping[str, str] | None = None) -> float:
    """Size ratio of a segment's mapped descendants about its joint (RMS distance, character
    over actor; character joints at their pivots, riders on the segment left out); NaN when
    there is nothing to measure."""
    pivot_of = pivot_of or {}

    def at(c: str) -> np.ndarray:
        return c_rest[character.index(pivot_of.get(c, c))]

    todo, found = list(actor.children(name)), []
    while todo:
        n = todo.pop()
        todo.extend(actor.children(n))
        if n in seg_of and seg_of[n] != seg_of[name]:
            found.append(n)
    if not found:
        return float("nan")
    a0, c0 = a_rest[actor.index(name)], at(seg_of[name])
    da = np.array([a_rest[actor.index(n)] - a0 for n in found])
    dc = np.array([at(seg_of[n]) - c0 for n in found])
    size_a, size_c = float(np.sqrt(np.mean(da**2))), float(np.sqrt(np.mean(dc**2)))
    return size_c / size_a if size_a > _MIN_BONE_M and size_c > _MIN_BONE_M else float("nan")


def leg_length_m(skeleton: Skeleton, root_segment: str) -> float:
    """Rest height of a segment's joint above the skeleton's lowest point (capsules) [m]."""
    joints = skeleton.rest_positions_m()
    return float(joints[skeleton.index(root_segment)][2] - skeleton.sole_height_m())


def build_mapping(actor: Skeleton, character: Skeleton,
                  segment_map: Mapping[str, str], *, pivot_chains: bool = False
                  ) -> CharacterMapping:
    """Correspondence, ratios, rest alignments and the character's landmarks.

    `pivot_chains`: unmapped single-child links turn with the mapped segment below them (see
    the module docstring).

    Raises:
        RetargetError: see `correspondence`; or a skeleton whose root stands no higher than
            its lowest point (no leg length to compare).
    """
    seg_of = correspondence(actor, character, segment_map)
    driver = drivers(actor, seg_of)
    anchor_of = {a: driver[c] for a, c in seg_of.items() if driver[c] != a}
    pivot_of = pivots(character, set(driver)) if pivot_chains else {}
    a_rest = actor.rest_positions_m()
    c_rest = character.rest_positions_m()

    def pivot_at(c: str) -> np.ndarray:
        return c_rest[character.index(pivot_of.get(c, c))]

    ratio: dict[str, float] = {}
    alignment: dict[str, np.ndarray] = {}
    parents = actor.parent_indices()
    for j, seg in enumerate(actor.segments):
        a = seg.name
        if a not in seg_of or a in anchor_of:
            continue
        c = seg_of[a]
        # The bone runs to the first mapped segment down the chain of main children (the
        # next joint the two skeletons share); a leaf's runs to the far end of its capsule.
        # Riders on the same character segment are passed over; a chain that ends on them
        # leaves the ratio to the mapped descendants (below).
        child = _main_child(actor, a)
        rode = False
        while child is not None and (child not in seg_of or seg_of[child] == c):
            rode = rode or child in seg_of
            child = _main_child(actor, child)
        if child is not None:
            bone_a = a_rest[actor.index(child)] - a_rest[j]
            if pivot_of:
                bone_c = pivot_at(seg_of[child]) - pivot_at(c)
            else:
                bone_c = c_rest[character.index(seg_of[child])] - c_rest[character.index(c)]
        elif rode:
            bone_a = bone_c = np.zeros(3)
        else:
            bone_a, bone_c = _far_end(seg), _far_end(character.segment(c))
            if c in pivot_of:
                bone_c = bone_c + c_rest[character.index(c)] - pivot_at(c)
        len_a, len_c = float(np.linalg.norm(bone_a)), float(np.linalg.norm(bone_c))
        if len_a > _MIN_BONE_M and len_c > _MIN_BONE_M:
            ratio[a] = len_c / len_a
            alignment[a] = min_rotation(bone_c, bone_a)
        else:
            ratio[a] = float("nan")  # filled from the parent below
            alignment[a] = np.eye(3)
    for j, seg in enumerate(actor.segments):  # parents come first
        if seg.name in ratio and not np.isfinite(ratio[seg.name]):
            ratio[seg.name] = _subtree_ratio(actor, character, seg_of, seg.name, a_rest, c_rest,
                                             pivot_of)
        if seg.name in ratio and not np.isfinite(ratio[seg.name]):
            p = parents[j]
            while p >= 0 and actor.segments[p].name not in ratio:
                p = parents[p]
            ratio[seg.name] = ratio[actor.segments[p].name] if p >= 0 else 1.0
    for a, d in anchor_of.items():  # riders take their driver's ratio and alignment
        ratio[a], alignment[a] = ratio[d], alignment[d]
    for arr in alignment.values():
        arr.setflags(write=False)

    root_a = actor.root.name
    len_a = leg_length_m(actor, root_a)
    len_c = leg_length_m(character, seg_of[root_a])
    if not (len_a > 0 and len_c > 0):
        raise RetargetError(
            f"cannot compare leg lengths: the root joint stands {len_a:.3f} m (actor "
            f"{actor.name!r}) and {len_c:.3f} m (character {character.name!r}) above the "
            "skeleton's lowest point at rest; both must stand on their feet at rest")

    def carried(lm: Landmark) -> Landmark:
        a, c = lm.segment, seg_of[lm.segment]
        if a not in anchor_of and c not in pivot_of:
            return Landmark(lm.marker, c, ratio[a] * (alignment[a].T @ lm.offset_m))
        # Measured from the anchor's joint (at the character's pivot), then expressed
        # relative to the character segment's own joint.
        d = anchor_of.get(a, a)
        offset = a_rest[actor.index(a)] - a_rest[actor.index(d)] + lm.offset_m
        shift = pivot_at(c) - c_rest[character.index(c)]
        return Landmark(lm.marker, c, shift + ratio[a] * (alignment[a].T @ offset))

    landmarks = tuple(carried(lm) for lm in actor.landmarks)
    return CharacterMapping(actor, character.with_landmarks(landmarks), seg_of, ratio,
                            alignment, len_c / len_a, anchor_of, pivot_of)


@dataclass(frozen=True)
class PosedCharacter:
    """The character posed like the actor, before any contact correction.

    Attributes:
        motion: the character's kinematic motion.
        poses: its segment poses (world positions (T, J, 3), rotations (T, J, 3, 3)).
        targets_m: (T, M, 3) landmark targets [m] in the actor's landmark order.
        ground_point_m: g0, the fixed point of the world scaling [m].
    """

    motion: Motion
    poses: SegmentPoses
    targets_m: np.ndarray
    ground_point_m: np.ndarray

    def scale_world(self, points_m: np.ndarray, leg_ratio: float) -> np.ndarray:
        """S(p) = g0 + r (p - g0) for points (..., 3) [m]."""
        return self.ground_point_m + leg_ratio * (points_m - self.ground_point_m)


def pose_character(mapping: CharacterMapping, actor_motion: Motion, actor_poses: SegmentPoses,
                   fitted_m: np.ndarray, floor_height_m: float) -> PosedCharacter:
    """Pose the character with the actor's rotations and carry the fitted landmarks onto it.

    Args:
        mapping: from `build_mapping`.
        actor_motion: the actor's motion (T frames).
        actor_poses: the actor's forward kinematics for it.
        fitted_m: (T, M, 3) fitted landmark positions [m], in `actor.landmarks` order.
        floor_height_m: the floor's height [m] (fixed by the world scaling).
    """
    actor, character = mapping.actor, mapping.character
    n_frames = actor_motion.n_frames
    a_index = {n: i for i, n in enumerate(actor.segment_names)}
    driver = drivers(actor, mapping.segment_of)  # character -> actor segment
    # Links of a pivot chain turn with the mapped segment below them.
    chain: dict[str, str] = {}
    for c, top in mapping.pivot_of.items():
        name = character.segment(c).parent
        while name is not None:
            chain[name] = c
            if name == top:
                break
            name = character.segment(name).parent
    c_parents = character.parent_indices()
    offsets = character.offsets_m()
    n_c = len(character.segments)

    rot = np.empty((n_frames, n_c, 3, 3))
    root_a = actor.root.name
    for j, seg in enumerate(character.segments):
        a = driver.get(seg.name, driver.get(chain.get(seg.name, ""), None))
        if a is not None:
            rot[:, j] = actor_poses.rotations[:, a_index[a]] @ mapping.alignment[a]
        elif c_parents[j] >= 0:
            rot[:, j] = rot[:, c_parents[j]]
        else:  # an unmatched character root turns with the segment the actor's root drives
            rot[:, j] = (actor_poses.rotations[:, 0] @ mapping.alignment[root_a])
    # Forward kinematics from a root at the origin, then shifted so the joint of the segment
    # the actor's root drives lands on the scaled actor root.
    pos = np.zeros((n_frames, n_c, 3))
    for j in range(1, n_c):
        p = c_parents[j]
        pos[:, j] = pos[:, p] + rot[:, p] @ offsets[j]
    ground = np.array([actor_poses.positions_m[0, 0, 0], actor_poses.positions_m[0, 0, 1],
                       floor_height_m])
    scaled_root = ground + mapping.leg_ratio * (actor_poses.positions_m[:, 0] - ground)
    shift = scaled_root - pos[:, character.index(mapping.segment_of[root_a])]
    pos += shift[:, None, :]

    local = rot.copy()
    for j in range(1, n_c):
        local[:, j] = np.swapaxes(rot[:, c_parents[j]], -1, -2) @ rot[:, j]
    motion = Motion(actor_motion.rate_hz, character.segment_names, pos[:, 0],
                    matrix_to_quat(local))

    seg_a = np.array([a_index[mapping.anchor(lm.segment)] for lm in actor.landmarks], dtype=int)
    pivot = mapping.pivot_of
    seg_c = np.array([character.index(pivot.get(c, c)) for c in
                      (mapping.segment_of[lm.segment] for lm in actor.landmarks)], dtype=int)
    k = np.array([mapping.ratio[lm.segment] for lm in actor.landmarks])
    targets = pos[:, seg_c] + k[None, :, None] * (fitted_m - actor_poses.positions_m[:, seg_a])
    return PosedCharacter(motion, SegmentPoses(pos, rot), targets, ground)
