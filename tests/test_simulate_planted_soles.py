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
# (its markers turned 180 deg about the foot's long axis) and where it is lifted level.
FLIPPED = slice(20, 35)
LIFTED = slice(140, 155)
# Lifted this high, level: well above `planted_sole_max_m` (20 mm), the sole in the air.
LIFT_M = 0.06
# The sole's up component of a level foot with 1 mm marker noise: within a degree or so.
LEVEL_MIN = 0.99


def _left_foot_landmarks(character: mocap.Skeleton) -> list[int]:
    foot = _model.find_feet(character)[0]
    return [i for i, lm in enumerate(character.landmarks) if lm.segment in foot.segments]


def _scene() -> tuple[synthetic_scenes.Scene, mocap.MarkerTrial]:
    """The stance, the left foot flipped onto its top in FLIPPED and lifted in LIFTED
    (both feet tagged planted throughout)."""
    scene = synthetic_scenes.stance()
    pos = np.array(scene.targets.positions_m)
    idx = _left_foot_landmarks(scene.character)
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about x, the foot's long axis
    foot = pos[FLIPPED][:, idx]
    centre = foot.mean(axis=1, keepdims=True)
    pos[FLIPPED, idx] = centre + (foot - centre) @ flip.T
    pos[LIFTED, idx, 2] += LIFT_M
    return scene, dataclasses.replace(scene.targets, positions_m=pos)


def _soles(scene: synthetic_scenes.Scene, targets: mocap.MarkerTrial
           ) -> tuple[tuple[mocap.contacts.Foot, mocap.contacts.Foot], dict[str, _model.Sole]]:
    feet = _model.find_feet(scene.character)
    soles = _contacts.fit_soles(scene.character, feet, targets.positions_m, scene.planted,
                                scene.floor_height_m, targets.rate_hz, 0.3)
    return feet, {k: v for k, v in soles.items() if v is not None}


def test_sole_up_tells_a_flat_foot_from_one_on_its_top() -> None:
    scene, targets = _scene()
    feet, boxes = _soles(scene, targets)
    up = _contacts.sole_up_z(scene.character, feet, boxes, targets.positions_m)
    level = np.ones(up.shape[0], dtype=bool)
    level[FLIPPED] = False
    assert up[level, 0].min() >= LEVEL_MIN
    assert up[:, 1].min() >= LEVEL_MIN
    assert up[FLIPPED, 0].max() <= -LEVEL_MIN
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
    expected[FLIPPED, 0] = False
    expected[LIFTED, 0] = False
    np.testing.assert_array_equal(out.planted, expected)
    n_off = (FLIPPED.stop - FLIPPED.start) + (LIFTED.stop - LIFTED.start)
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
    with pytest.raises(mocap.errors.ConfigError, match="planted_tilt_max_rad"):
        simulate.SimulateConfig(planted_tilt_max_rad=0.0)
