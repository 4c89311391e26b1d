"""The feet against the floor, from the marker targets: the soles' contact boxes fitted to the
data (`fit_soles`), where the targets put those soles (`sole_heights_m`), landing frames and
the legs' share of a foot's lift (`leg_weights`). Planted tags and the floor, when the inputs
do not give them, come from `mocap.contacts` (see `simulate.stage`).

Speeds are central differences over +-25 ms, which keeps 1 mm marker noise at 120 Hz from
reading as tens of cm/s.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from mocap.contacts import Foot, speeds_m_per_s
from mocap.rigid import kabsch
from mocap.skeleton import Skeleton
from mocap.units import matrix_to_quat, quat_to_matrix
from simulate._model import Sole

# Speeds are central differences over this window [s] (+-25 ms).
_SPEED_WINDOW_S = 0.05


def marker_speeds_m_per_s(positions_m: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T, K) speeds [m/s] of (T, K, 3) trajectories by central differences over +-25 ms
    (one-sided at the ends; `mocap.contacts.speeds_m_per_s`); NaN where a needed sample is
    NaN."""
    return speeds_m_per_s(positions_m, rate_hz, _SPEED_WINDOW_S)


# A foot needs this many flat planted frames for its sole to be fitted (else it keeps the
# capsule's bounding box).
_MIN_FLAT_FRAMES = 10
# Foot landmarks spanning less than this across their second principal direction [m] are
# too nearly collinear to give the foot's orientation.
_MIN_LANDMARK_SPREAD_M = 0.01
# Rounds of the sole fit's alternating edge assignment (it settles in a few).
_SOLE_FIT_ROUNDS = 20
# Both sole edges count as on the floor when their heights differ by less than this [m].
_SOLE_BOTH_EDGES_M = 0.002


