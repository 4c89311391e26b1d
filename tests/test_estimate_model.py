"""The estimate stage's kinematic model: CasADi FK against the reference FK and MuJoCo, finite
differences of every CasADi Jacobian, and the rotation and rigid-frame helpers.

The CasADi functions evaluate the same float64 maths as `mocap.forward_kinematics`, so they
must agree to round-off; the Jacobians (taken by CasADi at the identity increment) must match
central differences of the residual under the same increments.
"""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

import mocap
from estimate import _frames, _model
from estimate._ik import apply_step
from mocap.io.mjcf import qpos_from_motion, site_name, skeleton_to_mjspec
from mocap.units import axis_angle_to_quat

# float64 FK over a 7-deep chain of ~0.5 m offsets: round-off ~1e-15 m; 1e-10 still catches any
# wrong offset, frame or parent (errors of centimetres).
FK_ATOL_M = 1e-10
# MuJoCo stores the model in float64 too, but composes quaternions its own way.
MUJOCO_ATOL_M = 1e-9
# Central differences with h = 1e-6: truncation ~h^2 * |d3r| ~ 1e-12, round-off ~1e-16 / h;
# 1e-7 relative to the Jacobian's scale (~1 m) leaves a wide margin over both and is far below
# any real error (a wrong sign or a missing term is of order 1).
FD_STEP = 1e-6
FD_ATOL = 1e-7
# Normal equations by moments against the Jacobian's products: round-off only.
NORMAL_ATOL = 1e-11
# Poses of two passes whose normal equations differ by round-off (a few LM steps amplify it;
# CMU 01_01 measured 8e-11).
POSE_ROUND_OFF = 1e-8
ROTATION_ATOL = 1e-12  # exp/log round trips: pure round-off
N_FRAMES = 6
MAX_JOINT_ANGLE_RAD = 1.2


def _model_and_motion(rng: np.random.Generator, markerless: str = _model.RELAY,
                      hinges: tuple[str, ...] = ("l_shank",)
                      ) -> tuple[mocap.Skeleton, _model.Topology, mocap.Motion]:
    template = mocap.human_template()
    segments = [replace(s, joint=mocap.JointType.HINGE, axis=np.array([0.1, 1.0, -0.2]))
                if s.name in hinges else s for s in template.segments]
    skeleton = template.with_segments(segments)
    marker_set = mocap.load_marker_set("cmu")
    top = _model.build_topology(skeleton, marker_set.names,
                                [m.segment for m in marker_set.markers], hinges, markerless)
    n = len(skeleton.segments)
    quats = axis_angle_to_quat(rng.normal(size=(N_FRAMES, n, 3)) * MAX_JOINT_ANGLE_RAD / 2)
    for j, seg in enumerate(skeleton.segments):
        if seg.joint is mocap.JointType.HINGE:
            quats[:, j] = axis_angle_to_quat(seg.axis * rng.uniform(-1, 1, (N_FRAMES, 1)))
        if seg.name in ("l_toes", "r_toes"):
            quats[:, j] = [1.0, 0.0, 0.0, 0.0]  # outside the model: no marker on or below
        if markerless == _model.TIED and seg.name in ("lumbar", "neck"):
            child = skeleton.children(seg.name)[0]
            quats[:, j] = quats[:, skeleton.index(child)]
    root = rng.normal(size=(N_FRAMES, 3))
    motion = mocap.Motion(120.0, skeleton.segment_names, root, quats)
    return skeleton, top, motion


def _reference_landmarks(skeleton: mocap.Skeleton, top: _model.Topology,
                         motion: mocap.Motion) -> np.ndarray:
    order = [skeleton.landmark_names.index(m) for m in top.marker_names]
    return mocap.landmark_positions(skeleton, motion)[:, order]


