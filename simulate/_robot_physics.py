"""The physical mapping on a robot's own model (`simulate._robot_model`): the native form of
`simulate._physics.run_native` (mocap bodies + soft `connect` equalities + joint springs
inside `mj_step`, the planted feet's friction and sole pins, the recovery ladder), with the
model's joint ranges as hard stops.

MuJoCo's limits are soft constraints whose reference dynamics cannot be faster than two
steps: at one 8.3 ms step per 120 Hz frame a joint reaching its stop at 10 rad/s sinks
~0.1 rad past it, and where the targets ask for a pose beyond the range, marker springs and
limit swing against each other (the G1's right shoulder yaw on HDM05 mm: 1.2 rad past its
stop). So after every step each limited hinge outside its range is put back onto its stop
and its speed away from the range is removed: an inelastic stop, as a real joint's
mechanical end stop is. The soft limit stays in the model and takes the load; the stop only
removes what the limit lets through.

The first frame's pose is an IK fit, which may put a hand into the torso (the IK of CMU
01_01's frame 0 has the G1's left hand 44 mm into it): before frame 0 the model settles for
`SETTLE_S` under frame 0's targets, so that the contacts push the bodies apart, and starts
from there with the fitted velocity.

At one step per frame a hand arriving at 2-5 m/s moves 20-40 mm per step, so its contact with
a hip, or a foot's with the floor, is first seen ~20 mm deep and the contact (whose time
constant cannot be shorter than two steps) pushes back from there. So a frame after whose steps
a contact is deeper than `DEPTH_RETRY_M` and deeper than at the frame's start by more than
`DEPTH_GROWTH_M`, or deeper than `DEPTH_HOLD_M` at all, is stepped again from its start
`DEPTH_RETRY_FACTOR` times finer (`DepthRetry`): the contact is met earlier, and MuJoCo's
two-step floor on the contact time constant falls with the step. The check is one
`mj_kinematics` + `mj_collision` per frame; a frame without new depth pays nothing else.

The sole pins are soft for the same reason (two steps' time constant): a pinned ball point
creeps ~0.1 mm a frame under the marker springs. So after every step the pinned points'
horizontal speed, and the step's displacement by it, are removed (`PinLock`).

A limb can end on the wrong branch: on numediart 03_rolling the G1's right arm was pushed (under
the rolling body) to shoulder yaw, elbow and wrist roll all on their opposite stops, and stayed
there for 1,500 frames, as the marker springs pull it further into the stops from there
(200 mm marker error on the arm). So every `BRANCH_CHECK_FRAMES` a shadow IK pose follows the
targets (`BranchCheck`); where the physics pose fits the targets worse than it and a hinge is
more than `BRANCH_RAD` from its IK angle, those hinges are put onto their IK angles at rest,
unless that puts a contact deeper than `DEPTH_RETRY_M` (and than before).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import mujoco
import numpy as np

from mocap.errors import SimulateError
from simulate._ik import IKSolver
from simulate._ladder import Hooks, Ladder, Result, run_frames
from simulate._model import CharacterModel
from simulate._physics import PinSettings, Reseed, Schedule, _FrictionSwitch, _Pins, _reseeder

log = logging.getLogger(__name__)
# Everything mj_step reads or changes (as `simulate._ladder` keeps it).
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION

# How long the model settles under frame 0's targets before frame 0 [s]: the contacts' time
# constant is two steps (16.7 ms at 120 Hz), so a few tens of them.
SETTLE_S = 0.25
# The depth retry (module docstring): a contact deeper than this after a frame's steps [m] ...
DEPTH_RETRY_M = 0.003
# ... that grew by more than this over the frame [m] ...
DEPTH_GROWTH_M = 0.002
# A contact deeper than this after a frame's steps has it stepped again finer even where it did
# not grow [m]: a foot the targets press into the floor sinks slowly (CMU 85_02: to 25 mm over
# 15 frames), and the finer step's stiffer contact pushes it back out.
DEPTH_HOLD_M = 0.004
# ... has the frame stepped again this many times finer [-].
DEPTH_RETRY_FACTOR = 4

# The branch check (module docstring): every this many frames [-] ...
BRANCH_CHECK_FRAMES = 16
# ... the shadow IK pose takes this many iterations toward the frame's targets [-] ...
BRANCH_IK_ITERATIONS = 4
# ... and a hinge this far from its IK angle [rad] where the physics fits worse is put onto it.
BRANCH_RAD = 1.5


def frame_targets(schedule: Schedule) -> np.ndarray:
    """(T, M, 3) the targets of every frame at one step per frame, `schedule.sample(t, 1)[0]`
    for all t at once (the same arithmetic, so the same numbers; one call instead of T)."""
    n = schedule.n_frames
    # sample(): lead + step_lag * period * (1 - 1 / n_sub), with n_sub = 1.
    lead = schedule.lead_s + schedule.step_lag * schedule.period_s * 0.0
    at = (np.arange(n, dtype=float) - 1.0 + 1.0) + lead / schedule.period_s
    at = np.clip(at, 0.0, n - 1.0)
    lo = np.floor(at).astype(int)
    hi = np.minimum(lo + 1, n - 1)
    frac = (at - lo)[:, None, None]
    return (1.0 - frac) * schedule.targets_m[lo] + frac * schedule.targets_m[hi]


def _deepest_m(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """The deepest contact of the data's present pose [m] (0 when none overlaps)."""
    mujoco.mj_kinematics(model, data)
    mujoco.mj_collision(model, data)
    if data.ncon == 0:
        return 0.0
    return max(0.0, -float(data.contact.dist.min()))


