"""Planted truth with a gait lab's cluster marker set, on a real skeleton and motion (issue 10).

The skeleton and motion are CMU subject 01's Vicon solve (`01.asf` posed by `01_01.amc`, see
`cmu_planted_truth`). Instead of the `cmu` set's markers, a lab layout like
`examples/markers/sample00_lab.markers.toml` is put on its bones, every marker at an offset
fixed in its ASF bone's frame (bone frames are world-aligned at rest: x forward, y left, z up):

- pelvis (`root`): LASI RASI LPSI RPSI, placed so that Harrington et al. 2007's regression
  (`estimate/_rules.py`: pelvis frame origin mid-ASIS, y towards LASI, x forward from the
  mid-PSIS, z up; hip = [-0.24 PD - 9.9, +-(0.33 PW + 7.3), -0.30 PW - 10.9] mm from the pelvis
  width PW and depth PD) gives the ASF hip centres exactly: y along the line of the two hips,
  PW from their distance, PD fixed (`PELVIS_DEPTH_M`), the origin solved from the rest, the
  PSIS in the plane of the ASIS (so the regression's frame is this frame);
- per thigh (`lfemur`) a rigid plate of four markers LTH1..LTH4 on the lateral thigh, per shank
  (`ltibia`) a plate LSH1..LSH4 on the lateral shank; the foot (`lfoot`): LCAL (calcaneus),
  LPM1 (first metatarsal head), LTOE (dorsum, second metatarsal head);
- static-only (only in the standing trial): LLFC/LMFC on the thigh, the femoral epicondyles at
  the knee centre +- `KNEE_WIDTH_M` / 2 along the knee's flexion axis (the ASF tibia's hinge
  axis, the thigh's lateral axis at the knee); LLMA/LMMA on the shank, the malleoli at the
  ankle centre +- `ANKLE_WIDTH_M` / 2 along the shank's lateral axis (the same axis, which is
  perpendicular to the tibia too). Their midpoints are the ASF knee and ankle centres.

The marker set's `[joints]`: thighs `harrington2007`, shanks the midpoint of the condyles, feet
the midpoint of the malleoli; right side alike (R...).

Errors, from `np.random.default_rng(seed)`: 1 mm white noise (std per coordinate) on every
marker of both trials; on the walk a slow soft-tissue wobble fixed in the bone frame, drawn as
in `cmu_planted_truth` (three orthogonal sines of 0.5-2 Hz, random phases, amplitude
5 mm / sqrt(3) each, so |wobble| <= 5 mm). A plate is rigid: by default (`plate_wobble =
"rigid"`) its markers share one wobble (the plate slides on the skin as one body), skin
markers (pelvis, foot) wobble each on their own; `plate_wobble = "independent"` gives every
plate marker its own wobble too (a harsher, unphysical case for a rigid plate).

The walk: CMU 01_01 is "playground - forward jumps, turn around", not a walk; the slice
`WALK_FRAMES` holds its only steps (a stand, a few steps turning around, then a two-footed
jump: knee flexion 20-82 deg). The static trial: 2 s of standing, the ASF rest pose with the
hips turned in so the legs hang straight (the ASF rest pose splays them 20 deg) and the feet
turned back flat, facing +x, the ankles at the walk's standing ankle height.

Truth: hip, knee and ankle centres per frame of the walk (ASF bone starts, `TRUTH_JOINTS`),
and knee flexion as the 3D hip-knee-ankle angle (`gait_references.hip_knee_ankle_flexion_deg`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from cmu_planted_truth import CMU_DATA, SIDES, TRUTH_JOINTS, subject_01
from gait_references import hip_knee_ankle_flexion_deg

from mocap import MarkerSet, MarkerTrial, Motion, Skeleton, forward_kinematics, min_rotation
from mocap.units import matrix_to_quat

__all__ = [
    "ANKLE_WIDTH_M",
    "CMU_DATA",
    "KNEE_WIDTH_M",
    "LAB_JOINTS",
    "PELVIS_DEPTH_M",
    "STATIC_ONLY",
    "WALK_FRAMES",
    "LabCase",
    "LabPlacement",
    "harrington_pelvis_markers",
    "lab_case",
    "lab_marker_set",
    "lab_marker_set_doc",
    "lab_marker_set_toml",
    "lab_placements",
    "standing_motion",
]

KNEE_WIDTH_M = 0.10  # epicondyle to epicondyle
ANKLE_WIDTH_M = 0.07  # malleolus to malleolus
PELVIS_DEPTH_M = 0.155  # mid-ASIS to mid-PSIS (a typical adult's)
PSIS_WIDTH_M = 0.09  # LPSI to RPSI
STATIC_S = 2.0
RATE_HZ = 120.0
# Frames of 01_01 with its steps: stand, steps turning around, a stand, a jump (4.5 s).
WALK_FRAMES = (1860, 2400)
_WOBBLE_HZ = (0.5, 2.0)
_FORWARD = np.array([1.0, 0.0, 0.0])  # the ASF skeleton faces +x at rest
_FORWARD.setflags(write=False)
# Plates: (fraction of the bone from its start, distance off the bone's axis along the
# lateral axis [m]) and the four markers' (forward, along-the-bone) offsets on the plate [m],
# a little irregular so the plate has no symmetry.
_THIGH_PLATE = (0.55, 0.085)
_SHANK_PLATE = (0.45, 0.065)
_PLATE_LAYOUT_M = ((0.035, -0.040), (-0.035, -0.040), (0.040, 0.035), (-0.030, 0.045))
STATIC_ONLY = ("LLFC", "LMFC", "LLMA", "LMMA", "RLFC", "RMFC", "RLMA", "RMMA")
# Truth joint -> the Marionette segment whose joint (frame origin) it is.
LAB_JOINTS: Mapping[str, str] = {"hip": "thigh", "knee": "shank", "ankle": "foot"}


@dataclass(frozen=True)
class LabPlacement:
    """Where one virtual lab marker sits.

    Attributes:
        marker: its name.
        segment: the Marionette segment the marker set puts it on.
        bone: the ASF bone it moves with.
        offset_m: (3,) its position in that bone's frame [m].
        plate: the rigid plate it is on ("LTH", "RSH", ...), "" for a skin marker.
        static_only: worn in the static trial only.
    """

    marker: str
    segment: str
    bone: str
    offset_m: np.ndarray
    plate: str = ""
    static_only: bool = False


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _limb_axes(skeleton: Skeleton, bone: str, side: str) -> tuple[np.ndarray, np.ndarray,
                                                                     np.ndarray, np.ndarray]:
    """A limb bone's far joint (in its frame) and its down, lateral and forward unit axes.

    Lateral is the knee's flexion axis (the ASF tibia's hinge axis, in the femur's and the
    tibia's frame alike at rest) turned to point away from the body and made perpendicular to
    the bone; forward completes them.
    """
    child = skeleton.children(bone)[0]
    end = skeleton.segment(child).offset_m
    down = _unit(end)
    axis = skeleton.segment(f"{side}tibia").axis
    lateral = axis * np.sign(axis[1] * (1.0 if side == "l" else -1.0))
    lateral = _unit(lateral - (lateral @ down) * down)
    forward = _unit(np.cross(down, lateral) * (1.0 if side == "l" else -1.0))
    assert forward[0] > 0.9, (bone, forward)
    return end, down, lateral, forward


def harrington_pelvis_markers(hip_l_m: np.ndarray, hip_r_m: np.ndarray,
                              forward: np.ndarray = _FORWARD,
                              depth_m: float = PELVIS_DEPTH_M,
                              psis_width_m: float = PSIS_WIDTH_M) -> dict[str, np.ndarray]:
    """LASI, RASI, LPSI, RPSI [m] (in the frame of the hips) for which Harrington et al. 2007
    gives exactly these hip centres.

    The pelvis frame: y along the hips' line (towards the left), x `forward` made
    perpendicular to y, z = x cross y. The regression's lateral term fixes the pelvis width PW
    from the hips' distance, its forward and up terms then the mid-ASIS from the mid-hip; the
    PSIS lie `depth_m` behind the mid-ASIS, `psis_width_m` apart, in the plane of the ASIS.
    """
    y = _unit(hip_l_m - hip_r_m)
    x = _unit(forward - (forward @ y) * y)
    z = np.cross(x, y)
    half_mm = 0.5 * np.linalg.norm(hip_l_m - hip_r_m) * 1e3
    pw_mm = (half_mm - 7.3) / 0.33
    pd_mm = depth_m * 1e3
    mid_hip = 0.5 * (hip_l_m + hip_r_m)
    origin = mid_hip - 1e-3 * ((-0.24 * pd_mm - 9.9) * x + (-0.30 * pw_mm - 10.9) * z)
    half_w = 0.5 * pw_mm * 1e-3
    back = origin - depth_m * x
    return {"LASI": origin + half_w * y, "RASI": origin - half_w * y,
            "LPSI": back + 0.5 * psis_width_m * y, "RPSI": back - 0.5 * psis_width_m * y}


def lab_placements(skeleton: Skeleton) -> tuple[LabPlacement, ...]:
    """Every lab marker on the ASF skeleton (the marker set's order)."""
    rest = forward_kinematics(skeleton, Motion.rest(skeleton, 1, RATE_HZ)).positions_m[0]
    root = rest[skeleton.index("root")]
    hips = {s: rest[skeleton.index(f"{s}femur")] - root for s in SIDES}
    out = [LabPlacement(name, "pelvis", "root", p)
           for name, p in harrington_pelvis_markers(hips["l"], hips["r"]).items()]
    for s in SIDES:
        up = s.upper()
        lat_sign = 1.0 if s == "l" else -1.0
        femur, tibia, foot = f"{s}femur", f"{s}tibia", f"{s}foot"
        for bone, segment, stem, (fraction, off) in (
                (femur, f"{s}_thigh", f"{up}TH", _THIGH_PLATE),
                (tibia, f"{s}_shank", f"{up}SH", _SHANK_PLATE)):
            end, down, lateral, forward = _limb_axes(skeleton, bone, s)
            centre = fraction * end + off * lateral
            for k, (a, b) in enumerate(_PLATE_LAYOUT_M, start=1):
                out.append(LabPlacement(f"{stem}{k}", segment, bone,
                                        centre + a * forward + b * down, plate=stem))
            width = KNEE_WIDTH_M if bone == femur else ANKLE_WIDTH_M
            names = (f"{up}LFC", f"{up}MFC") if bone == femur else (f"{up}LMA", f"{up}MMA")
            out.append(LabPlacement(names[0], segment, bone, end + 0.5 * width * lateral,
                                    static_only=True))
            out.append(LabPlacement(names[1], segment, bone, end - 0.5 * width * lateral,
                                    static_only=True))
        toe = skeleton.segment(f"{s}toes").offset_m  # the toe joint in the foot's frame
        medial = np.array([0.0, -lat_sign, 0.0])
        out.append(LabPlacement(f"{up}CAL", f"{s}_foot", foot, np.array([-0.055, 0.0, -0.045])))
        out.append(LabPlacement(f"{up}PM1", f"{s}_foot", foot,
                                0.85 * toe + 0.03 * medial + np.array([0.0, 0.0, 0.005])))
        out.append(LabPlacement(f"{up}TOE", f"{s}_foot", foot,
                                0.75 * toe + np.array([0.0, 0.0, 0.03])))
    for p in out:
        p.offset_m.setflags(write=False)
    return tuple(out)


def _marker_segments() -> dict[str, str]:
    """Marker -> Marionette segment, in `lab_placements`' order."""
    out = {name: "pelvis" for name in ("LASI", "RASI", "LPSI", "RPSI")}
    for s in SIDES:
        up = s.upper()
        for segment, stem, pair in ((f"{s}_thigh", "TH", ("LFC", "MFC")),
                                    (f"{s}_shank", "SH", ("LMA", "MMA"))):
            out.update({f"{up}{stem}{k}": segment for k in range(1, len(_PLATE_LAYOUT_M) + 1)})
            out.update({f"{up}{name}": segment for name in pair})
        out.update({f"{up}{name}": f"{s}_foot" for name in ("CAL", "PM1", "TOE")})
    return out


def lab_marker_set_doc() -> dict[str, Any]:
    """The lab marker set as a TOML-like document (for `MarkerSet.from_dict`)."""
    markers = _marker_segments()
    joints: dict[str, Any] = {}
    for s in SIDES:
        up = s.upper()
        joints[f"{s}_thigh"] = {"regression": "harrington2007"}
        joints[f"{s}_shank"] = {"midpoint": [f"{up}LFC", f"{up}MFC"]}
        joints[f"{s}_foot"] = {"midpoint": [f"{up}LMA", f"{up}MMA"]}
    return {"name": "gait_lab_planted", "markers": markers, "joints": joints}


def lab_marker_set() -> MarkerSet:
    """The lab marker set (`lab_marker_set_doc`)."""
    return MarkerSet.from_dict(lab_marker_set_doc(), "gait_lab_planted")


def lab_marker_set_toml() -> str:
    """The lab marker set as the text of a `.markers.toml` file."""
    doc = lab_marker_set_doc()
    lines = [f'name = "{doc["name"]}"', "", "[markers]"]
    lines += [f'{m} = "{seg}"' for m, seg in doc["markers"].items()]
    lines += ["", "[joints]"]
    for seg, rule in doc["joints"].items():
        if "regression" in rule:
            lines.append(f'{seg} = {{ regression = "{rule["regression"]}" }}')
        else:
            a, b = rule["midpoint"]
            lines.append(f'{seg} = {{ midpoint = ["{a}", "{b}"] }}')
    return "\n".join(lines) + "\n"


def standing_motion(skeleton: Skeleton, n_frames: int, rate_hz: float,
                    ankle_height_m: float) -> Motion:
    """The ASF rest pose with the legs hanging straight: each femur turned so that the knee is
    below the hip, each foot turned back so it is flat; facing +x, the ankles at
    `ankle_height_m`."""
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(skeleton.segments), 1))
    for s in SIDES:
        femur = f"{s}femur"
        knee = skeleton.segment(f"{s}tibia").offset_m
        turn = min_rotation(knee, np.array([0.0, 0.0, -1.0]))
        q[skeleton.index(femur)] = matrix_to_quat(turn)
        q[skeleton.index(f"{s}foot")] = matrix_to_quat(turn.T)
    rot = np.tile(q, (n_frames, 1, 1))
    motion = Motion(rate_hz, skeleton.segment_names, np.zeros((n_frames, 3)), rot)
    pos = forward_kinematics(skeleton, motion.frames(0, 1)).positions_m[0]
    ankle_z = np.mean([pos[skeleton.index(f"{s}foot"), 2] for s in SIDES])
    root = np.tile([0.0, 0.0, ankle_height_m - ankle_z], (n_frames, 1))
    return Motion(rate_hz, skeleton.segment_names, root, rot)


