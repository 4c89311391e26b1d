"""Planted-foot tags and the floor height (the stage's use of `mocap.contacts`), soles fitted
to the data and landing frames, from marker targets with planted truth."""

from __future__ import annotations

import numpy as np
import pytest
import synthetic_scenes

import mocap
import simulate
from simulate import _contacts, _model, stage

# The floor is the median over the foot markers of their planted heights (a low percentile of
# hundreds of slow samples with 1 mm noise, which sits ~1.6 sigma low); 2 mm leaves room for
# that and the rest-height convention.
FLOOR_ATOL_M = 0.002
# Tags are wrong only within a frame or three of each touchdown and lift-off (the speed is a
# +-25 ms difference): at most 5% of a 2 s walk.
PLANTED_AGREEMENT_MIN = 0.95


@pytest.fixture(scope="module", params=["walk", "stance", "jump"])
def scene(request: pytest.FixtureRequest) -> synthetic_scenes.Scene:
    return getattr(synthetic_scenes, request.param)()


def _detect(character: mocap.Skeleton, trial: mocap.MarkerTrial,
            floor_height_m: float | None = None, planted: np.ndarray | None = None
            ) -> tuple[float, str, np.ndarray, str]:
    """The stage's floor and planted tags (`mocap.contacts` on the feet's landmarks)."""
    inputs = simulate.SimulateInputs(character, trial, planted=planted,
                                     floor_height_m=floor_height_m)
    targets, _, visible, _, _ = stage._targets_in_landmark_order(inputs)
    return stage._floor_and_planted(inputs, np.where(visible[..., None], targets, np.nan),
                                    visible)


def test_floor_height_is_estimated_from_the_still_foot_markers(
        scene: synthetic_scenes.Scene) -> None:
    floor, source, _, _ = _detect(scene.character, scene.targets, planted=scene.planted)
    assert source == "estimated"
    assert floor == pytest.approx(scene.floor_height_m, abs=FLOOR_ATOL_M)
    assert scene.floor_height_m != 0.0 or scene.name == "stance"


def test_planted_tags_match_the_true_contacts(scene: synthetic_scenes.Scene) -> None:
    floor, floor_source, planted, source = _detect(scene.character, scene.targets,
                                                   floor_height_m=scene.floor_height_m)
    assert (floor, floor_source, source) == (scene.floor_height_m, "input", "detected")
    assert planted.shape == scene.planted.shape
    assert (planted == scene.planted).mean() >= PLANTED_AGREEMENT_MIN
    # Every true stance and flight phase is found (not just the majority class).
    for side in (0, 1):
        assert planted[scene.planted[:, side], side].mean() > 0.9
        if (~scene.planted[:, side]).any():
            assert (~planted[~scene.planted[:, side], side]).mean() > 0.9


def test_occluded_foot_keeps_its_tag() -> None:
    character = mocap.human_template()
    rest = character.rest_landmarks_m()
    positions = np.repeat(rest[None], 60, axis=0)
    for name in ("LHEE", "LTOE", "LMT5"):
        positions[20:40, character.landmark_names.index(name)] = np.nan
    trial = mocap.MarkerTrial(character.landmark_names, positions, 120.0)
    _, _, planted, _ = _detect(character, trial, floor_height_m=0.0)
    assert planted[:, 0].all()


def test_no_foot_landmark_no_floor() -> None:
    character = mocap.human_template()
    feet = {"l_foot", "l_toes", "r_foot", "r_toes"}
    bare = character.with_landmarks(lm for lm in character.landmarks if lm.segment not in feet)
    rest = bare.rest_landmarks_m()
    trial = mocap.MarkerTrial(bare.landmark_names, np.repeat(rest[None], 10, axis=0), 120.0)
    with pytest.raises(mocap.SimulateError, match="cannot estimate the floor"):
        _detect(bare, trial)


def test_speeds_are_exact_on_a_straight_line() -> None:
    t = np.arange(50) / 120.0
    line = np.stack([1.3 * t, -0.4 * t, 0.2 * t], axis=1)[:, None, :]
    speeds = _contacts.marker_speeds_m_per_s(line, 120.0)
    np.testing.assert_allclose(speeds, np.linalg.norm([1.3, -0.4, 0.2]), rtol=1e-12)


# --- soles fitted to the data -----------------------------------------------------------
# The fitted sole edges are medians over hundreds of flat frames of a rigid fit of three
# markers with 1 mm noise: their heights come within a fraction of a mm of the truth.
SOLE_HEIGHT_ATOL_M = 0.0015
SOLE_TILT_MAX_RAD = np.radians(1.0)
# A foot on the floor, per `sole_heights_m` from noisy targets: 1 mm marker noise moves a
# 3-marker rigid fit's lowest box corner by ~1 mm per frame (median), and the lowest of its
# four corners reaches ~5 mm on the worst frames of a few hundred (the fit's tilt noise
# times the 28 cm box).
SOLE_ON_FLOOR_MEDIAN_ATOL_M = 0.0015
SOLE_ON_FLOOR_MAX_ATOL_M = 0.006


def _sole_bottom_m(sole: _model.Sole) -> tuple[np.ndarray, np.ndarray]:
    """(2, 3) heel and ball bottom points of a contact box and its up axis (segment frame)."""
    turn = mocap.units.quat_to_matrix(np.array(sole.quat))
    sx, _, sz = sole.half_size_m
    local = np.array([[-sx, 0.0, -sz], [sx, 0.0, -sz]])
    return np.array(sole.pos_m) + local @ turn.T, turn[:, 2]


