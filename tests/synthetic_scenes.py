"""Planted-truth scenes for the simulate stage: a walk, a straight-leg stance, a jump.

Each scene is a motion of `mocap.human_template()` built so that its contacts are exact: the
legs come from a planar two-link IK that pins the stance ankle (foot flat, so heel and toes
stay put) at its foothold, and swing feet leave and meet the floor with zero velocity. The
floor is put at a height other than z = 0, as in CMU trials. Marker targets are the template's
landmark positions (`mocap.landmark_positions`) plus Gaussian noise (default 1 mm per axis).

Conventions: the character faces +X, left is +Y, Z is up; a pitch angle is a rotation about
+Y, so a positive thigh pitch swings the foot backwards.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import mocap
from mocap.units import axis_angle_to_quat, quat_identity, quat_multiply

RATE_HZ = 120.0
NOISE_M = 0.001


@dataclass(frozen=True)
class Scene:
    """A synthetic capture with its truth.

    Attributes:
        name: "walk", "stance" or "jump".
        character: the template the motion drives.
        motion: the true motion.
        targets: landmark positions plus noise, one marker per landmark.
        planted: (T, 2) bool, true left / right foot contact.
        floor_height_m: the true floor height [m].
        straight_knee_frames: (T,) bool, frames where both true knees are fully extended.
    """

    name: str
    character: mocap.Skeleton
    motion: mocap.Motion
    targets: mocap.MarkerTrial
    planted: np.ndarray
    floor_height_m: float
    straight_knee_frames: np.ndarray


def _pitch(angle_rad: np.ndarray) -> np.ndarray:
    """(T, 4) rotations about +Y."""
    rotvec = np.zeros((*np.shape(angle_rad), 3))
    rotvec[..., 1] = angle_rad
    return axis_angle_to_quat(rotvec)


def _about(axis: tuple[float, float, float], angle_rad: np.ndarray) -> np.ndarray:
    return axis_angle_to_quat(np.asarray(angle_rad)[..., None] * np.asarray(axis, dtype=float))


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


class _Template:
    """Geometry of the template the leg IK needs."""

    def __init__(self, character: mocap.Skeleton) -> None:
        self.character = character
        self.index = {n: i for i, n in enumerate(character.segment_names)}
        self.thigh_m = float(np.linalg.norm(character.segment("l_thigh").end_m))
        self.shank_m = float(np.linalg.norm(character.segment("l_shank").end_m))
        rest = character.rest_positions_m()
        sole = character.sole_height_m(("l_foot", "l_toes"))
        self.ankle_height_m = float(rest[self.index["l_foot"]][2] - sole)
        self.hip_height_m = float(rest[self.index["l_thigh"]][2] - sole)
        self.pelvis_to_hip_m = float(rest[self.index["pelvis"]][2] - rest[self.index["l_thigh"]][2])


def _leg_ik(t: _Template, hip_xz: np.ndarray, ankle_xz: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thigh, knee and foot pitch angles [rad] that put the ankle at `ankle_xz` with the foot
    flat, for a pelvis with identity orientation; the knee bends forwards."""
    d_vec = ankle_xz - hip_xz
    d = np.linalg.norm(d_vec, axis=-1)
    reach = t.thigh_m + t.shank_m
    if np.any(d > reach + 1e-9):
        raise ValueError(f"scene asks the leg to reach {d.max():.4f} m > {reach:.4f} m")
    d = np.minimum(d, reach)
    alpha = np.arctan2(-d_vec[..., 0], -d_vec[..., 1])
    cos_hip = (t.thigh_m**2 + d**2 - t.shank_m**2) / (2.0 * t.thigh_m * d)
    cos_knee = (t.shank_m**2 + d**2 - t.thigh_m**2) / (2.0 * t.shank_m * d)
    gamma_hip = np.arccos(np.clip(cos_hip, -1.0, 1.0))
    gamma_knee = np.arccos(np.clip(cos_knee, -1.0, 1.0))
    thigh = alpha - gamma_hip
    shank_world = alpha + gamma_knee
    return thigh, shank_world - thigh, -shank_world


