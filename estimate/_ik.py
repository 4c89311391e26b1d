"""Pass one: the actor's pose in every frame on a fixed skeleton.

Each frame starts from a closed-form guess (`chain_init`): Kabsch fits of each segment's
landmarks and child joints onto its markers, first independently per segment, then about each
joint as placed by its parent; a segment with too few visible points keeps its rotation
relative to the parent from the last frame where it had them (a warm start in time). Then
Levenberg-Marquardt on the robust (Huber) marker cost polishes whole chunks of frames at once:
the residuals come from the hand-written numpy model (`_model.NumpyPoseJacobian`, the same maths
as the CasADi `pose_jac`, checked against it and against finite differences), the per-frame
normal equations straight from the markers' weighted moments (`_normal.NormalEquations`,
equal to that model's J^T W J without forming J), and they are solved as one batch.
`solve_trial` visits the frames coarse to fine and warm-starts most of them from the pose
halfway between two solved neighbours, so most frames take one or two iterations. A tiny prior
toward the guess keeps degrees of freedom that no marker sees (a hand's twist about the line
from wrist to finger marker, a fully occluded segment) where the guess put them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from estimate._frames import (
    hinge_angle_rad,
    kabsch,
    min_rotation,
    rotation_power,
    so3_exp,
    so3_log,
)
from estimate._model import (
    HINGE,
    MARKERLESS,
    RELAY,
    NumpyPoseJacobian,
    PoseState,
    Topology,
)
from estimate._normal import NormalEquations

# Weight of the prior toward the initial guess [m^2 per rad^2]: one radian away from the guess
# costs as much as a 3 mm marker residual. Far below what any seen marker says (a marker 10 cm
# from a joint weighs 1e-2 m^2 per rad^2 per coordinate).
POSE_PRIOR_M2_PER_RAD2 = 1e-5
# Weight pulling a segment without markers (lumbar, neck) toward its child's rotation
# [m^2 per rad^2]: the twist split between the two, which no marker sees, stays even; a bend the
# markers need (the thorax shifting on the pelvis) costs next to nothing (a thorax marker 0.2 m
# from its joint weighs 4e-2 m^2 per rad^2).
SPLIT_PRIOR_M2_PER_RAD2 = 1e-4
# Frames are solved in chunks of this many (memory stays bounded: a chunk's largest working
# arrays, one 3x3 block per ancestor pair, take CHUNK_FRAMES * 9 * pairs doubles, 1.4 MB on the
# CMU set; every frame is solved on its own, so the chunk size changes no result, only the
# per-call overhead numpy pays).
CHUNK_FRAMES = 256
_LM_LAMBDA0 = 1e-4
_LM_LAMBDA_MAX = 1e8
_EPS_DIAG = 1e-12
# A frame has converged when a step lowers its cost by less than this fraction, or when the
# quadratic model predicted the step's decrease to within this fraction of the cost (the next
# Gauss-Newton step would then gain about as little): its RMS marker residual then changes by
# well under 0.1 mm.
COST_REL_TOLERANCE = 1e-3


class Status(enum.Enum):
    """Outcome of a solve."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    NO_IMPROVEMENT = "no_improvement"


@dataclass(frozen=True)
class IKResult:
    """Per-frame outcome of pass one.

    Attributes:
        state: the solved poses.
        iterations: (T,) iterations each frame took.
        converged: (T,) bool, the step fell below the tolerance or the cost stopped falling
            (by less than `COST_REL_TOLERANCE` of itself in a step).
        stalled: (T,) bool, no step lowered the cost any more before the tolerance was met.
        cost: (T,) final robust cost per frame [m^2].
    """

    state: PoseState
    iterations: np.ndarray
    converged: np.ndarray
    stalled: np.ndarray
    cost: np.ndarray

    @property
    def status(self) -> Status:
        if self.converged.all():
            return Status.CONVERGED
        if (self.converged | self.stalled).all():
            return Status.NO_IMPROVEMENT
        return Status.MAX_ITERATIONS


# --- robust cost --------------------------------------------------------------------------------