@dataclass(frozen=True)
class LabCase:
    """A lab-layout planted-truth walk and its static trial.

    Attributes:
        name: e.g. "lab cmu01[1860:2400] seed 0 (rigid plates)".
        trial: the walk's markers, the static-only ones left out (noise + wobble).
        static: the standing trial, every marker (noise only).
        marker_set: the lab set (`lab_marker_set`).
        placements: every marker's placement, the set's order.
        skeleton, motion: the truth (the ASF solve over the walk's frames).
        static_motion: the standing pose of the static trial (`standing_motion`).
        joint_centres_m: "l_hip", "l_knee", "l_ankle", "r_..." -> (T, 3) [m].
        knee_flexion_deg: "l", "r" -> (T,) the truth's 3D hip-knee-ankle angle [deg].
        wobble_m: (T, M, 3) the soft-tissue wobble on the walk's markers [m] (world axes).
    """

    name: str
    trial: MarkerTrial
    static: MarkerTrial
    marker_set: MarkerSet
    placements: tuple[LabPlacement, ...]
    skeleton: Skeleton
    motion: Motion
    static_motion: Motion
    joint_centres_m: Mapping[str, np.ndarray]
    knee_flexion_deg: Mapping[str, np.ndarray]
    wobble_m: np.ndarray


