"""Marionette's shared vocabulary: marker trials, marker sets, skeletons, motions, units, errors.

This package imports no stage. File formats live in `mocap.io`.
"""

from mocap.errors import CacheError
from mocap.errors import ConfigError
from mocap.errors import EstimateError
from mocap.errors import FileFormatError
from mocap.errors import MarionetteError
from mocap.errors import MarkerSetError
from mocap.errors import MotionError
from mocap.errors import PipelineError
from mocap.errors import RetargetError
from mocap.errors import SimulateError
from mocap.errors import SkeletonError
from mocap.errors import TrialError
from mocap.markers import MarkerSet
from mocap.markers import MarkerSpec
from mocap.markers import MarkerTrial
from mocap.markers import builtin_marker_set_names
from mocap.markers import load_marker_set
from mocap.motion import Motion
from mocap.motion import SegmentPoses
from mocap.motion import forward_kinematics
from mocap.motion import hinge_angles_rad
from mocap.motion import landmark_positions
from mocap.skeleton import JointType
from mocap.skeleton import Landmark
from mocap.skeleton import Segment
from mocap.skeleton import Skeleton
from mocap.skeleton import human_template

__all__ = [
    "CacheError",
    "ConfigError",
    "EstimateError",
    "FileFormatError",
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
]