def _assemble(t: _Template, root_m: np.ndarray, legs: dict[str, tuple[np.ndarray, ...]],
              arm_swing_rad: np.ndarray, trunk_pitch_rad: np.ndarray,
              trunk_twist_rad: np.ndarray) -> mocap.Motion:
    n = root_m.shape[0]
    rot = quat_identity((n, len(t.index)))
    for side, (thigh, knee, foot) in legs.items():
        rot[:, t.index[f"{side}_thigh"]] = _pitch(thigh)
        rot[:, t.index[f"{side}_shank"]] = _pitch(knee)
        rot[:, t.index[f"{side}_foot"]] = _pitch(foot)
    rot[:, t.index["lumbar"]] = _pitch(0.5 * trunk_pitch_rad)
    rot[:, t.index["thorax"]] = quat_multiply(_about((0, 0, 1), trunk_twist_rad),
                                              _pitch(0.5 * trunk_pitch_rad))
    rot[:, t.index["neck"]] = _pitch(-0.5 * trunk_pitch_rad)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        # Arms hang 75 deg below the T-pose, swing fore and aft, elbows bent 20 deg.
        lower = _about((1, 0, 0), np.full(n, -sign * np.radians(75.0)))
        swing = _pitch(-sign * arm_swing_rad)
        rot[:, t.index[f"{side}_upperarm"]] = quat_multiply(swing, lower)
        rot[:, t.index[f"{side}_forearm"]] = _about((0, 0, 1), np.full(n, -sign * np.radians(20)))
    return mocap.Motion(RATE_HZ, t.character.segment_names, root_m, rot)


def _finish(name: str, t: _Template, motion: mocap.Motion, planted: np.ndarray,
            floor_height_m: float, noise_m: float, seed: int) -> Scene:
    rng = np.random.default_rng(seed)
    clean = mocap.landmark_positions(t.character, motion)
    noisy = clean + rng.normal(0.0, noise_m, clean.shape)
    targets = mocap.MarkerTrial(t.character.landmark_names, noisy, RATE_HZ,
                                source=f"synthetic {name}")
    knees = np.stack([motion.joint_rotations[:, t.index[f"{s}_shank"], 0] for s in "lr"], axis=1)
    straight = np.all(np.abs(knees) > np.cos(np.radians(0.05) / 2.0), axis=1)
    return Scene(name, t.character, motion, targets, planted, floor_height_m, straight)


def walk(duration_s: float = 2.0, floor_height_m: float = -0.025, noise_m: float = NOISE_M,
         seed: int = 0) -> Scene:
    """A straight walk at 0.8 m/s: 1 s gait cycle, 60% stance, feet flat, 5 cm foot lift.

    The stance ankle is pinned to its foothold, so the true heel and toe skate is zero.
    """
    t = _Template(mocap.human_template())
    time = np.arange(int(round(duration_s * RATE_HZ))) / RATE_HZ
    period_s, duty, speed = 1.0, 0.6, 0.8
    stride = speed * period_s
    hip_z = floor_height_m + t.hip_height_m - 0.06 + 0.01 * np.cos(4.0 * np.pi * time / period_s)
    hip_x = speed * time
    root = np.stack([hip_x, np.zeros_like(time), hip_z + t.pelvis_to_hip_m], axis=1)
    legs: dict[str, tuple[np.ndarray, ...]] = {}
    planted = np.zeros((time.size, 2), dtype=bool)
    for k, (side, offset) in enumerate((("l", 0.0), ("r", 0.5))):
        cycle = time / period_s + offset
        n_cycle = np.floor(cycle)
        phase = cycle - n_cycle
        t_land = (n_cycle - offset) * period_s  # landing time of the current cycle
        x_land = speed * t_land + 0.5 * duty * stride  # foot lands ahead of the hip
        stance = phase < duty
        s = (phase - duty) / (1.0 - duty)
        ankle_x = np.where(stance, x_land, x_land + stride * _smoothstep(s))
        lift = np.where(stance, 0.0, 0.05 * np.sin(np.pi * np.clip(s, 0, 1)) ** 2)
        ankle_z = floor_height_m + t.ankle_height_m + lift
        legs[side] = _leg_ik(t, np.stack([hip_x, hip_z], 1), np.stack([ankle_x, ankle_z], 1))
        planted[:, k] = stance
    swing = 0.35 * np.sin(2.0 * np.pi * time / period_s)
    motion = _assemble(t, root, legs, swing, np.full(time.size, 0.05),
                       0.08 * np.sin(2.0 * np.pi * time / period_s))
    return _finish("walk", t, motion, planted, floor_height_m, noise_m, seed)