def _rigid_fits(points_m: np.ndarray, targets_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3, 3) rotations R and (F, 3) origins o with targets ~ o + R points (Kabsch, per
    frame, every point weighing alike), for (K, 3) points in a segment frame and (F, K, 3)
    finite targets [m]."""
    rot, origin, _ = kabsch(points_m, targets_m, np.ones(targets_m.shape[:2]))
    return rot, origin


def fit_soles(character: Skeleton, feet: tuple[Foot, Foot], targets_m: np.ndarray,
              planted: np.ndarray, floor_height_m: float, rate_hz: float,
              speed_m_per_s: float, percentile: float = 50.0, toes: bool = True
              ) -> dict[str, Sole | None]:
    """Each foot's contact box, placed so that the sole rests on the floor whenever the
    targets say the foot stands on it.

    The template's foot capsule (scaled with the character) sits wherever the template put
    it, not where the sole under the captured markers is: on CMU 01_01 the planted targets
    hold the actor's capsule box 5-12 mm into the floor, the foot tilted ~4 deg from its rest
    pose, and a scaled character carries that mismatch scaled. So the sole is read from the
    data. On the frames where the foot is tagged planted and one of its ankle-segment
    markers is still (slower than `speed_m_per_s`: that point is on the floor), a rigid fit
    of the segment's landmarks onto their targets gives the segment's pose. The sole has two
    edges across the foot, the heel's (below the rearmost landmark, the heel marker) and the
    ball's (below the foremost, the toe marker at the ball of the foot); on each such frame
    the lower of the two (both, when within 2 mm) is on the floor, which gives that edge's
    height below the landmarks, and each edge's height is the median over its frames
    (alternating assignment and medians until they settle). The roll across the foot is the
    mean world up direction of the frames where all the markers are still. The box lies on
    the plane through the two edges, as wide as the segment's capsule. With `toes`, a toe
    segment gets a box on the same plane (the toes' rest frame is the foot's) from the ball
    to its capsule's far end; otherwise it gets no contact box.

    A foot with fewer than 3 (non-collinear) landmarks on its ankle segment, or fewer than
    10 such frames, is left out of the result (it keeps its capsule's bounding box).

    Args:
        character: the character, with landmarks.
        feet: its feet (`find_feet`).
        targets_m: (T, M, 3) marker targets in landmark order, NaN = no pull [m].
        planted: (T, 2) bool left / right foot planted.
        floor_height_m: the floor [m].
        rate_hz: frame rate [Hz].
        speed_m_per_s: a marker slower than this is still [m/s].
        toes: give toe segments a box on the fitted sole.

    Returns:
        Segment name -> its contact box (None: no contact box on that segment).
    """
    out: dict[str, Sole | None] = {}
    for side, foot in enumerate(feet):
        seg = character.segment(foot.ankle_segment)
        idx = [i for i, lm in enumerate(character.landmarks) if lm.segment == seg.name]
        if len(idx) < 3:
            continue
        points = np.array([character.landmarks[i].offset_m for i in idx])
        spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
        if spread[1] / np.sqrt(len(idx)) < _MIN_LANDMARK_SPREAD_M:
            continue
        tracks = targets_m[:, idx]
        seen = planted[:, side] & np.all(np.isfinite(tracks), axis=(1, 2))
        with np.errstate(invalid="ignore"):
            still = marker_speeds_m_per_s(tracks, rate_hz) < speed_m_per_s
        touching = seen & still.any(axis=1)
        if touching.sum() < _MIN_FLAT_FRAMES:
            continue
        flat = seen & still.all(axis=1)
        rot, origin = _rigid_fits(points, tracks[touching])
        up = rot[:, 2, :]  # world +Z in the segment frame, per touching frame
        lift = origin[:, 2] - floor_height_m  # the segment origin's height above the floor
        normal = up[flat[touching]].mean(axis=0) if flat.sum() >= _MIN_FLAT_FRAMES \
            else up.mean(axis=0)
        normal /= np.linalg.norm(normal)
        forward = np.array([1.0, 0.0, 0.0]) - normal[0] * normal
        forward /= np.linalg.norm(forward)
        lateral = np.cross(normal, forward)
        along = points @ forward
        ends = seg.capsule_ends_m
        across = float(np.mean(ends @ lateral))
        back, ball = float(along.min()), float(along.max())
        if foot.toe_segment == foot.ankle_segment:
            # No toe segment: the foot reaches to its capsule's far end.
            ball = max(ball, float((ends @ forward).max()) + seg.radius_m)
        # Edge e's line: q_e + z_e normal; its height on frame t: lift + up . q_e + z_e up . n.
        q = np.array([back * forward + across * lateral, ball * forward + across * lateral])
        base = lift[:, None] + up @ q.T  # (F, 2)
        gain = (up @ normal)[:, None]
        below = -base / gain  # (F, 2): z_e that puts edge e on the floor on that frame
        z = np.full(2, float(np.median(below.max(axis=1))))
        for _ in range(_SOLE_FIT_ROUNDS):
            h = base + z[None, :] * gain
            new = z.copy()
            for e in (0, 1):
                on = h[:, e] <= h[:, 1 - e] + _SOLE_BOTH_EDGES_M
                if on.any():
                    new[e] = float(np.percentile(below[on, e], percentile))
            if np.allclose(new, z, atol=1e-6, rtol=0.0):
                break
            z = new
        heel = q[0] + z[0] * normal
        toe_edge = q[1] + z[1] * normal
        sole_fwd = (toe_edge - heel) / np.linalg.norm(toe_edge - heel)
        sole_up = np.cross(sole_fwd, lateral)
        half_z = 0.5 * seg.radius_m
        axes = np.stack([sole_fwd, lateral, sole_up], axis=1)  # box axes, segment frame
        length = float(np.linalg.norm(toe_edge - heel))
        out[seg.name] = _sole_box(seg.name, heel, axes, 0.0, length, seg.radius_m, half_z)
        if foot.toe_segment != foot.ankle_segment:
            toe = character.segment(foot.toe_segment)
            tips = toe.offset_m + toe.capsule_ends_m
            tip = float(((tips - heel) @ sole_fwd).max()) + toe.radius_m
            # The toes' rest frame is the foot's, shifted to their joint.
            out[toe.name] = (_sole_box(toe.name, heel - toe.offset_m, axes, length, tip,
                                       seg.radius_m, half_z)
                             if toes and tip > length + 1e-3 else None)
    return out


def _sole_box(segment: str, heel_m: np.ndarray, axes: np.ndarray, start_m: float,
              stop_m: float, half_width_m: float, half_height_m: float) -> Sole:
    """A box lying on the sole plane from `start_m` to `stop_m` ahead of the heel edge's
    middle `heel_m` (segment frame), `axes` its (forward, lateral, up) columns."""
    centre = heel_m + 0.5 * (start_m + stop_m) * axes[:, 0] + half_height_m * axes[:, 2]
    quat = matrix_to_quat(axes)
    return Sole(segment, (float(centre[0]), float(centre[1]), float(centre[2])),
                (float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
                (0.5 * (stop_m - start_m), half_width_m, half_height_m))


def _sole_fits(character: Skeleton, feet: tuple[Foot, Foot], boxes: dict[str, Sole],
               targets_m: np.ndarray
               ) -> Iterator[tuple[int, Sole, np.ndarray, np.ndarray, np.ndarray]]:
    """Per foot with a box and 3+ landmarks on its ankle segment: (side, its box, (T,) the
    frames where they are all seen, and there the rigid fit of the segment (rotations
    (n, 3, 3), origins (n, 3)) onto the targets)."""
    for side, foot in enumerate(feet):
        box = boxes.get(foot.ankle_segment)
        idx = [i for i, lm in enumerate(character.landmarks) if lm.segment == foot.ankle_segment]
        if box is None or len(idx) < 3:
            continue
        tracks = targets_m[:, idx]
        ok = np.all(np.isfinite(tracks), axis=(1, 2))
        if not ok.any():
            continue
        points = np.array([character.landmarks[i].offset_m for i in idx])
        rot, origin = _rigid_fits(points, tracks[ok])
        yield side, box, ok, rot, origin


def sole_heights_m(character: Skeleton, feet: tuple[Foot, Foot], boxes: dict[str, Sole],
                   targets_m: np.ndarray, floor_height_m: float) -> np.ndarray:
    """(T, 2) height above the floor of the lowest corner of each foot's ankle-segment contact
    box where the targets put the segment (a rigid fit of its landmarks per frame) [m]; NaN
    where fewer than 3 of them are seen or the foot has no box given."""
    out = np.full((targets_m.shape[0], 2), np.nan)
    signs = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)])
    for side, box, ok, rot, origin in _sole_fits(character, feet, boxes, targets_m):
        turn = quat_to_matrix(np.array(box.quat))
        corners = np.array(box.pos_m) + (signs * np.array(box.half_size_m)) @ turn.T  # (4, 3)
        z = origin[:, 2:3] + np.einsum("fk,ck->fc", rot[:, 2, :], corners)
        out[ok, side] = z.min(axis=1) - floor_height_m
    return out


def sole_axes_z(character: Skeleton, feet: tuple[Foot, Foot], boxes: dict[str, Sole],
                targets_m: np.ndarray) -> np.ndarray:
    """(T, 2, 3) world-up components of each foot's sole axes (its ankle-segment contact
    box's +x forward, +y across, +z the sole's normal) where the targets put the segment (a
    rigid fit of its landmarks per frame) [-]: (0, 0, 1) the sole flat on the floor; +-1 in y
    the foot on its side; < 0 in z the sole facing up (on its top); NaN where fewer than 3 of
    its landmarks are seen or the foot has no box given."""
    out = np.full((targets_m.shape[0], 2, 3), np.nan)
    for side, box, ok, rot, _ in _sole_fits(character, feet, boxes, targets_m):
        axes = quat_to_matrix(np.array(box.quat))  # columns: the box's axes, segment frame
        out[ok, side] = rot[:, 2, :] @ axes
    return out


def sole_sweep(character: Skeleton, foot: Foot, boxes: dict[str, Sole], targets_m: np.ndarray,
               floor_height_m: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the targets carry a foot's soles: (T, P) the heights above the floor of the
    lowest bottom corner of each part of its soles (the ankle segment's box's heel edge and
    ball edge and, at their rest pose on it, the toes' box) [m] and (T,) the fastest of those
    corners' horizontal speeds [m/s] (central differences over +-25 ms), from a rigid fit of
    the ankle segment's landmarks per frame; NaN where fewer than 3 of them are seen, and
    (T, 0) heights where the ankle segment has no box."""
    n = targets_m.shape[0]
    heel_ball = np.array([[sx, sy, -1.0] for sx in (-1, 1) for sy in (-1, 1)])
    parts: list[np.ndarray] = []
    for segment in foot.segments:
        box = boxes.get(segment)
        if box is None:
            continue
        shift = (np.zeros(3) if segment == foot.ankle_segment
                 else character.segment(segment).offset_m)
        turn = quat_to_matrix(np.array(box.quat))
        corners = shift + np.array(box.pos_m) + (heel_ball * np.array(box.half_size_m)) @ turn.T
        if segment == foot.ankle_segment:
            parts += [corners[:2], corners[2:]]  # the heel's edge (-x), the ball's (+x)
        else:
            parts.append(corners)
    idx = [i for i, lm in enumerate(character.landmarks) if lm.segment == foot.ankle_segment]
    if foot.ankle_segment not in boxes or len(idx) < 3:
        return np.full((n, 0), np.nan), np.full(n, np.nan)
    height, speed = np.full((n, len(parts)), np.nan), np.full(n, np.nan)
    tracks = targets_m[:, idx]
    ok = np.all(np.isfinite(tracks), axis=(1, 2))
    if not ok.any():
        return height, speed
    points = np.concatenate(parts)
    offsets = np.array([character.landmarks[i].offset_m for i in idx])
    rot, origin = _rigid_fits(offsets, tracks[ok])
    where = np.full((n, len(points), 3), np.nan)
    where[ok] = origin[:, None, :] + np.einsum("fij,kj->fki", rot, points)
    ends = np.cumsum([0] + [len(q) for q in parts])
    for k in range(len(parts)):
        height[ok, k] = where[ok, ends[k]:ends[k + 1], 2].min(axis=1) - floor_height_m
    flat = where.copy()
    flat[..., 2] = 0.0
    speed = np.max(marker_speeds_m_per_s(flat, rate_hz), axis=1)
    return height, speed


