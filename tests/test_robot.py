"""Issue 13: humanoid robots from the user's own MJCF (the shared Unitree G1).

Many actor segments onto one body (retarget), the model's own checks of what it cannot take
(mocap.io.robot_mjcf), the simulation on the robot's own model with qpos of its nq (planted
truth: targets made by the model's own kinematics from a known joint trajectory), the robot
checks and `robot.npz`.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

import mocap
import retarget
import simulate
from mocap.errors import RetargetError, SimulateError
from mocap.io.character import load_character
from mocap.io.robot_mjcf import load_robot
from pipeline.export_robot import robot_arrays
from tests.test_retarget_stage import FLOOR_M, walking_actor

ROOT = Path(__file__).resolve().parents[1]
G1 = ROOT.parent / "shared" / "robots" / "g1_collision.xml"
needs_g1 = pytest.mark.skipif(not G1.is_file(), reason=f"{G1} is absent")
RATE_HZ = 120.0
# IK on targets the model itself produced (every joint within range) converges to this [m].
IK_EXACT_M = 1e-4
# The physical mapping trails moving targets by its springs' lag and sinks into the floor by
# its soft contacts [m] (millimetres on a slow planted-truth motion).
PHYSICS_FIT_M = 0.01


@pytest.fixture(scope="module")
def walk() -> tuple[mocap.Skeleton, mocap.Motion, np.ndarray]:
    actor, motion, _ = walking_actor()
    return actor, motion, mocap.landmark_positions(actor, motion)


def test_several_actor_segments_onto_one_body_keep_their_offsets(walk: tuple) -> None:
    """A character without neck and head: the head's markers ride on the thorax. With the
    actor's own proportions the ride is rigid, so at rest the head markers sit where the actor's
    do relative to the thorax joint, and the targets are the actor's landmarks."""
    actor, motion, landmarks = walk
    segments = tuple(s for s in actor.segments if s.name not in ("neck", "head"))
    character = mocap.Skeleton("headless", segments)
    out, _ = retarget.run(
        retarget.RetargetInputs(actor, motion, landmarks, None, character),
        retarget.RetargetConfig(segment_map={"head": "thorax"}, floor_height_m=FLOOR_M))
    rest_a = actor.rest_positions_m()
    thorax = rest_a[actor.index("thorax")]
    head = rest_a[actor.index("head")]
    for lm in out.character.landmarks:
        if lm.marker in ("LFHD", "RFHD", "LBHD", "RBHD"):
            assert lm.segment == "thorax"
            own = next(a for a in actor.landmarks if a.marker == lm.marker)
            np.testing.assert_allclose(lm.offset_m, head - thorax + own.offset_m, atol=1e-12)
    # Measured from the thorax joint at the actor's proportions, every target is the actor's
    # own landmark, the head's included (the data, not the robot, says where the head is).
    np.testing.assert_allclose(out.targets.positions_m, landmarks, atol=1e-9)


def test_unmapped_actor_segments_without_markers_are_dropped_with_a_note(
        walk: tuple, caplog: pytest.LogCaptureFixture) -> None:
    actor, motion, landmarks = walk
    segments = tuple(s for s in actor.segments if s.name not in ("neck", "head"))
    with caplog.at_level("INFO", logger="retarget._mapping"):
        retarget.run(retarget.RetargetInputs(actor, motion, landmarks, None,
                                             mocap.Skeleton("headless", segments)),
                     retarget.RetargetConfig(segment_map={"head": "thorax"},
                                             floor_height_m=FLOOR_M))
    assert "'neck'" in caplog.text and "dropped" in caplog.text


@needs_g1
def test_g1_example_maps_onto_existing_bodies() -> None:
    config = tomllib.loads((ROOT / "examples/g1.toml").read_text())
    seg_map = config["retarget"]["segment_map"]
    bodies = set(load_character(G1).segment_names)
    assert set(seg_map.values()) <= bodies
    assert list(seg_map.values()).count("torso_link") == 4  # thorax, head, both clavicles
    retarget.RetargetConfig(**config["retarget"])
    simulate.SimulateConfig(**config["simulate"])


@needs_g1
def test_segment_map_naming_a_missing_body_names_the_file_and_the_choices(
        walk: tuple) -> None:
    actor, motion, landmarks = walk
    g1 = load_character(G1)
    with pytest.raises(RetargetError, match=r"\['torso'\].*'g1_collision' lacks.*torso_link"):
        retarget.run(retarget.RetargetInputs(actor, motion, landmarks, None, g1),
                     retarget.RetargetConfig(segment_map={"thorax": "torso"}))


