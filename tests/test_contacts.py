"""The shared contact and foot rules (`mocap.contacts`): feet from the tree, soles, speeds,
hysteresis, runs and planted heights."""

from __future__ import annotations

import numpy as np
import pytest

import mocap
from mocap import contacts

RATE_HZ = 120.0


def test_feet_of_the_template_are_its_foot_and_toes() -> None:
    left, right = contacts.feet(mocap.human_template())
    assert (left.side, left.segments, left.ankle_segment, left.toe_segment) == (
        "left", ("l_foot", "l_toes"), "l_foot", "l_toes")
    assert (left.heel_marker, left.toe_marker) == ("LHEE", "LTOE")
    assert (right.segments, right.heel_marker) == (("r_foot", "r_toes"), "RHEE")


def test_feet_without_toes_reach_to_the_foot_end() -> None:
    template = mocap.human_template()
    keep = [s for s in template.segments if s.name not in ("l_toes", "r_toes")]
    bare = mocap.Skeleton("no toes", tuple(keep),
                          tuple(lm for lm in template.landmarks if lm.segment in
                                {s.name for s in keep}))
    left, _ = contacts.feet(bare)
    assert left.segments == ("l_foot",) and left.toe_segment == "l_foot"
    np.testing.assert_allclose(left.toe_offset_m, template.segment("l_foot").end_m)


def test_feet_need_a_leaf_on_each_side() -> None:
    template = mocap.human_template()
    half = mocap.Skeleton("half", tuple(s for s in template.segments
                                        if not s.name.startswith("r_")))
    with pytest.raises(mocap.SkeletonError, match="right side"):
        contacts.feet(half)


def test_sole_height_is_the_lowest_capsule_point() -> None:
    template = mocap.human_template()
    rest = template.rest_positions_m()
    bottoms = template.rest_bottoms_m()
    for j, s in enumerate(template.segments):
        assert bottoms[j] == (rest[j] + s.capsule_ends_m)[:, 2].min() - s.radius_m
    assert template.sole_height_m() == pytest.approx(0.0, abs=1e-12)
    assert template.sole_height_m(["l_shank"]) == bottoms[template.index("l_shank")]
    assert template.sole_height_m(template.subtree_names("l_foot")) == pytest.approx(0.0,
                                                                                     abs=1e-12)
    with pytest.raises(mocap.SkeletonError, match="no segment"):
        template.sole_height_m(["nope"])


def test_hysteresis_does_not_chatter() -> None:
    rng = np.random.default_rng(0)
    speed = np.concatenate([np.full(50, 0.05), np.linspace(0.05, 0.6, 50), np.full(50, 0.6)])
    noisy = speed + rng.normal(0.0, 0.03, speed.size)
    plain = contacts.intervals(noisy < 0.2)
    held = contacts.intervals(contacts.hysteresis(noisy < 0.2, noisy < 0.4))
    assert len(plain) > 1  # a single threshold flickers where the speed crosses it
    assert len(held) == 1 and held[0][0] == 0
    assert 50 + 50 * (0.4 - 0.05) / 0.55 - 10 < held[0][1] < 50 + 50 * (0.4 - 0.05) / 0.55 + 10


def test_intervals_and_clean() -> None:
    mask = np.array([1, 1, 0, 1, 1, 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1], dtype=bool)
    assert contacts.intervals(mask) == [(0, 2), (3, 6), (9, 10), (13, 17)]
    assert contacts.intervals(np.zeros(4, dtype=bool)) == []
    # The 1-frame break closes; the lone frame 9 is too short a contact.
    cleaned = contacts.clean(mask, min_frames=3, min_gap_frames=2)
    assert contacts.intervals(cleaned) == [(0, 6), (13, 17)]