@pytest.mark.parametrize("markerless", [_model.RELAY, _model.TIED])
def test_casadi_fk_matches_reference_fk(rng: np.random.Generator, markerless: str) -> None:
    skeleton, top, motion = _model_and_motion(rng, markerless)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    zeros = np.zeros((N_FRAMES, top.n_markers, 3))
    (r,) = _model.evaluate(top, "residual", state, theta, zeros)
    expected = _reference_landmarks(skeleton, top, motion)
    np.testing.assert_allclose(r.reshape(N_FRAMES, -1, 3), expected, atol=FK_ATOL_M, rtol=0)
    (joints,) = _model.evaluate(top, "joints", state, theta)
    idx = [skeleton.index(s) for s in top.segment_names]
    np.testing.assert_allclose(joints, mocap.forward_kinematics(skeleton, motion).positions_m[
        :, idx], atol=FK_ATOL_M, rtol=0)
    # And back to a Motion: the same landmarks again.
    again = _model.state_to_motion(top, skeleton, state, theta, motion.rate_hz)
    np.testing.assert_allclose(_reference_landmarks(skeleton, top, again), expected,
                               atol=FK_ATOL_M, rtol=0)


def test_casadi_fk_matches_mujoco(rng: np.random.Generator) -> None:
    skeleton, top, motion = _model_and_motion(rng)
    model = skeleton_to_mjspec(skeleton).compile()
    data = mujoco.MjData(model)
    qpos = qpos_from_motion(skeleton, motion, model)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    (r,) = _model.evaluate(top, "residual", state, theta,
                           np.zeros((N_FRAMES, top.n_markers, 3)))
    ours = r.reshape(N_FRAMES, -1, 3)
    for t in range(N_FRAMES):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        theirs = np.array([data.site(site_name(m)).xpos for m in top.marker_names])
        np.testing.assert_allclose(ours[t], theirs, atol=MUJOCO_ATOL_M, rtol=0)


def _residual(top: _model.Topology, state: _model.PoseState, theta: np.ndarray,
              obs: np.ndarray) -> np.ndarray:
    return _model.evaluate(top, "residual", state, theta, obs)[0]


def test_every_jacobian_matches_central_differences(rng: np.random.Generator) -> None:
    skeleton, top, motion = _model_and_motion(rng)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    obs = _reference_landmarks(skeleton, top, motion) + rng.normal(scale=0.01,
                                                                   size=(N_FRAMES, 41, 3))
    r, jp, jb, jl = _model.evaluate(top, "full_jac", state, theta, obs)
    r2, jp2 = _model.evaluate(top, "pose_jac", state, theta, obs)
    np.testing.assert_array_equal(r, r2)
    np.testing.assert_array_equal(jp, jp2)
    # Pose increments: root translation, rotation vectors on the right, hinge angles.
    fd = np.zeros_like(jp)
    for k in range(top.n_pose):
        step = np.zeros((N_FRAMES, top.n_pose))
        step[:, k] = FD_STEP
        plus = _residual(top, apply_step(top, state, step), theta, obs)
        minus = _residual(top, apply_step(top, state, -step), theta, obs)
        fd[:, :, k] = (plus - minus) / (2 * FD_STEP)
    np.testing.assert_allclose(jp, fd, atol=FD_ATOL, rtol=0)
    # Skeleton parameters: bone offsets and hinge axes, then each marker's own landmark.
    fd_theta = np.zeros((N_FRAMES, r.shape[1], top.n_theta))
    for k in range(top.n_theta):
        plus, minus = theta.copy(), theta.copy()
        plus[k] += FD_STEP
        minus[k] -= FD_STEP
        fd_theta[:, :, k] = (_residual(top, state, plus, obs)
                             - _residual(top, state, minus, obs)) / (2 * FD_STEP)
    np.testing.assert_allclose(jb, fd_theta[:, :, :top.n_bone], atol=FD_ATOL, rtol=0)
    own = np.stack([fd_theta[:, 3 * m:3 * m + 3, top.landmark_slot(m):top.landmark_slot(m) + 3]
                    for m in range(top.n_markers)], axis=1).reshape(N_FRAMES, -1, 3)
    np.testing.assert_allclose(jl, own, atol=FD_ATOL, rtol=0)
    # A landmark moves only its own marker.
    for m in range(top.n_markers):
        cols = fd_theta[:, :, top.landmark_slot(m):top.landmark_slot(m) + 3]
        others = np.delete(cols, np.s_[3 * m:3 * m + 3], axis=1)
        assert np.abs(others).max() < FD_ATOL



