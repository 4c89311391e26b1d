"""Benchmark of the estimate stage: skeleton fit on 300 frames and pass one, on one core.

Prints ours beside `scipy.optimize.least_squares` per-frame IK on the same frames, as a ratio.
Run: `.venv/bin/python bench/estimate.py [trial.c3d]` (default: the bundled CMU 01_01).
Targets (issue 3): skeleton fit on 300 frames <= 5 s; pass one >= 3,000 frames/s.

Timings on a shared machine drift; the ratio measured in one run is the figure to quote.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

# One core: BLAS threads off before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
# This file is named after the package it measures: run as a script, its folder must not
# shadow the package on the import path.
ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]

import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import mocap  # noqa: E402
from estimate import EstimateConfig, _fit, _gaps, _ik, _joint_centres, _model, _normal  # noqa: E402
from estimate.stage import fit_on_frames  # noqa: E402
from mocap.io.trial import read_trial  # noqa: E402

DEFAULT_TRIAL = ROOT / "examples" / "data" / "cmu" / "01_01.c3d"
FIT_FRAMES = 300
SCIPY_FRAMES = 150  # scipy is slow: a slice of the trial, frames/s extrapolated


def _cpu() -> float:
    return time.process_time()


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_TRIAL
    config = EstimateConfig(n_fit_frames=FIT_FRAMES)
    marker_set, trial = mocap.load_marker_set("cmu").fit_to_trial(read_trial(path))
    template = mocap.human_template()
    print(f"trial {path.name}: {trial.n_frames} frames at {trial.rate_hz:g} Hz, "
          f"{trial.n_markers} markers")
    cleaned = _gaps.clean(trial.positions_m, trial.rate_hz, max_gap_s=config.max_gap_s,
                          spike_speed_m_per_s=config.spike_speed_m_per_s, cutoff_hz=None)
    names = marker_set.names
    top = _model.build_topology(template, names, [m.segment for m in marker_set.markers],
                                (), _model.RELAY)
    markers = cleaned.positions_m
    weights = np.where(np.isfinite(markers).all(axis=2), 1.0, 0.0)

    t0 = _cpu()
    _model.functions(top)
    t_build = _cpu() - t0

    t0 = _cpu()
    guess = _joint_centres.initial_guess(
        top, template, np.array([template.landmark(n).offset_m for n in names]), markers,
        trial.rate_hz)
    start = _ik.chain_init(top, guess.theta, markers, weights)
    frames = _fit.select_frames(top, start, weights, FIT_FRAMES, config.seed)
    t_init = _cpu() - t0

    t0 = _cpu()
    warm, fit = fit_on_frames(top, guess, start, markers, weights, frames, config)
    t_fit = _cpu() - t0

    t0 = _cpu()
    ik, _ = _ik.solve_trial(top, fit.theta, markers, weights,
                            huber_delta_m=config.huber_delta_m,
                            max_iterations=config.ik_max_iterations,
                            step_tolerance=config.ik_step_tolerance_rad)
    t_pass = _cpu() - t0
    # The same pass with the normal equations as J^T W J of the written-out Jacobian (the
    # formulation before the moments), for the ratio in this run.
    dense = _normal.DenseNormalEquations(top)
    t0 = _cpu()
    ik_dense, _ = _ik.solve_trial(top, fit.theta, markers, weights,
                                  huber_delta_m=config.huber_delta_m,
                                  max_iterations=config.ik_max_iterations,
                                  step_tolerance=config.ik_step_tolerance_rad, normal=dense)
    t_dense = _cpu() - t0
    pose_diff = float(np.abs(ik_dense.state.rotations - ik.state.rotations).max())
    (r,) = _model.evaluate(top, "residual", ik.state, fit.theta, markers)
    ours_rms = _frame_rms(r, weights)

    # Baseline: scipy least_squares per frame, warm-started from the previous frame, on the
    # same model (our single-frame CasADi residual and Jacobian), Huber loss.
    sl = np.arange(min(SCIPY_FRAMES, trial.n_frames))
    t0 = _cpu()
    scipy_state, nfev = _scipy_ik(top, fit.theta, markers[sl], weights[sl],
                                  start_state=ik.state.take(sl[:1]),
                                  delta_m=config.huber_delta_m)
    t_scipy = _cpu() - t0
    (r_s,) = _model.evaluate(top, "residual", scipy_state, fit.theta, markers[sl])
    scipy_rms = _frame_rms(r_s, weights[sl])

    fps_ours = trial.n_frames / t_pass
    fps_scipy = sl.size / t_scipy
    print(f"CasADi functions built once per topology: {t_build:.2f} s")
    print(f"initial guess + frame selection (all {trial.n_frames} frames): {t_init:.2f} s")
    print(f"skeleton fit on {frames.size} frames: {t_fit:.2f} s "
          f"(warm start {warm.iterations.mean():.1f} iterations/frame, LM {fit.iterations} "
          f"iterations, {fit.status.value}); target <= 5 s")
    print(f"pass one: {fps_ours:,.0f} frames/s ({ik.iterations.mean():.2f} iterations/frame, "
          f"{ik.status.value}); target >= 3,000 frames/s; per-frame RMS on all frames: median "
          f"{np.median(ours_rms) * 1000:.2f} mm, p95 {np.percentile(ours_rms, 95) * 1000:.2f} mm")
    print(f"pass one with dense J^T W J normal equations: {trial.n_frames / t_dense:,.0f} "
          f"frames/s; moments / dense: {t_dense / t_pass:.2f}x faster, poses within "
          f"{pose_diff:.1e}")
    print(f"scipy.optimize.least_squares per frame: {fps_scipy:,.0f} frames/s "
          f"({nfev / sl.size:.1f} residual evaluations/frame) on {sl.size} frames")
    print(f"ratio ours / scipy: {fps_ours / fps_scipy:.1f}x")
    print(f"median per-frame RMS on those frames: ours {np.median(ours_rms[sl]) * 1000:.2f} mm,"
          f" scipy {np.median(scipy_rms) * 1000:.2f} mm")


def _frame_rms(r: np.ndarray, weights: np.ndarray) -> np.ndarray:
    e = np.linalg.norm(r.reshape(r.shape[0], -1, 3), axis=2)
    seen = weights > 0
    return np.sqrt((np.where(seen, e, 0.0) ** 2).sum(axis=1) / np.maximum(seen.sum(axis=1), 1))


def _scipy_ik(top: _model.Topology, theta: np.ndarray, markers: np.ndarray,
              weights: np.ndarray, start_state: _model.PoseState, delta_m: float
              ) -> tuple[_model.PoseState, int]:
    """Per-frame `least_squares` (trust region, Huber loss), warm-started from the previous
    frame, on our model: the single-frame CasADi residual and, as its Jacobian, our
    pose Jacobian at the current point (exact up to the rotation-vector chart's right
    Jacobian, which is the identity at the solution)."""
    fns = _model.functions(top)
    rot_idx = np.arange(top.n_blocks)
    state = start_state.copy()
    out = []
    nfev = 0

    def args(trial: _model.PoseState, obs: np.ndarray) -> list:
        rot = np.swapaxes(trial.rotations[0, rot_idx], -1, -2).reshape(-1, 9).T
        angles = trial.angles_rad[0] if top.n_hinges else np.zeros(1)
        return [rot, trial.root_m[0], angles, theta, obs]

    for t in range(markers.shape[0]):
        obs = np.nan_to_num(markers[t].reshape(-1))
        w = np.repeat(np.sqrt(weights[t]), 3)

        def residual(x: np.ndarray, base: _model.PoseState = state, obs=obs, w=w) -> np.ndarray:
            trial = _ik.apply_step(top, base, x[None, :])
            return w * np.asarray(fns.residual(*args(trial, obs))).ravel()

        def jacobian(x: np.ndarray, base: _model.PoseState = state, obs=obs, w=w) -> np.ndarray:
            trial = _ik.apply_step(top, base, x[None, :])
            _, jp = fns.pose_jac(*args(trial, obs))
            return w[:, None] * np.asarray(jp)

        sol = least_squares(residual, np.zeros(top.n_pose), jac=jacobian, method="trf",
                            loss="huber", f_scale=delta_m, xtol=1e-8, ftol=1e-8)
        nfev += sol.nfev
        state = _ik.apply_step(top, state, sol.x[None, :])
        out.append(state)
    joined = _model.PoseState(np.concatenate([s.root_m for s in out]),
                              np.concatenate([s.rotations for s in out]),
                              np.concatenate([s.angles_rad for s in out]))
    return joined, nfev


if __name__ == "__main__":
    main()
