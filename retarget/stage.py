"""The retarget stage: the actor's fitted landmarks become marker targets on a character.

`run(inputs, config)` is pure: it maps the landmarks (`retarget._mapping`), finds the actor's
contacts and holds them on the character (`retarget._contacts`), and reports what it did.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mocap._frozen import frozen_mapping
from mocap.character import CharacterSpec
from mocap.contacts import end_marker_names, foot_marker_names, hand_segments
from mocap.contacts import feet as find_feet
from mocap.errors import MotionError, RetargetError, SkeletonError
from mocap.io.artifact import (
    motion_from_arrays,
    motion_to_arrays,
    skeleton_from_dict,
    skeleton_to_dict,
    trial_from_arrays,
    trial_to_arrays,
)
from mocap.markers import MarkerTrial
from mocap.motion import Motion, SegmentPoses, forward_kinematics, landmark_positions
from mocap.skeleton import Skeleton
from mocap.units import MM_PER_M
from retarget import _contacts, _standing
from retarget._mapping import CharacterMapping, build_mapping, pose_character
from retarget.config import ContactAnchor, RetargetConfig

__all__ = [
    "LimbReport",
    "RetargetInputs",
    "RetargetOutput",
    "RetargetReport",
    "Status",
    "run",
]

log = logging.getLogger(__name__)

ARTIFACT_SCHEMA = 1
FOOT_NAMES = ("left_foot", "right_foot")
HAND_NAMES = ("left_hand", "right_hand")


class Status(enum.Enum):
    """How the retarget went (data in the report, never raised)."""

    OK = "ok"
    NO_FOOT_CONTACTS = "no_foot_contacts"  # nothing to hold: the targets are the mapping's


def _bool_array(value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.array(value, dtype=bool, copy=True)
    if arr.shape != shape:
        raise RetargetError(f"{what} must have shape {shape}; got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RetargetInputs:
    """What the retarget stage maps.

    Attributes:
        actor: the estimated actor skeleton, with landmarks.
        actor_motion: its motion (T frames).
        actor_landmarks_m: (T, M, 3) fitted landmark positions [m], in `actor.landmarks` order.
        trial: the captured trial; its occlusions become the targets' `observed` mask (markers
            it lacks count as never observed). None: every target counts as observed.
        character: a `CharacterSpec` (resolved against the actor) or a character `Skeleton`.
    """

    actor: Skeleton
    actor_motion: Motion
    actor_landmarks_m: np.ndarray
    trial: MarkerTrial | None
    character: CharacterSpec | Skeleton

    def __post_init__(self) -> None:
        if not isinstance(self.actor, Skeleton):
            raise RetargetError(f"actor must be a Skeleton; got {type(self.actor).__name__}")
        if not self.actor.landmarks:
            raise RetargetError(f"actor {self.actor.name!r} has no landmarks to retarget")
        if not isinstance(self.character, CharacterSpec | Skeleton):
            raise RetargetError(
                "character must be a CharacterSpec or a Skeleton (see "
                f"mocap.io.character.load_character); got {type(self.character).__name__}")
        try:
            self.actor_motion.check_skeleton(self.actor)
        except MotionError as exc:
            raise RetargetError(f"actor_motion: {exc}") from None
        if self.actor_motion.n_frames == 0:
            raise RetargetError("actor_motion has no frames to retarget")
        landmarks = np.array(self.actor_landmarks_m, dtype=float, copy=True)
        want = (self.actor_motion.n_frames, len(self.actor.landmarks), 3)
        if landmarks.shape != want:
            raise RetargetError(
                f"actor_landmarks_m must be (T, M, 3) = {want} (frames of the motion, landmarks "
                f"of the actor); got {landmarks.shape}")
        if not np.all(np.isfinite(landmarks)):
            bad = sorted({self.actor.landmarks[m].marker
                          for m in np.unique(np.nonzero(~np.isfinite(landmarks))[1])})
            raise RetargetError(
                f"actor_landmarks_m holds NaN or infinite positions for {bad}; fitted landmarks "
                "exist in every frame")
        landmarks.setflags(write=False)
        object.__setattr__(self, "actor_landmarks_m", landmarks)
        if self.trial is not None:
            if self.trial.n_frames != want[0]:
                raise RetargetError(
                    f"trial {self.trial.source or ''!s} has {self.trial.n_frames} frames; the "
                    f"actor motion has {want[0]}")
            if not np.isclose(self.trial.rate_hz, self.actor_motion.rate_hz):
                raise RetargetError(
                    f"trial rate {self.trial.rate_hz} Hz differs from the actor motion's "
                    f"{self.actor_motion.rate_hz} Hz")


@dataclass(frozen=True, eq=False)
class RetargetOutput:
    """Character-space marker targets and the contact schedule.

    Attributes:
        character: the character skeleton, with the actor's landmarks carried onto it.
        motion: the character posed with the actor's rotations (kinematic, before the contact
            correction, which lives in the targets): a reference, not the result.
        targets: marker targets in the character's space, one per actor landmark, every frame.
        observed: (T, M) bool, the actor's marker was seen in that frame (simulate can weight
            the others low).
        planted: (T, 2) bool, left and right foot in contact.
        hand_contact: (T, 2) bool, left and right hand resting on something.
        floor_height_m: the floor both stand on [m].
        leg_ratio: the character's leg length over the actor's (world scaling factor).
        segment_ratios: character segment -> length ratio over its actor segment.
    """

    character: Skeleton
    motion: Motion
    targets: MarkerTrial
    observed: np.ndarray
    planted: np.ndarray
    hand_contact: np.ndarray
    floor_height_m: float
    leg_ratio: float
    segment_ratios: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n_frames, n_markers = self.targets.n_frames, self.targets.n_markers
        object.__setattr__(self, "observed",
                           _bool_array(self.observed, (n_frames, n_markers), "observed"))
        object.__setattr__(self, "planted", _bool_array(self.planted, (n_frames, 2), "planted"))
        object.__setattr__(self, "hand_contact",
                           _bool_array(self.hand_contact, (n_frames, 2), "hand_contact"))
        object.__setattr__(self, "floor_height_m", float(self.floor_height_m))
        object.__setattr__(self, "leg_ratio", float(self.leg_ratio))
        object.__setattr__(self, "segment_ratios", frozen_mapping(
            {k: float(v) for k, v in self.segment_ratios.items()}))

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.targets.names

    def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            **motion_to_arrays(self.motion, "motion_"),
            **trial_to_arrays(self.targets, "targets_"),
            "observed": np.asarray(self.observed),
            "planted": np.asarray(self.planted),
            "hand_contact": np.asarray(self.hand_contact),
        }
        doc = {
            "schema": ARTIFACT_SCHEMA,
            "character": skeleton_to_dict(self.character),
            "floor_height_m": self.floor_height_m,
            "leg_ratio": self.leg_ratio,
            "segment_ratios": dict(self.segment_ratios),
        }
        return arrays, doc

    @classmethod
    def from_artifact(cls, arrays: Mapping[str, np.ndarray], doc: Mapping[str, Any]
                      ) -> RetargetOutput:
        if doc.get("schema") != ARTIFACT_SCHEMA:
            raise RetargetError(
                f"retarget artifact schema {doc.get('schema')!r}; this version reads "
                f"{ARTIFACT_SCHEMA}")
        try:
            return cls(
                character=skeleton_from_dict(doc["character"], "retarget artifact character"),
                motion=motion_from_arrays(arrays, "motion_"),
                targets=trial_from_arrays(arrays, "targets_"),
                observed=arrays["observed"],
                planted=arrays["planted"],
                hand_contact=arrays["hand_contact"],
                floor_height_m=doc["floor_height_m"],
                leg_ratio=doc["leg_ratio"],
                segment_ratios=doc["segment_ratios"],
            )
        except KeyError as exc:
            raise RetargetError(f"retarget artifact lacks {exc}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RetargetOutput):
            return NotImplemented
        a, b = self.motion, other.motion
        ta, tb = self.targets, other.targets
        return (self.character == other.character
                and a.rate_hz == b.rate_hz and a.segment_names == b.segment_names
                and np.array_equal(a.root_position_m, b.root_position_m)
                and np.array_equal(a.joint_rotations, b.joint_rotations)
                and ta.names == tb.names and ta.rate_hz == tb.rate_hz
                and ta.source == tb.source and dict(ta.metadata) == dict(tb.metadata)
                and np.array_equal(ta.positions_m, tb.positions_m, equal_nan=True)
                and np.array_equal(self.observed, other.observed)
                and np.array_equal(self.planted, other.planted)
                and np.array_equal(self.hand_contact, other.hand_contact)
                and self.floor_height_m == other.floor_height_m
                and self.leg_ratio == other.leg_ratio
                and dict(self.segment_ratios) == dict(other.segment_ratios))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class LimbReport:
    """What happened at one foot or hand.

    Attributes:
        contacts: number of contacts.
        contact_s: their total duration [s].
        mean_contact_s: their mean duration [s] (0 without contacts).
        skate_mean_mm_per_frame, skate_max_mm_per_frame: horizontal travel of the character's
            held point per frame during contacts [mm/frame] (the targets simulate receives).
        uncorrected_skate_max_mm_per_frame: the same for the mapped targets before the hold.
        actor_skate_max_mm_per_frame: the same for the actor's fitted landmarks.
        max_correction_mm: largest translation the hold added [mm].
        max_penetration_mm, max_float_mm: feet only: deepest the foot's lowest point goes below
            the floor, highest it floats above it, during contacts [mm] (from the marker
            targets and the character's rest marker heights above its sole).
    """

    contacts: int
    contact_s: float
    mean_contact_s: float
    skate_mean_mm_per_frame: float
    skate_max_mm_per_frame: float
    uncorrected_skate_max_mm_per_frame: float
    actor_skate_max_mm_per_frame: float
    max_correction_mm: float
    max_penetration_mm: float | None
    max_float_mm: float | None

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class RetargetReport:
    """Metrics of one retarget.

    Attributes:
        status: a `Status` value.
        character: the character's name.
        n_frames: frames retargeted.
        contact_anchor: "fixed" or "follow".
        leg_ratio: world scaling factor (character leg length over the actor's).
        segment_ratios: character segment -> length ratio.
        floor_height_m: the floor [m]; floor_estimated: whether it was estimated here.
        limbs: per limb ("left_foot", "right_foot", "left_hand", "right_hand" as configured).
        max_correction_mm: largest hold correction over all limbs [mm].
        actor_landmark_mismatch_mm: largest distance between the given fitted landmarks and
            the actor's forward kinematics [mm].
    """

    status: str
    character: str
    n_frames: int
    contact_anchor: str
    leg_ratio: float
    segment_ratios: Mapping[str, float]
    floor_height_m: float
    floor_estimated: bool
    limbs: Mapping[str, LimbReport]
    max_correction_mm: float
    actor_landmark_mismatch_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "character": self.character,
            "n_frames": self.n_frames,
            "contact_anchor": self.contact_anchor,
            "leg_ratio": self.leg_ratio,
            "segment_ratios": dict(self.segment_ratios),
            "floor_height_m": self.floor_height_m,
            "floor_estimated": self.floor_estimated,
            "limbs": {k: v.to_dict() for k, v in self.limbs.items()},
            "max_correction_mm": self.max_correction_mm,
            "actor_landmark_mismatch_mm": self.actor_landmark_mismatch_mm,
        }


def _limbs(actor: Skeleton, config: RetargetConfig, fitted: np.ndarray,
           trial: MarkerTrial | None) -> tuple[list[_contacts.Limb], list[_contacts.Limb]]:
    """The configured feet and (when hand contacts are looked for) hands.

    Raises:
        RetargetError: the feet are derived and the actor's rest pose does not stand on them
            (`_standing.not_standing_message`: the markers that bend the fit).
    """
    derived: dict[str, tuple[str, ...]] = {}
    if config.left_foot_markers is None or config.right_foot_markers is None:
        try:
            left, right = find_feet(actor)
        except SkeletonError as exc:
            raise RetargetError(
                _standing.not_standing_message(actor, fitted, trial, str(exc))) from None
        derived = {"left_foot_markers": foot_marker_names(actor, left),
                   "right_foot_markers": foot_marker_names(actor, right)}
    if config.detect_hand_contacts and (config.left_hand_markers is None
                                        or config.right_hand_markers is None):
        for setting, hand in zip(("left_hand_markers", "right_hand_markers"),
                                 hand_segments(actor), strict=True):
            derived[setting] = () if hand is None else end_marker_names(actor, hand)

    def make(name: str, is_foot: bool, setting: str) -> _contacts.Limb | None:
        markers = getattr(config, setting)
        if markers is None:
            markers = derived[setting]
        return _contacts.make_limb(actor, name, is_foot, markers, setting)

    feet = [make("left_foot", True, "left_foot_markers"),
            make("right_foot", True, "right_foot_markers")]
    hands = [make("left_hand", False, "left_hand_markers"),
             make("right_hand", False, "right_hand_markers")] \
        if config.detect_hand_contacts else []
    return [f for f in feet if f is not None], [h for h in hands if h is not None]


def _observed(actor: Skeleton, trial: MarkerTrial | None, n_frames: int) -> np.ndarray:
    """(T, M) the trial saw each landmark's marker (all True without a trial)."""
    if trial is None:
        return np.ones((n_frames, len(actor.landmarks)), dtype=bool)
    visible = trial.visible()
    return np.stack([visible[:, trial.names.index(m)] if m in trial.names
                     else np.zeros(n_frames, dtype=bool) for m in actor.landmark_names], axis=1)


def _limb_report(limb: _contacts.Limb, mask: np.ndarray, weights: np.ndarray,
                 correction: np.ndarray, fitted: np.ndarray, mapped: np.ndarray,
                 targets: np.ndarray, character: Skeleton, contact_segment: str, floor: float,
                 rate: float) -> LimbReport:
    idx = list(limb.held_markers)
    runs = _contacts.intervals(mask)
    skate = _contacts.planted_skate_m(targets[:, idx], weights, mask)
    pen = flt = None
    if limb.is_foot:
        heights = _contacts.heights_above_sole_m(character, contact_segment, limb.held_markers)
        lift = _contacts.sole_lift_m(targets[:, idx], floor, heights)[mask]
        pen = float(max(0.0, -np.min(lift)) * MM_PER_M) if lift.size else 0.0
        flt = float(max(0.0, np.max(lift)) * MM_PER_M) if lift.size else 0.0
    durations = [(e - s) / rate for s, e in runs]
    return LimbReport(
        contacts=len(runs),
        contact_s=float(sum(durations)),
        mean_contact_s=float(np.mean(durations)) if durations else 0.0,
        skate_mean_mm_per_frame=_mm(skate, "mean"),
        skate_max_mm_per_frame=_mm(skate, "max"),
        uncorrected_skate_max_mm_per_frame=_mm(
            _contacts.planted_skate_m(mapped[:, idx], weights, mask), "max"),
        actor_skate_max_mm_per_frame=_mm(
            _contacts.planted_skate_m(fitted[:, idx], weights, mask), "max"),
        max_correction_mm=_mm(np.linalg.norm(correction, axis=1), "max"),
        max_penetration_mm=pen,
        max_float_mm=flt,
    )


def _mm(values: np.ndarray, how: str) -> float:
    if values.size == 0:
        return 0.0
    return float((np.max(values) if how == "max" else np.mean(values)) * MM_PER_M)


def run(inputs: RetargetInputs, config: RetargetConfig) -> tuple[RetargetOutput, RetargetReport]:
    """Retarget the actor's fitted landmarks onto the character.

    The steps: resolve the character, check the landmarks against the actor's kinematics, map
    the segments, find the contacts and the floor (`_detect_contacts`), pose the character,
    hold the contacts (`_hold_contacts`), and report.

    Raises:
        RetargetError: the inputs do not fit together (landmarks off the actor's kinematics,
            unmapped segments, unknown contact markers, a character that cannot be resolved).
    """
    actor, motion, fitted = inputs.actor, inputs.actor_motion, inputs.actor_landmarks_m
    rate = motion.rate_hz
    n_frames = motion.n_frames
    character = _resolve_character(inputs)
    actor_poses = forward_kinematics(actor, motion)
    mismatch = _landmark_mismatch_m(actor, motion, actor_poses, fitted, config)

    mapping = build_mapping(actor, character, config.segment_map,
                            pivot_chains=config.unmapped_links == "child")
    # Contacts first: the floor is needed by the world scaling.
    feet, hands = _limbs(actor, config, fitted, inputs.trial)
    floor, floor_estimated, masks, bases = _detect_contacts(actor, fitted, actor_poses, rate,
                                                            feet, hands, config)
    posed = pose_character(mapping, motion, actor_poses, fitted, floor)
    mapped = posed.targets_m
    targets, held = _hold_contacts(mapping, [*feet, *hands], masks, bases, fitted, mapped,
                                   floor, rate, config)
    limbs = {limb.name: _limb_report(limb, masks[limb.name], weights, correction, fitted,
                                     mapped, targets, mapping.character,
                                     mapping.segment_of[limb.end_segment], floor, rate)
             for limb, weights, correction in held}
    max_correction = max((r.max_correction_mm for r in limbs.values()), default=0.0)

    def schedule(names: tuple[str, str]) -> np.ndarray:
        return np.stack([masks.get(n, np.zeros(n_frames, dtype=bool)) for n in names], axis=1)

    planted = schedule(FOOT_NAMES)
    observed = _observed(actor, inputs.trial, n_frames)
    trial = MarkerTrial(
        actor.landmark_names, targets, rate, source=f"retarget onto {mapping.character.name}",
        metadata={"character": mapping.character.name, "actor": actor.name,
                  "floor_height_m": floor, "contact_anchor": config.contact_anchor})
    ratios = mapping.character_ratios()
    output = RetargetOutput(
        character=mapping.character, motion=posed.motion, targets=trial, observed=observed,
        planted=planted, hand_contact=schedule(HAND_NAMES), floor_height_m=floor,
        leg_ratio=mapping.leg_ratio, segment_ratios=ratios)
    status = Status.OK if planted.any() else Status.NO_FOOT_CONTACTS
    if status is Status.NO_FOOT_CONTACTS:
        log.warning("no foot contacts found in %d frames; the targets are the plain mapping",
                    n_frames)
    report = RetargetReport(
        status=status.value, character=mapping.character.name, n_frames=n_frames,
        contact_anchor=config.contact_anchor, leg_ratio=mapping.leg_ratio,
        segment_ratios=ratios, floor_height_m=floor, floor_estimated=floor_estimated,
        limbs=limbs, max_correction_mm=max_correction,
        actor_landmark_mismatch_mm=mismatch * MM_PER_M)
    log.info("retargeted %d frames onto %r (leg ratio %.3f, floor %.3f m, %d foot contacts)",
             n_frames, mapping.character.name, mapping.leg_ratio, floor,
             sum(limbs[n].contacts for n in FOOT_NAMES if n in limbs))
    return output, report


# --- the steps of `run` -----------------------------------------------------------------------

def _resolve_character(inputs: RetargetInputs) -> Skeleton:
    """The character's skeleton: a spec resolved against the actor, or the skeleton given.

    Raises:
        RetargetError: the spec cannot be built on the actor.
    """
    try:
        return (inputs.character.resolve(inputs.actor)
                if isinstance(inputs.character, CharacterSpec) else inputs.character)
    except SkeletonError as exc:
        raise RetargetError(
            f"character cannot be built on actor {inputs.actor.name!r}: {exc}") from None


def _landmark_mismatch_m(actor: Skeleton, motion: Motion, actor_poses: SegmentPoses,
                         fitted: np.ndarray, config: RetargetConfig) -> float:
    """The largest distance between the fitted landmarks and the actor's kinematics [m].

    Raises:
        RetargetError: it exceeds `max_landmark_mismatch_m` (the inputs are not one fit).
    """
    kinematic = landmark_positions(actor, motion, actor_poses)
    n_frames = motion.n_frames
    mismatch = float(np.max(np.linalg.norm(fitted - kinematic, axis=-1))) if n_frames else 0.0
    if mismatch > config.max_landmark_mismatch_m:
        worst = int(np.argmax(np.max(np.linalg.norm(fitted - kinematic, axis=-1), axis=0)))
        raise RetargetError(
            f"actor_landmarks_m is up to {mismatch * MM_PER_M:.1f} mm from the actor's forward "
            f"kinematics (worst: {actor.landmarks[worst].marker}); more than "
            f"max_landmark_mismatch_m = {config.max_landmark_mismatch_m} m: the landmarks, "
            "skeleton and motion do not come from one fit")
    return mismatch


def _detect_contacts(actor: Skeleton, fitted: np.ndarray, actor_poses: SegmentPoses,
                     rate: float, feet: list[_contacts.Limb], hands: list[_contacts.Limb],
                     config: RetargetConfig
                     ) -> tuple[float, bool, dict[str, np.ndarray], dict[str, np.ndarray]]:
    """The actor's foot contacts and the floor, then its resting hands.

    Returns (floor height [m], whether it was estimated, contact mask per limb (T,), planted
    base per foot).
    """
    floor, floor_estimated, masks, bases = _contacts.detect_feet_and_floor(
        actor, fitted, rate, feet,
        contact_height_m=config.contact_height_m, release_height_m=config.release_height_m,
        contact_speed_m_per_s=config.contact_speed_m_per_s,
        release_speed_m_per_s=config.release_speed_m_per_s,
        speed_window_s=config.speed_window_s, min_contact_s=config.min_contact_s,
        min_gap_s=config.min_gap_s, floor_height_m=config.floor_height_m)
    if not feet and config.floor_height_m is None:
        log.warning("no foot markers to find the floor by; it is taken at z = 0")
    for hand in hands:
        masks[hand.name] = _contacts.detect_hand(
            fitted, actor_poses.positions_m[:, 0], rate, hand, floor,
            contact_speed_m_per_s=config.hand_speed_m_per_s,
            release_speed_m_per_s=config.hand_release_speed_m_per_s,
            speed_window_s=config.speed_window_s, min_gap_s=config.min_gap_s,
            hand_min_contact_s=config.hand_min_contact_s,
            hand_floor_clearance_m=config.hand_floor_clearance_m,
            hand_support_motion_m=config.hand_support_motion_m)
    return floor, floor_estimated, masks, bases


def _hold_contacts(mapping: CharacterMapping, limbs: list[_contacts.Limb],
                   masks: Mapping[str, np.ndarray], bases: Mapping[str, np.ndarray],
                   fitted: np.ndarray, mapped: np.ndarray, floor: float, rate: float,
                   config: RetargetConfig
                   ) -> tuple[np.ndarray, list[tuple[_contacts.Limb, np.ndarray, np.ndarray]]]:
    """The mapped targets with each limb's contacts held on the character's floor.

    Returns (targets (T, M, 3) [m], per limb: (limb, hold weights, correction (T, 3) [m])).
    """
    n_frames = mapped.shape[0]
    targets = mapped.copy()
    held = []
    for limb in limbs:
        base = bases[limb.name][list(limb.held)] if limb.name in bases else None
        weights = _contacts.hold_weights(
            fitted, limb, base, rate, config.speed_window_s, config.plant_height_scale_m,
            config.plant_speed_scale_m_per_s)
        correction = np.zeros((n_frames, 3))
        if config.correct_contacts:
            correction = _contacts.limb_correction(
                limb, masks[limb.name], weights, fitted, mapped, mapping.leg_ratio,
                mapping.ratio[limb.end_segment], base, floor,
                fixed=config.anchor is ContactAnchor.FIXED,
                blend_frames=max(1, int(round(config.blend_s * rate))),
                bridge_frames=int(round(config.bridge_s * rate)))
            targets += limb.spatial_weight[None, :, None] * correction[:, None, :]
        held.append((limb, weights, correction))
    if config.correct_contacts:
        # Hands near the floor stand on it as high as the actor's, contact or not.
        for limb, _, correction in held:
            if limb.is_foot:
                continue
            lift = _contacts.hand_floor_correction(
                limb, fitted, targets, mapping.ratio[limb.end_segment], floor,
                config.hand_floor_clearance_m)
            targets[..., 2] += limb.spatial_weight[None, :] * lift[:, None]
            correction[:, 2] += lift
    return targets, held
