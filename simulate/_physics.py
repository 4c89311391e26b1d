"""The physical mapping, frame by frame, in two forms.

Native (`form = "native"`): a mocap body per marker follows the target; a soft `connect`
equality ties it to the landmark's site (the marker spring, MuJoCo's solref/solimp); joint
stiffness and damping toward `qpos_spring` (the rest pose) are the PD servos; MuJoCo contacts
give the ground. Everything runs inside `mj_step`, so one step per 120 Hz frame suffices.

Explicit (`form = "explicit"`, Zordan & Van Der Horst 2003): every substep the marker springs
(stiffness and damping against the target's velocity) and the servo torques toward the rest
pose are computed in numpy and applied through `xfrc_applied` and `qfrc_applied`; MuJoCo
integrates, resolves the soft foot contacts and applies the servos' joint damping implicitly
(explicit damping of the lumbar/thorax counter-twist, a mode with the lumbar's small inertia,
diverges at 0.5 ms steps).

Both step from the previous frame's state towards frame t's targets and record the state after
the steps as frame t. The frame loop and its checks are `simulate._ladder`'s: a frame in
trouble is recovered (finer steps, a window stepped finer from before it, stronger damping,
or re-seeded from IK at rest) and only a frame no rung can map raises `SimulateError`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.errors import SimulateError
from mocap.skeleton import JointType
from mocap.units import quat_to_axis_angle
from simulate._ik import IKSolver
from simulate._ladder import MAX_SPEED, Hooks, Ladder, Result, run_frames
from simulate._model import CharacterModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Schedule:
    """Per-frame inputs of the mapping.

    Attributes:
        targets_m: (T, M, 3) marker targets [m], occluded samples filled with the last
            (or next) seen value so they can be interpolated.
        visible: (T, M) bool, markers that pull in each frame (seen and weight > 0).
        planted: (T, 2) bool, left / right foot planted.
        period_s: frame period [s].
        lead_s: how far ahead of the frame the targets are sampled [s], at one step per frame.
        step_lag: 1 when the lead grows as the step shrinks (the native form's springs lag by
            v (2 tau zeta^2 - h)), 0 otherwise.
    """

    targets_m: np.ndarray
    visible: np.ndarray
    planted: np.ndarray
    period_s: float
    lead_s: float
    step_lag: float = 0.0

    @property
    def n_frames(self) -> int:
        return int(self.targets_m.shape[0])

    def sample(self, frame: int, n_sub: int) -> np.ndarray:
        """(n_sub, M, 3) targets at the end of each of `n_sub` equal substeps from frame - 1
        to frame, shifted by the lead, linearly interpolated between frames."""
        # The native spring's lag is v (2 tau zeta^2 - h): a finer step h lags more.
        lead = self.lead_s + self.step_lag * self.period_s * (1.0 - 1.0 / n_sub)
        steps = (frame - 1.0 + np.arange(1, n_sub + 1) / n_sub) + lead / self.period_s
        steps = np.clip(steps, 0.0, self.n_frames - 1.0)
        lo = np.floor(steps).astype(int)
        hi = np.minimum(lo + 1, self.n_frames - 1)
        frac = (steps - lo)[:, None, None]
        return (1.0 - frac) * self.targets_m[lo] + frac * self.targets_m[hi]


def _changes(tags: np.ndarray) -> np.ndarray:
    """(T,) bool: frame t's row differs from frame t - 1's (frame 0 always counts)."""
    out = np.ones(tags.shape[0], dtype=bool)
    out[1:] = np.any(tags[1:] != tags[:-1], axis=1)
    return out


class _FrictionSwitch:
    """Sets the foot boxes' sliding friction from the planted tags."""

    def __init__(self, cm: CharacterModel, model: mujoco.MjModel, planted_mu: float,
                 sliding_mu: float) -> None:
        self.geoms = cm.foot_geom_ids
        self.model = model
        self.mu = (sliding_mu, planted_mu)

    def set(self, planted: np.ndarray) -> None:
        for side in (0, 1):
            self.model.geom_friction[self.geoms[side], 0] = self.mu[int(bool(planted[side]))]


