"""The retarget stage: mapping onto characters, holding the actor's contacts, the contract.

The synthetic actors here are built so their contacts are exact: legs (and a resting arm) come
from a two-bone IK that pins the ankle (the wrist) at its foothold (its spot on a table) with
the foot (the hand) at a fixed world orientation, so the true skate is zero; the pelvis walks,
sways and turns over the planted feet. The floor is not at z = 0, as in CMU trials.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import mocap
import retarget
from mocap.errors import ConfigError, RetargetError
from mocap.io.artifact import load_json, load_npz, save_json, save_npz
from mocap.io.character import load_character
from mocap.io.mjcf_character import character_from_mjcf
from mocap.units import axis_angle_to_quat, matrix_to_quat

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic_scenes  # noqa: E402  (the simulate engineers' planted-truth scenes)

RATE_HZ = 120.0
FLOOR_M = -0.03  # the synthetic floor (CMU floors are off z = 0 too)

# The identity and uniform scalings are exact maps: only float64 round-off remains.
IDENTITY_ATOL_M = 1e-6  # the bound; round-off is ~1e-15 m
EXACT_ATOL_M = 1e-9
# A correction "zero" to round-off [mm].
ZERO_CORRECTION_MM = 1e-6
# The contact bounds for the character's planted-foot targets.
SKATE_MAX_M_PER_FRAME = 1e-3
PENETRATION_MAX_M = 0.005
FLOAT_MAX_M = 0.010
# Contact boundaries are found within this many frames (the speed window is +-3 frames).
STANCE_BOUNDARY_FRAMES = 3
# A held foot of an exactly planted actor moves by round-off only [m/frame].
HELD_STILL_M_PER_FRAME = 1e-9
# MuJoCo's XML keeps 6 significant digits: micrometres.
XML_ATOL_M = 1e-5
# smootherstep's largest second derivative is 10/sqrt(3) = 5.77 (per unit step, per ramp^2).
SMOOTHERSTEP_MAX_CURVATURE = 10.0 / np.sqrt(3.0)


# --- synthetic actors -------------------------------------------------------------------------

def smootherstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (u * (6.0 * u - 15.0) + 10.0)


def aim(rest_bone: np.ndarray, rest_hint: np.ndarray, bone: np.ndarray, hint: np.ndarray
        ) -> np.ndarray:
    """(T, 3, 3) world rotations taking a rest bone direction to `bone`, the rest hint (the way
    the joint bends) to the part of `hint` across the bone."""
    def frame(b: np.ndarray, h: np.ndarray) -> np.ndarray:
        b = b / np.linalg.norm(b, axis=-1, keepdims=True)
        h = h - np.sum(h * b, axis=-1, keepdims=True) * b
        h = h / np.linalg.norm(h, axis=-1, keepdims=True)
        return np.stack([b, h, np.cross(b, h)], axis=-1)
    return frame(bone, hint) @ np.swapaxes(frame(rest_bone[None], rest_hint[None]), -1, -2)


def two_bone(base: np.ndarray, target: np.ndarray, l1: float, l2: float, bend: np.ndarray
             ) -> np.ndarray:
    """(T, 3) middle joint (knee, elbow) reaching `target` from `base`, bent towards `bend`."""
    d = target - base
    dist = np.linalg.norm(d, axis=1)
    assert np.all(dist < l1 + l2 - 1e-3), "synthetic limb cannot reach its target"
    u = d / dist[:, None]
    n = bend - np.sum(bend * u, axis=1, keepdims=True) * u
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = (l1**2 + dist**2 - l2**2) / (2.0 * l1 * dist)
    return base + l1 * (a[:, None] * u + np.sqrt(1.0 - a**2)[:, None] * n)


def synthetic_actor() -> mocap.Skeleton:
    """A human of proportions other than the template's, with CMU landmarks."""
    return mocap.human_template(1.68, 70.0, name="synthetic actor").scaled(
        {"l_thigh": 1.04, "r_thigh": 1.04, "l_upperarm": 0.97, "r_upperarm": 0.97,
         "head": 0.95})


def sole_height_m(actor: mocap.Skeleton, segments: tuple[str, ...]) -> float:
    rest = actor.rest_positions_m()
    return min(float((rest[actor.index(s)] + actor.segment(s).capsule_ends_m)[:, 2].min()
                     - actor.segment(s).radius_m) for s in segments)


def set_world_rotation(q: np.ndarray, actor: mocap.Skeleton, motion: mocap.Motion,
                       segment: str, world: np.ndarray) -> np.ndarray:
    """q with `segment`'s local rotation set so its world rotation is `world` (parent from
    the forward kinematics of `motion`)."""
    parent = mocap.forward_kinematics(actor, motion).rotations[:, actor.index(
        actor.segment(segment).parent)]
    q = q.copy()
    q[:, actor.index(segment)] = matrix_to_quat(np.swapaxes(parent, 1, 2) @ world)
    return q


def leg_ik(actor: mocap.Skeleton, q: np.ndarray, root: np.ndarray, side: str,
           ankle: np.ndarray) -> np.ndarray:
    """Legs reaching `ankle` (T, 3), knee forward, foot flat facing +X."""
    motion = mocap.Motion(RATE_HZ, actor.segment_names, root, q)
    poses = mocap.forward_kinematics(actor, motion)
    hip = poses.positions_m[:, actor.index(f"{side}_thigh")]
    forward = poses.rotations[:, 0, :, 0]
    l1 = float(np.linalg.norm(actor.segment(f"{side}_thigh").end_m))
    l2 = float(np.linalg.norm(actor.segment(f"{side}_shank").end_m))
    knee = two_bone(hip, ankle, l1, l2, forward)
    down, ahead = np.array([0.0, 0.0, -1.0]), np.array([1.0, 0.0, 0.0])
    n = len(root)
    for seg, world in ((f"{side}_thigh", aim(down, ahead, knee - hip, forward)),
                       (f"{side}_shank", aim(down, ahead, ankle - knee, forward)),
                       (f"{side}_foot", np.tile(np.eye(3), (n, 1, 1)))):
        q = set_world_rotation(q, actor, mocap.Motion(RATE_HZ, actor.segment_names, root, q),
                               seg, world)
    return q