@pytest.mark.parametrize("markerless", [_model.RELAY, _model.TIED])
def test_numpy_pose_jacobian_matches_casadi_and_central_differences(
        rng: np.random.Generator, markerless: str) -> None:
    """Pass one's hand-written Jacobian (ball blocks, a hinge, relay or tied segments): its
    residuals are CasADi's to round-off, its Jacobian matches central differences of its own
    residuals under `apply_step` and equals CasADi's."""
    skeleton, top, motion = _model_and_motion(rng, markerless)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    obs = _reference_landmarks(skeleton, top, motion) + rng.normal(scale=0.01,
                                                                   size=(N_FRAMES, 41, 3))
    obs[0, 3] = np.nan  # a missing marker counts as 0, as in the CasADi functions
    model = _model.NumpyPoseJacobian(top)
    r, jp = model(state, theta, obs)
    r_ca, jp_ca = _model.evaluate(top, "pose_jac", state, theta, obs)
    np.testing.assert_allclose(r, r_ca, atol=FK_ATOL_M, rtol=0)
    np.testing.assert_allclose(model.residual(state, theta, obs), r, atol=0, rtol=0)
    fd = np.zeros_like(jp)
    for k in range(top.n_pose):
        step = np.zeros((N_FRAMES, top.n_pose))
        step[:, k] = FD_STEP
        plus = model.residual(apply_step(top, state, step), theta, obs)
        minus = model.residual(apply_step(top, state, -step), theta, obs)
        fd[:, :, k] = (plus - minus) / (2 * FD_STEP)
    np.testing.assert_allclose(jp, fd, atol=FD_ATOL, rtol=0)
    np.testing.assert_allclose(jp, jp_ca, atol=FK_ATOL_M, rtol=0)
    assert np.abs(jp).max() > 0.1  # a Jacobian of zeros would pass nothing above

def test_topology_of_the_cmu_set() -> None:
    template = mocap.human_template()
    marker_set = mocap.load_marker_set("cmu")
    top = _model.build_topology(template, marker_set.names,
                                [m.segment for m in marker_set.markers])
    assert "l_toes" not in top.segment_names and "r_toes" not in top.segment_names
    kinds = dict(zip(top.segment_names, top.kinds, strict=True))
    assert kinds["lumbar"] == kinds["neck"] == _model.TIED
    assert kinds["pelvis"] == _model.FREE and kinds["thorax"] == _model.BALL
    blocks = dict(zip(top.segment_names, top.block_of(), strict=True))
    assert blocks["lumbar"] == blocks["thorax"] and blocks["neck"] == blocks["head"]
    free = _model.build_topology(template, marker_set.names,
                                 [m.segment for m in marker_set.markers],
                                 markerless=_model.RELAY)
    assert free.n_blocks == top.n_blocks + 2


def test_rotation_helpers(rng: np.random.Generator) -> None:
    w = rng.normal(size=(50, 3))
    w *= (rng.uniform(0, np.pi - 1e-3, 50) / np.linalg.norm(w, axis=1))[:, None]
    w[0] = 0.0
    w[1] = [1e-9, 0.0, 0.0]
    r = _frames.so3_exp(w)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.tile(np.eye(3), (50, 1, 1)),
                               atol=ROTATION_ATOL)
    np.testing.assert_allclose(_frames.so3_log(r), w, atol=1e-9)
    np.testing.assert_allclose(_frames.skew(w[2]) @ w[3], np.cross(w[2], w[3]),
                               atol=ROTATION_ATOL)
    half = _frames.rotation_power(r, 0.5)
    np.testing.assert_allclose(half @ half, r, atol=1e-9)
    a, b = rng.normal(size=(2, 20, 3))
    m = _frames.min_rotation(a, b)
    got = np.einsum("tij,tj->ti", m, a / np.linalg.norm(a, axis=1, keepdims=True))
    np.testing.assert_allclose(got, b / np.linalg.norm(b, axis=1, keepdims=True), atol=1e-12)



