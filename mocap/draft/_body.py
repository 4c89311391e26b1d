"""The body's geometry when the motion cannot tell its bones apart (a still body).

An upright body (z up, feet on the floor) shows its parts by where they lie, whatever it does:
its left-right axis from its mirror symmetry (the vertical plane that maps the markers onto
each other best, tracked from frame to frame so that a turning body keeps one left and a frame
whose best plane is the frontal one does not flip it), forward from the feet (each foot's
highest marker near the floor, the ankle, lies behind its toe and forefoot markers, whether
the foot stands flat or pivots on its heel), and, against the template's proportions
(`mocap.skeleton.human_template` scaled to the body's height), each marker's part by its
height, its distance to the side of the midplane and its distance from the limb's root joint
(`still_labels`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

# A body is upright when its markers span at least this much height [m] (median over frames):
# a standing adult's 1.5-1.8 m; crouching, lying or rolling 0.3-1.0 m.
UPRIGHT_SPAN_M = 1.2
# The foot zone: markers at most this high [m] above the frame's lowest marker (a foot's toe,
# heel and ankle markers lie 0-12 cm up; a shank marker 30 cm).
FOOT_ZONE_M = 0.15
# A foot votes on forward with at least this many markers in the foot zone: its highest (the
# ankle's) and two more to lie ahead of it (the template's toe, heel and ankle; HDM05 adds
# the fifth metatarsal).
FOOT_MARKERS = 3
# Forward is trusted when the feet agree on at least this fraction of the frames (of those
# with a foot on the floor). Measured along the pelvis's own left axis: 88-100 % in the
# upright 2 s slices of CMU 01_01 and 85_02, HDM05 bd and mm (88 %: a half turn on the spot,
# the feet pivoting); with the height-position covariance vote used before, 86-100 % where the
# subject stands or walks, 20-75 % where it crouches or lies.
FEET_AGREE = 0.75
# Mirror planes tried: this many directions over half a turn (3 degrees apart), fitted on at
# most MIRROR_FRAMES frames (a plane per frame; the frames between take the nearest one's).
MIRROR_DIRECTIONS = 60
MIRROR_FRAMES = 40
# Between two fitted frames the mirror plane turns by less than this [rad]. A frame's best
# plane can jump about 90 deg to the body's frontal plane (arms hanging, a crouch: the body
# nearly as symmetric front to back as left to right; measured on HDM05 mm and CMU 01_01's
# 2 s slices, 1-8 of 40 frames), which a turn of 45 deg between frames cannot be told from;
# at MIRROR_FRAMES over a 2 s slice that is 2.5 turns a second, a pirouette's rate (the
# turns in the slices: 0.5 turn in 1.7 s).
MIRROR_STEP_RAD = np.pi / 4


@dataclass(frozen=True)
class BodyFrame:
    """An upright body's axes on every sampled frame.

    Attributes:
        left: (F, 3) unit horizontal left axis.
        forward: (F, 3) unit horizontal forward axis (left = up x forward).
        origin_m: (F, 3) a point of the midplane at the height of the frame's lowest marker [m].
        scale: the body's size over the template's (height of its head markers above its
            feet's).
        feet_agree: fraction of the frames whose feet gave that forward [-].
    """

    left: np.ndarray
    forward: np.ndarray
    origin_m: np.ndarray
    scale: float
    feet_agree: float

    def coordinates(self, p: np.ndarray) -> np.ndarray:
        """(F, K, 3) positions -> (F, K, 3) body coordinates [m]: left, forward, height."""
        d = p - self.origin_m[:, None]
        return np.stack([np.einsum("fki,fi->fk", d, self.left),
                         np.einsum("fki,fi->fk", d, self.forward), d[..., 2]], axis=-1)


def is_upright(p: np.ndarray) -> bool:
    """Whether the (F, M, 3) sampled markers stand as an upright body (UPRIGHT_SPAN_M)."""
    with np.errstate(all="ignore"):
        span = np.nanmax(p[..., 2], axis=1) - np.nanmin(p[..., 2], axis=1)
    span = span[np.isfinite(span)]
    return bool(span.size) and float(np.median(span)) >= UPRIGHT_SPAN_M


def feet_forward(p: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Per frame +1 when `candidate` (F, 3) points forward by the feet, -1 when backward, 0
    when no foot has FOOT_MARKERS markers in the foot zone: each foot's highest marker there
    (the ankle; the heel when the heel is raised) lies behind its others (the toe and the
    forefoot; the heel behind the ankle by less than the toe is ahead of it), and the feet
    (the zone's markers split at their widest gap across `candidate`) vote."""
    z = p[..., 2]
    with np.errstate(all="ignore"):
        h = z - np.nanmin(z, axis=1, keepdims=True)
        low = h < FOOT_ZONE_M
        along = np.einsum("fmi,fi->fm", p, candidate)
        across = np.einsum("fmi,fi->fm", p, np.cross([0.0, 0.0, 1.0], candidate))
    out = np.zeros(p.shape[0])
    for f in np.flatnonzero(low.sum(axis=1) >= FOOT_MARKERS):
        zone = np.flatnonzero(low[f])
        order = zone[np.argsort(across[f, zone])]
        cut = int(np.argmax(np.diff(across[f, order]))) + 1 if len(order) > 1 else 0
        vote = 0.0
        for foot in (order[:cut], order[cut:]):
            if len(foot) < FOOT_MARKERS:
                continue
            top = foot[np.argmax(h[f, foot])]
            rest = foot[foot != top]
            vote += np.sign(np.mean(along[f, rest]) - along[f, top])
        out[f] = np.sign(vote)
    return out


def mirror_plane(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertical plane that best maps (K, 3) points onto each other: its unit horizontal
    normal and a point on it (`mirror_scores`' best direction)."""
    scores, centres = mirror_scores(points_m)
    a = int(np.argmin(scores))
    return _normals()[a], centres[a]


def _normals() -> np.ndarray:
    th = np.linspace(0.0, np.pi, MIRROR_DIRECTIONS, endpoint=False)
    return np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=1)


def mirror_scores(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How well each of MIRROR_DIRECTIONS vertical planes maps (K, 3) points onto each other:
    (A,) the median distance [m] of a mirrored point to its nearest point, and (A, 3) a point
    on each plane (its offset from the mirrored pairs' midpoints). The planes pass through the
    points' median, then through the best plane's midpoints, and are scored again there."""
    normals = _normals()
    centre = np.median(points_m, axis=0)
    centres = np.tile(centre, (len(normals), 1))
    scores = np.zeros(len(normals))
    for _ in range(2):
        s = (points_m - centre) @ normals.T  # (K, A)
        mirrored = points_m[None] - 2.0 * s.T[:, :, None] * normals[:, None, :]
        d = np.linalg.norm(mirrored[:, :, None] - points_m[None, None], axis=3)
        scores = np.median(d.min(axis=2), axis=1)
        twin = d.argmin(axis=2)  # (A, K)
        along = points_m @ normals.T  # (K, A)
        mid = 0.5 * (along.T + np.take_along_axis(along.T, twin, axis=1))  # (A, K)
        offset = np.median(mid, axis=1) - centre @ normals.T  # (A,)
        centres = centre + offset[:, None] * normals
        centre = centres[int(np.argmin(scores))]
    return scores, centres


def mirror_track(scores: np.ndarray) -> np.ndarray:
    """The plane per fitted frame from (N, A) `mirror_scores`: the sequence of directions of
    least total score whose steps stay under MIRROR_STEP_RAD (a Viterbi pass), as (N,) angles
    [rad] unwrapped, so that the normals (cos, sin) keep one sign along the slice."""
    n, a = scores.shape
    step = np.arange(a)[:, None] - np.arange(a)[None]
    step = np.abs((step + a // 2) % a - a // 2)  # circular: a plane's normal has no sign
    allowed = step * (np.pi / a) < MIRROR_STEP_RAD
    cost = scores[0].copy()
    back = np.zeros((n, a), dtype=int)
    for k in range(1, n):
        total = np.where(allowed, cost[None, :], np.inf)  # (to, from)
        back[k] = np.argmin(total, axis=1)
        cost = total[np.arange(a), back[k]] + scores[k]
    path = np.zeros(n, dtype=int)
    path[-1] = int(np.argmin(cost))
    for k in range(n - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    return np.unwrap(path * (np.pi / a), period=np.pi)


def body_frame(p: np.ndarray, axis: np.ndarray | None = None) -> BodyFrame | None:
    """The axes of an upright body from its (F, M, 3) sampled markers, or None when the body
    is not upright or its feet do not agree on forward (FEET_AGREE).

    Args:
        p: sampled positions [m].
        axis: (F, 3) a left-right direction known from a pair of limbs (their root joints:
            either sign, the same on every frame); default: the mirror planes of up to
            MIRROR_FRAMES frames, tracked from frame to frame (`mirror_track`).
    """
    if not is_upright(p):
        return None
    n_f = p.shape[0]
    origin = np.full((n_f, 3), np.nan)
    if axis is None:
        axis = np.full((n_f, 3), np.nan)
        picks = np.unique(np.linspace(0, n_f - 1, min(n_f, MIRROR_FRAMES)).round().astype(int))
        fitted = []
        for f in picks:
            seen = np.isfinite(p[f]).all(axis=1)
            if seen.sum() >= 6:
                fitted.append((f, *mirror_scores(p[f, seen])))
        if fitted:
            theta = mirror_track(np.stack([sc for _, sc, _ in fitted]))
            a = np.round(theta / (np.pi / MIRROR_DIRECTIONS)).astype(int) % MIRROR_DIRECTIONS
            for (f, _, centres), th, k in zip(fitted, theta, a, strict=True):
                axis[f] = [np.cos(th), np.sin(th), 0.0]
                origin[f] = centres[k]
        axis, origin = _nearest_fill(axis), _nearest_fill(origin)
    axis = axis.copy()
    axis[:, 2] = 0.0
    with np.errstate(all="ignore"):
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    cand = np.cross(axis, [0.0, 0.0, 1.0])
    vote = feet_forward(p, np.nan_to_num(cand))
    counted = vote != 0
    if not counted.any():
        return None
    agree = float(np.mean(vote[counted] > 0))
    # The axis keeps one sign along the trial (a limb pair's roots; the mirror planes'
    # track): forward is the sign most frames' feet give it.
    sign = 1.0 if agree >= 0.5 else -1.0
    agree = max(agree, 1.0 - agree)
    if agree < FEET_AGREE:
        return None
    forward = cand * sign
    left = np.cross([0.0, 0.0, 1.0], forward)
    with np.errstate(all="ignore"):
        floor = np.nanmin(p[..., 2], axis=1)
        if not np.isfinite(origin).any():
            # The midplane through the markers' median, along the left axis.
            mid = np.nanmedian(p, axis=1)
            origin = mid
    origin = origin.copy()
    origin[:, 2] = floor
    frame = BodyFrame(left, forward, origin, 1.0, agree)
    return BodyFrame(left, forward, origin, _scale(p, frame), agree)


def _nearest_fill(x: np.ndarray) -> np.ndarray:
    """Rows of NaN take the nearest finite row's value."""
    ok = np.flatnonzero(np.isfinite(x).all(axis=1))
    if not ok.size:
        return x
    idx = ok[np.abs(np.arange(len(x))[:, None] - ok[None]).argmin(axis=1)]
    return x[idx]


def _scale(p: np.ndarray, frame: BodyFrame) -> float:
    """The body's size over the template's: its highest markers near the midline (the head;
    arms held out are off it) above its lowest, against the template's."""
    t = template_geometry()
    c = frame.coordinates(p)
    with np.errstate(all="ignore"):
        near = np.where(np.abs(c[..., 0]) < t.clavicle_lateral_m, c[..., 2], np.nan)
        top = np.nanmax(near, axis=1)
    top = top[np.isfinite(top)]
    return float(np.median(top)) / t.top_m if top.size else 1.0


# --- the template's proportions ---------------------------------------------------------------

@dataclass(frozen=True)
class TemplateGeometry:
    """Heights and lateral offsets [m] of the template's parts, above its lowest marker.

    Attributes:
        top_m: its highest marker's height.
        cuts_m: segment pairs (lower, upper) -> the height between the upper one's lowest
            marker and the lower one's highest (head/thorax, thorax/pelvis, pelvis/thigh,
            thigh/shank).
        clavicle_lateral_m: between the thorax's most lateral marker and the clavicle's.
        arm_lateral_m: between the clavicle's marker and the upper arm's nearest.
        shoulder_m: (lateral, height) of the shoulder joint (the upper arm's root).
        acromion_m: height of the clavicle's (shoulder) marker.
        arm_cuts_m: distances from the shoulder joint between upper arm and forearm, forearm
            and hand markers.
        elbow_zone_m: distances from the shoulder joint about the elbow: from between the
            upper arm's markers (LUPA, LELB) to between the forearm's (LFRM, LWRA).
        hand_from_elbow_m: from the elbow's marker (the upper arm's farthest from the
            shoulder), between the forearm's farthest marker and the hand's nearest.
        hand_beyond_wrist_m: from the elbow's marker, the hand's nearest marker lies this much
            farther than the forearm's farthest (the wrist's).
        foot_zone_m: below this height a leg's markers are the ankle's and the foot's.
        shin_m: its shank's highest marker's height (the shin's).
        acromion_in_thorax_m: (lateral, forward, up) of the clavicle's marker: from the
            midplane, and ahead of and above the centre of the thorax's markers.
        back_in_thorax_m: the same for the thorax's most lateral marker (a back marker).
        thorax_front_m: ahead of the centre of the thorax's markers, its most forward one's
            (the sternum's).
        thigh_lateral_m: its thigh's most lateral marker's distance from the midplane.
        shank_lateral_m: the same for its shank.
        arm_reach_m: from the shoulder joint to the hand's farthest marker.
        pelvis_to_thorax_m: between the centres of the pelvis's and the thorax's markers.
        pelvis_top_m: its pelvis's highest marker's height.
        thigh_top_m: its thighs' highest marker's height.
        head_gap_m: from the thorax's highest marker up to the head's lowest.
        mid_thigh_m: halfway between its hip and knee joints' heights.
    """

    top_m: float
    cuts_m: dict[tuple[str, str], float]
    clavicle_lateral_m: float
    arm_lateral_m: float
    shoulder_m: tuple[float, float]
    acromion_m: float
    arm_cuts_m: tuple[float, float]
    elbow_zone_m: tuple[float, float]
    hand_from_elbow_m: float
    hand_beyond_wrist_m: float
    foot_zone_m: float
    shin_m: float
    acromion_in_thorax_m: tuple[float, float, float]
    back_in_thorax_m: tuple[float, float, float]
    thorax_front_m: float
    thigh_lateral_m: float
    shank_lateral_m: float
    arm_reach_m: float
    pelvis_to_thorax_m: float
    pelvis_top_m: float
    thigh_top_m: float
    head_gap_m: float
    mid_thigh_m: float


@lru_cache(maxsize=1)
def template_geometry() -> TemplateGeometry:
    """The template's proportions (`mocap.skeleton.human_template`, rest pose: x forward,
    y left, z up), from its landmarks' positions."""
    from mocap.skeleton import human_template

    sk = human_template()
    marks = sk.rest_landmarks_m()
    floor = float(marks[:, 2].min())
    by_seg: dict[str, list[np.ndarray]] = {}
    for lm, pos in zip(sk.landmarks, marks, strict=True):
        seg = lm.segment[2:] if lm.segment[:2] in ("l_", "r_") else lm.segment
        by_seg.setdefault(seg, []).append(pos - [0.0, 0.0, floor])
    z = {s: np.array([v[2] for v in vs]) for s, vs in by_seg.items()}
    lat = {s: np.array([abs(v[1]) for v in vs]) for s, vs in by_seg.items()}

    def cut(lower: str, upper: str) -> float:
        return 0.5 * (float(z[lower].max()) + float(z[upper].min()))

    joints = sk.rest_positions_m()
    shoulder = joints[sk.index("l_upperarm")] - [0.0, 0.0, floor]
    dist = {s: np.array([float(np.linalg.norm(v * [1.0, np.sign(v[1]), 1.0] - shoulder))
                         for v in by_seg[s]])
            for s in ("upperarm", "forearm", "hand")}
    return TemplateGeometry(
        top_m=float(max(z[s].max() for s in z)),
        cuts_m={("thorax", "head"): cut("thorax", "head"),
                ("pelvis", "thorax"): cut("pelvis", "thorax"),
                ("thigh", "pelvis"): cut("thigh", "pelvis"),
                ("shank", "thigh"): cut("shank", "thigh")},
        clavicle_lateral_m=0.5 * (float(lat["thorax"].max()) + float(lat["clavicle"].min())),
        arm_lateral_m=0.5 * (float(lat["clavicle"].max()) + float(lat["upperarm"].min())),
        shoulder_m=(float(abs(shoulder[1])), float(shoulder[2])),
        acromion_m=float(z["clavicle"].max()),
        arm_cuts_m=(0.5 * (float(dist["upperarm"].max()) + float(dist["forearm"].min())),
                    0.5 * (float(dist["forearm"].max()) + float(dist["hand"].min()))),
        elbow_zone_m=(0.5 * (float(dist["upperarm"].min()) + float(dist["upperarm"].max())),
                      0.5 * (float(dist["forearm"].min()) + float(dist["forearm"].max()))),
        hand_from_elbow_m=_hand_from_elbow(by_seg, dist["upperarm"])[0],
        hand_beyond_wrist_m=_hand_from_elbow(by_seg, dist["upperarm"])[1],
        foot_zone_m=0.5 * (float(z["shank"].min()) + float(z["shank"].max())),
        shin_m=float(z["shank"].max()),
        acromion_in_thorax_m=_in_thorax(by_seg["thorax"], max(by_seg["clavicle"],
                                                             key=lambda v: abs(v[1]))),
        back_in_thorax_m=_in_thorax(by_seg["thorax"], max(by_seg["thorax"],
                                                         key=lambda v: abs(v[1]))),
        thorax_front_m=float(max(v[0] for v in by_seg["thorax"]) -
                             np.mean(by_seg["thorax"], axis=0)[0]),
        thigh_lateral_m=float(lat["thigh"].max()),
        shank_lateral_m=float(lat["shank"].max()),
        arm_reach_m=float(dist["hand"].max()),
        pelvis_to_thorax_m=float(np.linalg.norm(np.mean(by_seg["thorax"], axis=0) -
                                                np.mean(by_seg["pelvis"], axis=0))),
        pelvis_top_m=float(z["pelvis"].max()),
        thigh_top_m=float(z["thigh"].max()),
        head_gap_m=float(z["head"].min() - z["thorax"].max()),
        mid_thigh_m=0.5 * float(joints[sk.index("l_thigh")][2] + joints[sk.index("l_shank")][2])
        - floor,
    )


def _hand_from_elbow(by_seg: dict[str, list[np.ndarray]], upper_from_shoulder: np.ndarray
                     ) -> tuple[float, float]:
    """From the template's elbow marker (its upper arm's farthest from the shoulder), halfway
    between its forearm's farthest marker and its hand's nearest, and the gap between the two
    [m] (one side: the left)."""
    left = {s: [v for v in by_seg[s] if v[1] > 0] for s in ("upperarm", "forearm", "hand")}
    elbow = by_seg["upperarm"][int(np.argmax(upper_from_shoulder))]
    elbow = elbow * [1.0, np.sign(elbow[1]), 1.0]
    fore = max(float(np.linalg.norm(v - elbow)) for v in left["forearm"])
    hand = min(float(np.linalg.norm(v - elbow)) for v in left["hand"])
    return 0.5 * (fore + hand), hand - fore


def _in_thorax(thorax: list[np.ndarray], v: np.ndarray) -> tuple[float, float, float]:
    """(lateral, forward, up) [m] of the template point `v`: its distance from the midplane,
    and its place ahead of and above its thorax markers' centre."""
    d = v - np.mean(thorax, axis=0)
    return (abs(float(v[1])), float(d[0]), float(d[2]))


# --- labels by geometry -----------------------------------------------------------------------

def still_labels(p: np.ndarray, cols: list[int], frame: BodyFrame,
                 arms: frozenset[int] = frozenset()) -> dict[int, tuple[str, str]]:
    """Segments for the markers `cols` by where they lie on the body, and why.

    Height above the lowest marker against the template's cuts (head above the neck, thorax,
    pelvis, thigh, shank), side by the sign of the distance from the midplane, the arm's bones
    (markers beyond the shoulders, and the columns `arms` known to be on an arm wherever they
    lie below the neck) by their distance from the template's shoulder joint; in each foot
    zone the highest marker is the ankle's (the shank's), the others the foot's.
    """
    t = template_geometry()
    k = frame.scale
    c = frame.coordinates(p[:, cols])
    with np.errstate(all="ignore"):
        med = np.nanmedian(c, axis=0)  # (K, 3): left, forward, height
    med = trunk_coordinates(med, k)
    out: dict[int, tuple[str, str]] = {}
    zones: dict[str, list[int]] = {"l": [], "r": []}
    for j, col in enumerate(cols):
        lat, fwd, h = (float(x) for x in med[j])
        if not np.isfinite([lat, fwd, h]).all():
            continue
        side = "l" if lat > 0 else "r"
        where = (f"still body: {h * 1000:.0f} mm up, {abs(lat) * 1000:.0f} mm to the "
                 f"{'left' if lat > 0 else 'right'} (template x{k:.2f})")
        if h >= k * t.cuts_m[("thorax", "head")] and abs(lat) < k * t.clavicle_lateral_m:
            out[col] = ("head", where + ", above the neck")
        elif col in arms or (
                abs(lat) >= k * t.arm_lateral_m and h >= k * t.cuts_m[("shank", "thigh")] and
                (h >= k * t.cuts_m[("thigh", "pelvis")] or
                 abs(lat) >= 2 * k * t.clavicle_lateral_m)) or (
                k * t.cuts_m[("thigh", "pelvis")] <= h < k * t.cuts_m[("pelvis", "thorax")] and
                abs(lat) >= k * t.shoulder_m[0]):
            # (The last: beside the hips, as far out as the shoulder joint, an arm hangs;
            # the pelvis's markers lie nearer the midplane: template 0.12 m, HDM05's at most
            # 0.16 m, its hanging wrists 0.24-0.26 m.)
            if col in arms:
                where += ", moving apart from the trunk above the knees"
            d = float(np.hypot(np.hypot(abs(lat) - k * t.shoulder_m[0], fwd),
                               h - k * t.shoulder_m[1]))
            bone = "upperarm" if d < k * t.arm_cuts_m[0] else \
                "forearm" if d < k * t.arm_cuts_m[1] else "hand"
            out[col] = (f"{side}_{bone}", where + f", beyond the shoulder, {d * 1000:.0f} mm "
                        "from its joint")
        elif h >= k * t.cuts_m[("thigh", "pelvis")]:
            if abs(lat) >= k * t.clavicle_lateral_m and h >= k * t.cuts_m[("pelvis", "thorax")]:
                out[col] = (f"{side}_clavicle", where + ", at the shoulder")
            elif h >= k * t.cuts_m[("pelvis", "thorax")]:
                out[col] = ("thorax", where + ", on the trunk above the waist")
            else:
                out[col] = ("pelvis", where + ", on the trunk below the waist")
        elif h >= k * t.cuts_m[("shank", "thigh")]:
            out[col] = (f"{side}_thigh", where + ", above the knee")
        elif h >= t.foot_zone_m * k:
            out[col] = (f"{side}_shank", where + ", below the knee")
        else:
            zones[side].append(j)
    _hanging_hands(cols, med, out, k)
    _bowed_head(cols, med, out, k)
    _shoulders(cols, med, out, k)
    for side, zone in zones.items():
        top = max(zone, key=lambda j: med[j, 2]) if len(zone) > 1 else None
        shin = [j for j, c in enumerate(cols) if out.get(c, ("", ""))[1].endswith(
            ", below the knee") and out[c][0] == f"{side}_shank"]
        if shin and min(float(med[j, 2]) for j in shin) < k * (
                t.foot_zone_m + ANKLE_OVER_ZONE * (t.shin_m - t.foot_zone_m)):
            # The ankle's marker stands just above the foot zone (a heel raised, the subject
            # rising from a crouch): the zone's markers are all the foot's.
            top = None
        for j in zone:
            h = float(med[j, 2])
            where = f"still body: {h * 1000:.0f} mm up, in the {side} foot zone"
            out[cols[j]] = ((f"{side}_shank", where + ", its highest marker (the ankle)")
                            if j == top else (f"{side}_foot", where))
    return out


# The trunk's own midplane: a body turned at the hips or the spine (HDM05 bd [2400:2640]: the
# thorax 25-33 deg and the pelvis 15-18 deg about the vertical from the legs' midplane, which
# the mirror planes and the feet give) puts its back markers off the legs' midplane (C7 85 mm,
# T10 122 mm to the left) and a hanging arm among the pelvis's markers. The thorax's midline
# markers (C7, CLAV, STRN, T10: front and back on one vertical plane) give the trunk's: of the
# markers between the waist and the neck within MIDLINE_LATERAL of the template's clavicle cut
# of the legs' midplane, the vertical planes through two of them at least MIDLINE_SPAN_M [m]
# apart, turned at most MIDLINE_TURN_RAD from the legs' forward, that pass within
# MIDLINE_NEAR_M [m] of MIDLINE_MARKERS of them or more (skin and a lean keep the midline's
# markers within 1-2 cm of one plane), and of those the one whose markers lie nearest the legs'
# midplane (the trunk turns about the spine: its midline stays nearer the legs' midplane than
# shoulders and arms, which four markers can line up with by chance; HDM05 bd [2400:2640]:
# the midline's markers 56 mm from it on average, the chance lines' 124-138 mm; [4080:4320],
# not turned, 10 mm, a chance line through the shoulder and a hand 80 mm). Markers above the
# knees (the template's shank/thigh cut: a hand hangs by the thigh) then lie by that plane,
# the shanks and feet (a stride puts a foot 0.3-0.5 m ahead) by the legs'.
MIDLINE_LATERAL = 2.0
MIDLINE_SPAN_M = 0.10
MIDLINE_TURN_RAD = np.pi / 4
MIDLINE_NEAR_M = 0.025
MIDLINE_MARKERS = 4


def midline(xy: np.ndarray, turn_rad: float = MIDLINE_TURN_RAD) -> np.ndarray | None:
    """The indices of the MIDLINE_MARKERS markers of (K, 2) horizontal places (lateral, forward
    [m]) that lie on the trunk's midline (`MIDLINE_*`: on a vertical plane turned at most
    `turn_rad` from forward, the nearest lateral 0 of those it passes); None when no plane
    passes that many."""
    best: tuple[float, np.ndarray] | None = None
    for a in range(len(xy)):
        for b in range(a + 1, len(xy)):
            d = xy[b] - xy[a]
            span = float(np.linalg.norm(d))
            if span < MIDLINE_SPAN_M or abs(d[1]) < np.cos(turn_rad) * span:
                continue
            n = np.array([d[1], -d[0]]) / span
            near = np.abs((xy - xy[a]) @ n) < MIDLINE_NEAR_M
            if near.sum() < MIDLINE_MARKERS:
                continue
            # The midline's markers: of those the plane passes, the nearest the legs'
            # midplane (a hand held in front can line up with them).
            mid = np.flatnonzero(near)[np.argsort(np.abs(xy[near, 0]))[:MIDLINE_MARKERS]]
            along = xy[mid] @ (d / span)
            if float(np.ptp(along)) < MIDLINE_SPAN_M:
                # (Front and back: four points bunched on the line give it no direction.)
                continue
            score = float(np.median(np.abs(xy[mid, 0])))
            if best is None or score < best[0]:
                best = (score, mid)
    return None if best is None else best[1]


def line_direction(xy: np.ndarray) -> np.ndarray:
    """The unit direction of the line through (K, 2) points (lateral, forward), pointing
    forward."""
    _, _, vt = np.linalg.svd(xy - xy.mean(axis=0))
    return vt[0] if vt[0][1] > 0 else -vt[0]


def trunk_coordinates(med: np.ndarray, k: float) -> np.ndarray:
    """(K, 3) body coordinates (left, forward, height [m]) with the markers above the
    template's knee cut (scaled by `k`) in the trunk's own midplane (`MIDLINE_*`); as given
    where no midline is found."""
    t = template_geometry()
    ok = np.isfinite(med).all(axis=1)
    band = np.flatnonzero(ok & (med[:, 2] >= k * t.cuts_m[("pelvis", "thorax")]) &
                          (med[:, 2] < k * t.cuts_m[("thorax", "head")]) &
                          (np.abs(med[:, 0]) < MIDLINE_LATERAL * k * t.clavicle_lateral_m))
    xy = med[band, :2]
    mid = midline(xy)
    if mid is None:
        return med
    centre = xy[mid].mean(axis=0)
    along = line_direction(xy[mid])
    normal = np.array([along[1], -along[0]])
    out = med.copy()
    up = ok & (med[:, 2] >= k * t.cuts_m[("shank", "thigh")])
    rel = med[up, :2] - centre
    out[up, 0] = rel @ normal
    out[up, 1] = rel @ along + centre[1]
    return out


# An arm that hangs to the hips (a marker of it below the template's pelvis/thorax cut, where
# the markers beside the hips as far out as the shoulder joint are an arm's) goes on below its
# lowest marker found, its wrist and hand beside the pelvis and the thigh, down to the
# template's arm length below the shoulder joint: there, the markers of its side farther out
# than halfway from the template's thigh marker (0.16 m from the midplane) to its shoulder
# joint (0.19 m) are the arm's. HDM05 bd [2400:2640] and [2640:2880] by the trunk's midplane:
# the hanging wrists and hand 199-282 mm out, the thigh markers 148-172 mm, the pelvis's
# 61-124 mm; in a half crouch (HDM05 mm [3120:3360]) the hands hang below the thighs' markers
# and the knees below the arm's length.
HANGING_LATERAL = 0.5
# Below the pelvis (beside the thigh) such a marker also lies this many times the template's
# gap between its thigh and shin markers' distances from the midplane (16 and 14 cm) farther
# out than the side's shin markers: a thigh marker lies 20-30 mm beyond its shin's (HDM05 bd
# [5520:5760], by the trunk's midplane: RTHI 21 mm beyond RSHN, 6 mm past the halfway
# cut), the hanging wrist and hand 85-116 mm ([2400:2640], [2640:2880]).
HANGING_OVER_SHIN = 3.0


def _hanging_hands(cols: list[int], med: np.ndarray, out: dict[int, tuple[str, str]],
                   k: float) -> None:
    """Pelvis- and thigh-drafted markers below the lowest marker of an arm that hangs to the
    hips, within the arm's length below the shoulder joint and farther out than both
    HANGING_LATERAL of the way from the template's thigh marker to its shoulder joint and the
    side's shank markers (below the pelvis by HANGING_OVER_SHIN), go to the arm (their bones
    by `_shoulders`)."""
    t = template_geometry()
    waist = k * t.cuts_m[("pelvis", "thorax")]
    hips = k * t.cuts_m[("thigh", "pelvis")]
    out_m = k * (t.thigh_lateral_m + HANGING_LATERAL * (t.shoulder_m[0] - t.thigh_lateral_m))
    reach = k * (t.shoulder_m[1] - t.arm_reach_m)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        arm = (f"{side}_upperarm", f"{side}_forearm", f"{side}_hand")
        low = min((float(med[j, 2]) for j, c in enumerate(cols)
                   if out.get(c, ("", ""))[0] in arm), default=np.inf)
        if low >= waist:
            continue
        # (And farther out than the side's shin: a leg held out to the side puts its thigh's
        # marker beside a hanging hand, within its knee's and shin's width, HDM05 mm
        # [120:360]: RTHI 220 mm out, 17 mm below the hand, RSHN 244 mm.)
        shin = max((sign * float(med[j, 0]) for j, c in enumerate(cols)
                    if out.get(c, ("", ""))[0] == f"{side}_shank"), default=-np.inf)
        for j, c in enumerate(cols):
            seg, why = out.get(c, ("", ""))
            beside = shin + (HANGING_OVER_SHIN * k * (t.thigh_lateral_m - t.shank_lateral_m)
                             if med[j, 2] < hips else 0.0)
            if seg in ("pelvis", f"{side}_thigh") and \
                    sign * med[j, 0] >= max(out_m, beside) and reach <= med[j, 2] < low:
                out[c] = (f"{side}_forearm", why.split(", on the trunk")[0].split(
                    ", above the knee")[0] + f", beside the hips below the {side} arm hanging "
                    "to them, beyond the shoulder")


# A side's lowest marker below the knee lying less than this fraction of the template's gap
# from the foot zone's top up to its shin marker (LSHN 0.27 m, the zone's top 0.16 m) above
# the zone is the ankle's (template LANK: 0.05 m, in the zone; HDM05 mm [3120:3360], rising
# from a crouch: RANK 8 mm above it, RSHN 40 mm, the heel the zone's highest).
ANKLE_OVER_ZONE = 0.5


# A trunk marker by the midline this fraction of the template's gap from the thorax's highest
# marker up to the head's lowest (C7 1.41 m, the head's 1.62 m) above the thorax's other
# midline markers is the head's, below the template's neck cut or not: a bowed head (HDM05 bd
# [1920:2160]: RBHD 121 mm above C7, 1 mm under the cut); the thorax's own markers lie within
# 3-5 cm of its highest.
HEAD_OVER_THORAX = 0.5


def _bowed_head(cols: list[int], med: np.ndarray, out: dict[int, tuple[str, str]],
                k: float) -> None:
    """Thorax-drafted markers by the midline well above the thorax's others go to the head."""
    t = template_geometry()
    thorax = [j for j, c in enumerate(cols) if out.get(c, ("", ""))[0] == "thorax"]
    # The thorax's markers on its midline (C7, CLAV, STRN, T10; a shoulder marker, still
    # drafted the thorax's here, lies off it).
    midline = [j for j in thorax if abs(float(med[j, 0])) < SHOULDER_MEDIAL * k *
               t.clavicle_lateral_m]
    for j in thorax:
        others = [float(med[i, 2]) for i in midline if i != j]
        if not others or abs(float(med[j, 0])) >= k * t.clavicle_lateral_m:
            continue
        above = float(med[j, 2]) - max(others)
        if above >= HEAD_OVER_THORAX * k * t.head_gap_m:
            out[cols[j]] = ("head", out[cols[j]][1].split(", on the trunk")[0] +
                            f", {above * 1000:.0f} mm above the thorax's other markers (a "
                            "bowed head)")


# A shoulder candidate lies at least this fraction of the template's clavicle cut to the side
# of the midplane (C7, CLAV, STRN, T10 lie on it); an upper-arm marker at least SHOULDER_TO_ARM_M
# [m] farther out than the shoulder's (template: LUPA 14 cm beyond LSHO; HDM05's 12 cm).
SHOULDER_MEDIAL = 0.5
SHOULDER_TO_ARM_M = 0.05
# An arm marker nearer the shoulder joint than the elbow's marker is still beyond the elbow
# when the way from the joint to it through the elbow's marker is this many times the joint's
# distance to the elbow's marker or more: an upper-arm marker lies near that line (template
# LUPA 3 % longer; skin markers 4-5 cm off the bone add under 10 %), a forearm marker of an
# elbow bent 45 deg or more 40 % and more (HDM05 bd's hands held in front).
UPPER_ARM_DETOUR = 1.2
# The arm's farthest marker from the elbow's is the hand's when it lies at least this fraction
# of the template's hand-beyond-wrist gap (LFIN 0.10 m past LWRA) beyond the next farthest:
# HDM05's FIN 63-97 mm past its wrist markers, whose forearms are shorter than the
# template's (FIN 289-331 mm from ELB, under the template's cut); a wrist pair lies across
# the wrist, 0-3 cm apart in distance from the elbow.
HAND_GAP = 0.5


def shoulder_like(at: np.ndarray, scale: float) -> bool:
    """Whether a marker at `at` (lateral from the midplane, forward and up from the thorax
    markers' centre [m]) lies nearer the template's acromion than its back marker (RBAC lies
    12 cm behind and 14 cm below it), the template scaled by `scale`."""
    t = template_geometry()
    acromion = scale * np.array(t.acromion_in_thorax_m)
    back = scale * np.array(t.back_in_thorax_m)
    return bool(np.linalg.norm(at - acromion) < np.linalg.norm(at - back))


# A thorax-drafted marker ahead of the thorax's markers' centre by this many times the
# template's sternum (0.14 m ahead of it) is a hand's or a forearm's held in front of the
# chest, however near the midplane (HDM05 bd [4320:4560], the trunk turned: LFIN 14 mm from
# the trunk's midplane, 29 cm ahead of the thorax's centre; its CLAV and STRN 7-8 cm). A trunk
# bowed 45 deg brings its upper markers about 10 cm ahead of its lower ones.
HAND_AHEAD = 1.5


def _hands_ahead(cols: list[int], med: np.ndarray, out: dict[int, tuple[str, str]],
                 centre: np.ndarray, k: float) -> None:
    """Thorax-drafted markers well ahead of the thorax (HAND_AHEAD) go to the forearm of
    their side of the midplane (hands held together in front lie nearer each other than their
    own arms), for `_shoulders` to give them their bone by their distance from the
    shoulder."""
    t = template_geometry()
    for j, c in enumerate(cols):
        ahead = float(med[j, 1] - centre[1])
        if out.get(c, ("", ""))[0] != "thorax" or ahead < HAND_AHEAD * k * t.thorax_front_m:
            continue
        side = "l" if med[j, 0] > 0 else "r"
        out[c] = (f"{side}_forearm", out[c][1].split(", on the trunk")[0] +
                  f", {ahead * 1000:.0f} mm ahead of the thorax's centre: a hand held in "
                  "front")


def _shoulders(cols: list[int], med: np.ndarray, out: dict[int, tuple[str, str]],
               k: float) -> None:
    """Per side, of the trunk's markers beside the midline above the waist, the shoulder's
    (the acromion: the clavicle's) is the one nearest the thorax's centre of those that lie
    where the template's acromion does rather than its back marker (`shoulder_like`; the
    highest when none does); one well farther out is the upper arm's, the others the
    thorax's (a back marker). Arm markers farther out take their bone by their distance from
    the shoulder joint found under that marker (the template's offset)."""
    t = template_geometry()
    trunk = ("thorax", "l_clavicle", "r_clavicle")
    on_thorax = [j for j, c in enumerate(cols) if out.get(c, ("", ""))[0] == "thorax"]
    centre = np.median(med[on_thorax], axis=0) if on_thorax else None
    if centre is not None:
        _hands_ahead(cols, med, out, centre, k)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        cand = [j for j, c in enumerate(cols) if out.get(c, ("", ""))[0] in trunk and
                sign * med[j, 0] >= SHOULDER_MEDIAL * k * t.clavicle_lateral_m]
        if not cand:
            continue
        top = max(cand, key=lambda j: med[j, 2])
        how = "the highest marker beside the midline at the shoulder"
        if centre is not None:
            at = {j: np.array([sign * med[j, 0], med[j, 1] - centre[1], med[j, 2] - centre[2]])
                  for j in cand}
            like = [j for j in cand if shoulder_like(at[j], k)]
            if like:
                top = min(like, key=lambda j: float(np.linalg.norm(med[j] - centre)))
                how = ("of the markers where the template's acromion lies, the nearest the "
                       "thorax's centre")
        lat0 = sign * float(med[top, 0])
        out[cols[top]] = (f"{side}_clavicle", out[cols[top]][1] + ", " + how)
        joint = np.array([lat0, float(med[top, 1]),
                          float(med[top, 2]) - k * (t.acromion_m - t.shoulder_m[1])])
        for j in cand:
            if j == top:
                continue
            if sign * med[j, 0] - lat0 >= SHOULDER_TO_ARM_M:
                out[cols[j]] = (f"{side}_upperarm", out[cols[j]][1] + ", beside the shoulder, "
                                "farther out")
            else:
                out[cols[j]] = ("thorax", out[cols[j]][1] + ", below the shoulder's marker")
        dist = {}
        for j, c in enumerate(cols):
            seg = out.get(c, ("", ""))[0]
            d = float(np.linalg.norm(np.array([sign * med[j, 0], med[j, 1], med[j, 2]]) -
                                     joint))
            if seg in (f"{side}_upperarm", f"{side}_forearm", f"{side}_hand"):
                # A candidate farther out than the shoulder's marker lies by the shoulder or,
                # below the shoulder joint and as far from it as the elbow (an arm held in
                # front of the trunk, within the shoulders' width), on the arm beyond it.
                if j not in cand or (d >= k * t.elbow_zone_m[0] and med[j, 2] < joint[2]):
                    dist[j] = d
            elif seg == "thorax" and j in cand and centre is not None and \
                    med[j, 1] > centre[1] and med[j, 2] < joint[2] and \
                    d >= k * t.elbow_zone_m[0]:
                # Off the midline ahead of the thorax's centre (its back markers lie behind
                # it: template RBAC 9 cm) and as far from the shoulder joint as the elbow: a
                # hand held to the chest.
                dist[j] = d
                out[c] = (f"{side}_forearm", out[c][1].split(", below")[0])
        elbow = [j for j, d in dist.items() if k * t.elbow_zone_m[0] <= d < k * t.elbow_zone_m[1]]
        # The elbow's marker and a forearm marker by it lie at alike distances (HDM05's FRM 4 cm
        # past its ELB, the template's 12 cm): the nearer is the elbow's, and the markers beyond
        # it take their bone by their distance from it (a bent elbow brings the hand nearer the
        # shoulder, not nearer the elbow).
        anchor = min(elbow, key=lambda i: dist[i]) if len(elbow) > 1 else None
        past: dict[int, float] = {}  # markers beyond the elbow -> distance from its marker
        for j, d in dist.items():
            bone = "upperarm" if d < k * t.arm_cuts_m[0] else \
                "forearm" if d < k * t.arm_cuts_m[1] else "hand"
            where = f", beyond the shoulder, {d * 1000:.0f} mm from its joint"
            e = float(np.linalg.norm(med[j] - med[anchor])) if anchor is not None else 0.0
            if anchor is not None and j == anchor:
                bone, where = "upperarm", where + ", the nearest of the markers about the elbow"
            elif anchor is not None and (d > dist[anchor] or
                                         d + e > UPPER_ARM_DETOUR * dist[anchor]):
                # (The second: a bent elbow brings the forearm back towards the shoulder, off
                # the line from the shoulder joint to the elbow's marker.)
                past[j] = e
                bone = "forearm" if e < k * t.hand_from_elbow_m else "hand"
                where += f", {e * 1000:.0f} mm beyond the elbow's marker"
            out[cols[j]] = (f"{side}_{bone}", out[cols[j]][1].split(", beyond")[0] + where)
        if len(past) >= 2:
            # The arm's farthest marker from the elbow's, well beyond the next (a wrist's),
            # is the hand's, however long the forearm (as a moving limb's farthest marker is
            # its end's).
            far = sorted(past, key=lambda j: past[j])
            if past[far[-1]] - past[far[-2]] >= HAND_GAP * k * t.hand_beyond_wrist_m:
                c = cols[far[-1]]
                out[c] = (f"{side}_hand", out[c][1] + ", the arm's farthest from it, "
                          f"{(past[far[-1]] - past[far[-2]]) * 1000:.0f} mm beyond the next")