def walking_actor(duration_s: float = 2.5, yaw_rad: float = 0.25
                  ) -> tuple[mocap.Skeleton, mocap.Motion, np.ndarray]:
    """A walk at 0.8 m/s turning the pelvis by +-yaw_rad: (actor, motion, (T, 2) stance)."""
    actor = synthetic_actor()
    names = actor.segment_names
    n = int(round(duration_s * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    stride, cycle, half_stance, lift = 0.8, 1.0, 0.3, 0.08
    root = np.stack([stride * t + 0.1, 0.02 * np.sin(2 * np.pi * t),
                     0.80 + 0.01 * np.cos(4 * np.pi * t)], axis=1)
    q = np.zeros((n, len(names), 4))
    q[..., 0] = 1.0
    q[:, 0] = axis_angle_to_quat(np.stack(
        [0.03 * np.sin(2 * np.pi * t + 0.5), np.zeros(n), yaw_rad * np.sin(2 * np.pi * t)], 1))
    rng = np.random.default_rng(0)
    for seg, amp in (("lumbar", 0.05), ("thorax", 0.05), ("neck", 0.1), ("head", 0.1)):
        phase = rng.uniform(0.0, 2.0 * np.pi, 3)
        q[:, actor.index(seg)] = axis_angle_to_quat(amp * np.sin(2 * np.pi * t[:, None] + phase))
    for side, sign in (("l", 1.0), ("r", -1.0)):
        swing = 0.4 * sign * np.sin(2 * np.pi * t)
        q[:, actor.index(f"{side}_upperarm")] = axis_angle_to_quat(
            np.stack([-sign * 1.3 * np.ones(n), swing, np.zeros(n)], 1))
        q[:, actor.index(f"{side}_forearm")] = axis_angle_to_quat(
            np.stack([np.zeros(n), np.zeros(n), -sign * (0.3 + 0.2 * np.sin(2 * np.pi * t))], 1))
    rest = actor.rest_positions_m()
    stance = np.zeros((n, 2), dtype=bool)
    for k, (side, offset) in enumerate((("l", 0.0), ("r", 0.5 * cycle))):
        foot = actor.index(f"{side}_foot")
        ankle_z = FLOOR_M + rest[foot][2] - sole_height_m(actor, (f"{side}_foot", f"{side}_toes"))
        tt = t - offset
        step = np.floor((tt + half_stance) / cycle)
        local = tt - step * cycle
        stance[:, k] = local <= half_stance
        x_plant = stride * (step * cycle + offset) + 0.1
        u = (local - half_stance) / (cycle - 2 * half_stance)
        ankle = np.stack([
            np.where(stance[:, k], x_plant, x_plant + stride * smootherstep(u)),
            np.full(n, rest[foot][1]),
            ankle_z + np.where(stance[:, k], 0.0, lift * np.sin(np.pi * np.clip(u, 0, 1)))], 1)
        q = leg_ik(actor, q, root, side, ankle)
    return actor, mocap.Motion(RATE_HZ, names, root, q), stance


def leaning_actor(duration_s: float = 2.5) -> tuple[mocap.Skeleton, mocap.Motion, np.ndarray]:
    """Standing, both feet planted, the left hand resting on a table from 0.6 s to 1.9 s while
    the body sways 8 cm under it: (actor, motion, (T,) hand-at-rest truth)."""
    actor = synthetic_actor()
    names = actor.segment_names
    n = int(round(duration_s * RATE_HZ))
    t = np.arange(n) / RATE_HZ
    rest = actor.rest_positions_m()
    sway = 0.04 * np.sin(2 * np.pi * t / 1.3)
    root = np.stack([sway, 0.5 * sway, np.full(n, rest[0][2] + FLOOR_M - 0.05)], 1)
    q = np.zeros((n, len(names), 4))
    q[..., 0] = 1.0
    q[:, actor.index("thorax")] = axis_angle_to_quat(np.stack(
        [np.zeros(n), 0.2 + 0.05 * np.sin(2 * np.pi * t / 1.7), np.zeros(n)], 1))
    q[:, actor.index("r_upperarm")] = axis_angle_to_quat(np.tile([1.3, 0.0, 0.0], (n, 1)))
    for side in "lr":
        foot = actor.index(f"{side}_foot")
        ankle = np.tile([rest[foot][0], rest[foot][1], FLOOR_M + rest[foot][2]
                         - sole_height_m(actor, (f"{side}_foot", f"{side}_toes"))], (n, 1))
        q = leg_ik(actor, q, root, side, ankle)
    # Left arm: the wrist goes from beside the hip to a spot on the table and back.
    motion = mocap.Motion(RATE_HZ, names, root, q)
    poses = mocap.forward_kinematics(actor, motion)
    shoulder = poses.positions_m[:, actor.index("l_upperarm")]
    l1 = float(np.linalg.norm(actor.segment("l_upperarm").end_m))
    l2 = float(np.linalg.norm(actor.segment("l_forearm").end_m))
    table = np.array([0.35, 0.30, 0.92])
    hanging = shoulder[0] + np.array([0.05, 0.12, -0.45])
    on, off = 0.6, 1.9
    reach = smootherstep((t - 0.1) / (on - 0.1)) * (1 - smootherstep((t - off) / 0.5))
    wrist = hanging + reach[:, None] * (table - hanging)
    elbow = two_bone(shoulder, wrist, l1, l2, np.tile([-0.3, 0.3, -1.0], (n, 1)))
    left, down = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, -1.0])
    hint = np.broadcast_to(down, elbow.shape)
    for seg, world in (("l_upperarm", aim(left, down, elbow - shoulder, hint)),
                       ("l_forearm", aim(left, down, wrist - elbow, hint)),
                       ("l_hand", np.tile(aim(left, down, np.array([[1.0, 0.3, -0.2]]),
                                              np.array([[0.0, 0.0, -1.0]])), (n, 1, 1)))):
        q = set_world_rotation(q, actor, mocap.Motion(RATE_HZ, names, root, q), seg, world)
    return actor, mocap.Motion(RATE_HZ, names, root, q), (t >= on) & (t < off)