@dataclass(frozen=True)
class LiftSettings:
    """How the floor lifts the targets of a limb that sinks into it (see `SimulateConfig`).

    Attributes:
        groups: per limb, (geom ids that meet the floor, (M,) how much each landmark's
            target moves with the limb's lift [-]).
        allow_m: a limb's deepest contact may go this far into the floor before its targets
            are lifted [m] ...
        gain: ... by this share of the excess per frame (added up over the frames) [-] ...
        decay: ... and the lift shrinks by this factor per frame while the limb is not that
            deep [-].
        max_m: the largest lift [m].
    """

    groups: tuple[tuple[np.ndarray, np.ndarray], ...]
    allow_m: float
    gain: float
    decay: float
    max_m: float


# A lift below this is none [m].
_LIFT_ZERO_M = 1e-4


class _FloorContacts:
    """How deep the body is in the floor at the end of a frame, and the floor's lift of the
    targets of a limb it cannot hold up (with `LiftSettings`).

    `measure()` runs MuJoCo's kinematics and collision on the state a frame ended in (the
    contacts `mj_step` leaves are those of its last step's start) and returns the deepest
    contact [m] (~8 us). The lift: a limb whose markers pull it into the floor harder than the
    contact pushes back (a giant's heel in a flip's landing, a hand the targets put below the
    floor) has its targets lifted, frame by frame, by what its deepest contact sank beyond
    `LiftSettings.allow_m`, added up; the lift fades once the limb is out of the floor.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData,
                 settings: LiftSettings | None) -> None:
        self.model, self.data = model, data
        self.settings = settings
        groups = settings.groups if settings is not None else ()
        group_of = np.full(model.ngeom, -1, dtype=int)
        for k, (geoms, _) in enumerate(groups):
            group_of[geoms] = k
        self.group_of_list: list[int] = group_of.tolist()
        self.weights = np.stack([w for _, w in groups]) if groups else np.zeros((0, 0))
        self.offset = np.zeros(len(groups))
        self.lift: np.ndarray | None = None  # (M,) z lift of the targets, None = none
        self.deepest = 0.0
        self.dist = np.zeros(0)
        # The first pose (an IK fit) may leave a limb in the floor: its lift starts there.
        self.measure()
        self.update()

    def measure(self) -> float:
        """The deepest contact into the floor of the present state [m] (0 when none)."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = int(d.ncon)
        self.dist = d.contact.dist[:n] if n else np.zeros(0)
        self.deepest = -float(self.dist.min()) if n else 0.0
        return self.deepest

    def update(self) -> None:
        """Set the lift for the next frame from the last `measure()`."""
        s = self.settings
        if s is None or not len(self.offset):
            return
        if self.lift is None and self.deepest <= s.allow_m:
            return
        # A handful of contacts and limbs: plain Python on scalars is quicker than numpy here.
        depth = [0.0] * len(self.offset)
        n = len(self.dist)
        if n:
            group_of = self.group_of_list
            for (g1, g2), dist in zip(self.data.contact.geom[:n].tolist(), self.dist.tolist(),
                                      strict=True):
                k = max(group_of[g1], group_of[g2])
                if k >= 0 and -dist > depth[k]:
                    depth[k] = -dist
        offset = self.offset.tolist()
        for k, d in enumerate(depth):
            excess = d - s.allow_m
            offset[k] = (min(offset[k] + s.gain * excess, s.max_m) if excess > 0.0
                         else offset[k] * s.decay)
            if offset[k] < _LIFT_ZERO_M:
                offset[k] = 0.0
        self.offset = np.array(offset)
        self.lift = self.offset @ self.weights if any(offset) else None

    def state(self) -> np.ndarray:
        return self.offset.copy()

    def restore(self, offset: np.ndarray) -> None:
        self.offset = offset.copy()
        self.lift = self.offset @ self.weights if self.offset.any() else None


