"""The MuJoCo model of a Skeleton, built with `mujoco.MjSpec`, and MuJoCo `qpos` <-> Motion.

The one builder of a skeleton's model (`skeleton_to_mjspec`): the simulate stage adds its
servos, contacts and marker springs to it, and `mocap.io.mjcf` writes it as MJCF. Names:

- one body per segment, named after it (`body_name(segment) == segment`), nested as the tree;
- one joint per segment, named after it too (`joint_name(segment) == segment`; MuJoCo keeps
  bodies and joints in separate namespaces);
- one capsule geom per segment carrying its mass, named `<segment>_shape` (`geom_name`); a
  sphere where the capsule has no length;
- one site per landmark, named after its marker (`site_name(marker) == marker`);
- an optional floor plane geom named `floor` (`FLOOR_GEOM_NAME`).

Frames: each body frame is the segment frame. Its `pos` is the segment's `offset_m` in the
parent body frame (the root body's is its rest position) and its `quat` is identity, so at
`qpos0` the model stands in the skeleton's rest pose. MuJoCo's joint quaternions then are our
`Motion.joint_rotations` (wxyz, relative to the parent), and a hinge angle is the rotation
about `Segment.axis`.

MuJoCo orders `qpos` by the compiled body tree (depth first), not by our segment order, so the
`qpos` conversions look every joint up by name in a compiled model (`model.jnt_qposadr`).
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from mocap.errors import ConfigError, MotionError, SkeletonError, format_choices
from mocap.motion import Motion
from mocap.rigid import quat_hinge_angle_rad
from mocap.skeleton import JointType, Segment, Skeleton
from mocap.units import axis_angle_to_quat, quat_normalize

__all__ = [
    "DEFAULT_DENSITY_KG_PER_M3",
    "DEFAULT_SITE_RADIUS_M",
    "FLOOR_GEOM_NAME",
    "body_name",
    "compile_spec",
    "geom_name",
    "joint_name",
    "motion_from_qpos",
    "qpos_addresses",
    "qpos_from_motion",
    "site_name",
    "skeleton_to_mjspec",
]

FLOOR_GEOM_NAME = "floor"
DEFAULT_DENSITY_KG_PER_M3 = 1000.0  # water, MuJoCo's default; used for segments without mass
DEFAULT_SITE_RADIUS_M = 0.01

# A capsule shorter than this [m] is a sphere (MuJoCo cannot orient a zero-length capsule
# from `fromto`).
_MIN_CAPSULE_LENGTH_M = 1e-6
# How far a compiled model's frames may sit from the skeleton's and still be "the same model":
# loose enough for the 6-digit rounding of an XML round trip, far below anything visible.
_MODEL_POS_ATOL_M = 1e-5
_MODEL_DIR_ATOL = 1e-5
# A qpos quaternion shorter than this is not a rotation (MuJoCo would silently use identity).
_MIN_QUAT_NORM = 1e-9

_MJ_JOINT = {
    JointType.FREE: mujoco.mjtJoint.mjJNT_FREE,
    JointType.BALL: mujoco.mjtJoint.mjJNT_BALL,
    JointType.HINGE: mujoco.mjtJoint.mjJNT_HINGE,
}
_QPOS_WIDTH = {JointType.FREE: 7, JointType.BALL: 4, JointType.HINGE: 1}


# --- names ------------------------------------------------------------------------------------

def body_name(segment: str) -> str:
    """Name of the MuJoCo body of a segment (the segment's own name)."""
    return segment


def joint_name(segment: str) -> str:
    """Name of the MuJoCo joint of a segment (the segment's own name)."""
    return segment


def geom_name(segment: str) -> str:
    """Name of the capsule (or sphere) geom of a segment: `<segment>_shape`."""
    return f"{segment}_shape"


def site_name(marker: str) -> str:
    """Name of the MuJoCo site of a landmark (the marker's own name)."""
    return marker


# --- the spec ---------------------------------------------------------------------------------

def _positive(value: float, what: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ConfigError(f"{what} must be a finite number > 0; got {value}")
    return value


def _add_joint(body: Any, seg: Segment, skeleton: Skeleton, joint_limits: bool) -> None:
    where = f"skeleton {skeleton.name!r} segment {seg.name!r}"
    if seg.joint is JointType.FREE:
        if seg.range_rad is not None:
            raise SkeletonError(
                f"{where}: a free (root) joint cannot have range_rad; got {seg.range_rad}; "
                "set it to None")
        body.add_freejoint(name=joint_name(seg.name))
        return
    if seg.joint is JointType.BALL:
        if seg.range_rad is not None and seg.range_rad[0] != 0.0:
            raise SkeletonError(
                f"{where}: a ball joint's range_rad is (0, max swing-twist angle); got "
                f"{seg.range_rad}; MuJoCo requires the lower bound to be 0")
        joint = body.add_joint(name=joint_name(seg.name), type=mujoco.mjtJoint.mjJNT_BALL)
    else:
        joint = body.add_joint(name=joint_name(seg.name), type=mujoco.mjtJoint.mjJNT_HINGE,
                               axis=seg.axis.tolist())
    if joint_limits and seg.range_rad is not None:
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.range = [float(seg.range_rad[0]), float(seg.range_rad[1])]


def _add_shape(body: Any, seg: Segment, mass_kg: float | None, density_kg_per_m3: float
               ) -> None:
    ends = seg.capsule_ends_m
    shape: dict[str, Any] = {"name": geom_name(seg.name), "size": [seg.radius_m, 0.0, 0.0]}
    if mass_kg is not None:
        shape["mass"] = float(mass_kg)
    else:
        shape["density"] = density_kg_per_m3
    if np.linalg.norm(ends[1] - ends[0]) > _MIN_CAPSULE_LENGTH_M:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=np.concatenate(ends).tolist(),
                      **shape)
    else:
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=ends[0].tolist(), **shape)


