"""A humanoid robot from the user's own MJCF: checked, read with its meshes, as a `RobotModel`.

`check_robot_mjcf(path)` refuses, each with an error naming the file, the body and the fix, what
the simulation on the user's own model cannot take: a mesh (or other asset) file that is not
on disk, a slide joint, more than one free joint. `load_robot(path)` checks, then returns the
model's MJCF text and the bytes of the files it reads (`mocap.robot.RobotModel`), so that the
simulate stage compiles it without reading files.
"""

from __future__ import annotations

from pathlib import Path

import mujoco

from mocap.errors import RetargetError
from mocap.robot import RobotModel

__all__ = ["check_robot_mjcf", "load_robot"]


def _spec(path: Path) -> mujoco.MjSpec:
    try:
        return mujoco.MjSpec.from_file(str(path))
    except (ValueError, OSError) as exc:
        raise RetargetError(f"{path}: MuJoCo cannot read it: {exc}") from None


def _asset_files(spec: mujoco.MjSpec, path: Path) -> dict[str, Path]:
    """File name as written in the model -> where it is on disk (meshes, height fields,
    textures), resolved as MuJoCo does: against meshdir / texturedir, relative to the file."""
    base = path.parent
    out: dict[str, Path] = {}
    for kind, items, folder in (("mesh", spec.meshes, spec.meshdir),
                                ("hfield", spec.hfields, spec.meshdir),
                                ("texture", spec.textures, spec.texturedir)):
        for item in items:
            name = getattr(item, "file", "")
            if not name:
                continue
            where = Path(name)
            if not where.is_absolute():
                where = base / (folder or "") / name
            out[name] = where
            if not where.is_file():
                users = [g.name or f"#{i}" for i, g in enumerate(spec.geoms)
                         if kind == "mesh" and g.meshname == item.name]
                bodies = sorted({spec.geoms[i].parent.name for i, g in enumerate(spec.geoms)
                                 if kind == "mesh" and g.meshname == item.name})
                who = (f" (used by geoms {users} of bodies {bodies})" if users else "")
                raise RetargetError(
                    f"{path}: {kind} {item.name!r} reads {name!r}, which is not on disk at "
                    f"{where}{who}; put the file there, fix meshdir / the file name, or remove "
                    f"the {kind} and the geoms that use it (a collision-only model needs none)")
    return out


def check_robot_mjcf(path: str | Path) -> None:
    """Refuse a model the simulation on the user's own model cannot take.

    Raises:
        RetargetError: the file cannot be read, an asset file is not on disk, a body has a
            slide joint, or the model has more than one free joint; the message names the
            file, the body and the fix.
    """
    path = Path(path)
    spec = _spec(path)
    _asset_files(spec, path)
    free = []
    for joint in spec.joints:
        body = joint.parent.name or "an unnamed body"
        if joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
            raise RetargetError(
                f"{path}: body {body!r} has a slide joint {joint.name or ''!r}; characters have "
                "rotational joints only (hinge or ball): make it a hinge, or weld the body "
                "(remove the joint)")
        if joint.type == mujoco.mjtJoint.mjJNT_FREE:
            free.append(body)
    if len(free) > 1:
        raise RetargetError(
            f"{path}: bodies {free} each have a free joint; a character is one tree with a "
            f"single free root: keep the free joint of the robot's root ({free[0]!r}?) and "
            "remove the others (or the bodies that are not the robot)")


def load_robot(path: str | Path) -> RobotModel:
    """The user's robot model, checked (`check_robot_mjcf`), with its asset files' bytes.

    Raises:
        RetargetError: see `check_robot_mjcf`; or the model does not compile.
    """
    path = Path(path)
    check_robot_mjcf(path)
    spec = _spec(path)
    files = _asset_files(spec, path)
    assets = {name: where.read_bytes() for name, where in files.items()}
    try:
        spec.compile()
    except ValueError as exc:
        raise RetargetError(f"{path}: MuJoCo cannot compile it: {exc}") from None
    # The file's own text: MuJoCo writes numbers back with 6 significant digits.
    return RobotModel(path.stem, path.read_text(encoding="utf-8"), assets, str(path))
