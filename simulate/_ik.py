"""Per-frame inverse kinematics on the character model: the `method = "ik"` baseline, and the
initial pose the physical mapping starts from.

Each iteration is one damped Gauss-Newton (Levenberg-Marquardt) step on the weighted landmark
residuals, with Jacobians from `mujoco.mj_jacSite`:

    (J^T W J + lambda I) dq = J^T W (x_target - x_site),   q <- q (+) dq

warm-started from the previous frame. No floor, no contacts: a pure marker fit, as the
commercial solves the paper compares against.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mocap.rigid import kabsch_rotation
from mocap.units import matrix_to_quat


class IKSolver:
    """Damped Gauss-Newton IK of the landmark sites onto marker targets.

    Args:
        model: the character model (mocap bodies and equalities, if any, are ignored).
        site_ids: (M,) site id per marker.
        weights: (M,) non-negative weight per marker [-].
        damping: Levenberg damping lambda [m^2] (per unit of dq^2, rad^2 or m^2).
    """

    def __init__(self, model: mujoco.MjModel, site_ids: np.ndarray, weights: np.ndarray,
                 damping: float) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_ids = np.asarray(site_ids, dtype=int)
        self.sqrt_w = np.sqrt(np.asarray(weights, dtype=float))
        self.damping = float(damping)
        n = len(self.site_ids)
        self._jac = np.zeros((3 * n, model.nv))
        # One (3, nv) view per marker, made once: mj_jacSite writes into it in place.
        self._rows = [(self._jac[3 * k:3 * k + 3], int(self.site_ids[k])) for k in range(n)]
        self._lambda_eye = self.damping * np.eye(model.nv)
        self._hess = np.zeros((model.nv, model.nv))
        self._dq = np.zeros(model.nv)
        self._grad = np.zeros(model.nv)

    def iterate(self, qpos: np.ndarray, targets_m: np.ndarray, visible: np.ndarray) -> float:
        """One Gauss-Newton step; updates `qpos` (nq,) in place.

        Args:
            qpos: generalised positions, updated in place.
            targets_m: (M, 3) finite marker targets [m]; rows where `visible` is False are
                ignored (weighted 0).
            visible: (M,) bool, markers that pull.

        Returns:
            The weighted RMS residual before the step [m].
        """
        m, d = self.model, self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        w = self.sqrt_w * visible
        for (rows, sid), wk in zip(self._rows, w, strict=True):
            if wk > 0.0:
                mujoco.mj_jacSite(m, d, rows, None, sid)
        w3 = np.repeat(w, 3)
        j_w = self._jac * w3[:, None]
        err = (targets_m - d.site_xpos[self.site_ids]).ravel() * w3
        hess = self._hess
        # MuJoCo's single-threaded products, not BLAS: with OpenBLAS's default threads on a
        # busy machine these small products ran ~50x slower (thread contention).
        mujoco.mju_mulMatTMat(hess, j_w, j_w)
        hess += self._lambda_eye
        mujoco.mju_cholFactor(hess, 0.0)
        mujoco.mju_mulMatTVec(self._grad, j_w, err)
        mujoco.mju_cholSolve(self._dq, hess, self._grad)
        mujoco.mj_integratePos(m, qpos, self._dq, 1.0)
        return float(np.sqrt(np.mean(err**2)))


def rigid_fit_root(rest_points_m: np.ndarray, targets_m: np.ndarray, root_rest_m: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Root position [m] and wxyz orientation that best map rest landmarks onto targets
    (Kabsch over the visible markers, a rigid first guess before IK)."""
    ok = np.all(np.isfinite(targets_m), axis=1)
    if ok.sum() < 3:
        return root_rest_m.copy(), np.array([1.0, 0.0, 0.0, 0.0])
    a = rest_points_m[ok]
    b = targets_m[ok]
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    rot = kabsch_rotation((a - ca).T @ (b - cb))
    return cb + rot @ (root_rest_m - ca), matrix_to_quat(rot)
