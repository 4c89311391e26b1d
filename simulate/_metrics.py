"""Quality measures of a mapped motion, shared by the physical mapping and the IK baseline.

All are computed from the recorded motion with the reference kinematics
(`mocap.forward_kinematics`), so both methods are measured the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.motion import Motion, SegmentPoses, forward_kinematics, landmark_positions
from mocap.skeleton import Skeleton
from mocap.units import MM_PER_M
from simulate._model import CharacterModel, Limb, sole_points_m

# Penetration and floating are counted beyond this tolerance [m] (soft contacts sink a little,
# and marker placement is rarely better than this).
CONTACT_TOLERANCE_M = 0.005
# Height scales of the height-weighted skate [m]: displacement x (2 - 2^(h/H)) for h < H.
SKATE_HEIGHT_TOES_M = 0.04
SKATE_HEIGHT_ANKLE_M = 0.08


@dataclass(frozen=True)
class Stats:
    """mean / 95th percentile / max of a per-frame quantity."""

    mean: float
    p95: float
    max: float

    @classmethod
    def of(cls, values: np.ndarray) -> Stats:
        v = np.asarray(values, dtype=float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return cls(0.0, 0.0, 0.0)
        return cls(float(v.mean()), float(np.percentile(v, 95.0)), float(v.max()))

    def to_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "p95": self.p95, "max": self.max}


@dataclass(frozen=True)
class LimbReach:
    """Largest extension of a knee or elbow [deg]; 180 is straight.

    Attributes:
        output_joint_deg: from the output's joint centres (proximal, middle, distal joints).
        output_markers_deg: the angle of a marker triplet across the joint, on the output's
            landmarks (None without enough markers on the limb).
        data_markers_deg: the same triplet on the targets, i.e. what the data shows.
    """

    output_joint_deg: float
    output_markers_deg: float | None
    data_markers_deg: float | None

    def to_dict(self) -> dict[str, float | None]:
        return {"output_joint_deg": self.output_joint_deg,
                "output_markers_deg": self.output_markers_deg,
                "data_markers_deg": self.data_markers_deg}


@dataclass(frozen=True)
class Metrics:
    marker_error_mm: Stats
    skate_mm_per_frame: Stats
    joint_skate_mm_per_frame: Stats
    skate_weighted_mm_per_frame: float
    penetration_mm: Stats
    floating_mm: Stats
    jitter_m_per_s3: float
    data_jitter_m_per_s3: float
    limb_reach_deg: dict[str, LimbReach]
    body_penetration_mm: Stats | None = None


def _angle_deg(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(T,) angle at b between b->a and b->c [deg]."""
    u = a - b
    v = c - b
    cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def limb_marker_triplet(cm: CharacterModel, limb: Limb) -> tuple[int, int, int] | None:
    """Landmark indices (proximal, vertex, distal) spanning a limb joint: the vertex is the
    landmark on either segment nearest the joint at rest, the others the furthest on each."""
    ch = cm.character
    rest_joints = ch.rest_positions_m()
    rest_lm = ch.rest_landmarks_m()
    centre = rest_joints[ch.index(limb.middle)]
    dist = np.linalg.norm(rest_lm - centre, axis=1)
    on = {seg: [i for i, lm in enumerate(ch.landmarks) if lm.segment == seg]
          for seg in (limb.proximal, limb.middle)}
    both = on[limb.proximal] + on[limb.middle]
    if not on[limb.proximal] or not on[limb.middle] or len(both) < 3:
        return None
    vertex = min(both, key=lambda i: dist[i])
    prox = [i for i in on[limb.proximal] if i != vertex]
    dist_side = [i for i in on[limb.middle] if i != vertex]
    if not prox or not dist_side:
        return None
    return max(prox, key=lambda i: dist[i]), vertex, max(dist_side, key=lambda i: dist[i])


