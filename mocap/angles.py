"""Joint angles in degrees, the figures gait-lab users read: hip, knee, ankle, pelvis, trunk.

Frames. Every Marionette segment frame is parallel to the world at rest (all joint rotations
identity): X anterior (the body faces +X), Y to the body's left, Z up (for the leg segments,
the long axis, pointing proximally). The built-in template stands with straight legs and the
feet forward, so its rest pose reads 0 deg for every angle here.

Sequence (ISB; Grood & Suntay 1983). A joint's angles decompose the rotation of the distal
segment relative to the proximal one, ``R = R_proximal^T R_distal`` (world rotations), as the
intrinsic Cardan sequence Y-X'-Z'':

    R = Ry(a) @ Rx(b) @ Rz(c)

1. ``a`` about the proximal segment's lateral axis (Y): flexion/extension, tilt;
2. ``b`` about the floating axis (X', anterior, perpendicular to the proximal Y and the distal
   Z): ab/adduction, inversion/eversion, obliquity, lateral flexion;
3. ``c`` about the distal segment's long axis (Z''): internal/external rotation.

Because Marionette's frames have Y lateral and Z along the long axis, this is exactly the joint
coordinate system of Grood & Suntay (e1 = proximal Y, e3 = distal Z, e2 = e3 x e1). Ranges:
a and c in (-180, 180], b in [-90, 90] (gimbal lock at b = +-90 deg, far outside human range).

Signs (Plug-in Gait): left and right have the same anatomical meaning, so the second and third
angles are mirrored (negated) on the left side, whose lateral direction is +Y:

==================================  ===================================  ==============
column                              positive means                       from the Cardan
==================================  ===================================  ==============
``{s}_hip_flexion``                 thigh forward (flexion)              -a
``{s}_hip_adduction``               knee towards the midline             -b left, +b right
``{s}_hip_internal_rotation``       knee/toes turned medially            -c left, +c right
``{s}_knee_flexion``                knee bent (foot moves backward)      +a
``{s}_knee_adduction``              varus (shank towards the midline)    -b left, +b right
``{s}_knee_internal_rotation``      shank turned medially                -c left, +c right
``{s}_ankle_dorsiflexion``          toes up                              -a
``{s}_ankle_inversion``             sole turned towards the midline      -b left, +b right
``{s}_ankle_internal_rotation``     toes turned medially (adduction)     -c left, +c right
``pelvis_tilt``                     anterior tilt (front down)           +a
``pelvis_obliquity``                left side up                         +b
``pelvis_rotation``                 left side forward                    -c
``trunk_flexion``                   thorax leaning forward               +a
``trunk_lateral_flexion``           left side up (bending to the right)  +b
``trunk_rotation``                  left shoulder forward                -c
==================================  ===================================  ==============

with ``{s}`` = ``l`` or ``r``. Hip: thigh relative to pelvis; knee: shank relative to thigh;
ankle: foot relative to shank. ``pelvis_*``: the pelvis relative to the lab (the world axes;
no progression frame); ``trunk_*``: the thorax relative to the pelvis (through the lumbar
segment, if any); ``trunk_lab_*`` (same three words): the thorax relative to the lab. The
midline angles read like Plug-in Gait's left-side angles (LPelvisAngles); the right side's
reading negates the obliquity/lateral flexion and the rotation.

Checked against Plug-in Gait (tests/test_angles.py): its own segment frames of the shared gait
captures give its stored hip, knee and pelvis angles (LHipAngles, RKneeAngles, LPelvisAngles,
...) to 0.1 deg RMS, both sides. The ankle follows ISB instead (rotation about the foot's
vertical axis last): its dorsiflexion is 0.1-1.3 deg RMS from Plug-in Gait's on five of the six
feet (11 deg on one), its other two angles are not Plug-in Gait's (whose foot frame and
offsets differ).

Segments are found by name (`pelvis`, `thorax`, `l_thigh`, `l_shank`, `l_foot`, `r_*`, as in
`mocap.skeleton.human_template`); a joint whose segments a skeleton lacks gives NaN columns.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from mocap.errors import MotionError, format_choices
from mocap.motion import Motion, forward_kinematics
from mocap.skeleton import Skeleton

__all__ = [
    "ANGLE_NAMES",
    "JOINT_DEFINITIONS",
    "JointAngles",
    "JointDefinition",
    "cardan_yxz_rad",
    "joint_angles_deg",
    "joint_angles_from_rotations_deg",
]


@dataclass(frozen=True)
class JointDefinition:
    """One joint's three angle columns.

    Attributes:
        prefix: column prefix (`l_hip`, `pelvis`, ...).
        proximal: the reference segment's name; None for the lab (world).
        distal: the moving segment's name.
        words: the three angle names, in Cardan order (about Y, then X', then Z'').
        signs: the sign applied to each Cardan angle (+1 or -1), see the module docstring.
    """

    prefix: str
    proximal: str | None
    distal: str
    words: tuple[str, str, str]
    signs: tuple[int, int, int]

    @property
    def names(self) -> tuple[str, str, str]:
        return (f"{self.prefix}_{self.words[0]}", f"{self.prefix}_{self.words[1]}",
                f"{self.prefix}_{self.words[2]}")


_LEG = ("flexion", "adduction", "internal_rotation")
_ANKLE = ("dorsiflexion", "inversion", "internal_rotation")
_TRUNK = ("flexion", "lateral_flexion", "rotation")


def _sided(side: str) -> tuple[JointDefinition, ...]:
    # The left side's lateral direction is +Y: its second and third angles are negated.
    m = -1 if side == "l" else 1
    return (
        JointDefinition(f"{side}_hip", "pelvis", f"{side}_thigh", _LEG, (-1, m, m)),
        JointDefinition(f"{side}_knee", f"{side}_thigh", f"{side}_shank", _LEG, (1, m, m)),
        JointDefinition(f"{side}_ankle", f"{side}_shank", f"{side}_foot", _ANKLE, (-1, m, m)),
    )


JOINT_DEFINITIONS: tuple[JointDefinition, ...] = (
    JointDefinition("pelvis", None, "pelvis", ("tilt", "obliquity", "rotation"), (1, 1, -1)),
    *_sided("l"),
    *_sided("r"),
    JointDefinition("trunk", "pelvis", "thorax", _TRUNK, (1, 1, -1)),
    JointDefinition("trunk_lab", None, "thorax", _TRUNK, (1, 1, -1)),
)
ANGLE_NAMES: tuple[str, ...] = tuple(n for d in JOINT_DEFINITIONS for n in d.names)


@dataclass(frozen=True)
class JointAngles:
    """Joint angles per frame.

    Attributes:
        names: the column names (`ANGLE_NAMES` for `joint_angles_deg`).
        degrees: (T, K) read-only angles [deg], one column per name; NaN where the skeleton
            lacks the joint's segments.
    """

    names: tuple[str, ...]
    degrees: np.ndarray

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        if len(set(names)) != len(names):
            dupes = sorted({n for n in names if names.count(n) > 1})
            raise MotionError(f"joint angle names must be unique; repeated: {dupes}")
        values = np.array(self.degrees, dtype=float, copy=True)
        if values.ndim != 2 or values.shape[1] != len(names):
            raise MotionError(f"degrees must be (T, {len(names)}) for {len(names)} names; "
                              f"got {values.shape}")
        values.setflags(write=False)
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "degrees", values)

    @property
    def n_frames(self) -> int:
        return int(self.degrees.shape[0])

    def column(self, name: str) -> np.ndarray:
        """(T,) read-only angles of one column [deg]; MotionError lists the names if unknown."""
        try:
            k = self.names.index(name)
        except ValueError:
            raise MotionError(f"no joint angle {name!r}; angles: "
                              f"{format_choices(self.names)}") from None
        return self.degrees[:, k]


def cardan_yxz_rad(rotations: npt.ArrayLike) -> np.ndarray:
    """Intrinsic Y-X'-Z'' Cardan angles (a, b, c) with R = Ry(a) @ Rx(b) @ Rz(c).

    The same decomposition as `mocap.units.matrix_to_euler(R, "yxz")`, written out so that it
    is vectorised without warnings and keeps NaN input as NaN output.

    Args:
        rotations: (..., 3, 3) rotation matrices.

    Returns:
        (..., 3) angles [rad]: a, c in (-pi, pi], b in [-pi/2, pi/2].
    """
    r = np.asarray(rotations, dtype=float)
    # R[0,2] = sin a cos b, R[2,2] = cos a cos b, R[1,2] = -sin b,
    # R[1,0] = cos b sin c, R[1,1] = cos b cos c.
    a = np.arctan2(r[..., 0, 2], r[..., 2, 2])
    b = np.arctan2(-r[..., 1, 2], np.hypot(r[..., 1, 0], r[..., 1, 1]))
    c = np.arctan2(r[..., 1, 0], r[..., 1, 1])
    return np.stack([a, b, c], axis=-1)


def joint_angles_from_rotations_deg(world_rotations: Mapping[str, npt.ArrayLike],
                                    n_frames: int) -> JointAngles:
    """Joint angles from each segment's world rotation (frames as in the module docstring).

    Args:
        world_rotations: segment name -> (T, 3, 3) rotation of that segment's frame in the
            world; names not listed give NaN columns for the joints that need them.
        n_frames: T (needed when no segment is given).

    Returns:
        The angles, columns `ANGLE_NAMES` [deg].
    """
    out = np.full((n_frames, len(ANGLE_NAMES)), np.nan)
    rotations = {k: np.asarray(v, dtype=float) for k, v in world_rotations.items()}
    for name, r in rotations.items():
        if r.shape != (n_frames, 3, 3):
            raise MotionError(f"world rotation of {name!r} must be ({n_frames}, 3, 3); "
                              f"got {r.shape}")
    for k, joint in enumerate(JOINT_DEFINITIONS):
        if joint.distal not in rotations or (
                joint.proximal is not None and joint.proximal not in rotations):
            continue
        distal = rotations[joint.distal]
        relative = distal if joint.proximal is None else (
            np.swapaxes(rotations[joint.proximal], -1, -2) @ distal)
        cardan = np.degrees(cardan_yxz_rad(relative))
        out[:, 3 * k:3 * k + 3] = cardan * np.array(joint.signs, dtype=float)
    return JointAngles(ANGLE_NAMES, out)


def joint_angles_deg(skeleton: Skeleton, motion: Motion) -> JointAngles:
    """Hip, knee, ankle, pelvis and trunk angles of a motion, per frame [deg].

    Args:
        skeleton: the skeleton (segment frames parallel to the world at rest, as every
            Marionette skeleton); segments are found by name, missing ones give NaN columns.
        motion: its motion (segments in the skeleton's order).

    Returns:
        The angles, columns `ANGLE_NAMES`; sequence and signs in the module docstring.

    Raises:
        MotionError: the motion's segments are not the skeleton's.
    """
    poses = forward_kinematics(skeleton, motion)
    wanted = {d.distal for d in JOINT_DEFINITIONS} | {
        d.proximal for d in JOINT_DEFINITIONS if d.proximal is not None}
    names = skeleton.segment_names
    world = {n: poses.rotations[:, names.index(n)] for n in wanted if n in names}
    return joint_angles_from_rotations_deg(world, motion.n_frames)