def _edited(tmp_path: Path, old: str, new: str, name: str = "robot.xml") -> Path:
    text = G1.read_text()
    assert old in text
    path = tmp_path / name
    path.write_text(text.replace(old, new, 1))
    return path


@needs_g1
@pytest.mark.parametrize(("old", "new", "match"), [
    ('<joint name="left_knee_joint" class="knee"/>',
     '<joint name="left_knee_joint" type="slide" axis="0 0 1"/>',
     r"robot\.xml: body 'left_knee_link' has a slide joint 'left_knee_joint'.*make it a "
     r"hinge"),
    ('<joint name="left_knee_joint" class="knee"/>', '<freejoint name="knee_free"/>',
     r"robot\.xml: bodies \['pelvis', 'left_knee_link'\] each have a free joint.*keep the free "
     r"joint of the robot's root"),
    ('<worldbody>', '<asset><mesh name="foot" file="meshes/foot.stl"/></asset><worldbody>',
     r"robot\.xml: mesh 'foot' reads 'meshes/foot.stl', which is not on disk.*put the file "
     r"there"),
])
def test_what_the_robot_path_cannot_take_is_refused_clearly(tmp_path: Path, old: str,
                                                            new: str, match: str) -> None:
    path = _edited(tmp_path, old, new)
    with pytest.raises(RetargetError, match=match):
        load_character(path)
    with pytest.raises(RetargetError, match=match):
        load_robot(path)


@needs_g1
def test_a_mesh_geom_names_its_body(tmp_path: Path) -> None:
    path = _edited(tmp_path, '<geom name="left_foot_box_collision" class="foot_box"/>',
                   '<geom name="sole" type="mesh" mesh="foot"/>')
    path.write_text(path.read_text().replace(
        "<worldbody>", '<asset><mesh name="foot" file="foot.stl"/></asset><worldbody>', 1))
    with pytest.raises(RetargetError, match=r"used by geoms \['sole'\] of bodies "
                                            r"\['left_ankle_roll_link'\]"):
        load_robot(path)


# --- the simulation on the robot's own model, on planted truth ------------------------------

# Bodies the synthetic markers ride on, three per body (a rigid frame each).
MARKED = ("pelvis", "torso_link", "left_hip_yaw_link", "left_knee_link", "left_ankle_roll_link",
          "right_hip_yaw_link", "right_knee_link", "right_ankle_roll_link",
          "left_shoulder_yaw_link", "left_wrist_roll_link", "right_shoulder_yaw_link",
          "right_wrist_roll_link")
OFFSETS_M = np.array([[0.06, 0.0, 0.0], [0.0, 0.06, 0.02], [0.0, -0.05, -0.04]])


def _planted_truth(n_frames: int = 90, elbow_gain: float = 1.0
                   ) -> tuple[mocap.Skeleton, mocap.MarkerTrial, float, np.ndarray]:
    """The G1 with markers on MARKED bodies, and their targets from the model's kinematics of
    a slow knee bend with arm swing (the elbows bend by `elbow_gain` x the knee bend's half),
    feet flat, root lowered to keep the soles on the floor."""
    skeleton = load_character(G1)
    landmarks = tuple(mocap.Landmark(f"{b}_{k}", b, OFFSETS_M[k]) for b in MARKED
                      for k in range(3))
    skeleton = skeleton.with_landmarks(landmarks)
    model = mujoco.MjModel.from_xml_path(str(G1))
    data = mujoco.MjData(model)
    t = np.arange(n_frames) / RATE_HZ
    bend = 0.25 * (1.0 - np.cos(2.0 * np.pi * t / (n_frames / RATE_HZ)))
    qpos = np.tile(model.qpos0, (n_frames, 1))

    def adr(name: str) -> int:
        return int(model.jnt_qposadr[model.joint(name).id])

    for side in ("left", "right"):
        qpos[:, adr(f"{side}_hip_pitch_joint")] = -bend
        qpos[:, adr(f"{side}_knee_joint")] = 2.0 * bend
        qpos[:, adr(f"{side}_ankle_pitch_joint")] = -bend
        qpos[:, adr(f"{side}_elbow_joint")] = 0.5 + elbow_gain * bend
    positions = np.empty((n_frames, len(landmarks), 3))
    sole = np.empty(n_frames)
    rest = mujoco.MjData(model)
    mujoco.mj_kinematics(model, rest)
    for i in range(n_frames):
        data.qpos[:] = qpos[i]
        mujoco.mj_kinematics(model, data)
        sole[i] = data.geom_xpos[model.geom("left_foot_box_collision").id][2]
        for k, lm in enumerate(landmarks):
            b = model.body(lm.segment).id
            # Landmark offsets are in world axes at qpos0.
            local = rest.xmat[b].reshape(3, 3).T @ lm.offset_m
            positions[i, k] = data.xpos[b] + data.xmat[b].reshape(3, 3) @ local
    # Keep the soles where they stood at rest: lower the whole body by the foot's rise.
    drop = sole - sole[0]
    positions[:, :, 2] -= drop[:, None]
    qpos[:, 2] -= drop
    # The foot box's bottom at rest (its centre is `sole`, its half height 8 mm).
    floor = float(sole[0] - 0.008)
    trial = mocap.MarkerTrial(skeleton.landmark_names, positions, RATE_HZ, source="g1 truth")
    return skeleton, trial, floor, qpos


