"""The estimate stage: the actor's skeleton, joint centres and marker offsets, and its motion.

`run(inputs, config)` is pure: no file I/O, no globals (beyond a memo of compiled CasADi
functions, see `_model`), randomness only from `config.seed`.

Steps (each timed in the report):

1. pre-processing (`_gaps`): spikes out, short gaps filled by a spline, optional low-pass;
2. initial guess (`_joint_centres`): segment frames, SCoRE / sphere / SARA joint centres and
   axes, template fallbacks where the motion does not fix them;
3. frame selection and skeleton fit (`_fit`): bone and landmark offsets refined with the
   poses of frames spanning the range of motion, robust loss, Schur-complement LM;
4. pass one (`_ik`): every frame's pose on the fitted skeleton;
5. the held-out-marker error (`_held_out`), read-only: each marker left out of sampled frames'
   poses in turn, how far the skeleton predicts it.

Steps 2 and 3 are `fit_trials`, which takes one or several pre-processed trials (`prepare`):
`run` calls it with one, `estimate.calibrate` with all of a subject's trials. With a given
skeleton (`EstimateInputs.skeleton`), `run` does step 1 and pass one only (`_run_given`).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from estimate import (
    _gaps,
    _given,
    _held_out,
    _ik,
    _joint_centres,
    _plausible,
    _rest_pose,
    _rules,
    _static,
    _twist,
    _unknown,
)
from estimate._model import (
    HINGE,
    RELAY,
    TIED,
    Topology,
    build_topology,
    state_to_motion,
    theta_from_skeleton,
)
from estimate.config import EstimateConfig
from mocap.errors import EstimateError, format_choices
from mocap.io.artifact import (
    motion_from_arrays,
    motion_to_arrays,
    skeleton_from_dict,
    skeleton_to_dict,
)
from mocap.markers import MarkerSet, MarkerTrial
from mocap.motion import Motion, forward_kinematics, landmark_positions
from mocap.skeleton import JointType, Landmark, Skeleton

if TYPE_CHECKING:
    from estimate import _fit

__all__ = ["EstimateInputs", "EstimateOutput", "EstimateReport", "Prepared", "SkeletonFit",
           "Status", "fit_trials", "prepare", "run"]

log = logging.getLogger(__name__)

Status = _ik.Status
# A frame counts as usable for the fit when at least this fraction of the model's markers
# is seen in it.
_USABLE_FRAME_FRACTION = 0.5
_ARTIFACT_SCHEMA = 1
# Iterations of the per-frame solve that starts the skeleton fit's poses.
_WARM_ITERATIONS = 5


# --- inputs and outputs ---------------------------------------------------------------------------

@dataclass(frozen=True)
class EstimateInputs:
    """What the stage works on.

    Attributes:
        trial: the labelled marker trajectories (metres, NaN = occluded).
        marker_set: which segment each marker is on (its names must all be in the trial).
        template: a skeleton whose segment names, tree and rough proportions the actor's
            skeleton starts from (e.g. `mocap.human_template()`).
        skeleton: the actor's skeleton, given (an `actor_skeleton.json` of a run or of
            `estimate.calibrate`): no fit then, pass one only. Its segments must be the
            template's tree and its landmarks must cover the marker set's markers seen in the
            trial. None: fitted from the trial.
        static: an optional standing trial of the same subject and marker layout: markers of
            the set that only it has (medial condyles, malleoli) are carried into the motion
            trial by their segment's cluster (`_static`) for the `[joints]` rules.
    """

    trial: MarkerTrial
    marker_set: MarkerSet
    template: Skeleton
    skeleton: Skeleton | None = None
    static: MarkerTrial | None = None


@dataclass(frozen=True, eq=False)
class EstimateOutput:
    """The actor: its skeleton (with landmarks) and its motion, every frame of the trial.

    Attributes:
        skeleton: the actor's skeleton; the template's segments and tree, landmarks for every
            marker of the marker set.
        motion: the actor's motion on it (pass one), every frame.
        landmarks_m: (T, M, 3) fitted landmark positions [m], in `marker_names` order.
        marker_names: the marker set's names.
    """

    skeleton: Skeleton
    motion: Motion
    landmarks_m: np.ndarray
    marker_names: tuple[str, ...]

    def __post_init__(self) -> None:
        arr = np.array(self.landmarks_m, dtype=float)
        arr.setflags(write=False)
        object.__setattr__(self, "landmarks_m", arr)
        object.__setattr__(self, "marker_names", tuple(self.marker_names))

    def joint_positions_m(self) -> np.ndarray:
        """(T, J, 3) world position of every segment's joint [m]."""
        return forward_kinematics(self.skeleton, self.motion).positions_m

    def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Arrays for an npz (no object dtype) and a JSON-able document.

        Arrays: the motion (`rate_hz`, `segment_names`, `root_position_m`, `joint_rotations`),
        `joint_positions_m` (T, J, 3), `marker_names`, `landmarks_m` (T, M, 3). Document:
        `{"schema", "skeleton": skeleton_to_dict(...)}`.
        """
        arrays = motion_to_arrays(self.motion)
        arrays["joint_positions_m"] = self.joint_positions_m()
        arrays["marker_names"] = (np.array(list(self.marker_names), dtype=str)
                                  if self.marker_names else np.zeros(0, dtype="<U1"))
        arrays["landmarks_m"] = np.asarray(self.landmarks_m)
        doc = {"schema": _ARTIFACT_SCHEMA, "skeleton": skeleton_to_dict(self.skeleton)}
        return arrays, doc

    @classmethod
    def from_artifact(cls, arrays: dict[str, np.ndarray], doc: dict[str, Any]) -> EstimateOutput:
        """Inverse of `to_artifact` (joint positions are recomputed, not read)."""
        if doc.get("schema") != _ARTIFACT_SCHEMA:
            raise EstimateError(f"estimate artifact schema {doc.get('schema')!r}; this version "
                                f"reads {_ARTIFACT_SCHEMA}")
        return cls(skeleton=skeleton_from_dict(doc["skeleton"], "estimate artifact"),
                   motion=motion_from_arrays(arrays),
                   landmarks_m=arrays["landmarks_m"],
                   marker_names=tuple(str(n) for n in arrays["marker_names"]))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, EstimateOutput):
            return NotImplemented
        a, b = self.motion, other.motion
        return (self.skeleton == other.skeleton and self.marker_names == other.marker_names
                and np.array_equal(self.landmarks_m, other.landmarks_m)
                and a.rate_hz == b.rate_hz and a.segment_names == b.segment_names
                and np.array_equal(a.root_position_m, b.root_position_m)
                and np.array_equal(a.joint_rotations, b.joint_rotations))

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class EstimateReport:
    """What the stage did and how well it fits (all lengths in metres, times in seconds).

    Attributes:
        status: overall outcome (the worse of the fit's and pass one's `Status` value).
        fit: the skeleton fit's solver outcome: status, iterations, costs [m^2] (initial,
            final, after every iteration), the fit frames.
        pass_one: pass one's outcome: status, iterations per frame (mean, max), frame counts.
        residuals: marker residuals of the final motion against the cleaned, observed (not
            filled) samples: per marker (rms_m, max_m, samples) and per frame (rms_m, max_m
            lists, NaN-free: frames without any sample get 0 and are counted), with the median
            and 95th percentile of the per-frame RMS.
        bone_lengths_m: each segment's bone length (joint to far end) [m].
        joint_centres: per segment, how its joint centre was found (method, technique, detail,
            the `[joints]` rule sources that placed it with their uncertainties, the fitted
            centre's uncertainty relative to its parent joint `uncertainty_mm`,
            fell_back).
        fell_back: one sentence per thing that came from the template instead of the data.
        preprocessing: spikes rejected, samples filled, samples still missing, per marker.
        timings_s: time per step [s].
        scale: the actor's overall size relative to the template (marker distances).
        hinge_axes: per hinge segment, how its axis was found.
        held_out: the held-out-marker error (`_held_out`): each seen marker left out of its
            frame's pose on up to 100 sampled frames, the distance of its landmark from its
            observed position [m] (`median_m`, `p95_m`, `per_marker_median_m`,
            `fitted_median_m`), `samples`, `frames_used`, `seconds`, `share_of_stage` and
            more (`_held_out.HeldOut.to_report`).
        knee_frames: per knee (keyed by the shank) how its thigh and shank frames were
            turned about their bones, when the marker set asks for the flexion axis
            (`_twist`): the SARA axis and its quality, the flexion range, the turns [deg], or
            why they were left as fitted; empty otherwise.
        rest_pose: segments whose bone pointed more than 60 deg from the template's at rest
            and whose frames were turned onto it (`_rest_pose`), with that angle [deg];
            empty for a standing capture.
        plausibility: whether the skeleton could be a person's (`_plausible`): its standing
            height [m], the left/right bone length differences, and `issues` (sentences; empty
            when none).
    """

    status: str
    fit: dict[str, Any]
    pass_one: dict[str, Any]
    residuals: dict[str, Any]
    bone_lengths_m: dict[str, float]
    joint_centres: dict[str, dict[str, Any]]
    fell_back: tuple[str, ...]
    preprocessing: dict[str, Any]
    timings_s: dict[str, float]
    scale: float
    hinge_axes: dict[str, str] = field(default_factory=dict)
    held_out: dict[str, Any] = field(default_factory=dict)
    knee_frames: dict[str, Any] = field(default_factory=dict)
    rest_pose: dict[str, Any] = field(default_factory=dict)
    plausibility: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (floats, ints, strings, bools, lists, dicts)."""
        return _jsonable({
            "status": self.status,
            "fit": self.fit,
            "pass_one": self.pass_one,
            "residuals": self.residuals,
            "bone_lengths_m": self.bone_lengths_m,
            "joint_centres": self.joint_centres,
            "fell_back": list(self.fell_back),
            "preprocessing": self.preprocessing,
            "timings_s": self.timings_s,
            "scale": self.scale,
            "hinge_axes": self.hinge_axes,
            "held_out": self.held_out,
            "knee_frames": self.knee_frames,
            "rest_pose": self.rest_pose,
            "plausibility": self.plausibility,
        })


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    return value


