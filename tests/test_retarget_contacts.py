"""Contact detection, floor estimation and blending of the retarget stage (`retarget._contacts`).

Truth comes from the simulate engineers' planted-truth scenes (`tests/synthetic_scenes.py`):
a walk and a jump whose contacts and floor height are exact by construction.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

import mocap
from retarget import RetargetConfig
from retarget import _contacts as contacts

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic_scenes  # noqa: E402

RATE_HZ = 120.0
# The detector's speeds span +-3 frames; a boundary may move by up to that.
BOUNDARY_FRAMES = 3
# Noise-free landmarks on the template's own geometry: the floor comes out to round-off.
FLOOR_ATOL_M = 1e-9
# With 1 mm marker noise the 5th-percentile planted height sits ~1.6 sigma low.
NOISY_FLOOR_ATOL_M = 0.003
# smootherstep's largest second derivative, 10/sqrt(3).
SMOOTHERSTEP_MAX_CURVATURE = 10.0 / np.sqrt(3.0)


def detect(scene: synthetic_scenes.Scene, positions_m: np.ndarray | None = None,
           config: RetargetConfig | None = None) -> tuple[float, dict[str, np.ndarray]]:
    config = config or RetargetConfig()
    actor = scene.character
    fitted = mocap.landmark_positions(actor, scene.motion) if positions_m is None else positions_m
    left, right = mocap.feet(actor)
    feet = [contacts.make_limb(actor, "left_foot", True, config.left_foot_markers
                               or mocap.contacts.foot_marker_names(actor, left), "l"),
            contacts.make_limb(actor, "right_foot", True, config.right_foot_markers
                               or mocap.contacts.foot_marker_names(actor, right), "r")]
    floor, estimated, masks, _ = contacts.detect_feet_and_floor(
        actor, fitted, RATE_HZ, [f for f in feet if f is not None],
        contact_height_m=config.contact_height_m, release_height_m=config.release_height_m,
        contact_speed_m_per_s=config.contact_speed_m_per_s,
        release_speed_m_per_s=config.release_speed_m_per_s,
        speed_window_s=config.speed_window_s, min_contact_s=config.min_contact_s,
        min_gap_s=config.min_gap_s, floor_height_m=None)
    assert estimated
    return floor, masks


def assert_same_runs(found: np.ndarray, truth: np.ndarray) -> None:
    runs_found, runs_true = contacts.intervals(found), contacts.intervals(truth)
    assert len(runs_found) == len(runs_true), (runs_found, runs_true)
    for (s0, e0), (s1, e1) in zip(runs_found, runs_true, strict=True):
        assert abs(s0 - s1) <= BOUNDARY_FRAMES and abs(e0 - e1) <= BOUNDARY_FRAMES, \
            (runs_found, runs_true)


@pytest.mark.parametrize("make", [synthetic_scenes.walk, synthetic_scenes.jump,
                                  synthetic_scenes.stance], ids=["walk", "jump", "stance"])
def test_contacts_and_floor_match_the_truth(make: object) -> None:
    scene = make()  # type: ignore[operator]
    floor, masks = detect(scene)
    assert floor == pytest.approx(scene.floor_height_m, abs=FLOOR_ATOL_M)
    assert_same_runs(masks["left_foot"], scene.planted[:, 0])
    assert_same_runs(masks["right_foot"], scene.planted[:, 1])


@pytest.mark.parametrize("make", [synthetic_scenes.walk, synthetic_scenes.jump],
                         ids=["walk", "jump"])
def test_detection_survives_marker_noise(make: object) -> None:
    """The scenes' targets carry 1 mm (per axis) noise: contacts and floor hold up."""
    scene = make()  # type: ignore[operator]
    floor, masks = detect(scene, np.asarray(scene.targets.positions_m))
    assert floor == pytest.approx(scene.floor_height_m, abs=NOISY_FLOOR_ATOL_M)
    assert_same_runs(masks["left_foot"], scene.planted[:, 0])
    assert_same_runs(masks["right_foot"], scene.planted[:, 1])