@pytest.fixture(scope="module")
def g1_truth() -> tuple[mocap.Skeleton, mocap.MarkerTrial, float, np.ndarray]:
    if not G1.is_file():
        pytest.skip(f"{G1} is absent")
    return _planted_truth()


def _simulate(truth: tuple, **config: object) -> tuple[simulate.SimulateOutput,
                                                       simulate.SimulateReport]:
    skeleton, trial, floor, _ = truth
    planted = np.ones((trial.n_frames, 2), dtype=bool)
    return simulate.run(
        simulate.SimulateInputs(skeleton, trial, planted=planted, floor_height_m=floor,
                                robot=load_robot(G1)),
        simulate.SimulateConfig(**config))  # type: ignore[arg-type]


@needs_g1
def test_ik_on_the_robot_recovers_the_planted_joint_trajectory(g1_truth: tuple) -> None:
    out, report = _simulate(g1_truth, method="ik", ik_iterations=10)
    model = mujoco.MjModel.from_xml_path(str(G1))
    assert out.qpos.shape == (g1_truth[1].n_frames, model.nq)
    assert report.marker_error_mm.max < IK_EXACT_M * 1000
    # The markers fix every marked body; qpos plays on the user's own model.
    hinge = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    legs = [model.jnt_qposadr[j] for j in hinge if "leg" in model.joint(j).name
            or "knee" in model.joint(j).name or "hip_pitch" in model.joint(j).name]
    np.testing.assert_allclose(out.qpos[:, legs], g1_truth[3][:, legs], atol=1e-3)
    robot = report.to_dict()["robot"]
    assert robot["joint_limits"]["violation_frames"] == 0
    assert out.robot_layout is not None
    assert out.robot_layout["dof_names"] == [model.joint(j).name for j in hinge]


@needs_g1
def test_physics_on_the_robot_keeps_its_own_model_and_stands(g1_truth: tuple) -> None:
    out, report = _simulate(g1_truth)
    model = mujoco.MjModel.from_xml_path(str(G1))
    assert out.qpos.shape[1] == model.nq
    assert report.marker_error_mm.mean < PHYSICS_FIT_M * 1000
    own = mujoco.MjModel.from_xml_string(out.mjcf_xml)
    # The model's own joints, ranges, armature, friction loss and inertias are kept.
    for name in ("left_knee_joint", "waist_pitch_joint", "right_wrist_yaw_joint"):
        a, b = model.joint(name), own.joint(name)
        # MuJoCo writes MJCF numbers with 6 significant digits.
        for field in ("range", "armature", "frictionloss"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=1e-6)
    np.testing.assert_allclose(model.body_mass, own.body_mass[:model.nbody], rtol=1e-6)
    np.testing.assert_allclose(model.body_inertia, own.body_inertia[:model.nbody], rtol=1e-6)
    assert own.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
    robot = report.to_dict()["robot"]
    assert robot["self_penetration_mm"]["self_collision"] == "added"
    assert robot["floor_penetration_mm"]["max"] < 10.0
    assert 0.0 <= robot["torque"]["frames_within_fraction"] <= 1.0
    # The artifact round-trips with its layout.
    back = simulate.SimulateOutput.from_artifact(*out.to_artifact())
    assert back == out