def stance(duration_s: float = 1.5, floor_height_m: float = 0.0, noise_m: float = NOISE_M,
           seed: int = 1) -> Scene:
    """Standing on straight legs, a 10 cm knee dip in the middle, straight again; the upper
    body bends and the arms swing. Both feet planted throughout."""
    t = _Template(mocap.human_template())
    time = np.arange(int(round(duration_s * RATE_HZ))) / RATE_HZ
    dip_start, dip_end = 0.4 * duration_s, 0.7 * duration_s
    s = np.clip((time - dip_start) / (dip_end - dip_start), 0.0, 1.0)
    dip = 0.10 * 0.5 * (1.0 - np.cos(2.0 * np.pi * s))
    hip_z = floor_height_m + t.hip_height_m - dip
    hip_x = np.zeros_like(time)
    root = np.stack([hip_x, np.zeros_like(time), hip_z + t.pelvis_to_hip_m], axis=1)
    ankle = np.stack([hip_x, np.full_like(time, floor_height_m + t.ankle_height_m)], axis=1)
    leg = _leg_ik(t, np.stack([hip_x, hip_z], 1), ankle)
    motion = _assemble(t, root, {"l": leg, "r": leg}, 0.4 * np.sin(2.0 * np.pi * time / 1.2),
                       0.25 * np.sin(2.0 * np.pi * time / 1.5), 0.1 * np.sin(2 * np.pi * time))
    planted = np.ones((time.size, 2), dtype=bool)
    return _finish("stance", t, motion, planted, floor_height_m, noise_m, seed)


def jump(floor_height_m: float = -0.01, noise_m: float = NOISE_M, seed: int = 2) -> Scene:
    """Stand, crouch 15 cm, take off at 1.4 m/s on straight legs, fly, land, absorb, stand."""
    t = _Template(mocap.human_template())
    g = mocap.units.GRAVITY_M_PER_S2
    v0 = 1.4
    flight = 2.0 * v0 / g
    depth = 0.15
    # Phase boundaries [s]: stand, crouch, push, flight, absorb, rise, stand.
    t_crouch, t_push, t_off = 0.3, 0.7, 0.9
    t_land = t_off + flight
    t_absorbed, t_up, t_end = t_land + 0.25, t_land + 0.65, t_land + 0.9
    time = np.arange(int(round(t_end * RATE_HZ))) / RATE_HZ
    h0 = floor_height_m + t.hip_height_m
    h = np.full_like(time, h0)

    def hermite(tau: np.ndarray, dur: float, p0: float, v_0: float, p1: float, v_1: float
                ) -> np.ndarray:
        s = tau / dur
        return ((2 * s**3 - 3 * s**2 + 1) * p0 + (s**3 - 2 * s**2 + s) * dur * v_0
                + (-2 * s**3 + 3 * s**2) * p1 + (s**3 - s**2) * dur * v_1)

    m = (time >= t_crouch) & (time < t_push)
    h[m] = hermite(time[m] - t_crouch, t_push - t_crouch, h0, 0.0, h0 - depth, 0.0)
    m = (time >= t_push) & (time < t_off)
    h[m] = hermite(time[m] - t_push, t_off - t_push, h0 - depth, 0.0, h0, v0)
    m = (time >= t_off) & (time < t_land)
    tau = time[m] - t_off
    h[m] = h0 + v0 * tau - 0.5 * g * tau**2
    m = (time >= t_land) & (time < t_absorbed)
    h[m] = hermite(time[m] - t_land, t_absorbed - t_land, h0, -v0, h0 - depth, 0.0)
    m = (time >= t_absorbed) & (time < t_up)
    h[m] = hermite(time[m] - t_absorbed, t_up - t_absorbed, h0 - depth, 0.0, h0, 0.0)
    airborne = (time >= t_off) & (time < t_land)
    hip_x = np.zeros_like(time)
    ankle_z = np.where(airborne, h - t.hip_height_m + t.ankle_height_m,
                       floor_height_m + t.ankle_height_m)
    leg = _leg_ik(t, np.stack([hip_x, h], 1), np.stack([hip_x, ankle_z], 1))
    root = np.stack([hip_x, np.zeros_like(time), h + t.pelvis_to_hip_m], axis=1)
    arms = np.interp(time, [0, t_push, t_off, t_land, t_end], [0.0, -0.6, 0.6, 0.2, 0.0])
    motion = _assemble(t, root, {"l": leg, "r": leg}, arms,
                       np.interp(time, [0, t_push, t_off, t_absorbed, t_end],
                                 [0.0, 0.4, 0.0, 0.3, 0.0]), np.zeros_like(time))
    planted = np.repeat(~airborne[:, None], 2, axis=1)
    return _finish("jump", t, motion, planted, floor_height_m, noise_m, seed)
