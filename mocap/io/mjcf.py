"""MJCF (MuJoCo XML) files of a Skeleton.

The model is `mocap.mjspec.skeleton_to_mjspec`'s (the one the simulate stage builds on; see
there for the names and frames); this module writes it as MJCF text or a file. The names, the
spec and the `qpos` <-> Motion conversions are re-exported here for readers of MJCF files.

MuJoCo's XML writer prints numbers with 6 significant digits (`%g`): an XML string or file
reproduces the spec to about 5e-6 relative (a few micrometres on a human). Use the spec or
the model compiled from it where exact values matter.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mocap.errors import FileFormatError
from mocap.mjspec import (
    DEFAULT_DENSITY_KG_PER_M3,
    DEFAULT_SITE_RADIUS_M,
    FLOOR_GEOM_NAME,
    body_name,
    compile_spec,
    geom_name,
    joint_name,
    motion_from_qpos,
    qpos_from_motion,
    site_name,
    skeleton_to_mjspec,
)
from mocap.skeleton import Skeleton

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


def skeleton_to_mjcf_xml(skeleton: Skeleton, **kw: Any) -> str:
    """The MJCF XML text of `skeleton_to_mjspec(skeleton, **kw)`, checked by compiling it.

    Numbers are printed by MuJoCo with 6 significant digits.
    """
    spec = skeleton_to_mjspec(skeleton, **kw)
    compile_spec(spec, skeleton)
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