def _virtual(skeleton: Skeleton, motion: Motion, placements: tuple[LabPlacement, ...]
             ) -> tuple[np.ndarray, np.ndarray, Any]:
    poses = forward_kinematics(skeleton, motion)
    idx = [skeleton.index(p.bone) for p in placements]
    offsets = np.stack([p.offset_m for p in placements])
    rot = poses.rotations[:, idx]  # (T, M, 3, 3)
    return poses.positions_m[:, idx] + np.einsum("tmij,mj->tmi", rot, offsets), rot, poses


def _wobble(rng: np.random.Generator, rot: np.ndarray, placements: tuple[LabPlacement, ...],
            rate_hz: float, amplitude_m: float, rigid_plates: bool) -> np.ndarray:
    """(T, M, 3) world wobble: bone-fixed sines (see the module docstring), one draw per skin
    marker and, with `rigid_plates`, one per plate shared by its markers."""
    n_frames = rot.shape[0]
    t = np.arange(n_frames) / rate_hz
    draws: dict[str, np.ndarray] = {}
    local = np.zeros((n_frames, len(placements), 3))
    for m, p in enumerate(placements):
        key = p.plate if (rigid_plates and p.plate) else p.marker
        if key not in draws:
            basis, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            freq = rng.uniform(*_WOBBLE_HZ, size=3)
            phase = rng.uniform(0.0, 2.0 * np.pi, size=3)
            waves = np.sin(2.0 * np.pi * freq[None, :] * t[:, None] + phase[None, :])
            draws[key] = amplitude_m / np.sqrt(3.0) * waves @ basis.T
        local[:, m] = draws[key]
    return np.einsum("tmij,tmj->tmi", rot, local)


