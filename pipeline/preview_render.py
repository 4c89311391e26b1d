"""The character preview rendered by MuJoCo (`[export] preview_style = "render"`).

The simulated model itself (`SimulateOutput.mjcf_xml`: the character's geoms and the floor)
is posed at each shown frame from the simulation's `qpos` and rendered offscreen, with the
marker targets as green spheres: front and side views side by side, as in the stick figure
(`pipeline.preview`), the camera following the root horizontally.

It needs an OpenGL backend: EGL by default (`MUJOCO_GL=egl`, headless; a GPU's driver or
Mesa's software renderer), or the one `MUJOCO_GL` names (`osmesa`, `glfw`). Where none
can be started, `render_character_preview` raises `RenderUnavailable` and the export draws
the stick figure instead, with a one-line note.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from typing import Any

import numpy as np

from mocap.errors import FileFormatError, PipelineError
from pipeline.preview import preview_frames, video_writer

__all__ = ["RenderUnavailable", "render_character_preview"]

_TARGET_RGBA = (0.35, 0.86, 0.35, 1.0)
_TEXT_BGR = (230, 230, 230)
_TARGET_RADIUS_M = 0.015


class RenderUnavailable(PipelineError):
    """No OpenGL backend could be started for MuJoCo's renderer here."""


def _gl_context(width: int, height: int) -> Any:
    """An OpenGL context made current: the backend `MUJOCO_GL` names, EGL when unset.

    Raises:
        RenderUnavailable: the backend cannot be loaded or started.
    """
    backend = os.environ.get("MUJOCO_GL", "").lower().strip() or "egl"
    if backend not in ("egl", "osmesa", "glfw"):
        raise RenderUnavailable(f"MUJOCO_GL={backend!r}: the preview renders with egl, "
                                "osmesa or glfw")
    try:
        module = importlib.import_module(f"mujoco.{backend}")
        context = module.GLContext(width, height)
        context.make_current()
    except Exception as exc:  # any failure to start GL means: no renderer here
        raise RenderUnavailable(f"no OpenGL backend for MuJoCo's renderer "
                                f"(MUJOCO_GL={backend}): {type(exc).__name__}: {exc}"
                                ) from None
    return context


def render_character_preview(path: str | Path, mjcf_xml: str, qpos: np.ndarray,
                             targets_m: np.ndarray, rate_hz: float, *, fps: float = 30.0,
                             title: str = "", view_size_px: tuple[int, int] = (360, 400)
                             ) -> int:
    """Write an mp4 (front | side view) of the simulated character, resampled to `fps`.

    Args:
        path: the .mp4 to write (atomically).
        mjcf_xml: the simulation's model (character and floor).
        qpos: (T, nq) its generalised positions per data frame.
        targets_m: (T, M, 3) marker targets [m]; NaN ones are not drawn.
        rate_hz: frame rate of the data [Hz].
        fps: frame rate of the video [Hz].
        title: text drawn in the corner.
        view_size_px: (width, height) of each view [px].

    Returns:
        The number of video frames written.

    Raises:
        RenderUnavailable: no OpenGL backend could be started.
        FileFormatError: nothing to draw, or no mp4 writer.
    """
    import cv2
    import mujoco

    path = Path(path)
    qpos = np.asarray(qpos, dtype=float)
    if qpos.shape[0] == 0:
        raise FileFormatError(f"{path}: nothing to draw (zero frames)")
    width, height = view_size_px
    model = mujoco.MjModel.from_xml_string(mjcf_xml)
    if qpos.shape[1] != model.nq:
        raise PipelineError(f"export: qpos has {qpos.shape[1]} columns; the model has "
                            f"{model.nq}")
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    context = _gl_context(width, height)
    try:
        try:
            con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        except mujoco.FatalError as exc:  # a context that did not really start (glfw)
            raise RenderUnavailable(f"MuJoCo's renderer cannot start here: {exc}") from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, con)
        data = mujoco.MjData(model)
        n_targets = targets_m.shape[1] if targets_m.ndim == 3 else 0
        scene = mujoco.MjvScene(model, maxgeom=model.ngeom + n_targets + 100)
        option, perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        viewport = mujoco.MjrRect(0, 0, width, height)
        rgb = np.empty((height, width, 3), dtype=np.uint8)
        # Size the camera to the motion: the standing height and the floor under it.
        frame_ids = preview_frames(qpos.shape[0], rate_hz, fps)
        heights = qpos[frame_ids, 2]
        floor_z = float(model.geom_pos[0, 2]) if model.ngeom and \
            model.geom_type[0] == mujoco.mjtGeom.mjGEOM_PLANE else 0.0
        extent_m = max(float(np.nanmax(heights)) - floor_z, 0.2) * 1.8  # root: ~0.55 H
        cameras = []
        for azimuth in (180.0, 90.0):  # front: from +X, facing the character; side: from -Y
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            cam.azimuth, cam.elevation = azimuth, -8.0
            cam.distance = 2.4 * extent_m
            cameras.append(cam)
        with video_writer(path, fps, (2 * width, height)) as writer:
            for t in frame_ids:
                data.qpos[:] = qpos[t]
                mujoco.mj_kinematics(model, data)
                frame = np.empty((height, 2 * width, 3), dtype=np.uint8)
                for k, cam in enumerate(cameras):
                    cam.lookat[:] = (qpos[t, 0], qpos[t, 1], floor_z + 0.5 * extent_m)
                    mujoco.mjv_updateScene(model, data, option, perturb, cam,
                                           mujoco.mjtCatBit.mjCAT_ALL, scene)
                    _add_targets(mujoco, scene, targets_m[t] if n_targets else None)
                    mujoco.mjr_render(viewport, scene, con)
                    mujoco.mjr_readPixels(rgb, None, viewport, con)
                    frame[:, k * width:(k + 1) * width] = rgb[::-1, :, ::-1]  # GL rows, RGB
                stamp = f"{title}  t = {t / rate_hz:6.2f} s"
                cv2.putText(frame, stamp, (8, height - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                            _TEXT_BGR, 1, cv2.LINE_AA)
                writer.write(frame)
        con.free()
    finally:
        context.free()
    return len(frame_ids)


def _add_targets(mujoco: Any, scene: Any, targets_m: np.ndarray | None) -> None:
    """The marker targets as spheres appended to the scene's geoms."""
    if targets_m is None:
        return
    size = np.array([_TARGET_RADIUS_M, 0.0, 0.0])
    eye = np.eye(3).ravel()
    rgba = np.array(_TARGET_RGBA, dtype=np.float32)
    for p in targets_m[np.isfinite(targets_m).all(axis=1)]:
        if scene.ngeom >= scene.maxgeom:
            return
        mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, size,
                            p, eye, rgba)
        scene.ngeom += 1
