"""The robot checks of a mapped motion on the user's own model (`simulate._robot_model`).

Measured the same way for the physical mapping and the IK baseline, on the model's own
kinematics (`mujoco.mj_kinematics` per frame):

- joint limits: frames where a limited hinge is outside its range by more than
  `LIMIT_TOLERANCE_RAD`, and the worst excursion;
- joint speed: frames where a hinge turns faster than the configured limit, and the fastest;
- self-penetration: the deepest overlap of collision geoms of non-adjacent bodies
  (`mujoco.mj_geomDistance`, whatever the model enables; bodies touching at rest are adjacent);
- floor penetration: how deep the lowest point of any collision geom is below the floor;
- sole skate: horizontal travel of each sole's heel and ball points between planted frames
  on which the point is within `CONTACT_TOLERANCE_M` of the floor (as for every character);
- joint torques the motion needs: inverse dynamics (`mujoco.mj_inverse`, on the model
  without the mapping's servos and marker springs, floor contacts included) against the
  joints' `actuatorfrcrange`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from mocap.units import MM_PER_M
from simulate._metrics import (
    CONTACT_TOLERANCE_M,
    SKATE_HEIGHT_ANKLE_M,
    SKATE_HEIGHT_TOES_M,
    Metrics,
    Stats,
    _jerk,
)
from simulate._robot_model import RobotParts

# A limited hinge this far outside its range counts as a violation [rad] (MuJoCo's limits are
# soft: a joint pressed against its stop sinks in by a fraction of a degree).
LIMIT_TOLERANCE_RAD = 0.01

_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)
_ELLIPSOID = int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)


@dataclass(frozen=True)
class RobotChecks:
    """The robot checks of one motion (`to_dict` for the report's "robot" entry)."""

    doc: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return self.doc


def _lowest_z(model: mujoco.MjModel, geoms: np.ndarray, xpos: np.ndarray, xmat: np.ndarray
              ) -> np.ndarray:
    """(T, G) height of each geom's lowest point [m] from (T, G, 3) centres and (T, G, 3, 3)
    orientations."""
    size = model.geom_size[geoms]
    kind = model.geom_type[geoms]
    out = np.empty(xpos.shape[:2])
    for k, g in enumerate(geoms):
        z, rz = xpos[:, k, 2], xmat[:, k, 2]  # row 2: the world z of each local axis
        t = int(kind[k])
        if t == _SPHERE:
            out[:, k] = z - size[k, 0]
        elif t in (_CAPSULE, _CYLINDER):
            out[:, k] = z - np.abs(rz[:, 2]) * size[k, 1] - size[k, 0]
        else:
            half = size[k] if t in (_BOX, _ELLIPSOID) else model.geom_aabb[g][3:]
            out[:, k] = z - np.abs(rz) @ half
    return out


def _kinematics(model: mujoco.MjModel, parts: RobotParts, qpos: np.ndarray,
                sites: np.ndarray, targets_m: np.ndarray) -> dict[str, Any]:
    """Per frame: sites, sole points, collision geom poses, self-penetration depth."""
    data = mujoco.MjData(model)
    n_frames = qpos.shape[0]
    geoms = parts.collision_geoms
    out_sites = np.empty((n_frames, len(sites), 3))
    soles = np.empty((n_frames, 2, 2, 3))
    ankles = np.empty((n_frames, 2, 3))
    gpos = np.empty((n_frames, len(geoms), 3))
    gmat = np.empty((n_frames, len(geoms), 3, 3))
    self_depth = np.zeros(n_frames)
    worst_pair = (-1, -1)
    worst = 0.0
    pairs = parts.self_pairs
    reach = model.geom_rbound[pairs].sum(axis=1) if pairs.size else np.zeros(0)
    for t in range(n_frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        out_sites[t] = data.site_xpos[sites]
        for side in range(2):
            b = parts.sole_bodies[side]
            rot = data.xmat[b].reshape(3, 3)
            soles[t, side] = data.xpos[b] + parts.sole_points_m[side] @ rot.T
            ankles[t, side] = data.xpos[b]
        gpos[t] = data.geom_xpos[geoms]
        gmat[t] = data.geom_xmat[geoms].reshape(-1, 3, 3)
        if pairs.size:
            centre = data.geom_xpos
            near = np.flatnonzero(np.linalg.norm(centre[pairs[:, 0]] - centre[pairs[:, 1]],
                                                 axis=1) < reach)
            for k in near:
                g1, g2 = int(pairs[k, 0]), int(pairs[k, 1])
                dist = mujoco.mj_geomDistance(model, data, g1, g2, 0.0, None)
                if -dist > self_depth[t]:
                    self_depth[t] = -dist
                    if -dist > worst:
                        worst, worst_pair = -dist, (g1, g2)
    return {"sites": out_sites, "soles": soles, "ankles": ankles, "gpos": gpos, "gmat": gmat,
            "self_depth": self_depth, "worst_pair": worst_pair}


def _velocities(model: mujoco.MjModel, qpos: np.ndarray, rate_hz: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """(T, nv) generalised velocities (forward differences, the last repeated) and
    accelerations (their central differences)."""
    n_frames = qpos.shape[0]
    qvel = np.zeros((n_frames, model.nv))
    h = 1.0 / rate_hz
    for t in range(n_frames - 1):
        mujoco.mj_differentiatePos(model, qvel[t], h, qpos[t], qpos[t + 1])
    if n_frames > 1:
        qvel[-1] = qvel[-2]
    qacc = np.gradient(qvel, h, axis=0) if n_frames > 1 else np.zeros_like(qvel)
    return qvel, qacc


def _torques(model: mujoco.MjModel, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray
             ) -> np.ndarray:
    """(T, nv) generalised forces the motion needs (inverse dynamics)."""
    data = mujoco.MjData(model)
    out = np.empty((qpos.shape[0], model.nv))
    for t in range(qpos.shape[0]):
        data.qpos[:] = qpos[t]
        data.qvel[:] = qvel[t]
        data.qacc[:] = qacc[t]
        mujoco.mj_inverse(model, data)
        out[t] = data.qfrc_inverse
    return out


def compute(parts: RobotParts, dynamics: mujoco.MjModel, qpos: np.ndarray, sites: np.ndarray,
            targets_m: np.ndarray, planted: np.ndarray, floor_height_m: float, rate_hz: float,
            foot_geom_ids: tuple[np.ndarray, np.ndarray], max_joint_speed_rad_per_s: float
            ) -> tuple[Metrics, RobotChecks]:
    """The standard measures and the robot checks of (T, nq) qpos.

    Args:
        parts: the robot's parts (`build_robot`).
        dynamics: the model for inverse dynamics (no servos, no marker springs).
        qpos: (T, nq) the mapped motion.
        sites: (M,) landmark site ids.
        targets_m: (T, M, 3) marker targets, NaN where no pull [m].
        planted: (T, 2) bool foot tags.
        floor_height_m: the floor [m].
        rate_hz: frame rate [Hz].
        foot_geom_ids: each foot's standing geoms.
        max_joint_speed_rad_per_s: the speed limit of the joint-speed check [rad/s].
    """
    model = parts.plain
    k = _kinematics(model, parts, qpos, sites, targets_m)
    err = np.linalg.norm(k["sites"] - targets_m, axis=-1)
    seen = np.isfinite(err)
    per_frame = np.where(seen.any(axis=1),
                         np.nansum(err, axis=1) / np.maximum(seen.sum(axis=1), 1), np.nan)

    # Sole skate, as `simulate._metrics` measures it for every character.
    sole = k["soles"]
    held = planted[1:] & planted[:-1]
    on_floor = sole[..., 2] - floor_height_m < CONTACT_TOLERANCE_M
    counted = held[:, :, None] & on_floor[1:] & on_floor[:-1]
    sole_disp = np.linalg.norm(np.diff(sole[..., :2], axis=0), axis=-1)
    skate = Stats.of(sole_disp[counted] * MM_PER_M)
    feet = np.stack([k["ankles"], sole[:, :, 1]], axis=2)  # (T, 2, 2, 3) ankle, ball
    disp = np.linalg.norm(np.diff(feet[..., :2], axis=0), axis=-1)
    joint_skate = Stats.of(disp[held].reshape(-1) * MM_PER_M)
    heights = feet[1:, :, :, 2] - floor_height_m
    scale = np.array([SKATE_HEIGHT_ANKLE_M, SKATE_HEIGHT_TOES_M])
    weight = np.where(heights < scale, 2.0 - np.power(2.0, heights / scale), 0.0)
    weighted = float(np.mean(disp * weight) * MM_PER_M) if disp.size else 0.0

    geoms = parts.collision_geoms
    low = _lowest_z(model, geoms, k["gpos"], k["gmat"]) - floor_height_m  # (T, G)
    is_foot = [np.isin(geoms, foot_geom_ids[s]) for s in range(2)]
    foot_low = np.stack([low[:, is_foot[s]].min(axis=1) for s in range(2)], axis=1)
    penetration = Stats.of(np.maximum(0.0, -foot_low - CONTACT_TOLERANCE_M).ravel() * MM_PER_M)
    floating = Stats.of(np.maximum(0.0, foot_low[planted] - CONTACT_TOLERANCE_M) * MM_PER_M)
    others = ~(is_foot[0] | is_foot[1])
    body_depth = np.maximum(0.0, -low[:, others].min(axis=1)) if others.any() \
        else np.zeros(len(low))
    floor_depth = np.maximum(0.0, -low.min(axis=1))  # any geom, no tolerance
    worst_floor_geom = model.geom(int(geoms[int(np.argmin(low.min(axis=0)))])).name

    metrics = Metrics(
        marker_error_mm=Stats.of(per_frame * MM_PER_M), skate_mm_per_frame=skate,
        joint_skate_mm_per_frame=joint_skate, skate_weighted_mm_per_frame=weighted,
        penetration_mm=penetration, floating_mm=floating,
        jitter_m_per_s3=_jerk(k["sites"], rate_hz), data_jitter_m_per_s3=_jerk(targets_m, rate_hz),
        limb_reach_deg={}, body_penetration_mm=Stats.of(body_depth * MM_PER_M))

    # Joint limits and speeds (hinges).
    hinge = parts.hinge
    q = qpos[:, parts.joint_qpos[hinge]]
    names = [n for n, h in zip(parts.joint_names, hinge, strict=True) if h]
    lim = parts.limited[hinge]
    rng = parts.joint_range[hinge]
    over = np.where(lim, np.maximum(rng[:, 0] - q, q - rng[:, 1]), 0.0).clip(min=0.0)
    qvel, qacc = _velocities(model, qpos, rate_hz)
    speed = np.abs(qvel[:, parts.joint_dof[hinge]])
    fastest = np.unravel_index(int(np.argmax(speed)), speed.shape) if speed.size else (0, 0)
    worst_limit = np.unravel_index(int(np.argmax(over)), over.shape) if over.size else (0, 0)

    # Torques the motion needs against the actuator force ranges.
    tau = _torques(dynamics, qpos, qvel, qacc)
    dofs = parts.joint_dof[hinge]
    frc = parts.force_limited[hinge]
    frange = parts.force_range[hinge]
    joint_tau = tau[:, dofs]
    within = np.ones(joint_tau.shape, dtype=bool)
    share = np.zeros(joint_tau.shape)
    if frc.any():
        lo, hi = frange[frc, 0], frange[frc, 1]
        within[:, frc] = (joint_tau[:, frc] >= lo) & (joint_tau[:, frc] <= hi)
        share[:, frc] = np.abs(joint_tau[:, frc]) / np.maximum(np.maximum(-lo, hi), 1e-12)
    peak = share.max(axis=0) if share.size else np.zeros(0)
    worst_torque = int(np.argmax(peak)) if peak.size else -1
    root = np.linalg.norm(tau[:, :3], axis=1) if parts.root_qpos >= 0 else np.zeros(len(tau))

    g1, g2 = k["worst_pair"]
    doc: dict[str, Any] = {
        "joint_limits": {
            "tolerance_rad": LIMIT_TOLERANCE_RAD,
            "violation_frames": int(np.sum((over > LIMIT_TOLERANCE_RAD).any(axis=1))),
            "worst_rad": float(over.max(initial=0.0)),
            "worst_joint": names[int(worst_limit[1])] if names else None,
        },
        "joint_speed": {
            "max_rad_per_s": max_joint_speed_rad_per_s,
            "frames_above": int(np.sum((speed > max_joint_speed_rad_per_s).any(axis=1))),
            "fastest_rad_per_s": float(speed.max(initial=0.0)),
            "fastest_joint": names[int(fastest[1])] if names else None,
        },
        "self_penetration_mm": {
            **Stats.of(k["self_depth"] * MM_PER_M).to_dict(),
            "worst_pair": ([model.geom(g1).name or f"geom {g1}",
                            model.geom(g2).name or f"geom {g2}"] if g1 >= 0 else None),
            "pairs_checked": int(len(parts.self_pairs)),
            "bodies_touching_at_rest": [list(p) for p in parts.excluded_pairs],
            "self_collision": "added" if parts.added_self_collision else "the model's own",
        },
        "floor_penetration_mm": {**Stats.of(floor_depth * MM_PER_M).to_dict(),
                                 "worst_geom": worst_floor_geom},
        "sole_skate_mm_per_frame": skate.to_dict(),
        "torque": {
            "frames_within_fraction": float(np.mean(within.all(axis=1))) if len(within) else 1.0,
            "joints_with_range": int(frc.sum()),
            "worst_joint": names[worst_torque] if worst_torque >= 0 and frc.any() else None,
            "worst_fraction_of_range": float(peak.max(initial=0.0)),
            "root_residual_force_n": Stats.of(root).to_dict(),
        },
    }
    return metrics, RobotChecks(doc)