def test_pass_one_log_matches_so3_log(rng: np.random.Generator) -> None:
    """Pass one's cheaper rotation log (direct formula below 2 pi / 3) against `so3_log`, from
    1e-9 rad to pi."""
    from estimate._ik import _log

    w = rng.normal(size=(4000, 3))
    w *= rng.uniform(0.0, np.pi, (4000, 1)) / np.linalg.norm(w, axis=1, keepdims=True)
    w[:10] *= 1e-9
    w[10:20] *= (np.pi - 1e-7) / np.linalg.norm(w[10:20], axis=1, keepdims=True)
    r = _frames.so3_exp(w)
    np.testing.assert_allclose(_log(r), _frames.so3_log(r), atol=ROTATION_ATOL, rtol=0)
    np.testing.assert_allclose(_log(r[:, None]), _frames.so3_log(r)[:, None],
                               atol=ROTATION_ATOL, rtol=0)

def test_kabsch_recovers_a_planted_transform(rng: np.random.Generator) -> None:
    ref = rng.normal(scale=0.1, size=(5, 3))
    rot = _frames.so3_exp(rng.normal(size=(8, 3)))
    t = rng.normal(size=(8, 3))
    obs = np.einsum("tij,nj->tni", rot, ref) + t[:, None, :]
    weights = np.ones((8, 5))
    obs[0, 2] = np.nan  # a missing point (weight set to 0 by the NaN)
    got_r, got_t, ok = _frames.kabsch(ref, obs, weights)
    assert ok.all()
    np.testing.assert_allclose(got_r, rot, atol=1e-12)
    np.testing.assert_allclose(got_t, t, atol=1e-12)
    # Two points and a pinned origin determine a rotation; two points alone do not.
    _, _, ok_pinned = _frames.kabsch(ref[:2], obs[:, :2] - t[:, None], weights[:, :2],
                                     with_translation=False)
    _, _, ok_two = _frames.kabsch(ref[:2], obs[:, :2], weights[:, :2])
    assert ok_pinned[1:].all() and not ok_two.any()


def test_schur_step_equals_the_dense_normal_equations(rng: np.random.Generator) -> None:
    """The block-arrow elimination gives the same Levenberg-Marquardt step as assembling and
    solving the full normal equations (poses of every frame and theta together)."""
    from estimate import _fit
    from estimate._ik import prior_hessian

    skeleton, top, motion = _model_and_motion(rng)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    obs = _reference_landmarks(skeleton, top, motion) + rng.normal(scale=0.02,
                                                                   size=(N_FRAMES, 41, 3))
    weights = rng.uniform(0.5, 1.5, size=(N_FRAMES, top.n_markers))
    weak = {top.segment_names.index("l_shank"): np.array([[0.0, 1.0, 0.0]])}
    prob = _fit._Problem(top, obs, weights, theta + rng.normal(scale=0.01, size=theta.shape),
                         state, huber_delta_m=0.01, prior_weight=1e-2, symmetry_weight=0.5,
                         weak_axes=weak)
    ev = prob.evaluate(theta, state)
    lam = 1e-2
    d_theta, d_pose, predicted = prob.step(ev, lam)
    # Dense assembly: x = [pose of frame 0, ..., pose of frame N-1, theta].
    p, s = top.n_pose, top.n_theta
    n_x = N_FRAMES * p + s
    h = np.zeros((n_x, n_x))
    g = np.zeros(n_x)
    for t in range(N_FRAMES):
        jt = np.zeros((3 * top.n_markers, n_x))
        jt[:, t * p:(t + 1) * p] = ev["jp"][t]
        jt[:, N_FRAMES * p:N_FRAMES * p + top.n_bone] = ev["jb"][t]
        for m in range(top.n_markers):
            col = N_FRAMES * p + top.landmark_slot(m)
            jt[3 * m:3 * m + 3, col:col + 3] = ev["jl"][t, 3 * m:3 * m + 3]
        w = ev["roww"][t]
        h += jt.T @ (w[:, None] * jt)
        g += jt.T @ (w * ev["r"][t])
        h[t * p:(t + 1) * p, t * p:(t + 1) * p] += prior_hessian(top)
        g[t * p:(t + 1) * p] += ev["e"][t]
    th = slice(N_FRAMES * p, n_x)
    h[th, th] += prob.prior_h + prob.sym_w * ev["sym_j"].T @ ev["sym_j"]
    g[th] += prob.prior_h @ ev["dtheta"] + prob.sym_w * ev["sym_j"].T @ ev["sym_r"]
    h += np.diag(lam * np.diag(h) + 1e-12)
    x = -np.linalg.solve(h, g)
    np.testing.assert_allclose(d_theta, x[th], rtol=1e-6, atol=1e-10)
    np.testing.assert_allclose(d_pose.ravel(), x[:N_FRAMES * p], rtol=1e-6, atol=1e-10)
    # The predicted decrease is the undamped quadratic model's: -(g.x + x.H.x / 2).
    h_undamped = h - np.diag(lam * np.diag(h) / (1 + lam) + 1e-12)
    assert predicted == pytest.approx(-(g @ x + 0.5 * x @ h_undamped @ x), rel=1e-6)
    # The symmetry residuals' Jacobian against central differences.
    sym_r, sym_j = prob._sym(theta)
    fd = np.zeros_like(sym_j)
    for k in range(top.n_theta):
        plus, minus = theta.copy(), theta.copy()
        plus[k] += FD_STEP
        minus[k] -= FD_STEP
        fd[:, k] = (prob._sym(plus)[0] - prob._sym(minus)[0]) / (2 * FD_STEP)
    np.testing.assert_allclose(sym_j, fd, atol=FD_ATOL)
    assert sym_r.shape == (len(_fit.symmetric_pairs(top)),) == (7,)  # clavicle .. foot


