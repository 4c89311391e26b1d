"""The frame loop of the physical mapping and its recovery ladder: no divergence ends a run.

Every frame is checked after its steps, at the price of a few numpy reductions:

- hard trouble: MuJoCo warned (it resets the simulation silently on NaN or huge values), a
  position is not finite, or a generalised speed exceeds `MAX_SPEED`;
- soft trouble (a sign of a step too coarse, checked only once there is motion): the largest
  generalised speed jumps from one frame to the next beyond `JUMP_FACTOR` x the last one
  plus `JUMP_MIN`; or, with a `Hooks.depth` and `Ladder.max_depth_m`, a contact went deeper
  into the floor than that (a landing the contact, whose stiffness MuJoCo limits to 2 steps,
  did not stop in time: only the `substeps` rung is tried for it, with the frame before, and
  the shallowest of the tries stands when none keeps the contact within the depth; a frame
  whose other trouble a rung settled is checked for depth too).

The state at the start of each frame (after its per-frame settings) is kept in a ring of the
last `rollback_frames + 1` frames (one `mj_getState` per frame, as a single retry needs
anyway), so a frame in trouble is recovered from the last good state by, in order:

1. `substeps`: the frame again, stepped 2, 4, ... 2^max_retries times finer. Soft trouble
   that the 2x step shows too is motion, not instability: the first result stands and the
   frame counts as good. After hard trouble the finer frame must also stay below half of
   `MAX_SPEED` (a segment that spun up over several frames is not mended by stepping the
   last of them finer).
2. `smaller_step`: back to the start of the frame `rollback_frames` earlier (never before the
   frame after the last recovery) and every frame from there stepped 2^max_retries times
   finer: an instability that grew over several frames is stepped over from before it grew.
3. `damping`: the same, with every joint's damping `damping_factor` times stronger while
   the window runs.
4. `ik_reseed`: the frame's pose by IK from the last good frame's, at rest (zero velocity).

The run fails (`SimulateError`) only when the last rung cannot map the frame either; the
error names the frame, the character and what each rung met. A recovered frame is reported
with its rung (`Recovered`); no rollback reaches behind it afterwards. Everything is
deterministic: a run recovers the same frames the same way every time.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.errors import SimulateError

log = logging.getLogger(__name__)

__all__ = ["JUMP_FACTOR", "JUMP_MIN", "MAX_SPEED", "RUNGS", "Hooks", "Ladder", "Recovered",
           "Result", "run_frames"]

# A generalised velocity beyond this [rad/s or m/s] is a divergence even if MuJoCo has not
# flagged it yet (a limb of a person turns at most a few tens of rad/s).
MAX_SPEED = 200.0
# Soft trouble: the largest generalised speed grows beyond JUMP_FACTOR x the last frame's
# plus JUMP_MIN [rad/s or m/s] within one frame.
JUMP_FACTOR = 1.5
JUMP_MIN = 10.0
# After hard trouble a finer frame passes the `substeps` rung only below this share of
# MAX_SPEED: at 211 rad/s on a 0.5x character's hand (HDM05 bd, frame 5044) the 2x step came
# out at 126 rad/s, still spinning, and the frames around it 5.2 mm off their targets.
_SETTLED_SPEED_FRACTION = 0.5

RUNGS = ("substeps", "smaller_step", "damping", "ik_reseed")

# Everything mj_step reads or changes: time, qpos, qvel, act, warm start, applied forces,
# equality activation and mocap poses (one C call to save, one to restore).
_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


@dataclass(frozen=True)
class Recovered:
    """A frame the ladder recovered.

    Attributes:
        frame: the frame in trouble.
        method: the rung that mapped it (one of `RUNGS`).
        from_frame: the frame whose start the rung went back to (`frame` itself for
            `substeps` and `ik_reseed`).
        trouble: what the checks found on the frame as first stepped.
        diverged: the trouble was hard (MuJoCo warned, a non-finite value, a speed beyond
            `MAX_SPEED`); False for a speed jump a finer step removed.
    """

    frame: int
    method: str
    from_frame: int
    trouble: str
    diverged: bool = True

    def to_dict(self) -> dict[str, int | str | bool]:
        return {"frame": self.frame, "method": self.method, "from_frame": self.from_frame,
                "trouble": self.trouble, "diverged": self.diverged}


@dataclass
class Result:
    qpos: np.ndarray  # (T, nq)
    recovered: list[Recovered]
    steps_per_frame: int


@dataclass(frozen=True)
class Ladder:
    """How frames in trouble are recovered (see the module docstring).

    Attributes:
        max_retries: the `substeps` rung steps 2^1 .. 2^max_retries times finer; the
            window rungs step 2^max_retries times finer (at least 2x).
        max_depth_m: a frame after which a contact is deeper into the floor than this [m]
            is soft trouble (with a `Hooks.depth`); inf = never.
        rollback_frames: how many frames the window rungs go back.
        damping_factor: joint damping multiplier of the `damping` rung [-].
        character: the character's name, for the error.
    """

    max_retries: int = 3
    rollback_frames: int = 12
    damping_factor: float = 10.0
    character: str = ""
    max_depth_m: float = float("inf")


@dataclass(frozen=True)
class Hooks:
    """What the frame loop calls of the form it runs.

    Attributes:
        frame_step: frame_step(t, n_sub) steps frame t in n_sub equal steps.
        prepare: prepare(t) sets what changes per frame but not per step (which markers pull,
            foot friction, pins); called once per frame, before its state is kept.
        checkpoint: checkpoint(t) keeps the Python-side state of frame t (after prepare).
        rewind: rewind(t) restores it, after the MuJoCo state of frame t was restored.
        reseed: reseed(t, qpos) puts the data at frame t's IK pose, solved from `qpos`, with
            zero velocity; False when it cannot (no finite pose).
        depth: depth() the deepest contact into the floor of the last step [m], or None.
    """

    frame_step: Callable[[int, int], None]
    prepare: Callable[[int], None]
    checkpoint: Callable[[int], None]
    rewind: Callable[[int], None]
    reseed: Callable[[int, np.ndarray], bool]
    depth: Callable[[], float] | None = None


def _hard_trouble(data: mujoco.MjData, warnings_before: int) -> tuple[str | None, float]:
    """(what is wrong or None, the largest generalised speed)."""
    speed = float(np.abs(data.qvel).max(initial=0.0))
    if int(data.warning.number.sum()) != warnings_before:
        return "MuJoCo warned (instability)", speed
    if not speed < MAX_SPEED:  # NaN fails too
        return f"a speed of {speed:.0f} (> {MAX_SPEED:.0f}) rad/s or m/s", speed
    if not np.isfinite(data.qpos).all():
        return "non-finite positions", speed
    return None, speed


def _jumped(speed: float, last_speed: float) -> bool:
    return speed > JUMP_FACTOR * last_speed + JUMP_MIN


def run_frames(model: mujoco.MjModel, data: mujoco.MjData, period_s: float, steps: np.ndarray,
               ladder: Ladder, hooks: Hooks) -> Result:
    """Step every frame, recovering those in trouble (see the module docstring).

    Args:
        model, data: the model and its data at the first frame's start.
        period_s: the frame period [s].
        steps: (T,) physics steps for each frame (the step is the frame period / steps).
        ladder: the recovery settings.
        hooks: the form's callbacks.

    Raises:
        SimulateError: a frame no rung could map.
    """
    n_frames = int(steps.shape[0])
    qpos = np.empty((n_frames, model.nq))
    speeds = np.zeros(n_frames)
    ring_n = ladder.rollback_frames + 1
    ring = np.empty((ring_n, mujoco.mj_stateSize(model, _STATE)))
    recovered: list[Recovered] = []
    frame_step, prepare, checkpoint = hooks.frame_step, hooks.prepare, hooks.checkpoint
    current = 0
    last_speed = float(np.abs(data.qvel).max(initial=0.0))
    warnings = int(data.warning.number.sum())
    first_rollback = 0  # no window reaches behind a recovered frame
    depth, max_depth = hooks.depth, ladder.max_depth_m
    for t in range(n_frames):
        n_sub = int(steps[t])
        if n_sub != current:
            model.opt.timestep = period_s / n_sub
            current = n_sub
        prepare(t)
        mujoco.mj_getState(model, data, ring[t % ring_n], _STATE)
        checkpoint(t)
        frame_step(t, n_sub)
        # The cheap checks, inline: every frame pays them.
        speed = float(np.abs(data.qvel).max(initial=0.0))
        if (int(data.warning.number.sum()) != warnings or not speed < MAX_SPEED
                or speed > JUMP_FACTOR * last_speed + JUMP_MIN
                or not np.isfinite(data.qpos).all()
                or (depth is not None and depth() > max_depth)):
            # A frame a finer step recovered may be stepped again finer still.
            depth_first = first_rollback - 1 if (
                recovered and recovered[-1].frame == first_rollback - 1
                and recovered[-1].method == "substeps") else first_rollback
            rec = _Recovery(model, data, period_s, steps, ladder, hooks, ring, qpos, speeds,
                            first_rollback, warnings, depth_first)
            outcome = rec.recover(t, last_speed)
            if (depth is not None and (outcome is None or outcome.method == "substeps")
                    and depth() > max_depth):
                outcome = rec.shallower(t, last_speed) or outcome
            if outcome is not None:
                recovered.append(outcome)
                first_rollback = t + 1
                log.info("frame %d (%s) recovered by %s", t, outcome.trouble, outcome.method)
            speed = float(np.abs(data.qvel).max(initial=0.0))
            warnings = int(data.warning.number.sum())
            current = 0  # the rungs changed the step
        qpos[t] = data.qpos
        speeds[t] = last_speed = speed
    return Result(qpos, recovered, int(steps.min(initial=1)))


class _Recovery:
    """One frame's way down the ladder (the slow path: nothing here runs on a good frame)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, period_s: float,
                 steps: np.ndarray, ladder: Ladder, hooks: Hooks, ring: np.ndarray,
                 qpos: np.ndarray, speeds: np.ndarray, first_rollback: int,
                 warnings: int, depth_first: int | None = None) -> None:
        self.model, self.data = model, data
        self.period_s = period_s
        self.steps = steps
        self.ladder = ladder
        self.hooks = hooks
        self.ring = ring
        self.qpos = qpos
        self.speeds = speeds
        self.first_rollback = first_rollback
        self.depth_first = first_rollback if depth_first is None else depth_first
        self.window_depth_m = 0.0  # the deepest frame end of the last `_window` [m]
        self.warnings = warnings

    def _restore(self, t: int) -> None:
        mujoco.mj_setState(self.model, self.data, self.ring[t % len(self.ring)], _STATE)
        self.hooks.rewind(t)
        self.warnings = int(self.data.warning.number.sum())

    def _step(self, t: int, factor: int) -> tuple[str | None, float]:
        n_sub = int(self.steps[t]) * factor
        self.model.opt.timestep = self.period_s / n_sub
        self.hooks.frame_step(t, n_sub)
        if self.hooks.depth is not None:
            self.hooks.depth()
        trouble, speed = _hard_trouble(self.data, self.warnings)
        self.warnings = int(self.data.warning.number.sum())
        return trouble, speed

    def recover(self, t: int, last_speed: float) -> Recovered | None:
        """Map frame t by the first rung that works (None: its trouble was soft and the
        finer step confirmed the motion, so the first result stands)."""
        data, model = self.data, self.model
        hard, speed = _hard_trouble(data, self.warnings)
        soft = hard is None
        if soft and not _jumped(speed, last_speed) and self.hooks.depth is not None:
            return self.shallower(t, last_speed)
        trouble = hard or f"a speed jump ({last_speed:.1f} -> {speed:.1f} rad/s or m/s)"
        if np.isfinite(data.qvel).all():
            fastest = int(np.argmax(np.abs(data.qvel)))
            trouble += f" at joint {model.joint(model.dof_jntid[fastest]).name!r}"
        tried: list[str] = []
        # The frame as first stepped, kept for soft trouble that turns out to be motion.
        first = np.empty(self.ring.shape[1])
        if soft:
            mujoco.mj_getState(model, data, first, _STATE)

        # 1. substeps. A divergence that grew over the frames before (a light segment
        # spinning up) is not undone by stepping its last frame finer: after hard trouble
        # the finer frame passes only well clear of the speed bound too.
        bound = MAX_SPEED if soft else _SETTLED_SPEED_FRACTION * MAX_SPEED
        finest = 2 ** max(1, self.ladder.max_retries)
        for k in range(1, self.ladder.max_retries + 1):
            self._restore(t)
            hard, speed = self._step(t, 2**k)
            if hard is None and not _jumped(speed, last_speed) and speed < bound:
                return Recovered(t, "substeps", t, trouble, not soft)
            if hard is None and soft and k == 1:
                # The finer step jumps too: the motion is real.
                mujoco.mj_setState(model, data, first, _STATE)
                return None
            tried.append(f"{2**k}x finer: {hard or 'speed jump'}")
        rungs = [f"substeps ({'; '.join(tried) or 'none'})"]

        # 2. smaller step and 3. damping, over a window from the last good frames.
        start = max(self.first_rollback, t - self.ladder.rollback_frames, 0)
        for method in ("smaller_step", "damping"):
            why = self._window(start, t, finest, method == "damping")
            if why is None:
                return Recovered(t, method, start, trouble, not soft)
            damped = (f", damping x{self.ladder.damping_factor:g}" if method == "damping"
                      else "")
            rungs.append(f"{method} (from frame {start}, {finest}x finer{damped}: {why})")

        # 4. re-seed from IK at rest.
        self._restore(t)
        seed = self.qpos[t - 1] if t > 0 else np.array(data.qpos)
        model.opt.timestep = self.period_s / int(self.steps[t])
        if self.hooks.reseed(t, np.array(seed)):
            hard, _ = _hard_trouble(data, self.warnings)
            if hard is None:
                return Recovered(t, "ik_reseed", t, trouble, not soft)
            rungs.append(f"ik_reseed ({hard})")
        else:
            rungs.append("ik_reseed (no finite IK pose)")
        who = f"character {self.ladder.character!r}" if self.ladder.character else "the character"
        raise SimulateError(
            f"the simulation of {who} could not be mapped at frame {t} "
            f"({t * self.period_s:.3f} s): {trouble}; tried " + "; ".join(rungs)
            + ". Check the targets of that frame")

    def shallower(self, t: int, last_speed: float) -> Recovered | None:
        """The frame before t and t again, 2, 4, ... times finer, until the contacts stay
        within `max_depth_m` (then frame t counts as recovered by `substeps`, from the frame
        before); else the frames as first stepped stand. MuJoCo's contacts after a step are
        those of its start, so the depth read after frame t is the one frame t - 1 reached."""
        data, model, hooks = self.data, self.model, self.hooks
        assert hooks.depth is not None
        deepest = hooks.depth()
        trouble = (f"a contact {deepest * 1000.0:.0f} mm into the floor (> "
                   f"{self.ladder.max_depth_m * 1000.0:.0f} mm)")
        first = np.empty(self.ring.shape[1])
        mujoco.mj_getState(model, data, first, _STATE)
        start = max(self.depth_first, t - 1, 0)
        kept = self.qpos[start:t].copy()
        best_k, best = 0, deepest
        for k in range(1, self.ladder.max_retries + 1):
            why = self._window(start, t, 2**k, False, jumps_ok=True, depths=True)
            if why is not None:
                continue
            # Every frame of the window counts: frame t - 1 stepped again ends somewhere new.
            depth = max(self.window_depth_m, hooks.depth())
            if depth <= self.ladder.max_depth_m:
                return Recovered(t, "substeps", start, trouble, False)
            if depth < best:
                best_k, best = k, depth
        if best_k:
            # None keeps within the depth: the shallowest stands (stepped again, so that
            # everything the frames set is as it was then).
            self._window(start, t, 2**best_k, False, jumps_ok=True, depths=True)
            hooks.depth()
            return Recovered(t, "substeps", start,
                             f"{trouble}; {best * 1000.0:.0f} mm at best", False)
        self.qpos[start:t] = kept
        self._restore(t)
        mujoco.mj_setState(model, data, first, _STATE)
        return None

    def _window(self, start: int, t: int, factor: int, damped: bool,
                jumps_ok: bool = False, depths: bool = False) -> str | None:
        """Frames start..t again, `factor` times finer (and damped); None when every frame
        passes (then their qpos are taken), else what failed. With `jumps_ok` a speed jump
        at t passes (a foot stopped by the floor). With `depths` the depth is read after each
        frame before t too (`Hooks.depth`, as the frame loop does, so the floor's lift of the
        next frame sees it), the deepest in `window_depth_m`."""
        model, data = self.model, self.data
        damping = np.array(model.dof_damping) if damped else None
        if damping is not None:
            joints = np.ones(model.nv, dtype=bool)
            for j in range(model.njnt):
                if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
                    joints[model.jnt_dofadr[j]:model.jnt_dofadr[j] + 6] = False
            model.dof_damping[joints] = damping[joints] * self.ladder.damping_factor
        self.window_depth_m = 0.0
        try:
            qpos = np.empty((t - start + 1, model.nq))
            speeds = np.empty(t - start + 1)
            last_speed = self.speeds[start - 1] if start > 0 else 0.0
            self._restore(start)
            for u in range(start, t + 1):
                if u > start:
                    # The ring keeps the first run's states: no rollback reaches behind a
                    # recovered frame, and the next rung starts from `start` again.
                    self.hooks.prepare(u)
                hard, speed = self._step(u, factor)
                if hard is not None:
                    return f"frame {u}: {hard}"
                if u == t and not jumps_ok and _jumped(speed, last_speed):
                    return f"frame {u}: speed jump"
                qpos[u - start] = data.qpos
                speeds[u - start] = last_speed = speed
                if depths and u < t and self.hooks.depth is not None:
                    self.window_depth_m = max(self.window_depth_m, self.hooks.depth())
        finally:
            if damping is not None:
                model.dof_damping[:] = damping
        self.qpos[start:t] = qpos[:-1]
        self.speeds[start:t] = speeds[:-1]
        return None
