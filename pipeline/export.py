"""The export stages: the files a run leaves in OUT, written from the stage outputs.

`export_actor` (after estimate): `actor_skeleton.json`, `actor.bvh`, `actor_motion.npz`,
`actor_angles.mot` (hip, knee, ankle, pelvis and trunk angles, `mocap.angles`).
`export` (after simulate): `character.bvh`, `character.xml`, `motion.npz`, `preview.mp4`.
`export_calibration` (after calibrate, `marionette calibrate`): `actor_skeleton.json`.
They write into the engine's staging folder; the engine moves each file into OUT atomically.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mocap import Skeleton, feet, forward_kinematics
from mocap.angles import joint_angles_deg
from mocap.errors import ConfigError, PipelineError, SkeletonError
from mocap.io.artifact import save_json, save_npz, skeleton_to_dict
from mocap.io.bvh import LENGTH_UNITS_M, write_bvh
from mocap.io.mot import write_mot
from mocap.motion import Motion

__all__ = [
    "ActorExportConfig",
    "CalibrationExportConfig",
    "ExportConfig",
    "run_export",
    "run_export_actor",
    "run_export_calibration",
]

log = logging.getLogger(__name__)

EXPORT_ACTOR_VERSION = 2
# 2: the stick preview drawn with one polylines call per view and frame; 3: each bone drawn
# once, a keyframe every 2 s (the video's bytes change)
EXPORT_VERSION = 3
EXPORT_CALIBRATION_VERSION = 1
PREVIEW_STYLES = ("stick", "render")


def _check_units(units: str, key: str) -> None:
    if units not in LENGTH_UNITS_M:
        raise ConfigError(f"{key} = {units!r}; valid: {sorted(LENGTH_UNITS_M)}")


@dataclass(frozen=True, kw_only=True)
class ActorExportConfig:
    """Settings of the actor's files.

    Attributes:
        bvh_units: length unit of `actor.bvh` ("cm" is what MotionBuilder and Blender expect).
    """

    bvh_units: str = "cm"

    def __post_init__(self) -> None:
        _check_units(self.bvh_units, "export_actor.bvh_units")


@dataclass(frozen=True, kw_only=True)
class ExportConfig:
    """Settings of the character's files.

    Attributes:
        bvh_units: length unit of `character.bvh`.
        preview: write `preview.mp4` (`marionette batch` leaves it out unless asked).
        preview_fps: frame rate of the preview video [Hz].
        preview_style: "stick" (the bones as lines, the marker targets as dots; OpenCV) or
            "render" (the character's geoms, the floor and the marker targets rendered by
            MuJoCo, headless with `MUJOCO_GL=egl`; where no OpenGL backend starts, the stick
            figure is drawn instead, with a note in the log and the report).
        rate_hz: robots (a character from the user's own MJCF): the rate of `robot.npz`
            [Hz]; None keeps the capture rate.
    """

    bvh_units: str = "cm"
    preview: bool = True
    preview_fps: float = 30.0
    preview_style: str = "stick"
    rate_hz: float | None = None

    def __post_init__(self) -> None:
        _check_units(self.bvh_units, "export.bvh_units")
        if self.preview_style not in PREVIEW_STYLES:
            raise ConfigError(f"export.preview_style = {self.preview_style!r}; valid: "
                              f"{', '.join(repr(s) for s in PREVIEW_STYLES)}")
        if not 1.0 <= self.preview_fps <= 240.0:
            raise ConfigError(f"export.preview_fps must be in [1, 240] Hz; got {self.preview_fps}")
        if self.rate_hz is not None and not (isinstance(self.rate_hz, int | float)
                                             and 0.0 < self.rate_hz <= 10000.0):
            raise ConfigError(f"export.rate_hz must be in (0, 10000] Hz or unset; got "
                              f"{self.rate_hz!r}")


@dataclass(frozen=True, kw_only=True)
class CalibrationExportConfig:
    """Settings of the calibration's file (none yet: `actor_skeleton.json` has one form)."""


@dataclass(frozen=True)
class ExportReport:
    """What an export stage wrote: its files, and the preview's frames, style and note (why
    the style asked for was not the one drawn)."""

    files: tuple[str, ...]
    preview_frames: int = 0
    preview_style: str | None = None
    preview_note: str | None = None

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {"files": list(self.files), "preview_frames": self.preview_frames}
        if self.preview_style is not None:
            doc["preview_style"] = self.preview_style
        if self.preview_note is not None:
            doc["preview_note"] = self.preview_note
        return doc


def _bone_ends_m(skeleton: Skeleton, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    poses = forward_kinematics(skeleton, motion)
    ends = np.stack([s.end_m for s in skeleton.segments])
    return poses.positions_m, poses.positions_m + np.einsum("tjab,jb->tja", poses.rotations, ends)


def _foot_indices(character: Skeleton) -> tuple[int, int]:
    """Index of each foot's ankle segment, (left, right), for the preview.

    The segments named `l_foot` / `r_foot` where the character has them (the built-in
    characters and estimated actors), else the feet found from the tree (`mocap.feet`).
    (`mocap.feet` alone would differ where an estimated actor's foot stands above the sole at
    rest: it then takes that side's toes for the whole foot.)

    Raises:
        PipelineError: the character has no two feet.
    """
    names = character.segment_names
    if "l_foot" in names and "r_foot" in names:
        return names.index("l_foot"), names.index("r_foot")
    try:
        left, right = feet(character)
    except SkeletonError as exc:
        raise PipelineError(f"export: no feet to mark in the preview: {exc}") from None
    return names.index(left.ankle_segment), names.index(right.ankle_segment)


def run_export_actor(inputs: Mapping[str, Any], config: ActorExportConfig, out_dir: Path
                     ) -> tuple[None, ExportReport]:
    """Write the actor's skeleton, motion (BVH) and fitted joint/landmark trajectories."""
    est = inputs["estimate"]
    skeleton, motion = est.skeleton, est.motion
    save_json(out_dir / "actor_skeleton.json", skeleton_to_dict(skeleton))
    write_bvh(out_dir / "actor.bvh", skeleton, motion, units=config.bvh_units)
    joints, _ = _bone_ends_m(skeleton, motion)
    angles = joint_angles_deg(skeleton, motion)
    save_npz(out_dir / "actor_motion.npz", {
        "segment_names": np.array(skeleton.segment_names),
        "joint_positions_m": joints,
        "marker_names": np.array(skeleton.landmark_names),
        "landmarks_m": np.asarray(est.landmarks_m),
        "rate_hz": np.array(motion.rate_hz),
        "joint_angle_names": np.array(angles.names),
        "joint_angles_deg": np.asarray(angles.degrees),
    })
    write_mot(out_dir / "actor_angles.mot", angles, motion.rate_hz, name="actor_angles")
    return None, ExportReport(("actor_skeleton.json", "actor.bvh", "actor_motion.npz",
                               "actor_angles.mot"))


def run_export(inputs: Mapping[str, Any], config: ExportConfig, out_dir: Path
               ) -> tuple[None, ExportReport]:
    """Write the character's model, motion and a preview video."""
    rt, sim = inputs["retarget"], inputs["simulate"]
    character: Skeleton = rt.character
    motion: Motion = sim.motion
    (out_dir / "character.xml").write_text(sim.mjcf_xml, encoding="utf-8")
    write_bvh(out_dir / "character.bvh", character, motion, units=config.bvh_units)
    save_npz(out_dir / "motion.npz", {
        "qpos": np.asarray(sim.qpos),
        "segment_names": np.array(character.segment_names),
        "joint_positions_m": np.asarray(sim.joint_positions_m),
        "landmarks_m": np.asarray(sim.landmarks_m),
        "targets_m": np.asarray(sim.targets_m),
        "marker_names": np.array(sim.marker_names),
        "rate_hz": np.array(motion.rate_hz),
        "planted": np.asarray(sim.planted, dtype=bool),
    })
    files = ["character.xml", "character.bvh", "motion.npz"]
    layout = getattr(sim, "robot_layout", None)
    if layout is not None:
        from pipeline.export_robot import robot_arrays

        save_npz(out_dir / "robot.npz", robot_arrays(np.asarray(sim.qpos), layout,
                                                     motion.rate_hz, config.rate_hz))
        files.append("robot.npz")
    if not config.preview:
        return None, ExportReport(tuple(files))
    style, note = config.preview_style, None
    frames = 0
    if style == "render":
        from pipeline.preview_render import RenderUnavailable, render_character_preview

        try:
            frames = render_character_preview(
                out_dir / "preview.mp4", sim.mjcf_xml, np.asarray(sim.qpos),
                np.asarray(sim.targets_m), motion.rate_hz, fps=config.preview_fps,
                title=character.name)
        except RenderUnavailable as exc:
            style, note = "stick", f"preview_style 'render' fell back to 'stick': {exc}"
            log.warning("export: %s", note)
    if style == "stick":
        frames = _stick_preview(out_dir / "preview.mp4", character, motion, sim, config)
    files.append("preview.mp4")
    return None, ExportReport(tuple(files), frames, style, note)


def _stick_preview(path: Path, character: Skeleton, motion: Motion, sim: Any,
                   config: ExportConfig) -> int:
    from pipeline.preview import PreviewScene, render_preview  # cv2: only when drawn

    joints, ends = _bone_ends_m(character, motion)
    scene = PreviewScene(
        joint_positions_m=joints,
        parents=character.parent_indices(),
        bone_ends_m=ends,
        targets_m=np.asarray(sim.targets_m),
        planted=np.asarray(sim.planted, dtype=bool),
        foot_indices=_foot_indices(character),
        floor_height_m=float(sim.floor_height_m),
        rate_hz=motion.rate_hz,
        title=character.name,
    )
    return render_preview(path, scene, fps=config.preview_fps)


def run_export_calibration(inputs: Mapping[str, Any], config: CalibrationExportConfig,
                           out_dir: Path) -> tuple[None, ExportReport]:
    """Write the calibrated skeleton: `actor_skeleton.json`, the schema of a run's."""
    save_json(out_dir / "actor_skeleton.json", skeleton_to_dict(inputs["calibrate"].skeleton))
    return None, ExportReport(("actor_skeleton.json",))
