"""Marionette's shared vocabulary: marker trials, marker sets, skeletons, motions, units, errors.

This package imports no stage. File formats live in `mocap.io`.
"""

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
from mocap.skeleton import JointType, Landmark, Segment, Skeleton, human_template

__all__ = [
    "CacheError",
    "ConfigError",
    "EstimateError",
    "FileFormatError",
    "Figure",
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
    "forward_kinematics",
    "hinge_angles_rad",
    "human_template",
    "landmark_positions",
    "load_marker_set",
]