def robust_weights(r: np.ndarray, weights: np.ndarray, delta_m: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Huber cost per frame and IRLS row weights.

    Args:
        r: (T, 3M) residuals [m].
        weights: (T, M) marker weights (0 = not seen).
        delta_m: Huber threshold [m].

    Returns:
        cost (T,) = sum_m w_m rho(|r_m|) [m^2], row weights (T, 3M) = w_m min(1, delta/|r_m|).
    """
    cost, marker_weights = robust_marker_weights(r, weights, delta_m)
    return cost, np.repeat(marker_weights, 3, axis=1)


def robust_marker_weights(r: np.ndarray, weights: np.ndarray, delta_m: float
                          ) -> tuple[np.ndarray, np.ndarray]:
    """`robust_weights` with one IRLS weight per marker (T, M) instead of per row."""
    n, rows = r.shape
    e = np.linalg.norm(r.reshape(n, rows // 3, 3), axis=2)
    quad = e <= delta_m
    rho = np.where(quad, 0.5 * e**2, delta_m * (e - 0.5 * delta_m))
    irls = np.where(quad, 1.0, delta_m / np.maximum(e, 1e-300))
    return (weights * rho).sum(axis=1), weights * irls


def apply_step(top: Topology, state: PoseState, step: np.ndarray) -> PoseState:
    """state (+) step: root += dp, R_b <- R_b exp(d_b), angles += da (see `_model`)."""
    nb = top.n_blocks
    d_rot = step[:, 3: 3 + 3 * nb].reshape(-1, nb, 3)
    return PoseState(state.root_m + step[:, :3], state.rotations @ so3_exp(d_rot),
                     state.angles_rad + step[:, 3 + 3 * nb:])


def _relay_pairs(top: Topology) -> list[tuple[int, int]]:
    """(block of a RELAY segment, block of its only active child)."""
    blocks = top.block_of()
    pairs = []
    for j, kind in enumerate(top.kinds):
        if kind == RELAY:
            child = next(c for c in range(top.n_segments) if top.parents[c] == j)
            pairs.append((blocks[j], blocks[child]))
    return pairs


def pose_prior(top: Topology, state: PoseState, ref: PoseState
               ) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (T, n_pose) and cost (T,) [m^2] of the tiny per-frame pose priors.

    Two terms: every rotation block and hinge angle toward `ref` (`POSE_PRIOR_M2_PER_RAD2`),
    and every RELAY segment toward its child's rotation (`SPLIT_PRIOR_M2_PER_RAD2`: a bend
    shared evenly unless the markers say otherwise). The residuals' Jacobians with respect to
    the pose increments are taken at zero residual (+-identity), which `prior_hessian` holds.
    """
    nb = top.n_blocks
    e = np.zeros((state.n_frames, top.n_pose))
    rel = np.swapaxes(ref.rotations, -1, -2) @ state.rotations
    e[:, 3: 3 + 3 * nb] = _log(rel).reshape(-1, 3 * nb)
    e[:, 3 + 3 * nb:] = state.angles_rad - ref.angles_rad
    grad = POSE_PRIOR_M2_PER_RAD2 * e
    cost = 0.5 * POSE_PRIOR_M2_PER_RAD2 * np.sum(e**2, axis=1)
    for bj, bk in _relay_pairs(top):
        es = _log(np.swapaxes(state.rotations[:, bj], -1, -2) @ state.rotations[:, bk])
        grad[:, 3 + 3 * bj: 6 + 3 * bj] -= SPLIT_PRIOR_M2_PER_RAD2 * es
        grad[:, 3 + 3 * bk: 6 + 3 * bk] += SPLIT_PRIOR_M2_PER_RAD2 * es
        cost += 0.5 * SPLIT_PRIOR_M2_PER_RAD2 * np.sum(es**2, axis=1)
    return grad, cost


def _log(r: np.ndarray) -> np.ndarray:
    """`so3_log` by the direct formula where the angle is below 2 pi / 3 (cheaper than the
    quaternion route and as exact there: the angle comes from atan2 of its sine and cosine);
    `so3_log` itself for the rest."""
    w = 0.5 * np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                        r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(w, axis=-1)
    cos = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1.0)
    angle = np.arctan2(sin, cos)
    # angle / sin -> 1 + angle^2 / 6 as the angle -> 0.
    scale = np.where(sin > 1e-8, angle / np.maximum(sin, 1e-300), 1.0 + angle**2 / 6.0)
    out = w * scale[..., None]
    far = cos < -0.5
    if far.any():
        out[far] = so3_log(r[far])
    return out