def _jerk(points_m: np.ndarray, rate_hz: float) -> float:
    if points_m.shape[0] < 4:
        return 0.0
    jerk = np.linalg.norm(np.diff(points_m, n=3, axis=0), axis=-1) * rate_hz**3
    return float(np.nanmean(jerk)) if np.isfinite(jerk).any() else 0.0


def foot_points_m(cm: CharacterModel, positions_m: np.ndarray, rotations: np.ndarray
                  ) -> np.ndarray:
    """(T, 2, 2, 3): per foot (left, right), the ankle joint and the toe point [m]."""
    ch = cm.character
    out = np.empty((positions_m.shape[0], 2, 2, 3))
    for side, foot in enumerate(cm.feet):
        a = ch.index(foot.ankle_segment)
        s = ch.index(foot.toe_segment)
        out[:, side, 0] = positions_m[:, a]
        out[:, side, 1] = positions_m[:, s] + rotations[:, s] @ np.asarray(foot.toe_offset_m)
    return out


def sole_points_world_m(cm: CharacterModel, positions_m: np.ndarray, rotations: np.ndarray
                        ) -> np.ndarray:
    """(T, 2, 2, 3): per foot (left, right), the heel and ball points of its sole (the
    middles of the back and front bottom edges of its ankle segment's contact box) [m]."""
    ch = cm.character
    out = np.empty((positions_m.shape[0], 2, 2, 3))
    for side in range(2):
        segment, points = sole_points_m(cm, side)
        j = ch.index(segment)
        out[:, side] = positions_m[:, j, None] + np.einsum("tij,kj->tki", rotations[:, j],
                                                           points)
    return out


def foot_lowest_z_m(cm: CharacterModel, positions_m: np.ndarray, rotations: np.ndarray
                    ) -> np.ndarray:
    """(T, 2) height of the lowest corner of each foot's contact boxes [m]."""
    ch, m = cm.character, cm.model
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    out = np.full((positions_m.shape[0], 2), np.inf)
    for side in range(2):
        for gid in cm.foot_geom_ids[side]:
            j = ch.index(m.body(m.geom_bodyid[gid]).name)
            turn = np.empty(9)
            mujoco.mju_quat2Mat(turn, m.geom_quat[gid])
            # (8, 3) box corners in the segment frame.
            corners = m.geom_pos[gid] + (signs * m.geom_size[gid]) @ turn.reshape(3, 3).T
            z = positions_m[:, j, 2:3] + np.einsum("tk,ck->tc", rotations[:, j, 2], corners)
            out[:, side] = np.minimum(out[:, side], z.min(axis=1))
    return out


def body_depth_m(character: Skeleton, poses: SegmentPoses, floor_height_m: float,
                 skip: set[str]) -> np.ndarray:
    """(T,) how deep the lowest capsule point of the body sinks below the floor per frame [m]
    (0 above it): hands, knees, hips, back, head; the segments in `skip` (the feet, which stand
    on their contact boxes) left out."""
    depth = np.zeros(poses.positions_m.shape[0])
    for j, seg in enumerate(character.segments):
        if seg.name in skip:
            continue
        ends = poses.positions_m[:, j, None, :] + np.einsum(
            "tij,kj->tki", poses.rotations[:, j], seg.capsule_ends_m)
        low = ends[..., 2].min(axis=1) - seg.radius_m
        depth = np.maximum(depth, floor_height_m - low)
    return depth


