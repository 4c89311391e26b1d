"""Pass one's Gauss-Newton normal equations from marker moments, without the Jacobian.

A marker m carried by segment s has, for every generator g on its path to the root (a
segment's rotation block or hinge angle), the Jacobian columns ``-[x_m - p_g]x U_g``: ``p_g``
the joint's world position, ``U_g`` the world rotation of the block (3 columns) or the hinge's
world axis (1 column); the root position's columns are the identity (see
`_model.NumpyPoseJacobian`). With the IRLS weights ``w_m`` the Gauss-Newton Hessian block of
two generators is

    H_gh = U_g^T [ sum_m w_m ((a_g . a_h) I - a_h a_g^T) ] U_h,    a_g = x_m - p_g,

summed over the markers both move: those below the deeper of the two (the other is its
ancestor; generators on different branches share no marker and their block is zero). The sum
needs only the weighted moments of the markers below each segment,
``S0 = sum w``, ``S1 = sum w x``, ``S2 = sum w x x^T``, and the gradient
``U_g^T sum w (a_g x r)`` only ``sum w r`` and ``sum w x x r``. A frame's equations then cost
a few 3x3 products per ancestor pair (77 on the CMU set) instead of the product of a
123 x 60 Jacobian with itself, and the kinematics of the trial point, which the step's
acceptance test evaluates anyway, is all they need: no Jacobian is formed
(`DenseNormalEquations` forms it, as the reference they are checked and timed against).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimate._model import NumpyPoseJacobian, PoseState, Topology


@dataclass
class Kinematics:
    """One evaluation of many frames: residuals (T, 3M) [m], marker positions (T, M, 3) [m],
    world rotations (T, J, 3, 3) and joint positions (T, J, 3) [m] of every segment."""

    r: np.ndarray
    x: np.ndarray
    world_r: np.ndarray
    world_p: np.ndarray

    def take(self, frames: np.ndarray) -> Kinematics:
        return Kinematics(self.r[frames], self.x[frames], self.world_r[frames],
                          self.world_p[frames])

    def put(self, frames: np.ndarray, other: Kinematics) -> None:
        self.r[frames] = other.r
        self.x[frames] = other.x
        self.world_r[frames] = other.world_r
        self.world_p[frames] = other.world_p


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b over the last axis (np.cross costs more in argument handling than in sums)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class _Scatter:
    """Adds values (T, K) into cells (T, size) at fixed, possibly repeated, flat indices.

    The indices are split into layers in which each cell appears once, so every layer is one
    fancy-indexed assignment (the first) or addition (the others)."""

    def __init__(self, targets: np.ndarray, size: int) -> None:
        self.size = size
        count: dict[int, int] = {}
        layer = np.empty(targets.size, dtype=np.intp)
        for k, cell in enumerate(targets.tolist()):
            layer[k] = count.get(cell, 0)
            count[cell] = layer[k] + 1
        self._layers = [(np.flatnonzero(layer == i), targets[layer == i])
                        for i in range(int(layer.max()) + 1 if targets.size else 0)]

    def __call__(self, values: np.ndarray) -> np.ndarray:
        out = np.zeros((values.shape[0], self.size))
        for i, (src, dst) in enumerate(self._layers):
            if i == 0:
                out[:, dst] = values[:, src]
            else:
                out[:, dst] += values[:, src]
        return out


class NormalEquations:
    """Kinematics and Gauss-Newton normal equations of many frames (see the module docstring).

    `kinematics(state, theta, markers_m)` evaluates a pose; `__call__(kin, theta, weights)`
    returns ``H`` (T, n_pose, n_pose) and ``g`` (T, n_pose) equal to ``J^T W J`` and
    ``J^T W r`` of `NumpyPoseJacobian`'s Jacobian with ``W`` the per-marker weights (T, M).
    """

    def __init__(self, top: Topology) -> None:
        self.top = top
        self.model = NumpyPoseJacobian(top)
        nseg, nm, n_pose = top.n_segments, top.n_markers, top.n_pose
        nb = top.n_blocks
        blocks, hinges = top.block_of(), top.hinge_of()
        ancestors = top.ancestors()
        # below[m, j]: marker m is carried by segment j or a segment below it.
        below = np.zeros((nm, nseg))
        for m, s in enumerate(top.marker_segments):
            below[m, list(ancestors[s])] = 1.0
        self._below = below
        # Pose rows of each segment's generator (3 for a block, 1 for a hinge; -1 = unused).
        rows = -np.ones((nseg, 3), dtype=np.intp)
        for j in range(nseg):
            if hinges[j] >= 0:
                rows[j, 0] = 3 + 3 * nb + hinges[j]
            else:
                rows[j] = 3 + 3 * blocks[j] + np.arange(3)
        self._hinge_segments = np.array([j for j in range(nseg) if hinges[j] >= 0],
                                        dtype=np.intp)
        self._hinge_index = np.array([hinges[j] for j in self._hinge_segments], dtype=np.intp)
        # Ancestor pairs (g, h): g on h's path to the root, g == h included.
        pg = np.array([g for h in range(nseg) for g in ancestors[h]], dtype=np.intp)
        ph = np.array([h for h in range(nseg) for _ in ancestors[h]], dtype=np.intp)
        self._pg, self._ph = pg, ph
        # Cells of H each pair's 3x3 block fills (and, for g != h, its transpose).
        src, dst = [], []
        for p, (g, h) in enumerate(zip(pg, ph, strict=True)):
            for a in range(3):
                for b in range(3):
                    if rows[g, a] < 0 or rows[h, b] < 0:
                        continue
                    src.append(9 * p + 3 * a + b)
                    dst.append(rows[g, a] * n_pose + rows[h, b])
                    if g != h:
                        src.append(9 * p + 3 * a + b)
                        dst.append(rows[h, b] * n_pose + rows[g, a])
        # The root position's rows against every generator (and the transpose).
        n_pairs = pg.size
        for h in range(nseg):
            for a in range(3):
                for b in range(3):
                    if rows[h, b] < 0:
                        continue
                    src.append(9 * n_pairs + 9 * h + 3 * a + b)
                    dst.append(a * n_pose + rows[h, b])
                    src.append(9 * n_pairs + 9 * h + 3 * a + b)
                    dst.append(rows[h, b] * n_pose + a)
        for a in range(3):
            src.append(9 * n_pairs + 9 * nseg)
            dst.append(a * n_pose + a)
        self._h_src = np.array(src, dtype=np.intp)
        self._h_scatter = _Scatter(np.array(dst, dtype=np.intp), n_pose * n_pose)
        g_src, g_dst = [], []
        for j in range(nseg):
            for a in range(3):
                if rows[j, a] >= 0:
                    g_src.append(3 + 3 * j + a)
                    g_dst.append(rows[j, a])
        self._g_src = np.array([0, 1, 2] + g_src, dtype=np.intp)
        self._g_scatter = _Scatter(np.array([0, 1, 2] + g_dst, dtype=np.intp), n_pose)

    def kinematics(self, state: PoseState, theta: np.ndarray, markers_m: np.ndarray
                   ) -> Kinematics:
        """Residuals, marker positions and segment poses of every frame of `state`."""
        r, x, world_r, world_p = self.model._markers(state, theta, markers_m)
        return Kinematics(r, x, world_r, world_p)

    def generators(self, kin: Kinematics, theta: np.ndarray) -> np.ndarray:
        """(T, J, 3, 3) world columns of every segment's generator: the block's world
        rotation, or the hinge's unit world axis in column 0 (the other two zero)."""
        top = self.top
        u = kin.world_r.copy()
        if self._hinge_segments.size:
            axes = np.stack([theta[top.axis_slot(h): top.axis_slot(h) + 3]
                             for h in self._hinge_index])
            axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
            world_a = np.einsum("tpij,pj->tpi", kin.world_r[:, self._hinge_segments], axes)
            u[:, self._hinge_segments] = 0.0
            u[..., 0][:, self._hinge_segments] = world_a
        return u

    def __call__(self, kin: Kinematics, theta: np.ndarray, weights: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """H (T, n_pose, n_pose) and g (T, n_pose) with per-marker weights (T, M)."""
        n = kin.r.shape[0]
        nseg, n_pose = self.top.n_segments, self.top.n_pose
        x = kin.x
        r = kin.r.reshape(n, -1, 3)
        # Weighted per-marker features [1, x, x x^T, r, x x r] summed below every segment.
        nm = x.shape[1]
        feats = np.concatenate([np.ones((n, nm, 1)), x,
                                (x[..., :, None] * x[..., None, :]).reshape(n, nm, 9),
                                r, _cross(x, r)], axis=2)
        moments = np.matmul(self._below.T, weights[..., None] * feats)  # (T, J, 19)
        s0 = moments[..., 0]
        s1 = moments[..., 1:4]
        s2 = moments[..., 4:13].reshape(n, nseg, 3, 3)
        r1 = moments[..., 13:16]
        xr = moments[..., 16:19]
        p = kin.world_p
        u = self.generators(kin, theta)
        # Per segment h, over the markers below it: c = sum w a_h, C = sum w a_h a_h^T.
        c = s1 - s0[..., None] * p
        big_c = s2 - p[..., :, None] * s1[..., None, :] - c[..., :, None] * p[..., None, :]
        trace_c = big_c[..., 0, 0] + big_c[..., 1, 1] + big_c[..., 2, 2]
        cu = big_c @ u
        # Per pair (g above h), with d = p_h - p_g: sum w a_h a_g^T = C + c d^T, so the
        # block is U_g^T [((tr C + c.d) I - C - c d^T) U_h].
        g, h = self._pg, self._ph
        uh = u[:, h]
        ch = c[:, h]
        d = p[:, h] - p[:, g]
        trace = trace_c[:, h] + (ch * d).sum(axis=-1)
        v = (d[..., None, :] @ uh)[..., 0, :]  # U_h^T d
        inner = trace[..., None, None] * uh - cu[:, h] - ch[..., :, None] * v[..., None, :]
        pair = np.swapaxes(u[:, g], -1, -2) @ inner  # (T, P, 3, 3)
        # Root position against each generator: -[S1 - S0 p]x U over the markers below it.
        root = np.empty((n, nseg, 3, 3))
        for b in range(3):
            root[..., b] = -_cross(c, u[..., b])
        values = np.concatenate([pair.reshape(n, -1), root.reshape(n, -1), s0[:, :1]], axis=1)
        hess = self._h_scatter(values[:, self._h_src]).reshape(n, n_pose, n_pose)
        # Gradient: the root position's sum w r, each generator's U^T (sum w x x r - p x sum w r).
        grad_seg = np.einsum("tjik,tji->tjk", u, xr - _cross(p, r1))
        gvals = np.concatenate([r1[:, 0], grad_seg.reshape(n, -1)], axis=1)
        grad = self._g_scatter(gvals[:, self._g_src])
        return hess, grad


class DenseNormalEquations(NormalEquations):
    """The same equations as J^T W J of the written-out Jacobian (the formulation pass one
    used before the moments): the reference `bench/estimate.py` times pass one against, and
    an oracle for the tests."""

    def __call__(self, kin: Kinematics, theta: np.ndarray, weights: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        jac = self.model.jacobian(kin.x, kin.world_r, kin.world_p, theta)
        jwt = np.swapaxes(jac * np.repeat(weights, 3, axis=1)[:, :, None], 1, 2)
        return jwt @ jac, (jwt @ kin.r[:, :, None])[:, :, 0]