def test_pass_one_recovers_a_planted_motion_exactly() -> None:
    """Noise-free markers of the truth skeleton: pass one puts every joint back where it was."""
    from synthetic import make_synthetic_trial

    from estimate._ik import solve_trial

    case = make_synthetic_trial(5, n_frames=240, noise_m=0.0, soft_tissue_m=0.0,
                                gap_fraction=0.0)
    marker_set = case.marker_set
    top = _model.build_topology(case.skeleton, marker_set.names,
                                [m.segment for m in marker_set.markers])
    theta = _model.theta_from_skeleton(top, case.skeleton)
    weights = np.ones((case.trial.n_frames, top.n_markers))
    result, _ = solve_trial(top, theta, np.array(case.trial.positions_m), weights,
                            huber_delta_m=0.01, max_iterations=30, step_tolerance=1e-10)
    (r,) = _model.evaluate(top, "residual", result.state, theta, case.trial.positions_m)
    assert np.abs(r).max() < 1e-6  # m: the minimum is exact
    (joints,) = _model.evaluate(top, "joints", result.state, theta)
    truth = mocap.forward_kinematics(case.skeleton, case.motion).positions_m
    idx = [case.skeleton.index(s) for s in top.segment_names]
    np.testing.assert_allclose(joints, truth[:, idx], atol=1e-6)


@pytest.mark.parametrize("markerless", [_model.RELAY, _model.TIED])
def test_normal_equations_equal_the_jacobians_products(rng: np.random.Generator,
                                                       markerless: str) -> None:
    """Pass one's normal equations from marker moments are J^T W J and J^T W r of the
    hand-written Jacobian (ball blocks, a hinge, relay or tied segments sharing a block),
    with uneven weights and a missing marker."""
    from estimate._normal import NormalEquations

    skeleton, top, motion = _model_and_motion(rng, markerless)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    obs = _reference_landmarks(skeleton, top, motion) + rng.normal(scale=0.01,
                                                                   size=(N_FRAMES, 41, 3))
    obs[0, 3] = np.nan
    weights = rng.uniform(0.2, 1.0, size=(N_FRAMES, top.n_markers))
    weights[0, 3] = 0.0
    r, jp = _model.NumpyPoseJacobian(top)(state, theta, obs)
    jwt = np.swapaxes(jp * np.repeat(weights, 3, axis=1)[:, :, None], 1, 2)
    normal = NormalEquations(top)
    hess, grad = normal(normal.kinematics(state, theta, obs), theta, weights)
    # Round-off of sums of ~40 products of order 1 (the Hessian's entries reach ~30).
    np.testing.assert_allclose(hess, jwt @ jp, atol=NORMAL_ATOL, rtol=0)
    np.testing.assert_allclose(grad, (jwt @ r[:, :, None])[:, :, 0], atol=NORMAL_ATOL, rtol=0)
    assert np.abs(hess).max() > 1.0 and np.abs(grad).max() > 1e-3


