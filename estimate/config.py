"""The estimate stage's settings: one frozen, keyword-only, JSON-able dataclass."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from mocap._frozen import ReadOnlyDict
from mocap.errors import ConfigError
from mocap.markers import SUBJECT_LENGTHS, SUBJECT_MASSES

__all__ = ["MARKERLESS_JOINTS", "EstimateConfig"]

MARKERLESS_JOINTS = ("free", "shared")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(f"EstimateConfig: {message}")


@dataclass(frozen=True, kw_only=True)
class EstimateConfig:
    """Settings of `estimate.run`.

    Attributes:
        max_gap_s: occlusions up to this long [s] are filled by a cubic spline; longer ones stay
            NaN and carry zero weight.
        cutoff_hz: cut-off of the zero-phase low-pass filter [Hz]; None for no filter.
        spike_speed_m_per_s: a marker moving faster than this between two samples [m/s] jumps;
            a run of samples (up to `max_gap_s` long) jumped into and out of is a spike,
            rejected and then filled like a gap.
        huber_delta_m: marker residual length where the Huber loss turns from quadratic to
            linear [m]; a mislabeled or sliding marker pulls with a bounded force beyond it.
        rejected_beyond_m: a marker sample farther than this from its fitted landmark [m] is
            reported as rejected (a mislabel, swap, ghost or a marker that came off: soft
            tissue moves skin markers up to 2-3 cm, Leardini et al. 2005) and left out of the
            residual figures; the report names them per marker with their frames and keeps
            the figures over all samples (`residuals.all_samples`). Only the report depends
            on it (pass one is robust through `huber_delta_m`).
        n_fit_frames: how many frames the skeleton fit uses [frames] (chosen to span the range
            of motion); fewer when the trial has fewer usable frames.
        min_fit_frames: the fewest usable frames the skeleton fit accepts [frames].
        symmetry_weight: weight of the left/right bone-length equality, per fitted frame,
            relative to one marker coordinate (residual in metres; 0 switches it off).
        prior_weight: weight of the prior pulling the skeleton parameters (offsets [m]) toward
            the initial guess, per fitted frame, relative to one marker coordinate. It fixes the
            gauge freedoms (e.g. how a segment frame is turned) and weakly-seen directions
            (e.g. a knee centre along its flexion axis).
        hinge_joints: segments whose joint (to their parent) is fitted as a hinge, axis by SARA.
        markerless_joints: how a segment without markers between two with markers (lumbar,
            neck) turns: "free", a ball joint of its own (the fit decides how a bend splits
            between it and its child; a tiny prior keeps the even split where nothing
            decides), or "shared", exactly as its child turns (the bend split evenly).
        fit_max_iterations: Levenberg-Marquardt iterations of the skeleton fit (at most).
        fit_rel_tolerance: the skeleton fit stops when one step, taken or rejected, changes
            the cost by less than this fraction of it (dimensionless). 1e-4: on CMU 01_01 the
            fit stops after 11 iterations instead of 23 at 1e-5 (the 12 more gained 0.05 % of
            the cost, moved no bone by more than 0.7 mm and left the residual at 2.9 / 5.7 mm);
            counting rejected steps too, 12 instead of 16 (four rejected steps in a row, each
            within 6e-5 of the cost, then two tiny taken ones; no bone moved by 0.4 mm).
        ik_max_iterations: Gauss-Newton iterations per frame of pass one (at most).
        ik_step_tolerance_rad: pass one stops on a frame when no rotation increment exceeds
            this [rad] (root position increments count alike, in metres), or when a step
            lowers the frame's cost by less than 0.1 %.
        seed: seed of the only random choice (the first frame of the fit-frame selection).
        subject: subject measurements by their Vicon names, lengths in metres and the mass in
            kilograms (`LKneeWidth = 0.102`, `LLegLength = 0.86`, `Bodymass = 77.6`; see
            `mocap.markers.SUBJECT_LENGTHS`), for the marker set's `[joints]` rules. They
            override those a C3D file carries in its PROCESSING group.
    """

    max_gap_s: float = 0.25
    cutoff_hz: float | None = None
    spike_speed_m_per_s: float = 20.0
    huber_delta_m: float = 0.01
    rejected_beyond_m: float = 0.04
    n_fit_frames: int = 200
    min_fit_frames: int = 50
    symmetry_weight: float = 1.0
    prior_weight: float = 0.001
    hinge_joints: tuple[str, ...] = ()
    markerless_joints: str = "free"
    fit_max_iterations: int = 60
    fit_rel_tolerance: float = 1e-4
    ik_max_iterations: int = 20
    ik_step_tolerance_rad: float = 1e-6
    seed: int = 0
    subject: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        def finite_positive(name: str) -> None:
            value = getattr(self, name)
            _check(isinstance(value, int | float) and math.isfinite(value) and value > 0,
                   f"{name} must be a finite number > 0; got {value!r}")

        def non_negative(name: str) -> None:
            value = getattr(self, name)
            _check(isinstance(value, int | float) and math.isfinite(value) and value >= 0,
                   f"{name} must be a finite number >= 0; got {value!r}")

        def positive_int(name: str) -> None:
            value = getattr(self, name)
            _check(isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                   f"{name} must be an integer >= 1; got {value!r}")

        for name in ("spike_speed_m_per_s", "huber_delta_m", "rejected_beyond_m",
                     "fit_rel_tolerance", "ik_step_tolerance_rad"):
            finite_positive(name)
        for name in ("max_gap_s", "symmetry_weight", "prior_weight"):
            non_negative(name)
        for name in ("n_fit_frames", "min_fit_frames", "fit_max_iterations",
                     "ik_max_iterations"):
            positive_int(name)
        if self.cutoff_hz is not None:
            finite_positive("cutoff_hz")
        _check(self.min_fit_frames <= self.n_fit_frames,
               f"min_fit_frames ({self.min_fit_frames}) must be <= n_fit_frames "
               f"({self.n_fit_frames})")
        _check(isinstance(self.seed, int) and not isinstance(self.seed, bool),
               f"seed must be an integer; got {self.seed!r}")
        hinges = self.hinge_joints
        _check(isinstance(hinges, tuple | list) and all(isinstance(h, str) and h for h in hinges),
               f"hinge_joints must be a tuple of segment names; got {hinges!r}")
        object.__setattr__(self, "hinge_joints", tuple(hinges))
        _check(self.markerless_joints in MARKERLESS_JOINTS,
               f"markerless_joints must be one of {list(MARKERLESS_JOINTS)}; got "
               f"{self.markerless_joints!r}")
        _check(len(set(self.hinge_joints)) == len(self.hinge_joints),
               f"hinge_joints has duplicates: {list(self.hinge_joints)}")
        _check(isinstance(self.subject, Mapping),
               f"subject must be a table of measurements; got {self.subject!r}")
        known = SUBJECT_LENGTHS + SUBJECT_MASSES
        for name, value in self.subject.items():
            _check(name in known, f"subject: unknown measurement {name!r}; known: "
                                  f"{', '.join(known)}")
            _check(isinstance(value, int | float) and not isinstance(value, bool)
                   and math.isfinite(value) and value > 0,
                   f"subject.{name} must be a number > 0 (metres, or kg for Bodymass); got "
                   f"{value!r}")
            _check(name in SUBJECT_MASSES or value < 3.0,
                   f"subject.{name} = {value} looks like millimetres; give metres")
        object.__setattr__(self, "subject",
                           ReadOnlyDict({k: float(v) for k, v in self.subject.items()}))
