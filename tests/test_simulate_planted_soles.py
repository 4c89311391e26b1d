"""The output's planted tags need the sole on the floor and level (issue 11: a subject rolling
on the floor lies still on the side or the top of a foot, its markers low and slow, so the
contact detector tags it, but its sole is not what meets the floor); the physics keeps the
contact tags."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import synthetic_scenes

import mocap
import simulate
from mocap.units import quat_to_matrix
from simulate import _contacts, _model

# Frames of the 1.5 s stance (180 frames at 120 Hz) where the left foot lies on its top
# (its markers turned 180 deg about the foot's long axis), on its side (90 deg), stands on
# its toes (the heel raised, 50 deg about the ball) and is lifted level.
FLIPPED = slice(20, 35)
ROLLED = slice(50, 60)
PITCHED = slice(90, 110)
PITCH_RAD = np.radians(50.0)
LIFTED = slice(140, 155)
DROPPED = (FLIPPED, ROLLED, LIFTED)
# Lifted this high, level: well above `planted_sole_max_m` (20 mm), the sole in the air.
LIFT_M = 0.06
# The sole's up component of a level foot with 1 mm marker noise: within a degree or so.
LEVEL_MIN = 0.99
# The pitched sole's forward axis rises by sin(50 deg) to within 0.04: the fitted box slopes
# a degree or two along the foot's rest frame, and the noise tilts each frame's fit ~0.5 deg.
PITCH_ATOL = 0.04
# ... and its cross axis rises by less than 0.1: the scene pitches it about the world's y
# axis, and the foot points a few degrees off x (far below sin(60 deg), the roll limit).
ROLL_ATOL = 0.1


def _left_foot_landmarks(character: mocap.Skeleton) -> list[int]:
    foot = _model.find_feet(character)[0]
    return [i for i, lm in enumerate(character.landmarks) if lm.segment in foot.segments]


def _turned(points: np.ndarray, rotation: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    return pivot + (points - pivot) @ rotation.T


def _scene() -> tuple[synthetic_scenes.Scene, mocap.MarkerTrial]:
    """The stance, the left foot flipped onto its top in FLIPPED, on its side in ROLLED, on
    its toes in PITCHED and lifted in LIFTED (both feet tagged planted throughout)."""
    scene = synthetic_scenes.stance()
    pos = np.array(scene.targets.positions_m)
    idx = _left_foot_landmarks(scene.character)
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about x, the foot's long axis
    roll = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90 deg about x
    c, s = np.cos(PITCH_RAD), np.sin(PITCH_RAD)
    pitch = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # the heel goes up
    for frames, turn in ((FLIPPED, flip), (ROLLED, roll)):
        foot = pos[frames][:, idx]
        pos[frames, idx] = _turned(foot, turn, foot.mean(axis=1, keepdims=True))
    foot = pos[PITCHED][:, idx]
    ball = np.stack([foot[..., 0].max(axis=1), foot[..., 1].mean(axis=1),
                     np.full(foot.shape[0], scene.floor_height_m)], axis=1)[:, None]
    pos[PITCHED, idx] = _turned(foot, pitch, ball)
    pos[LIFTED, idx, 2] += LIFT_M
    return scene, dataclasses.replace(scene.targets, positions_m=pos)


def _soles(scene: synthetic_scenes.Scene, targets: mocap.MarkerTrial
           ) -> tuple[tuple[mocap.contacts.Foot, mocap.contacts.Foot], dict[str, _model.Sole]]:
    feet = _model.find_feet(scene.character)
    soles = _contacts.fit_soles(scene.character, feet, targets.positions_m, scene.planted,
                                scene.floor_height_m, targets.rate_hz, 0.3)
    return feet, {k: v for k, v in soles.items() if v is not None}


def test_sole_axes_tell_a_flat_foot_from_one_on_its_side_or_top() -> None:
    scene, targets = _scene()
    feet, boxes = _soles(scene, targets)
    axes_z = _contacts.sole_axes_z(scene.character, feet, boxes, targets.positions_m)
    up = axes_z[..., 2]
    level = np.ones(up.shape[0], dtype=bool)
    for frames in (FLIPPED, ROLLED, PITCHED):
        level[frames] = False
    assert up[level, 0].min() >= LEVEL_MIN
    assert up[:, 1].min() >= LEVEL_MIN
    assert up[FLIPPED, 0].max() <= -LEVEL_MIN
    assert np.abs(axes_z[ROLLED, 0, 1]).min() >= LEVEL_MIN
    # On its toes the sole is pitched, not rolled: its forward axis rises, its cross one not.
    np.testing.assert_allclose(axes_z[PITCHED, 0, 0], -np.sin(PITCH_RAD), atol=PITCH_ATOL)
    assert np.abs(axes_z[PITCHED, 0, 1]).max() <= ROLL_ATOL
    # The fitted box's +z is its sole's normal.
    normal = quat_to_matrix(np.array(boxes[feet[0].ankle_segment].quat))[:, 2]
    assert normal[2] >= LEVEL_MIN


@pytest.fixture(scope="module")
def runs() -> dict[str, tuple[simulate.SimulateOutput, simulate.SimulateReport]]:
    scene, targets = _scene()
    inputs = simulate.SimulateInputs(scene.character, targets, planted=scene.planted,
                                     floor_height_m=scene.floor_height_m)
    return {"default": simulate.run(inputs, simulate.SimulateConfig()),
            "keep": simulate.run(inputs, simulate.SimulateConfig(planted_sole_max_m=0.0))}


def test_tags_off_the_sole_are_dropped_from_the_output(
        runs: dict[str, tuple[simulate.SimulateOutput, simulate.SimulateReport]]) -> None:
    out, report = runs["default"]
    expected = np.ones_like(out.planted)
    for frames in DROPPED:
        expected[frames, 0] = False
    np.testing.assert_array_equal(out.planted, expected)  # on its toes it stays planted
    n_off = sum(frames.stop - frames.start for frames in DROPPED)
    assert report.planted_dropped == (n_off, 0)
    assert report.to_dict()["planted_dropped"] == [n_off, 0]
    kept_out, kept_report = runs["keep"]
    assert kept_out.planted.all()
    assert "planted_dropped" not in kept_report.to_dict()


def test_the_physics_keeps_the_contact_tags(
        runs: dict[str, tuple[simulate.SimulateOutput, simulate.SimulateReport]]) -> None:
    # Friction, pins and the snap run on the contact tags either way: the same motion.
    np.testing.assert_array_equal(runs["default"][0].qpos, runs["keep"][0].qpos)


def test_bad_tilt_setting_is_refused() -> None:
    with pytest.raises(mocap.errors.ConfigError, match="planted_roll_max_rad"):
        simulate.SimulateConfig(planted_roll_max_rad=0.0)