# --- checks ---------------------------------------------------------------------------------------

def _check_inputs(inputs: EstimateInputs, config: EstimateConfig, *, fit: bool = True
                  ) -> tuple[MarkerSet, MarkerTrial]:
    """The marker set and the trial restricted to it, after the checks (`fit`: also the
    frame count the skeleton fit needs)."""
    if not isinstance(inputs, EstimateInputs):
        raise EstimateError(f"estimate.run needs EstimateInputs; got {type(inputs).__name__}")
    if not isinstance(config, EstimateConfig):
        raise EstimateError(f"estimate.run needs an EstimateConfig; got {type(config).__name__}")
    template = inputs.template
    static_names = inputs.static.names if inputs.static is not None else ()
    if inputs.static is not None:
        _static.check_layout(inputs.static, inputs.trial, inputs.marker_set)
    marker_set, _ = inputs.marker_set.restricted_to(inputs.trial.names)
    _, missing = inputs.marker_set.restricted_to((*inputs.trial.names, *static_names))
    if missing:
        where = inputs.trial.source or "the trial"
        if inputs.static is not None:
            where += f" and the static trial {inputs.static.source}"
        log.warning("marker set %r names %d markers that %s lack(s) (%s): they are left out; "
                    "their segments follow the template unless other markers frame them "
                    "(`marionette markers check SET TRIAL` shows the set against the trial)",
                    marker_set.name, len(missing), where,
                    ", ".join(missing[:10]) + (f" and {len(missing) - 10} more"
                                                if len(missing) > 10 else ""))
        _warn_thinned_segments(inputs.marker_set, set(inputs.trial.names) | set(static_names))
    trial = inputs.trial.select(marker_set.names)
    unknown = sorted({m.segment for m in marker_set.markers} - set(template.segment_names))
    if unknown:
        raise EstimateError(
            f"marker set {marker_set.name!r} puts markers on segments {unknown} that template "
            f"{template.name!r} does not have; its segments: "
            f"{format_choices(template.segment_names)}")
    for h in config.hinge_joints:
        if h not in template.segment_names:
            raise EstimateError(
                f"hinge_joints names {h!r}, not a segment of template {template.name!r}; "
                f"segments: {format_choices(template.segment_names)}")
        if template.segment(h).parent is None:
            raise EstimateError(f"hinge_joints names the root {h!r}; the root moves freely")
    if config.cutoff_hz is not None and not config.cutoff_hz < 0.5 * trial.rate_hz:
        raise EstimateError(
            f"cutoff_hz = {config.cutoff_hz} Hz must be below half the trial's rate "
            f"({0.5 * trial.rate_hz} Hz)")
    if fit and trial.n_frames < config.min_fit_frames:
        raise EstimateError(
            f"{trial.source or 'the trial'} has {trial.n_frames} frames; the skeleton fit needs "
            f"at least min_fit_frames = {config.min_fit_frames}")
    return marker_set, trial


def thinned_segments(marker_set: MarkerSet, available: set[str]
                     ) -> list[tuple[str, list[str]]]:
    """Segments the set gives three markers or more that keep only one or two: (segment, the
    markers it keeps). Such a segment has no rigid frame of its own; it turns about its joint
    centre, found from the motion or the template."""
    out = []
    for segment in marker_set.segments():
        names = [m.name for m in marker_set.markers if m.segment == segment]
        kept = [n for n in names if n in available]
        if len(names) >= 3 and 0 < len(kept) < 3:
            out.append((segment, kept))
    return out


def _warn_thinned_segments(marker_set: MarkerSet, available: set[str]) -> None:
    for segment, kept in thinned_segments(marker_set, available):
        log.warning("segment %r keeps only %s of its markers: it has no frame of its own and "
                    "turns about its joint centre; a third marker, a static trial (--static) "
                    "or a [joints] rule for its joint would frame it", segment, kept)