@lru_cache(maxsize=4)
def lab_case(start: int = WALK_FRAMES[0], stop: int = WALK_FRAMES[1], seed: int = 0, *,
             noise_m: float = 0.001, wobble_m: float = 0.005, plate_wobble: str = "rigid",
             data: Path = CMU_DATA) -> LabCase:
    """The lab-layout walk over frames [start, stop) of 01_01 and its static trial.

    Args:
        start, stop: the frame range of the solve.
        seed: seeds the noise and the wobble of both trials.
        noise_m: standard deviation of the white noise per coordinate [m].
        wobble_m: the largest soft-tissue displacement on the walk [m].
        plate_wobble: "rigid" (a plate's markers share one wobble) or "independent".
        data: the CMU folder.
    """
    if plate_wobble not in ("rigid", "independent"):
        raise ValueError(f"plate_wobble must be 'rigid' or 'independent'; got {plate_wobble!r}")
    model = subject_01(data)
    skeleton = model.skeleton
    if not 0 <= start < stop <= model.n_frames:
        raise ValueError(f"frames [{start}, {stop}) outside the solve's {model.n_frames}")
    motion = model.motion.frames(start, stop)
    placements = lab_placements(skeleton)
    marker_set = lab_marker_set()
    assert [(m.name, m.segment) for m in marker_set.markers] == \
        [(p.marker, p.segment) for p in placements]
    rng = np.random.default_rng(seed)

    virtual, rot, poses = _virtual(skeleton, motion, placements)
    wobble = _wobble(rng, rot, placements, motion.rate_hz, wobble_m, plate_wobble == "rigid")
    markers = virtual + wobble + rng.normal(scale=noise_m, size=virtual.shape)
    dynamic = [k for k, p in enumerate(placements) if not p.static_only]
    tag = f"cmu01[{start}:{stop}] seed {seed} ({plate_wobble} plates)"
    trial = MarkerTrial(tuple(placements[k].marker for k in dynamic), markers[:, dynamic],
                        motion.rate_hz, source=f"lab walk {tag}")

    centres: dict[str, np.ndarray] = {}
    for s in SIDES:
        for joint in LAB_JOINTS:
            bone, where = TRUTH_JOINTS[joint]
            assert where == "start"
            centres[f"{s}_{joint}"] = poses.positions_m[:, skeleton.index(bone.replace("{s}", s))]
    ankle_z = np.minimum(centres["l_ankle"][:, 2], centres["r_ankle"][:, 2])
    n_static = int(round(STATIC_S * RATE_HZ))
    standing = standing_motion(skeleton, n_static, RATE_HZ, float(np.median(ankle_z)))
    static_virtual, _, _ = _virtual(skeleton, standing, placements)
    static_markers = static_virtual + rng.normal(scale=noise_m, size=static_virtual.shape)
    static = MarkerTrial(marker_set.names, static_markers, RATE_HZ, source=f"lab static {tag}")

    flexion = {s: hip_knee_ankle_flexion_deg(centres[f"{s}_hip"], centres[f"{s}_knee"],
                                             centres[f"{s}_ankle"]) for s in SIDES}
    for arr in (wobble, *centres.values(), *flexion.values()):
        arr.setflags(write=False)
    return LabCase(f"lab {tag}", trial, static, marker_set, placements, skeleton, motion,
                   standing, centres, flexion, wobble)
