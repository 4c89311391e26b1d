"""The debug pictures `marionette show` writes: drawn from a stage output alone."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

import mocap
from mocap.markers import MarkerTrial
from pipeline import debug_images


def test_rest_pose_image_draws_bones_and_landmarks() -> None:
    img = debug_images.rest_pose_image(mocap.human_template(), size_px=(200, 240))
    assert img.shape == (240, 400, 3) and img.dtype == np.uint8
    bone = np.all(img == (60, 200, 255), axis=-1)
    mark = np.all(img == (90, 220, 90), axis=-1)
    assert bone[:, :200].sum() > 100 and bone[:, 200:].sum() > 100  # both views drawn
    assert mark.sum() > 41  # every landmark is a dot of several pixels


def test_timeline_image_shades_planted_frames() -> None:
    planted = np.zeros(100, bool)
    planted[20:40] = True
    img = debug_images.timeline_image({"h": np.linspace(0, 1, 100)}, 100.0, title="t",
                                      unit="mm", shading=(planted,), size_px=(300, 120))
    shaded = np.all(img == (55, 55, 90), axis=-1).any(axis=0)
    columns = np.flatnonzero(shaded)
    left, span = 60, 300 - 60 - 10
    assert columns.min() >= left + 20 / 99 * span - 1 and columns.max() <= left + 39 / 99 * span + 1


def test_simulate_and_retarget_images_from_outputs() -> None:
    skeleton = mocap.human_template()
    motion = mocap.Motion.rest(skeleton, 30, 30.0)
    joints = mocap.forward_kinematics(skeleton, motion).positions_m
    landmarks = mocap.landmark_positions(skeleton, motion)
    planted = np.ones((30, 2), bool)
    sim = SimpleNamespace(motion=motion, joint_positions_m=joints, floor_height_m=0.0,
                          planted=planted, landmarks_m=landmarks, targets_m=landmarks + 0.001)
    images = debug_images.simulate_images(sim)
    assert set(images) == {"ankle_heights", "marker_error"}
    targets = MarkerTrial(skeleton.landmark_names, landmarks, 30.0)
    rt = SimpleNamespace(character=skeleton, planted=planted, targets=targets)
    assert set(debug_images.retarget_images(rt)) == {"character_rest_pose", "contacts"}
    assert set(debug_images.estimate_images(SimpleNamespace(skeleton=skeleton))) == {
        "actor_rest_pose"}
