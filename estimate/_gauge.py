"""A change of segment frames (a gauge): every world pose stays, the numbers describing it move.

How a segment's frame is turned relative to its bone is a convention the data cannot see (a
marker layout fixes the frame to the markers, not to the anatomy). `turn_frames` re-expresses a
skeleton and its motion in turned frames: offsets, bone ends, hinge axes, capsules and
landmarks in the new axes, and the local joint rotations such that forward kinematics gives the
same joints and landmarks on every frame (to round-off). Used to turn thigh and shank frames
onto the knee's flexion axis (`_twist`) and a rest pose far from the template's onto its bone
directions (`_rest_pose`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np

from mocap.motion import Motion
from mocap.skeleton import Skeleton
from mocap.units import matrix_to_quat, quat_to_matrix

__all__ = ["turn_frames"]


def turn_frames(skeleton: Skeleton, motion: Motion, turns: Mapping[str, np.ndarray]
                ) -> tuple[Skeleton, Motion]:
    """A change of segment frames (a gauge): segment `name`'s new frame has the axes
    `turns[name]` (3x3, columns: the new axes in the old frame). Offsets, bone ends, hinge axes,
    capsules and landmarks are re-expressed and the local rotations become
    ``turns[parent]^T R turns[name]``, so every world pose stays as it was.
    """
    eye = np.eye(3)
    segments = []
    for seg in skeleton.segments:
        rot = turns.get(seg.name, eye)
        parent_rot = turns.get(seg.parent, eye) if seg.parent else eye
        segments.append(replace(
            seg,
            offset_m=parent_rot.T @ np.asarray(seg.offset_m),
            end_m=rot.T @ np.asarray(seg.end_m),
            axis=rot.T @ np.asarray(seg.axis),
            capsule_m=None if seg.capsule_m is None else np.asarray(seg.capsule_m) @ rot))
    landmarks = [replace(lm, offset_m=turns.get(lm.segment, eye).T @ np.asarray(lm.offset_m))
                 for lm in skeleton.landmarks]
    new_skeleton = skeleton.with_segments(segments).with_landmarks(landmarks)
    local = quat_to_matrix(motion.joint_rotations)
    out = np.array(motion.joint_rotations)
    for j, seg in enumerate(skeleton.segments):
        own = turns.get(seg.name)
        above = turns.get(seg.parent) if seg.parent else None
        if own is None and above is None:
            continue
        r = local[:, j]
        if above is not None:
            r = above.T @ r
        if own is not None:
            r = r @ own
        out[:, j] = matrix_to_quat(r)
    return new_skeleton, Motion(motion.rate_hz, motion.segment_names, motion.root_position_m,
                                out)