def test_pass_one_by_moments_equals_pass_one_by_the_dense_jacobian() -> None:
    """The whole coarse-to-fine pass gives the same poses and iterations with either form of
    the normal equations (they differ by round-off only), on noisy markers with gaps."""
    from synthetic import make_synthetic_trial

    from estimate._ik import solve_trial
    from estimate._normal import DenseNormalEquations

    case = make_synthetic_trial(5, n_frames=120, noise_m=0.001, soft_tissue_m=0.0)
    top = _model.build_topology(case.skeleton, case.marker_set.names,
                                [m.segment for m in case.marker_set.markers])
    theta = _model.theta_from_skeleton(top, case.skeleton)
    markers = np.array(case.trial.positions_m)
    weights = np.where(np.isfinite(markers).all(axis=2), 1.0, 0.0)
    kw = {"huber_delta_m": 0.01, "max_iterations": 20, "step_tolerance": 1e-8}
    moments, _ = solve_trial(top, theta, markers, weights, **kw)
    dense, _ = solve_trial(top, theta, markers, weights, normal=DenseNormalEquations(top), **kw)
    np.testing.assert_array_equal(moments.iterations, dense.iterations)
    np.testing.assert_allclose(moments.state.rotations, dense.state.rotations, rtol=0,
                               atol=POSE_ROUND_OFF)
    np.testing.assert_allclose(moments.state.root_m, dense.state.root_m, rtol=0,
                               atol=POSE_ROUND_OFF)


def test_fit_stops_converged_where_no_step_changes_the_cost(
        rng: np.random.Generator, monkeypatch: pytest.MonkeyPatch) -> None:
    """At a point where every trial step changes the cost by less than the tolerance, here
    raising it (the steps a converged fit meets when the nonlinearity beats the quadratic
    model's promise), the fit stops at the first step as converged; it used to raise the
    damping on each rejection until it gave up ("no_improvement") after 9 iterations."""
    from estimate import _fit
    from estimate._ik import Status

    skeleton, top, motion = _model_and_motion(rng)
    state = _model.motion_to_state(top, skeleton, motion)
    theta = _model.theta_from_skeleton(top, skeleton)
    obs = _reference_landmarks(skeleton, top, motion) + rng.normal(scale=0.002,
                                                                   size=(N_FRAMES, 41, 3))
    weights = np.ones((N_FRAMES, top.n_markers))
    first = {"cost": None}
    evaluate = _fit._Problem.evaluate

    def evaluate_up(self: object, th: np.ndarray, st: object) -> dict[str, object]:
        ev = evaluate(self, th, st)  # type: ignore[arg-type]
        if first["cost"] is None:
            first["cost"] = ev["cost"]
        else:  # every trial point a hair above the start, well within the tolerance
            ev["cost"] = float(first["cost"]) * (1.0 + 1e-7)  # type: ignore[arg-type]
        return ev

    monkeypatch.setattr(_fit._Problem, "evaluate", evaluate_up)
    fit = _fit.fit_skeleton(top, obs, weights, theta, state, np.arange(N_FRAMES),
                            huber_delta_m=0.01, prior_weight=1e-2, symmetry_weight=0.5,
                            max_iterations=60, rel_tolerance=1e-4)
    assert fit.status == Status.CONVERGED and fit.iterations == 1
    np.testing.assert_array_equal(fit.theta, theta)
