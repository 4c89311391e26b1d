"""The simulate stage on synthetic scenes with planted truth (issue 4): a walk with known
contacts, a straight-leg stance and a jump, each with 1 mm marker noise and a floor off z = 0.

Both methods run on the same data and are measured by the same metrics, so the comparisons
(skate, jitter) are between the physical mapping and per-frame IK on identical input.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import synthetic_scenes

import mocap
import simulate

# --- tolerances (the acceptance numbers, and why the others are what they are) -----
MARKER_ERROR_MEAN_MAX_MM = 5.0  # issue: mean marker error <= 5 mm with 1 mm noise
# Distance to the noise-free landmarks: the motion itself, not the noise (1 mm per axis noise
# alone puts a perfect fit 1.6 mm from the targets).
TRUTH_ERROR_MEAN_MAX_MM = 2.5
KNEE_STRAIGHT_TOL_DEG = 2.0  # issue: within 2 deg of full extension when the data's is straight
SKATE_MAX_MM_PER_FRAME = 1.0  # issue
SKATE_RATIO_TO_IK_MAX = 0.5  # issue: at most half the IK mode's skate
# issue: no penetration beyond the metric's 5 mm tolerance, the jump's flat-footed landing at
# 1.4 m/s included (with MuJoCo's default contact impedance it sank ~5 mm for a frame; the
# nearly hard contacts, solimp 0.999, hold it).
# A stance whose targets all drift 0.2 mm/frame (60 mm in 3 s): MuJoCo's friction alone lets
# the planted feet go with them (measured 60 of 60 mm), the sole pins hold them (measured
# 10 mm: the pins yield a little to the dozens of marker springs pulling the body along).
PINNED_DRIFT_MAX_FRACTION = 0.25
UNPINNED_DRIFT_MIN_FRACTION = 0.9
# A 0.5 m target jump: the other landmarks stay within this of the truth once it is over.
TELEPORT_RECOVERED_ERROR_MM = 5.0


def knee_angles_deg(character: mocap.Skeleton, motion: mocap.Motion) -> np.ndarray:
    """(T, 2) left / right knee extension [deg] from joint centres (180 = straight)."""
    p = mocap.forward_kinematics(character, motion).positions_m
    n = character.segment_names
    out = []
    for s in "lr":
        hip, knee, ankle = (p[:, n.index(f"{s}_{seg}")] for seg in ("thigh", "shank", "foot"))
        u, v = hip - knee, ankle - knee
        cos = np.sum(u * v, -1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.stack(out, axis=1)


class Runs:
    """One scene mapped by physics and by IK (computed once per module)."""

    def __init__(self, scene: synthetic_scenes.Scene) -> None:
        self.scene = scene
        inputs = simulate.SimulateInputs(scene.character, scene.targets)
        self.physics = simulate.run(inputs, simulate.SimulateConfig())
        self.ik = simulate.run(inputs, simulate.SimulateConfig(method="ik"))
        self.clean = mocap.landmark_positions(scene.character, scene.motion)


@pytest.fixture(scope="module")
def runs() -> dict[str, Runs]:
    return {name: Runs(getattr(synthetic_scenes, name)()) for name in ("walk", "stance", "jump")}


SCENES = ["walk", "stance", "jump"]


@pytest.mark.parametrize("name", SCENES)
def test_marker_error_within_5_mm(runs: dict[str, Runs], name: str) -> None:
    r = runs[name]
    out, report = r.physics
    assert report.status == "ok"
    assert report.marker_error_mm.mean <= MARKER_ERROR_MEAN_MAX_MM
    truth_mm = np.linalg.norm(out.landmarks_m - r.clean, axis=-1).mean() * mocap.units.MM_PER_M
    assert truth_mm <= TRUTH_ERROR_MEAN_MAX_MM
    assert report.floor_source == "estimated" and report.planted_source == "detected"
    assert report.floor_height_m == pytest.approx(r.scene.floor_height_m, abs=0.002)


@pytest.mark.parametrize("name", ["stance", "jump"])
def test_knee_reaches_full_extension_when_the_data_is_straight(runs: dict[str, Runs],
                                                               name: str) -> None:
    r = runs[name]
    straight = r.scene.straight_knee_frames
    knees = knee_angles_deg(r.scene.character, r.physics[0].motion)
    # Each stretch of straight-leg frames reaches full extension...
    edges = np.flatnonzero(np.diff(np.concatenate([[0], straight.astype(int), [0]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        assert knees[start:stop].max(axis=0).min() >= 180.0 - KNEE_STRAIGHT_TOL_DEG
    # ... and the standing frames of the stance stay there (the rest-pose servo does not
    # bias a straight knee: it pulls towards straight).
    if name == "stance":
        assert np.median(knees[straight]) >= 180.0 - KNEE_STRAIGHT_TOL_DEG
    reach = r.physics[1].limb_reach_deg["left_knee"]
    assert reach.output_joint_deg >= 180.0 - KNEE_STRAIGHT_TOL_DEG
    assert reach.data_markers_deg is not None and reach.output_markers_deg is not None
    assert abs(reach.output_markers_deg - reach.data_markers_deg) <= KNEE_STRAIGHT_TOL_DEG


@pytest.mark.parametrize("name", SCENES)
def test_planted_feet_skate_less_than_half_of_ik(runs: dict[str, Runs], name: str) -> None:
    physics, ik = runs[name].physics[1], runs[name].ik[1]
    assert physics.skate_mm_per_frame.mean <= SKATE_MAX_MM_PER_FRAME
    assert physics.skate_mm_per_frame.mean <= SKATE_RATIO_TO_IK_MAX * ik.skate_mm_per_frame.mean
    assert physics.skate_weighted_mm_per_frame < ik.skate_weighted_mm_per_frame


@pytest.mark.parametrize("name", SCENES)
def test_body_filters_marker_noise(runs: dict[str, Runs], name: str) -> None:
    physics, ik = runs[name].physics[1], runs[name].ik[1]
    assert physics.jitter_m_per_s3 <= ik.jitter_m_per_s3
    assert physics.jitter_m_per_s3 < physics.data_jitter_m_per_s3


@pytest.mark.parametrize("name", SCENES)
def test_no_floor_penetration(runs: dict[str, Runs], name: str) -> None:
    report = runs[name].physics[1]
    assert report.penetration_mm.max == 0.0
    assert report.floating_mm.p95 == 0.0


def test_pins_hold_planted_feet_against_drifting_targets() -> None:
    scene = synthetic_scenes.stance(duration_s=3.0)
    positions = np.array(scene.targets.positions_m)
    n = positions.shape[0]
    drift_m = 0.0002 * np.arange(n)
    positions[..., 0] += drift_m[:, None]  # the whole capture slides forwards
    targets = mocap.MarkerTrial(scene.targets.names, positions, scene.targets.rate_hz)
    inputs = simulate.SimulateInputs(scene.character, targets, planted=scene.planted,
                                     floor_height_m=scene.floor_height_m)
    ankle = scene.character.index("l_foot")
    start = 60  # once the first pins hold (0.5 s in)

    def foot_drift(config: simulate.SimulateConfig) -> float:
        out, _ = simulate.run(inputs, config)
        x = out.joint_positions_m[:, ankle, 0]
        return float(x[-1] - x[start])

    target_drift = float(drift_m[-1] - drift_m[start])
    pinned = foot_drift(simulate.SimulateConfig())
    friction_only = foot_drift(simulate.SimulateConfig(pin_time_constant_s=None))
    assert abs(pinned) <= PINNED_DRIFT_MAX_FRACTION * target_drift
    assert friction_only >= UNPINNED_DRIFT_MIN_FRACTION * target_drift  # the contrast


def test_two_runs_are_bit_identical(runs: dict[str, Runs]) -> None:
    scene = runs["walk"].scene
    again = simulate.run(simulate.SimulateInputs(scene.character, scene.targets),
                         simulate.SimulateConfig())[0]
    first = runs["walk"].physics[0]
    assert np.array_equal(again.qpos, first.qpos)
    assert again == first


def test_a_target_teleporting_half_a_metre_does_not_blow_up() -> None:
    scene = synthetic_scenes.walk(duration_s=1.5)
    positions = np.array(scene.targets.positions_m)
    knee = scene.character.landmark_names.index("LKNE")
    positions[60:70, knee, 0] += 0.5  # away for 10 frames, then back
    positions[120:, knee, 2] += 0.5  # and away for good
    targets = mocap.MarkerTrial(scene.targets.names, positions, scene.targets.rate_hz)
    out, report = simulate.run(simulate.SimulateInputs(scene.character, targets),
                               simulate.SimulateConfig())
    assert np.all(np.isfinite(out.qpos))
    clean = mocap.landmark_positions(scene.character, scene.motion)
    others = np.arange(len(scene.character.landmarks)) != knee
    err_mm = np.linalg.norm(out.landmarks_m - clean, axis=-1)[:, others] * mocap.units.MM_PER_M
    assert err_mm[85:120].mean() <= TELEPORT_RECOVERED_ERROR_MM  # recovered after the blip
    # The knee never folds backwards (hyperextension) or collapses.
    knees = knee_angles_deg(scene.character, out.motion)
    signed = np.array(out.motion.joint_rotations[:, scene.character.index("l_shank")])
    assert np.all(2.0 * np.arctan2(signed[:, 2], signed[:, 0]) > -np.radians(5.0))
    assert knees.min() > 60.0
    assert report.frames_per_s > 0.0


def test_occluded_and_zero_weight_markers_do_not_pull() -> None:
    scene = synthetic_scenes.walk(duration_s=1.0)
    positions = np.array(scene.targets.positions_m)
    names = scene.character.landmark_names
    positions[30:70, names.index("LWRA")] = np.nan  # a gap
    positions[:, names.index("RFIN")] = np.nan  # never seen
    targets = mocap.MarkerTrial(names, positions, scene.targets.rate_hz)
    inputs = simulate.SimulateInputs(scene.character, targets, marker_weights={"LFHD": 0.0})
    out, report = simulate.run(inputs, simulate.SimulateConfig())
    assert report.marker_error_mm.mean <= MARKER_ERROR_MEAN_MAX_MM
    assert set(report.unpulled_landmarks) == {"RFIN", "LFHD"}
    assert np.isnan(out.targets_m[40, names.index("LWRA")]).all()
    clean = mocap.landmark_positions(scene.character, scene.motion)
    gap_err = np.linalg.norm(out.landmarks_m[30:70, names.index("LWRA")]
                             - clean[30:70, names.index("LWRA")], axis=-1)
    assert gap_err.mean() * mocap.units.MM_PER_M < 10.0  # the wrist follows its neighbours


def test_given_contacts_and_floor_are_used() -> None:
    scene = synthetic_scenes.stance(duration_s=0.5)
    inputs = simulate.SimulateInputs(scene.character, scene.targets, planted=scene.planted,
                                     floor_height_m=scene.floor_height_m)
    out, report = simulate.run(inputs, simulate.SimulateConfig())
    assert (report.floor_source, report.planted_source) == ("input", "input")
    assert np.array_equal(out.planted, scene.planted)
    assert out.floor_height_m == scene.floor_height_m


def test_explicit_form_maps_too() -> None:
    scene = synthetic_scenes.stance()
    inputs = simulate.SimulateInputs(scene.character, scene.targets)
    _, report = simulate.run(inputs, simulate.SimulateConfig(physics_form="explicit"))
    assert report.physics_form == "explicit" and report.steps_per_frame == 8
    assert report.marker_error_mm.mean <= MARKER_ERROR_MEAN_MAX_MM
    assert report.penetration_mm.max == 0.0


def test_artifact_round_trip_and_json_report(runs: dict[str, Runs]) -> None:
    out, report = runs["jump"].physics
    arrays, doc = out.to_artifact()
    assert all(np.asarray(a).dtype != object for a in arrays.values())
    for key in ("qpos", "segment_names", "joint_positions_m", "landmarks_m", "targets_m",
                "marker_names", "rate_hz", "planted"):
        assert key in arrays
    n = out.motion.n_frames
    assert arrays["qpos"].shape[0] == n and arrays["planted"].shape == (n, 2)
    assert arrays["joint_positions_m"].shape == (n, len(out.motion.segment_names), 3)
    assert "<mujoco" in doc["mjcf_xml"]
    assert simulate.SimulateOutput.from_artifact(arrays, json.loads(json.dumps(doc))) == out
    text = json.dumps(report.to_dict(), allow_nan=False)
    assert json.loads(text)["marker_error_mm"]["mean"] == report.marker_error_mm.mean


def test_bad_input_and_config_are_refused() -> None:
    scene = synthetic_scenes.stance(duration_s=0.2)
    with pytest.raises(mocap.SimulateError, match="XYZ"):
        simulate.SimulateInputs(scene.character, scene.targets, marker_weights={"XYZ": 1.0})
    with pytest.raises(mocap.SimulateError, match="planted"):
        simulate.SimulateInputs(scene.character, scene.targets, planted=np.ones((3, 2), bool))
    with pytest.raises(mocap.ConfigError, match="method"):
        simulate.SimulateConfig(method="kinematic")
    with pytest.raises(mocap.ConfigError, match="marker_time_constant_s"):
        simulate.SimulateConfig(marker_time_constant_s=0.0)
    with pytest.raises(mocap.ConfigError, match="not both"):
        simulate.SimulateConfig(steps_per_frame=2, timestep_s=0.001)
    assert simulate.SimulateConfig(timestep_s=0.002).steps_for(120.0) == 5


def test_body_depth_counts_every_capsule_but_the_feet() -> None:
    from mocap import forward_kinematics
    from simulate._metrics import body_depth_m

    skeleton = mocap.human_template()
    n = 3
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (n, len(skeleton.segments), 1))
    root = np.tile(skeleton.rest_positions_m()[0], (n, 1))
    root[:, 2] -= np.array([0.0, 0.2, 0.5])  # sink the standing body by 0, 0.2 and 0.5 m
    motion = mocap.Motion(100.0, skeleton.segment_names, root, rotations)
    poses = forward_kinematics(skeleton, motion)
    feet = {s for f in mocap.feet(skeleton) for s in f.segments}
    sole = skeleton.sole_height_m()
    # At rest only the feet reach the sole; the lowest other capsule (the shanks) sits higher.
    others = [s.name for s in skeleton.segments if s.name not in feet]
    gap = skeleton.sole_height_m(others) - sole
    depth = body_depth_m(skeleton, poses, sole, feet)
    np.testing.assert_allclose(depth, np.maximum(0.0, np.array([0.0, 0.2, 0.5]) - gap),
                               atol=1e-12)
