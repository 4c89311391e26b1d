"""A character skeleton read from a MuJoCo humanoid (MJCF): one segment per body.

`character_from_mjcf` compiles the model with MuJoCo and reads it at `qpos0`, the rest pose.
(The other direction, a Skeleton written as MJCF, is `mocap.io.mjcf`.)
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import mujoco
import numpy as np

from mocap.errors import RetargetError, format_choices
from mocap.skeleton import JointType, Segment, Skeleton

__all__ = ["character_from_mjcf"]

log = logging.getLogger(__name__)

# Capsule radius of a body without shapes [m] (the Segment default).
_DEFAULT_RADIUS_M = 0.04
# A body welded to its parent (no joint) becomes a ball joint that may not turn beyond this.
_WELDED_RANGE_RAD = 1e-6


def _volume_m3(kind: int, size: np.ndarray) -> float:
    r = float(size[0])
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return 4.0 / 3.0 * math.pi * r**3
    if kind == int(mujoco.mjtGeom.mjGEOM_CAPSULE):
        return math.pi * r**2 * 2.0 * float(size[1]) + 4.0 / 3.0 * math.pi * r**3
    if kind == int(mujoco.mjtGeom.mjGEOM_CYLINDER):
        return math.pi * r**2 * 2.0 * float(size[1])
    if kind == int(mujoco.mjtGeom.mjGEOM_BOX):
        return 8.0 * float(np.prod(size[:3]))
    if kind == int(mujoco.mjtGeom.mjGEOM_ELLIPSOID):
        return 4.0 / 3.0 * math.pi * float(np.prod(size[:3]))
    return 0.0


def _geom_capsule(kind: int, size: np.ndarray, centre: np.ndarray, rot: np.ndarray
                  ) -> tuple[np.ndarray, float]:
    """Capsule end points (world, at qpos0) and radius approximating one geom."""
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return np.stack([centre, centre]), float(size[0])
    if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        half = float(size[1]) * rot[:, 2]
        return np.stack([centre - half, centre + half]), float(size[0])
    # Box or ellipsoid: a capsule along the longest half-size, as thick as the thinnest one
    # (so a foot box keeps its sole where it is).
    half_sizes = np.asarray(size[:3], dtype=float)
    k = int(np.argmax(half_sizes))
    radius = float(np.min(half_sizes))
    half = max(float(half_sizes[k]) - radius, 0.0) * rot[:, k]
    return np.stack([centre - half, centre + half]), radius


_SHAPES = tuple(int(k) for k in (
    mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_ELLIPSOID))


def character_from_mjcf(source: str | Path, *, name: str | None = None,
                        root_body: str | None = None) -> Skeleton:
    """A character skeleton from a MuJoCo humanoid (MJCF), one segment per body.

    The model is compiled by MuJoCo and read at `qpos0`, which is taken as the rest pose:
    segment frames are parallel to the world there (so a body's `quat` is folded into the
    offsets and hinge axes). Per body: the offset is its origin relative to its parent's, the
    joint is FREE for the root, HINGE for one hinge (axis and range from the file), BALL for a
    ball joint or two or three hinges, and a near-locked BALL for a body welded to its parent;
    the bone end is the origin of the child with the largest subtree (a leaf's: the far tip of
    its shape); the capsule and radius come from its largest geom (spheres, capsules,
    cylinders; boxes and ellipsoids as a capsule along their longest axis); the mass is the
    body's mass.

    Args:
        source: MJCF text (starting with "<") or the path of an MJCF file.
        name: the character's name (default: the file name, or "mjcf").
        root_body: the body that is the character's root (default: the only body with a free
            joint among the world's children, or the world's only child).

    Raises:
        RetargetError: the file cannot be read or compiled, a body has no name, a joint kind is
            unsupported (slide, or a free joint below the root), or the root is ambiguous.
    """
    is_text = isinstance(source, str) and source.lstrip().startswith("<")
    where = "MJCF text" if is_text else str(source)
    try:
        model = (mujoco.MjModel.from_xml_string(str(source)) if is_text
                 else mujoco.MjModel.from_xml_path(str(source)))
    except (ValueError, OSError) as exc:
        raise RetargetError(f"{where}: MuJoCo cannot load it: {exc}") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    body_names = [model.body(i).name for i in range(model.nbody)]
    parents = np.asarray(model.body_parentid, dtype=int)
    world_children = [i for i in range(1, model.nbody) if parents[i] == 0]
    root = _mjcf_root(model, body_names, world_children, root_body, where)
    included = [root]
    for i in range(root + 1, model.nbody):  # MuJoCo numbers bodies depth first
        if parents[i] in included:
            included.append(i)
    for i in included:
        if not body_names[i]:
            raise RetargetError(
                f"{where}: body #{i} (child of {body_names[parents[i]] or 'an unnamed body'!r}) "
                "has no name; name every body of the character")

    subtree = {i: 1 for i in included}
    for i in reversed(included[1:]):
        subtree[int(parents[i])] += subtree[i]
    xpos = np.array(data.xpos)
    xmat = np.array(data.xmat).reshape(-1, 3, 3)
    geom_xpos = np.array(data.geom_xpos)
    geom_xmat = np.array(data.geom_xmat).reshape(-1, 3, 3)

    segments = []
    for i in included:
        origin = xpos[i]
        children = [c for c in included if parents[c] == i]
        capsule: np.ndarray | None = None
        radius = 0.0
        geoms = [g for g in range(model.ngeom)
                 if model.geom_bodyid[g] == i and int(model.geom_type[g]) in _SHAPES]
        if geoms:
            g = max(geoms, key=lambda k: _volume_m3(int(model.geom_type[k]), model.geom_size[k]))
            ends, radius = _geom_capsule(int(model.geom_type[g]), model.geom_size[g],
                                         geom_xpos[g], geom_xmat[g])
            capsule = ends - origin
        if children:
            main = max(children, key=lambda c: subtree[c])  # first of the largest on ties
            end = xpos[main] - origin
        elif capsule is not None:
            far = capsule[int(np.argmax(np.linalg.norm(capsule, axis=1)))]
            norm = float(np.linalg.norm(far))
            end = far * (1.0 + radius / norm) if norm > 1e-9 else np.zeros(3)
        else:
            end = np.zeros(3)
        joint, axis, rng = _mjcf_joint(model, i, xmat[i], is_root=i == root,
                                       body_name=body_names[i], where=where)
        mass = float(model.body_mass[i])
        segments.append(Segment(
            name=body_names[i],
            parent=None if i == root else body_names[int(parents[i])],
            offset_m=origin if i == root else origin - xpos[int(parents[i])],
            end_m=end,
            joint=joint,
            axis=axis,
            range_rad=rng,
            radius_m=radius if radius > 0 else _DEFAULT_RADIUS_M,
            capsule_m=capsule,
            mass_kg=mass if mass > 0 else None,
        ))
    default_name = "mjcf" if is_text else Path(str(source)).stem
    return Skeleton(name or default_name, tuple(segments))


def _mjcf_root(model: mujoco.MjModel, body_names: list[str], world_children: list[int],
               root_body: str | None, where: str) -> int:
    if root_body is not None:
        if root_body not in body_names[1:]:
            raise RetargetError(
                f"{where}: no body {root_body!r}; bodies: {format_choices(body_names[1:])}")
        return body_names.index(root_body)
    free = [i for i in world_children
            if any(int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE)
                   for j in range(model.njnt) if model.jnt_bodyid[j] == i)]
    if len(free) == 1:
        return free[0]
    if len(world_children) == 1:
        return world_children[0]
    if not world_children:
        raise RetargetError(f"{where}: the model has no bodies")
    raise RetargetError(
        f"{where}: cannot tell which body is the character's root; pass root_body= one of "
        f"{format_choices(body_names[i] for i in world_children)}")


def _mjcf_joint(model: mujoco.MjModel, body_id: int, rot: np.ndarray, *, is_root: bool,
                body_name: str, where: str
                ) -> tuple[JointType, np.ndarray, tuple[float, float] | None]:
    """Joint type, hinge axis (segment frame = world axes at qpos0) and range of one body."""
    joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body_id]
    kinds = [int(model.jnt_type[j]) for j in joints]
    free, ball, slide, hinge = (int(k) for k in (
        mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL, mujoco.mjtJoint.mjJNT_SLIDE,
        mujoco.mjtJoint.mjJNT_HINGE))
    default_axis = np.array([0.0, 1.0, 0.0])
    if is_root:
        return JointType.FREE, default_axis, None
    if free in kinds:
        raise RetargetError(
            f"{where}: body {body_name!r} has a free joint but is not the root; a character is "
            "one tree with a single free root")
    if slide in kinds:
        raise RetargetError(
            f"{where}: body {body_name!r} has a slide joint; characters have rotational joints "
            "only (hinge or ball)")
    if not joints:
        log.info("%s: body %r is welded to its parent; it becomes a locked ball joint", where,
                 body_name)
        return JointType.BALL, default_axis, (0.0, _WELDED_RANGE_RAD)
    if kinds == [hinge]:
        j = joints[0]
        axis = rot @ np.asarray(model.jnt_axis[j], dtype=float)
        rng = None
        if model.jnt_limited[j]:
            lo, hi = (float(v) for v in model.jnt_range[j])
            rng = (lo, hi) if lo < hi else None
        return JointType.HINGE, axis, rng
    if kinds == [ball] and model.jnt_limited[joints[0]]:
        hi = float(model.jnt_range[joints[0]][1])
        return JointType.BALL, default_axis, (0.0, hi) if hi > 0 else None
    return JointType.BALL, default_axis, None
