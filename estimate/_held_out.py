"""The held-out-marker error: how far the fitted skeleton predicts a marker it was not fitted to.

The residual cannot tell a right skeleton from a wrong one: with free landmark offsets the fit
absorbs the error. Leaving a marker out can: on sampled frames, each seen marker in turn gets
weight 0, the frame's pose is solved again on the fitted skeleton (pass one's solver and
stopping test, warm-started from pass one's pose of that frame), and the distance between
that marker's landmark (forward kinematics of the new pose) and its observed position is the
held-out error of that (frame, marker) sample. A marker whose landmark the other markers place
well predicts it to about the noise and soft-tissue level; a mislabelled or sliding marker, or
a landmark the fit bent to absorb an error elsewhere, shows a large one.

Cost. Each (frame, left-out marker) pair first takes one Gauss-Newton step without its marker
from pass one's pose, which costs next to nothing: one Jacobian and one factorisation of the
normal equations per sampled frame, and leaving a marker out is a rank-3 change of them
(Woodbury). Where that step has converged by pass one's own test (the one `_ik.solve_trial`
applies to every frame of pass one), the pair is done (on CMU 01_01, 72 % of them); the others
go on, as one batch of "frames", through pass one's per-frame solver (`_ik.solve_poses`) from
there. On CMU 01_01 this moves the median and p95 by under 0.15 mm and no marker's median by
more than 0.5 mm against pushing every pair through `solve_poses`, at two thirds of its cost.
The stage reads nothing back from the step: the fitted skeleton and the poses stay as they are.

Where a marker alone fixes a direction of its segment (an upper-arm or thigh marker, the only
one that fixes the bone's twist), the pose without it is held in that direction only by the
tiny pose prior and by weak couplings, and its held-out error is large: the skeleton cannot
predict that marker from the others, which is what the figure says.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimate import _ik
from estimate._model import NumpyPoseJacobian, PoseState, Topology

__all__ = ["HeldOut", "held_out_error", "sample_frames"]

# At most this many frames are sampled, evenly over the trial: a per-marker median from up to
# 100 samples, at about 4,000 re-solved (frame, marker) pairs on the CMU set.
MAX_FRAMES = 100
# A frame is sampled only when at least this fraction of the model's markers is seen in it (as
# the skeleton fit's usable frames): with few markers a left-out one is barely predicted.
_USABLE_FRAME_FRACTION = 0.5


@dataclass(frozen=True)
class HeldOut:
    """Held-out errors of the sampled (frame, marker) pairs.

    Attributes:
        frames: (F,) the sampled frames.
        frame_of: (S,) each sample's frame.
        marker_of: (S,) each sample's marker (index into the model's markers).
        error_m: (S,) distance of the left-out marker's landmark, on the pose solved without
            it, from its observed position [m].
        fitted_m: (S,) the same distance on pass one's pose (fitted with the marker) [m].
        iterations: (S,) iterations each pair took: 1 (the Gauss-Newton step) plus those of
            `solve_poses` where the step had not converged.
        seconds: time the step took [s].
    """

    frames: np.ndarray
    frame_of: np.ndarray
    marker_of: np.ndarray
    error_m: np.ndarray
    fitted_m: np.ndarray
    iterations: np.ndarray
    seconds: float

    def to_report(self, marker_names: tuple[str, ...], stage_seconds: float
                  ) -> dict[str, Any]:
        """The report's `held_out` section.

        Args:
            marker_names: the model's markers, in the model's order.
            stage_seconds: the whole stage's time [s] (for the step's share of it).

        Returns:
            `median_m`, `p95_m` (over samples), `fitted_median_m` (the residual of the same
            samples, fitted with the marker), `per_marker_median_m` (markers with samples),
            `samples`, `frames_used`, `iterations_mean` (per pair, the Gauss-Newton step
            counted as one), `solved_fraction` (pairs that went on through `solve_poses`),
            `seconds`, `share_of_stage` (seconds over the stage's time).
        """
        e = self.error_m
        per_marker = {}
        for m, name in enumerate(marker_names):
            own = e[self.marker_of == m]
            if own.size:
                per_marker[name] = float(np.median(own))
        return {
            "median_m": float(np.median(e)) if e.size else None,
            "p95_m": float(np.percentile(e, 95)) if e.size else None,
            "fitted_median_m": float(np.median(self.fitted_m)) if e.size else None,
            "per_marker_median_m": per_marker,
            "samples": int(e.size),
            "frames_used": int(self.frames.size),
            "iterations_mean": float(self.iterations.mean()) if e.size else None,
            "solved_fraction": float((self.iterations > 1).mean()) if e.size else None,
            "seconds": float(self.seconds),
            "share_of_stage": float(self.seconds / stage_seconds) if stage_seconds > 0
            else None,
        }


def sample_frames(weights: np.ndarray, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Up to `max_frames` usable frames spread evenly over the trial (no randomness).

    Args:
        weights: (T, M) marker weights, 0 where not seen.
        max_frames: the most frames to return.

    Returns:
        (F,) sorted, distinct frame indices.
    """
    usable = np.flatnonzero((weights > 0).mean(axis=1) >= _USABLE_FRAME_FRACTION)
    if usable.size <= max_frames:
        return usable
    pick = np.unique(np.round(np.linspace(0, usable.size - 1, max_frames)).astype(int))
    return usable[pick]


def held_out_error(top: Topology, theta: np.ndarray, markers_m: np.ndarray,
                   weights: np.ndarray, observed_m: np.ndarray, poses: PoseState, *,
                   huber_delta_m: float, max_iterations: int, step_tolerance: float,
                   max_frames: int = MAX_FRAMES) -> HeldOut:
    """Leave each seen marker out of its frame's pose in turn, on sampled frames.

    Args:
        top: the model.
        theta: the fitted skeleton's parameters.
        markers_m: (T, M, 3) the model markers as pass one saw them (cleaned, gaps filled) [m].
        weights: (T, M) pass one's marker weights (0 = not seen).
        observed_m: (T, M, 3) the model markers actually observed (NaN where filled or
            missing) [m]: a marker is left out only where it was observed.
        poses: pass one's poses, every frame.
        huber_delta_m: pass one's Huber threshold [m].
        max_iterations: pass one's iteration limit per frame (here per pair).
        step_tolerance: pass one's step tolerance [rad].
        max_frames: the most frames sampled.

    Returns:
        The held-out errors (an empty result when no frame is usable).
    """
    t0 = time.perf_counter()
    frames = sample_frames(weights, max_frames)
    seen = (weights[frames] > 0) & np.isfinite(observed_m[frames]).all(axis=2)
    pair_f, marker_of = np.nonzero(seen)  # frame-major: deterministic order
    frame_of = frames[pair_f]
    model = NumpyPoseJacobian(top)
    if frame_of.size == 0:
        empty = np.zeros(0)
        return HeldOut(frames, frame_of, marker_of, empty, empty, np.zeros(0, dtype=int),
                       time.perf_counter() - t0)
    pair_weights = weights[frame_of].copy()
    pair_weights[np.arange(frame_of.size), marker_of] = 0.0
    pair_markers = markers_m[frame_of]
    fitted = poses.take(frame_of)
    start, done = _left_out_steps(top, model, theta, markers_m[frames], weights[frames],
                                  poses.take(frames), pair_f, marker_of, pair_weights,
                                  huber_delta_m, step_tolerance)
    iterations = np.ones(frame_of.size, dtype=int)  # the Gauss-Newton step
    rest = np.flatnonzero(~done)
    if rest.size:
        solved = _ik.solve_poses(top, theta, pair_markers[rest], pair_weights[rest],
                                 start.take(rest), huber_delta_m=huber_delta_m,
                                 max_iterations=max_iterations, step_tolerance=step_tolerance)
        start.put(rest, solved.state)
        iterations[rest] += solved.iterations
    target = observed_m[frame_of, marker_of]
    error = _distance(model, start, theta, pair_markers, marker_of, target)
    fitted_m = _distance(model, fitted, theta, pair_markers, marker_of, target)
    return HeldOut(frames, frame_of, marker_of, error, fitted_m, iterations,
                   time.perf_counter() - t0)


def _distance(model: NumpyPoseJacobian, state: PoseState, theta: np.ndarray,
              markers_m: np.ndarray, marker_of: np.ndarray, target_m: np.ndarray
              ) -> np.ndarray:
    """(S,) distance of each pair's marker landmark from its target [m]."""
    n = state.n_frames
    r = model.residual(state, theta, markers_m).reshape(n, -1, 3)
    landmark = r[np.arange(n), marker_of] + markers_m[np.arange(n), marker_of]
    return np.linalg.norm(landmark - target_m, axis=1)


def _left_out_steps(top: Topology, model: NumpyPoseJacobian, theta: np.ndarray,
                    markers_m: np.ndarray, weights: np.ndarray, poses: PoseState,
                    pair_f: np.ndarray, marker_of: np.ndarray, pair_weights: np.ndarray,
                    delta_m: float, step_tolerance: float) -> tuple[PoseState, np.ndarray]:
    """Each pair's pose after one Gauss-Newton step without its marker, from pass one's pose,
    and whether that step already converged.

    Per sampled frame, one Jacobian and one factorisation of pass one's normal equations
    (IRLS-weighted, with the pose priors anchored at pass one's pose); leaving marker m out
    removes its three rows, a rank-3 change that the Woodbury identity applies per pair in
    O(n_pose) work. A step has converged by pass one's own test (`_ik._solve_chunk` with its
    model check, as `solve_trial` uses it): the cost fell and the step was tiny, or the fall
    was below `_ik.COST_REL_TOLERANCE` of the cost, or the quadratic model predicted it to
    within that fraction.

    Args:
        markers_m, weights, poses: the sampled frames' markers [m], weights and pass one's
            poses.
        pair_f: (S,) each pair's index into the sampled frames.
        marker_of: (S,) each pair's left-out marker.
        pair_weights: (S, M) each pair's marker weights (its marker's 0).
        delta_m: the Huber threshold [m].
        step_tolerance: pass one's step tolerance [rad].

    Returns:
        (the poses after the step (S pairs), (S,) bool: converged there).
    """
    r, jac = model(poses, theta, markers_m)
    _, roww = _ik.robust_weights(r, weights, delta_m)
    grad_prior, _ = _ik.pose_prior(top, poses, poses)
    jw = jac * roww[:, :, None]
    h = np.matmul(np.swapaxes(jw, 1, 2), jac) + _ik.prior_hessian(top)
    g = np.einsum("trp,tr->tp", jw, r) + grad_prior
    # b = H^-1 [g, J^T]: every pair's step needs only columns of it.
    b = np.linalg.solve(h, np.concatenate([g[:, :, None], np.swapaxes(jac, 1, 2)], axis=2))
    hg, hj = b[:, :, 0], b[:, :, 1:]  # (F, P), (F, P, 3M)
    rows = 3 * marker_of[:, None] + np.arange(3)  # (S, 3)
    j_m = jac[pair_f[:, None], rows]  # (S, 3, P)
    wr_m = roww[pair_f[:, None], rows] * r[pair_f[:, None], rows]  # (S, 3)
    hu = np.swapaxes(hj[pair_f[:, None], :, rows], 1, 2)  # (S, P, 3): H^-1 J_m^T
    # d = -H'^-1 g' with H' = H - U W U^T, g' = g - U W r_m, U = J_m^T (Woodbury).
    hg_m = hg[pair_f] - np.einsum("spk,sk->sp", hu, wr_m)
    w_m = roww[pair_f[:, None], rows]
    k = np.eye(3) - w_m[:, :, None] * np.einsum("skp,spl->skl", j_m, hu)
    rhs = w_m * np.einsum("skp,sp->sk", j_m, hg_m)
    step = -(hg_m + np.einsum("spk,sk->sp", hu, np.linalg.solve(k, rhs[:, :, None])[:, :, 0]))
    # The decrease the quadratic model predicts, -(g'.d + d.H'.d / 2) = -g'.d / 2 at the
    # minimum of the model.
    g_m = g[pair_f] - np.einsum("skp,sk->sp", j_m, wr_m)
    predicted = -0.5 * np.sum(g_m * step, axis=1)
    before = poses.take(pair_f)
    after = _ik.apply_step(top, before, step)
    pair_markers = markers_m[pair_f]
    cost = (_ik.robust_weights(model.residual(before, theta, pair_markers), pair_weights,
                               delta_m)[0] + _ik.pose_prior(top, before, before)[1])
    cost_t = (_ik.robust_weights(model.residual(after, theta, pair_markers), pair_weights,
                                 delta_m)[0] + _ik.pose_prior(top, after, before)[1])
    tol = _ik.COST_REL_TOLERANCE
    ok = cost_t <= cost
    done = (np.abs(step).max(axis=1) < step_tolerance) | (ok & (
        (cost - cost_t <= tol * cost) | (np.abs(cost - cost_t - predicted) <= tol * cost_t)))
    return after, done