class HardStops:
    """Puts limited hinges back onto their stops after a step (see the module docstring).

    Args:
        qpos_adr, dof_adr: (n,) qpos / dof address of each limited hinge.
        range_rad: (n, 2) their ranges [rad].
    """

    def __init__(self, qpos_adr: np.ndarray, dof_adr: np.ndarray, range_rad: np.ndarray
                 ) -> None:
        self.qpos_adr = np.asarray(qpos_adr, dtype=int)
        self.dof_adr = np.asarray(dof_adr, dtype=int)
        self.lo = np.asarray(range_rad, dtype=float)[:, 0]
        self.hi = np.asarray(range_rad, dtype=float)[:, 1]
        self.hits = 0  # steps on which a stop acted
        # A robot's hinges usually follow one another in qpos: a slice reads them without a
        # copy (this runs after every step).
        n = len(self.qpos_adr)
        first = int(self.qpos_adr[0]) if n else 0
        self._span: slice | np.ndarray = (
            slice(first, first + n) if np.array_equal(self.qpos_adr, first + np.arange(n))
            else self.qpos_adr)
        self._past = np.empty(n)

    def apply(self, data: mujoco.MjData) -> None:
        q = data.qpos[self._span]
        # How far past its nearer stop each hinge is (> 0 outside the range): one reduction.
        past = np.maximum(np.subtract(self.lo, q, out=self._past), q - self.hi, out=self._past)
        if not past.max(initial=0.0) > 0.0:
            return
        low, high = q < self.lo, q > self.hi
        self.hits += 1
        data.qpos[self.qpos_adr] = np.clip(q, self.lo, self.hi)
        v = data.qvel[self.dof_adr]
        outward = (low & (v < 0.0)) | (high & (v > 0.0))
        if outward.any():
            data.qvel[self.dof_adr[outward]] = 0.0


