"""Subject calibration: one actor skeleton fitted over several trials of one subject.

`calibrate(CalibrateInputs(trials, marker_set, template), EstimateConfig())` returns a
`CalibrateOutput` (the skeleton, with landmarks, the schema of a run's `actor_skeleton.json`)
and a `CalibrateReport`. It is the estimate's fit (`estimate.stage.fit_trials`, the code path
of `run`) on all the trials at once: each trial is pre-processed on its own (spikes, gaps),
then their frames are joined for the initial guess and the frame selection, so the fit frames
span the range of motion of every trial (poses are per frame: frames of different trials mix
freely). No pass one: the report gives, per trial, its frames and the residual of its fitted
frames. `run` with `EstimateInputs.skeleton` then reuses the skeleton, pass one only.

Pure like `run`: no file I/O, randomness only from `config.seed`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from estimate import _plausible
from estimate._model import state_to_motion
from estimate.config import EstimateConfig
from estimate.stage import (
    EstimateInputs,
    _check_inputs,
    _fit_summary,
    _joint_report,
    _jsonable,
    _preprocessing_summary,
    _residuals,
    assemble,
    centre_uncertainty_m,
    fell_back,
    fit_trials,
    frame_conventions,
    prepare,
)
from mocap.errors import EstimateError
from mocap.io.artifact import skeleton_from_dict, skeleton_to_dict
from mocap.markers import MarkerSet, MarkerTrial
from mocap.motion import landmark_positions
from mocap.report import Figure, number, scaled, table, text
from mocap.skeleton import Skeleton

__all__ = ["CalibrateInputs", "CalibrateOutput", "CalibrateReport", "calibrate",
           "calibrate_headline"]

_ARTIFACT_SCHEMA = 1
_MM_PER_M = 1e3


@dataclass(frozen=True)
class CalibrateInputs:
    """What a subject calibration works on.

    Attributes:
        trials: trials of one subject (metres, NaN = occluded), each with every marker of the
            marker set.
        marker_set: which segment each marker is on.
        template: the template skeleton (segment names, tree, rough proportions).
        static: a standing trial of the subject (static calibration); None without one.
    """

    trials: tuple[MarkerTrial, ...]
    marker_set: MarkerSet
    template: Skeleton
    static: MarkerTrial | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "trials", tuple(self.trials))


@dataclass(frozen=True, eq=False)
class CalibrateOutput:
    """The subject's skeleton (the template's segments and tree, landmarks for every marker of
    the marker set, in its order)."""

    skeleton: Skeleton

    def to_artifact(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """No arrays; the document `{"schema", "skeleton": skeleton_to_dict(...)}`."""
        return {}, {"schema": _ARTIFACT_SCHEMA, "skeleton": skeleton_to_dict(self.skeleton)}

    @classmethod
    def from_artifact(cls, arrays: Mapping[str, np.ndarray], doc: Mapping[str, Any]
                      ) -> CalibrateOutput:
        """Inverse of `to_artifact`."""
        if doc.get("schema") != _ARTIFACT_SCHEMA:
            raise EstimateError(f"calibrate artifact schema {doc.get('schema')!r}; this "
                                f"version reads {_ARTIFACT_SCHEMA}")
        return cls(skeleton_from_dict(doc["skeleton"], "calibrate artifact"))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CalibrateOutput):
            return NotImplemented
        return self.skeleton == other.skeleton

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class CalibrateReport:
    """What the calibration did and how well the skeleton fits (metres, seconds).

    Attributes:
        status: the skeleton fit's `Status` value.
        trials: per trial (in input order): source, frames, fit_frames (how many of the fit
            frames are its), and the residual of its fitted frames (median_frame_rms_m,
            rms_m, max_m; 0 without fit frames).
        fit: the skeleton fit's solver outcome, as `EstimateReport.fit` (frames count through
            the trials in order).
        residuals: marker residuals of the fitted frames, all trials together (as
            `EstimateReport.residuals`, per frame over the fit frames).
        bone_lengths_m, joint_centres, fell_back, scale, hinge_axes, knee_frames, rest_pose,
            plausibility: as in `EstimateReport` (knee frames from the fit frames' motion).
        preprocessing: per trial (in input order), as `EstimateReport.preprocessing`.
        timings_s: time per step [s].
    """

    status: str
    trials: tuple[dict[str, Any], ...]
    fit: dict[str, Any]
    residuals: dict[str, Any]
    bone_lengths_m: dict[str, float]
    joint_centres: dict[str, dict[str, Any]]
    fell_back: tuple[str, ...]
    preprocessing: tuple[dict[str, Any], ...]
    timings_s: dict[str, float]
    scale: float
    hinge_axes: dict[str, str] = field(default_factory=dict)
    knee_frames: dict[str, Any] = field(default_factory=dict)
    rest_pose: dict[str, Any] = field(default_factory=dict)
    plausibility: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict."""
        return _jsonable({
            "status": self.status, "trials": list(self.trials), "fit": self.fit,
            "residuals": self.residuals, "bone_lengths_m": self.bone_lengths_m,
            "joint_centres": self.joint_centres, "fell_back": list(self.fell_back),
            "preprocessing": list(self.preprocessing), "timings_s": self.timings_s,
            "scale": self.scale, "hinge_axes": self.hinge_axes, "knee_frames": self.knee_frames,
            "rest_pose": self.rest_pose, "plausibility": self.plausibility,
        })


def _check(inputs: CalibrateInputs, config: EstimateConfig
           ) -> tuple[MarkerSet, tuple[MarkerTrial, ...]]:
    if not isinstance(inputs, CalibrateInputs):
        raise EstimateError(f"estimate.calibrate needs CalibrateInputs; got "
                            f"{type(inputs).__name__}")
    if not inputs.trials:
        raise EstimateError("estimate.calibrate needs at least one trial")
    # The markers every trial has (each may lack some of the set's, which is a warning): the
    # joined trials share one set of columns.
    common = [n for n in inputs.marker_set.names if all(n in t.names for t in inputs.trials)]
    marker_set, _ = inputs.marker_set.restricted_to(common)
    trials = []
    for trial in inputs.trials:
        _, fitted = _check_inputs(EstimateInputs(trial.select(common), marker_set,
                                                 inputs.template, static=inputs.static),
                                  config, fit=False)
        trials.append(fitted)
    total = sum(t.n_frames for t in trials)
    if total < config.min_fit_frames:
        raise EstimateError(f"the {len(trials)} trials have {total} frames together; the "
                            f"skeleton fit needs at least min_fit_frames = "
                            f"{config.min_fit_frames}")
    return marker_set, tuple(trials)


def _frame_residual(err_rms: np.ndarray, has: np.ndarray) -> dict[str, float]:
    ok = err_rms[has]
    return {"median_frame_rms_m": float(np.median(ok)) if ok.size else 0.0,
            "max_frame_rms_m": float(ok.max()) if ok.size else 0.0}


def calibrate(inputs: CalibrateInputs, config: EstimateConfig
              ) -> tuple[CalibrateOutput, CalibrateReport]:
    """Fit one actor skeleton over several trials of one subject.

    Args:
        inputs: the subject's trials, the marker set, the template (and a static trial).
        config: the estimate's settings (the same as `run`'s).

    Returns:
        (output, report).

    Raises:
        MarkerSetError: a trial lacks markers of the marker set.
        EstimateError: no trial, too few frames together, the root never seen, bad settings.
    """
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    marker_set, trials = _check(inputs, config)
    template, names = inputs.template, marker_set.names

    t0 = time.perf_counter()
    prepared = [prepare(trial, config) for trial in trials]
    timings["preprocess"] = time.perf_counter() - t0
    sf = fit_trials(template, marker_set, prepared, config, static=inputs.static,
                    full_set=inputs.marker_set, timings=timings)
    skeleton, assemble_notes = assemble(template, marker_set, sf)

    # Residuals of the fitted frames, on the assembled skeleton.
    rate_hz = max(t.rate_hz for t in trials)
    motion = state_to_motion(sf.top, skeleton, sf.fit.state, sf.fit.theta, rate_hz)
    skeleton, motion, rest_pose, knee_frames = frame_conventions(marker_set, sf, template,
                                                                 skeleton, motion)
    fitted = landmark_positions(skeleton, motion)
    observed = np.concatenate([p.observed for p in prepared])[sf.frames]
    residuals = _residuals(fitted, observed, names, config.rejected_beyond_m)
    frame_rms = np.asarray(residuals["per_frame_rms_m"])
    has = np.isfinite(np.linalg.norm(fitted - observed, axis=2)).any(axis=1)
    owner = np.searchsorted(np.asarray(sf.starts), sf.frames, side="right") - 1
    per_trial = []
    for i, trial in enumerate(trials):
        mine = owner == i
        sub = _residuals(fitted[mine], observed[mine], names, config.rejected_beyond_m)
        per_trial.append({"source": trial.source, "frames": trial.n_frames,
                          "fit_frames": int(mine.sum()),
                          "rms_m": sub["rms_m"], "max_m": sub["max_m"],
                          **_frame_residual(frame_rms[mine], has[mine])})
    preprocessing = []
    for p in prepared:
        never = [n for k, n in enumerate(names) if bool(p.cleaned.missing[:, k].all())]
        preprocessing.append(_preprocessing_summary(p.cleaned, names, never, config))
    timings["total"] = time.perf_counter() - t_start
    report = CalibrateReport(
        status=sf.fit.status.value,
        trials=tuple(per_trial),
        fit=_fit_summary(sf.fit, sf.warm, sf.frames),
        residuals=residuals,
        bone_lengths_m=skeleton.bone_lengths_m(),
        joint_centres=_joint_report(
            template, sf.guess,
            centre_uncertainty_m(sf.top, sf.fit, sum(t.duration_s for t in trials), sf.virtual),
            sf.rules),
        fell_back=tuple(fell_back(template, sf, assemble_notes)),
        preprocessing=tuple(preprocessing),
        timings_s=timings,
        scale=sf.guess.scale,
        hinge_axes=dict(sf.guess.hinge_axes),
        knee_frames=knee_frames,
        rest_pose=rest_pose,
        plausibility=_plausible.plausibility(skeleton),
    )
    return CalibrateOutput(skeleton), report


def calibrate_headline(report: Mapping[str, Any]) -> tuple[Figure, ...]:
    """The calibration's headline figures: trials, the residual of the fitted frames (median
    frame RMS [mm]) and the fit's status; None where the report does not hold one."""
    trials = report.get("trials") if isinstance(report, Mapping) else None
    return (
        Figure("trials", "trials calibrated over",
               float(len(trials)) if isinstance(trials, list) else None, "", ".0f"),
        Figure("fit_frames", "fit frames", number(table(report, "fit"), "n_frames"), "",
               ".0f"),
        Figure("residual_median_frame_rms_mm", "marker residual of the fit frames, median "
               "frame RMS", scaled(table(report, "residuals"), "median_frame_rms_m",
                                   _MM_PER_M), "mm", ".1f"),
        Figure("fit_status", "skeleton fit", text(table(report, "fit"), "status")),
    )