@dataclass(frozen=True)
class PinSettings:
    """When the sole pins hold (see `SimulateConfig`).

    Attributes:
        floor_height_m: the floor [m].
        touch_height_m: a sole point of a planted foot lower than this above the floor ...
        touch_speed_m_per_s: ... and slower than this horizontally is pinned where it is ...
        release_height_m: ... until it rises above this or the foot's tag ends [m].
        period_s: the frame period [s].
        tag_margin_frames: a sole point counts as tagged up to this many frames before and
            after its foot's planted tags too, on the frames where `still` says the targets
            hold it still (a sole touches down before the detector says so and lifts after).
        still: (T, P) bool per pin, the targets hold its point still; None = never.
    """

    floor_height_m: float
    touch_height_m: float
    touch_speed_m_per_s: float
    release_height_m: float
    period_s: float
    tag_margin_frames: int = 0
    still: np.ndarray | None = None


def _dilated(tags: np.ndarray, margin: int) -> np.ndarray:
    """(T, K) bool tags, each run widened by `margin` frames on both sides."""
    out = np.array(tags, dtype=bool)
    for k in range(1, margin + 1):
        out[k:] |= tags[:-k]
        out[:-k] |= tags[k:]
    return out


class _Pins:
    """Static friction: the heel and ball points of a planted foot's sole, held horizontally
    where they came to rest on the floor.

    Each pin (see `simulate._model.add_foot_pins`) joins a sole point to a slider that hangs
    from a mocap anchor on a vertical slide joint: the anchor sits at the touchdown spot, the
    slider follows the point up and down, so the pin resists sliding only and leaves the
    height to the floor contact. A point is pinned once its foot is tagged planted and it is
    on the floor and slow; it holds for the rest of the contact and lets go when it lifts or
    the tag ends. The frame loop reads the last step's kinematics (one step old, so no extra
    `mj_kinematics` per frame).
    """

    def __init__(self, cm: CharacterModel, data: mujoco.MjData, planted: np.ndarray,
                 settings: PinSettings) -> None:
        if (cm.pin_site_ids is None or cm.pin_side is None or cm.pin_mocap_ids is None
                or cm.pin_eq_ids is None or cm.pin_slider_qpos is None
                or cm.pin_slider_dof is None):
            raise SimulateError("internal: the model has no sole pins")
        self.data = data
        self.sites = cm.pin_site_ids
        self.mocap = cm.pin_mocap_ids.tolist()
        self.eqs = cm.pin_eq_ids.tolist()
        self.side = cm.pin_side.tolist()
        self.slider_qpos = cm.pin_slider_qpos.tolist()
        self.slider_dof = cm.pin_slider_dof.tolist()
        tags = planted[:, cm.pin_side]  # (T, P)
        if settings.tag_margin_frames and settings.still is not None:
            near = _dilated(planted, settings.tag_margin_frames)[:, cm.pin_side]
            tags = tags | (near & settings.still)
        self.tag_lists: list[list[bool]] = tags.tolist()
        self.any_tag: list[bool] = [bool(v) for v in np.any(tags, axis=1).tolist()]
        n = len(self.sites)
        self.pinned = [False] * n
        self.n_pinned = 0
        self.anchor: list[list[float]] = [[0.0, 0.0, 0.0] for _ in range(n)]
        self.last: list[list[float]] = data.site_xpos[self.sites].tolist()
        self.max_step_sq = (settings.touch_speed_m_per_s * settings.period_s) ** 2
        self.touch_z = settings.floor_height_m + settings.touch_height_m
        self.release_z = settings.floor_height_m + settings.release_height_m

    def update(self, t: int) -> None:
        """Pin, hold or release each point for frame t (before its steps)."""
        # A handful of points: plain Python on scalars is several times faster here than
        # numpy on tiny arrays, and this runs every frame.
        d = self.data
        x: list[list[float]] = d.site_xpos[self.sites].tolist()
        last, self.last = self.last, x
        if not (self.any_tag[t] or self.n_pinned):
            return
        tagged = self.tag_lists[t]
        pinned = self.pinned
        changed = []
        for k in range(len(x)):
            z = x[k][2]
            if pinned[k]:
                if not tagged[k] or z > self.release_z:
                    pinned[k] = False
                    changed.append(k)
            elif tagged[k] and z < self.touch_z:
                dx, dy = x[k][0] - last[k][0], x[k][1] - last[k][1]
                if dx * dx + dy * dy < self.max_step_sq:
                    self._pin(k, x)
                    changed.append(k)
        if changed:
            self.n_pinned = sum(pinned)
            for k in changed:
                d.eq_active[self.eqs[k]] = pinned[k]

    def rewind(self, last: list[list[float]]) -> None:
        """Read the pins back from the data (their equalities' activation and anchors are in
        MuJoCo's state) after a restore; `last` is what `last` was then."""
        d = self.data
        self.pinned = [bool(d.eq_active[e]) for e in self.eqs]
        self.n_pinned = sum(self.pinned)
        self.anchor = [d.mocap_pos[m].tolist() for m in self.mocap]
        self.last = last

    def release_all(self) -> None:
        """Let go of every pin (a re-seeded pose starts its contacts afresh)."""
        for k, e in enumerate(self.eqs):
            self.pinned[k] = False
            self.data.eq_active[e] = False
        self.n_pinned = 0
        self.last = self.data.site_xpos[self.sites].tolist()

    def _pin(self, k: int, x: list[list[float]]) -> None:
        d = self.data
        anchor = list(x[k])
        # A point pinned while another of its foot holds is anchored where the rigid foot
        # puts it relative to that one's anchor: anchors that disagree with the foot's shape
        # would set two nearly hard constraints against each other.
        for j in range(len(x)):
            if j != k and self.pinned[j] and self.side[j] == self.side[k]:
                anchor[0] += self.anchor[j][0] - x[j][0]
                anchor[1] += self.anchor[j][1] - x[j][1]
                break
        self.pinned[k] = True
        self.anchor[k] = anchor
        d.mocap_pos[self.mocap[k]] = anchor
        # The slider starts at the point, at rest.
        d.qpos[self.slider_qpos[k]] = 0.0
        d.qvel[self.slider_dof[k]] = 0.0