def test_hard_stops_put_a_joint_back_on_its_stop() -> None:
    """A hinge past its stop goes back onto it; its speed away from the range is removed, a
    speed back into it is kept; a joint inside its range is left alone."""
    from simulate._robot_physics import HardStops

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><compiler angle='radian'/><worldbody><body><joint name='a' range='-0.5 0.5'/>"
        "<joint name='b' range='-0.5 0.5'/><joint name='c' range='-0.5 0.5'/>"
        "<geom size='0.1'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    stops = HardStops(np.arange(3), np.arange(3), model.jnt_range)
    data.qpos[:] = [0.7, -0.9, 0.2]
    data.qvel[:] = [3.0, 2.0, -4.0]
    stops.apply(data)
    np.testing.assert_array_equal(data.qpos, [0.5, -0.5, 0.2])
    np.testing.assert_array_equal(data.qvel, [0.0, 2.0, -4.0])
    assert stops.hits == 1



def test_hard_stops_on_hinges_apart_in_qpos() -> None:
    """Hinges that do not follow one another in qpos (read by index, not as a slice) are
    stopped the same way, and the hinge between them is left alone."""
    from simulate._robot_physics import HardStops

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><compiler angle='radian'/><worldbody><body><joint name='a' range='-0.5 0.5'/>"
        "<joint name='b' range='-0.5 0.5'/><joint name='c' range='-0.5 0.5'/>"
        "<geom size='0.1'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    stops = HardStops(np.array([0, 2]), np.array([0, 2]), model.jnt_range[[0, 2]])
    data.qpos[:] = [0.7, -0.9, -0.6]
    data.qvel[:] = [3.0, 2.0, 1.0]
    stops.apply(data)
    np.testing.assert_array_equal(data.qpos, [0.5, -0.9, -0.5])
    np.testing.assert_array_equal(data.qvel, [0.0, 2.0, 1.0])
    data.qpos[:] = [0.5, -0.9, 0.0]
    stops.apply(data)
    assert stops.hits == 1


def test_frame_targets_are_the_schedules_samples() -> None:
    """The per-frame targets computed at once are exactly `Schedule.sample(t, 1)[0]`, with a
    lead and a step lag, at both ends of the trial too."""
    from simulate._physics import Schedule
    from simulate._robot_physics import frame_targets

    rng = np.random.default_rng(13)
    n = 37
    schedule = Schedule(rng.normal(size=(n, 5, 3)), np.ones((n, 5), dtype=bool),
                        np.zeros((n, 2), dtype=bool), 1.0 / 120.0, 0.0123, 1.0)
    expected = np.stack([schedule.sample(t, 1)[0] for t in range(n)])
    np.testing.assert_array_equal(frame_targets(schedule), expected)

@needs_g1
def test_physics_on_the_robot_holds_its_stops_where_targets_ask_beyond() -> None:
    """Planted truth whose elbows bend 0.4 rad past their stop (2.0944 rad): the physical
    mapping takes the elbows onto the stop and no further."""
    truth = _planted_truth(elbow_gain=4.0)
    model = mujoco.MjModel.from_xml_path(str(G1))
    elbow = model.joint("left_elbow_joint")
    assert truth[3][:, elbow.qposadr[0]].max() > elbow.range[1] + 0.3
    out, report = _simulate(truth)
    limits = report.to_dict()["robot"]["joint_limits"]
    assert limits["violation_frames"] == 0 and limits["worst_rad"] == 0.0
    assert out.qpos[:, elbow.qposadr[0]].max() == pytest.approx(elbow.range[1], abs=1e-9)


@needs_g1
def test_sole_pins_hold_the_robots_planted_feet(g1_truth: tuple) -> None:
    """Planted truth, feet flat and still: the sole pins (on by default) hold the soles where
    they touched down; without them the soft friction lets them creep."""
    _, pinned = _simulate(g1_truth)
    _, loose = _simulate(g1_truth, pin_time_constant_s=None)
    with_pins = pinned.to_dict()["robot"]["sole_skate_mm_per_frame"]["mean"]
    without = loose.to_dict()["robot"]["sole_skate_mm_per_frame"]["mean"]
    # Measured 0.035 vs 0.40 mm/frame; a quarter leaves room for solver changes.
    assert with_pins < 0.25 * without


@needs_g1
def test_unknown_keyframe_and_explicit_form_are_refused(g1_truth: tuple) -> None:
    with pytest.raises(SimulateError, match=r"no keyframe 'crouch'.*keyframes: none"):
        _simulate(g1_truth, rest_keyframe="crouch")
    with pytest.raises(SimulateError, match=r"physics_form 'explicit' is not available"):
        _simulate(g1_truth, physics_form="explicit")