def _template_offset(template: Skeleton, marker: str, segment: str, spec_offset: Any
                     ) -> tuple[np.ndarray, str | None]:
    """Initial landmark offset of a marker and a note when it is not the template's."""
    for lm in template.landmarks:
        if lm.marker == marker and lm.segment == segment:
            return np.array(lm.offset_m), None
    if spec_offset is not None:
        return np.array(spec_offset, dtype=float), None
    end = template.segment(segment).end_m
    return 0.5 * end, (f"marker {marker!r}: template {template.name!r} has no landmark for it "
                       f"on {segment!r}; started from the middle of the bone")


# --- the actor's skeleton -------------------------------------------------------------------------

def _main_child(template: Skeleton, name: str) -> str | None:
    """The child whose joint is the template segment's far end (None for a leaf)."""
    seg = template.segment(name)
    kids = template.children(name)
    if not kids:
        return None
    gaps = [float(np.linalg.norm(template.segment(k).offset_m - seg.end_m)) for k in kids]
    best = int(np.argmin(gaps))
    return kids[best] if gaps[best] < 1e-6 + 0.05 * float(np.linalg.norm(seg.end_m)) else None


def _assemble(template: Skeleton, top: Topology, theta: np.ndarray, scale: float,
              marker_set: MarkerSet, template_landmarks: dict[str, np.ndarray],
              name: str) -> tuple[Skeleton, dict[str, float], list[str]]:
    """The actor's skeleton from theta; template proportions for what the model lacks.

    Returns the skeleton, each segment's scale against the template, and fallback notes.
    """
    notes: list[str] = []
    active = {n: j for j, n in enumerate(top.segment_names)}
    hinges = top.hinge_of()
    offsets: dict[str, np.ndarray] = {}
    for seg in template.segments:
        j = active.get(seg.name)
        if j is not None and j > 0:
            offsets[seg.name] = theta[top.offset_slot(j): top.offset_slot(j) + 3].copy()
    factors: dict[str, float] = {}
    for seg in template.segments:  # parents first
        child = _main_child(template, seg.name)
        if child is not None and child in offsets and seg.name in active:
            t_len = float(np.linalg.norm(template.segment(child).offset_m))
            factors[seg.name] = float(np.linalg.norm(offsets[child])) / t_len if t_len > 0 \
                else scale
        elif seg.name in active or seg.parent is None:
            factors[seg.name] = scale
        else:
            factors[seg.name] = factors[seg.parent]
        if seg.parent is not None and seg.name not in offsets:
            offsets[seg.name] = seg.offset_m * factors[seg.parent]
            notes.append(f"segment {seg.name!r} carries no seen marker: its joint and length "
                         "are the template's, scaled like its parent")
    segments = []
    for seg in template.segments:
        f = factors[seg.name]
        child = _main_child(template, seg.name)
        end = offsets[child].copy() if child is not None else seg.end_m * f
        j = active.get(seg.name)
        joint, axis = seg.joint, seg.axis
        if j is not None and hinges[j] >= 0:
            h = hinges[j]
            a = theta[top.axis_slot(h): top.axis_slot(h) + 3]
            joint, axis = JointType.HINGE, a / np.linalg.norm(a)
        elif seg.joint is JointType.HINGE and j is not None:
            joint = JointType.BALL
        segments.append(replace(
            seg,
            offset_m=np.zeros(3) if seg.parent is None else offsets[seg.name],
            end_m=end,
            joint=joint,
            axis=axis,
            radius_m=seg.radius_m * f,
            capsule_m=None if seg.capsule_m is None else seg.capsule_m * f,
            mass_kg=None if seg.mass_kg is None else seg.mass_kg * scale**3,
        ))
    model_markers = {m: i for i, m in enumerate(top.marker_names)}
    landmarks = []
    for spec in marker_set.markers:
        i = model_markers.get(spec.name)
        if i is not None:
            off = theta[top.landmark_slot(i): top.landmark_slot(i) + 3]
        else:
            off = template_landmarks[spec.name] * factors[spec.segment]
            notes.append(f"marker {spec.name!r} is never seen: its offset is the template's, "
                         "scaled")
        landmarks.append(Landmark(spec.name, spec.segment, off))
    skeleton = Skeleton(name, tuple(segments), tuple(landmarks))
    # Stand the rest pose on z = 0 (the lowest capsule point), for whoever simulates it.
    bottom = skeleton.sole_height_m()
    root = replace(skeleton.segments[0], offset_m=np.array([0.0, 0.0, -bottom]))
    skeleton = skeleton.with_segments((root, *skeleton.segments[1:]))
    return skeleton, factors, notes


# --- anatomical joint centres ---------------------------------------------------------------------

@dataclass(frozen=True)
class _RuleCentres:
    """The `[joints]` rules' centres, combined per joint.

    Attributes:
        centres: segment -> (world positions per frame (T, 3) [m], NaN where none; the
            sources, for the report).
        sigmas: segment -> the combined uncertainty per frame (T,) [m] (inf where none).
        sources: segment -> [(source, sigma [m], detail)] of every rule that applied.
        notes: rules that could not apply, and why.
    """

    centres: dict[str, tuple[np.ndarray, str]]
    sigmas: dict[str, np.ndarray]
    sources: dict[str, list[tuple[str, float, str]]]
    notes: list[str]


def _subject(trial: MarkerTrial, config: EstimateConfig) -> dict[str, float]:
    """Subject measurements: the trial's (C3D PROCESSING), then the configuration's."""
    found = trial.metadata.get("subject", {})
    subject = {str(k): float(v) for k, v in found.items()} if hasattr(found, "items") else {}
    subject.update(config.subject)
    return subject


def _rule_markers(full_set: MarkerSet, static_trial: MarkerTrial | None,
                  names: tuple[str, ...], cleaned: _gaps.Cleaned, config: EstimateConfig
                  ) -> tuple[MarkerSet, tuple[str, ...], np.ndarray, list[str]]:
    """What the `[joints]` rules read: the cleaned markers plus, with a static trial, the
    set's static-only markers carried into the motion trial (`_static.carry`).

    Returns (the marker set restricted to those markers, their names, positions (T, K, 3) [m],
    notes on markers that could not be carried).
    """
    if static_trial is None:
        rule_set, _ = full_set.restricted_to(names)
        return rule_set, names, cleaned.positions_m, []
    static_clean, _ = _preprocess(static_trial, config)
    static = MarkerTrial(static_trial.names, static_clean.positions_m, static_trial.rate_hz,
                         static_trial.source)
    full_set, _ = full_set.restricted_to((*names, *static.names))
    carried = _static.carry(static, cleaned.positions_m, names, full_set)
    log.info("static trial %s: carried %s into the motion trial", static.source,
             ", ".join(f"{m} (by {'/'.join(c)})" for m, c in carried.clusters.items()) or "none")
    rule_set, _ = full_set.restricted_to((*names, *carried.clusters))
    kept = [i for i, n in enumerate(carried.names) if n in carried.clusters]
    positions = np.concatenate([cleaned.positions_m, carried.positions_m[:, kept]], axis=1)
    return (rule_set, (*names, *(carried.names[i] for i in kept)), positions,
            list(carried.notes))


