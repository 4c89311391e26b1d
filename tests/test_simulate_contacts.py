"""Planted-foot tags and the floor height, from marker targets with planted truth."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_scenes

import mocap
from simulate import _contacts, _model

# The floor is a median over hundreds of still foot-marker samples with 1 mm noise: its
# error is a fraction of a mm; 2 mm leaves room for the rest-height convention.
FLOOR_ATOL_M = 0.002
# Tags are wrong only within a frame or three of each touchdown and lift-off (the speed is a
# +-25 ms difference): at most 5% of a 2 s walk.
PLANTED_AGREEMENT_MIN = 0.95
THRESHOLDS = _contacts.PlantedThresholds(heel_height_m=0.03, toe_height_m=0.03,
                                         speed_m_per_s=0.3, hysteresis_ratio=1.5)


@pytest.fixture(scope="module", params=["walk", "stance", "jump"])
def scene(request: pytest.FixtureRequest) -> synthetic_scenes.Scene:
    return getattr(synthetic_scenes, request.param)()


def test_floor_height_is_estimated_from_the_still_foot_markers(
        scene: synthetic_scenes.Scene) -> None:
    feet = _model.find_feet(scene.character)
    floor = _contacts.estimate_floor_height_m(
        scene.character, feet, scene.targets.names, scene.targets.positions_m,
        scene.targets.rate_hz, THRESHOLDS.speed_m_per_s)
    assert floor == pytest.approx(scene.floor_height_m, abs=FLOOR_ATOL_M)
    assert scene.floor_height_m != 0.0 or scene.name == "stance"


def test_planted_tags_match_the_true_contacts(scene: synthetic_scenes.Scene) -> None:
    feet = _model.find_feet(scene.character)
    planted = _contacts.detect_planted(
        scene.character, feet, scene.targets.names, scene.targets.positions_m,
        scene.targets.rate_hz, scene.floor_height_m, THRESHOLDS)
    assert planted.shape == scene.planted.shape
    assert (planted == scene.planted).mean() >= PLANTED_AGREEMENT_MIN
    # Every true stance and flight phase is found (not just the majority class).
    for side in (0, 1):
        assert planted[scene.planted[:, side], side].mean() > 0.9
        if (~scene.planted[:, side]).any():
            assert (~planted[~scene.planted[:, side], side]).mean() > 0.9


def _one_foot_trial(lift_m: np.ndarray) -> tuple[mocap.Skeleton, mocap.MarkerTrial]:
    """The template standing still, its left heel and toe markers lifted by `lift_m`."""
    character = mocap.human_template()
    rest = character.rest_landmarks_m()
    positions = np.repeat(rest[None], lift_m.size, axis=0)
    for name in ("LHEE", "LTOE"):
        positions[:, character.landmark_names.index(name), 2] += lift_m
    return character, mocap.MarkerTrial(character.landmark_names, positions, 120.0)


def test_hysteresis_keeps_a_foot_hovering_near_the_threshold_planted() -> None:
    # Down, rising to hover at 25-35 mm (around the 30 mm threshold, below 1.5 x 30 mm), up
    # to 10 cm, back to hovering, then down; slow enough (<= 0.1 m/s) to count as still.
    n = 120
    hover = 0.030 + 0.005 * np.sin(np.linspace(0.0, 6.0 * np.pi, n))
    lift = np.concatenate([np.linspace(0.0, 0.03, n), hover, np.linspace(0.03, 0.10, n),
                           np.full(n, 0.10), np.linspace(0.10, 0.03, n), hover,
                           np.linspace(0.03, 0.0, n)])
    character, trial = _one_foot_trial(lift)
    feet = _model.find_feet(character)
    floor = 0.0
    planted = _contacts.detect_planted(character, feet, trial.names, trial.positions_m,
                                       trial.rate_hz, floor, THRESHOLDS)[:, 0]
    assert planted[:2 * n].all()  # planted, then held through the hovering
    assert not planted[3 * n:4 * n].any()  # released when well up
    # Coming back down to hover does not re-plant until below the 30 mm threshold.
    assert not planted[5 * n - 5:5 * n + 5].any()
    assert planted[-10:].all()
    chatter = _contacts.detect_planted(
        character, feet, trial.names, trial.positions_m, trial.rate_hz, floor,
        _contacts.PlantedThresholds(0.03, 0.03, 0.3, hysteresis_ratio=1.0))[:, 0]
    assert np.count_nonzero(np.diff(chatter[n:2 * n].astype(int))) >= 4  # the contrast
    assert np.count_nonzero(np.diff(planted.astype(int))) == 2  # one release, one touchdown


def test_occluded_foot_keeps_its_tag() -> None:
    character, trial = _one_foot_trial(np.zeros(60))
    positions = np.array(trial.positions_m)
    for name in ("LHEE", "LTOE", "LMT5"):
        positions[20:40, character.landmark_names.index(name)] = np.nan
    planted = _contacts.detect_planted(character, _model.find_feet(character), trial.names,
                                       positions, 120.0, 0.0, THRESHOLDS)
    assert planted[:, 0].all()


def test_speeds_are_exact_on_a_straight_line() -> None:
    t = np.arange(50) / 120.0
    line = np.stack([1.3 * t, -0.4 * t, 0.2 * t], axis=1)[:, None, :]
    speeds = _contacts.marker_speeds_m_per_s(line, 120.0)
    np.testing.assert_allclose(speeds, np.linalg.norm([1.3, -0.4, 0.2]), rtol=1e-12)
