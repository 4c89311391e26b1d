"""A rest pose far from the template's turned onto the template's bone directions.

The actor's rest pose (every joint rotation identity) is whatever the skeleton fit started
from: a capture's markers the template does not know start where a reference frame of the
trial puts them (`_unknown`). For a subject standing there that is a standing rest pose; for one
who rolls on the floor or never straightens an arm the rest pose keeps that frame's bent limbs
(an arm folded across the chest, a shank under the thigh), and what reads the rest pose
(`mocap.contacts.feet`: the lowest leaves at rest are the feet; a character built from the
actor; the rest-pose servos of the physics) is misled.

Here every segment with markers of its own whose bone at rest points more than
`MAX_DEVIATION_RAD` away from the template's bone of the same segment has its frame turned
(`_gauge.turn_frames`, the smallest rotation) so that its bone lies along the template's: a
gauge change, every joint and landmark stays where it is on every frame. Standing captures stay
under the bound (the largest measured on segments with markers: 20 deg on CMU 01_01, 15 on
85_02, 17 on the gait-lab captures), so their skeletons are left as fitted; markerless segments
(lumbar, neck: up to 49 deg on HDM05 mm) are left to the fit. c3d.org's Walk1 with its drafted
set had its left thigh 37 deg off at rest, its knee across the midline (a thigh frame fitted
onto a marker layout the template does not have): the run stopped in retarget.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from estimate._gauge import turn_frames
from mocap.motion import Motion
from mocap.rigid import min_rotation
from mocap.skeleton import Skeleton

__all__ = ["MAX_DEVIATION_RAD", "stand_rest_pose", "straighten_rest_pose"]

log = logging.getLogger(__name__)

# A bone this far from the template's at rest is a reference frame's bent limb or a frame
# fitted onto another layout, not anatomy (a thigh's valgus is 5-10 deg).
MAX_DEVIATION_RAD = np.deg2rad(30.0)


def straighten_rest_pose(skeleton: Skeleton, motion: Motion, template: Skeleton,
                         max_deviation_rad: float = MAX_DEVIATION_RAD, marked_only: bool = True
                         ) -> tuple[Skeleton, Motion, dict[str, Any]]:
    """Turn the frames of segments with markers whose rest bone is far from the template's
    onto it.

    Args:
        max_deviation_rad: segments whose bone is further than this from the template's are
            turned (0: the whole rest pose onto the template's).
        marked_only: only segments with markers of their own.

    Returns:
        (the skeleton, the motion, {segment: the bone's angle from the template's before
        [deg]} for every segment turned; empty when none was).
    """
    turns: dict[str, np.ndarray] = {}
    report: dict[str, Any] = {}
    marked = {lm.segment for lm in skeleton.landmarks}
    for seg in skeleton.segments[1:]:
        if seg.name not in template.segment_names or (marked_only and seg.name not in marked):
            continue
        bone = np.asarray(seg.end_m, dtype=float)
        want = np.asarray(template.segment(seg.name).end_m, dtype=float)
        if np.linalg.norm(bone) < 1e-9 or np.linalg.norm(want) < 1e-9:
            continue
        cos = float(bone @ want / (np.linalg.norm(bone) * np.linalg.norm(want)))
        angle = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        if angle > max_deviation_rad and angle > 1e-9:
            # New axes in the old frame: the template's bone direction maps onto the bone.
            turns[seg.name] = min_rotation(want, bone)
            report[seg.name] = float(np.rad2deg(angle))
    if not turns:
        return skeleton, motion, report
    new_skeleton, new_motion = turn_frames(skeleton, motion, turns)
    return new_skeleton, new_motion, report


def stand_rest_pose(skeleton: Skeleton, motion: Motion, template: Skeleton
                    ) -> tuple[Skeleton, Motion, dict[str, Any]]:
    """`straighten_rest_pose`, and where its rest pose still does not stand on its feet (the
    lowest leaf on a side is not on the ground: a leg bent at rest, a hand below a foot, which
    retarget and simulate cannot read feet from), every segment turned onto the template's
    bone directions. Standing captures pass the first test unchanged."""
    from mocap.contacts import feet
    from mocap.errors import SkeletonError

    skeleton, motion, report = straighten_rest_pose(skeleton, motion, template)
    try:
        feet(skeleton)
    except SkeletonError:
        skeleton, motion, more = straighten_rest_pose(skeleton, motion, template, 0.0,
                                                      marked_only=False)
        report = {**report, **more}
        try:
            feet(skeleton)
        except SkeletonError as exc:
            # Straight bones cannot help uneven legs (a hip fitted high, a short shank: markers
            # fitted onto segments they do not move with); retarget refuses it, naming them.
            log.warning("the actor's rest pose does not stand even with every bone along the "
                        "template's: %s; retarget will refuse it (check the marker set with "
                        "`marionette markers check SET TRIAL`)", exc)
    return skeleton, motion, report