def foot_point_speeds_m_per_s(character: Skeleton, foot: Foot, points_m: np.ndarray,
                              targets_m: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T, K) horizontal speeds [m/s] of (K, 3) points in the ankle segment's frame [m] where
    the targets put that segment (a rigid fit of its landmarks per frame), by central
    differences over +-25 ms; NaN where fewer than 3 of its landmarks are seen."""
    n = targets_m.shape[0]
    out = np.full((n, len(points_m)), np.nan)
    idx = [i for i, lm in enumerate(character.landmarks) if lm.segment == foot.ankle_segment]
    if len(idx) < 3 or not len(points_m):
        return out
    tracks = targets_m[:, idx]
    ok = np.all(np.isfinite(tracks), axis=(1, 2))
    if not ok.any():
        return out
    offsets = np.array([character.landmarks[i].offset_m for i in idx])
    rot, origin = _rigid_fits(offsets, tracks[ok])
    where = np.full((n, len(points_m), 3), np.nan)
    where[ok] = origin[:, None, :] + np.einsum("fij,kj->fki", rot, points_m)
    where[..., 2] = 0.0
    return marker_speeds_m_per_s(where, rate_hz)


# Landing frames: the frame before a fast descent near the floor and this many after it are
# stepped finer too (the foot meets the floor within a frame of the targets saying so, and
# the contact settles over the next two).
_LANDING_FRAMES_BEFORE = 1
_LANDING_FRAMES_AFTER = 2
# A foot that will reach the floor within this many frames at its present descent speed is
# landing.
_LANDING_LOOKAHEAD_FRAMES = 2


def landing_frames(heights_m: np.ndarray, rate_hz: float, height_m: float,
                   speed_m_per_s: float) -> np.ndarray:
    """(T,) bool: frames where a foot comes down onto the floor fast.

    Args:
        heights_m: (T, 2) the feet's lowest sole heights above the floor (`sole_heights_m`),
            NaN = unknown [m].
        rate_hz: frame rate [Hz].
        height_m: a foot lower than this, plus the way it descends in the next two frames,
            above the floor [m] ...
        speed_m_per_s: ... descending faster than this lands [m/s].
    """
    n = heights_m.shape[0]
    # Descent speed by central differences over +-25 ms, as the planted detector's speeds
    # (1 mm marker noise would read as 0.2 m/s from one frame to the next).
    k = max(1, int(round(0.5 * _SPEED_WINDOW_S * rate_hz)))
    idx = np.arange(n)
    hi, lo = np.minimum(idx + k, n - 1), np.maximum(idx - k, 0)
    drop = (heights_m[lo] - heights_m[hi]) * rate_hz / np.maximum(hi - lo, 1)[:, None]
    with np.errstate(invalid="ignore"):
        # Within `height_m` of the floor, plus the way it comes down in the next frames.
        near = heights_m < height_m + _LANDING_LOOKAHEAD_FRAMES * drop / rate_hz
        land = np.any(near & (drop > speed_m_per_s), axis=1)
    out = land.copy()
    for k in range(1, _LANDING_FRAMES_AFTER + 1):
        out[k:] |= land[:n - k]
    for k in range(1, _LANDING_FRAMES_BEFORE + 1):
        out[:n - k] |= land[k:]
    return out


def hand_weights(character: Skeleton, hand: str) -> np.ndarray:
    """(M,) how much each landmark moves with a hand: 1 on the hand and below it, falling
    linearly along the arm from the wrist to the shoulder joint (0) at rest, 0 elsewhere."""
    parents = character.parent_indices()
    rest = character.rest_positions_m()
    end = character.index(hand)
    elbow = int(parents[end])
    shoulder = int(parents[elbow]) if elbow >= 0 else -1
    top = shoulder if shoulder >= 0 else max(elbow, end)
    axis = rest[end] - rest[top]
    below = set(character.subtree_names(hand))
    arm = {character.segments[j].name for j in (elbow, shoulder) if j >= 0}
    landmarks = character.rest_landmarks_m()
    out = np.zeros(len(character.landmarks))
    for i, lm in enumerate(character.landmarks):
        if lm.segment in below:
            out[i] = 1.0
        elif lm.segment in arm and float(axis @ axis) > 0.0:
            out[i] = float(np.clip((landmarks[i] - rest[top]) @ axis / (axis @ axis), 0.0, 1.0))
    return out


def leg_weights(character: Skeleton, foot: Foot) -> np.ndarray:
    """(M,) how much each landmark moves with a foot: 1 on the foot's segments, falling
    linearly along the leg from the ankle joint to the hip joint (0) at rest, 0 elsewhere."""
    parents = character.parent_indices()
    rest = character.rest_positions_m()
    ankle = character.index(foot.ankle_segment)
    knee = int(parents[ankle])
    hip = int(parents[knee]) if knee >= 0 else -1
    top = hip if hip >= 0 else max(knee, ankle)
    axis = rest[ankle] - rest[top]
    leg = {character.segments[j].name for j in (knee, hip) if j >= 0}
    landmarks = character.rest_landmarks_m()
    out = np.zeros(len(character.landmarks))
    for i, lm in enumerate(character.landmarks):
        if lm.segment in foot.segments:
            out[i] = 1.0
        elif lm.segment in leg and float(axis @ axis) > 0.0:
            out[i] = float(np.clip((landmarks[i] - rest[top]) @ axis / (axis @ axis), 0.0, 1.0))
    return out
