"""`SimulateConfig`: the `[simulate]` section, every tuned parameter with its unit."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from mocap.errors import ConfigError

METHODS = ("physics", "ik")
PHYSICS_FORMS = ("native", "explicit")


@dataclass(frozen=True, kw_only=True)
class SimulateConfig:
    """How the character is mapped onto the marker targets.

    The defaults are the measured choice (../shared/MEASUREMENTS.md and `bench/simulate.py`):
    the native form at one step per 120 Hz frame.

    Attributes:
        method: "physics" (the physical mapping, default) or "ik" (per-frame IK baseline).
        physics_form: "native" (mocap bodies + soft connect equalities + joint springs inside
            MuJoCo; default, ~50x faster) or "explicit" (the paper's springs and PD torques
            computed in numpy every substep).
        steps_per_frame: physics steps per data frame; None = 8 for explicit and, for native,
            the fewest that keep marker_time_constant_s >= 2 steps (1 at 120 Hz, 2 at 60 Hz).
        timestep_s: largest physics step [s]; when set, steps_per_frame is derived as
            ceil(frame period / timestep_s) (set one of the two, not both).
        servo_frequency_hz: natural frequency of the PD servo at every joint toward the rest
            pose [Hz]; stiffness = (2 pi f)^2 I, I the joint's smallest rest inertia (Zordan
            & Hodgins 2002 scale gains by inertia). ~3 Hz regularises (keeps a knee from
            flipping backwards after a target jump) without biasing; 10 Hz biases.
        servo_damping_ratio: damping ratio of that servo [-]; damping = 2 zeta (2 pi f) I.
        marker_time_constant_s: marker spring stiffness as a time constant [s] (MuJoCo's solref
            time constant of the connect equality; the explicit form's spring frequency is its
            inverse). Keep >= 2 physics steps: MuJoCo clamps shorter ones.
        marker_damping_ratio: marker spring damping ratio [-]. Native equality damping acts on
            the landmark's absolute velocity, so 1.0 lags tens of mm at walking speed; 0.5
            tracks; <= 0.3 was unstable.
        marker_impedance: solimp (d_min, d_max, width_m) of the marker equalities [-, -, m].
        marker_lead_s: targets are sampled this far ahead of each frame [s] (the data is
            offline, so the future is known). None = cancel the native spring's steady lag:
            its damping acts on the landmark's absolute velocity, so a landmark moving at v
            trails by v (b/k - h) with b/k = 2 tau zeta^2 (MuJoCo's solref) and h the physics
            step, i.e. lead = max(0, 2 tau zeta^2 - h); 0 for the explicit form, whose springs
            damp the velocity relative to the target.
        body_damping_per_s: viscous damping of the free root, as a rate [1/s] (damping = rate x
            the root DOF's inertia); 0 leaves damping to the marker springs and servos.
        total_mass_kg: the character's mass [kg]; None = its segments' masses, or a body mass
            index of 24.5 kg/m^2 when they are missing.
        contact_time_constant_s: foot-floor contact stiffness, solref time constant [s];
            MuJoCo clamps it to >= 2 physics steps (16.7 ms at one step per 120 Hz frame).
        contact_damping_ratio: foot-floor contact damping ratio [-].
        friction_planted: foot-floor friction coefficient while the foot is tagged planted [-].
        friction_sliding: foot-floor friction coefficient otherwise [-].
        planted_heel_height_m: heel marker lift (height above its standing height) below which
            the heel counts as down [m].
        planted_toe_height_m: the same for the toe marker [m].
        planted_speed_m_per_s: foot marker speed below which it counts as still [m/s].
        planted_hysteresis_ratio: a planted foot is released only when its markers exceed the
            thresholds times this factor [-] (>= 1).
        joint_limits: apply the skeleton's joint ranges (off by default, as in the paper).
        gravity: simulate gravity (9.81 m/s^2 down).
        max_retries: how many times a diverged frame is retried with the step halved.
        ik_iterations: Gauss-Newton iterations per frame in `method = "ik"` (warm-started).
        ik_damping: Levenberg damping of those iterations [m^2 per unit step^2].
        initial_ik_iterations: iterations fitting the first frames, which the physics starts
            from.
        seed: reserved for randomness; the stage draws no random numbers (runs are
            bit-identical).
    """

    method: str = "physics"
    physics_form: str = "native"
    steps_per_frame: int | None = None
    timestep_s: float | None = None
    servo_frequency_hz: float = 3.0
    servo_damping_ratio: float = 1.0
    marker_time_constant_s: float = 0.025
    marker_damping_ratio: float = 0.5
    marker_impedance: tuple[float, float, float] = (0.9, 0.95, 0.001)
    marker_lead_s: float | None = None
    body_damping_per_s: float = 0.0
    total_mass_kg: float | None = None
    contact_time_constant_s: float = 0.01
    contact_damping_ratio: float = 1.0
    friction_planted: float = 1.0
    friction_sliding: float = 0.05
    planted_heel_height_m: float = 0.03
    planted_toe_height_m: float = 0.03
    planted_speed_m_per_s: float = 0.3
    planted_hysteresis_ratio: float = 1.5
    joint_limits: bool = False
    gravity: bool = True
    max_retries: int = 3
    ik_iterations: int = 2
    ik_damping: float = 1e-4
    initial_ik_iterations: int = 40
    seed: int = 0

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"[simulate] method must be one of {list(METHODS)}; "
                              f"got {self.method!r}")
        if self.physics_form not in PHYSICS_FORMS:
            raise ConfigError(f"[simulate] physics_form must be one of {list(PHYSICS_FORMS)}; "
                              f"got {self.physics_form!r}")
        if self.steps_per_frame is not None and self.timestep_s is not None:
            raise ConfigError("[simulate] set steps_per_frame or timestep_s, not both")
        object.__setattr__(self, "marker_impedance",
                           tuple(float(v) for v in self.marker_impedance))
        if len(self.marker_impedance) != 3:
            raise ConfigError("[simulate] marker_impedance must be (d_min, d_max, width_m); "
                              f"got {self.marker_impedance!r}")
        d_min, d_max, width = self.marker_impedance
        if not (0.0 < d_min < 1.0 and 0.0 < d_max < 1.0 and width > 0.0):
            raise ConfigError("[simulate] marker_impedance needs 0 < d_min, d_max < 1 and "
                              f"width_m > 0; got {self.marker_impedance!r}")
        positive = ("servo_damping_ratio", "marker_time_constant_s", "marker_damping_ratio",
                    "contact_time_constant_s", "contact_damping_ratio",
                    "planted_heel_height_m", "planted_toe_height_m", "planted_speed_m_per_s")
        non_negative = ("servo_frequency_hz", "body_damping_per_s", "friction_planted",
                        "friction_sliding", "ik_damping")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in positive and not (isinstance(v, int | float) and math.isfinite(v)
                                           and v > 0):
                raise ConfigError(f"[simulate] {f.name} must be > 0; got {v!r}")
            if f.name in non_negative and not (isinstance(v, int | float) and math.isfinite(v)
                                               and v >= 0):
                raise ConfigError(f"[simulate] {f.name} must be >= 0; got {v!r}")
        if self.marker_lead_s is not None and not (math.isfinite(self.marker_lead_s)
                                                   and self.marker_lead_s >= 0):
            raise ConfigError(f"[simulate] marker_lead_s must be >= 0 or None; got "
                              f"{self.marker_lead_s!r}")
        if self.timestep_s is not None and not self.timestep_s > 0:
            raise ConfigError(f"[simulate] timestep_s must be > 0; got {self.timestep_s!r}")
        if self.total_mass_kg is not None and not self.total_mass_kg > 0:
            raise ConfigError(f"[simulate] total_mass_kg must be > 0; got {self.total_mass_kg!r}")
        for name, lo in (("steps_per_frame", 1), ("max_retries", 0),
                         ("ik_iterations", 1),
                         ("initial_ik_iterations", 1)):
            v = getattr(self, name)
            if v is None and name == "steps_per_frame":
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"[simulate] {name} must be an integer >= {lo}; got {v!r}")
        if self.planted_hysteresis_ratio < 1.0:
            raise ConfigError("[simulate] planted_hysteresis_ratio must be >= 1; got "
                              f"{self.planted_hysteresis_ratio!r}")
        if not isinstance(self.seed, int):
            raise ConfigError(f"[simulate] seed must be an integer; got {self.seed!r}")

    def lead_for(self, timestep_s: float) -> float:
        """The marker lead [s] at a physics step [s] (see `marker_lead_s`)."""
        if self.marker_lead_s is not None:
            return self.marker_lead_s
        if self.physics_form == "explicit":
            return 0.0
        # MuJoCo clamps solref time constants to >= 2 steps.
        tau = max(self.marker_time_constant_s, 2.0 * timestep_s)
        return max(0.0, 2.0 * tau * self.marker_damping_ratio**2 - timestep_s)

    def steps_for(self, rate_hz: float) -> int:
        """Physics steps per frame at a frame rate [Hz]."""
        if self.timestep_s is not None:
            return max(1, math.ceil((1.0 / rate_hz) / self.timestep_s - 1e-9))
        if self.steps_per_frame is not None:
            return self.steps_per_frame
        if self.physics_form == "explicit":
            return 8
        # The fewest steps that keep the marker time constant >= 2 steps (MuJoCo's clamp).
        return max(1, math.ceil(2.0 / (rate_hz * self.marker_time_constant_s) - 1e-9))