class DepthRetry:
    """A frame that drives a contact deep, stepped again finer (see the module docstring):
    `DEPTH_RETRY_FACTOR` times, then its square if the contact is still deep, with the
    contacts' and joint limits' time constants down to two of the finer steps (limits softer
    than the contacts let a contact push a foot through a joint's stop, and the hard stop put
    the foot back into the floor).

    Args:
        model, data: the model and its data at the first frame's start.
        factor: how many times finer the first retry steps [-] (> 1).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, factor: int) -> None:
        self.model, self.data = model, data
        self.factor = int(factor)
        self.state = np.empty(mujoco.mj_stateSize(model, _STATE))
        self.contact_tc = np.array(model.geom_solref[:, 0])
        self.limit_tc = np.array(model.jnt_solref[:, 0])
        self.depth_m = _deepest_m(model, data)  # at the next frame's start
        self.retries = 0

    @staticmethod
    def deep(before_m: float, after_m: float) -> bool:
        """Whether a frame that took the deepest contact from `before_m` to `after_m` [m] is
        stepped again."""
        return after_m > DEPTH_HOLD_M or (after_m > DEPTH_RETRY_M
                                          and after_m > before_m + DEPTH_GROWTH_M)

    def step(self, steps_of: Callable[[int, int], None], t: int, n_sub: int) -> None:
        """Frame t by `steps_of(t, n)` (n equal steps of the frame), again finer if deep."""
        model, data = self.model, self.data
        mujoco.mj_getState(model, data, self.state, _STATE)
        steps_of(t, n_sub)
        before, after = self.depth_m, _deepest_m(model, data)
        factor = self.factor
        while self.deep(before, after) and factor <= self.factor**2:
            mujoco.mj_setState(model, data, self.state, _STATE)
            dt = float(model.opt.timestep)
            model.opt.timestep = dt / factor
            fine_tc = 2.0 * dt / factor
            model.geom_solref[:, 0] = np.minimum(self.contact_tc, fine_tc)
            model.jnt_solref[:, 0] = np.minimum(self.limit_tc, fine_tc)
            try:
                steps_of(t, n_sub * factor)
            finally:
                model.geom_solref[:, 0] = self.contact_tc
                model.jnt_solref[:, 0] = self.limit_tc
                model.opt.timestep = dt
            after = _deepest_m(model, data)
            self.retries += 1
            factor *= self.factor
        self.depth_m = after


class PinLock:
    """Static friction as a hard stop: after a step, the horizontal velocity of every pinned
    sole point is removed by the smallest mass-weighted change of the generalised velocity
    (the impulse an unyielding pin would give). The soft pins alone let a pinned point creep
    ~0.1 mm a frame at one step per frame (their time constant cannot be below two steps).
    The step's displacement of the points by that velocity is taken back too.

    Args:
        model: the model with the sole pins.
        sites: (P,) the pinned points' site ids (`CharacterModel.pin_site_ids`).
    """

    def __init__(self, model: mujoco.MjModel, sites: np.ndarray) -> None:
        self.model = model
        self.sites = [int(s) for s in sites]
        n = len(self.sites)
        self.jac3 = np.zeros((3, model.nv))
        self.jac = np.zeros((2 * n, model.nv))  # the pinned points' rows first
        self.minv_jt = np.zeros((2 * n, model.nv))
        self.dv = np.zeros(model.nv)

    def apply(self, data: mujoco.MjData, pinned: list[bool]) -> None:
        model, jac3 = self.model, self.jac3
        r = 0
        for k, on in enumerate(pinned):
            if on:
                mujoco.mj_jacSite(model, data, jac3, None, self.sites[k])
                self.jac[r:r + 2] = jac3[:2]
                r += 2
        if not r:
            return
        jac, minv_jt = self.jac[:r], self.minv_jt[:r]
        mujoco.mj_solveM(model, data, minv_jt, jac)  # rows: (M^-1 J^T)^T
        a = jac @ minv_jt.T
        # The diagonal as a view: its sum is the trace (the same additions `trace` makes).
        diag = a.reshape(-1)[::r + 1]
        diag += 1e-9 * float(diag.sum()) + 1e-12
        mujoco.mju_cholFactor(a, 0.0)
        lam = jac @ data.qvel
        mujoco.mju_cholSolve(lam, a, lam)
        dv = self.dv
        np.dot(lam, minv_jt, out=dv)
        data.qvel[:] -= dv
        # The step moved the point by its speed times the step: move it back.
        mujoco.mj_integratePos(model, data.qpos, dv, -float(model.opt.timestep))


class BranchCheck:
    """Limbs on the wrong branch put back onto the IK's (see the module docstring).

    Args:
        model, data: the model and its data.
        solver: an IK solver on the model's marker sites.
        stops: the hard stops (their hinges are the ones checked; the IK pose is clipped to
            their ranges).
        targets_m, visible: (T, M, 3) the filled per-frame targets [m] and (T, M) which pull.
        qpos0: the initial pose the shadow IK starts from.
        every: check every this many frames [-] (>= 1).
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, solver: IKSolver,
                 stops: HardStops, targets_m: np.ndarray, visible: np.ndarray,
                 qpos0: np.ndarray, every: int = BRANCH_CHECK_FRAMES) -> None:
        self.model, self.data, self.solver, self.stops = model, data, solver, stops
        self.targets_m, self.visible = targets_m, visible
        self.q_ref = np.array(qpos0[:solver.model.nq], dtype=float)
        self.every = max(1, int(every))
        self.snaps = 0  # checks that moved a hinge
        self.snapped = 0  # hinges moved

    def _error_m(self, site_xpos: np.ndarray, t: int) -> float:
        vis = self.visible[t]
        if not vis.any():
            return 0.0
        d = site_xpos[self.solver.site_ids][vis] - self.targets_m[t][vis]
        return float(np.sqrt(np.einsum("ij,ij->i", d, d)).mean())

    def check(self, t: int) -> None:
        """Before frame t's steps: the shadow IK's step, and the snap where due."""
        if t % self.every:
            return
        solver, q, stops = self.solver, self.q_ref, self.stops
        for _ in range(BRANCH_IK_ITERATIONS):
            solver.iterate(q, self.targets_m[t], self.visible[t])
            q[stops.qpos_adr] = np.clip(q[stops.qpos_adr], stops.lo, stops.hi)
        model, data = self.model, self.data
        off = np.abs(data.qpos[stops.qpos_adr] - q[stops.qpos_adr]) > BRANCH_RAD
        if not off.any():
            return
        sd = solver.data
        sd.qpos[:] = q
        mujoco.mj_kinematics(solver.model, sd)
        mujoco.mj_kinematics(model, data)
        if self._error_m(data.site_xpos, t) <= self._error_m(sd.site_xpos, t):
            return
        before_m = _deepest_m(model, data)
        kept = data.qpos[stops.qpos_adr[off]].copy()
        data.qpos[stops.qpos_adr[off]] = q[stops.qpos_adr[off]]
        if _deepest_m(model, data) > max(before_m, DEPTH_RETRY_M):
            # The IK's branch would put the limb into the body or the floor: not there.
            data.qpos[stops.qpos_adr[off]] = kept
            mujoco.mj_kinematics(model, data)
            mujoco.mj_collision(model, data)
            return
        data.qvel[stops.dof_adr[off]] = 0.0
        self.snaps += 1
        self.snapped += int(off.sum())