def _joint_rules(marker_set: MarkerSet, names: tuple[str, ...], positions_m: np.ndarray,
                 template: Skeleton, subject: dict[str, float]) -> _RuleCentres:
    """Evaluate the marker set's `[joints]` rules on the cleaned markers (`_rules`)."""
    points, notes = _rules.evaluate(marker_set, names, positions_m, template, subject)
    n = positions_m.shape[0]
    centres: dict[str, tuple[np.ndarray, str]] = {}
    sigmas: dict[str, np.ndarray] = {}
    sources: dict[str, list[tuple[str, float, str]]] = {}
    for seg, rule_points in points.items():
        mean, sigma = _rules.combined(rule_points, n)
        label = " + ".join(p.source for p in rule_points)
        centres[seg] = (mean, label)
        sigmas[seg] = sigma
        sources[seg] = [(p.source, p.sigma_m, p.detail) for p in rule_points]
    return _RuleCentres(centres, sigmas, sources, notes)


def _with_rule_points(top: Topology, markers: np.ndarray, weights: np.ndarray,
                      rules: _RuleCentres) -> tuple[np.ndarray, np.ndarray]:
    """The rules' joint centres appended as virtual markers (at their segment's origin, in
    `top`'s order after the real ones), each weighted against a real marker by the inverse
    ratio of the variances: (ASSUMED_MARKER_ERROR_M / sigma)^2."""
    if not rules.centres:
        return markers, weights
    pts = np.stack([rules.centres[seg][0] for seg in rules.centres], axis=1)
    sig = np.stack([rules.sigmas[seg] for seg in rules.centres], axis=1)
    ok = np.isfinite(pts).all(axis=2) & np.isfinite(sig)
    w = np.where(ok, (_joint_centres.ASSUMED_MARKER_ERROR_M / np.where(ok, sig, 1.0)) ** 2, 0.0)
    assert top.n_markers == markers.shape[1] + pts.shape[1]
    return (np.concatenate([markers, np.where(ok[..., None], pts, np.nan)], axis=1),
            np.concatenate([weights, w], axis=1))


# --- report helpers -------------------------------------------------------------------------------

def _runs(frames: np.ndarray, limit: int = 5) -> list[list[int]]:
    """[[first, last], ...] of the runs of consecutive frame indices (the first `limit`)."""
    if frames.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(frames) > 1)
    starts = np.concatenate([[frames[0]], frames[breaks + 1]])
    ends = np.concatenate([frames[breaks], [frames[-1]]])
    return [[int(a), int(b)] for a, b in zip(starts[:limit], ends[:limit], strict=True)]


