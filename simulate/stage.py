"""The simulate stage: inputs, output, report and `run`."""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import time
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import mujoco
import numpy as np

from mocap.contacts import (
    ContactMarkers,
    FootContactThresholds,
    detect_feet_and_floor,
    foot_contact_markers,
)
from mocap.errors import SimulateError, format_choices
from mocap.io.artifact import motion_from_arrays, motion_to_arrays
from mocap.markers import MarkerTrial
from mocap.motion import Motion, forward_kinematics, landmark_positions
from mocap.robot import RobotModel
from mocap.skeleton import Skeleton
from simulate import _contacts, _floor, _metrics, _model, _physics
from simulate._ik import IKSolver, rigid_fit_root
from simulate._ladder import Ladder, Recovered
from simulate.config import SimulateConfig

log = logging.getLogger(__name__)

ARTIFACT_SCHEMA = 1
# A generalised speed [rad/s or m/s] beyond which a first-frame velocity is a fitting
# artefact, not motion (limbs turn at most a few tens of rad/s, mostly far less).
_MAX_INITIAL_SPEED = 20.0


class Status(enum.Enum):
    """How the mapping went (divergence beyond recovery raises `SimulateError` instead)."""

    OK = "ok"
    # Some frames diverged and were recovered (`recovered_frames`; a speed jump that a finer
    # step removed is listed there too, but the run is "ok").
    RECOVERED = "recovered"


@dataclass(frozen=True)
class SimulateInputs:
    """What the simulate stage maps.

    Attributes:
        character: the character, with landmarks (one per marker it can be pulled by).
        targets: per-frame marker targets in character space [m]; NaN = no pull that frame.
            Markers without a landmark are ignored (listed in the report).
        marker_weights: marker name -> weight >= 0 [-] (stiffness scales with it, 0 = no pull);
            unnamed markers weigh 1.
        planted: (T, 2) bool left / right foot contact schedule, or None to detect it from the
            targets.
        floor_height_m: floor height [m], or None to estimate it from the planted foot markers.
        robot: the user's own MuJoCo model the character was read from (a robot): the
            mapping runs on it (`simulate._robot_model`) instead of a model built from the
            skeleton's capsules; None for the built-in and other characters.
    """

    character: Skeleton
    targets: MarkerTrial
    marker_weights: Mapping[str, float] = field(default_factory=dict)
    planted: np.ndarray | None = None
    floor_height_m: float | None = None
    robot: RobotModel | None = None

    def __post_init__(self) -> None:
        if not self.character.landmarks:
            raise SimulateError(f"character {self.character.name!r} has no landmarks; "
                                "simulate pulls landmarks towards marker targets")
        names = set(self.character.landmark_names)
        weights = dict(self.marker_weights)
        unknown = sorted(set(weights) - names)
        if unknown:
            raise SimulateError(
                f"marker_weights name markers the character has no landmark for: {unknown}; "
                f"landmarks: {format_choices(names)}")
        bad = {k: v for k, v in weights.items() if not (math.isfinite(v) and v >= 0)}
        if bad:
            raise SimulateError(f"marker_weights must be finite and >= 0; got {bad}")
        object.__setattr__(self, "marker_weights", {k: float(v) for k, v in weights.items()})
        if not set(self.targets.names) & names:
            raise SimulateError(
                f"targets ({self.targets.source or 'trial'}) share no marker with character "
                f"{self.character.name!r}; targets: {format_choices(self.targets.names)}; "
                f"landmarks: {format_choices(names)}")
        if self.targets.n_frames < 2:
            raise SimulateError(f"targets need at least 2 frames; got {self.targets.n_frames}")
        if self.planted is not None:
            planted = np.array(self.planted)
            if planted.shape != (self.targets.n_frames, 2) or planted.dtype != bool:
                raise SimulateError(
                    f"planted must be a ({self.targets.n_frames}, 2) bool array (left, right "
                    f"per frame); got {planted.dtype} {planted.shape}")
            planted.setflags(write=False)
            object.__setattr__(self, "planted", planted)
        if self.floor_height_m is not None:
            if not math.isfinite(self.floor_height_m):
                raise SimulateError(f"floor_height_m must be finite; got {self.floor_height_m}")
            object.__setattr__(self, "floor_height_m", float(self.floor_height_m))