def prior_hessian(top: Topology) -> np.ndarray:
    """(n_pose, n_pose) Gauss-Newton Hessian of `pose_prior` (the same for every frame)."""
    h = POSE_PRIOR_M2_PER_RAD2 * np.eye(top.n_pose)
    eye = np.eye(3)
    for bj, bk in _relay_pairs(top):
        sj, sk = slice(3 + 3 * bj, 6 + 3 * bj), slice(3 + 3 * bk, 6 + 3 * bk)
        h[sj, sj] += SPLIT_PRIOR_M2_PER_RAD2 * eye
        h[sk, sk] += SPLIT_PRIOR_M2_PER_RAD2 * eye
        h[sj, sk] -= SPLIT_PRIOR_M2_PER_RAD2 * eye
        h[sk, sj] -= SPLIT_PRIOR_M2_PER_RAD2 * eye
    return h


# --- the closed-form start ----------------------------------------------------------------------

def _fill(rel: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Rotations where not ok replaced by the last ok frame's (the first ok one before it)."""
    n = rel.shape[0]
    if ok.all():
        return rel
    if not ok.any():
        return np.tile(np.eye(3), (n, 1, 1))
    last = np.where(ok, np.arange(n), -1)
    last = np.maximum.accumulate(last)
    last[last < 0] = int(np.flatnonzero(ok)[0])
    return rel[last]


def chain_init(top: Topology, theta: np.ndarray, markers_m: np.ndarray,
               weights: np.ndarray) -> PoseState:
    """The closed-form guess of every frame's pose (see the module docstring).

    Two passes over the tree. Bottom-up, each segment gets a world pose of its own where its
    seen markers and the joints of its children (placed by the children's own poses) make at
    least three points: Kabsch with translation, so an error in a parent does not travel down
    (a forearm with three markers is placed by them alone; an upper arm by its two markers and
    the elbow). Top-down, each joint is then placed by its parent, and the segment turns about
    it onto the same points; a segment with too few points keeps its last rotation relative to
    its parent (or turns the least that points it at its one marker).

    Args:
        top: the model.
        theta: skeleton parameters.
        markers_m: (T, M, 3) markers [m], NaN where missing.
        weights: (T, M) marker weights (0 = not seen).
    """
    n = markers_m.shape[0]
    nseg = top.n_segments
    blocks, hinges = top.block_of(), top.hinge_of()
    off = [theta[top.offset_slot(j): top.offset_slot(j) + 3] if j else np.zeros(3)
           for j in range(nseg)]
    lms = theta[top.n_bone:].reshape(-1, 3)
    seg_markers = [[m for m in range(top.n_markers) if top.marker_segments[m] == j]
                   for j in range(nseg)]
    children = [[c for c in range(nseg) if top.parents[c] == j] for j in range(nseg)]
    vis = np.where(np.isfinite(markers_m).all(axis=2), weights, 0.0)
    obs = np.nan_to_num(markers_m)

    # Bottom-up: independent world poses (rotation, joint position, ok) per segment.
    own_r = np.tile(np.eye(3), (n, nseg, 1, 1))
    own_p = np.zeros((n, nseg, 3))
    own_ok = np.zeros((n, nseg), dtype=bool)
    for j in reversed(range(nseg)):
        idx = seg_markers[j]
        # Children's joints help only segments with too few markers of their own: they carry
        # their children's errors.
        kids = [k for k in children[j] if top.kinds[k] not in MARKERLESS] \
            if len(idx) < 3 else []
        ref = [lms[idx]] + [np.tile(off[k], (1, 1)) for k in kids]
        pts = [obs[:, idx]] + [own_p[:, k, None, :] for k in kids]
        w = [vis[:, idx]] + [own_ok[:, k, None].astype(float) for k in kids]
        if sum(r.shape[0] for r in ref) < 3:
            continue
        rot, t, ok = kabsch(np.concatenate(ref), np.concatenate(pts, axis=1),
                            np.concatenate(w, axis=1))
        own_r[:, j], own_p[:, j], own_ok[:, j] = rot, t, ok

    state = PoseState(np.zeros((n, 3)), np.tile(np.eye(3), (n, top.n_blocks, 1, 1)),
                      np.zeros((n, top.n_hinges)))
    world_r = np.zeros((n, nseg, 3, 3))
    world_p = np.zeros((n, nseg, 3))
    ok = own_ok[:, 0]
    rot, t = own_r[:, 0], own_p[:, 0]
    if not ok.any():
        # Too few points on the root: one rigid fit of the whole body in its rest pose.
        rot, t, ok = kabsch(_rest_landmarks(top, theta), markers_m, vis)
    rot = _fill(rot, ok)
    t = _fill_vectors(t, ok)
    state.root_m[:] = t
    state.rotations[:, blocks[0]] = rot
    world_r[:, 0], world_p[:, 0] = rot, t

    # Top-down: joints placed by their parents, rotations about them.
    done = {0}
    for j in range(1, nseg):
        if j in done:
            continue
        p = top.parents[j]
        if top.kinds[j] in MARKERLESS:
            chain = [j]
            while top.kinds[chain[-1]] in MARKERLESS:
                chain.append(children[chain[-1]][0])
            owner = chain[-1]
            ok = own_ok[:, owner]
            rel = rotation_power(np.einsum("tji,tjk->tik", world_r[:, p], own_r[:, owner]),
                                 1.0 / len(chain))
            rel = _fill(rel, ok)
            for c in chain[:-1]:
                pc = top.parents[c]
                world_p[:, c] = world_p[:, pc] + world_r[:, pc] @ off[c]
                world_r[:, c] = world_r[:, pc] @ rel
                state.rotations[:, blocks[c]] = rel
            done.update(chain[:-1])
            j = owner
            p = top.parents[j]
        world_p[:, j] = world_p[:, p] + world_r[:, p] @ off[j]
        idx = seg_markers[j]
        kids = [k for k in children[j] if top.kinds[k] not in MARKERLESS] \
            if len(idx) < 3 else []
        ref_b = np.concatenate([lms[idx]] + [off[k][None, :] for k in kids]).reshape(-1, 3)
        pts_b = np.concatenate([obs[:, idx]] + [own_p[:, k, None, :] for k in kids], axis=1)
        w_b = np.concatenate([vis[:, idx]] + [own_ok[:, k, None].astype(float) for k in kids],
                           axis=1)
        rel = np.tile(np.eye(3), (n, 1, 1))
        ok = np.zeros(n, dtype=bool)
        if ref_b.shape[0] >= 2:
            rot, _, ok = kabsch(ref_b, pts_b - world_p[:, j, None, :], w_b,
                                with_translation=False)
            rel = np.einsum("tji,tjk->tik", world_r[:, p], rot)
        # Where the joint-pinned fit fails, the segment's own pose may still hold.
        alt = ~ok & own_ok[:, j]
        rel[alt] = np.einsum("tji,tjk->tik", world_r[alt, p], own_r[alt, j])
        ok |= alt
        rel = _fill(rel, ok)
        # One seen point: the smallest turn from the guess that points at it.
        one = ~ok & ((w_b > 0).sum(axis=1) >= 1)
        if one.any():
            first = np.argmax(w_b > 0, axis=1)[one]
            guess = world_r[one, p] @ rel[one]
            target = pts_b[one, first] - world_p[one, j]
            pred = np.einsum("tij,tj->ti", guess, ref_b[first])
            good = (np.linalg.norm(pred, axis=1) > 1e-6) & (
                np.linalg.norm(target, axis=1) > 1e-6)
            fix = min_rotation(pred[good], target[good]) @ guess[good]
            sel = np.flatnonzero(one)[good]
            rel[sel] = np.einsum("tji,tjk->tik", world_r[sel, p], fix)
        if top.kinds[j] == HINGE:
            h = hinges[j]
            axis = theta[top.axis_slot(h): top.axis_slot(h) + 3]
            axis = axis / np.linalg.norm(axis)
            angle = hinge_angle_rad(rel, axis)
            state.angles_rad[:, h] = angle
            rel = so3_exp(angle[:, None] * axis)
        else:
            state.rotations[:, blocks[j]] = rel
        world_r[:, j] = world_r[:, p] @ rel
        done.add(j)
    return state


def _fill_vectors(v: np.ndarray, ok: np.ndarray) -> np.ndarray:
    n = v.shape[0]
    if ok.all() or not ok.any():
        return v
    last = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
    last[last < 0] = int(np.flatnonzero(ok)[0])
    return v[last]


def _rest_landmarks(top: Topology, theta: np.ndarray) -> np.ndarray:
    joints = np.zeros((top.n_segments, 3))
    for j in range(1, top.n_segments):
        joints[j] = joints[top.parents[j]] + theta[top.offset_slot(j): top.offset_slot(j) + 3]
    lms = theta[top.n_bone:].reshape(-1, 3)
    return joints[list(top.marker_segments)] + lms


# --- Levenberg-Marquardt over many frames ---------------------------------------------------------

def _solve_chunk(top: Topology, theta: np.ndarray, markers_m: np.ndarray, weights: np.ndarray,
                 init: PoseState, delta_m: float, max_iterations: int, tol: float,
                 follow: np.ndarray | None = None, model_check: bool = True,
                 normal: NormalEquations | None = None
                 ) -> tuple[PoseState, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on the frames of one chunk; finished frames leave the batch.

    A trial step costs only the residuals; the Jacobian is evaluated only where the step is
    taken and the frame goes on iterating (not on a rejected step, nor on a frame's last).
    On frames where `follow` (n,) is true the prior's anchor is the point being evaluated:
    the prior then only damps the steps (no marker-seen direction is pulled anywhere, a
    direction no marker sees stays where the start put it), and the split prior still holds.
    """
    n = init.n_frames
    state = init.copy()
    iterations = np.zeros(n, dtype=int)
    converged = np.zeros(n, dtype=bool)
    stalled = np.zeros(n, dtype=bool)
    cost_out = np.zeros(n)
    h_prior = prior_hessian(top)
    diag_idx = np.arange(top.n_pose)
    # Working arrays of the frames still iterating (compact).
    idx = np.arange(n)
    cur, ref, mk, wt = init.copy(), init.copy(), markers_m, weights
    fol = np.zeros(n, dtype=bool) if follow is None else np.asarray(follow, dtype=bool)
    normal = _normal_equations(top) if normal is None else normal
    kin = normal.kinematics(cur, theta, mk)
    cost, roww = robust_marker_weights(kin.r, wt, delta_m)
    e, prior_cost = pose_prior(top, cur, ref)
    cost = cost + prior_cost
    lam = np.full(n, _LM_LAMBDA0)
    nu = np.full(n, 2.0)
    for _ in range(max_iterations):
        h, g = normal(kin, theta, roww)
        h += h_prior
        g += e
        damped = h.copy()
        damped[:, diag_idx, diag_idx] += lam[:, None] * h[:, diag_idx, diag_idx] + _EPS_DIAG
        step = -np.linalg.solve(damped, g[:, :, None])[:, :, 0]
        # Decrease the quadratic model predicts: -(g.d + d.H.d / 2).
        predicted = -np.sum(step * (g + 0.5 * np.matmul(h, step[:, :, None])[:, :, 0]), axis=1)
        trial = apply_step(top, cur, step)
        kin_t = normal.kinematics(trial, theta, mk)
        cost_t, roww_t = robust_marker_weights(kin_t.r, wt, delta_m)
        if fol.any():
            sel_f = np.flatnonzero(fol)
            ref.put(sel_f, trial.take(sel_f))
        e_t, prior_t = pose_prior(top, trial, ref)
        cost_t = cost_t + prior_t
        iterations[idx] += 1
        ok = cost_t <= cost
        # Converged: a tiny step, or a taken step that lowered the cost by less than the
        # tolerance, or (with `model_check`) one whose decrease the quadratic model predicted
        # to within it (the model is then exact enough that the next step would gain less).
        small = (np.abs(step).max(axis=1) < tol) | (ok & (
            (cost - cost_t <= COST_REL_TOLERANCE * cost)
            | (model_check & (np.abs(cost - cost_t - predicted)
                              <= COST_REL_TOLERANCE * cost_t))))
        # Nielsen's damping update from the gain ratio (actual over predicted decrease).
        gain = (cost - cost_t) / np.maximum(predicted, 1e-300)
        shrink = np.maximum(1.0 / 3.0, 1.0 - (2.0 * np.clip(gain, 0.0, 1.0) - 1.0) ** 3)
        lam = np.where(ok, np.maximum(lam * shrink, 1e-12), lam * nu)
        nu = np.where(ok, 2.0, nu * 2.0)
        stuck = ~small & (lam > _LM_LAMBDA_MAX)
        done = small | stuck
        sel = np.flatnonzero(ok)
        cur.put(sel, trial.take(sel))
        kin.put(sel, kin_t.take(sel))
        roww[sel], e[sel] = roww_t[sel], e_t[sel]
        cost = np.where(ok, cost_t, cost)
        converged[idx[small]] = True
        stalled[idx[stuck]] = True
        if done.any():
            fin = np.flatnonzero(done)
            state.put(idx[fin], cur.take(fin))
            cost_out[idx[fin]] = cost[fin]
            keep = np.flatnonzero(~done)
            if keep.size == 0:
                return state, iterations, converged, stalled, cost_out
            idx, cur, ref = idx[keep], cur.take(keep), ref.take(keep)
            kin, mk, wt, roww, e = kin.take(keep), mk[keep], wt[keep], roww[keep], e[keep]
            cost, lam, nu, ok, fol = cost[keep], lam[keep], nu[keep], ok[keep], fol[keep]
    state.put(idx, cur)
    cost_out[idx] = cost
    return state, iterations, converged, stalled, cost_out


def solve_poses(top: Topology, theta: np.ndarray, markers_m: np.ndarray, weights: np.ndarray,
                init: PoseState, *, huber_delta_m: float, max_iterations: int,
                step_tolerance: float, chunk_frames: int = CHUNK_FRAMES) -> IKResult:
    """Robust per-frame Levenberg-Marquardt from `init` on a fixed skeleton `theta`.

    Frames here may start far from their solution (the skeleton fit's warm start), so a frame
    stops only on a tiny step or a decrease below `COST_REL_TOLERANCE`, not on the quadratic
    model's agreement alone (which `solve_trial`'s warm-started frames also use).

    Args:
        markers_m: (T, M, 3) markers [m] (NaN where missing).
        weights: (T, M) marker weights, 0 where missing.
        init: starting poses (also the anchor of the tiny pose prior).
    """
    n = init.n_frames
    size = min(chunk_frames, n)
    out = init.copy()
    iters = np.zeros(n, dtype=int)
    conv = np.zeros(n, dtype=bool)
    stall = np.zeros(n, dtype=bool)
    cost = np.zeros(n)
    for start in range(0, n, size):
        frames = np.arange(start, min(start + size, n))
        st, it, cv, sl, cs = _solve_chunk(top, theta, markers_m[frames], weights[frames],
                                          init.take(frames), huber_delta_m, max_iterations,
                                          step_tolerance, model_check=False)
        out.put(frames, st)
        iters[frames], conv[frames], stall[frames], cost[frames] = it, cv, sl, cs
    return IKResult(out, iters, conv, stall, cost)


def solve_trial(top: Topology, theta: np.ndarray, markers_m: np.ndarray, weights: np.ndarray,
                *, huber_delta_m: float, max_iterations: int, step_tolerance: float,
                stride_frames: int = 16, guess_stride_frames: int = 4,
                normal: NormalEquations | None = None) -> tuple[IKResult, PoseState]:
    """Pass one over a whole trial: coarse frames first, then the frames between them.

    Frames 0, s, 2s, ... (s = `stride_frames`) start from `chain_init`. Then, halving the
    stride, each frame halfway between two solved ones starts from the pose halfway between
    them (`_midpoint`) or, on frames that are multiples of `guess_stride_frames`, from
    whichever is cheaper: that or its own `chain_init` guess (the closed-form guess helps where
    the solved frames are far apart; a few frames apart the midpoint nearly always wins, so
    the other frames skip the guess). Frames a few hundredths of a second apart differ
    little, so the warm start needs one or two iterations and keeps neighbouring frames in the
    same solution branch, and each level is still solved as one batch.

    `normal` chooses how the normal equations are formed (default: the moments,
    `_normal.NormalEquations`; `_normal.DenseNormalEquations` is the dense reference).

    Returns:
        (the result for every frame, the starting pose of every frame).
    """
    n = markers_m.shape[0]
    stride = 1
    while stride * 2 <= max(stride_frames, 1) and stride * 2 < n:
        stride *= 2
    g = max(1, min(guess_stride_frames, stride))
    guessed = np.arange(0, n, g)
    guess = chain_init(top, theta, markers_m[guessed], weights[guessed])
    evaluate = _numpy_jacobian(top)
    out = PoseState(np.zeros((n, 3)), np.tile(np.eye(3), (n, top.n_blocks, 1, 1)),
                    np.zeros((n, top.n_hinges)))
    starts = out.copy()
    iters = np.zeros(n, dtype=int)
    conv = np.zeros(n, dtype=bool)
    stall = np.zeros(n, dtype=bool)
    cost = np.zeros(n)
    levels = [np.arange(0, n, stride)]
    s = stride
    while s > 1:
        levels.append(np.arange(s // 2, n, s))
        s //= 2
    for level, frames in enumerate(levels):
        if frames.size == 0:
            continue
        if level == 0:
            init = guess.take(frames // g)
            follow = np.zeros(frames.size, dtype=bool)
        else:
            half = stride >> level
            prev = frames - half
            nxt = prev.copy()
            has_next = frames + half < n
            nxt[has_next] = frames[has_next] + half
            init = _midpoint(out.take(prev), out.take(nxt))
            follow = np.ones(frames.size, dtype=bool)
            if half >= g:
                cand = guess.take(frames // g)
                c_guess = _robust_cost(theta, markers_m[frames], weights[frames], cand,
                                       huber_delta_m, evaluate)
                c_warm = _robust_cost(theta, markers_m[frames], weights[frames], init,
                                      huber_delta_m, evaluate)
                worse = np.flatnonzero(c_guess <= c_warm)
                init.put(worse, cand.take(worse))
                follow[worse] = False
        starts.put(frames, init)
        for start in range(0, frames.size, CHUNK_FRAMES):
            chunk = frames[start:start + CHUNK_FRAMES]
            sub = init.take(np.arange(start, start + chunk.size))
            st, it, cv, sl, cs = _solve_chunk(top, theta, markers_m[chunk], weights[chunk], sub,
                                              huber_delta_m, max_iterations, step_tolerance,
                                              follow[start:start + chunk.size],
                                              normal=normal)
            out.put(chunk, st)
            iters[chunk], conv[chunk], stall[chunk], cost[chunk] = it, cv, sl, cs
    return IKResult(out, iters, conv, stall, cost), starts


def _robust_cost(theta: np.ndarray, markers_m: np.ndarray, weights: np.ndarray,
                 state: PoseState, delta_m: float, model: NumpyPoseJacobian) -> np.ndarray:
    """Robust marker cost per frame of `state` [m^2]."""
    return robust_weights(model.residual(state, theta, markers_m), weights, delta_m)[0]


def _midpoint(a: PoseState, b: PoseState) -> PoseState:
    """The pose halfway between two (rotations along the shorter arc, positions and angles
    averaged): the guess of the frame halfway between two solved ones."""
    rel = np.swapaxes(a.rotations, -1, -2) @ b.rotations
    return PoseState(0.5 * (a.root_m + b.root_m),
                     a.rotations @ so3_exp(0.5 * so3_log(rel)),
                     0.5 * (a.angles_rad + b.angles_rad))


_NORMAL_MEMO: dict[tuple, NormalEquations] = {}


def _normal_equations(top: Topology) -> NormalEquations:
    """The moment-based normal equations of a topology (a pure cache of index tables)."""
    key = top.key()
    if key not in _NORMAL_MEMO:
        _NORMAL_MEMO[key] = NormalEquations(top)
    return _NORMAL_MEMO[key]


def _numpy_jacobian(top: Topology) -> NumpyPoseJacobian:
    """The numpy residual-and-Jacobian of a topology (the one the normal equations hold)."""
    return _normal_equations(top).model
