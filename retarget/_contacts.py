"""Contacts: found in the actor's motion, kept on the character, blended in and out smoothly.

Detection (on the actor's fitted landmarks): the feet's contacts and the floor by
`mocap.contacts.detect_feet_and_floor` (see there), whose shared rules this module re-exports
for the stage. A hand rests when all its markers stay still for `hand_min_contact_s`, near the
floor or while the body moves relative to it.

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

from dataclasses import dataclass

import numpy as np

from mocap.contacts import (
    ContactMarkers,
    clean,
    duration_frames,
    feet,
    hysteresis,
    intervals,
    speeds_m_per_s,
    still_speeds_m_per_s,
)
from mocap.contacts import detect_feet_and_floor as detect_feet_and_floor
from mocap.contacts import heights_above_sole_m as heights_above_sole_m
from mocap.errors import RetargetError, SkeletonError, format_choices
from mocap.skeleton import Skeleton

# Added to every hold weight before normalising, so a frame where no marker looks planted
# shares the height goal among them equally.
_WEIGHT_FLOOR = 1e-9


@dataclass(frozen=True)
class Limb(ContactMarkers):
    """A foot or a hand that can be in contact (its contact markers, see `ContactMarkers`).

    Attributes:
        name: "left_foot", "right_foot", "left_hand" or "right_hand".
        markers: indices of its contact markers in the actor's landmark order (detection).
        held: positions within `markers` of those on the contact segment or below it (the
            hold: a marker on the shank, like the ankle's, turns about the planted foot).
        end_segment: the actor segment the contact is on (the deepest of the markers').
        is_foot: True for feet (height matters), False for hands.
        spatial_weight: (M,) how much of the correction each landmark takes.
    """

    is_foot: bool
    spatial_weight: np.ndarray


def _depth(skeleton: Skeleton, name: str) -> int:
    depth, seg = 0, skeleton.segment(name)
    while seg.parent is not None:
        depth, seg = depth + 1, skeleton.segment(seg.parent)
    return depth


def _check_on_foot(actor: Skeleton, name: str, end: str, setting: str) -> None:
    """Raise unless `end` is on the foot of the limb's side ("left..." or "right...") or on
    its leg (an ancestor of the ankle segment below the root)."""
    try:
        left, right = feet(actor)
    except SkeletonError as exc:
        raise RetargetError(f"RetargetConfig.{setting}: actor {actor.name!r} has no feet to "
                            f"hold: {exc}") from None
    foot = left if name.startswith("left") else right
    leg, seg = set(foot.segments), actor.segment(foot.ankle_segment)
    while seg.parent is not None and actor.segment(seg.parent).parent is not None:
        leg.add(seg.parent)
        seg = actor.segment(seg.parent)
    if end not in leg:
        raise RetargetError(
            f"RetargetConfig.{setting} puts the {foot.side} foot's contact on segment {end!r}, "
            f"which is not on actor {actor.name!r}'s {foot.side} leg "
            f"{format_choices(sorted(leg))} (the foot {foot.ankle_segment!r} found from its "
            "tree)")


def make_limb(actor: Skeleton, name: str, is_foot: bool, marker_names: tuple[str, ...],
              setting: str) -> Limb | None:
    """The limb of some contact markers (None when none are configured).

    Raises:
        RetargetError: a configured marker is not one of the actor's landmarks, or a foot's
            markers are not on that foot or its leg (`mocap.contacts.feet`).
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
    if is_foot:
        _check_on_foot(actor, name, end, setting)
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
    limb_segments, end_segments = set(actor.subtree_names(top)), set(actor.subtree_names(end))
    landmarks_rest = actor.rest_landmarks_m()
    weight = np.zeros(len(actor.landmarks))
    for i, lm in enumerate(actor.landmarks):
        if lm.segment in end_segments or i in idx:
            weight[i] = 1.0
        elif lm.segment in limb_segments and float(axis @ axis) > 0:
            weight[i] = float(np.clip((landmarks_rest[i] - p_top) @ axis / (axis @ axis), 0, 1))
    weight.setflags(write=False)
    held = tuple(k for k, i in enumerate(idx) if actor.landmarks[i].segment in end_segments)
    return Limb(name=name, markers=idx, held=held or tuple(range(len(idx))), end_segment=end,
                is_foot=is_foot, spatial_weight=weight)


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


def detect_hand(fitted_m: np.ndarray, root_m: np.ndarray, rate_hz: float, hand: Limb,
                floor_height_m: float, *, contact_speed_m_per_s: float,
                release_speed_m_per_s: float, speed_window_s: float, min_gap_s: float,
                hand_min_contact_s: float, hand_floor_clearance_m: float,
                hand_support_motion_m: float) -> np.ndarray:
    """(T,) bool: the hand rests on something (still, and near the floor or supporting)."""
    pts = fitted_m[:, list(hand.markers)]
    fastest = speeds_m_per_s(pts, rate_hz, speed_window_s).max(axis=1)
    still = clean(hysteresis(fastest < contact_speed_m_per_s, fastest < release_speed_m_per_s),
                  duration_frames(hand_min_contact_s, rate_hz), duration_frames(min_gap_s, rate_hz))
    centre = pts.mean(axis=1)
    out = np.zeros_like(still)
    for s, e in intervals(still):
        near_floor = float(np.min(pts[s:e, :, 2])) - floor_height_m <= hand_floor_clearance_m
        rel = centre[s:e] - root_m[s:e]
        moved = float(np.max(np.linalg.norm(rel - rel[0], axis=1))) >= hand_support_motion_m
        if near_floor or moved:
            out[s:e] = True
    return out


# Within a hand's markers, the lowest (on the actor) carries the floor hold; one 10 mm higher
# weighs e^-1 as much (a soft minimum, so the hold does not jump between markers).
_HAND_LOW_SCALE_M = 0.01
# The floor's lower bound on a hand's targets eases in over this much [m] (its lift has a
# continuous rate: x^2 / (4 s) for 0 < x < 2 s of the bound's excess x, then x - s).
_HAND_BOUND_EASE_M = 0.005


def _eased(x: np.ndarray, s: float) -> np.ndarray:
    """0 for x <= 0, x^2 / (4 s) up to 2 s, then x - s: a ramp with a continuous slope."""
    return np.where(x <= 0.0, 0.0, np.where(x < 2.0 * s, x * x / (4.0 * s), x - s))


def hand_floor_correction(hand: Limb, fitted_m: np.ndarray, targets_m: np.ndarray,
                          contact_ratio: float, floor_height_m: float, clearance_m: float
                          ) -> np.ndarray:
    """(T,) height correction [m] that keeps a hand on the floor side the actor's is, as a
    planted foot's heights are kept (heights above the floor scale with the hand,
    `contact_ratio`):

    - hold: where the actor's lowest hand marker is within `clearance_m` of the floor, the
      targets' hand markers go to the actor's heights above the floor, scaled (up or down; a
      soft minimum over the markers, the actor's lowest leading); the hold fades out
      (smootherstep) from there to 2 `clearance_m`;
    - bound: elsewhere (the rest of the fade) no hand marker goes lower than the actor's
      height, scaled, and no lower than 2 `clearance_m`, scaled: the hand is lifted by the
      largest excess, eased in over 10 mm.

    A hand planted in a handstand, a cartwheel or a roll touches the floor for less than the
    hand contacts' `hand_min_contact_s` while it moves; without this a character with longer
    arms than the actor's puts its hands through the floor (toon, up to 0.6 m in CMU 85_02's
    flips). Where the actor's hands stay 2 `clearance_m` above the floor and the targets'
    hands above that height, scaled, the correction is exactly 0.

    Args:
        hand: the hand (its contact markers, `Limb.markers`).
        fitted_m: (T, M, 3) the actor's fitted landmarks [m].
        targets_m: (T, M, 3) the character's targets so far [m].
        contact_ratio: the hand segment's length ratio, character over actor [-].
        floor_height_m: the floor [m].
        clearance_m: see above [m].
    """
    idx = list(hand.markers)
    actor = fitted_m[:, idx, 2] - floor_height_m  # (T, K)
    mapped = targets_m[:, idx, 2] - floor_height_m
    low = actor.min(axis=1)
    near = 1.0 - smootherstep((low - clearance_m) / clearance_m)
    bound = contact_ratio * np.minimum(actor, 2.0 * clearance_m)
    out = (1.0 - near) * _eased((bound - mapped).max(axis=1), _HAND_BOUND_EASE_M)
    on = near > 0.0
    if on.any():
        soft = np.exp(-(actor[on] - low[on, None]) / _HAND_LOW_SCALE_M)
        soft /= soft.sum(axis=1, keepdims=True)
        gap = contact_ratio * actor[on] - mapped[on]
        out[on] += near[on] * np.einsum("tk,tk->t", soft, gap)
    return out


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