@dataclass(frozen=True)
class Reseed:
    """How the ladder's last rung re-seeds a frame: `iterations` IK iterations of `solver`
    onto the frame's targets, from the last good frame's pose."""

    solver: IKSolver
    iterations: int


def _reseeder(model: mujoco.MjModel, data: mujoco.MjData, schedule: Schedule,
              reseed: Reseed, release: Callable[[], None] | None = None
              ) -> Callable[[int, np.ndarray], bool]:
    """The ladder's `reseed(t, qpos)`: frame t's IK pose at rest (pins released)."""
    def run(t: int, qpos: np.ndarray) -> bool:
        q = np.array(qpos)
        for _ in range(reseed.iterations):
            reseed.solver.iterate(q, schedule.targets_m[t], schedule.visible[t])
        if not np.isfinite(q).all():
            return False
        data.qpos[:] = q
        data.qvel[:] = 0.0
        data.qacc_warmstart[:] = 0.0
        mujoco.mj_kinematics(model, data)
        if release is not None:
            release()
        return True
    return run


# The settling steps are this many times finer than the mapping's.
_SETTLE_FINER = 2


def _settle(model: mujoco.MjModel, data: mujoco.MjData, n_steps: int, damping_factor: float
            ) -> None:
    """Step the data `n_steps` times from rest with every joint's damping `damping_factor`
    times stronger (the free root's as it is), the targets as they are set, then restore the
    damping and the time. The first pose is an IK fit: the marker springs, the servos, gravity
    and the floor do not balance there, and starting from it the body lurched in its first
    frames (a sole 12 mm into the floor at frame 1 of CMU 85_02 onto a 0.5x character)."""
    damping = np.array(model.dof_damping)
    joints = np.ones(model.nv, dtype=bool)
    for j in range(model.njnt):
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            joints[model.jnt_dofadr[j]:model.jnt_dofadr[j] + 6] = False
    model.dof_damping[joints] = damping[joints] * damping_factor
    data.qvel[:] = 0.0
    kind = mujoco.mjtState.mjSTATE_INTEGRATION
    before = np.empty(mujoco.mj_stateSize(model, kind))
    mujoco.mj_getState(model, data, before, kind)
    warnings = int(data.warning.number.sum())
    step = model.opt.timestep
    # Finer than the mapping's step: the fit may start a limb in the floor.
    model.opt.timestep = step / _SETTLE_FINER
    try:
        for _ in range(n_steps * _SETTLE_FINER):
            mujoco.mj_step(model, data)
    finally:
        model.dof_damping[:] = damping
        model.opt.timestep = step
    if (int(data.warning.number.sum()) != warnings or not np.isfinite(data.qpos).all()
            or not float(np.abs(data.qvel).max(initial=0.0)) < MAX_SPEED):
        # It did not settle (MuJoCo reset it): start from the fit as it was.
        log.debug("the first pose did not settle; the mapping starts from the fit")
        mujoco.mj_setState(model, data, before, kind)
    data.time = 0.0
    data.qacc_warmstart[:] = 0.0