def test_blend_is_smooth_and_bridges() -> None:
    n, nb = 200, 18
    inside = np.zeros((n, 3))
    inside[:, 0] = 1.0  # a constant correction of 1 m on the contacts
    runs = [(40, 60), (80, 100), (170, 180)]
    out = contacts.blend(n, runs, inside, blend_frames=nb, bridge_frames=30)
    for s, e in runs:
        np.testing.assert_array_equal(out[s:e, 0], 1.0)
    np.testing.assert_allclose(out[60:80, 0], 1.0)  # a 20-frame break is bridged
    assert np.all(out[:40 - nb - 1, 0] == 0.0) and np.all(out[100 + nb + 1:170 - nb - 1] == 0.0)
    assert out[100 + nb // 2, 0] == pytest.approx(0.5, abs=0.05)  # ramping out
    curvature = np.max(np.abs(np.diff(out[:, 0], 2)))
    assert curvature <= SMOOTHERSTEP_MAX_CURVATURE / (nb + 1) ** 2 * 1.0001
    # A bridge between two different values is one smootherstep across the break.
    inside[80:100, 0] = -1.0
    out = contacts.blend(n, runs, inside, blend_frames=nb, bridge_frames=30)
    gap = 80 - 60
    assert np.max(np.abs(np.diff(out[59:81, 0], 2))) <= \
        2.0 * SMOOTHERSTEP_MAX_CURVATURE / (gap + 1) ** 2 * 1.0001
    assert np.all(np.diff(out[59:81, 0]) <= 0)
    np.testing.assert_array_equal(contacts.blend(n, [], inside, nb, 30), 0.0)
    # A correction changing during a contact carries on at its rate as the contact ends: the
    # held limb's velocity has no jump.
    inside[:, 0] = 0.002 * np.arange(n)
    out = contacts.blend(n, [(40, 60)], inside, blend_frames=nb, bridge_frames=30)
    velocity = np.diff(out[:, 0])
    assert velocity[58] == pytest.approx(0.002) and velocity[40] == pytest.approx(0.002)
    # Across the contact's ends the velocity changes by no more than the ramp's first step
    # (smootherstep(1 / (nb + 1)) of the value it ramps), not by the rate (0.002).
    first_step = 10.0 / (nb + 1) ** 3 * np.max(np.abs(out[:, 0]))
    assert abs(velocity[59] - velocity[58]) <= first_step
    assert abs(velocity[40] - velocity[39]) <= first_step
    assert first_step < 0.2 * 0.002


def test_spatial_weights_fall_along_the_leg() -> None:
    actor = mocap.human_template()
    limb = contacts.make_limb(actor, "left_foot", True, ("LHEE", "LTOE", "LMT5", "LANK"), "x")
    assert limb is not None and limb.end_segment == "l_foot"
    assert [actor.landmark_names[i] for i in limb.held_markers] == ["LHEE", "LTOE", "LMT5"]
    w = dict(zip(actor.landmark_names, limb.spatial_weight, strict=True))
    assert w["LHEE"] == w["LTOE"] == w["LANK"] == 1.0
    assert w["LKNE"] == pytest.approx(0.5, abs=0.01)  # at knee height, halfway hip to ankle
    assert 0.0 < w["LTHI"] < w["LKNE"] < w["LSHN"] < 1.0
    assert w["LFWT"] == w["RHEE"] == w["LFIN"] == 0.0


def test_hand_contacts_need_stillness_and_support() -> None:
    actor = mocap.human_template()
    hand = contacts.make_limb(actor, "left_hand", False, ("LFIN", "LWRA", "LWRB"), "x")
    assert hand is not None and hand.end_segment == "l_hand"
    n = 240
    t = np.arange(n) / RATE_HZ
    fitted = np.zeros((n, len(actor.landmarks), 3))
    cols = list(hand.markers)
    fitted[:, cols] = np.array([[0.3, 0.3, 0.9], [0.25, 0.3, 0.9], [0.25, 0.32, 0.9]])
    fitted[:60, cols, 0] += 0.5 * (t[:60, None] - t[60])  # arriving, then still
    still_root = np.tile([0.0, 0.0, 0.9], (n, 1))
    moving_root = still_root + np.stack([0.05 * np.sin(2 * np.pi * t), 0 * t, 0 * t], axis=1)
    kwargs = dict(contact_speed_m_per_s=0.2, release_speed_m_per_s=0.4, speed_window_s=0.05,
                  min_gap_s=0.03, hand_min_contact_s=0.3, hand_floor_clearance_m=0.08,
                  hand_support_motion_m=0.05)
    leaning = contacts.detect_hand(fitted, moving_root, RATE_HZ, hand, 0.0, **kwargs)
    assert contacts.intervals(leaning) and abs(contacts.intervals(leaning)[0][0] - 60) <= 4
    assert not contacts.detect_hand(fitted, still_root, RATE_HZ, hand, 0.0, **kwargs).any()
    on_floor = contacts.detect_hand(fitted, still_root, RATE_HZ, hand, 0.85, **kwargs)
    assert on_floor[100:].all()
    brief = fitted.copy()
    brief[100:, cols, 1] += 0.4 * (t[100:, None] - t[100])  # still for only 1/3 s - 1 frame
    assert not contacts.detect_hand(brief, moving_root, RATE_HZ, hand, 0.0,
                                    **{**kwargs, "hand_min_contact_s": 0.35})[:100].any()


# --- hands near the floor (a handstand, a cartwheel, a roll) ----------------------------------

HAND_CLEARANCE_M = 0.08  # RetargetConfig().hand_floor_clearance_m
HAND_RATIO = 1.4  # a toon's arms
HAND_FLOOR_M = -0.02


def _hand_case(actor_z_m: float, target_z_m: float) -> float:
    """The correction of one frame: both hand markers at these heights above the floor."""
    hand = contacts.Limb(name="left_hand", markers=(0, 1), held=(0, 1), end_segment="l_hand",
                         is_foot=False, spatial_weight=np.ones(2))
    fitted = np.zeros((1, 2, 3))
    fitted[..., 2] = HAND_FLOOR_M + actor_z_m
    targets = np.zeros((1, 2, 3))
    targets[..., 2] = HAND_FLOOR_M + target_z_m
    return float(contacts.hand_floor_correction(hand, fitted, targets, HAND_RATIO,
                                                HAND_FLOOR_M, HAND_CLEARANCE_M)[0])


def test_a_hand_on_the_floor_stands_at_the_actors_height_scaled() -> None:
    # The actor's hand 30 mm up (its markers on the back of a hand flat on the floor); the
    # mapping puts the toon's 0.6 m below the floor: it goes to 1.4 x 30 mm up.
    assert _hand_case(0.03, -0.6) == pytest.approx(HAND_RATIO * 0.03 + 0.6, abs=1e-12)
    # ... and a hand the mapping holds above the floor comes down onto it the same way.
    assert _hand_case(0.03, 0.10) == pytest.approx(HAND_RATIO * 0.03 - 0.10, abs=1e-12)


def test_a_hand_far_above_the_floor_is_only_kept_out_of_it() -> None:
    ease = 0.005  # _HAND_BOUND_EASE_M
    # Actor 0.3 m up (beyond 2 x clearance): the targets' hand may be lower than the actor's,
    # scaled, but not lower than 2 x clearance, scaled: lifted by the excess less the ease.
    bound = HAND_RATIO * 2.0 * HAND_CLEARANCE_M
    assert _hand_case(0.3, -0.05) == pytest.approx(bound + 0.05 - ease, abs=1e-12)
    # Above the bound: nothing (exactly 0, so a walk's hands are not touched).
    assert _hand_case(0.3, bound + 0.001) == 0.0
    assert _hand_case(1.0, 0.8) == 0.0