def test_robot_arrays_resample_to_the_asked_rate() -> None:
    """Planted truth: a root moving at 1 m/s and a joint at 2 rad/s, linear in time, resample
    exactly; the quaternion stays unit; the speed is the planted one."""
    n = 121
    t = np.arange(n) / RATE_HZ
    qpos = np.zeros((n, 8))
    qpos[:, 0] = t
    qpos[:, 3] = 1.0
    qpos[:, 7] = 2.0 * t
    layout = {"dof_names": ["knee"], "dof_qpos_adr": [7], "root_qpos_adr": 0}
    out = robot_arrays(qpos, layout, RATE_HZ, 50.0)
    assert out["rate_hz"] == 50.0 and out["dof_pos"].shape == (51, 1)
    np.testing.assert_allclose(out["root_pos_m"][:, 0], out["time_s"], atol=1e-12)
    np.testing.assert_allclose(out["dof_pos"][:, 0], 2.0 * out["time_s"], atol=1e-12)
    np.testing.assert_allclose(out["dof_vel"], 2.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(out["root_quat_wxyz"], axis=1), 1.0)
    same = robot_arrays(qpos, layout, RATE_HZ, None)
    np.testing.assert_array_equal(same["dof_pos"][:, 0], qpos[:, 7])
    assert re.fullmatch(r"<U\d+", same["dof_names"].dtype.str)


def test_retarget_config_accepts_several_segments_onto_one() -> None:
    config = retarget.RetargetConfig(segment_map={"thorax": "torso", "head": "torso"},
                                     unmapped_links="child")
    assert dict(config.segment_map) == {"head": "torso", "thorax": "torso"}
    with pytest.raises(mocap.errors.ConfigError, match="unmapped_links"):
        retarget.RetargetConfig(unmapped_links="sideways")
    assert dataclasses.asdict(config)["unmapped_links"] == "child"


def test_settle_pushes_a_penetrating_first_pose_apart() -> None:
    """A first pose with a ball 30 mm into a fixed block (as an IK first frame with a hand in
    the torso): the settle before frame 0 leaves it within the contact's soft margin (1 mm)
    and puts the clock back."""
    from types import SimpleNamespace

    from simulate._robot_physics import SETTLE_S, HardStops, _settle

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><option timestep='0.008333' gravity='0 0 0' integrator='implicitfast'/>"
        "<worldbody><geom type='box' size='0.2 0.2 0.1' pos='0 0 -0.1'/>"
        "<body pos='0 0 0.02'><freejoint/><geom size='0.05' mass='0.25'/></body>"
        "</worldbody></mujoco>")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon and data.contact.dist.min() == pytest.approx(-0.03, abs=1e-6)
    none = np.zeros(0, dtype=int)
    stops = HardStops(none, none, np.zeros((0, 2)))
    _settle(model, data, SimpleNamespace(mocap_ids=none, eq_ids=none), np.zeros((0, 3)),
            np.zeros(0, dtype=bool), stops, round(SETTLE_S / model.opt.timestep))
    mujoco.mj_forward(model, data)
    depth = -data.contact.dist.min() if data.ncon else 0.0
    assert depth < 0.001  # the contact's solimp width (MuJoCo's default)
    assert data.time == 0.0


_BALL_ON_BLOCK = (
    "<mujoco><option timestep='0.008333' gravity='0 0 0' integrator='implicitfast'/>"
    "<worldbody><geom type='box' size='0.2 0.2 0.1' pos='0 0 -0.1' solref='0.01 1'/>"
    "<body pos='0 0 0.0843'><freejoint/><geom size='0.05' mass='0.25' solref='0.01 1'/></body>"
    "</worldbody></mujoco>")


def _deepest_of_a_fall(factor: int) -> float:
    """A ball shot down onto a block at 4 m/s (33 mm a step, as a hand into a hip), 20 frames
    of one step: its deepest contact after any frame [m]."""
    from simulate._robot_physics import DepthRetry, _deepest_m

    model = mujoco.MjModel.from_xml_string(_BALL_ON_BLOCK)
    data = mujoco.MjData(model)
    data.qvel[2] = -4.0
    mujoco.mj_forward(model, data)

    def steps_of(t: int, n_sub: int) -> None:
        for _ in range(n_sub):
            mujoco.mj_step(model, data)

    retry = DepthRetry(model, data, factor) if factor > 1 else None
    deepest = 0.0
    for t in range(20):
        if retry is None:
            steps_of(t, 1)
        else:
            retry.step(steps_of, t, 1)
        deepest = max(deepest, _deepest_m(model, data))
    return deepest