def _frame_stats(err: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame RMS and max of (T, M) errors (NaN = no sample), and which frames have one."""
    seen = np.isfinite(err)
    e0 = np.where(seen, err, 0.0)
    n_frame = seen.sum(axis=1)
    return np.sqrt((e0**2).sum(axis=1) / np.maximum(n_frame, 1)), e0.max(axis=1), n_frame > 0


def _residuals(landmarks_m: np.ndarray, observed_m: np.ndarray, names: tuple[str, ...],
               rejected_beyond_m: float) -> dict[str, Any]:
    """Marker residuals; samples farther than `rejected_beyond_m` from their landmark are
    rejected (named per marker with their frames) and left out of every figure but
    `all_samples`."""
    err_all = np.linalg.norm(landmarks_m - observed_m, axis=2)  # NaN where not observed
    far = np.isfinite(err_all) & (err_all > rejected_beyond_m)
    err = np.where(far, np.nan, err_all)
    seen = np.isfinite(err)
    e0 = np.where(seen, err, 0.0)
    frame_rms, frame_max, has = _frame_stats(err)
    all_rms, _, all_has = _frame_stats(err_all)
    n_marker = seen.sum(axis=0)
    marker_rms = np.sqrt((e0**2).sum(axis=0) / np.maximum(n_marker, 1))
    n_seen_all = int(np.isfinite(err_all).sum())
    return {
        "per_marker": {n: {"rms_m": float(marker_rms[i]), "max_m": float(e0[:, i].max()),
                           "samples": int(n_marker[i])} for i, n in enumerate(names)},
        "per_frame_rms_m": frame_rms.tolist(),
        "per_frame_max_m": frame_max.tolist(),
        "frames_without_samples": int((~has).sum()),
        "median_frame_rms_m": float(np.median(frame_rms[has])) if has.any() else 0.0,
        "p95_frame_rms_m": float(np.percentile(frame_rms[has], 95)) if has.any() else 0.0,
        "rms_m": float(np.sqrt((e0**2).sum() / max(int(seen.sum()), 1))),
        "max_m": float(e0.max()) if e0.size else 0.0,
        "rejected": {
            "beyond_m": rejected_beyond_m,
            "samples": int(far.sum()),
            "fraction": float(far.sum() / max(n_seen_all, 1)),
            "per_marker": {n: {"samples": int(far[:, i].sum()),
                               "frames": _runs(np.flatnonzero(far[:, i]))}
                           for i, n in enumerate(names) if far[:, i].any()},
        },
        "all_samples": {
            "median_frame_rms_m": float(np.median(all_rms[all_has])) if all_has.any() else 0.0,
            "p95_frame_rms_m": float(np.percentile(all_rms[all_has], 95))
            if all_has.any() else 0.0,
        },
    }


def fit_on_frames(top: Topology, guess: Any, start: Any, markers: np.ndarray,
                  weights: np.ndarray, frames: np.ndarray, config: EstimateConfig,
                  virtual: tuple[int, ...] = ()) -> tuple[Any, Any]:
    """The skeleton fit on the chosen frames: warm-started poses, then the joint LM fit.

    Returns (warm-start result, fit result); shared by `run` and bench/estimate.py so the
    benchmark times exactly what the stage runs.
    """
    # The fit refines these poses with the skeleton: a few iterations from the guess suffice.
    warm = _ik.solve_poses(top, guess.theta, markers[frames], weights[frames],
                           start.take(frames), huber_delta_m=config.huber_delta_m,
                           max_iterations=min(config.ik_max_iterations, _WARM_ITERATIONS),
                           step_tolerance=config.ik_step_tolerance_rad)
    from estimate import _fit  # scipy.linalg: only a fit needs it, not --skeleton

    fit = _fit.fit_skeleton(top, markers[frames], weights[frames], guess.theta, warm.state,
                            frames, huber_delta_m=config.huber_delta_m,
                            prior_weight=config.prior_weight,
                            symmetry_weight=config.symmetry_weight,
                            weak_axes=guess.weak_axes,
                            max_iterations=config.fit_max_iterations,
                            rel_tolerance=config.fit_rel_tolerance,
                            fixed_landmarks=virtual)
    return warm, fit


def _worse(a: Status, b: Status) -> Status:
    order = [Status.CONVERGED, Status.NO_IMPROVEMENT, Status.MAX_ITERATIONS]
    return a if order.index(a) >= order.index(b) else b


# --- the stage ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Prepared:
    """One trial, pre-processed for the fit (`prepare`).

    Attributes:
        trial: the trial, restricted to the marker set's markers in its order.
        cleaned: spikes out, short gaps filled, optional low-pass (`_gaps.clean`).
        observed: (T, M, 3) the positions actually observed [m]: NaN where filled or missing.
    """

    trial: MarkerTrial
    cleaned: _gaps.Cleaned
    observed: np.ndarray


@dataclass(frozen=True)
class SkeletonFit:
    """The skeleton fit over one or several pre-processed trials (`fit_trials`). Frame indices
    count through the trials in order, as if they were one (poses are per frame).

    Attributes:
        top: the model.
        guess: the initial guess (joint centres, scale, hinge axes).
        warm: the warm start of the fit frames' poses.
        fit: the fit (theta, the fit frames' poses, solver outcome).
        frames: (N,) the fit frames.
        markers: (T, M_model, 3) the model markers' cleaned positions [m], all trials.
        weights: (T, M_model) their weights (0 where missing).
        model_names: the model's markers (those seen at least once).
        never: the marker set's markers never seen.
        template_landmarks: every marker's initial landmark offset [m].
        notes: where an initial landmark offset is not the template's.
        starts: the first frame of each trial.
        virtual: the model markers that are the `[joints]` rules' joint centres (after the
            real ones in `markers`; pass one gives them no weight).
        rules: the rules' centres, combined per joint.
    """

    top: Topology
    guess: _joint_centres.InitialGuess
    warm: _ik.IKResult
    fit: _fit.FitResult
    frames: np.ndarray
    markers: np.ndarray
    weights: np.ndarray
    model_names: tuple[str, ...]
    never: list[str]
    template_landmarks: dict[str, np.ndarray]
    notes: list[str]
    starts: tuple[int, ...]
    virtual: tuple[int, ...] = ()
    rules: _RuleCentres | None = None


def prepare(trial: MarkerTrial, config: EstimateConfig) -> Prepared:
    """Step 1 on one trial (already restricted to the marker set)."""
    cleaned, observed = _preprocess(trial, config)
    return Prepared(trial, cleaned, observed)


def _joined(prepared: Sequence[Prepared]) -> Prepared:
    """Several pre-processed trials as one (frames concatenated; the highest rate)."""
    if len(prepared) == 1:
        return prepared[0]
    first = prepared[0].trial
    trial = MarkerTrial(first.names, np.concatenate([p.trial.positions_m for p in prepared]),
                        max(p.trial.rate_hz for p in prepared),
                        " + ".join(p.trial.source or f"trial {i + 1}"
                                   for i, p in enumerate(prepared)))
    cleaned = _gaps.Cleaned(*(np.concatenate([getattr(p.cleaned, f) for p in prepared])
                              for f in ("positions_m", "spikes", "filled", "missing")))
    return Prepared(trial, cleaned, np.concatenate([p.observed for p in prepared]))


def fit_trials(template: Skeleton, marker_set: MarkerSet, prepared: Sequence[Prepared],
               config: EstimateConfig, *, static: MarkerTrial | None = None,
               full_set: MarkerSet | None = None,
               timings: dict[str, float] | None = None) -> SkeletonFit:
    """Steps 2 and 3: the initial guess and the skeleton fit over pre-processed trials.

    The trials' frames are joined for the initial guess and the frame selection (so the fit
    frames span the range of motion of all of them); the trials share the marker set.

    Args:
        template: the template skeleton.
        marker_set: the marker set (every trial restricted to it, in its order).
        prepared: the trials, each pre-processed on its own (`prepare`).
        config: the stage's settings.
        static: a standing trial of the subject: the set's markers only it has are carried
            into the trials for the `[joints]` rules (`_rule_markers`).
        full_set: the marker set before it was restricted to the trials' markers (its
            static-only markers and rules); None: `marker_set`.
        timings: where each step's time goes [s] (initial_guess, frame_selection, fit).

    Raises:
        EstimateError: the root is never seen, too few usable frames, a bad hinge.
    """
    timings = {} if timings is None else timings
    full = full_set or marker_set
    names = marker_set.names
    starts = tuple(int(v) for v in np.cumsum([0] + [p.trial.n_frames for p in prepared[:-1]]))
    joined = _joined(prepared)
    trial, cleaned = joined.trial, joined.cleaned
    model_names, never = _seen_markers(template, marker_set, trial, cleaned)
    rule_set, rule_names, rule_positions, carried_notes = _rule_markers(
        full, static, names, cleaned, config)
    rules = _joint_rules(rule_set, rule_names, rule_positions, template,
                         _subject(trial, config))
    top = _topology(template, marker_set, model_names, config, rules)
    markers, weights = _model_markers(marker_set, trial, cleaned, model_names, config)
    markers, weights = _with_rule_points(top, markers, weights, rules)
    virtual = tuple(range(len(model_names), top.n_markers))
    tpl_landmarks, notes = _template_landmarks(
        template, marker_set, _unknown_offsets(template, marker_set, names, cleaned, static))
    lacking = [n for n in full.names if n not in rule_names]
    if lacking:
        notes.append(f"markers of the set not in the trial (left out): {lacking}")
    notes.extend(carried_notes)
    notes.extend(rules.notes)

    # 2. Initial guess.
    t0 = time.perf_counter()
    tpl_model = np.array([tpl_landmarks[n] for n in model_names] + [np.zeros(3)] * len(virtual))
    guess = _joint_centres.initial_guess(
        top, template, tpl_model.reshape(-1, 3), markers, trial.rate_hz,
        rules={top.segment_names.index(seg): (pts, src) for seg, (pts, src) in
               rules.centres.items()},
        virtual=frozenset(virtual))
    start = _ik.chain_init(top, guess.theta, markers, weights)
    timings["initial_guess"] = time.perf_counter() - t0

    # 3. Skeleton fit on frames spanning the range of motion.
    t0 = time.perf_counter()
    from estimate import _fit

    frames = _fit.select_frames(top, start, weights, config.n_fit_frames, config.seed)
    timings["frame_selection"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm, fit = fit_on_frames(top, guess, start, markers, weights, frames, config, virtual)
    timings["fit"] = time.perf_counter() - t0
    log.info("skeleton fit on %d frames: %s after %d iterations, cost %.4g -> %.4g m^2",
             frames.size, fit.status.value, fit.iterations, fit.cost_initial, fit.cost_final)
    return SkeletonFit(top, guess, warm, fit, frames, markers, weights, model_names, never,
                       tpl_landmarks, notes, starts, virtual, rules)


def frame_conventions(marker_set: MarkerSet, sf: SkeletonFit, template: Skeleton,
                      skeleton: Skeleton, motion: Motion
                      ) -> tuple[Skeleton, Motion, dict[str, Any], dict[str, Any]]:
    """The skeleton and motion with their segment frames set by the conventions (gauge
    changes: every pose stays): a rest pose far from the template's turned onto its bone
    directions (`_rest_pose`), then, when the marker set asks for it
    (`MarkerSet.knee_frames`), the thigh and shank frames turned onto each knee's flexion axis
    found over the skeleton fit's frames (`_twist`).

    Returns:
        (skeleton, motion, the rest-pose report, the knee-frames report).
    """
    fit_motion = state_to_motion(sf.top, skeleton, sf.fit.state, sf.fit.theta, motion.rate_hz)
    both = Motion(motion.rate_hz, motion.segment_names,
                  np.concatenate([motion.root_position_m, fit_motion.root_position_m]),
                  np.concatenate([motion.joint_rotations, fit_motion.joint_rotations]))
    skeleton, both, rest = _rest_pose.stand_rest_pose(skeleton, both, template)
    n = motion.n_frames
    motion = Motion(motion.rate_hz, motion.segment_names, both.root_position_m[:n],
                    both.joint_rotations[:n])
    fit_motion = Motion(motion.rate_hz, motion.segment_names, both.root_position_m[n:],
                        both.joint_rotations[n:])
    if marker_set.knee_frames != "flexion_axis":
        return skeleton, motion, rest, {}
    skeleton, motion, knees = _twist.align_knee_twist(skeleton, motion, fit_motion)
    return skeleton, motion, rest, knees


def assemble(template: Skeleton, marker_set: MarkerSet, sf: SkeletonFit) -> tuple[
        Skeleton, list[str]]:
    """The actor's skeleton of a fit (`fit_trials`), and the notes where the template decided."""
    skeleton, _, notes = _assemble(template, sf.top, sf.fit.theta, sf.guess.scale, marker_set,
                                   sf.template_landmarks, f"{template.name}_actor")
    return skeleton, notes


