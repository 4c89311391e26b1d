"""Planted-truth marker trials: a known skeleton, a known motion, markers with known errors.

`make_synthetic_trial(seed)` builds a skeleton of human proportions that are *not* the
template's (the template scaled non-uniformly, per segment, by factors in 0.9-1.1 and an overall
factor, with every landmark moved by up to 2 cm), moves it through a motion with a realistic
range at every joint, and records its landmarks as markers with white noise, low-frequency
soft-tissue motion and gaps. Everything is drawn from `np.random.default_rng(seed)`.

Conventions of the truth motion (what a marker set can observe decides them):

- lumbar turns exactly as the thorax does and the neck as the head (the CMU set has no marker
  on lumbar or neck, so how a bend splits between the two is unobservable; an even split is
  what `estimate` assumes);
- the toes never move (no marker on them).

Other stages may reuse this module (`tests/synthetic.py`): every function is pure and seeded.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

import mocap
from mocap.units import axis_angle_to_quat, euler_to_matrix, matrix_to_quat

__all__ = [
    "SyntheticCase",
    "make_synthetic_trial",
    "swap_markers",
    "transform_trial",
    "truth_skeleton",
]

# Joint rotation vectors of the truth motion: (mean, amplitude) in degrees about the x, y, z
# axes of the parent frame, for the left side and the spine; the right side is mirrored.
# Frames: X forward, Y left, Z up; arms along +Y and legs along -Z at rest (T-pose).
_JOINT_RANGES_DEG: dict[str, tuple[tuple[float, float], ...]] = {
    "thorax": ((0, 8), (8, 10), (0, 10)),  # lumbar turns the same: the spine bends twice this
    "head": ((0, 10), (5, 15), (0, 20)),  # neck turns the same
    "l_clavicle": ((0, 15), (0, 8), (0, 15)),  # elevation, axial turn, protraction
    "l_upperarm": ((-45, 35), (0, 30), (-10, 40)),  # lowered from the T-pose, swinging
    "l_forearm": ((0, 6), (0, 30), (-50, 45)),  # elbow flexion about z, pronation about y
    "l_hand": ((0, 35), (0, 10), (0, 30)),  # flexion about x, deviation about z
    "l_thigh": ((3, 12), (-20, 35), (0, 15)),  # hip flexion is negative about y
    "l_shank": ((0, 6), (45, 45), (0, 12)),  # knee flexion 0-90 deg about y
    "l_foot": ((0, 10), (0, 20), (0, 8)),
}
_TIED = {"lumbar": "thorax", "neck": "head"}
_FREQUENCIES_HZ = (0.25, 1.1)  # range of the sinusoids that make up each joint angle
_SOFT_TISSUE_FREQUENCIES_HZ = (0.05, 0.25)
_GAP_RUNS_SHORT = (1, 20)  # frames
_GAP_RUNS_LONG = (31, 120)  # frames
_LANDMARK_SHIFT_M = 0.02  # every landmark moves by up to this from the template's
_SEGMENT_FACTORS = (0.9, 1.1)
_OVERALL_FACTORS = (0.93, 1.07)
_LEFT_RIGHT_ASYMMETRY = 0.005  # left and right factors differ by up to this fraction


@dataclass(frozen=True)
class SyntheticCase:
    """A planted-truth trial.

    Attributes:
        trial: the markers as a capture would give them (noise, soft tissue, NaN gaps).
        marker_set: the CMU marker set (every trial marker on its segment).
        skeleton: the truth skeleton (its landmarks are the true marker offsets).
        motion: the truth motion, every frame.
        landmarks_m: (T, M, 3) true bone-fixed marker positions [m], trial marker order.
        injected_m: (T, M, 3) what was added to them (noise + soft tissue) [m]; NaN at gaps.
    """

    trial: mocap.MarkerTrial
    marker_set: mocap.MarkerSet
    skeleton: mocap.Skeleton
    motion: mocap.Motion
    landmarks_m: np.ndarray
    injected_m: np.ndarray


def _mirror_name(name: str) -> str:
    return "r_" + name[2:] if name.startswith("l_") else name


def truth_skeleton(seed: int = 0, hinge_segments: Sequence[str] = ()) -> mocap.Skeleton:
    """The template with its own proportions: per-segment factors and moved landmarks.

    Args:
        seed: seed of the draw.
        hinge_segments: segments made hinges about their frame's y axis (e.g. the shanks).
    """
    rng = np.random.default_rng(seed)
    template = mocap.human_template()
    overall = rng.uniform(*_OVERALL_FACTORS)
    factors: dict[str, float] = {}
    for seg in template.segments:
        if seg.name.startswith("r_"):
            continue
        f = overall * rng.uniform(*_SEGMENT_FACTORS)
        if seg.name.startswith("l_"):
            asym = rng.uniform(-_LEFT_RIGHT_ASYMMETRY, _LEFT_RIGHT_ASYMMETRY)
            factors[seg.name] = f * (1 + asym)
            factors["r_" + seg.name[2:]] = f * (1 - asym)
        else:
            factors[seg.name] = f
    skeleton = template.scaled(factors, name="truth")
    landmarks = [replace(lm, offset_m=lm.offset_m + rng.uniform(-1, 1, 3) * _LANDMARK_SHIFT_M
                         / np.sqrt(3)) for lm in skeleton.landmarks]
    segments = [replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.0, 1.0, 0.0]))
                if s.name in hinge_segments else s for s in skeleton.segments]
    return mocap.Skeleton("truth", tuple(segments), tuple(landmarks))


def _profile(rng: np.random.Generator, t_s: np.ndarray) -> np.ndarray:
    """A smooth signal in [-1, 1]: two sinusoids of random frequency and phase."""
    f = rng.uniform(*_FREQUENCIES_HZ, size=2)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    w = rng.uniform(0.3, 0.7)
    return w * np.sin(2 * np.pi * f[0] * t_s + phase[0]) + (1 - w) * np.sin(
        2 * np.pi * f[1] * t_s + phase[1])


def _truth_motion(skeleton: mocap.Skeleton, rng: np.random.Generator, n_frames: int,
                  rate_hz: float) -> mocap.Motion:
    t = np.arange(n_frames) / rate_hz
    n_seg = len(skeleton.segments)
    rotvec = np.zeros((n_frames, n_seg, 3))
    for name, ranges in _JOINT_RANGES_DEG.items():
        for side in (name, _mirror_name(name)) if name.startswith("l_") else (name,):
            j = skeleton.index(side)
            for axis, (mean, amp) in enumerate(ranges):
                value = np.deg2rad(mean + amp * _profile(rng, t))
                # Mirroring across the XZ plane flips the x and z rotation components.
                rotvec[:, j, axis] = -value if side != name and axis != 1 else value
    for tied, child in _TIED.items():
        rotvec[:, skeleton.index(tied)] = rotvec[:, skeleton.index(child)]
    quats = axis_angle_to_quat(rotvec)
    for j, seg in enumerate(skeleton.segments):
        if seg.joint is mocap.JointType.HINGE:
            angle = np.deg2rad(45 + 45 * _profile(rng, t))
            quats[:, j] = axis_angle_to_quat(seg.axis * angle[:, None])
    # Root: a slow turn with wobble, and a wandering walk with a bob.
    yaw = np.deg2rad(90) * t / max(t[-1], 1e-9) + np.deg2rad(20) * _profile(rng, t)
    pitch = np.deg2rad(10) * _profile(rng, t)
    roll = np.deg2rad(5) * _profile(rng, t)
    root_rot = euler_to_matrix(np.stack([yaw, pitch, roll], axis=1), "zyx")
    quats[:, 0] = matrix_to_quat(root_rot)
    root = np.stack([0.8 * _profile(rng, t), 0.8 * _profile(rng, t),
                     skeleton.root.offset_m[2] + 0.03 * _profile(rng, t)], axis=1)
    return mocap.Motion(rate_hz, skeleton.segment_names, root, quats)


def make_synthetic_trial(seed: int = 0, *, n_frames: int = 600, rate_hz: float = 120.0,
                         noise_m: float = 0.001, soft_tissue_m: float = 0.005,
                         gap_fraction: float = 0.05,
                         hinge_segments: Sequence[str] = ()) -> SyntheticCase:
    """A planted-truth trial of the CMU marker set.

    Args:
        seed: seeds every draw (skeleton, motion, errors, gaps).
        n_frames: number of frames.
        rate_hz: frame rate [Hz].
        noise_m: standard deviation of the white noise per coordinate [m].
        soft_tissue_m: largest soft-tissue displacement of a marker from its landmark [m]; a
            smooth motion fixed in the segment frame (two perpendicular sinusoids).
        gap_fraction: fraction of marker samples removed, in runs of 1-20 frames (filled by a
            0.25 s gap limit) and of 31-120 frames (left open), about half the samples each.
        hinge_segments: segments whose truth joint is a hinge about y (see `truth_skeleton`).
    """
    if n_frames < 2 or rate_hz <= 0 or noise_m < 0 or soft_tissue_m < 0 or \
            not 0 <= gap_fraction < 0.5:
        raise ValueError("make_synthetic_trial: n_frames >= 2, rate_hz > 0, noise_m >= 0, "
                         "soft_tissue_m >= 0 and 0 <= gap_fraction < 0.5 are required")
    skeleton = truth_skeleton(seed, hinge_segments)
    rng = np.random.default_rng([seed, 1])
    motion = _truth_motion(skeleton, rng, n_frames, rate_hz)
    marker_set = mocap.load_marker_set("cmu")
    order = [skeleton.landmark_names.index(m) for m in marker_set.names]
    poses = mocap.forward_kinematics(skeleton, motion)
    landmarks = mocap.landmark_positions(skeleton, motion, poses)[:, order]
    n_markers = len(order)
    t = np.arange(n_frames) / rate_hz
    # Soft tissue: fixed in the segment frame, so it turns with the bone.
    soft_body = np.zeros((n_frames, n_markers, 3))
    for m in range(n_markers):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        v = np.cross(u, rng.normal(size=3))
        v /= np.linalg.norm(v)
        f = rng.uniform(*_SOFT_TISSUE_FREQUENCIES_HZ, size=2)
        ph = rng.uniform(0, 2 * np.pi, size=2)
        soft_body[:, m] = soft_tissue_m / np.sqrt(2) * (
            np.sin(2 * np.pi * f[0] * t + ph[0])[:, None] * u
            + np.sin(2 * np.pi * f[1] * t + ph[1])[:, None] * v)
    seg_idx = [skeleton.index(skeleton.landmarks[i].segment) for i in order]
    soft = np.einsum("tmij,tmj->tmi", poses.rotations[:, seg_idx], soft_body)
    injected = soft + rng.normal(scale=noise_m, size=landmarks.shape) if noise_m > 0 else soft
    markers = landmarks + injected
    # Gaps: runs of missing samples until the requested fraction is gone.
    missing = np.zeros((n_frames, n_markers), dtype=bool)
    target = int(round(gap_fraction * n_frames * n_markers))
    while missing.sum() < target:
        lo, hi = _GAP_RUNS_SHORT if rng.random() < 0.75 else _GAP_RUNS_LONG
        length = int(rng.integers(lo, hi + 1))
        m = int(rng.integers(n_markers))
        start = int(rng.integers(0, max(n_frames - length, 1)))
        missing[start:start + length, m] = True
    markers[missing] = np.nan
    injected = np.where(missing[..., None], np.nan, injected)
    trial = mocap.MarkerTrial(marker_set.names, markers, rate_hz,
                              source=f"synthetic(seed={seed})")
    return SyntheticCase(trial, marker_set, skeleton, motion, landmarks, injected)


def swap_markers(trial: mocap.MarkerTrial, a: str, b: str,
                 frames: np.ndarray) -> mocap.MarkerTrial:
    """The trial with markers a and b exchanged on the given frames (a labelling error)."""
    pos = np.array(trial.positions_m)
    ia, ib = trial.index(a), trial.index(b)
    pos[frames, ia], pos[frames, ib] = trial.positions_m[frames, ib], trial.positions_m[frames, ia]
    return mocap.MarkerTrial(trial.names, pos, trial.rate_hz, trial.source + f" swap {a}/{b}",
                             dict(trial.metadata))


def transform_trial(trial: mocap.MarkerTrial, rotation: np.ndarray,
                    translation_m: np.ndarray) -> mocap.MarkerTrial:
    """Every marker moved rigidly: x -> rotation @ x + translation_m."""
    pos = np.einsum("ij,tmj->tmi", rotation, trial.positions_m) + np.asarray(translation_m)
    return mocap.MarkerTrial(trial.names, pos, trial.rate_hz, trial.source + " moved",
                             dict(trial.metadata))