@pytest.fixture(scope="module")
def walk() -> tuple[mocap.Skeleton, mocap.Motion, np.ndarray, np.ndarray]:
    actor, motion, stance = walking_actor()
    return actor, motion, mocap.landmark_positions(actor, motion), stance


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def retarget_onto(actor: mocap.Skeleton, motion: mocap.Motion, landmarks: np.ndarray,
                  character: retarget.CharacterSpec | mocap.Skeleton | str,
                  trial: mocap.MarkerTrial | None = None, **config: object
                  ) -> tuple[retarget.RetargetOutput, retarget.RetargetReport]:
    if isinstance(character, str):
        character = load_character(character)
    return retarget.run(retarget.RetargetInputs(actor, motion, landmarks, trial, character),
                        retarget.RetargetConfig(**config))  # type: ignore[arg-type]


# The markers on each foot (LANK sits on the shank, which turns about the planted foot).
FOOT_MARKERS = (("LHEE", "LTOE", "LMT5"), ("RHEE", "RTOE", "RMT5"))


def columns(skeleton: mocap.Skeleton, markers: tuple[str, ...]) -> list[int]:
    return [skeleton.landmark_names.index(m) for m in markers]


# --- the identity and uniform scalings ---------------------------------------------------------

def test_the_actor_character_is_the_identity(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    out, report = retarget_onto(actor, motion, landmarks, "actor")
    assert report.limbs["left_foot"].contacts >= 2 and report.limbs["right_foot"].contacts >= 2
    np.testing.assert_allclose(out.targets.positions_m, landmarks, rtol=0, atol=IDENTITY_ATOL_M)
    assert np.max(np.abs(out.targets.positions_m - landmarks)) < EXACT_ATOL_M
    assert report.max_correction_mm < ZERO_CORRECTION_MM
    assert report.leg_ratio == 1.0 and set(report.segment_ratios.values()) == {1.0}
    np.testing.assert_allclose(out.motion.root_position_m, motion.root_position_m, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(out.motion.joint_rotations * motion.joint_rotations,
                                             axis=-1)), 1.0, atol=1e-12)
    assert out.character.landmarks == actor.landmarks
    assert out.targets.names == actor.landmark_names


def uniform(factor: float) -> retarget.CharacterSpec:
    return retarget.character_from_toml(f'name = "x{factor}"\n[scale]\nall = {factor}\n')


@pytest.mark.parametrize("floor_m", [None, 0.25])
def test_uniform_2x_scales_about_the_ground_under_the_pelvis(walk: tuple,
                                                             floor_m: float | None) -> None:
    """Targets = g0 + 2 (landmarks - g0), g0 = (pelvis x, pelvis y at frame 0, floor height):
    the whole capture scaled about one ground point, so travel and root height double and a
    planted foot stays planted: the hold ("follow") adds nothing. (The "fixed" hold also
    removes the actor's own slip, which this walk has as its feet leave the floor; see the
    next test for a capture without any.)"""
    actor, motion, landmarks, _ = walk
    out, report = retarget_onto(actor, motion, landmarks, uniform(2.0), floor_height_m=floor_m)
    floor = FLOOR_M if floor_m is None else floor_m
    assert out.floor_height_m == pytest.approx(floor, abs=1e-12)
    g0 = np.array([motion.root_position_m[0, 0], motion.root_position_m[0, 1], floor])
    np.testing.assert_allclose(out.targets.positions_m, g0 + 2.0 * (landmarks - g0),
                               rtol=0, atol=EXACT_ATOL_M)
    np.testing.assert_allclose(out.motion.root_position_m, g0 + 2.0 * (motion.root_position_m - g0),
                               atol=EXACT_ATOL_M)
    assert report.leg_ratio == 2.0
    assert report.limbs["left_foot"].contacts >= 2
    assert report.max_correction_mm < ZERO_CORRECTION_MM


@pytest.mark.parametrize("character", ["actor", "child", "giant"])
def test_fixed_hold_adds_nothing_where_the_feet_do_not_move(character: str) -> None:
    """On a capture whose feet never move (both planted throughout), holding them at one spot
    is what the uniform mapping already does: the correction is zero."""
    scene = synthetic_scenes.stance()
    landmarks = mocap.landmark_positions(scene.character, scene.motion)
    out, report = retarget_onto(scene.character, scene.motion, landmarks, character,
                                contact_anchor="fixed")
    assert out.planted.all()
    assert report.max_correction_mm < ZERO_CORRECTION_MM
    factor = {"actor": 1.0, "child": 0.6, "giant": 1.8}[character]
    g0 = np.array([*scene.motion.root_position_m[0, :2], scene.floor_height_m])
    np.testing.assert_allclose(out.targets.positions_m, g0 + factor * (landmarks - g0),
                               atol=EXACT_ATOL_M)