def run_native(cm: CharacterModel, schedule: Schedule, qpos0: np.ndarray, qvel0: np.ndarray,
               steps: np.ndarray, friction_planted: float, friction_sliding: float,
               ladder: Ladder, reseed: Reseed, pins: PinSettings | None = None,
               lift: LiftSettings | None = None, settle_steps: int = 0) -> Result:
    """The MuJoCo-native mapping (mocap bodies + soft connect equalities + qpos_spring),
    with the sole pins of `cm` (`add_foot_pins`) when `pins` is given and the floor's lift of
    sinking limbs when `lift` is; frames in trouble are recovered by `ladder` (its last rung
    re-seeds by `reseed`). The first pose settles for `settle_steps` steps onto the first
    frame's targets first (`_settle`)."""
    model = cm.model
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.qvel[:] = qvel0
    mujoco.mj_kinematics(model, data)
    if cm.mocap_ids is None or cm.eq_ids is None:
        raise SimulateError("internal: the native form needs the marker targets in the model")
    n_markers = len(cm.mocap_ids)
    # The markers' mocap bodies and equalities come first (in landmark order) when the
    # model was built by `add_marker_targets`: slices then replace fancy indexing.
    in_order = (np.array_equal(cm.mocap_ids, np.arange(n_markers))
                and np.array_equal(cm.eq_ids, np.arange(n_markers)))
    mocap_ids, eq_ids = cm.mocap_ids, cm.eq_ids
    pinning = _Pins(cm, data, schedule.planted, pins) \
        if pins is not None and cm.pin_site_ids is not None and len(cm.pin_site_ids) else None
    friction = _FrictionSwitch(cm, model, friction_planted, friction_sliding)
    lift = lift if lift is not None and lift.groups else None
    # The floor's depth at each frame's end, for the lift and the ladder's depth retries.
    floor = _FloorContacts(model, data, lift) \
        if lift is not None or np.isfinite(ladder.max_depth_m) else None
    lifting = floor if lift is not None else None
    # Frames of one step take their targets from one array precomputed for the whole trial.
    frame_targets = np.stack([schedule.sample(t, 1)[0] for t in range(schedule.n_frames)])
    mocap_pos = data.mocap_pos
    eq_active = data.eq_active
    visible = schedule.visible
    planted = schedule.planted

    # MuJoCo keeps equality activation in the state (restored on a retry) and friction in the
    # model, so both are set only on the frames where they change.
    visible_changes = _changes(visible)
    planted_changes = _changes(planted)

    def prepare(t: int) -> None:
        if visible_changes[t]:
            if in_order:
                eq_active[:n_markers] = visible[t]
            else:
                eq_active[eq_ids] = visible[t]
        if planted_changes[t]:
            friction.set(planted[t])
        if pinning is not None:
            pinning.update(t)
        if lifting is not None:
            lifting.update()

    def frame_step(t: int, n_sub: int) -> None:
        up = lifting.lift if lifting is not None else None
        if n_sub == 1 and up is None:
            if in_order:
                mocap_pos[:n_markers] = frame_targets[t]
            else:
                mocap_pos[mocap_ids] = frame_targets[t]
            mujoco.mj_step(model, data)
            return
        for x in (frame_targets[t:t + 1] if n_sub == 1 else schedule.sample(t, n_sub)):
            if in_order:
                mocap_pos[:n_markers] = x
                if up is not None:
                    mocap_pos[:n_markers, 2] += up
            else:
                mocap_pos[mocap_ids] = x
                if up is not None:
                    mocap_pos[mocap_ids, 2] += up
            mujoco.mj_step(model, data)

    # The ladder's rollbacks: friction lives in the model, the pins' bookkeeping in Python.
    lasts: list[list[list[float]]] = [[] for _ in range(ladder.rollback_frames + 1)]
    lifts: list[np.ndarray] = [np.zeros(0) for _ in range(ladder.rollback_frames + 1)]

    def checkpoint(t: int) -> None:
        if pinning is not None:
            lasts[t % len(lasts)] = pinning.last
        if lifting is not None:
            lifts[t % len(lifts)] = lifting.state()

    def rewind(t: int) -> None:
        friction.set(planted[t])
        if pinning is not None:
            pinning.rewind(lasts[t % len(lasts)])
        if lifting is not None:
            lifting.restore(lifts[t % len(lifts)])

    hooks = Hooks(frame_step, prepare, checkpoint, rewind,
                  _reseeder(model, data, schedule, reseed,
                            pinning.release_all if pinning is not None else None),
                  floor.measure if floor is not None else None)
    if settle_steps:
        if in_order:
            eq_active[:n_markers] = visible[0]
        else:
            eq_active[eq_ids] = visible[0]
        mocap_pos[mocap_ids] = frame_targets[0]
        _settle(model, data, settle_steps, ladder.damping_factor)
        data.qvel[:] = qvel0
        if floor is not None:
            floor.measure()
        if lifting is not None:
            lifting.update()
    result = run_frames(model, data, schedule.period_s, steps, ladder, hooks)
    if cm.nq_character and cm.nq_character < model.nq:
        # The pins' sliders come after the character in qpos.
        result = Result(np.ascontiguousarray(result.qpos[:, :cm.nq_character]),
                        result.recovered, result.steps_per_frame)
    return result