def test_depth_retry_meets_a_fast_contact_shallower() -> None:
    """At one step per frame the ball is first seen deep in the block and the contact (two
    steps' time constant) stops it deeper still; the depth retry steps those frames 4x / 16x
    finer with contacts to match and keeps it within a few mm."""
    coarse = _deepest_of_a_fall(1)
    retried = _deepest_of_a_fall(4)
    # Measured: see the assertion message; the bounds leave room for solver changes.
    assert coarse > 0.02, f"coarse {coarse * 1e3:.1f} mm"
    assert retried < 0.006 and retried < 0.25 * coarse, \
        f"retried {retried * 1e3:.1f} mm vs coarse {coarse * 1e3:.1f} mm"


def test_pin_lock_holds_a_pinned_point_still() -> None:
    """A free ball sliding at (1, 0.5) m/s and rising at 0.2 m/s, its centre pinned: after a
    step and the lock the centre is back where it was horizontally and does not move
    horizontally; its rise, which the pin does not hold, is kept."""
    from simulate._robot_physics import PinLock

    model = mujoco.MjModel.from_xml_string(
        "<mujoco><option timestep='0.008333' gravity='0 0 0'/><worldbody><body pos='0 0 0.1'>"
        "<freejoint/><geom size='0.05' mass='0.25' contype='0' conaffinity='0'/>"
        "<site name='c'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    data.qvel[:3] = [1.0, 0.5, 0.2]
    mujoco.mj_forward(model, data)
    lock = PinLock(model, np.array([model.site("c").id]))
    mujoco.mj_step(model, data)
    lock.apply(data, [True])
    np.testing.assert_allclose(data.qpos[:2], [0.0, 0.0], atol=1e-9)  # the regulariser
    np.testing.assert_allclose(data.qvel[:3], [0.0, 0.0, 0.2], atol=1e-8)
    assert data.qpos[2] == pytest.approx(0.1 + 0.2 * model.opt.timestep, abs=1e-12)
    lock.apply(data, [False])  # nothing pinned: nothing changes
    np.testing.assert_allclose(data.qvel[:3], [0.0, 0.0, 0.2], atol=1e-8)


def _branch_arm(wall: bool) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A 1 m link on a hinge about z (range +-3 rad) with a marker site at its tip; with
    `wall`, a box where the link lies at angle 0.2 rad."""
    box = ("<geom type='box' size='0.05 0.05 0.05' pos='0.7 0.14 0'/>" if wall else "")
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><compiler angle='radian'/><option gravity='0 0 0'/><worldbody>" + box +
        "<body><joint name='a' axis='0 0 1' range='-3 3'/>"
        "<geom type='capsule' fromto='0.1 0 0 1 0 0' size='0.02'/>"
        "<site name='tip' pos='1 0 0'/></body></worldbody></mujoco>")
    return model, mujoco.MjData(model)


@pytest.mark.parametrize(("start", "wall", "expected"), [
    (2.9, False, 0.2),   # the wrong branch, 2.7 rad away, fits worse: put onto the IK angle
    (0.5, False, 0.5),   # 0.3 rad away (< BRANCH_RAD): left to the springs
    (2.9, True, 2.9),    # the IK angle lies in the box: not put there
])
def test_branch_check_puts_a_limb_on_the_wrong_branch_back(start: float, wall: bool,
                                                           expected: float) -> None:
    """Planted truth: the target is the tip at 0.2 rad; the check (from the IK pose 0.2 rad)
    moves the hinge onto it only where it is more than `BRANCH_RAD` away and the move drives
    no contact deep."""
    from simulate._ik import IKSolver
    from simulate._robot_physics import BRANCH_RAD, BranchCheck, HardStops

    model, data = _branch_arm(wall)
    data.qpos[0], data.qvel[0] = start, 1.0
    target = np.array([[np.cos(0.2), np.sin(0.2), 0.0]])
    solver = IKSolver(model, np.array([model.site("tip").id]), np.ones(1), 1e-6)
    check = BranchCheck(model, data, solver, HardStops([0], [0], model.jnt_range),
                        target[None], np.ones((1, 1), dtype=bool), np.array([0.2]))
    check.check(0)
    assert abs(start - 0.2) > BRANCH_RAD or expected == start
    # The IK's 4 Gauss-Newton steps from the planted pose stay on it to 1e-6 rad.
    assert data.qpos[0] == pytest.approx(expected, abs=1e-6)
    assert data.qvel[0] == (0.0 if expected != start else 1.0)