# --- severe proportion changes: contacts kept ---------------------------------------------------

CLOWN = retarget.CharacterSpec("clown", scale_by_group={"legs": 0.6, "feet": 2.5, "torso": 1.5})


def foot_lift_m(out: retarget.RetargetOutput, markers: tuple[str, ...]) -> np.ndarray:
    """(T,) lowest foot marker's height above the floor minus its rest height above the
    character's sole: 0 for a flat foot on the floor (independent of the stage's own metric)."""
    character = out.character
    foot = character.landmark(markers[0]).segment
    sole = sole_height_m(character, (foot, foot.replace("foot", "toes")))
    heights = np.array([character.rest_landmarks_m()[character.landmark_names.index(m)][2] - sole
                        for m in markers])
    z = out.targets.positions_m[:, columns(character, markers), 2]
    return np.min(z - out.floor_height_m - heights, axis=1)


def stance_skate_m(out: retarget.RetargetOutput, markers: tuple[str, ...],
                   stance: np.ndarray) -> np.ndarray:
    """Horizontal per-frame travel of each foot marker target over the true stance frames."""
    xy = out.targets.positions_m[:, columns(out.character, markers), :2]
    both = stance[1:] & stance[:-1]
    return np.linalg.norm(np.diff(xy, axis=0), axis=-1)[both]


@pytest.mark.parametrize("anchor", ["follow", "fixed"])
@pytest.mark.parametrize("character", ["child", "giant", "toon", CLOWN],
                         ids=["child", "giant", "toon", "clown"])
def test_planted_feet_stay_planted_on_the_floor(walk: tuple, character: object,
                                                anchor: str) -> None:
    actor, motion, landmarks, stance = walk
    out, report = retarget_onto(actor, motion, landmarks, character,  # type: ignore[arg-type]
                                contact_anchor=anchor)
    for k, markers in enumerate(FOOT_MARKERS):
        found, true = out.planted[:, k], stance[:, k]
        # The stance is found to within the speed window (touch-down has a vertical speed).
        assert np.count_nonzero(found != true) <= 4 * STANCE_BOUNDARY_FRAMES
        # The bounds, over every frame that is or looks planted ...
        planted = found | true
        skate = stance_skate_m(out, markers, planted)
        lift = foot_lift_m(out, markers)[planted]
        assert skate.max() < SKATE_MAX_M_PER_FRAME
        assert lift.min() > -PENETRATION_MAX_M and lift.max() < FLOAT_MAX_M
        # ... and where the actor's foot is still and the stage knows it, so is the character's.
        assert stance_skate_m(out, markers, found & true).max() < HELD_STILL_M_PER_FRAME
        limb = report.limbs[("left_foot", "right_foot")[k]]
        assert limb.skate_max_mm_per_frame < 1.0
        assert limb.max_penetration_mm < 5.0 and limb.max_float_mm < 10.0


def test_without_the_hold_the_clown_skates_and_sinks(walk: tuple) -> None:
    """The test above can fail: the plain mapping of a clown slides its planted feet and puts
    them into the floor."""
    actor, motion, landmarks, stance = walk
    out, report = retarget_onto(actor, motion, landmarks, CLOWN, correct_contacts=False)
    skate = stance_skate_m(out, FOOT_MARKERS[0], stance[:, 0])
    lift = foot_lift_m(out, FOOT_MARKERS[0])[stance[:, 0]]
    assert skate.max() > SKATE_MAX_M_PER_FRAME
    assert lift.min() < -PENETRATION_MAX_M or lift.max() > FLOAT_MAX_M
    assert report.max_correction_mm == 0.0
    assert report.limbs["left_foot"].uncorrected_skate_max_mm_per_frame > 1.0


@pytest.mark.parametrize("anchor", ["follow", "fixed"])
def test_the_hold_blends_in_and_out_smoothly(walk: tuple, anchor: str) -> None:
    """The correction has bounded second differences (what cancelling the mapped foot's own
    acceleration needs, plus a smootherstep ramp of its size over the blend), and the
    corrected foot accelerates and jerks no more than the plain mapping's."""
    actor, motion, landmarks, _ = walk
    out, report = retarget_onto(actor, motion, landmarks, CLOWN, contact_anchor=anchor)
    plain, _ = retarget_onto(actor, motion, landmarks, CLOWN, correct_contacts=False,
                             contact_anchor=anchor)
    cols = columns(actor, FOOT_MARKERS[0])
    held, mapped = out.targets.positions_m[:, cols], plain.targets.positions_m[:, cols]
    correction = held - mapped
    size = np.max(np.linalg.norm(correction, axis=-1))
    assert size == pytest.approx(report.limbs["left_foot"].max_correction_mm / 1000, rel=1e-9)
    assert size > 0.01  # there is something to blend
    blend_frames = round(retarget.RetargetConfig().blend_s * RATE_HZ)
    ramp_bound = SMOOTHERSTEP_MAX_CURVATURE * size / (blend_frames + 1) ** 2

    def peak(x: np.ndarray, order: int) -> float:
        return float(np.max(np.abs(np.diff(x, order, axis=0))))

    assert peak(correction, 2) <= peak(mapped, 2) + ramp_bound
    assert peak(held, 2) <= 1.02 * peak(mapped, 2)
    assert peak(held, 3) <= 1.05 * peak(mapped, 3)