def _readonly(a: np.ndarray, dtype: Any = float) -> np.ndarray:
    out = np.array(a, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class SimulateOutput:
    """The mapped motion.

    Attributes:
        motion: the character's motion, every frame of the targets.
        qpos: (T, nq) MuJoCo generalised positions of `mjcf_xml`'s model.
        mjcf_xml: MJCF text of the character model (bodies = segments, sites = markers,
            with the floor).
        joint_positions_m: (T, J) world position of every segment's joint [m].
        landmarks_m: (T, M, 3) landmark positions of the motion [m].
        targets_m: (T, M, 3) the targets they were pulled to, landmark order, NaN = no pull [m].
        marker_names: (M,) landmark / marker names.
        planted: (T, 2) bool left / right foot tags used.
        floor_height_m: the floor height used [m].
        robot_layout: robots only: {"dof_names": the hinge joints in the model's order,
            "dof_qpos_adr": their qpos addresses, "root_qpos_adr": the free root's (-1
            without)}; None for other characters.
    """

    motion: Motion
    qpos: np.ndarray
    mjcf_xml: str
    joint_positions_m: np.ndarray
    landmarks_m: np.ndarray
    targets_m: np.ndarray
    marker_names: tuple[str, ...]
    planted: np.ndarray
    floor_height_m: float
    robot_layout: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        for name in ("qpos", "joint_positions_m", "landmarks_m", "targets_m"):
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        object.__setattr__(self, "planted", _readonly(self.planted, bool))
        object.__setattr__(self, "marker_names", tuple(self.marker_names))
        object.__setattr__(self, "floor_height_m", float(self.floor_height_m))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimulateOutput):
            return NotImplemented
        m, o = self.motion, other.motion
        same_motion = (m.rate_hz == o.rate_hz and m.segment_names == o.segment_names
                       and np.array_equal(m.root_position_m, o.root_position_m)
                       and np.array_equal(m.joint_rotations, o.joint_rotations))
        return (same_motion and self.mjcf_xml == other.mjcf_xml
                and self.marker_names == other.marker_names
                and self.floor_height_m == other.floor_height_m
                and self.robot_layout == other.robot_layout
                and all(np.array_equal(getattr(self, k), getattr(other, k), equal_nan=True)
                        for k in ("qpos", "joint_positions_m", "landmarks_m", "targets_m",
                                  "planted")))

    __hash__ = None  # type: ignore[assignment]

    def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Arrays for `motion.npz` (no object dtype) and a JSON-able doc with the MJCF text."""
        names = np.array(self.marker_names, dtype=str)
        arrays = {
            "qpos": np.asarray(self.qpos),
            "segment_names": np.array(self.motion.segment_names, dtype=str),
            "joint_positions_m": np.asarray(self.joint_positions_m),
            "landmarks_m": np.asarray(self.landmarks_m),
            "targets_m": np.asarray(self.targets_m),
            "marker_names": names,
            "rate_hz": np.array(self.motion.rate_hz),
            "planted": np.asarray(self.planted),
            "floor_height_m": np.array(self.floor_height_m),
            **motion_to_arrays(self.motion, prefix="motion_"),
        }
        doc: dict[str, Any] = {"schema": ARTIFACT_SCHEMA, "mjcf_xml": self.mjcf_xml,
                               "floor_height_m": self.floor_height_m}
        if self.robot_layout is not None:
            doc["robot_layout"] = dict(self.robot_layout)
        return arrays, doc

    @classmethod
    def from_artifact(cls, arrays: Mapping[str, np.ndarray], doc: Mapping[str, Any]
                      ) -> SimulateOutput:
        if doc.get("schema") != ARTIFACT_SCHEMA:
            raise SimulateError(f"simulate artifact schema {doc.get('schema')!r}; this version "
                                f"reads {ARTIFACT_SCHEMA}")
        return cls(
            motion=motion_from_arrays(arrays, prefix="motion_"),
            qpos=arrays["qpos"],
            mjcf_xml=str(doc["mjcf_xml"]),
            joint_positions_m=arrays["joint_positions_m"],
            landmarks_m=arrays["landmarks_m"],
            targets_m=arrays["targets_m"],
            marker_names=tuple(str(n) for n in arrays["marker_names"]),
            planted=np.asarray(arrays["planted"], dtype=bool),
            floor_height_m=float(arrays["floor_height_m"]),
            robot_layout=doc.get("robot_layout"),
        )


@dataclass(frozen=True)
class SimulateReport:
    """What the mapping measured (`OUT/report.json` under "simulate").

    Attributes:
        status: `Status` value.
        method, physics_form: what ran ("physics"/"ik", "native"/"explicit").
        n_frames, rate_hz: the trial's length and frame rate [Hz].
        timestep_s, steps_per_frame: the physics step [s] and steps per frame (0 for IK).
        floor_height_m, floor_source: the floor [m] and "input" or "estimated".
        planted_source: "input" or "detected"; planted_fraction: (left, right) share of
            frames tagged planted.
        planted_dropped: (left, right) input or detected tags dropped because the targets
            hold that foot's sole off the floor (`SimulateConfig.planted_sole_max_m`); in
            `to_dict` only where some were.
        marker_error_mm: per-frame mean landmark-target distance [mm], mean/p95/max over frames.
        skate_mm_per_frame: horizontal displacement of the soles' heel and ball points
            (the middles of the back and front bottom edges of each foot's contact box)
            between consecutive frames where the foot is tagged planted and the point is
            within 5 mm of the floor [mm/frame], mean/p95/max: how far planted feet slide.
        joint_skate_mm_per_frame: the same of the ankle joint and the toe point over every
            pair of planted frames [mm/frame]; it also counts a foot rolling over its heel
            or ball (the ankle swings forward with the sole still), ~2 mm/frame on those
            frames for either method.
        skate_weighted_mm_per_frame: mean over all frames of displacement x (2 - 2^(h/H)) for
            h < H (h the point's height above the floor; H = 0.04 m toes, 0.08 m ankles).
        penetration_mm: depth of the lowest foot contact point below the floor beyond 5 mm
            [mm], over all foot-frames; floating_mm: its height above the floor beyond 5 mm
            while planted [mm].
        body_penetration_mm: per frame, how deep the lowest capsule point of the rest of the
            body (hands, knees, hips, back, head: every segment but the feet, which stand on
            their contact boxes) is below the floor [mm], 0 above it.
        jitter_m_per_s3: mean jerk magnitude of the landmarks [m/s^3];
            data_jitter_m_per_s3: the same of the targets.
        limb_reach_deg: knee / elbow name -> largest extension reached [deg] (180 = straight),
            from the output's joints and from a marker triplet on output and data.
        frames_per_s: mapped frames per second of wall time (the frame loop).
        landing_frames: frames stepped `landing_substeps` times finer (a foot landing).
        recovered_frames: the frames in trouble (a divergence, or a speed jump that a finer
            step removed) and how each was recovered (`simulate._ladder`: "substeps",
            "smaller_step", "damping" or "ik_reseed"), in frame order.
        ignored_markers: target markers without a landmark; unpulled_landmarks: landmarks
            without a target or with weight 0.
        robot: robots only: the robot checks (`simulate._robot_metrics`: joint limits,
            joint speed, self and floor penetration, sole skate, torques); None otherwise.
    """

    status: str
    method: str
    physics_form: str
    n_frames: int
    rate_hz: float
    timestep_s: float
    steps_per_frame: int
    floor_height_m: float
    floor_source: str
    planted_source: str
    planted_fraction: tuple[float, float]
    marker_error_mm: _metrics.Stats
    skate_mm_per_frame: _metrics.Stats
    joint_skate_mm_per_frame: _metrics.Stats
    skate_weighted_mm_per_frame: float
    penetration_mm: _metrics.Stats
    floating_mm: _metrics.Stats
    jitter_m_per_s3: float
    data_jitter_m_per_s3: float
    limb_reach_deg: Mapping[str, _metrics.LimbReach]
    frames_per_s: float
    landing_frames: int = 0
    body_penetration_mm: _metrics.Stats | None = None
    recovered_frames: tuple[Recovered, ...] = ()
    ignored_markers: tuple[str, ...] = ()
    unpulled_landmarks: tuple[str, ...] = ()
    robot: Mapping[str, Any] | None = None
    planted_dropped: tuple[int, int] = (0, 0)

    def to_dict(self) -> dict[str, Any]:
        doc = {
            "status": self.status,
            "method": self.method,
            "physics_form": self.physics_form,
            "n_frames": self.n_frames,
            "rate_hz": self.rate_hz,
            "timestep_s": self.timestep_s,
            "steps_per_frame": self.steps_per_frame,
            "floor_height_m": self.floor_height_m,
            "floor_source": self.floor_source,
            "planted_source": self.planted_source,
            "planted_fraction": list(self.planted_fraction),
            "marker_error_mm": self.marker_error_mm.to_dict(),
            "skate_mm_per_frame": self.skate_mm_per_frame.to_dict(),
            "joint_skate_mm_per_frame": self.joint_skate_mm_per_frame.to_dict(),
            "skate_weighted_mm_per_frame": self.skate_weighted_mm_per_frame,
            "penetration_mm": self.penetration_mm.to_dict(),
            "body_penetration_mm": (None if self.body_penetration_mm is None
                                    else self.body_penetration_mm.to_dict()),
            "floating_mm": self.floating_mm.to_dict(),
            "jitter_m_per_s3": self.jitter_m_per_s3,
            "data_jitter_m_per_s3": self.data_jitter_m_per_s3,
            "limb_reach_deg": {k: v.to_dict() for k, v in self.limb_reach_deg.items()},
            "frames_per_s": self.frames_per_s,
            "landing_frames": self.landing_frames,
            "recovered_frames": {"count": len(self.recovered_frames),
                                 "list": [r.to_dict() for r in self.recovered_frames]},
            "ignored_markers": list(self.ignored_markers),
            "unpulled_landmarks": list(self.unpulled_landmarks),
        }
        if self.robot is not None:
            doc["robot"] = dict(self.robot)
        if any(self.planted_dropped):
            doc["planted_dropped"] = list(self.planted_dropped)
        return doc


def _fill_occluded(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Hold each marker's last seen position through occlusions (the next seen before its
    first sighting, `fallback` if never seen), so targets can be interpolated."""
    out = np.array(x, copy=True)
    n_frames = out.shape[0]
    seen = np.all(np.isfinite(out), axis=-1)  # (T, M)
    for i in range(out.shape[1]):
        idx = np.flatnonzero(seen[:, i])
        if idx.size == 0:
            out[:, i] = fallback[i]
            continue
        last = np.maximum.accumulate(np.where(seen[:, i], np.arange(n_frames), -1))
        last[last < 0] = idx[0]
        out[:, i] = out[last, i]
    return out


def _initial_state(cm: _model.CharacterModel, solver: IKSolver, targets_m: np.ndarray,
                   visible: np.ndarray, iterations: int, period_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """qpos fitted to frame 0 (rigid root fit, then IK) and qvel from frames 0 -> 1.

    The velocity is the difference of two fits that start from each other (frame 0 fitted,
    frame 1 from it, frame 0 again from that), so what the first fit had left unconverged
    does not read as motion; a DOF still faster than a body moves starts at rest.
    """
    model = cm.model
    ch = cm.character
    q0 = model.qpos0.copy()
    rest = ch.rest_landmarks_m()
    frame0 = np.where(visible[0][:, None], targets_m[0], np.nan)
    root_pos, root_quat = rigid_fit_root(rest, frame0, ch.root.offset_m)
    a = cm.qpos_adr[0]
    q0[a:a + 3] = root_pos
    q0[a + 3:a + 7] = root_quat
    for _ in range(iterations):
        solver.iterate(q0, targets_m[0], visible[0])
    q1 = q0.copy()
    for _ in range(iterations):
        solver.iterate(q1, targets_m[1], visible[1])
    q0 = q1.copy()
    for _ in range(iterations):
        solver.iterate(q0, targets_m[0], visible[0])
    qvel0 = np.zeros(model.nv)
    mujoco.mj_differentiatePos(model, qvel0, period_s, q0, q1)
    fast = np.abs(qvel0) > _MAX_INITIAL_SPEED
    if fast.any():
        log.debug("%d DOFs start at rest: the first two fits differ by more than %g /s",
                  int(fast.sum()), _MAX_INITIAL_SPEED)
        qvel0[fast] = 0.0
    return q0, qvel0


@contextlib.contextmanager
def _mujoco_warnings_logged() -> Iterator[None]:
    """Route MuJoCo's warnings to the log for the duration (by default MuJoCo appends them to
    MUJOCO_LOG.TXT in the working directory, which a stage must not write); the handler in
    place before is restored afterwards."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: log.warning("MuJoCo: %s", message))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def run(inputs: SimulateInputs, config: SimulateConfig) -> tuple[SimulateOutput, SimulateReport]:
    """Map the character onto the marker targets (see the package docstring).

    Raises:
        SimulateError: the inputs cannot be mapped (no marker in common, no floor to be
            found), or the simulation diverged beyond recovery (names the frame).
    """
    with _mujoco_warnings_logged():
        return _run(inputs, config)


def _run(inputs: SimulateInputs, config: SimulateConfig
         ) -> tuple[SimulateOutput, SimulateReport]:
    if inputs.robot is not None:
        return _run_robot(inputs, config)
    ch = inputs.character
    rate = inputs.targets.rate_hz
    period = 1.0 / rate
    targets, weights, visible, ignored, unpulled = _targets_in_landmark_order(inputs)
    pulled = np.where(visible[..., None], targets, np.nan)
    floor, floor_source, planted, planted_source = _floor_and_planted(inputs, pulled, visible)
    steps = config.steps_for(rate) if config.method == "physics" else 1
    soles = _contacts.fit_soles(ch, _model.find_feet(ch), pulled, planted, floor, rate,
                                config.planted_speed_m_per_s, config.sole_fit_percentile)
    cm, pins = _character_model(ch, config, floor, soles, weights, period, steps)
    if pins is not None and pins.tag_margin_frames:
        still_speed = config.pin_still_speed_m_per_s * _model.size_scale(ch)
        pins = replace(pins, still=_pin_points_still(cm, pulled, rate, still_speed))
    boxes = {k: v for k, v in soles.items() if v is not None}
    sole_heights = _contacts.sole_heights_m(ch, cm.feet, boxes, pulled, floor)
    # The physics holds a foot still on whatever face it rests on (the contact tags); the
    # output's `planted` says where its sole stands on the floor.
    contact = planted
    planted, dropped = _planted_on_soles(cm, config, boxes, pulled, sole_heights, contact, rate)
    filled = _fill_occluded(_drive_targets(cm, config, targets, sole_heights, contact, rate),
                            ch.rest_landmarks_m())
    result, landing, elapsed = _map_frames(cm, config, filled, visible, contact, weights,
                                           sole_heights, steps, rate, pins)
    motion = cm.motion_from_qpos(result.qpos, rate)
    poses = forward_kinematics(ch, motion)
    metrics = _metrics.compute(cm, motion, pulled, planted, floor)
    output = SimulateOutput(
        motion=motion, qpos=result.qpos, mjcf_xml=cm.mjcf_xml,
        joint_positions_m=poses.positions_m, landmarks_m=landmark_positions(ch, motion, poses),
        targets_m=pulled, marker_names=ch.landmark_names, planted=planted,
        floor_height_m=floor)
    physics = config.method == "physics"
    report = SimulateReport(
        status=(Status.RECOVERED if any(r.diverged for r in result.recovered)
                else Status.OK).value,
        method=config.method,
        physics_form=config.physics_form if physics else "",
        n_frames=inputs.targets.n_frames, rate_hz=rate,
        timestep_s=period / steps if physics else 0.0,
        steps_per_frame=steps if physics else 0,
        floor_height_m=floor, floor_source=floor_source, planted_source=planted_source,
        planted_fraction=(float(planted[:, 0].mean()), float(planted[:, 1].mean())),
        marker_error_mm=metrics.marker_error_mm,
        skate_mm_per_frame=metrics.skate_mm_per_frame,
        joint_skate_mm_per_frame=metrics.joint_skate_mm_per_frame,
        skate_weighted_mm_per_frame=metrics.skate_weighted_mm_per_frame,
        penetration_mm=metrics.penetration_mm, floating_mm=metrics.floating_mm,
        body_penetration_mm=metrics.body_penetration_mm,
        jitter_m_per_s3=metrics.jitter_m_per_s3,
        data_jitter_m_per_s3=metrics.data_jitter_m_per_s3,
        limb_reach_deg=metrics.limb_reach_deg,
        frames_per_s=inputs.targets.n_frames / elapsed if elapsed > 0 else float("inf"),
        landing_frames=int(landing.sum()),
        recovered_frames=tuple(result.recovered),
        ignored_markers=ignored, unpulled_landmarks=unpulled, planted_dropped=dropped)
    log.info("simulate %s: marker error %.2f mm mean, skate %.3f mm/frame, %.0f frames/s",
             config.method, metrics.marker_error_mm.mean, metrics.skate_mm_per_frame.mean,
             report.frames_per_s)
    return output, report


def _targets_in_landmark_order(inputs: SimulateInputs) -> tuple[
        np.ndarray, np.ndarray, np.ndarray, tuple[str, ...], tuple[str, ...]]:
    """(T, M, 3) targets in landmark order (NaN where the trial has no such marker), (M,)
    weights, (T, M) visible (seen and weighted), the ignored target markers and the unpulled
    landmarks.

    Raises:
        SimulateError: a frame has no visible marker with weight > 0.
    """
    ch, trial = inputs.character, inputs.targets
    marker_names = ch.landmark_names
    targets = np.full((trial.n_frames, len(marker_names), 3), np.nan)
    col = {n: i for i, n in enumerate(trial.names)}
    for i, name in enumerate(marker_names):
        if name in col:
            targets[:, i] = trial.positions_m[:, col[name]]
    ignored = tuple(n for n in trial.names if n not in set(marker_names))
    if ignored:
        log.warning("targets %s have no landmark on %r and are ignored", list(ignored), ch.name)
    weights = np.array([inputs.marker_weights.get(n, 1.0) for n in marker_names])
    visible = np.all(np.isfinite(targets), axis=-1) & (weights > 0)[None, :]
    unpulled = tuple(n for i, n in enumerate(marker_names) if not visible[:, i].any())
    if visible.sum(axis=1).min() < 1:
        bad = int(np.argmin(visible.sum(axis=1)))
        raise SimulateError(f"frame {bad} of {trial.source or 'the targets'} has no visible "
                            "marker with weight > 0; nothing pulls the character there")
    return targets, weights, visible, ignored, unpulled


def _floor_and_planted(inputs: SimulateInputs, pulled: np.ndarray, visible: np.ndarray
                       ) -> tuple[float, str, np.ndarray, str]:
    """The floor [m] and the (T, 2) planted tags, each with where it came from ("input", or
    "estimated" / "detected" by `mocap.contacts.detect_feet_and_floor` on the landmarks of
    the character's feet, at the retarget stage's default thresholds).

    Raises:
        SimulateError: the floor is not given and no foot landmark has targets.
    """
    if inputs.floor_height_m is not None and inputs.planted is not None:
        return inputs.floor_height_m, "input", np.array(inputs.planted), "input"
    ch = inputs.character
    seen: np.ndarray = np.any(visible, axis=0)
    feet = []
    for foot in _model.find_feet(ch):
        markers = foot_contact_markers(ch, foot)
        idx = () if markers is None else tuple(i for i in markers.markers if seen[i])
        if idx:
            feet.append(ContactMarkers(f"{foot.side}_foot", idx, tuple(range(len(idx))),
                                       foot.ankle_segment))
    filled = _fill_occluded(pulled, ch.rest_landmarks_m())
    floor, estimated, masks, _ = detect_feet_and_floor(
        ch, filled, inputs.targets.rate_hz, feet, **asdict(FootContactThresholds()),
        floor_height_m=inputs.floor_height_m)
    if inputs.floor_height_m is None and not estimated:
        raise SimulateError(
            f"cannot estimate the floor: character {ch.name!r} has no foot landmark with "
            "targets; give SimulateInputs.floor_height_m")
    floor_source = "input" if inputs.floor_height_m is not None else "estimated"
    if inputs.planted is not None:
        return floor, floor_source, np.array(inputs.planted), "input"
    n_frames = inputs.targets.n_frames
    planted = np.stack([masks.get(f"{side}_foot", np.zeros(n_frames, dtype=bool))
                        for side in ("left", "right")], axis=1)
    return floor, floor_source, planted, "detected"


def _planted_on_soles(cm: _model.CharacterModel, config: SimulateConfig,
                      boxes: dict[str, _model.Sole], targets: np.ndarray,
                      sole_heights_m: np.ndarray, planted: np.ndarray, rate_hz: float
                      ) -> tuple[np.ndarray, tuple[int, int]]:
    """The (T, 2) planted tags where the targets put the foot's lowest sole part within
    `config.planted_sole_max_m` (scaled with the leg) of the floor, its sole facing down and
    rolled less than `config.planted_roll_max_rad`, and how many tags of each foot were
    dropped. A
    foot with no fitted sole (NaN heights) keeps its tags."""
    if config.planted_sole_max_m <= 0.0:
        return planted, (0, 0)
    limit = config.planted_sole_max_m * _model.size_scale(cm.character)
    lowest = _floor.lowest_sole_m(cm, targets, sole_heights_m, rate_hz)
    axes_z = _contacts.sole_axes_z(cm.character, cm.feet, boxes, targets)
    with np.errstate(invalid="ignore"):
        # Pitched onto its toes or its heel a foot stands on its sole; on its side (rolled)
        # or on its top (the sole facing up) it does not.
        off = planted & ((lowest > limit) | (axes_z[..., 2] <= 0.0)
                         | (np.abs(axes_z[..., 1]) > math.sin(config.planted_roll_max_rad)))
    if not off.any():
        return planted, (0, 0)
    kept = planted & ~off
    return kept, (int(off[:, 0].sum()), int(off[:, 1].sum()))


def _character_model(ch: Skeleton, config: SimulateConfig, floor: float,
                     soles: Mapping[str, _model.Sole | None], weights: np.ndarray,
                     period_s: float, steps: int
                     ) -> tuple[_model.CharacterModel, _physics.PinSettings | None]:
    """The compiled character, stepped `steps` times per frame period [s], with what `config`
    adds to it (marker springs, welds of the unobserved segments, foot pins) and the pins'
    settings (None without pins)."""
    params = _model.ModelParams(
        timestep_s=period_s / steps, servo_frequency_hz=config.servo_frequency_hz,
        servo_damping_ratio=config.servo_damping_ratio,
        body_damping_per_s=config.body_damping_per_s, total_mass_kg=config.total_mass_kg,
        contact_time_constant_s=config.contact_time_constant_s,
        contact_damping_ratio=config.contact_damping_ratio,
        friction_sliding=config.friction_sliding, joint_limits=config.joint_limits,
        gravity=config.gravity, contact_impedance=config.contact_impedance,
        inertia_floor=config.inertia_floor, body_contacts=config.body_contacts,
        friction_body=config.friction_body)
    cm = _model.build_character(ch, floor, params, soles)
    physics = config.method == "physics"
    native = physics and config.physics_form == "native"
    if native:
        # Stiffness scales with the weight: time constant / sqrt(weight / largest weight).
        w_norm = _normalised_weights(weights)
        tcs = config.marker_time_constant_s / np.sqrt(np.where(w_norm > 0, w_norm, 1.0))
        _model.add_marker_targets(cm, tcs, config.marker_damping_ratio, config.marker_impedance)
    if physics:
        _model.weld_unobserved(cm)
    pins = None
    if native and config.pin_time_constant_s is not None:
        _model.add_foot_pins(cm, config.pin_time_constant_s, config.pin_damping_ratio,
                             config.pin_impedance, config.pin_toe_tips)
        pins = _physics.PinSettings(floor, config.pin_touch_height_m,
                                    config.pin_touch_speed_m_per_s,
                                    config.pin_release_height_m, period_s,
                                    round(config.pin_tag_margin_s / period_s))
    return cm, pins


def _pin_points_still(cm: _model.CharacterModel, targets_m: np.ndarray, rate_hz: float,
                      speed_m_per_s: float) -> np.ndarray:
    """(T, P) bool: where the targets hold each pin's sole point still (horizontally slower
    than `speed_m_per_s` [m/s] where a rigid fit of its foot's landmarks puts it)."""
    m = cm.model
    assert cm.pin_site_ids is not None and cm.pin_side is not None
    out = np.zeros((targets_m.shape[0], len(cm.pin_site_ids)), dtype=bool)
    for side, foot in enumerate(cm.feet):
        ankle = cm.character.segment(foot.ankle_segment)
        pins = np.flatnonzero(cm.pin_side == side)
        points = []
        for k in pins:
            sid = int(cm.pin_site_ids[k])
            segment = m.body(m.site_bodyid[sid]).name
            # Rest frames are parallel: a point on the toes is the toes' offset further on.
            shift = (np.zeros(3) if segment == ankle.name
                     else cm.character.segment(segment).offset_m)
            points.append(shift + m.site_pos[sid])
        speeds = _contacts.foot_point_speeds_m_per_s(cm.character, foot, np.array(points),
                                                     targets_m, rate_hz)
        with np.errstate(invalid="ignore"):
            out[:, pins] = speeds < speed_m_per_s
    return out


def _normalised_weights(weights: np.ndarray) -> np.ndarray:
    """Marker weights over the largest one [-]."""
    return weights / max(float(weights.max()), 1e-12)


def _drive_targets(cm: _model.CharacterModel, config: SimulateConfig, targets: np.ndarray,
                   sole_heights_m: np.ndarray, planted: np.ndarray | None = None,
                   rate_hz: float | None = None) -> np.ndarray:
    """The targets the physics follows: with `floor_clamp`, lifted where they put a fitted
    sole below the floor (the foot's landmarks by the depth, the leg's by a share falling to 0
    at the hip); the metrics still compare with the targets as given, and IK runs on those."""
    if not (config.method == "physics" and config.floor_clamp):
        return targets
    depth = np.nan_to_num(np.maximum(0.0, -sole_heights_m), nan=0.0)
    if planted is not None and config.planted_snap_m > 0.0:
        # A planted sole the targets hold a little above the floor is put on it.
        # The lowest part of the sole counts (on its toes, a foot stands on its toes' box).
        snap = config.planted_snap_m * _model.size_scale(cm.character)
        lowest = (sole_heights_m if rate_hz is None
                  else _floor.lowest_sole_m(cm, targets, sole_heights_m, rate_hz))
        with np.errstate(invalid="ignore"):
            above = planted & (lowest > 0.0) & (lowest < snap)
        depth = depth - np.where(above, np.nan_to_num(lowest), 0.0)
    if planted is not None and config.swing_clearance_m > 0.0 and rate_hz is not None:
        depth = depth + _floor.swing_lift_m(cm, config, targets, planted, rate_hz, depth)
    drive = np.array(targets)
    for side, foot in enumerate(cm.feet):
        drive[:, :, 2] += _contacts.leg_weights(cm.character, foot)[None, :] * depth[:, side, None]
    return drive


def _map_frames(cm: _model.CharacterModel, config: SimulateConfig, filled: np.ndarray,
                visible: np.ndarray, planted: np.ndarray, weights: np.ndarray,
                sole_heights_m: np.ndarray, steps: int, rate_hz: float,
                pins: _physics.PinSettings | None
                ) -> tuple[_physics.Result, np.ndarray, float]:
    """Run the frame loop of `config.method` on the (T, M, 3) `filled` targets at `rate_hz`
    [Hz], `steps` physics steps per frame: the result, the (T,) landing frames stepped finer
    and the loop's wall time [s]."""
    period_s = 1.0 / rate_hz
    physics = config.method == "physics"
    native = physics and config.physics_form == "native"
    lead = config.lead_for(period_s / steps) if physics else 0.0
    step_lag = 1.0 if native and config.marker_lead_s is None else 0.0
    schedule = _physics.Schedule(filled, visible, planted, period_s, lead, step_lag)
    w_norm = _normalised_weights(weights)
    solver = IKSolver(cm.model, cm.site_ids, w_norm, config.ik_damping)
    q0, qvel0 = _initial_state(cm, solver, filled, visible, config.initial_ik_iterations,
                               period_s)
    n_frames = filled.shape[0]
    substeps = np.full(n_frames, steps, dtype=int)
    landing = np.zeros(n_frames, dtype=bool)
    if native and config.landing_substeps > 1:
        landing = _contacts.landing_frames(sole_heights_m, rate_hz, config.landing_height_m,
                                           config.landing_speed_m_per_s)
        substeps[landing] = steps * config.landing_substeps
    ladder = Ladder(max_retries=config.max_retries,
                    rollback_frames=max(1, round(config.recovery_rollback_s * rate_hz)),
                    damping_factor=config.recovery_damping_factor, character=cm.character.name,
                    max_depth_m=(config.retry_depth_m if config.retry_depth_m > 0.0
                                 else float("inf")))
    reseed = _physics.Reseed(solver, config.initial_ik_iterations)
    start = time.perf_counter()
    if config.method == "ik":
        result = _physics.run_ik(cm, schedule, q0, solver, config.ik_iterations)
    elif config.physics_form == "native":
        lift = _floor.lift_settings(cm, config, period_s) if config.floor_lift else None
        result = _physics.run_native(cm, schedule, q0, qvel0, substeps, config.friction_planted,
                                     config.friction_sliding, ladder, reseed, pins, lift,
                                     round(config.settle_s * rate_hz) * int(substeps[0]))
    else:
        result = _physics.run_explicit(cm, schedule, q0, qvel0, substeps,
                                       config.friction_planted,
                                       config.friction_sliding, ladder, reseed, w_norm,
                                       config.marker_time_constant_s,
                                       config.marker_damping_ratio)
    return result, landing, time.perf_counter() - start


# --- robots: the mapping on the user's own model ----------------------------------------------

def _run_robot(inputs: SimulateInputs, config: SimulateConfig
               ) -> tuple[SimulateOutput, SimulateReport]:
    """The mapping of a character read from the user's own MJCF on that model
    (`simulate._robot_model`): the native physical form (with the sole pins and the joint
    ranges as hard stops, `simulate._robot_physics`) or IK, with the robot checks
    (`simulate._robot_metrics`). The model's joint ranges always apply."""
    from simulate import _robot_metrics, _robot_model, _robot_physics

    assert inputs.robot is not None
    ch = inputs.character
    physics = config.method == "physics"
    if physics and config.physics_form != "native":
        raise SimulateError(
            f"robot {inputs.robot.name!r}: physics_form {config.physics_form!r} is not "
            "available on a robot's own model; use physics_form = 'native' (or method = 'ik')")
    rate = inputs.targets.rate_hz
    period = 1.0 / rate
    targets, weights, visible, ignored, unpulled = _targets_in_landmark_order(inputs)
    pulled = np.where(visible[..., None], targets, np.nan)
    floor, floor_source, planted, planted_source = _floor_and_planted(inputs, pulled, visible)
    steps = config.steps_for(rate) if physics else 1
    params = _model.ModelParams(
        timestep_s=period / steps, servo_frequency_hz=config.servo_frequency_hz,
        servo_damping_ratio=config.servo_damping_ratio,
        body_damping_per_s=config.body_damping_per_s, total_mass_kg=None,
        contact_time_constant_s=config.contact_time_constant_s,
        contact_damping_ratio=config.contact_damping_ratio,
        friction_sliding=config.friction_sliding, joint_limits=True, gravity=config.gravity,
        contact_impedance=config.contact_impedance, body_contacts=True,
        friction_body=config.friction_body)
    cm, parts = _robot_model.build_robot(inputs.robot, ch, floor, params, config.rest_keyframe)
    w_norm = _normalised_weights(weights)
    if physics:
        tcs = config.marker_time_constant_s / np.sqrt(np.where(w_norm > 0, w_norm, 1.0))
        _model.add_marker_targets(cm, tcs, config.marker_damping_ratio, config.marker_impedance)
    pins = None
    if physics and config.pin_time_constant_s is not None:
        _robot_model.add_robot_pins(cm, parts, config.pin_time_constant_s,
                                    config.pin_damping_ratio, config.pin_impedance)
        pins = _physics.PinSettings(floor, config.pin_touch_height_m,
                                    config.pin_touch_speed_m_per_s,
                                    config.pin_release_height_m, period)
    filled = _fill_occluded(targets, ch.rest_landmarks_m())
    solver = IKSolver(cm.model, cm.site_ids, w_norm, config.ik_damping)
    q0, qvel0 = _initial_state(cm, solver, filled, visible, config.initial_ik_iterations,
                               period)
    _robot_model.clamp_to_ranges(q0, parts)
    lead = config.lead_for(period / steps) if physics else 0.0
    step_lag = 1.0 if physics and config.marker_lead_s is None else 0.0
    schedule = _physics.Schedule(filled, visible, planted, period, lead, step_lag)
    start = time.perf_counter()
    recovered: list[Recovered] = []
    if physics:
        ladder = Ladder(max_retries=config.max_retries,
                        rollback_frames=max(1, round(config.recovery_rollback_s * rate)),
                        damping_factor=config.recovery_damping_factor, character=ch.name)
        limited = parts.hinge & parts.limited
        stops = _robot_physics.HardStops(parts.joint_qpos[limited], parts.joint_dof[limited],
                                         parts.joint_range[limited])
        result = _robot_physics.run_robot_native(
            cm, schedule, q0, qvel0, np.full(len(filled), steps, dtype=int),
            config.friction_planted, config.friction_sliding, ladder,
            _physics.Reseed(solver, config.initial_ik_iterations), stops, pins,
            branch=IKSolver(cm.model, cm.site_ids, w_norm, config.ik_damping))
        qpos, recovered = result.qpos, result.recovered
    else:
        qpos = _robot_model.run_ik(cm, parts, solver, filled, visible, q0, config.ik_iterations)
    elapsed = time.perf_counter() - start
    motion, joints = _robot_model.kinematics_of(cm, qpos, rate)
    sites = np.array([parts.plain.site(lm.marker).id for lm in ch.landmarks], dtype=int)
    metrics, checks = _robot_metrics.compute(
        parts, parts.dynamics, qpos, sites, pulled, planted, floor, rate,
        cm.foot_geom_ids, config.max_joint_speed_rad_per_s)
    hinge = parts.hinge
    layout = {"dof_names": [n for n, h in zip(parts.joint_names, hinge, strict=True) if h],
              "dof_qpos_adr": [int(a) for a in parts.joint_qpos[hinge]],
              "root_qpos_adr": int(parts.root_qpos)}
    output = SimulateOutput(
        motion=motion, qpos=qpos, mjcf_xml=cm.mjcf_xml, joint_positions_m=joints,
        landmarks_m=landmark_positions(ch, motion), targets_m=pulled,
        marker_names=ch.landmark_names, planted=planted, floor_height_m=floor,
        robot_layout=layout)
    report = SimulateReport(
        status=(Status.RECOVERED if any(r.diverged for r in recovered) else Status.OK).value,
        method=config.method, physics_form=config.physics_form if physics else "",
        n_frames=inputs.targets.n_frames, rate_hz=rate,
        timestep_s=period / steps if physics else 0.0,
        steps_per_frame=steps if physics else 0,
        floor_height_m=floor, floor_source=floor_source, planted_source=planted_source,
        planted_fraction=(float(planted[:, 0].mean()), float(planted[:, 1].mean())),
        marker_error_mm=metrics.marker_error_mm, skate_mm_per_frame=metrics.skate_mm_per_frame,
        joint_skate_mm_per_frame=metrics.joint_skate_mm_per_frame,
        skate_weighted_mm_per_frame=metrics.skate_weighted_mm_per_frame,
        penetration_mm=metrics.penetration_mm, floating_mm=metrics.floating_mm,
        body_penetration_mm=metrics.body_penetration_mm,
        jitter_m_per_s3=metrics.jitter_m_per_s3,
        data_jitter_m_per_s3=metrics.data_jitter_m_per_s3, limb_reach_deg={},
        frames_per_s=inputs.targets.n_frames / elapsed if elapsed > 0 else float("inf"),
        recovered_frames=tuple(recovered), ignored_markers=ignored,
        unpulled_landmarks=unpulled, robot=checks.to_dict())
    log.info("simulate %s on robot %r: marker error %.2f mm mean, sole skate %.3f mm/frame, "
             "%.0f frames/s", config.method, inputs.robot.name, metrics.marker_error_mm.mean,
             metrics.skate_mm_per_frame.mean, report.frames_per_s)
    return output, report
