"""The skeleton fit: bone offsets and landmark offsets shared by all frames, poses per frame.

Unknowns: theta (bone offsets, hinge axes, landmark offsets; see `_model`) and the poses of
100-400 frames chosen to span the range of motion. Cost (all terms in m^2)::

    sum_t sum_m w_m rho(|r_tm|)                       robust (Huber) marker term
  + N/2 * prior_weight * |theta - theta_0|^2          gauge freedoms, weakly seen directions
  + N/2 * WEAK_AXIS_WEIGHT * |U_j^T (o_j - o_j0)|^2    joint directions the motion did not fix
  + N/2 * symmetry_weight * sum_pairs (|o_l| - |o_r|)^2   left/right bone lengths
  + sum_t pose prior (tiny, as in pass one)

The normal equations have a block-arrow structure: each frame's pose couples only with theta.
Levenberg-Marquardt eliminates the poses frame by frame (Schur complement), solves the small
dense system in theta, then back-substitutes the poses. Residuals and Jacobians of all frames
come from one call of the mapped CasADi function; nothing builds a Hessian over all frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dsyrk
from scipy.linalg.lapack import dtrtri

from estimate._frames import so3_log
from estimate._ik import Status, apply_step, pose_prior, prior_hessian, robust_weights
from estimate._model import Evaluator, PoseState, Topology

_LM_LAMBDA0 = 1e-3
_LM_LAMBDA_MAX = 1e10
_EPS_DIAG = 1e-12
# Frames with at least this fraction of the model's markers seen are preferred for the fit.
_GOOD_FRAME_VISIBLE_FRACTION = 0.9
# Weight of the prior on a joint centre along the directions the motion did not pin down (see
# `_joint_centres.SEEN_STD_M`), per fitted frame, relative to one marker coordinate: there the
# template decides, as in the initial guess, however the soft tissue happens to pull.
WEAK_AXIS_WEIGHT = 1.0
# Weight holding the landmark offsets of virtual markers (joint centres from anatomical rules,
# which sit at their segment's origin by definition) at their start, per fitted frame: large
# enough that they do not move (micrometres), small enough to keep the normal equations
# well conditioned.
FIXED_LANDMARK_WEIGHT = 1e6


@dataclass(frozen=True)
class FitResult:
    """Outcome of the skeleton fit.

    Attributes:
        theta: fitted skeleton parameters.
        state: fitted poses of the fit frames.
        frames: (N,) indices of the fit frames in the trial.
        status: how the solver stopped.
        iterations: Levenberg-Marquardt iterations (accepted or not).
        cost_initial, cost_final: total cost before and after [m^2].
        costs: total cost after every iteration [m^2] (non-increasing).
        information: (n_theta, n_theta) the Gauss-Newton information of theta at the
            solution, the poses eliminated and the priors included [1/m^2 per unit marker
            weight]: sigma^2 * inv(information) is theta's covariance for independent marker
            errors of standard deviation sigma.
    """

    theta: np.ndarray
    state: PoseState
    frames: np.ndarray
    status: Status
    iterations: int
    cost_initial: float
    cost_final: float
    costs: tuple[float, ...]
    information: np.ndarray | None = None


def symmetric_pairs(top: Topology) -> list[tuple[int, int]]:
    """(left, right) active segment index pairs named l_X / r_X."""
    names = top.segment_names
    return [(i, names.index("r_" + n[2:])) for i, n in enumerate(names)
            if n.startswith("l_") and "r_" + n[2:] in names and i > 0]


def select_frames(top: Topology, state: PoseState, weights: np.ndarray, n_frames: int,
                  seed: int) -> np.ndarray:
    """Frames that span the range of motion: farthest-point sampling over joint rotations.

    Candidates are the frames where most markers are seen (all frames ranked by how many are
    seen when too few qualify). The features are every non-root rotation block's rotation
    vector and every hinge angle [rad]; the first frame is drawn with `seed`.

    Returns:
        sorted frame indices (at most n_frames).
    """
    seen = (weights > 0).mean(axis=1)
    candidates = np.flatnonzero(seen >= _GOOD_FRAME_VISIBLE_FRACTION)
    if candidates.size < n_frames:
        order = np.argsort(-seen, kind="stable")
        candidates = np.sort(order[:n_frames])
    if candidates.size <= n_frames:
        return candidates
    feats = np.concatenate([so3_log(state.rotations[candidates, 1:]).reshape(candidates.size, -1),
                            state.angles_rad[candidates]], axis=1)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(candidates.size))]
    dist = np.linalg.norm(feats - feats[chosen[0]], axis=1)
    for _ in range(n_frames - 1):
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(feats - feats[k], axis=1))
    return np.sort(candidates[chosen])


def _gram(y: np.ndarray) -> np.ndarray:
    """y^T y (symmetric), by BLAS syrk: half the work of a general product."""
    # y.T of a C-ordered y is Fortran-ordered: BLAS reads it without a copy.
    upper = dsyrk(1.0, np.ascontiguousarray(y).T, trans=0)
    return np.triu(upper) + np.triu(upper, 1).T


class _Problem:
    """Cost, gradient and Gauss-Newton blocks of the skeleton fit at one point."""

    def __init__(self, top: Topology, markers_m: np.ndarray, weights: np.ndarray,
                 theta0: np.ndarray, pose_ref: PoseState, *, huber_delta_m: float,
                 prior_weight: float, symmetry_weight: float,
                 weak_axes: dict[int, np.ndarray] | None = None,
                 fixed_landmarks: tuple[int, ...] = ()) -> None:
        self.top = top
        self.markers = markers_m
        self.weights = weights
        self.theta0 = theta0
        self.pose_ref = pose_ref
        self.delta = huber_delta_m
        n = markers_m.shape[0]
        self.prior_w = prior_weight * n
        self.sym_w = symmetry_weight * n
        self.pairs = symmetric_pairs(top)
        self.evaluator = Evaluator(top, "full_jac", n)
        self.last_schur = np.zeros((top.n_theta, top.n_theta))
        # Prior precision on theta: isotropic, plus the unseen directions of joint centres.
        self.prior_h = np.full(top.n_theta, self.prior_w)
        self.prior_h = np.diag(self.prior_h)
        for j, axes in (weak_axes or {}).items():
            if j > 0 and axes.size:
                sl = slice(top.offset_slot(j), top.offset_slot(j) + 3)
                self.prior_h[sl, sl] += WEAK_AXIS_WEIGHT * n * axes.T @ axes
        for m in fixed_landmarks:
            sl = slice(top.landmark_slot(m), top.landmark_slot(m) + 3)
            self.prior_h[sl, sl] += FIXED_LANDMARK_WEIGHT * n * np.eye(3)

    def _sym(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Symmetry residuals (K,) and their Jacobian (K, n_theta)."""
        top = self.top
        res = np.zeros(len(self.pairs))
        jac = np.zeros((len(self.pairs), top.n_theta))
        for k, (left, right) in enumerate(self.pairs):
            sl, sr = top.offset_slot(left), top.offset_slot(right)
            ol, orr = theta[sl:sl + 3], theta[sr:sr + 3]
            nl, nr = np.linalg.norm(ol), np.linalg.norm(orr)
            res[k] = nl - nr
            jac[k, sl:sl + 3] = ol / max(nl, 1e-12)
            jac[k, sr:sr + 3] = -orr / max(nr, 1e-12)
        return res, jac

    def evaluate(self, theta: np.ndarray, state: PoseState) -> dict[str, object]:
        r, jp, jb, jl = self.evaluator(state, theta, self.markers)
        data_cost, roww = robust_weights(r, self.weights, self.delta)
        e, pcost = pose_prior(self.top, state, self.pose_ref)
        dtheta = theta - self.theta0
        sym_r, sym_j = self._sym(theta)
        cost = (float(data_cost.sum() + pcost.sum())
                + 0.5 * float(dtheta @ self.prior_h @ dtheta)
                + 0.5 * self.sym_w * float(sym_r @ sym_r))
        return {"r": r, "jp": jp, "jb": jb, "jl": jl, "roww": roww, "e": e, "cost": cost,
                "dtheta": dtheta, "sym_r": sym_r, "sym_j": sym_j}

    def step(self, ev: dict[str, object], lam: float
             ) -> tuple[np.ndarray, np.ndarray, float]:
        """The damped Gauss-Newton step (d_theta, d_pose (N, n_pose)) by the Schur complement,
        and the decrease of the cost that the (undamped) quadratic model predicts for it."""
        top = self.top
        r = ev["r"]
        jp, jb, jl, roww = ev["jp"], ev["jb"], ev["jl"], ev["roww"]
        assert isinstance(r, np.ndarray) and isinstance(jp, np.ndarray)
        assert isinstance(jb, np.ndarray) and isinstance(jl, np.ndarray)
        assert isinstance(roww, np.ndarray)
        n, rows, npose = jp.shape
        nm = rows // 3
        nbone = top.n_bone
        ns = top.n_theta
        jpw = jp * roww[:, :, None]
        jbw = jb * roww[:, :, None]
        jlw = jl * roww[:, :, None]
        # Per marker, over frames and coordinates: (M, N*3, k) stacks for batched products.
        jl_m = jl.reshape(n, nm, 3, 3).transpose(1, 0, 2, 3).reshape(nm, 3 * n, 3)
        jlw_m = jlw.reshape(n, nm, 3, 3).transpose(1, 0, 2, 3).reshape(nm, 3 * n, 3)
        # Per-frame pose blocks.
        jpw_t = np.swapaxes(jpw, 1, 2)
        a = np.matmul(jpw_t, jp)
        a += prior_hessian(top)
        b = np.empty((n, npose, ns))
        b[:, :, :nbone] = np.matmul(jpw_t, jb)
        # Landmark columns: each marker's 3 rows times its own 3x3 landmark block.
        bl = np.matmul(jpw_t.reshape(n, npose, nm, 3).transpose(0, 2, 1, 3),
                       jl.reshape(n, nm, 3, 3))  # (N, M, P, 3)
        b[:, :, nbone:] = bl.transpose(0, 2, 1, 3).reshape(n, npose, 3 * nm)
        gp = np.matmul(jpw_t, r[:, :, None])[:, :, 0] + ev["e"]
        # Shared block.
        c = np.zeros((ns, ns))
        c[:nbone, :nbone] = jbw.reshape(-1, nbone).T @ jb.reshape(-1, nbone)
        jbw_m = jbw.reshape(n, nm, 3, nbone).transpose(1, 0, 2, 3).reshape(nm, 3 * n, nbone)
        cbl = np.matmul(np.swapaxes(jbw_m, 1, 2), jl_m)  # (M, nbone, 3)
        cbl = cbl.transpose(1, 0, 2).reshape(nbone, 3 * nm)
        c[:nbone, nbone:] = cbl
        c[nbone:, :nbone] = cbl.T
        cll = np.matmul(np.swapaxes(jlw_m, 1, 2), jl_m)  # (M, 3, 3)
        for m in range(nm):
            c[nbone + 3 * m: nbone + 3 * m + 3, nbone + 3 * m: nbone + 3 * m + 3] = cll[m]
        r_m = r.reshape(n, nm, 3).transpose(1, 0, 2).reshape(nm, 3 * n, 1)
        gs = np.concatenate([jbw.reshape(-1, nbone).T @ r.reshape(-1),
                             np.matmul(np.swapaxes(jlw_m, 1, 2), r_m).reshape(-1)])
        c += self.prior_h
        gs += self.prior_h @ ev["dtheta"]
        sym_j, sym_r = ev["sym_j"], ev["sym_r"]
        assert isinstance(sym_j, np.ndarray) and isinstance(sym_r, np.ndarray)
        c += self.sym_w * sym_j.T @ sym_j
        gs += self.sym_w * sym_j.T @ sym_r
        # Marquardt damping, then eliminate the poses: with A = L L^T per frame,
        # S = C - sum_t (L^-1 B_t)^T (L^-1 B_t), rhs = g_s - sum_t (L^-1 B_t)^T L^-1 g_t.
        eye_p = np.eye(npose)
        a_d = a + (lam * np.diagonal(a, axis1=1, axis2=2) + _EPS_DIAG)[:, :, None] * eye_p
        c_d = c + np.diag(lam * np.diag(c) + _EPS_DIAG)
        chol = np.linalg.cholesky(a_d)
        # Triangular inverses (LAPACK trtri): a third of the work of a general inverse.
        l_inv = np.stack([dtrtri(chol[t], lower=1)[0] for t in range(n)])
        y = np.matmul(l_inv, np.concatenate([b, gp[:, :, None]], axis=2))
        yb, yg = y[:, :, :ns].reshape(-1, ns), y[:, :, ns].reshape(-1)
        schur = c_d - _gram(yb)
        self.last_schur = schur
        rhs = gs - yb.T @ yg
        d_theta = -np.linalg.solve(schur, rhs)
        # d_pose_t = -A_t^-1 (g_t + B_t d_theta) = -L^-T (L^-1 g_t + L^-1 B_t d_theta).
        z = y[:, :, ns] + y[:, :, :ns] @ d_theta
        d_pose = -np.matmul(np.swapaxes(l_inv, 1, 2), z[:, :, None])[:, :, 0]
        # Predicted decrease -(g.x + x.H.x / 2) with the undamped blocks A_t, B_t, C.
        a_dp = np.matmul(a, d_pose[:, :, None])[:, :, 0]
        b_ds = b @ d_theta
        quad = (float(np.sum(d_pose * (a_dp + 2.0 * b_ds))) + float(d_theta @ c @ d_theta))
        predicted = -(float(np.sum(gp * d_pose)) + float(gs @ d_theta) + 0.5 * quad)
        return d_theta, d_pose, predicted


