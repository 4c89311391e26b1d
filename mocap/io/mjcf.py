"""MJCF (MuJoCo XML) from a Skeleton, and MuJoCo `qpos` to and from a Motion.

The model is built with `mujoco.MjSpec`, so a caller can take the spec from
`skeleton_to_mjspec`, add actuators, contacts or equality constraints, and compile it.

Names are predictable (and exported as helpers):

- one body per segment, named after it (`body_name(segment) == segment`), nested as the tree;
- one joint per segment, named `<segment>_joint` (`joint_name`); the suffix keeps joint names
  distinct from body names when an MJCF reader or a tool shares one namespace;
- one capsule geom per segment, named `<segment>_capsule` (`geom_name`);
- one site per landmark, named after its marker (`site_name(marker) == marker`);
- an optional floor plane geom named `floor` (`FLOOR_GEOM_NAME`).

Frames: each body frame is the segment frame. Its `pos` is the segment's `offset_m` in the
parent body frame (the root body's is its rest position) and its `quat` is identity, so at
`qpos0` the model stands in the skeleton's rest pose. MuJoCo's joint quaternions then are our
`Motion.joint_rotations` (wxyz, relative to the parent), and a hinge angle is the rotation
about `Segment.axis`.

MuJoCo orders `qpos` by the compiled body tree (depth first), not by our segment order, so the
`qpos` conversions look every joint up by name in a compiled model (`model.jnt_qposadr`).

MuJoCo's XML writer prints numbers with 6 significant digits (`%g`): an XML string or file
reproduces the spec to about 5e-6 relative (a few micrometres on a human). Use the spec or
the model compiled from it where exact values matter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

from mocap.errors import ConfigError, FileFormatError, MotionError, SkeletonError, format_choices
from mocap.motion import Motion, hinge_angles_rad
from mocap.skeleton import JointType, Segment, Skeleton

__all__ = [
    "DEFAULT_DENSITY_KG_PER_M3",
    "DEFAULT_SITE_RADIUS_M",
    "FLOOR_GEOM_NAME",
    "body_name",
    "geom_name",
    "joint_name",
    "motion_from_qpos",
    "qpos_from_motion",
    "site_name",
    "skeleton_to_mjcf_xml",
    "skeleton_to_mjspec",
    "write_mjcf",
]

FLOOR_GEOM_NAME = "floor"
DEFAULT_DENSITY_KG_PER_M3 = 1000.0  # water, MuJoCo's default; used for segments without mass
DEFAULT_SITE_RADIUS_M = 0.01

# A capsule shorter than this is written as a sphere (MuJoCo cannot orient a zero-length
# capsule from `fromto`).
_MIN_CAPSULE_LENGTH_M = 1e-9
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
    """Name of the MuJoCo joint of a segment: `<segment>_joint` (the root's is the free joint)."""
    return f"{segment}_joint"


def geom_name(segment: str) -> str:
    """Name of the capsule (or sphere) geom of a segment: `<segment>_capsule`."""
    return f"{segment}_capsule"


def site_name(marker: str) -> str:
    """Name of the MuJoCo site of a landmark (the marker's own name)."""
    return marker


# --- writer -----------------------------------------------------------------------------------

def _positive(value: float, what: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ConfigError(f"{what} must be a finite number > 0; got {value}")
    return value


def _add_joint(body: Any, seg: Segment, skeleton: Skeleton) -> None:
    name = joint_name(seg.name)
    where = f"skeleton {skeleton.name!r} segment {seg.name!r}"
    if seg.joint is JointType.FREE:
        if seg.range_rad is not None:
            raise SkeletonError(
                f"{where}: a free (root) joint cannot have range_rad; got {seg.range_rad}; "
                "set it to None")
        body.add_freejoint(name=name)
        return
    kwargs: dict[str, Any] = {"name": name, "type": _MJ_JOINT[seg.joint]}
    if seg.joint is JointType.HINGE:
        kwargs["axis"] = seg.axis.tolist()
    if seg.range_rad is None:
        kwargs["limited"] = mujoco.mjtLimited.mjLIMITED_FALSE
    else:
        lo, hi = seg.range_rad
        if seg.joint is JointType.BALL and lo != 0.0:
            raise SkeletonError(
                f"{where}: a ball joint's range_rad is (0, max swing-twist angle); got "
                f"({lo}, {hi}); MuJoCo requires the lower bound to be 0")
        kwargs["limited"] = mujoco.mjtLimited.mjLIMITED_TRUE
        kwargs["range"] = [lo, hi]
    body.add_joint(**kwargs)


def _add_geom(body: Any, seg: Segment, density_kg_per_m3: float) -> None:
    ends = seg.capsule_ends_m
    kwargs: dict[str, Any] = {"name": geom_name(seg.name)}
    if np.linalg.norm(ends[1] - ends[0]) < _MIN_CAPSULE_LENGTH_M:
        kwargs.update(type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=ends[0].tolist(),
                      size=[seg.radius_m, 0.0, 0.0])
    else:
        kwargs.update(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=ends.reshape(6).tolist(),
                      size=[seg.radius_m, 0.0, 0.0])
    if seg.mass_kg is not None:
        kwargs["mass"] = seg.mass_kg
    else:
        kwargs["density"] = density_kg_per_m3
    body.add_geom(**kwargs)


def skeleton_to_mjspec(skeleton: Skeleton, *, floor_height_m: float | None = None,
                       density_kg_per_m3: float = DEFAULT_DENSITY_KG_PER_M3,
                       site_radius_m: float = DEFAULT_SITE_RADIUS_M) -> mujoco.MjSpec:
    """An uncompiled MuJoCo spec of a skeleton (see the module docstring for names and frames).

    Args:
        skeleton: the skeleton; its landmarks become sites.
        floor_height_m: height of a floor plane (`FLOOR_GEOM_NAME`) in the world [m]; None for
            no floor.
        density_kg_per_m3: density of the geoms of segments whose `mass_kg` is None [kg/m^3].
        site_radius_m: radius of the landmark sites (visual only) [m].

    Returns:
        A `mujoco.MjSpec` in radians; `spec.compile()` gives the model.

    Raises:
        SkeletonError: a segment cannot be written (e.g. a ball range not starting at 0).
        ConfigError: a keyword value is out of range.
    """
    density_kg_per_m3 = _positive(density_kg_per_m3, "density_kg_per_m3")
    site_radius_m = _positive(site_radius_m, "site_radius_m")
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
    for seg in skeleton.segments:
        parent = spec.worldbody if seg.parent is None else bodies[seg.parent]
        body = parent.add_body(name=body_name(seg.name), pos=seg.offset_m.tolist(),
                               quat=[1.0, 0.0, 0.0, 0.0])
        _add_joint(body, seg, skeleton)
        _add_geom(body, seg, density_kg_per_m3)
        bodies[seg.name] = body
    for lm in skeleton.landmarks:
        bodies[lm.segment].add_site(name=site_name(lm.marker), pos=lm.offset_m.tolist(),
                                    size=[site_radius_m, 0.0, 0.0])
    return spec


def _compile(spec: mujoco.MjSpec, skeleton: Skeleton) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        raise SkeletonError(
            f"skeleton {skeleton.name!r} does not compile as a MuJoCo model: {exc}") from None


def skeleton_to_mjcf_xml(skeleton: Skeleton, **kw: Any) -> str:
    """The MJCF XML text of `skeleton_to_mjspec(skeleton, **kw)`, checked by compiling it.

    Numbers are printed by MuJoCo with 6 significant digits.
    """
    spec = skeleton_to_mjspec(skeleton, **kw)
    _compile(spec, skeleton)
    return spec.to_xml()


def write_mjcf(path: str | Path, skeleton: Skeleton, **kw: Any) -> None:
    """Write `skeleton_to_mjcf_xml(skeleton, **kw)` to `path` (UTF-8)."""
    text = skeleton_to_mjcf_xml(skeleton, **kw)
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise FileFormatError(f"cannot write MJCF {path}: {exc.strerror}") from None


# --- qpos <-> Motion ----------------------------------------------------------------------

def _model_name(model: mujoco.MjModel) -> str:
    # The model's own name is the first entry of its names buffer.
    raw = bytes(model.names)
    return raw[:raw.find(b"\0")].decode("utf-8", "replace")


def _qpos_addresses(skeleton: Skeleton, model: mujoco.MjModel | None
                    ) -> tuple[mujoco.MjModel, list[int]]:
    """The model (compiled from the skeleton if None) and each segment's qpos address.

    Checks that the model's joints and body frames are the skeleton's, so a mismatched model
    fails loudly instead of giving a motion of a different body.
    """
    if model is None:
        model = _compile(skeleton_to_mjspec(skeleton), skeleton)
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


def qpos_from_motion(skeleton: Skeleton, motion: Motion,
                     model: mujoco.MjModel | None = None) -> np.ndarray:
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

    Returns:
        (T, model.nq) qpos, in the model's order.

    Raises:
        MotionError: the motion is not of this skeleton.
        SkeletonError: the model's joints or frames are not the skeleton's.
    """
    motion.check_skeleton(skeleton)
    model, addresses = _qpos_addresses(skeleton, model)
    qpos = np.tile(np.asarray(model.qpos0, dtype=float), (motion.n_frames, 1))
    hinges = hinge_angles_rad(skeleton, motion)
    for j, (seg, a) in enumerate(zip(skeleton.segments, addresses, strict=True)):
        if seg.joint is JointType.FREE:
            qpos[:, a:a + 3] = motion.root_position_m
            qpos[:, a + 3:a + 7] = motion.joint_rotations[:, j]
        elif seg.joint is JointType.BALL:
            qpos[:, a:a + 4] = motion.joint_rotations[:, j]
        else:
            qpos[:, a] = hinges[seg.name]
    return qpos


def motion_from_qpos(skeleton: Skeleton, qpos: npt.ArrayLike, rate_hz: float,
                     model: mujoco.MjModel | None = None) -> Motion:
    """The Motion of MuJoCo joint positions (inverse of `qpos_from_motion`).

    Args:
        skeleton: the skeleton the model was built from.
        qpos: (T, model.nq) joint positions in the model's order; quaternions are normalised.
        rate_hz: frame rate of the rows [Hz].
        model: as in `qpos_from_motion`; None compiles one from the skeleton.

    Returns:
        A Motion in the skeleton's segment order.

    Raises:
        MotionError: qpos has the wrong shape, is not finite, or holds a zero quaternion.
        SkeletonError: the model's joints or frames are not the skeleton's.
    """
    model, addresses = _qpos_addresses(skeleton, model)
    qpos = np.asarray(qpos, dtype=float)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise MotionError(f"qpos must be (frames, nq={model.nq}); got shape {qpos.shape}")
    if not np.all(np.isfinite(qpos)):
        raise MotionError("qpos holds NaN or infinite values")
    n_frames = qpos.shape[0]
    rotations = np.zeros((n_frames, len(skeleton.segments), 4))
    root = np.zeros((n_frames, 3))
    for j, (seg, a) in enumerate(zip(skeleton.segments, addresses, strict=True)):
        if seg.joint is JointType.FREE:
            root = qpos[:, a:a + 3]
            q = qpos[:, a + 3:a + 7]
        elif seg.joint is JointType.BALL:
            q = qpos[:, a:a + 4]
        else:
            half = 0.5 * qpos[:, a]
            q = np.concatenate([np.cos(half)[:, None], np.sin(half)[:, None] * seg.axis],
                               axis=1)
        norms = np.linalg.norm(q, axis=1)
        if n_frames and norms.min() < _MIN_QUAT_NORM:
            frame = int(np.argmin(norms))
            raise MotionError(
                f"qpos frame {frame}: joint {joint_name(seg.name)!r} holds a zero quaternion "
                f"{q[frame].tolist()}")
        rotations[:, j] = q / norms[:, None]
    return Motion(rate_hz, skeleton.segment_names, root, rotations)