def compute(cm: CharacterModel, motion: Motion, targets_m: np.ndarray, planted: np.ndarray,
            floor_height_m: float) -> Metrics:
    """Every measure of the issue, for one mapped motion.

    Args:
        cm: the character model (feet, limbs, contact boxes).
        motion: the mapped motion.
        targets_m: (T, M, 3) marker targets, NaN where no pull [m].
        planted: (T, 2) bool foot tags used for skate and floating.
        floor_height_m: floor height [m]; skate is measured relative to this static floor.
    """
    ch = cm.character
    rate = motion.rate_hz
    poses = forward_kinematics(ch, motion)
    landmarks = landmark_positions(ch, motion, poses)

    err = np.linalg.norm(landmarks - targets_m, axis=-1)  # (T, M), NaN where occluded
    seen = np.isfinite(err)
    per_frame = np.where(seen.any(axis=1),
                         np.nansum(err, axis=1) / np.maximum(seen.sum(axis=1), 1), np.nan)
    marker_error = Stats.of(per_frame * MM_PER_M)

    # Skate: the sole's heel and ball points sliding on the floor while the foot is planted
    # (both frames tagged and the point within the contact tolerance of the floor on both).
    # The joints above the sole are no measure of it: a foot rolling over its heel or ball
    # carries the ankle forward ~2 mm/frame with no point of the sole sliding.
    held = planted[1:] & planted[:-1]  # (T-1, 2)
    sole = sole_points_world_m(cm, poses.positions_m, poses.rotations)  # (T, 2, 2, 3)
    on_floor = sole[..., 2] - floor_height_m < CONTACT_TOLERANCE_M  # (T, 2, 2)
    counted = held[:, :, None] & on_floor[1:] & on_floor[:-1]
    sole_disp = np.linalg.norm(np.diff(sole[..., :2], axis=0), axis=-1)  # (T-1, 2, 2)
    skate = Stats.of(sole_disp[counted] * MM_PER_M)

    feet = foot_points_m(cm, poses.positions_m, poses.rotations)  # (T, 2, 2, 3)
    disp = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)  # (T-1, 2 feet, 2 points)
    joint_skate = Stats.of((disp[held].reshape(-1)) * MM_PER_M)
    heights = feet[1:, :, :, 2] - floor_height_m
    scale = np.array([SKATE_HEIGHT_ANKLE_M, SKATE_HEIGHT_TOES_M])
    weight = np.where(heights < scale, 2.0 - np.power(2.0, heights / scale), 0.0)
    weighted = float(np.mean(disp * weight) * MM_PER_M) if disp.size else 0.0

    low = foot_lowest_z_m(cm, poses.positions_m, poses.rotations) - floor_height_m
    penetration = Stats.of(np.maximum(0.0, -low - CONTACT_TOLERANCE_M).ravel() * MM_PER_M)
    floating = Stats.of(np.maximum(0.0, low[planted] - CONTACT_TOLERANCE_M) * MM_PER_M)

    body_penetration = Stats.of(body_depth_m(ch, poses, floor_height_m,
                                             {s for f in cm.feet for s in f.segments})
                                * MM_PER_M)

    reach: dict[str, LimbReach] = {}
    for limb in cm.limbs:
        p = poses.positions_m
        angle = _angle_deg(p[:, ch.index(limb.proximal)], p[:, ch.index(limb.middle)],
                           p[:, ch.index(limb.distal)])
        trip = limb_marker_triplet(cm, limb)
        out_m = data_m = None
        if trip is not None:
            i, k, j = trip
            out_m = float(np.max(_angle_deg(landmarks[:, i], landmarks[:, k], landmarks[:, j])))
            data_angle = _angle_deg(targets_m[:, i], targets_m[:, k], targets_m[:, j])
            data_m = float(np.nanmax(data_angle)) if np.isfinite(data_angle).any() else None
        reach[limb.name] = LimbReach(float(angle.max()), out_m, data_m)

    return Metrics(
        marker_error_mm=marker_error,
        skate_mm_per_frame=skate,
        joint_skate_mm_per_frame=joint_skate,
        skate_weighted_mm_per_frame=weighted,
        penetration_mm=penetration,
        floating_mm=floating,
        jitter_m_per_s3=_jerk(landmarks, rate),
        data_jitter_m_per_s3=_jerk(targets_m, rate),
        limb_reach_deg=reach,
        body_penetration_mm=body_penetration,
    )
