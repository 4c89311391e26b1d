"""Rotation helpers and rigid frames from point clouds, for the estimate modules.

They live in `mocap.rigid` (shared by every stage); this module re-exports them so that the
estimate modules keep importing them from here.
"""

from __future__ import annotations

from mocap.rigid import (
    hinge_angle_rad,
    kabsch,
    min_rotation,
    rotation_power,
    skew,
    so3_exp,
    so3_log,
)

__all__ = [
    "hinge_angle_rad",
    "kabsch",
    "min_rotation",
    "rotation_power",
    "skew",
    "so3_exp",
    "so3_log",
]