def skeleton_to_mjspec(skeleton: Skeleton, *, floor_height_m: float | None = None,
                       masses_kg: npt.ArrayLike | None = None,
                       density_kg_per_m3: float = DEFAULT_DENSITY_KG_PER_M3,
                       site_radius_m: float = DEFAULT_SITE_RADIUS_M,
                       joint_limits: bool = True) -> mujoco.MjSpec:
    """An uncompiled MuJoCo spec of a skeleton (see the module docstring for names and frames).

    Args:
        skeleton: the skeleton; its landmarks become sites.
        floor_height_m: height of a floor plane (`FLOOR_GEOM_NAME`) in the world [m]; None for
            no floor.
        masses_kg: (J,) mass of each segment's geom [kg]; None for the segments' own
            `mass_kg`, or `density_kg_per_m3` where that is None.
        density_kg_per_m3: density of the geoms without a mass [kg/m^3].
        site_radius_m: radius of the landmark sites (visual only) [m].
        joint_limits: apply the segments' `range_rad` (hinge: (lo, hi); ball: (0, max)).

    Returns:
        A `mujoco.MjSpec` in radians; `spec.compile()` (or `compile_spec`) gives the model.

    Raises:
        SkeletonError: a segment cannot be written (e.g. a ball range not starting at 0).
        ConfigError: a keyword value is out of range.
    """
    density_kg_per_m3 = _positive(density_kg_per_m3, "density_kg_per_m3")
    site_radius_m = _positive(site_radius_m, "site_radius_m")
    masses = None if masses_kg is None else np.asarray(masses_kg, dtype=float)
    if masses is not None and masses.shape != (len(skeleton.segments),):
        raise ConfigError(f"masses_kg must hold one mass per segment "
                          f"({len(skeleton.segments)}); got shape {masses.shape}")
    spec = mujoco.MjSpec()
    spec.modelname = skeleton.name
    spec.compiler.degree = False  # every angle we write (joint ranges) is in radians
    if floor_height_m is not None:
        floor_height_m = float(floor_height_m)
        if not np.isfinite(floor_height_m):
            raise ConfigError(f"floor_height_m must be finite or None; got {floor_height_m}")
        # size 0 0 makes the plane infinite; 0.05 m is the rendered grid spacing.
        spec.worldbody.add_geom(name=FLOOR_GEOM_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE,
                                pos=[0.0, 0.0, floor_height_m], size=[0.0, 0.0, 0.05])
    bodies: dict[str, Any] = {}
    for j, seg in enumerate(skeleton.segments):
        parent = spec.worldbody if seg.parent is None else bodies[seg.parent]
        body = parent.add_body(name=body_name(seg.name), pos=seg.offset_m.tolist())
        _add_joint(body, seg, skeleton, joint_limits)
        _add_shape(body, seg, seg.mass_kg if masses is None else float(masses[j]),
                   density_kg_per_m3)
        for lm in skeleton.landmarks:
            if lm.segment == seg.name:
                body.add_site(name=site_name(lm.marker), pos=lm.offset_m.tolist(),
                              size=[site_radius_m, 0.0, 0.0])
        bodies[seg.name] = body
    return spec