def fell_back(template: Skeleton, sf: SkeletonFit, assemble_notes: list[str]) -> list[str]:
    """The report's `fell_back` of a fit: every place where the template, not the data,
    decided."""
    return _fell_back(template, sf.top, sf.guess, sf.notes, assemble_notes)


def run(inputs: EstimateInputs, config: EstimateConfig) -> tuple[EstimateOutput, EstimateReport]:
    """Estimate the actor's skeleton and motion from a marker trial.

    With `inputs.skeleton` given, the skeleton is not fitted: pass one only, on it.

    Args:
        inputs: the trial, its marker set and the template skeleton (and optionally the
            actor's skeleton, or a static trial).
        config: the stage's settings.

    Returns:
        (output, report).

    Raises:
        MarkerSetError: marker set names missing from the trial (listing them and what the
            trial has); a given skeleton without landmarks for markers seen in the trial.
        EstimateError: the input cannot be estimated (unknown segments, the root segment never
            seen, too few frames, a bad hinge or filter setting, a given skeleton whose
            segments are not the template's).
    """
    if isinstance(inputs, EstimateInputs) and inputs.skeleton is not None:
        return _run_given(inputs, config)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    marker_set, trial = _check_inputs(inputs, config)
    template = inputs.template
    names = marker_set.names

    # 1. Pre-processing.
    t0 = time.perf_counter()
    prepared = prepare(trial, config)
    timings["preprocess"] = time.perf_counter() - t0

    # 2 and 3. Initial guess and skeleton fit.
    sf = fit_trials(template, marker_set, [prepared], config, static=inputs.static,
                    full_set=inputs.marker_set, timings=timings)
    top, guess, fit = sf.top, sf.guess, sf.fit

    # 4. Pass one on every frame.
    t0 = time.perf_counter()
    # Pass one follows the markers alone: the rules' joint points only shaped the skeleton.
    pass_weights = sf.weights.copy()
    pass_weights[:, list(sf.virtual)] = 0.0
    ik, _ = _ik.solve_trial(top, fit.theta, sf.markers, pass_weights,
                            huber_delta_m=config.huber_delta_m,
                            max_iterations=config.ik_max_iterations,
                            step_tolerance=config.ik_step_tolerance_rad)
    timings["pass_one"] = time.perf_counter() - t0

    # The held-out-marker error (read-only: the skeleton and poses stay as they are).
    observed = np.concatenate(
        [prepared.observed[:, [names.index(n) for n in sf.model_names]],
         np.full((trial.n_frames, len(sf.virtual), 3), np.nan)], axis=1)
    held = _held_out.held_out_error(top, fit.theta, sf.markers, pass_weights, observed,
                                    ik.state, huber_delta_m=config.huber_delta_m,
                                    max_iterations=config.ik_max_iterations,
                                    step_tolerance=config.ik_step_tolerance_rad)
    timings["held_out"] = held.seconds

    # Outputs.
    skeleton, assemble_notes = assemble(template, marker_set, sf)
    motion = state_to_motion(top, skeleton, ik.state, fit.theta, trial.rate_hz)
    skeleton, motion, rest_pose, knee_frames = frame_conventions(marker_set, sf, template,
                                                                 skeleton, motion)
    landmarks = landmark_positions(skeleton, motion)  # skeleton.landmarks == marker set order
    output = EstimateOutput(skeleton, motion, landmarks, names)
    timings["total"] = time.perf_counter() - t_start

    report = EstimateReport(
        status=_worse(fit.status, ik.status).value,
        fit=_fit_summary(fit, sf.warm, sf.frames),
        pass_one=_pass_one_summary(ik, trial.n_frames, timings["pass_one"]),
        residuals=_residuals(landmarks, prepared.observed, names, config.rejected_beyond_m),
        bone_lengths_m=skeleton.bone_lengths_m(),
        joint_centres=_joint_report(template, guess,
                                    centre_uncertainty_m(top, fit, trial.duration_s,
                                                         sf.virtual), sf.rules),
        fell_back=tuple(fell_back(template, sf, assemble_notes)),
        preprocessing=_preprocessing_summary(prepared.cleaned, names, sf.never, config),
        timings_s=timings,
        scale=guess.scale,
        hinge_axes=dict(guess.hinge_axes),
        held_out=held.to_report(sf.model_names, timings["total"]),
        knee_frames=knee_frames,
        rest_pose=rest_pose,
        plausibility=_plausible.plausibility(skeleton, motion),
    )
    return output, report


