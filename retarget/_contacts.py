"""Contacts: found in the actor's motion, kept on the character, blended in and out smoothly.

Detection (on the actor's fitted landmarks). A foot marker's *lift* is its height above its
planted height, the 5th percentile of its height over the frames it is slow. A foot is in
contact from a frame where one of its markers is low and slow (`contact_height_m`,
`contact_speed_m_per_s`; speeds are central differences) until none is below the looser
release thresholds (hysteresis); a contact starts as early as the speed *after* each frame says
the foot had landed (a central difference smears the landing speed); short contacts are
dropped and short breaks closed. The floor is the median over the markers on the feet of
(planted height - the marker's rest height above the actor's sole), so a flat foot on the floor
has its sole at the floor. A hand rests when all its markers stay still for
`hand_min_contact_s`, near the floor or while the body moves relative to it.

Holding. The *held* markers are the contact markers on the contact segment (foot, hand) or
below it; a marker above it (the ankle's, on the shank) turns about the planted foot and only
helps detection. Within a contact each held marker m looks planted by w_m(t) = exp(-(lift/h)^2
- (speed/v)^2) in [0, 1] (hands: speed only; the speed is the smaller of the backward and
forward ones, so a foot reads still from the frame it lands). The held point is the markers
weighted by w; it must move, from one frame to the next, as the actor's does carried through
the world scaling (r times the actor's step: "follow") or not at all ("fixed"). So the
horizontal correction grows by sum_m w'_m [a (F_m(t+1) - F_m(t)) - (X_m(t+1) - X_m(t))] per
frame (a = r or 0; F the actor's landmarks, X the mapped targets; w' = w / max(1, sum w), so a
frame where no marker is still holds little and a rolling foot is not dragged back as it lifts
off), less its mean over the contact (the least correction that does it). Heights are
absolute: the weighted markers sit as high above the floor as the actor's ("follow": frame by
frame; "fixed": at their planted heights), scaled by the contact segment's length ratio, with
the same weights w' and, for the rest (1 - sum w'), the contact's typical height correction. Hands
hold all three axes the horizontal way (what they rest on scales with the world). For the actor
itself, and for any uniform scaling about the ground in "follow" mode, the correction is
exactly zero.

Blending. Leaving a contact the correction carries on at the rate it had, that rate fading out
over `blend_s`, so the held limb's velocity stays continuous. Between two contacts of a limb up
to `bridge_s` apart it then goes smoothly (smootherstep weights) over to what the next contact
starts with; otherwise it ramps to zero over `blend_s` and back up before the next contact.
The correction moves the limb's landmarks with a spatial weight: 1 on the contact segment, its
descendants and the contact markers, falling linearly along the limb (hip to ankle, shoulder to
wrist), 0 elsewhere.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mocap.errors import RetargetError, format_choices
from mocap.skeleton import Skeleton

# Percentile of a marker's height over its slow frames taken as its planted height.
_PLANTED_PERCENTILE = 5.0
# Fewer slow frames than this and the planted height comes from all frames.
_MIN_SLOW_FRAMES = 10
# Added to every hold weight before normalising, so a frame where no marker looks planted
# shares the height goal among them equally.
_WEIGHT_FLOOR = 1e-9


@dataclass(frozen=True)
class Limb:
    """A foot or a hand that can be in contact.

    Attributes:
        name: "left_foot", "right_foot", "left_hand" or "right_hand".
        is_foot: True for feet (height matters), False for hands.
        markers: indices of its contact markers in the actor's landmark order (detection).
        held: positions within `markers` of those on the contact segment or below it (the
            hold: a marker on the shank, like the ankle's, turns about the planted foot).
        end_segment: the actor segment the contact is on (the deepest of the markers').
        spatial_weight: (M,) how much of the correction each landmark takes.
    """

    name: str
    is_foot: bool
    markers: tuple[int, ...]
    held: tuple[int, ...]
    end_segment: str
    spatial_weight: np.ndarray

    @property
    def held_markers(self) -> tuple[int, ...]:
        """Landmark indices of the held markers."""
        return tuple(self.markers[k] for k in self.held)


def _depth(skeleton: Skeleton, name: str) -> int:
    depth, seg = 0, skeleton.segment(name)
    while seg.parent is not None:
        depth, seg = depth + 1, skeleton.segment(seg.parent)
    return depth


def _subtree(skeleton: Skeleton, name: str) -> set[str]:
    out, todo = set(), [name]
    while todo:
        n = todo.pop()
        out.add(n)
        todo.extend(skeleton.children(n))
    return out


def make_limb(actor: Skeleton, name: str, is_foot: bool, marker_names: tuple[str, ...],
              setting: str) -> Limb | None:
    """The limb of some contact markers (None when none are configured).

    Raises:
        RetargetError: a configured marker is not one of the actor's landmarks.
    """
    if not marker_names:
        return None
    names = actor.landmark_names
    missing = [m for m in marker_names if m not in names]
    if missing:
        raise RetargetError(
            f"RetargetConfig.{setting} names markers {missing} that actor {actor.name!r} has "
            f"no landmarks for; its landmarks: {format_choices(names)} (set {setting}=() to "
            "skip this limb's contacts)")
    idx = tuple(names.index(m) for m in marker_names)
    segs = {actor.landmarks[i].segment for i in idx}
    end = max(sorted(segs), key=lambda s: _depth(actor, s))
    # The limb runs from the joint two segments above the contact segment (hip, shoulder).
    top = end
    for _ in range(2):
        parent = actor.segment(top).parent
        if parent is None or actor.segment(parent).parent is None:
            break
        top = parent
    rest = actor.rest_positions_m()
    p_top, p_end = rest[actor.index(top)], rest[actor.index(end)]
    axis = p_end - p_top
    limb_segments, end_segments = _subtree(actor, top), _subtree(actor, end)
    landmarks_rest = actor.rest_landmarks_m()
    weight = np.zeros(len(actor.landmarks))
    for i, lm in enumerate(actor.landmarks):
        if lm.segment in end_segments or i in idx:
            weight[i] = 1.0
        elif lm.segment in limb_segments and float(axis @ axis) > 0:
            weight[i] = float(np.clip((landmarks_rest[i] - p_top) @ axis / (axis @ axis), 0, 1))
    weight.setflags(write=False)
    held = tuple(k for k, i in enumerate(idx) if actor.landmarks[i].segment in end_segments)
    return Limb(name, is_foot, idx, held or tuple(range(len(idx))), end, weight)


def heights_above_sole_m(skeleton: Skeleton, segment: str, landmark_indices: tuple[int, ...]
                         ) -> np.ndarray:
    """Rest heights of landmarks above the lowest capsule point of a segment's subtree [m]."""
    joints = skeleton.rest_positions_m()
    below = _subtree(skeleton, segment)
    sole = min(float((joints[j] + s.capsule_ends_m)[:, 2].min() - s.radius_m)
               for j, s in enumerate(skeleton.segments) if s.name in below)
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


def smootherstep(u: np.ndarray) -> np.ndarray:
    """6u^5 - 15u^4 + 10u^3 on [0, 1] (0 and 1 outside): zero slope and curvature at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def blend(n_frames: int, runs: list[tuple[int, int]], inside: np.ndarray, blend_frames: int,
          bridge_frames: int) -> np.ndarray:
    """(T, 3) correction: `inside` on the contact frames, smooth transitions between them.

    Leaving a contact, the correction carries on at the rate it had (fading that rate out over
    the blend), so the held limb's velocity is continuous; between two contacts up to
    `bridge_frames` apart it goes over to what the next contact starts with (smootherstep
    weights), otherwise it ramps to zero over the blend and back up before the next.

    Args:
        n_frames: T.
        runs: the contact intervals [start, stop), sorted, disjoint.
        inside: (T, 3) correction, read only on contact frames.
        blend_frames: ramp length in and out of a contact [frames].
        bridge_frames: breaks up to this long interpolate between the two contacts instead.
    """
    out = np.zeros((n_frames, 3))
    if not runs:
        return out
    nb = max(1, blend_frames)
    t = np.arange(n_frames)

    def carried(frame: int, rate: np.ndarray, tt: np.ndarray) -> np.ndarray:
        # The contact's value at `frame` continued at `rate` per frame, the rate fading out.
        tau = np.abs(tt - frame).astype(float)
        sign = np.sign(tt - frame)
        fade = tau * (1.0 - smootherstep(tau / nb))
        return inside[frame] + (sign * fade)[:, None] * rate

    def rate_at(s: int, e: int, end: bool) -> np.ndarray:
        if e - s < 2:
            return np.zeros(3)
        return inside[e - 1] - inside[e - 2] if end else inside[s + 1] - inside[s]

    for s, e in runs:
        out[s:e] = inside[s:e]
    bounds = [(None, runs[0])] + list(zip(runs, runs[1:], strict=False)) + [(runs[-1], None)]
    for before, after in bounds:
        lo = 0 if before is None else before[1]
        hi = n_frames if after is None else after[0]
        if hi <= lo:
            continue
        tt = t[lo:hi]
        if before is not None:
            leave = carried(before[1] - 1, rate_at(*before, end=True), tt)
        if after is not None:
            arrive = carried(after[0], rate_at(*after, end=False), tt)
        if before is not None and after is not None and hi - lo <= max(bridge_frames, 2 * nb):
            u = smootherstep((tt - (lo - 1)) / (hi - lo + 1))[:, None]
            out[lo:hi] = (1.0 - u) * leave + u * arrive
            continue
        if before is not None:
            out[lo:hi] += leave * (1.0 - smootherstep((tt - (lo - 1)) / (nb + 1)))[:, None]
        if after is not None:
            out[lo:hi] += arrive * smootherstep((tt - (hi - nb - 1)) / (nb + 1))[:, None]
    return out


def detect_feet_and_floor(actor: Skeleton, fitted_m: np.ndarray, rate_hz: float,
                          feet: list[Limb], *, contact_height_m: float, release_height_m: float,
                          contact_speed_m_per_s: float, release_speed_m_per_s: float,
                          speed_window_s: float, min_contact_s: float, min_gap_s: float,
                          floor_height_m: float | None
                          ) -> tuple[float, bool, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Floor height, whether it was estimated, and per foot: contact mask and planted heights."""
    masks: dict[str, np.ndarray] = {}
    bases: dict[str, np.ndarray] = {}
    floor_votes = []
    for foot in feet:
        pts = fitted_m[:, list(foot.markers)]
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
        masks[foot.name] = clean(mask, _frames(min_contact_s, rate_hz),
                                 _frames(min_gap_s, rate_hz))
        bases[foot.name] = base
        held = list(foot.held)
        floor_votes.extend(base[held] - heights_above_sole_m(actor, foot.end_segment,
                                                             foot.held_markers))
    if floor_height_m is not None:
        return float(floor_height_m), False, masks, bases
    if not floor_votes:
        return 0.0, False, masks, bases
    return float(np.median(floor_votes)), True, masks, bases


def detect_hand(fitted_m: np.ndarray, root_m: np.ndarray, rate_hz: float, hand: Limb,
                floor_height_m: float, *, contact_speed_m_per_s: float,
                release_speed_m_per_s: float, speed_window_s: float, min_gap_s: float,
                hand_min_contact_s: float, hand_floor_clearance_m: float,
                hand_support_motion_m: float) -> np.ndarray:
    """(T,) bool: the hand rests on something (still, and near the floor or supporting)."""
    pts = fitted_m[:, list(hand.markers)]
    fastest = speeds_m_per_s(pts, rate_hz, speed_window_s).max(axis=1)
    still = clean(hysteresis(fastest < contact_speed_m_per_s, fastest < release_speed_m_per_s),
                  _frames(hand_min_contact_s, rate_hz), _frames(min_gap_s, rate_hz))
    centre = pts.mean(axis=1)
    out = np.zeros_like(still)
    for s, e in intervals(still):
        near_floor = float(np.min(pts[s:e, :, 2])) - floor_height_m <= hand_floor_clearance_m
        rel = centre[s:e] - root_m[s:e]
        moved = float(np.max(np.linalg.norm(rel - rel[0], axis=1))) >= hand_support_motion_m
        if near_floor or moved:
            out[s:e] = True
    return out


def _frames(seconds: float, rate_hz: float) -> int:
    return int(math.ceil(seconds * rate_hz - 1e-9))


def hold_weights(fitted_m: np.ndarray, limb: Limb, base_m: np.ndarray | None, rate_hz: float,
                 speed_window_s: float, height_scale_m: float, speed_scale_m_per_s: float
                 ) -> np.ndarray:
    """(T, K) how planted each held marker of the limb looks, in [0, 1] (1: still, and for
    feet at its planted height); `base_m` holds their planted heights."""
    pts = fitted_m[:, list(limb.held_markers)]
    speed = still_speeds_m_per_s(pts, rate_hz, speed_window_s)
    expo = (speed / speed_scale_m_per_s) ** 2
    if base_m is not None:
        expo = expo + ((pts[..., 2] - base_m) / height_scale_m) ** 2
    return np.exp(-expo)


def normalised(weights: np.ndarray) -> np.ndarray:
    """Weights summing to 1 per frame (all alike where none looks planted)."""
    w = weights + _WEIGHT_FLOOR
    return w / w.sum(axis=1, keepdims=True)


def confident(weights: np.ndarray) -> np.ndarray:
    """Weights summing to at most 1 per frame: a frame where no marker looks planted holds
    little (so a rolling foot's markers are not dragged back as it lifts off)."""
    return weights / np.maximum(weights.sum(axis=1, keepdims=True), 1.0)


def limb_correction(limb: Limb, mask: np.ndarray, weights: np.ndarray, fitted_m: np.ndarray,
                    targets_m: np.ndarray, leg_ratio: float, contact_ratio: float,
                    base_m: np.ndarray | None, floor_height_m: float, fixed: bool,
                    blend_frames: int, bridge_frames: int) -> np.ndarray:
    """(T, 3) correction of one limb (see the module docstring).

    Args:
        limb, mask, weights: the limb, its contact frames and hold weights (T, K) from
            `hold_weights`.
        fitted_m: (T, M, 3) the actor's fitted landmarks [m].
        targets_m: (T, M, 3) the mapped (uncorrected) character targets [m].
        leg_ratio: r, the world scaling factor.
        contact_ratio: length ratio of the contact segment (heights above the floor scale
            with it).
        base_m: (K,) the actor's planted heights of the held markers [m] (feet), None for
            hands.
        floor_height_m: the floor [m].
        fixed: hold one spot per contact (else follow the actor's planted point, scaled).
        blend_frames, bridge_frames: see `blend`.
    """
    idx = list(limb.held_markers)
    actor = fitted_m[:, idx]  # (T, K, 3)
    mapped = targets_m[:, idx]
    follow = 0.0 if fixed else leg_ratio
    # Per frame, how far the held point must move (follow: as the actor's, scaled) minus how
    # far the mapped one does; summed up, that is the correction that removes the slip.
    sure = confident(weights)
    confidence = sure.sum(axis=1)
    step = np.zeros((mask.shape[0], 3))
    step[:-1] = np.einsum("tk,tkx->tx", sure[:-1],
                          follow * np.diff(actor, axis=0) - np.diff(mapped, axis=0))
    free_axes = slice(0, 2) if limb.is_foot else slice(0, 3)
    runs = intervals(mask)
    inside = np.zeros((mask.shape[0], 3))
    for s, e in runs:
        path = np.zeros((e - s, 3))
        path[1:] = np.cumsum(step[s:e - 1], axis=0)
        path -= path.mean(axis=0)  # the least correction that holds the point
        inside[s:e, free_axes] = path[:, free_axes]
        if limb.is_foot:
            # Heights are absolute: the held markers sit above the floor as high as the
            # actor's, scaled with the contact segment. Where no marker looks planted (a foot
            # rolling off) the height correction relaxes to its typical value over the contact
            # instead of pulling the lifting foot down.
            height = base_m[None, :] if fixed and base_m is not None else actor[s:e, :, 2]
            goal = floor_height_m + contact_ratio * (height - floor_height_m)
            gap = goal - mapped[s:e, :, 2]
            held = np.einsum("tk,tk->t", sure[s:e], gap)
            typical = held.sum() / confidence[s:e].sum() if confidence[s:e].sum() > 0 \
                else float(np.mean(gap))
            inside[s:e, 2] = held + (1.0 - confidence[s:e]) * typical
    return blend(mask.shape[0], runs, inside, blend_frames, bridge_frames)


def planted_skate_m(points_m: np.ndarray, weights: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Horizontal per-frame travel [m] of the planted point (the markers weighted by how
    planted they look, normalised), for every pair of consecutive frames inside one contact."""
    if points_m.shape[0] < 2:
        return np.zeros(0)
    both = mask[1:] & mask[:-1]
    step = np.einsum("tk,tkx->tx", normalised(weights)[:-1],
                     points_m[1:] - points_m[:-1])[:, :2]
    return np.linalg.norm(step[both], axis=1)


def sole_lift_m(points_m: np.ndarray, floor_height_m: float, heights_m: np.ndarray
                ) -> np.ndarray:
    """(T,) the lowest marker's height above the floor minus its rest height above the sole:
    the foot's clearance (0 = flat on the floor, < 0 = into it) [m]."""
    return np.min(points_m[..., 2] - floor_height_m - heights_m[None, :], axis=1)