def compile_spec(spec: mujoco.MjSpec, skeleton: Skeleton) -> mujoco.MjModel:
    """`spec.compile()`, MuJoCo's refusal raised as a SkeletonError naming the skeleton."""
    try:
        return spec.compile()
    except ValueError as exc:
        raise SkeletonError(
            f"skeleton {skeleton.name!r} does not compile as a MuJoCo model: {exc}") from None


# --- qpos <-> Motion ----------------------------------------------------------------------

def _model_name(model: mujoco.MjModel) -> str:
    # The model's own name is the first entry of its names buffer.
    raw = bytes(model.names)
    return raw[:raw.find(b"\0")].decode("utf-8", "replace")


def _checked_addresses(skeleton: Skeleton, model: mujoco.MjModel | None
                       ) -> tuple[mujoco.MjModel, list[int]]:
    """The model (compiled from the skeleton if None) and each segment's qpos address.

    Checks that the model's joints and body frames are the skeleton's, so a mismatched model
    fails loudly instead of giving a motion of a different body.
    """
    if model is None:
        model = compile_spec(skeleton_to_mjspec(skeleton), skeleton)
    where = f"MuJoCo model {_model_name(model)!r}"
    addresses = []
    for seg in skeleton.segments:
        jname = joint_name(seg.name)
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, jname)
        if jid < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i)
                     for i in range(model.njnt)]
            raise SkeletonError(
                f"{where} has no joint {jname!r} for segment {seg.name!r} of skeleton "
                f"{skeleton.name!r}; its joints: {format_choices(n or '' for n in names)}")
        if model.jnt_type[jid] != _MJ_JOINT[seg.joint]:
            raise SkeletonError(
                f"{where}: joint {jname!r} has MuJoCo type {int(model.jnt_type[jid])}, but "
                f"segment {seg.name!r} has a {seg.joint.value} joint (MuJoCo type "
                f"{int(_MJ_JOINT[seg.joint])})")
        bid = int(model.jnt_bodyid[jid])
        if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, bid) != body_name(seg.name):
            raise SkeletonError(
                f"{where}: joint {jname!r} is not on body {body_name(seg.name)!r}")
        if np.max(np.abs(model.body_quat[bid] - [1.0, 0.0, 0.0, 0.0])) > _MODEL_DIR_ATOL:
            raise SkeletonError(
                f"{where}: body {body_name(seg.name)!r} has quat {model.body_quat[bid]}; the "
                "body frames must be the segment frames (identity quat)")
        if seg.parent is not None and (
                np.max(np.abs(model.body_pos[bid] - seg.offset_m)) > _MODEL_POS_ATOL_M):
            raise SkeletonError(
                f"{where}: body {body_name(seg.name)!r} sits at {model.body_pos[bid]} in its "
                f"parent, but segment {seg.name!r} has offset_m {seg.offset_m}; the model was "
                "built from another skeleton")
        if seg.joint is JointType.HINGE and (
                np.max(np.abs(model.jnt_axis[jid] - seg.axis)) > _MODEL_DIR_ATOL):
            raise SkeletonError(
                f"{where}: hinge {jname!r} has axis {model.jnt_axis[jid]}, but segment "
                f"{seg.name!r} has axis {seg.axis}")
        addresses.append(int(model.jnt_qposadr[jid]))
    return model, addresses


def qpos_addresses(skeleton: Skeleton, model: mujoco.MjModel) -> np.ndarray:
    """(J,) first qpos index of each segment's joint in a model built from the skeleton
    (checked: the model's joints and body frames must be the skeleton's)."""
    return np.array(_checked_addresses(skeleton, model)[1], dtype=int)