def _run_given(inputs: EstimateInputs, config: EstimateConfig
               ) -> tuple[EstimateOutput, EstimateReport]:
    """`run` with the actor's skeleton given: pre-processing and pass one on it, no fit."""
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    marker_set, trial = _check_inputs(inputs, config, fit=False)
    template, names = inputs.template, marker_set.names
    assert inputs.skeleton is not None

    t0 = time.perf_counter()
    prepared = prepare(trial, config)
    timings["preprocess"] = time.perf_counter() - t0
    model_names, never = _seen_markers(template, marker_set, trial, prepared.cleaned)
    tpl_landmarks, _ = _template_landmarks(template, marker_set)
    skeleton, notes = _given.actor_skeleton(inputs.skeleton, template, marker_set, model_names,
                                            tpl_landmarks, trial.source)
    top = _given.topology(skeleton, marker_set, model_names, config)
    theta = theta_from_skeleton(top, skeleton)
    markers, weights = _model_markers(marker_set, trial, prepared.cleaned, model_names, config,
                                      fit=False)

    t0 = time.perf_counter()
    ik, _ = _ik.solve_trial(top, theta, markers, weights, huber_delta_m=config.huber_delta_m,
                            max_iterations=config.ik_max_iterations,
                            step_tolerance=config.ik_step_tolerance_rad)
    timings["pass_one"] = time.perf_counter() - t0

    motion = state_to_motion(top, skeleton, ik.state, theta, trial.rate_hz)
    landmarks = landmark_positions(skeleton, motion)
    output = EstimateOutput(skeleton, motion, landmarks, names)
    timings["total"] = time.perf_counter() - t_start
    scale = _joint_centres.overall_scale(
        top, np.array([tpl_landmarks[n] for n in model_names]), markers)
    report = EstimateReport(
        status=ik.status.value,
        fit=_given.fit_summary(skeleton),
        pass_one=_pass_one_summary(ik, trial.n_frames, timings["pass_one"]),
        residuals=_residuals(landmarks, prepared.observed, names, config.rejected_beyond_m),
        bone_lengths_m=skeleton.bone_lengths_m(),
        joint_centres=_given.joint_report(skeleton),
        fell_back=tuple(notes),
        preprocessing=_preprocessing_summary(prepared.cleaned, names, never, config),
        timings_s=timings,
        scale=scale,
        hinge_axes={n: "given" for j, n in enumerate(top.segment_names)
                    if top.kinds[j] == HINGE},
        plausibility=_plausible.plausibility(skeleton, motion),
    )
    return output, report


# --- the steps of `run` ---------------------------------------------------------------------------

def _preprocess(trial: MarkerTrial, config: EstimateConfig
                ) -> tuple[_gaps.Cleaned, np.ndarray]:
    """Spikes out, short gaps filled, optional low-pass (`_gaps.clean`). Returns (the cleaned
    trial, the positions actually observed: NaN where filled or missing [m])."""
    cleaned = _gaps.clean(trial.positions_m, trial.rate_hz, max_gap_s=config.max_gap_s,
                          spike_speed_m_per_s=config.spike_speed_m_per_s,
                          cutoff_hz=config.cutoff_hz)
    observed = np.where((cleaned.filled | cleaned.missing)[..., None], np.nan,
                        cleaned.positions_m)
    return cleaned, observed


def _seen_markers(template: Skeleton, marker_set: MarkerSet, trial: MarkerTrial,
                  cleaned: _gaps.Cleaned) -> tuple[tuple[str, ...], list[str]]:
    """The model's markers (those seen at least once) and the never-seen ones.

    Raises:
        EstimateError: no marker on the root segment is ever seen.
    """
    names = marker_set.names
    seen_any = [not bool(cleaned.missing[:, m].all()) for m in range(len(names))]
    never = [n for n, s in zip(names, seen_any, strict=True) if not s]
    model_names = tuple(n for n, s in zip(names, seen_any, strict=True) if s)
    root_name = template.segment_names[0]
    if not any(marker_set[n].segment == root_name for n in model_names):
        raise EstimateError(
            f"no marker on the root segment {root_name!r} is ever seen in "
            f"{trial.source or 'the trial'}; the estimate needs the root's markers (marker set "
            f"{marker_set.name!r} puts "
            f"{[m.name for m in marker_set.markers if m.segment == root_name]} there)")
    return model_names, never


def _topology(template: Skeleton, marker_set: MarkerSet, model_names: tuple[str, ...],
              config: EstimateConfig, rules: _RuleCentres | None = None) -> Topology:
    """The model: the template's segments that carry seen markers, hinges where asked.

    Raises:
        EstimateError: a hinge with no seen marker on or below it, or one that cannot be a
            hinge in this model.
    """
    model_specs = [marker_set[n] for n in model_names]
    for h in config.hinge_joints:
        below = {s.segment for s in model_specs}
        if h not in below and not any(_descends(template, s, h) for s in below):
            raise EstimateError(f"hinge_joints names {h!r}, which carries no seen marker on or "
                                "below it; a hinge axis needs markers")
    rule_segments = list(rules.centres) if rules is not None else []
    top = build_topology(template, (*model_names, *(f"@{seg}" for seg in rule_segments)),
                         [s.segment for s in model_specs] + rule_segments,
                         config.hinge_joints,
                         RELAY if config.markerless_joints == "free" else TIED)
    for h in config.hinge_joints:
        if top.kinds[top.segment_names.index(h)] != HINGE:
            raise EstimateError(f"hinge_joints names {h!r}, which cannot be a hinge here")
    return top