def fit_skeleton(top: Topology, markers_m: np.ndarray, weights: np.ndarray,
                 theta0: np.ndarray, init: PoseState, frames: np.ndarray, *,
                 huber_delta_m: float, prior_weight: float, symmetry_weight: float,
                 max_iterations: int, rel_tolerance: float,
                 weak_axes: dict[int, np.ndarray] | None = None,
                 fixed_landmarks: tuple[int, ...] = ()) -> FitResult:
    """Levenberg-Marquardt over theta and the poses of `frames` (see the module docstring).

    Args:
        markers_m: (N, M, 3) markers of the fit frames [m] (NaN where missing).
        weights: (N, M) marker weights of the fit frames (0 where missing).
        theta0: the initial guess (also the prior's centre).
        init: starting poses of the fit frames (also the pose prior's anchor).
        frames: (N,) the fit frames' indices in the trial (kept in the result).
        weak_axes: per model segment, directions of its joint centre the motion did not pin
            down (unit rows in the parent frame); the template holds them.
        fixed_landmarks: model markers whose landmark offsets stay where theta0 has them
            (virtual markers: rule joint centres at their segment's origin).
    """
    prob = _Problem(top, markers_m, weights, theta0, init, huber_delta_m=huber_delta_m,
                    prior_weight=prior_weight, symmetry_weight=symmetry_weight,
                    weak_axes=weak_axes, fixed_landmarks=fixed_landmarks)
    theta = theta0.copy()
    state = init.copy()
    ev = prob.evaluate(theta, state)
    cost = float(ev["cost"])  # type: ignore[arg-type]
    cost0 = cost
    costs = []
    lam = _LM_LAMBDA0
    nu = 2.0
    status = Status.MAX_ITERATIONS
    iterations = 0
    for _ in range(max_iterations):
        iterations += 1
        d_theta, d_pose, predicted = prob.step(ev, lam)
        theta_t = theta + d_theta
        state_t = apply_step(top, state, d_pose)
        ev_t = prob.evaluate(theta_t, state_t)
        cost_t = float(ev_t["cost"])  # type: ignore[arg-type]
        if cost_t <= cost:
            decrease = cost - cost_t
            # Nielsen's damping update from the gain ratio (actual over predicted decrease).
            gain = decrease / max(predicted, 1e-300)
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * min(gain, 1.0) - 1.0) ** 3), 1e-12)
            nu = 2.0
            theta, state, ev, cost = theta_t, state_t, ev_t, cost_t
            costs.append(cost)
            if decrease <= rel_tolerance * cost:
                status = Status.CONVERGED
                break
        else:
            costs.append(cost)
            if cost_t - cost <= rel_tolerance * cost:
                # A rejected step that changes the cost by less than the tolerance either way:
                # the quadratic model's promise is below what the nonlinearity moves the cost
                # (Ceres's function tolerance takes |cost change| of every trial step alike).
                status = Status.CONVERGED
                break
            lam *= nu
            nu *= 2.0
            if lam > _LM_LAMBDA_MAX:
                status = Status.NO_IMPROVEMENT
                break
    # The Gauss-Newton information of theta at the solution (poses eliminated, priors in):
    # its inverse, scaled by the marker error, is the parameters' covariance.
    prob.step(ev, 0.0)
    information = prob.last_schur.copy()
    return FitResult(theta, state, np.asarray(frames), status, iterations, cost0, cost,
                     tuple(costs), information)