def qpos_from_motion(skeleton: Skeleton, motion: Motion, model: mujoco.MjModel | None = None,
                     addresses: npt.ArrayLike | None = None) -> np.ndarray:
    """MuJoCo joint positions of every frame of a motion.

    Free joint: world position [m] then wxyz quaternion; ball joint: wxyz quaternion relative
    to the parent; hinge: angle about `Segment.axis` [rad] (the part of the motion's rotation
    about other axes is dropped, as in `mocap.hinge_angles_rad`).

    Args:
        skeleton: the skeleton the motion is of.
        motion: the motion, `(T, J)` rotations in the skeleton's segment order.
        model: a model compiled from `skeleton_to_mjspec(skeleton)` (possibly with more
            bodies and joints added; their entries are left at `model.qpos0`). None compiles
            one here.
        addresses: the segments' qpos indices in `model` (`qpos_addresses`), to skip looking
            them up and checking the model.

    Returns:
        (T, model.nq) qpos, in the model's order.

    Raises:
        MotionError: the motion is not of this skeleton.
        SkeletonError: the model's joints or frames are not the skeleton's.
    """
    motion.check_skeleton(skeleton)
    if model is None or addresses is None:
        model, checked = _checked_addresses(skeleton, model)
        addresses = checked
    adr = [int(a) for a in np.asarray(addresses)]
    out = np.tile(model.qpos0, (motion.n_frames, 1))
    for j, (seg, a) in enumerate(zip(skeleton.segments, adr, strict=True)):
        q = motion.joint_rotations[:, j]
        if seg.joint is JointType.FREE:
            out[:, a:a + 3] = motion.root_position_m
            out[:, a + 3:a + 7] = q
        elif seg.joint is JointType.BALL:
            out[:, a:a + 4] = q
        else:
            out[:, a] = quat_hinge_angle_rad(q, seg.axis)
    return out


def motion_from_qpos(skeleton: Skeleton, qpos: npt.ArrayLike, rate_hz: float,
                     model: mujoco.MjModel | None = None,
                     addresses: npt.ArrayLike | None = None) -> Motion:
    """The Motion of MuJoCo joint positions (inverse of `qpos_from_motion`).

    Args:
        skeleton: the skeleton the model was built from.
        qpos: (T, model.nq) joint positions in the model's order (the entries of joints added
            after the skeleton's may be left off the end); quaternions are normalised.
        rate_hz: frame rate of the rows [Hz].
        model, addresses: as in `qpos_from_motion`.

    Returns:
        A Motion in the skeleton's segment order.

    Raises:
        MotionError: qpos has the wrong shape, is not finite, or holds a zero quaternion.
        SkeletonError: the model's joints or frames are not the skeleton's.
    """
    if model is None or addresses is None:
        model, checked = _checked_addresses(skeleton, model)
        addresses = checked
    adr = [int(a) for a in np.asarray(addresses)]
    qpos = np.asarray(qpos, dtype=float)
    # Joints added after the skeleton's (higher addresses) may be left out of the rows.
    needed = max(a + _QPOS_WIDTH[seg.joint] for seg, a in zip(skeleton.segments, adr,
                                                               strict=True))
    if qpos.ndim != 2 or not needed <= qpos.shape[1] <= model.nq:
        raise MotionError(f"qpos must be (frames, nq={model.nq}), or hold at least the "
                          f"skeleton's first {needed} entries; got shape {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise MotionError("qpos holds NaN or infinite values")
    n_frames = qpos.shape[0]
    rotations = np.empty((n_frames, len(skeleton.segments), 4))
    root = np.zeros((n_frames, 3))
    for j, (seg, a) in enumerate(zip(skeleton.segments, adr, strict=True)):
        if seg.joint is JointType.FREE:
            root = qpos[:, a:a + 3]
            rotations[:, j] = qpos[:, a + 3:a + 7]
        elif seg.joint is JointType.BALL:
            rotations[:, j] = qpos[:, a:a + 4]
        else:
            rotations[:, j] = axis_angle_to_quat(qpos[:, a:a + 1] * seg.axis)
    norms = np.linalg.norm(rotations, axis=-1)
    if norms.size and norms.min() < _MIN_QUAT_NORM:
        frame, bad = (int(i) for i in np.unravel_index(int(np.argmin(norms)), norms.shape))
        raise MotionError(
            f"qpos frame {frame}: joint {joint_name(skeleton.segments[bad].name)!r} holds a "
            f"zero quaternion {rotations[frame, bad].tolist()}")
    return Motion(rate_hz, skeleton.segment_names, root, quat_normalize(rotations))