def _settle(model: mujoco.MjModel, data: mujoco.MjData, cm: CharacterModel,
            targets_m: np.ndarray, visible: np.ndarray, stops: HardStops, n_steps: int) -> None:
    """Step the data from rest `n_steps` times under one frame's targets (markers pulling
    where visible, the pins off, the feet with the sliding friction), the hard stops after
    each step; the clock is put back to where it was."""
    if n_steps <= 0:
        return
    assert cm.mocap_ids is not None and cm.eq_ids is not None
    start = data.time
    data.eq_active[cm.eq_ids] = visible
    data.mocap_pos[cm.mocap_ids] = targets_m
    data.qvel[:] = 0.0
    for _ in range(n_steps):
        mujoco.mj_step(model, data)
        stops.apply(data)
    data.time = start


def run_robot_native(cm: CharacterModel, schedule: Schedule, qpos0: np.ndarray,
                     qvel0: np.ndarray, steps: np.ndarray, friction_planted: float,
                     friction_sliding: float, ladder: Ladder, reseed: Reseed,
                     stops: HardStops, pins: PinSettings | None = None,
                     settle_s: float = SETTLE_S,
                     depth_retry_factor: int = DEPTH_RETRY_FACTOR,
                     pin_lock: bool = True, branch: IKSolver | None = None) -> Result:
    """`simulate._physics.run_native` with the pin lock and the hard stops applied after every
    step and the depth retry (module docstring).

    Args:
        cm: the robot's model with its marker targets (`add_marker_targets`) and, when
            `pins` is given, its sole pins.
        schedule: the per-frame targets, visibility and planted tags.
        qpos0, qvel0: the initial state.
        steps: (T,) steps per frame.
        friction_planted, friction_sliding: the feet's sliding friction planted / not [-].
        ladder: how frames in trouble are recovered.
        reseed: the ladder's last rung.
        stops: the joint ranges' hard stops.
        pins: when the sole pins hold (None: no pins).
        settle_s: how long the model settles at rest under frame 0's targets before
            frame 0 [s] (then it starts from the settled pose with `qvel0`).
        depth_retry_factor: a frame that drives a contact deep is stepped again this many
            times finer (module docstring); 1: never.
        pin_lock: the pinned sole points' horizontal speed is removed after every step
            (`PinLock`).
        branch: an IK solver on the marker sites for the branch check (`BranchCheck`);
            None: no check.
    """
    model = cm.model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.qvel[:] = qvel0
    stops.apply(data)
    mujoco.mj_kinematics(model, data)
    if cm.mocap_ids is None or cm.eq_ids is None:
        raise SimulateError("internal: the native form needs the marker targets in the model")
    n_markers = len(cm.mocap_ids)
    in_order = (np.array_equal(cm.mocap_ids, np.arange(n_markers))
                and np.array_equal(cm.eq_ids, np.arange(n_markers)))
    mocap_ids, eq_ids = cm.mocap_ids, cm.eq_ids
    friction = _FrictionSwitch(cm, model, friction_planted, friction_sliding)
    targets_at = frame_targets(schedule)
    _settle(model, data, cm, targets_at[0], schedule.visible[0], stops,
            round(settle_s / float(model.opt.timestep)))
    friction.set(schedule.planted[0])
    data.qvel[:] = qvel0
    stops.apply(data)
    mujoco.mj_kinematics(model, data)
    pinning = _Pins(cm, data, schedule.planted, pins) \
        if pins is not None and cm.pin_site_ids is not None and len(cm.pin_site_ids) else None
    lock = PinLock(model, cm.pin_site_ids) \
        if pin_lock and pinning is not None and cm.pin_site_ids is not None else None
    mocap_pos = data.mocap_pos
    eq_active = data.eq_active
    visible = schedule.visible
    planted = schedule.planted
    visible_changes = np.ones(len(visible), dtype=bool)
    visible_changes[1:] = np.any(visible[1:] != visible[:-1], axis=1)
    planted_changes = np.ones(len(planted), dtype=bool)
    planted_changes[1:] = np.any(planted[1:] != planted[:-1], axis=1)

    brancher = BranchCheck(model, data, branch, stops, schedule.targets_m, visible, qpos0) \
        if branch is not None else None

    def prepare(t: int) -> None:
        if brancher is not None:
            brancher.check(t)
        if visible_changes[t]:
            if in_order:
                eq_active[:n_markers] = visible[t]
            else:
                eq_active[eq_ids] = visible[t]
        if planted_changes[t]:
            friction.set(planted[t])
        if pinning is not None:
            pinning.update(t)

    def steps_of(t: int, n_sub: int) -> None:
        if n_sub == 1:
            if in_order:
                mocap_pos[:n_markers] = targets_at[t]
            else:
                mocap_pos[mocap_ids] = targets_at[t]
            mujoco.mj_step(model, data)
            if lock is not None and pinning is not None and pinning.n_pinned:
                lock.apply(data, pinning.pinned)
            stops.apply(data)
            return
        for x in schedule.sample(t, n_sub):
            mocap_pos[mocap_ids] = x
            mujoco.mj_step(model, data)
            if lock is not None and pinning is not None and pinning.n_pinned:
                lock.apply(data, pinning.pinned)
            stops.apply(data)

    retry = DepthRetry(model, data, depth_retry_factor) if depth_retry_factor > 1 else None

    def frame_step(t: int, n_sub: int) -> None:
        if retry is None:
            steps_of(t, n_sub)
        else:
            retry.step(steps_of, t, n_sub)

    lasts: list[list[list[float]]] = [[] for _ in range(ladder.rollback_frames + 1)]

    def checkpoint(t: int) -> None:
        if pinning is not None:
            lasts[t % len(lasts)] = pinning.last

    def rewind(t: int) -> None:
        friction.set(planted[t])
        if pinning is not None:
            pinning.rewind(lasts[t % len(lasts)])

    reseeder = _reseeder(model, data, schedule, reseed,
                         pinning.release_all if pinning is not None else None)

    def reseed_in_range(t: int, qpos: np.ndarray) -> bool:
        if not reseeder(t, qpos):
            return False
        stops.apply(data)
        mujoco.mj_kinematics(model, data)
        return True

    hooks = Hooks(frame_step, prepare, checkpoint, rewind, reseed_in_range)
    result = run_frames(model, data, schedule.period_s, steps, ladder, hooks)
    if retry is not None:
        log.info("robot: %d retries %dx / %dx finer for a deep contact over %d frames",
                 retry.retries, depth_retry_factor, depth_retry_factor**2, len(steps))
    if brancher is not None:
        log.info("robot: %d hinges put back onto the IK's branch at %d of %d checks",
                 brancher.snapped, brancher.snaps, len(steps) // brancher.every)
    if cm.nq_character and cm.nq_character < model.nq:
        # The pins' sliders come after the robot in qpos.
        result = Result(np.ascontiguousarray(result.qpos[:, :cm.nq_character]),
                        result.recovered, result.steps_per_frame)
    return result