def run_explicit(cm: CharacterModel, schedule: Schedule, qpos0: np.ndarray, qvel0: np.ndarray,
                 steps: np.ndarray, friction_planted: float, friction_sliding: float,
                 ladder: Ladder, reseed: Reseed, marker_weights: np.ndarray,
                 marker_time_constant_s: float, marker_damping_ratio: float) -> Result:
    """The paper's form: springs, servo torques and damping computed in numpy each substep.

    Marker spring i pulls its landmark with force m_i (w0^2 e + 2 zeta w0 e_dot), where e is the
    target minus the landmark, e_dot its rate, w0 = 1 / (marker_time_constant_s zeta) (the
    stiffness and damping MuJoCo's solref (time constant, zeta) gives the native form), m_i the
    landmark's effective mass at rest (1 / mean diag(J M^-1 J^T)) times its normalised weight,
    shared among the markers on the same segment. The servo torque is -k log(q) - d omega per
    joint with the native form's inertia-scaled gains.
    """
    model = cm.model
    # This model has no marker equalities (numpy pulls the landmarks) and MuJoCo's own joint
    # springs are off (numpy computes the servo torques). The joint damping stays with MuJoCo,
    # which integrates it implicitly (see above), and so do the welds of unobserved segments.
    if cm.eq_ids is not None:
        raise SimulateError("internal: the explicit form must not carry marker equalities")
    model.jnt_stiffness[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[:] = qpos0
    data.qvel[:] = qvel0
    friction = _FrictionSwitch(cm, model, friction_planted, friction_sliding)

    sites = cm.site_ids
    site_body = model.site_bodyid[sites]
    site_root = model.body_rootid[site_body]
    mass_per_marker = _effective_masses(model, data, sites, qpos0)
    counts = np.bincount(site_body, minlength=model.nbody)[site_body]
    w = np.asarray(marker_weights, dtype=float)
    w = w / max(w.max(initial=0.0), 1e-12)
    w0 = 1.0 / (marker_time_constant_s * marker_damping_ratio)
    k_spring = (mass_per_marker * w / counts) * w0 * w0  # [N/m]
    b_spring = (mass_per_marker * w / counts) * 2.0 * marker_damping_ratio * w0  # [N s/m]

    ball = [(cm.qpos_adr[j], cm.dof_adr[j], cm.servo_stiffness[j])
            for j, s in enumerate(cm.character.segments) if s.joint is JointType.BALL]
    ball_qadr = np.array([a for a, _, _ in ball], dtype=int)
    ball_dadr = np.array([d for _, d, _ in ball], dtype=int)
    ball_k = np.array([k for _, _, k in ball])
    ball_q_idx = (ball_qadr[:, None] + np.arange(4)).ravel()
    ball_d_idx = (ball_dadr[:, None] + np.arange(3)).ravel()
    hinge = [(cm.qpos_adr[j], cm.dof_adr[j], cm.servo_stiffness[j])
             for j, s in enumerate(cm.character.segments) if s.joint is JointType.HINGE]
    hinge_qadr = np.array([a for a, _, _ in hinge], dtype=int)
    hinge_dadr = np.array([d for _, d, _ in hinge], dtype=int)
    hinge_k = np.array([k for _, _, k in hinge])
    visible = schedule.visible
    xfrc = data.xfrc_applied
    qfrc = data.qfrc_applied

    planted_changes = _changes(schedule.planted)

    def prepare(t: int) -> None:
        if planted_changes[t]:
            friction.set(schedule.planted[t])

    def frame_step(t: int, n_sub: int) -> None:
        dt = schedule.period_s / n_sub
        goals = schedule.sample(t, n_sub)
        prev = schedule.sample(t - 1, n_sub)[-1] if t > 0 else goals[0]
        on = visible[t][:, None]
        for s in range(n_sub):
            mujoco.mj_step1(model, data)
            x = data.site_xpos[sites]
            omega = data.cvel[site_body, :3]
            v = data.cvel[site_body, 3:] + np.cross(omega, x - data.subtree_com[site_root])
            goal_v = (goals[s] - (goals[s - 1] if s > 0 else prev)) / dt
            force = np.where(on, k_spring[:, None] * (goals[s] - x)
                             + b_spring[:, None] * (goal_v - v), 0.0)
            xfrc[:] = 0.0
            np.add.at(xfrc[:, :3], site_body, force)
            np.add.at(xfrc[:, 3:], site_body, np.cross(x - data.xipos[site_body], force))
            qfrc[:] = 0.0
            if ball_q_idx.size:
                rotvec = quat_to_axis_angle(data.qpos[ball_q_idx].reshape(-1, 4))
                qfrc[ball_d_idx] = -(ball_k[:, None] * rotvec).ravel()
            if hinge_qadr.size:
                qfrc[hinge_dadr] = -hinge_k * data.qpos[hinge_qadr]
            mujoco.mj_step2(model, data)

    def rewind(t: int) -> None:
        friction.set(schedule.planted[t])

    hooks = Hooks(frame_step, prepare, lambda t: None, rewind,
                  _reseeder(model, data, schedule, reseed))
    return run_frames(model, data, schedule.period_s, steps, ladder, hooks)


def _effective_masses(model: mujoco.MjModel, data: mujoco.MjData, sites: np.ndarray,
                      qpos: np.ndarray) -> np.ndarray:
    """(M,) effective mass [kg] of each landmark point: 1 / mean diag(J M^-1 J^T)."""
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    jac = np.zeros((3, model.nv))
    out = np.empty(len(sites))
    minv_jt = np.zeros((3, model.nv))  # rows: M^-1 J^T columns
    for i, sid in enumerate(sites):
        mujoco.mj_jacSite(model, data, jac, None, int(sid))
        mujoco.mj_solveM(model, data, minv_jt, jac)
        out[i] = 1.0 / max(float(np.trace(jac @ minv_jt.T)) / 3.0, 1e-9)
    return out


def run_ik(cm: CharacterModel, schedule: Schedule, qpos0: np.ndarray, solver: IKSolver,
           iterations: int) -> Result:
    """`method = "ik"`: warm-started Gauss-Newton iterations per frame (no physics)."""
    n_frames = schedule.n_frames
    qpos = np.empty((n_frames, cm.model.nq))
    q = qpos0.copy()
    for t in range(n_frames):
        x = schedule.targets_m[t]
        for _ in range(iterations):
            solver.iterate(q, x, schedule.visible[t])
        qpos[t] = q
    return Result(qpos, [], 0)