@pytest.mark.parametrize("name", ["walk", "stance"])
def test_soles_are_fitted_where_the_true_sole_is(name: str) -> None:
    # The scenes' feet stand flat with the template's capsule bottom on the floor, so the
    # fitted soles must lie there: on the capsule's bottom, level in the foot frame.
    scene = getattr(synthetic_scenes, name)()
    character = scene.character
    feet = _model.find_feet(character)
    soles = _contacts.fit_soles(character, feet, scene.targets.positions_m, scene.planted,
                                scene.floor_height_m, scene.targets.rate_hz, 0.3,
                                percentile=50.0)
    for foot in feet:
        seg = character.segment(foot.ankle_segment)
        truth_z = float((seg.capsule_ends_m[:, 2] - seg.radius_m).min())
        bottom, up = _sole_bottom_m(soles[seg.name])
        np.testing.assert_allclose(bottom[:, 2], truth_z, atol=SOLE_HEIGHT_ATOL_M)
        assert np.arccos(np.clip(up[2], -1.0, 1.0)) <= SOLE_TILT_MAX_RAD
        # The box runs from the heel marker to the toe marker along the foot.
        rest = {lm.marker: lm.offset_m for lm in character.landmarks if lm.segment == seg.name}
        assert bottom[0, 0] == pytest.approx(min(p[0] for p in rest.values()), abs=0.005)
        assert bottom[1, 0] == pytest.approx(max(p[0] for p in rest.values()), abs=0.005)
        # The toes' box continues the same plane in the toes' frame.
        toes = soles[foot.toe_segment]
        assert toes is not None
        toe_bottom, _ = _sole_bottom_m(toes)
        offset = character.segment(foot.toe_segment).offset_m
        np.testing.assert_allclose(toe_bottom[0] + offset, bottom[1], atol=1e-9)
    heights = _contacts.sole_heights_m(character, feet, soles, scene.targets.positions_m,
                                       scene.floor_height_m)
    on_floor = heights[scene.planted]
    assert abs(np.median(on_floor)) <= SOLE_ON_FLOOR_MEDIAN_ATOL_M
    assert np.abs(on_floor).max() <= SOLE_ON_FLOOR_MAX_ATOL_M


def test_soles_follow_the_markers_not_the_capsule() -> None:
    # The same stance, but the character's foot capsules sit 2 cm too low (as a template's
    # scaled foot can): the fitted soles stay under the markers, at the true floor.
    scene = synthetic_scenes.stance()
    character = scene.character
    low = [s if s.name not in ("l_foot", "r_foot") else
           mocap.Segment(**{**s.__dict__, "capsule_m": s.capsule_ends_m - [0.0, 0.0, 0.02]})
           for s in character.segments]
    wrong = character.with_segments(low)
    feet = _model.find_feet(wrong)
    soles = _contacts.fit_soles(wrong, feet, scene.targets.positions_m, scene.planted,
                                scene.floor_height_m, scene.targets.rate_hz, 0.3,
                                percentile=50.0)
    seg = character.segment("l_foot")
    truth_z = float((seg.capsule_ends_m[:, 2] - seg.radius_m).min())
    bottom, _ = _sole_bottom_m(soles["l_foot"])
    np.testing.assert_allclose(bottom[:, 2], truth_z, atol=SOLE_HEIGHT_ATOL_M)
    default, _ = _sole_bottom_m(_model.default_sole(wrong.segment("l_foot")))
    np.testing.assert_allclose(default[:, 2], truth_z - 0.02, atol=1e-9)  # the contrast


def test_a_foot_without_three_landmarks_keeps_its_capsule_box() -> None:
    scene = synthetic_scenes.stance(duration_s=0.5)
    character = scene.character
    keep = [lm for lm in character.landmarks if lm.marker not in ("LTOE", "LMT5")]
    sparse = character.with_landmarks(keep)
    names = sparse.landmark_names
    cols = [scene.targets.names.index(n) for n in names]
    soles = _contacts.fit_soles(sparse, _model.find_feet(sparse),
                                scene.targets.positions_m[:, cols], scene.planted,
                                scene.floor_height_m, scene.targets.rate_hz, 0.3)
    assert "l_foot" not in soles and "r_foot" in soles


def test_landing_frames_are_the_fast_touchdowns() -> None:
    rate = 120.0
    t = np.arange(120) / rate
    # Left: falls at 2 m/s onto the floor at frame 60; right: comes down at 0.1 m/s.
    left = np.maximum(0.0, 2.0 * (0.5 - t))
    right = np.maximum(0.0, 0.1 * (0.5 - t))
    heights = np.stack([left, right], axis=1)
    land = _contacts.landing_frames(heights, rate, height_m=0.005, speed_m_per_s=0.3)
    hits = np.flatnonzero(land)
    # Around the impact only (the +-25 ms speed reads the fall for 3 frames after it).
    assert hits.size and 56 <= hits.min() and hits.max() <= 66
    assert land[59:62].all()
    slow = _contacts.landing_frames(heights[:, 1:].repeat(2, axis=1), rate, 0.005, 0.3)
    assert not slow.any()
