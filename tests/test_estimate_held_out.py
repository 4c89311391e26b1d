"""The held-out-marker error (`estimate._held_out`, issue 10 item 5) on planted truth.

The planted trial (`tests/synthetic.py`) is 10 s at 40 Hz, 400 frames, with 1 mm white noise
and 5 mm soft-tissue motion per marker; the skeleton fit uses 100 of its frames (enough on
planted truth, and it keeps the two stage runs here cheap). A mislabelled or sliding marker is
played by one marker displaced by a constant offset in the world for the whole trial: while its
segment turns, it slides over the bone, which no landmark offset can absorb. (A constant offset
in the segment's frame would be a different landmark, and rightly undetectable.)
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from synthetic import SyntheticCase, make_synthetic_trial

import estimate
import mocap
from estimate import _held_out, _ik
from estimate._model import NumpyPoseJacobian

SYNTH = {"n_frames": 400, "rate_hz": 40.0}
CONFIG = estimate.EstimateConfig(n_fit_frames=100)
# Held out, a marker is predicted from the others to about what was injected into it (noise
# and soft tissue, 3.9 mm RMS here), plus what the fitted skeleton gets wrong; 1.5x the injected
# RMS leaves room for the latter (measured: 1.16x).
NOISE_RATIO = 1.5
# Fitted with the marker, the pose absorbs part of the marker's own error, so the residual is
# well below the held-out error (measured: held-out median 1.96x the same samples' residual,
# 1.72x the median frame RMS); 1.3x is what "larger" has to clear.
RESIDUAL_MARGIN = 1.3
# The displaced marker: 30 mm along x in the world, on the left wrist (a segment that turns a
# lot). Its held-out median must be at least half the offset (the fitted landmark takes up the
# offset's mean in the segment frame, the rest slides; measured 21.6 mm), at least twice its
# median in the clean trial (measured 3.3x) and the largest of all markers.
DISPLACED = "LWRA"
DISPLACEMENT_M = np.array([0.03, 0.0, 0.0])
DISPLACED_FRACTION = 0.5
DISPLACED_RATIO = 2.0
# The step's share of the stage's time, on this short trial (the fit's cost does not shrink
# with the trial, pass one's does; measured 0.09-0.18 on a shared machine). Issue 10's 20 % is
# for CMU 01_01 (measured there: 0.10-0.17); here only a generous sanity bound, as wall-clock
# times on a shared machine drift.
SHARE_MAX = 0.35
# The Woodbury start against a direct solve of the reduced normal equations: round-off only.
WOODBURY_ATOL = 1e-9


class _Recorder:
    """Wraps `_held_out.held_out_error` and keeps the arguments of its last call."""

    def __init__(self) -> None:
        self.args: tuple[Any, ...] = ()
        self.kwargs: dict[str, Any] = {}
        self.result: _held_out.HeldOut | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> _held_out.HeldOut:
        self.args, self.kwargs = copy.deepcopy(args), dict(kwargs)
        self.result = _ORIGINAL(*args, **kwargs)
        return self.result


_ORIGINAL = _held_out.held_out_error


def _run(case: SyntheticCase, trial: mocap.MarkerTrial | None = None
         ) -> tuple[estimate.EstimateOutput, estimate.EstimateReport, _Recorder]:
    recorder = _Recorder()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(_held_out, "held_out_error", recorder)
        out, report = estimate.run(estimate.EstimateInputs(
            trial or case.trial, case.marker_set, mocap.human_template()), CONFIG)
    return out, report, recorder


@pytest.fixture(scope="module")
def planted() -> SyntheticCase:
    return make_synthetic_trial(0, **SYNTH)


@pytest.fixture(scope="module")
def solved(planted: SyntheticCase
           ) -> Iterator[tuple[estimate.EstimateOutput, estimate.EstimateReport, _Recorder]]:
    yield _run(planted)


@pytest.fixture(scope="module")
def displaced(planted: SyntheticCase) -> dict[str, Any]:
    trial = planted.trial
    pos = np.array(trial.positions_m)
    pos[:, trial.index(DISPLACED)] += DISPLACEMENT_M
    moved = mocap.MarkerTrial(trial.names, pos, trial.rate_hz, trial.source + " displaced")
    return _run(planted, moved)[1].to_dict()


def test_held_out_is_near_the_noise_and_above_the_residual(planted: SyntheticCase,
                                                            solved) -> None:
    rep = solved[1].to_dict()
    held = rep["held_out"]
    injected_rms = float(np.sqrt(np.nanmean(np.sum(planted.injected_m**2, axis=2))))
    assert held["frames_used"] == _held_out.MAX_FRAMES
    assert held["samples"] > 0.9 * held["frames_used"] * len(planted.marker_set.names)
    assert set(held["per_marker_median_m"]) == set(planted.marker_set.names)
    assert held["median_m"] <= NOISE_RATIO * injected_rms, (held["median_m"], injected_rms)
    assert held["p95_m"] >= held["median_m"]
    assert held["median_m"] >= RESIDUAL_MARGIN * held["fitted_median_m"], held
    assert held["median_m"] >= RESIDUAL_MARGIN * rep["residuals"]["median_frame_rms_m"], (
        held["median_m"], rep["residuals"]["median_frame_rms_m"])


def test_a_displaced_marker_shows_a_large_held_out_error(solved, displaced) -> None:
    clean = solved[1].to_dict()["held_out"]["per_marker_median_m"]
    moved = displaced["held_out"]["per_marker_median_m"]
    got = moved[DISPLACED]
    assert got >= DISPLACED_FRACTION * float(np.linalg.norm(DISPLACEMENT_M)), got
    assert got >= DISPLACED_RATIO * clean[DISPLACED], (got, clean[DISPLACED])
    assert max(moved, key=moved.__getitem__) == DISPLACED, sorted(
        moved.items(), key=lambda kv: -kv[1])[:5]


def test_held_out_is_deterministic_and_reads_only(solved) -> None:
    recorder = solved[2]
    assert recorder.result is not None
    args = copy.deepcopy(recorder.args)
    again = _held_out.held_out_error(*args, **recorder.kwargs)
    for name in ("frames", "frame_of", "marker_of", "error_m", "fitted_m", "iterations"):
        assert np.array_equal(getattr(again, name), getattr(recorder.result, name)), name
    # Nothing it was given changed (the skeleton and pass one's poses stay as they are).
    for before, after in zip(recorder.args, args, strict=True):
        if isinstance(before, np.ndarray):
            assert np.array_equal(before, after, equal_nan=True)
        elif hasattr(before, "root_m"):
            for field in ("root_m", "rotations", "angles_rad"):
                assert np.array_equal(getattr(before, field), getattr(after, field))


def test_the_step_and_its_share_of_the_stage_time_are_reported(solved) -> None:
    rep = solved[1].to_dict()
    held, timings = rep["held_out"], rep["timings_s"]
    assert timings["held_out"] == held["seconds"] > 0
    assert held["share_of_stage"] == pytest.approx(held["seconds"] / timings["total"])
    assert 0 < held["share_of_stage"] <= SHARE_MAX, held["share_of_stage"]
    figures = {f.name: f for f in estimate.headline(rep)}
    assert figures["held_out_median_mm"].value == pytest.approx(held["median_m"] * 1e3)
    assert figures["held_out_median_mm"].label == "held-out marker error, median"
    # An older report without the section gives None, not an error.
    old = {k: v for k, v in rep.items() if k != "held_out"}
    assert {f.name: f for f in estimate.headline(old)}["held_out_median_mm"].value is None


def test_sampled_frames_are_spread_evenly_over_the_usable_ones() -> None:
    weights = np.ones((1000, 4))
    weights[100:300, :3] = 0.0  # too few markers seen: not usable
    frames = _held_out.sample_frames(weights, 50)
    usable = np.flatnonzero((weights > 0).mean(axis=1) >= 0.5)
    assert frames.size == 50 and np.all(np.isin(frames, usable))
    assert np.all(np.diff(frames) > 0) and frames[0] == usable[0] and frames[-1] == usable[-1]
    assert np.array_equal(_held_out.sample_frames(weights[:40], 50),
                          np.arange(40))  # fewer usable frames than asked: all of them


def test_woodbury_start_is_the_gauss_newton_step_without_the_marker(solved) -> None:
    recorder = solved[2]
    top, theta, markers, weights, _, poses = recorder.args
    delta = recorder.kwargs["huber_delta_m"]
    frames = _held_out.sample_frames(weights)[:4]
    pair_f = np.array([0, 0, 1, 2, 3])
    marker_of = np.array([0, 5, 17, 27, top.n_markers - 1])
    model = NumpyPoseJacobian(top)
    pair_weights = weights[frames[pair_f]].copy()
    pair_weights[np.arange(pair_f.size), marker_of] = 0.0
    got, _ = _held_out._left_out_steps(top, model, theta, markers[frames], weights[frames],
                                       poses.take(frames), pair_f, marker_of, pair_weights,
                                       delta, recorder.kwargs["step_tolerance"])
    for i, (f, m) in enumerate(zip(pair_f, marker_of, strict=True)):
        one = poses.take(frames[[f]])
        r, jac = model(one, theta, markers[frames[[f]]])
        _, roww = _ik.robust_weights(r, weights[frames[[f]]], delta)
        roww[0, 3 * m: 3 * m + 3] = 0.0
        grad_prior, _ = _ik.pose_prior(top, one, one)
        h = jac[0].T @ (roww[0][:, None] * jac[0]) + _ik.prior_hessian(top)
        g = jac[0].T @ (roww[0] * r[0]) + grad_prior[0]
        want = _ik.apply_step(top, one, -np.linalg.solve(h, g)[None])
        np.testing.assert_allclose(got.root_m[i], want.root_m[0], atol=WOODBURY_ATOL)
        np.testing.assert_allclose(got.rotations[i], want.rotations[0], atol=WOODBURY_ATOL)
        np.testing.assert_allclose(got.angles_rad[i], want.angles_rad[0], atol=WOODBURY_ATOL)