def test_a_resting_hand_is_found_and_held() -> None:
    actor, motion, resting = leaning_actor()
    landmarks = mocap.landmark_positions(actor, motion)
    out, report = retarget_onto(actor, motion, landmarks, "toon", contact_anchor="fixed")
    found = out.hand_contact[:, 0]
    assert not out.hand_contact[:, 1].any()  # the right arm hangs still beside a moving body
    # The hand slows down smoothly onto the table: found within 0.1 s of the truth.
    (start, stop), = [(s, e) for s, e in [_runs(found)[0]]]
    (t_start, t_stop), = [_runs(resting)[0]]
    assert len(_runs(found)) == 1
    assert abs(start - t_start) <= 0.1 * RATE_HZ and abs(stop - t_stop) <= 0.1 * RATE_HZ
    assert out.planted.all()
    hand = ("LFIN",)  # the marker on the hand (the wrist markers turn with the forearm)
    both = resting[1:] & resting[:-1]
    held = np.linalg.norm(np.diff(out.targets.positions_m[:, columns(actor, hand)], axis=0),
                          axis=-1)[both]
    plain, _ = retarget_onto(actor, motion, landmarks, "toon", correct_contacts=False)
    drift = np.linalg.norm(np.diff(plain.targets.positions_m[:, columns(actor, hand)], axis=0),
                           axis=-1)[both]
    assert held.max() < 1e-6
    assert drift.max() > 0.3e-3  # long toon arms on a shrunk world: the plain hand slides
    assert report.limbs["left_hand"].contacts == 1
    out_off, _ = retarget_onto(actor, motion, landmarks, "toon", detect_hand_contacts=False)
    assert not out_off.hand_contact.any()


# --- characters with their own skeletons --------------------------------------------------------

def renamed_mjcf(skeleton: mocap.Skeleton) -> tuple[str, dict[str, str]]:
    from mocap.io.mjcf import skeleton_to_mjcf_xml

    xml = skeleton_to_mjcf_xml(skeleton.with_landmarks(()))
    names = {n: f"body_{n.upper()}" for n in skeleton.segment_names}
    for old, new in names.items():
        xml = xml.replace(f'<body name="{old}"', f'<body name="{new}"')
    return xml, names


