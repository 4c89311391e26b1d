"""Motions of a skeleton and their forward kinematics, vectorised over frames."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap._frozen import readonly_array
from mocap.errors import MotionError, format_choices
from mocap.rigid import quat_hinge_angle_rad
from mocap.skeleton import JointType, Skeleton
from mocap.units import quat_identity, quat_normalize, quat_to_matrix

__all__ = [
    "Motion",
    "SegmentPoses",
    "forward_kinematics",
    "hinge_angles_rad",
    "landmark_positions",
]

# A stored quaternion further than this from unit length is a bug upstream, not round-off.
_QUAT_NORM_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Motion:
    """A skeleton's motion: root position and every joint's rotation per frame.

    Attributes:
        rate_hz: frame rate [Hz].
        segment_names: the skeleton's segment names, in its order (checked against it in FK).
        root_position_m: (T, 3) world position of the root segment's joint [m].
        joint_rotations: (T, J, 4) wxyz unit quaternions; entry 0 is the root's world
            orientation, entry j > 0 the rotation of segment j relative to its parent's frame
            (identity = rest pose).
    """

    rate_hz: float
    segment_names: tuple[str, ...]
    root_position_m: np.ndarray
    joint_rotations: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(self.segment_names)
        object.__setattr__(self, "segment_names", names)
        if not np.isfinite(self.rate_hz) or self.rate_hz <= 0:
            raise MotionError(f"rate_hz must be > 0; got {self.rate_hz}")
        object.__setattr__(self, "rate_hz", float(self.rate_hz))
        try:
            root = readonly_array(self.root_position_m, (3,), "root_position_m")
            rot = np.array(self.joint_rotations, dtype=float)
        except ValueError as exc:
            raise MotionError(str(exc)) from None
        if root.ndim != 2:
            raise MotionError(f"root_position_m must be (T, 3); got {root.shape}")
        if rot.shape != (root.shape[0], len(names), 4):
            raise MotionError(
                f"joint_rotations must be (T={root.shape[0]}, J={len(names)}, 4); "
                f"got {rot.shape}")
        if not (np.all(np.isfinite(root)) and np.all(np.isfinite(rot))):
            raise MotionError("motion holds NaN or infinite values")
        norms = np.linalg.norm(rot, axis=-1)
        if rot.size and np.max(np.abs(norms - 1.0)) > _QUAT_NORM_TOLERANCE:
            worst = np.unravel_index(np.argmax(np.abs(norms - 1.0)), norms.shape)
            raise MotionError(
                f"joint_rotations must be unit quaternions; frame {worst[0]} segment "
                f"{names[worst[1]]!r} has norm {norms[worst]:.6f}")
        # Renormalise only what is off by more than round-off, so artifacts round-trip bit-exactly.
        off = np.abs(norms - 1.0) > 1e-12
        if np.any(off):
            rot[off] = quat_normalize(rot[off])
        rot.setflags(write=False)
        object.__setattr__(self, "root_position_m", root)
        object.__setattr__(self, "joint_rotations", rot)

    @property
    def n_frames(self) -> int:
        return int(self.root_position_m.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / self.rate_hz

    @classmethod
    def rest(cls, skeleton: Skeleton, n_frames: int, rate_hz: float) -> Motion:
        """The skeleton standing in its rest pose at its rest root position."""
        root = np.tile(skeleton.root.offset_m, (n_frames, 1))
        return cls(rate_hz, skeleton.segment_names, root,
                   quat_identity((n_frames, len(skeleton.segments))))

    def frames(self, start: int, stop: int) -> Motion:
        return Motion(self.rate_hz, self.segment_names, self.root_position_m[start:stop],
                      self.joint_rotations[start:stop])

    def check_skeleton(self, skeleton: Skeleton) -> None:
        """Raise MotionError unless this motion's segments are the skeleton's, in order."""
        if self.segment_names != skeleton.segment_names:
            missing = sorted(set(skeleton.segment_names) - set(self.segment_names))
            extra = sorted(set(self.segment_names) - set(skeleton.segment_names))
            raise MotionError(
                f"motion segments do not match skeleton {skeleton.name!r}: missing {missing}, "
                f"extra {extra}; the skeleton has: {format_choices(skeleton.segment_names)} "
                "(same order required)")


@dataclass(frozen=True)
class SegmentPoses:
    """World poses of every segment frame: positions (T, J, 3) [m], rotations (T, J, 3, 3)."""

    positions_m: np.ndarray
    rotations: np.ndarray


def forward_kinematics(skeleton: Skeleton, motion: Motion) -> SegmentPoses:
    """World pose of every segment's joint frame in every frame.

    R_w[j] = R_w[parent] R_j and p_w[j] = p_w[parent] + R_w[parent] offset_j; the root is placed
    at `motion.root_position_m` with orientation `joint_rotations[:, 0]`.
    """
    motion.check_skeleton(skeleton)
    parents = skeleton.parent_indices()
    offsets = skeleton.offsets_m()
    local = quat_to_matrix(motion.joint_rotations)  # (T, J, 3, 3)
    n_frames, n_joints = local.shape[:2]
    rotations = np.empty_like(local)
    positions = np.empty((n_frames, n_joints, 3))
    rotations[:, 0] = local[:, 0]
    positions[:, 0] = motion.root_position_m
    for j in range(1, n_joints):
        p = parents[j]
        rotations[:, j] = rotations[:, p] @ local[:, j]
        positions[:, j] = positions[:, p] + rotations[:, p] @ offsets[j]
    return SegmentPoses(positions, rotations)


def landmark_positions(skeleton: Skeleton, motion: Motion,
                       poses: SegmentPoses | None = None) -> np.ndarray:
    """(T, M) world positions [m] of the skeleton's landmarks, in `skeleton.landmarks` order."""
    poses = forward_kinematics(skeleton, motion) if poses is None else poses
    if not skeleton.landmarks:
        return np.zeros((motion.n_frames, 0, 3))
    seg = np.array([skeleton.index(lm.segment) for lm in skeleton.landmarks])
    offsets = np.stack([lm.offset_m for lm in skeleton.landmarks])  # (M, 3)
    return poses.positions_m[:, seg] + np.einsum("tmij,mj->tmi", poses.rotations[:, seg], offsets)


def hinge_angles_rad(skeleton: Skeleton, motion: Motion) -> dict[str, np.ndarray]:
    """Signed rotation angle about the hinge axis for every hinge segment, (T,) each [rad]."""
    out: dict[str, np.ndarray] = {}
    for j, seg in enumerate(skeleton.segments):
        if seg.joint is JointType.HINGE:
            out[seg.name] = quat_hinge_angle_rad(motion.joint_rotations[:, j], seg.axis)
    return out


