"""Marionette's shared vocabulary: marker trials, marker sets, skeletons, motions, units, errors.

This package imports no stage. File formats live in `mocap.io`. Shared geometry: rigid-body
maths in `mocap.rigid`, feet, soles and foot contacts in `mocap.contacts`, the MuJoCo model of
a skeleton and qpos <-> Motion in `mocap.mjspec` (not imported here: it needs mujoco).
"""

from mocap.contacts import Foot, detect_feet_and_floor, feet
from mocap.errors import (
    CacheError,
    ConfigError,
    EstimateError,
    FileFormatError,
    MarionetteError,
    MarkerSetError,
    MotionError,
    PipelineError,
    RetargetError,
    SimulateError,
    SkeletonError,
    TrialError,
)
from mocap.markers import (
    MarkerSet,
    MarkerSpec,
    MarkerTrial,
    builtin_marker_set_names,
    load_marker_set,
)
from mocap.motion import (
    Motion,
    SegmentPoses,
    forward_kinematics,
    hinge_angles_rad,
    landmark_positions,
)
from mocap.report import Figure
from mocap.rigid import hinge_angle_rad, kabsch, min_rotation, so3_exp, so3_log
from mocap.skeleton import JointType, Landmark, Segment, Skeleton, human_template

__all__ = [
    "CacheError",
    "ConfigError",
    "EstimateError",
    "FileFormatError",
    "Figure",
    "Foot",
    "JointType",
    "Landmark",
    "MarionetteError",
    "MarkerSet",
    "MarkerSetError",
    "MarkerSpec",
    "MarkerTrial",
    "Motion",
    "MotionError",
    "PipelineError",
    "RetargetError",
    "Segment",
    "SegmentPoses",
    "SimulateError",
    "Skeleton",
    "SkeletonError",
    "TrialError",
    "builtin_marker_set_names",
    "detect_feet_and_floor",
    "feet",
    "forward_kinematics",
    "hinge_angle_rad",
    "hinge_angles_rad",
    "human_template",
    "kabsch",
    "landmark_positions",
    "load_marker_set",
    "min_rotation",
    "so3_exp",
    "so3_log",
]
