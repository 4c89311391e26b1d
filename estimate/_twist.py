"""The thigh's and shank's twist about their long axes, set by the knee's own flexion axis.

A segment with markers on one side (a thigh's wand and lateral knee marker, a shank's shin and
ankle markers) has its frame fixed to the markers, but how that frame is turned about the bone
at rest is a convention: the fit keeps the template's idea of where the markers sit round the
bone. Where a capture's markers sit elsewhere round it (CMU's thigh and shin markers do), the
rest frames of thigh and shank are turned against each other and the knee reads tens of degrees
of internal rotation while standing straight, and the servos of the physical mapping pull
toward that twisted rest.

Here each knee's flexion axis is found from the motion (SARA: the axis fixed in both thigh and
shank over the trial), and the thigh and the shank frames are each turned about their own bone
so that their lateral axis (Y) lies along that axis, as the anatomical (ISB) frames do with the
femoral epicondyles. Only a gauge changes: every landmark, joint and bone stays where it is in
the world on every frame (the bones are along the turning axis, so no joint offset moves), the
landmark offsets and the local joint rotations are re-expressed. Knee and hip rotation and the
knee's ab/adduction then read as a joint coordinate system does.

A knee that does not bend enough over the trial, or whose motion has no single axis, keeps the
frames as fitted, with the reason in the report.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from estimate._gauge import turn_frames
from estimate._joint_centres import sara_axis
from mocap.motion import Motion
from mocap.skeleton import JointType, Skeleton
from mocap.units import quat_to_matrix

__all__ = ["KNEES", "align_knee_twist", "turn_frames"]

# (thigh, shank) of each knee, by the template's names.
KNEES = (("l_thigh", "l_shank"), ("r_thigh", "r_shank"))
# The knee must flex over at least this range [rad] (5-95 % of the trial) for its axis...
MIN_FLEXION_RANGE_RAD = np.deg2rad(10.0)
# ...and its motion must be a hinge's to this SARA quality (ratio of the two smallest singular
# values; a clean hinge reads below 0.1, a ball joint that turns every way near 1).
MAX_SARA_RATIO = 0.5
# The axis must stand at least this far from the bone [rad] to define a turn about it.
MIN_AXIS_TO_BONE_RAD = np.deg2rad(45.0)


def _turn_about(u: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, float]:
    """The rotation about the unit bone direction `u` that takes the frame's Y axis (projected
    across the bone) onto `axis` (projected alike), and its angle [rad]."""
    y = np.array([0.0, 1.0, 0.0])
    y_p = y - (y @ u) * u
    a_p = axis - (axis @ u) * u
    y_p /= np.linalg.norm(y_p)
    a_p /= np.linalg.norm(a_p)
    angle = float(np.arctan2(np.cross(y_p, a_p) @ u, y_p @ a_p))
    k = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    rot = np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
    return rot, angle


def _knee_turns(skeleton: Skeleton, local: np.ndarray
                ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
    """Per segment to turn, its rotation (columns: the new axes in the old frame); per knee,
    the report entry."""
    turns: dict[str, np.ndarray] = {}
    report: dict[str, dict[str, Any]] = {}
    names = skeleton.segment_names
    for thigh, shank in KNEES:
        if thigh not in names or shank not in names:
            continue
        seg_t, seg_s = skeleton.segment(thigh), skeleton.segment(shank)
        entry: dict[str, Any] = {"thigh": thigh, "shank": shank, "applied": False}
        report[shank] = entry
        if seg_s.parent != thigh or JointType.HINGE in (seg_t.joint, seg_s.joint):
            entry["reason"] = "the knee is not a ball joint between thigh and shank"
            continue
        rel = local[:, names.index(shank)]  # shank relative to thigh
        ok = np.isfinite(rel).all(axis=(1, 2))
        if ok.sum() < 10:
            entry["reason"] = "too few frames"
            continue
        a_thigh, a_shank, ratio = sara_axis(np.tile(np.eye(3), (int(ok.sum()), 1, 1)),
                                            rel[ok], np.ones(int(ok.sum()), dtype=bool))
        # Both axes point to the body's left (+Y), whichever side.
        a_thigh, a_shank = a_thigh * np.sign(a_thigh[1] or 1.0), a_shank * np.sign(
            a_shank[1] or 1.0)
        # The knee's bend on each frame: the angle of its rotation (flexion dominates).
        cos = np.clip((np.trace(rel[ok], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        bend = np.arccos(cos)
        lo, hi = np.percentile(bend, [5, 95])
        entry.update(sara_ratio=ratio, flexion_range_deg=float(np.rad2deg(hi - lo)),
                     axis_in_thigh=a_thigh.tolist(), axis_in_shank=a_shank.tolist())
        if hi - lo < MIN_FLEXION_RANGE_RAD:
            entry["reason"] = (f"the knee flexes over {np.rad2deg(hi - lo):.0f} deg only "
                               f"(needs {np.rad2deg(MIN_FLEXION_RANGE_RAD):.0f})")
            continue
        if ratio > MAX_SARA_RATIO:
            entry["reason"] = f"no single flexion axis (SARA ratio {ratio:.2f} > {MAX_SARA_RATIO})"
            continue
        rots = {}
        for seg, axis in ((seg_t, a_thigh), (seg_s, a_shank)):
            bone = np.asarray(seg.end_m, dtype=float)
            u = bone / np.linalg.norm(bone)
            if np.arccos(min(abs(float(axis @ u)), 1.0)) < MIN_AXIS_TO_BONE_RAD:
                break
            rots[seg.name] = _turn_about(u, axis)
        if len(rots) < 2:
            entry["reason"] = "the flexion axis lies too close to the bone"
            continue
        for name, (rot, angle) in rots.items():
            turns[name] = rot
            # Right-handed about the bone pointing distally.
            entry[f"{'thigh' if name == thigh else 'shank'}_turn_deg"] = float(np.rad2deg(angle))
        entry["applied"] = True
    return turns, report


def align_knee_twist(skeleton: Skeleton, motion: Motion, axis_motion: Motion | None = None
                     ) -> tuple[Skeleton, Motion, dict[str, dict[str, Any]]]:
    """Turn each thigh and shank frame about its bone so that its Y axis is the knee's
    flexion axis (module docstring). World poses of every landmark and joint are unchanged.

    Args:
        skeleton, motion: the fitted actor and its motion.
        axis_motion: the poses the axes are found from (the skeleton fit's frames, so that
            `run` and `calibrate` agree); None for `motion` itself.

    Returns:
        (the skeleton, the motion, per knee (keyed by the shank) what was found and done).
    """
    source = motion if axis_motion is None else axis_motion
    turns, report = _knee_turns(skeleton, quat_to_matrix(source.joint_rotations))
    if not turns:
        return skeleton, motion, report
    return (*turn_frames(skeleton, motion, turns), report)