def _model_markers(marker_set: MarkerSet, trial: MarkerTrial, cleaned: _gaps.Cleaned,
                   model_names: tuple[str, ...], config: EstimateConfig, *, fit: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The model markers' cleaned positions (T, M, 3) [m] and weights (T, M) (0 where missing).

    Raises:
        EstimateError: fewer than `min_fit_frames` frames see enough of the markers (checked
            only for a fit, `fit`).
    """
    names = marker_set.names
    col = [names.index(n) for n in model_names]
    markers = cleaned.positions_m[:, col]
    spec_w = np.array([marker_set[n].weight for n in model_names])
    weights = np.where(np.isfinite(markers).all(axis=2), spec_w, 0.0)
    usable = ((weights > 0).mean(axis=1) >= _USABLE_FRAME_FRACTION).sum()
    if fit and usable < config.min_fit_frames:
        raise EstimateError(
            f"{trial.source or 'the trial'} has {int(usable)} frames with at least "
            f"{_USABLE_FRAME_FRACTION:.0%} of its markers seen; the skeleton fit needs "
            f"min_fit_frames = {config.min_fit_frames}")
    return markers, weights


def _template_landmarks(template: Skeleton, marker_set: MarkerSet,
                        from_data: dict[str, np.ndarray] | None = None
                        ) -> tuple[dict[str, np.ndarray], list[str]]:
    """Every marker's initial landmark offset [m], and notes where it is not the template's.

    A marker the template does not know (and the set gives no offset for) starts where the
    data put it (`from_data`, see `_unknown`), else in the middle of its bone.
    """
    tpl_landmarks: dict[str, np.ndarray] = {}
    notes: list[str] = []
    from_data = from_data or {}
    for spec in marker_set.markers:
        off, note = _template_offset(template, spec.name, spec.segment, spec.offset_m)
        if note and spec.name in from_data:
            off, note = from_data[spec.name], None
        tpl_landmarks[spec.name] = off
        if note:
            notes.append(note)
    return tpl_landmarks, notes


def _unknown_offsets(template: Skeleton, marker_set: MarkerSet, names: tuple[str, ...],
                     cleaned: _gaps.Cleaned, static: MarkerTrial | None
                     ) -> dict[str, np.ndarray]:
    """Data-based starting offsets of the markers the template has no landmark for."""
    known = {lm.marker for lm in template.landmarks}
    unknown = [m.name for m in marker_set.markers
               if m.name not in known and m.offset_m is None]
    if not unknown:
        return {}
    return _unknown.data_offsets(
        template, marker_set, unknown, names, cleaned.positions_m,
        static.names if static is not None else (),
        static.positions_m if static is not None else None)


def _fit_summary(fit: _fit.FitResult, warm: _ik.IKResult, frames: np.ndarray
                 ) -> dict[str, Any]:
    """The report's `fit` section: the skeleton fit's status, cost and frames."""
    return {"status": fit.status.value, "iterations": fit.iterations,
            "cost_initial_m2": fit.cost_initial, "cost_final_m2": fit.cost_final,
            "n_frames": int(frames.size), "frames": frames.tolist(),
            "cost_trace_m2": list(fit.costs),
            "warm_start_iterations_mean": float(warm.iterations.mean())}


def _pass_one_summary(ik: _ik.IKResult, n_frames: int, seconds: float) -> dict[str, Any]:
    """The report's `pass_one` section: how the per-frame solves ended, and their speed."""
    return {"status": ik.status.value,
            "iterations_mean": float(ik.iterations.mean()),
            "iterations_max": int(ik.iterations.max()),
            "frames_converged": int(ik.converged.sum()),
            "frames_stalled": int(ik.stalled.sum()),
            "frames_at_max_iterations": int((~ik.converged & ~ik.stalled).sum()),
            "frames_per_s": float(n_frames / max(seconds, 1e-9))}


def centre_uncertainty_m(top: Topology, fit: _fit.FitResult, duration_s: float,
                         virtual: Sequence[int] = ()) -> dict[str, float]:
    """Each fitted joint centre's uncertainty [m]: the largest standard deviation of its
    distances to its parent segment's markers (to the parent joint, the bone length, where
    the parent carries none), from the fit's information with the marker error the estimate
    assumes (`_joint_centres.ASSUMED_MARKER_ERROR_M`), inflated because the fit's frames are
    not independent (one independent sample per `ERROR_CORRELATION_S` of trial).

    Distances, because they do not depend on how a segment's frame is turned or where its
    origin sits among its markers, which no data fix (the fit's priors hold them).
    """
    if fit.information is None:
        return {}
    n_fit = max(1, int(fit.frames.size))
    n_independent = max(1.0, min(n_fit, duration_s / _joint_centres.ERROR_CORRELATION_S))
    try:
        cov = np.linalg.inv(fit.information)
    except np.linalg.LinAlgError:
        return {}
    cov *= _joint_centres.ASSUMED_MARKER_ERROR_M**2 * n_fit / n_independent
    theta = fit.theta
    out = {}
    skip = set(virtual)
    for j in range(1, top.n_segments):
        parent = top.parents[j]
        oj = slice(top.offset_slot(j), top.offset_slot(j) + 3)
        on_parent: list[int | None] = [m for m in range(top.n_markers)
                                       if top.marker_segments[m] == parent and m not in skip]
        rows = []
        for m in on_parent or [None]:
            a = np.zeros(top.n_theta)
            v = theta[oj].copy()
            if m is not None:
                v -= theta[top.landmark_slot(m): top.landmark_slot(m) + 3]
            u = v / max(float(np.linalg.norm(v)), 1e-9)
            a[oj] = u
            if m is not None:
                a[top.landmark_slot(m): top.landmark_slot(m) + 3] = -u
            rows.append(a)
        a_mat = np.array(rows)
        variances = np.einsum("ki,ij,kj->k", a_mat, cov, a_mat)
        out[top.segment_names[j]] = float(np.sqrt(max(float(variances.max()), 0.0)))
    return out


def _joint_report(template: Skeleton, guess: _joint_centres.InitialGuess,
                  uncertainty_m: dict[str, float] | None = None,
                  rules: _RuleCentres | None = None) -> dict[str, dict[str, Any]]:
    """The report's `joint_centres`: how each joint's initial centre was found (the template's
    for segments with no seen marker on or below them)."""
    joint_report = {}
    for seg_name, method in guess.joints.items():
        joint_report[seg_name] = {"method": method.method, "technique": method.technique,
                                  "detail": method.detail, "fell_back": method.fell_back,
                                  "weak_directions": method.weak_directions,
                                  "weak_axes": [list(a) for a in method.weak_axes],
                                  "samples_used": method.samples_used}
        if uncertainty_m and seg_name in uncertainty_m:
            joint_report[seg_name]["uncertainty_mm"] = 1e3 * uncertainty_m[seg_name]
        if rules is not None and seg_name in rules.sources:
            joint_report[seg_name]["sources"] = [
                {"source": src, "sigma_mm": 1e3 * sigma, "detail": detail}
                for src, sigma, detail in rules.sources[seg_name]]
    for seg in template.segments:
        if seg.name not in guess.joints:
            joint_report[seg.name] = {"method": _joint_centres.TEMPLATE, "technique": "none",
                                      "detail": "no seen marker on or below this segment",
                                      "fell_back": True, "weak_directions": 3,
                                      "weak_axes": np.eye(3).tolist(), "samples_used": 0}
    return joint_report


def _fell_back(template: Skeleton, top: Topology, guess: _joint_centres.InitialGuess,
               notes: list[str], assemble_notes: list[str]) -> list[str]:
    """The report's `fell_back`: every place where the template, not the data, decided."""
    root_name = template.segment_names[0]
    fell_back = list(notes)
    fell_back.extend(f"joint {seg_name!r}: {method.detail}"
                     for seg_name, method in guess.joints.items()
                     if method.fell_back and seg_name != root_name)
    fell_back.extend(assemble_notes)
    fell_back.extend(f"hinge {k!r}: {v}" for k, v in guess.hinge_axes.items()
                     if "template" in v)
    tied = [top.segment_names[j] for j in range(top.n_segments) if top.kinds[j] == TIED]
    if tied:
        fell_back.append(f"segments {tied} carry no markers: each turns exactly as its child "
                         "does (the bend is shared evenly)")
    relay = [top.segment_names[j] for j in range(top.n_segments) if top.kinds[j] == RELAY]
    if relay:
        fell_back.append(f"segments {relay} carry no markers: their rotations start from an "
                         "even split of the bend with their child; only a tiny prior holds the "
                         "part of it (the twist split) that no marker sees")
    return fell_back


def _preprocessing_summary(cleaned: _gaps.Cleaned, names: tuple[str, ...], never: list[str],
                           config: EstimateConfig) -> dict[str, Any]:
    """The report's `preprocessing` section: spikes rejected, samples filled and missing."""
    return {
        "spikes_rejected": {n: int(v) for n, v in zip(names, cleaned.spikes.sum(axis=0),
                                                      strict=True)},
        "samples_filled": {n: int(v) for n, v in zip(names, cleaned.filled.sum(axis=0),
                                                     strict=True)},
        "samples_missing": {n: int(v) for n, v in zip(names, cleaned.missing.sum(axis=0),
                                                      strict=True)},
        "spikes_rejected_total": int(cleaned.spikes.sum()),
        "samples_filled_total": int(cleaned.filled.sum()),
        "markers_never_seen": never,
        "low_pass_cutoff_hz": config.cutoff_hz,
    }


def _descends(skeleton: Skeleton, segment: str, ancestor: str) -> bool:
    name: str | None = segment
    while name is not None:
        if name == ancestor:
            return True
        name = skeleton.segment(name).parent
    return False