def test_speeds() -> None:
    t = np.arange(40) / RATE_HZ
    moving = np.stack([0.5 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)[:, None, :]
    np.testing.assert_allclose(contacts.speeds_m_per_s(moving, RATE_HZ, 0.05), 0.5, rtol=1e-12)
    np.testing.assert_allclose(contacts.still_speeds_m_per_s(moving, RATE_HZ, 0.05), 0.5,
                               rtol=1e-12)
    # At rest, then moving from frame 20: the central speed smears the start, the smaller of
    # the one-sided speeds does not.
    start = np.where(np.arange(40)[:, None] < 20, 0.0, moving[:, 0] - moving[20, 0])[:, None]
    central = contacts.speeds_m_per_s(start, RATE_HZ, 0.05)[:, 0]
    still = contacts.still_speeds_m_per_s(start, RATE_HZ, 0.05)[:, 0]
    assert central[18] > 0 and central[20] > 0
    assert np.all(still[:21] == 0.0) and still[24] == pytest.approx(0.5)


def test_planted_height_is_a_low_percentile_of_the_slow_frames() -> None:
    z = np.concatenate([np.full(100, 0.05), np.linspace(0.05, 0.30, 50)])[:, None]
    speed = np.concatenate([np.zeros(100), np.full(50, 1.0)])[:, None]
    assert contacts.planted_heights_m(z, speed, 0.2)[0] == pytest.approx(0.05)
    # Too few slow frames: all frames count.
    few = np.concatenate([np.zeros(5), np.full(145, 1.0)])[:, None]
    assert contacts.planted_heights_m(z, few, 0.2)[0] == pytest.approx(np.percentile(z, 5))


def test_foot_markers_come_from_the_skeleton() -> None:
    # The CMU template's feet: the markers on each foot, then the ankle marker; the shin
    # marker half-way up the shank is not one.
    actor = mocap.human_template()
    left, right = mocap.feet(actor)
    assert mocap.contacts.foot_marker_names(actor, left) == ("LHEE", "LTOE", "LMT5", "LANK")
    assert mocap.contacts.foot_marker_names(actor, right) == ("RHEE", "RTOE", "RMT5", "RANK")


def test_hand_markers_come_from_the_skeleton() -> None:
    actor = mocap.human_template()
    assert mocap.contacts.hand_segments(actor) == ("l_hand", "r_hand")
    assert mocap.contacts.end_marker_names(actor, "l_hand") == ("LFIN", "LWRA", "LWRB")
    assert mocap.contacts.end_marker_names(actor, "r_hand") == ("RFIN", "RWRA", "RWRB")
    # A lower-body actor's hands carry no markers: no hand contacts, no error.
    legs_only = mocap.Skeleton(actor.name, actor.segments,
                               tuple(lm for lm in actor.landmarks
                                     if lm.segment in {"pelvis", "l_thigh", "l_shank", "l_foot",
                                                       "r_thigh", "r_shank", "r_foot"}))
    assert mocap.contacts.end_marker_names(legs_only, "l_hand") == ()


def test_toes_are_one_decision_for_both_feet() -> None:
    # CMU 85_02's estimate put the actor's left toe joint 52 mm above the sole (the right's:
    # 22 mm); 2.5% of its height is 45 mm, and the left foot lost its toes (and its sole box).
    import dataclasses

    template = mocap.human_template()
    raise_m = 0.035
    segments = tuple(
        dataclasses.replace(s, offset_m=s.offset_m + np.array([0.0, 0.0, raise_m]))
        if s.name == "l_toes" else s for s in template.segments)
    lopsided = mocap.Skeleton("lopsided", segments, template.landmarks)
    joints, sole = lopsided.rest_positions_m(), float(lopsided.rest_bottoms_m().min())
    assert joints[lopsided.index("l_toes"), 2] - sole > 0.025 * lopsided.height_m()
    left, right = contacts.feet(lopsided)
    assert left.segments == ("l_foot", "l_toes") and right.segments == ("r_foot", "r_toes")
    assert left.heel_marker == "LHEE"
