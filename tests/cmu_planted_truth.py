"""Planted truth from real skeletons: the CMU Vicon solves with virtual markers where the real
markers sit (issue 10, ../shared/REFERENCES.md).

Subject 01 (`01.asf` posed by `01_01.amc`, with `01_01.c3d`): every marker of the `cmu` set is
put on the ASF bone of its segment (`SEGMENT_BONES`) at the constant offset in that bone's frame
that best fits the real marker over every frame where it is seen (least squares: the mean of
the marker in the bone frame). Where a segment lists several candidate bones, the one whose
offsets fit its markers best (median over its markers of their median distance) is taken, the
same bone for every marker of the segment, so each segment's markers stay one rigid cluster:
the thorax markers land on `thorax` (not `upperback`), the forearm markers on `lwrist` (it
carries the pronation twist the wrist markers follow; it is collinear with `lradius`, so the
elbow stays fixed in its frame).

Fit quality on 01_01 (median over all samples of |virtual - real|): 12-13 mm, per marker
1-18 mm (LANK/RANK 1.2-1.5 mm: the solve tracks them rigidly); the Vicon solve's own error is
~15 mm. `fit_report()` gives the figures.

Subject 11 (`11.asf` + `11_01.amc`, no C3D): subject 01's offsets carried over, scaled per bone
by the length ratio of the two ASFs (root markers by the hip-joint bones' ratio).

`planted_trial(model, start, stop, seed)` regenerates the markers by forward kinematics over any
frame range, adding 1 mm white noise (std per coordinate), a slow soft-tissue wobble fixed in
the bone frame (three orthogonal directions, each a sine of 0.5-2 Hz with a random phase and
amplitude 5 mm / sqrt(3), so |wobble| <= 5 mm) and optional gaps, all from
`np.random.default_rng(seed)`. The truth: joint centres per frame and bone lengths, keyed by side
and joint (`TRUTH_JOINTS`: ASF bone starts, the wrist at the end of `lwrist`), and which
Marionette segment's joint each is (`JOINT_SEGMENTS`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from mocap import MarkerSet, MarkerTrial, Motion, Skeleton, forward_kinematics, load_marker_set
from mocap.io.asf_amc import asf_amc_to_skeleton_motion, bone_lengths_m, read_amc, read_asf
from mocap.io.c3d import read_c3d

__all__ = [
    "BONE_TRUTH",
    "CMU_DATA",
    "JOINT_SEGMENTS",
    "SEGMENT_BONES",
    "SIDES",
    "TRUTH_JOINTS",
    "FitReport",
    "MarkerPlacement",
    "PlantedCase",
    "SubjectModel",
    "fit_placements",
    "fit_report",
    "planted_trial",
    "subject_01",
    "subject_11",
]

CMU_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu_mocap"
SIDES = ("l", "r")
RATE_HZ = 120.0  # CMU captures and solves
# Marionette segment of the `cmu` set -> candidate ASF bones ("{s}" = side letter).
SEGMENT_BONES: Mapping[str, tuple[str, ...]] = {
    "pelvis": ("root",),
    "thorax": ("thorax", "upperback"),
    "head": ("head",),
    "{s}_clavicle": ("{s}clavicle",),
    "{s}_upperarm": ("{s}humerus",),
    "{s}_forearm": ("{s}radius", "{s}wrist"),
    "{s}_hand": ("{s}hand",),
    "{s}_thigh": ("{s}femur",),
    "{s}_shank": ("{s}tibia",),
    "{s}_foot": ("{s}foot",),
    "{s}_toes": ("{s}toes",),
}
# Joint -> (ASF bone, "start" or "end"): where the joint centre is in the solve.
TRUTH_JOINTS: Mapping[str, tuple[str, str]] = {
    "hip": ("{s}femur", "start"),
    "knee": ("{s}tibia", "start"),
    "ankle": ("{s}foot", "start"),
    "shoulder": ("{s}humerus", "start"),
    "elbow": ("{s}radius", "start"),
    "wrist": ("{s}wrist", "end"),
}
# Joint -> the Marionette segment whose joint (its frame origin) it is.
JOINT_SEGMENTS: Mapping[str, str] = {
    "hip": "thigh", "knee": "shank", "ankle": "foot",
    "shoulder": "upperarm", "elbow": "forearm", "wrist": "hand",
}
# Marionette segment -> the ASF bones whose lengths add up to its bone.
BONE_TRUTH: Mapping[str, tuple[str, ...]] = {
    "thigh": ("{s}femur",),
    "shank": ("{s}tibia",),
    "foot": ("{s}foot",),
    "upperarm": ("{s}humerus",),
    "forearm": ("{s}radius", "{s}wrist"),
}
_WOBBLE_HZ = (0.5, 2.0)


def _sided(template: str, side: str) -> str:
    return template.replace("{s}", side)


def _candidates(segment: str) -> tuple[str, ...]:
    for key, bones in SEGMENT_BONES.items():
        for side in SIDES if "{s}" in key else ("",):
            if _sided(key, side) == segment:
                return tuple(_sided(b, side) for b in bones)
    raise KeyError(f"no ASF bone known for segment {segment!r}; known: {list(SEGMENT_BONES)}")


@dataclass(frozen=True)
class MarkerPlacement:
    """Where one virtual marker sits.

    Attributes:
        marker: the marker name.
        bone: the ASF bone (segment of the converted skeleton) it moves with.
        offset_m: (3,) its position in that bone's frame [m].
        median_fit_m: median distance to the real marker over the frames it is seen [m]
            (None for carried-over placements).
        p95_fit_m: 95th percentile of that distance [m] (None alike).
        samples: frames the fit used (0 for carried-over placements).
    """

    marker: str
    bone: str
    offset_m: np.ndarray
    median_fit_m: float | None = None
    p95_fit_m: float | None = None
    samples: int = 0


@dataclass(frozen=True)
class SubjectModel:
    """A Vicon solve (skeleton and motion in Marionette's Z-up metres) with marker placements.

    Attributes:
        subject: "01" or "11".
        skeleton: the ASF as a Skeleton (segments named after the bones, root "root").
        motion: the AMC motion, every frame, at 120 Hz.
        marker_set: the `cmu` set (placements follow its order).
        placements: one per marker of the set.
        asf_lengths_m: ASF bone name -> length [m].
        fit_distances_m: (T, M) |virtual - real| [m] per frame and marker, NaN where the real
            marker is unseen (subject 01 only; None for 11).
    """

    subject: str
    skeleton: Skeleton
    motion: Motion
    marker_set: MarkerSet
    placements: tuple[MarkerPlacement, ...]
    asf_lengths_m: Mapping[str, float]
    fit_distances_m: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return self.motion.n_frames


def _load(subject: str, trial: str, data: Path) -> tuple[Skeleton, Motion, dict[str, float]]:
    asf = read_asf(data / f"{subject}.asf")
    amc = read_amc(data / f"{trial}.amc", asf)
    skeleton, motion = asf_amc_to_skeleton_motion(asf, amc, rate_hz=RATE_HZ)
    return skeleton, motion, bone_lengths_m(asf)


def _to_bone_frame(poses_p: np.ndarray, poses_r: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(T, 3) world points expressed in a bone's frame, from its (T, 3) origins and rotations."""
    return np.einsum("tji,tj->ti", poses_r, x - poses_p)


def fit_placements(skeleton: Skeleton, motion: Motion, trial: MarkerTrial,
                   marker_set: MarkerSet) -> tuple[tuple[MarkerPlacement, ...], np.ndarray]:
    """Least-squares bone offsets of every marker of `marker_set` against the real `trial`.

    Returns:
        (placements in the set's order, (T, M) distances [m] of the fitted virtual markers to
        the real ones, NaN where unseen).
    """
    if trial.n_frames != motion.n_frames:
        raise ValueError(f"{trial.source}: {trial.n_frames} frames; the solve has "
                         f"{motion.n_frames}")
    poses = forward_kinematics(skeleton, motion)
    fits: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    chosen: dict[str, str] = {}
    for segment in marker_set.segments():
        markers = [m.name for m in marker_set.markers if m.segment == segment]
        scores = []
        for bone in _candidates(segment):
            j = skeleton.index(bone)
            medians = []
            for name in markers:
                x = trial.positions_m[:, trial.index(name)]
                seen = np.isfinite(x).all(axis=1)
                local = _to_bone_frame(poses.positions_m[seen, j], poses.rotations[seen, j],
                                       x[seen])
                offset = local.mean(axis=0)
                d = np.full(trial.n_frames, np.nan)
                d[seen] = np.linalg.norm(local - offset, axis=1)
                fits[(name, bone)] = (offset, d)
                medians.append(np.nanmedian(d))
            scores.append((float(np.median(medians)), bone))
        chosen[segment] = min(scores)[1]
    placements = []
    distances = np.full((trial.n_frames, len(marker_set.markers)), np.nan)
    for k, spec in enumerate(marker_set.markers):
        bone = chosen[spec.segment]
        offset, d = fits[(spec.name, bone)]
        distances[:, k] = d
        seen = np.isfinite(d)
        offset.setflags(write=False)
        placements.append(MarkerPlacement(spec.name, bone, offset, float(np.median(d[seen])),
                                          float(np.percentile(d[seen], 95)), int(seen.sum())))
    return tuple(placements), distances


@lru_cache(maxsize=2)
def subject_01(data: Path = CMU_DATA) -> SubjectModel:
    """Subject 01 with placements fitted to the real markers of 01_01.c3d."""
    skeleton, motion, lengths = _load("01", "01_01", data)
    marker_set = load_marker_set("cmu")
    trial = read_c3d(data / "01_01.c3d")
    placements, distances = fit_placements(skeleton, motion, trial, marker_set)
    distances.setflags(write=False)
    return SubjectModel("01", skeleton, motion, marker_set, placements, lengths, distances)


def _scale(bone: str, own: Mapping[str, float], ref: Mapping[str, float]) -> float:
    if bone == "root":
        return float(np.mean([own[b] / ref[b] for b in ("lhipjoint", "rhipjoint")]))
    return own[bone] / ref[bone]


@lru_cache(maxsize=2)
def subject_11(data: Path = CMU_DATA) -> SubjectModel:
    """Subject 11 (11.asf + 11_01.amc) with subject 01's placements scaled per bone by the
    ratio of the two subjects' bone lengths."""
    ref = subject_01(data)
    skeleton, motion, lengths = _load("11", "11_01", data)
    placements = tuple(
        MarkerPlacement(p.marker, p.bone, p.offset_m * _scale(p.bone, lengths, ref.asf_lengths_m))
        for p in ref.placements)
    return SubjectModel("11", skeleton, motion, ref.marker_set, placements, lengths)


@dataclass(frozen=True)
class FitReport:
    """How well a subject's fitted virtual markers sit on its real ones.

    Attributes:
        median_m: median over all seen samples of |virtual - real| [m].
        p95_m: 95th percentile of the same [m].
        bones: Marionette segment -> the ASF bone its markers were put on.
        markers: marker -> its placement (bone, offset, median and p95 fit, samples).
    """

    median_m: float
    p95_m: float
    bones: Mapping[str, str]
    markers: Mapping[str, MarkerPlacement]


def fit_report(model: SubjectModel) -> FitReport:
    """The placement fit's quality (subject 01 only: 11 has no real markers)."""
    if model.fit_distances_m is None:
        raise ValueError(f"subject {model.subject}: placements were carried over, not fitted")
    d = model.fit_distances_m[np.isfinite(model.fit_distances_m)]
    bones = {spec.segment: p.bone
             for p, spec in zip(model.placements, model.marker_set.markers, strict=True)}
    return FitReport(float(np.median(d)), float(np.percentile(d, 95)), bones,
                     {p.marker: p for p in model.placements})


@dataclass(frozen=True)
class PlantedCase:
    """A planted-truth trial over frames [start, stop) of a subject's solve.

    Attributes:
        name: e.g. "cmu01[0:2751] seed 0".
        trial: the markers (cmu names, the set's order): virtual + noise + wobble, NaN at gaps.
        marker_set: the `cmu` set.
        skeleton, motion: the truth (the ASF solve, frames [start, stop)).
        virtual_m: (T, M, 3) bone-fixed virtual markers [m] (no errors).
        noise_m: (T, M, 3) the white noise added [m].
        wobble_m: (T, M, 3) the soft-tissue wobble added [m] (world axes).
        joint_centres_m: "l_hip", "l_knee", ..., "r_wrist" -> (T, 3) [m].
        bone_lengths_m: "l_thigh", "l_shank", "l_foot", "l_upperarm", "l_forearm", "r_..."
            -> true length [m] (the forearm is lradius + lwrist).
    """

    name: str
    trial: MarkerTrial
    marker_set: MarkerSet
    skeleton: Skeleton
    motion: Motion
    virtual_m: np.ndarray
    noise_m: np.ndarray
    wobble_m: np.ndarray
    joint_centres_m: Mapping[str, np.ndarray]
    bone_lengths_m: Mapping[str, float]


def _gaps(rng: np.random.Generator, n_frames: int, n_markers: int,
          fraction: float) -> np.ndarray:
    """(T, M) bool: runs of 1-20 frames (3 in 4) and 31-120 frames until `fraction` is gone."""
    missing = np.zeros((n_frames, n_markers), dtype=bool)
    target = int(round(fraction * n_frames * n_markers))
    while missing.sum() < target:
        lo, hi = (1, 20) if rng.random() < 0.75 else (31, 120)
        length = min(int(rng.integers(lo, hi + 1)), n_frames)
        m = int(rng.integers(n_markers))
        start = int(rng.integers(0, max(n_frames - length, 0) + 1))
        missing[start:start + length, m] = True
    return missing


def planted_trial(model: SubjectModel, start: int = 0, stop: int | None = None, seed: int = 0,
                  *, noise_m: float = 0.001, wobble_m: float = 0.005,
                  gap_fraction: float = 0.0) -> PlantedCase:
    """Virtual markers of `model` over frames [start, stop), with errors drawn from
    `np.random.default_rng(seed)` (see the module docstring).

    Args:
        model: `subject_01()` or `subject_11()`.
        start, stop: the frame range of the solve (stop None = its end).
        seed: seeds noise, wobble and gaps.
        noise_m: standard deviation of the white noise per coordinate [m].
        wobble_m: the largest soft-tissue displacement [m].
        gap_fraction: fraction of samples removed (runs of 1-20 and 31-120 frames).
    """
    stop = model.n_frames if stop is None else stop
    if not 0 <= start < stop <= model.n_frames:
        raise ValueError(f"frames [{start}, {stop}) outside the solve's {model.n_frames}")
    if noise_m < 0 or wobble_m < 0 or not 0 <= gap_fraction < 0.5:
        raise ValueError("noise_m >= 0, wobble_m >= 0 and 0 <= gap_fraction < 0.5 are required")
    skeleton, motion = model.skeleton, model.motion.frames(start, stop)
    poses = forward_kinematics(skeleton, motion)
    n_frames, n_markers = motion.n_frames, len(model.placements)
    idx = [skeleton.index(p.bone) for p in model.placements]
    offsets = np.stack([p.offset_m for p in model.placements])
    rot = poses.rotations[:, idx]  # (T, M, 3, 3)
    virtual = poses.positions_m[:, idx] + np.einsum("tmij,mj->tmi", rot, offsets)

    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) / motion.rate_hz
    local = np.zeros((n_frames, n_markers, 3))
    for m in range(n_markers):
        basis, _ = np.linalg.qr(rng.normal(size=(3, 3)))  # three orthonormal directions
        freq = rng.uniform(*_WOBBLE_HZ, size=3)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=3)
        waves = np.sin(2.0 * np.pi * freq[None, :] * t[:, None] + phase[None, :])  # (T, 3)
        local[:, m] = wobble_m / np.sqrt(3.0) * waves @ basis.T
    wobble = np.einsum("tmij,tmj->tmi", rot, local)
    noise = rng.normal(scale=noise_m, size=virtual.shape) if noise_m > 0 else \
        np.zeros_like(virtual)
    markers = virtual + wobble + noise
    if gap_fraction > 0:
        markers[_gaps(rng, n_frames, n_markers, gap_fraction)] = np.nan

    centres: dict[str, np.ndarray] = {}
    for side in SIDES:
        for joint, (bone_t, where) in TRUTH_JOINTS.items():
            j = skeleton.index(_sided(bone_t, side))
            p = poses.positions_m[:, j]
            if where == "end":
                p = p + poses.rotations[:, j] @ skeleton.segments[j].end_m
            centres[f"{side}_{joint}"] = p
    lengths = {f"{side}_{seg}": float(sum(model.asf_lengths_m[_sided(b, side)] for b in bones))
               for side in SIDES for seg, bones in BONE_TRUTH.items()}
    for arr in (virtual, noise, wobble, *centres.values()):
        arr.setflags(write=False)
    name = f"cmu{model.subject}[{start}:{stop}] seed {seed}"
    trial = MarkerTrial(model.marker_set.names, markers, motion.rate_hz, source=name)
    return PlantedCase(name, trial, model.marker_set, skeleton, motion, virtual, noise, wobble,
                       centres, lengths)