def test_an_mjcf_copy_of_the_actor_is_the_identity(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    xml, names = renamed_mjcf(actor)
    character = character_from_mjcf(xml)
    out, _ = retarget_onto(actor, motion, landmarks, character, segment_map=names)
    np.testing.assert_allclose(out.targets.positions_m, landmarks, atol=XML_ATOL_M)
    assert out.character.landmark("LHEE").segment == "body_L_FOOT"


def test_extra_character_segments_keep_their_rest_pose(walk: tuple) -> None:
    """A character with a root of its own above the pelvis and an extra link in the spine:
    the unmatched segments turn with what the actor drives, and the targets are the actor's."""
    actor, motion, landmarks, _ = walk
    pelvis = actor.segment("pelvis")
    base = mocap.Segment("base", None, pelvis.offset_m - [0, 0, 0.1], [0, 0, 0.1],
                         mocap.JointType.FREE)
    segments = [base, dataclasses.replace(pelvis, parent="base", offset_m=[0, 0, 0.1],
                                          joint=mocap.JointType.BALL)]
    for seg in actor.segments[1:]:
        if seg.name == "lumbar":  # split the lumbar bone in two
            half = seg.end_m / 2
            segments += [dataclasses.replace(seg, end_m=half),
                         dataclasses.replace(seg, name="lumbar2", parent="lumbar", offset_m=half,
                                             end_m=half)]
        elif seg.name == "thorax":
            segments.append(dataclasses.replace(seg, parent="lumbar2",
                                                offset_m=seg.offset_m / 2))
        else:
            segments.append(seg)
    character = mocap.Skeleton("extra", tuple(segments))
    out, report = retarget_onto(actor, motion, landmarks, character, floor_height_m=FLOOR_M)
    assert report.leg_ratio == pytest.approx(1.0, abs=1e-12)
    # lumbar2 turns with the lumbar, so the thorax joint lands where the actor's is.
    np.testing.assert_allclose(out.targets.positions_m, landmarks, atol=EXACT_ATOL_M)
    assert report.segment_ratios["lumbar"] == pytest.approx(1.0)
    poses = mocap.forward_kinematics(out.character, out.motion)
    np.testing.assert_allclose(poses.rotations[:, out.character.index("base")],
                               mocap.forward_kinematics(actor, motion).rotations[:, 0],
                               atol=1e-12)
    np.testing.assert_allclose(poses.rotations[:, out.character.index("lumbar2")],
                               poses.rotations[:, out.character.index("lumbar")], atol=1e-12)


def test_an_unmapped_segment_lists_the_candidates(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    xml, names = renamed_mjcf(actor)
    character = character_from_mjcf(xml)
    partial = {k: v for k, v in names.items() if k != "l_shank"}
    with pytest.raises(RetargetError) as err:
        retarget_onto(actor, motion, landmarks, character, segment_map=partial)
    message = str(err.value)
    assert "actor segment 'l_shank' carries landmarks ['LSHN', 'LANK']" in message
    assert "segment_map" in message and "likely: ['body_L_SHANK'," in message
    assert "candidates: body_HEAD" in message
    with pytest.raises(RetargetError, match="actor segments \\['knee'\\].*lacks"):
        retarget_onto(actor, motion, landmarks, character, segment_map={**names, "knee": "x"})
    with pytest.raises(RetargetError, match="character segments \\['nowhere'\\]"):
        retarget_onto(actor, motion, landmarks, character,
                      segment_map={**names, "pelvis": "nowhere"})


def test_a_differently_built_humanoid_is_posed_like_the_actor(walk: tuple) -> None:
    """An A-posed MJCF humanoid with other names and fewer segments: each mapped bone points
    where the actor's does, landmarks keep their place along the bone at its length ratio, and
    the root travels by the leg-length ratio."""
    from test_retarget_characters import MINI_HUMANOID, MINI_MAP

    actor, motion, landmarks, _ = walk
    character = character_from_mjcf(MINI_HUMANOID)
    out, report = retarget_onto(actor, motion, landmarks, character, segment_map=MINI_MAP,
                                correct_contacts=False)
    a_poses = mocap.forward_kinematics(actor, motion)
    c_poses = mocap.forward_kinematics(out.character, out.motion)
    for a_seg, a_child, c_seg, c_child in (("l_upperarm", "l_forearm", "luparm", "lloarm"),
                                           ("r_shank", "r_foot", "rshin", "rfoot"),
                                           ("r_clavicle", "r_upperarm", "rcollar", "ruparm")):
        bone_a = (a_poses.positions_m[:, actor.index(a_child)]
                  - a_poses.positions_m[:, actor.index(a_seg)])
        bone_c = (c_poses.positions_m[:, out.character.index(c_child)]
                  - c_poses.positions_m[:, out.character.index(c_seg)])
        ratio = np.linalg.norm(bone_c, axis=1) / np.linalg.norm(bone_a, axis=1)
        np.testing.assert_allclose(ratio, report.segment_ratios[c_seg], rtol=1e-12)
        np.testing.assert_allclose(bone_c / np.linalg.norm(bone_c, axis=1, keepdims=True),
                                   bone_a / np.linalg.norm(bone_a, axis=1, keepdims=True),
                                   atol=1e-12)
    assert report.segment_ratios["luparm"] == pytest.approx(np.hypot(0.2, 0.2) / 0.29 / 0.96
                                                            / 0.97)
    # Targets are the character's own landmarks under its kinematic motion.
    np.testing.assert_allclose(mocap.landmark_positions(out.character, out.motion),
                               out.targets.positions_m, atol=EXACT_ATOL_M)
    # Each landmark sits as far from its segment's joint as the actor's, times the ratio.
    i = actor.landmark_names.index("LELB")
    a_dist = np.linalg.norm(landmarks[:, i] - a_poses.positions_m[:, actor.index("l_upperarm")],
                            axis=1)
    c_dist = np.linalg.norm(out.targets.positions_m[:, i]
                            - c_poses.positions_m[:, out.character.index("luparm")], axis=1)
    np.testing.assert_allclose(c_dist, report.segment_ratios["luparm"] * a_dist, rtol=1e-12)
    travel_a = motion.root_position_m[-1, :2] - motion.root_position_m[0, :2]
    travel_c = out.motion.root_position_m[-1, :2] - out.motion.root_position_m[0, :2]
    np.testing.assert_allclose(travel_c, report.leg_ratio * travel_a, atol=EXACT_ATOL_M)
    # The mini humanoid's hips stand 1.0 - 0.02 m above its soles.
    actor_leg = actor.rest_positions_m()[0][2] - sole_height_m(actor, actor.segment_names)
    assert report.leg_ratio == pytest.approx(0.98 / actor_leg, rel=1e-12)


# --- the stage contract -------------------------------------------------------------------------

def test_output_artifact_round_trip(tmp_path: Path, walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    trial = mocap.MarkerTrial(actor.landmark_names, landmarks, RATE_HZ, source="synthetic")
    out, _ = retarget_onto(actor, motion, landmarks, "toon", trial=trial)
    arrays, doc = out.to_artifact()
    assert all(np.asarray(v).dtype != object for v in arrays.values())
    json.dumps(doc, allow_nan=False)
    assert retarget.RetargetOutput.from_artifact(arrays, doc) == out
    save_npz(tmp_path / "a.npz", arrays)
    save_json(tmp_path / "a.json", doc)
    back = retarget.RetargetOutput.from_artifact(load_npz(tmp_path / "a.npz"),
                                                 load_json(tmp_path / "a.json"))
    assert back == out
    changed = dataclasses.replace(out, floor_height_m=out.floor_height_m + 1e-9)
    assert changed != out
    with pytest.raises(RetargetError, match="schema"):
        retarget.RetargetOutput.from_artifact(arrays, {**doc, "schema": 99})


def test_report_is_json_and_complete(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    _, report = retarget_onto(actor, motion, landmarks, "giant")
    doc = json.loads(json.dumps(report.to_dict(), allow_nan=False))
    assert doc["status"] == "ok" and doc["character"] == "giant"
    assert doc["leg_ratio"] == pytest.approx(1.8)
    assert set(doc["limbs"]) == {"left_foot", "right_foot", "left_hand", "right_hand"}
    assert doc["floor_estimated"] is True and doc["floor_height_m"] == pytest.approx(FLOOR_M)
    left = doc["limbs"]["left_foot"]
    assert left["contacts"] == 3 and 1.3 < left["contact_s"] < 1.7


def test_config_is_json_and_validated() -> None:
    config = retarget.RetargetConfig(segment_map={"pelvis": "hips"}, floor_height_m=0)
    doc = dataclasses.asdict(config)
    assert json.loads(json.dumps(doc))["segment_map"] == {"pelvis": "hips"}
    assert doc["floor_height_m"] == 0.0
    with pytest.raises(TypeError):
        config.segment_map["thorax"] = "chest"  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.blend_s = 1.0  # type: ignore[misc]
    for bad, match in (({"contact_anchor": "glue"}, "one of \\['fixed', 'follow'\\]"),
                       ({"blend_s": 0.0}, "blend_s must be a finite number > 0"),
                       ({"bridge_s": -1.0}, "bridge_s must be a finite number >= 0"),
                       ({"floor_height_m": float("nan")}, "floor_height_m must be a finite"),
                       ({"release_height_m": 0.01}, "hysteresis"),
                       ({"release_speed_m_per_s": 0.1}, "hysteresis"),
                       ({"hand_release_speed_m_per_s": 0.01}, "hysteresis"),
                       ({"left_foot_markers": "LHEE"}, "tuple of marker names"),
                       ({"left_foot_markers": ("LHEE", "LHEE")}, "duplicates"),
                       ({"segment_map": {"l_foot": "", "r_foot": "foot"}}, "segment_map must map"),
                       ({"segment_map": {"l_foot": 3}}, "segment_map must map"),
                       ({"correct_contacts": 1}, "true or false")):
        with pytest.raises(ConfigError, match=match):
            retarget.RetargetConfig(**bad)  # type: ignore[arg-type]


def test_inputs_are_checked(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    spec = load_character("child")
    with pytest.raises(RetargetError, match="must be \\(T, M, 3\\)"):
        retarget.RetargetInputs(actor, motion, landmarks[:-1], None, spec)
    with pytest.raises(RetargetError, match="no frames"):
        retarget.RetargetInputs(actor, motion.frames(0, 0), landmarks[:0], None, spec)
    broken = landmarks.copy()
    broken[5, actor.landmark_names.index("LKNE")] = np.nan
    with pytest.raises(RetargetError, match="NaN.*\\['LKNE'\\]"):
        retarget.RetargetInputs(actor, motion, broken, None, spec)
    short = mocap.MarkerTrial(actor.landmark_names, landmarks[:10], RATE_HZ)
    with pytest.raises(RetargetError, match="10 frames"):
        retarget.RetargetInputs(actor, motion, landmarks, short, spec)
    with pytest.raises(RetargetError, match="CharacterSpec or a Skeleton"):
        retarget.RetargetInputs(actor, motion, landmarks, None, "child")  # type: ignore[arg-type]
    other = mocap.Motion(RATE_HZ, motion.segment_names[:-1], motion.root_position_m,
                         motion.joint_rotations[:, :-1])
    with pytest.raises(RetargetError, match="actor_motion: motion segments do not match"):
        retarget.RetargetInputs(actor, other, landmarks, None, spec)
    moved = landmarks + np.array([0.0, 0.0, 0.02])
    with pytest.raises(RetargetError, match="20.0 mm from the actor's forward kinematics"):
        retarget_onto(actor, motion, moved, "child")
    with pytest.raises(RetargetError, match="markers \\['LHEEL'\\].*set left_foot_markers=\\(\\)"):
        retarget_onto(actor, motion, landmarks, "child", left_foot_markers=("LHEEL",))


# The planted uneven actor: its right hip this far above the left, as the estimate fitted
# c3d.org's test1 with its moving right finger drafted onto the right thigh (253 mm).
RAISED_HIP_M = 0.15
# Its right thigh marker wobbles this far about its landmark in the trial, as a marker fitted
# onto a segment it does not move with (sample_02's RFA3 on the thigh: 73 mm median).
WOBBLE_M = 0.05


def test_an_actor_that_does_not_stand_is_refused_naming_the_file_legs_and_markers() -> None:
    standing = synthetic_actor()
    thigh = standing.segment("r_thigh")
    actor = standing.with_segments(
        dataclasses.replace(s, offset_m=s.offset_m + np.array([0.0, 0.0, RAISED_HIP_M]))
        if s.name == thigh.name else s for s in standing.segments)
    n = 60
    q = np.zeros((n, len(actor.segments), 4))
    q[..., 0] = 1.0
    motion = mocap.Motion(RATE_HZ, actor.segment_names, np.tile([0.0, 0.0, 1.0], (n, 1)), q)
    landmarks = mocap.landmark_positions(actor, motion)
    observed = landmarks.copy()
    rng = np.random.default_rng(7)
    wobble = rng.normal(size=(n, 3))
    observed[:, actor.landmark_names.index("RTHI")] += \
        WOBBLE_M * wobble / np.linalg.norm(wobble, axis=1, keepdims=True)
    trial = mocap.MarkerTrial(actor.landmark_names, observed, RATE_HZ, "planted/uneven.c3d")
    with pytest.raises(RetargetError) as caught:
        retarget_onto(actor, motion, landmarks, "child", trial=trial)
    message = str(caught.value)
    assert message.startswith("planted/uneven.c3d: the actor's rest pose does not stand")
    # The legs' joint heights say which hip is high; the marker is named with its segment.
    hip_z = actor.rest_positions_m()[actor.index("r_thigh"), 2]
    assert f"right: r_thigh {hip_z:.3f}" in message
    assert f"RTHI on 'r_thigh' {WOBBLE_M * 1000:.0f} mm" in message
    assert "RKNE" not in message.split("landmarks by more than")[1]
    # The same actor, standing, is retargeted with the same trial.
    retarget_onto(standing, motion, mocap.landmark_positions(standing, motion), "child",
                  trial=trial)


def test_no_contact_markers_means_no_hold(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    out, report = retarget_onto(actor, motion, landmarks, "toon", left_foot_markers=(),
                                right_foot_markers=(), floor_height_m=FLOOR_M)
    assert report.status == retarget.Status.NO_FOOT_CONTACTS.value
    assert not out.planted.any() and report.max_correction_mm == 0.0
    assert report.floor_estimated is False


def test_observed_follows_the_trial(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    names = [n for n in actor.landmark_names if n != "RFIN"]
    positions = landmarks[:, [actor.landmark_names.index(n) for n in names]].copy()
    positions[10:20, names.index("LKNE")] = np.nan
    trial = mocap.MarkerTrial(tuple(reversed(names)), positions[:, ::-1], RATE_HZ)
    out, _ = retarget_onto(actor, motion, landmarks, "child", trial=trial)
    observed = np.ones((motion.n_frames, len(actor.landmarks)), dtype=bool)
    observed[10:20, actor.landmark_names.index("LKNE")] = False
    observed[:, actor.landmark_names.index("RFIN")] = False
    np.testing.assert_array_equal(out.observed, observed)
    assert not out.observed.flags.writeable and not out.planted.flags.writeable


def test_run_is_pure_and_repeatable(walk: tuple) -> None:
    actor, motion, landmarks, _ = walk
    before = landmarks.copy()
    first, report1 = retarget_onto(actor, motion, landmarks, "toon")
    second, report2 = retarget_onto(actor, motion, landmarks, "toon")
    np.testing.assert_array_equal(landmarks, before)
    assert first == second and report1.to_dict() == report2.to_dict()


# --- a real capture ------------------------------------------------------------------------------

CMU = Path(__file__).resolve().parents[1] / "examples" / "data" / "cmu"
# ASF bone -> our segment, where one corresponds.
ASF_NAMES = {"root": "pelvis", "lowerback": "lumbar", "thorax": "thorax", "lowerneck": "neck",
             "head": "head"}
for _side in "lr":
    ASF_NAMES.update({f"{_side}femur": f"{_side}_thigh", f"{_side}tibia": f"{_side}_shank",
                      f"{_side}foot": f"{_side}_foot", f"{_side}toes": f"{_side}_toes",
                      f"{_side}clavicle": f"{_side}_clavicle",
                      f"{_side}humerus": f"{_side}_upperarm",
                      f"{_side}radius": f"{_side}_forearm", f"{_side}hand": f"{_side}_hand"})


@pytest.fixture(scope="module")
def cmu_actor() -> tuple[mocap.Skeleton, mocap.Motion, np.ndarray, mocap.MarkerTrial]:
    """CMU 01_01 with the Vicon solve shipped with it as the actor: the ASF skeleton (renamed),
    the AMC motion, and each marker's median position on its segment as its landmark."""
    from mocap.io.asf_amc import asf_amc_to_skeleton_motion, read_amc, read_asf
    from mocap.io.c3d import read_c3d

    asf = read_asf(CMU / "01.asf")
    skeleton, motion = asf_amc_to_skeleton_motion(asf, read_amc(CMU / "01_01.amc", asf))
    segments = tuple(dataclasses.replace(
        s, name=ASF_NAMES.get(s.name, s.name),
        parent=None if s.parent is None else ASF_NAMES.get(s.parent, s.parent))
        for s in skeleton.segments)
    skeleton = mocap.Skeleton("cmu 01", segments)
    motion = mocap.Motion(motion.rate_hz, skeleton.segment_names, motion.root_position_m,
                          motion.joint_rotations)
    marker_set, trial = mocap.load_marker_set("cmu").fit_to_trial(read_c3d(CMU / "01_01.c3d"))
    poses = mocap.forward_kinematics(skeleton, motion)
    landmarks = []
    for spec in marker_set.markers:
        j = skeleton.index(spec.segment)
        seen = trial.positions_m[:, trial.index(spec.name)]
        ok = trial.visible()[:, trial.index(spec.name)]
        local = np.einsum("tji,tj->ti", poses.rotations[ok, j],
                          seen[ok] - poses.positions_m[ok, j])
        landmarks.append(mocap.Landmark(spec.name, spec.segment, np.median(local, axis=0)))
    skeleton = skeleton.with_landmarks(landmarks)
    return skeleton, motion, mocap.landmark_positions(skeleton, motion), trial


def test_real_capture(cmu_actor: tuple) -> None:
    """On CMU 01_01 (jumps and a turn), with its real contacts: the identity and a uniform
    scaling stay exact, and the fixed hold keeps the toon's planted feet far stiller than the
    actor's own, with corrections of centimetres, not more."""
    actor, motion, landmarks, trial = cmu_actor
    same, report = retarget_onto(actor, motion, landmarks, "actor", trial=trial)
    np.testing.assert_allclose(same.targets.positions_m, landmarks, atol=IDENTITY_ATOL_M)
    for foot in ("left_foot", "right_foot"):
        limb = report.limbs[foot]
        assert 5 <= limb.contacts <= 40 and 0.4 < limb.contact_s / motion.duration_s < 0.95
    assert not same.observed.all() and same.observed.mean() > 0.9  # the C3D has gaps
    giant, giant_report = retarget_onto(actor, motion, landmarks, "giant")
    g0 = np.array([*motion.root_position_m[0, :2], giant.floor_height_m])
    np.testing.assert_allclose(giant.targets.positions_m, g0 + 1.8 * (landmarks - g0),
                               atol=EXACT_ATOL_M)
    assert giant_report.max_correction_mm < ZERO_CORRECTION_MM
    toon, toon_report = retarget_onto(actor, motion, landmarks, "toon", trial=trial,
                                      contact_anchor="fixed")
    for foot in ("left_foot", "right_foot"):
        limb = toon_report.limbs[foot]
        assert limb.skate_mean_mm_per_frame < 0.5 * report.limbs[foot].skate_mean_mm_per_frame
    assert toon_report.max_correction_mm < 100.0
    assert np.all(np.isfinite(toon.targets.positions_m))
