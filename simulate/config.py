"""`SimulateConfig`: the `[simulate]` section, every tuned parameter with its unit."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from mocap.errors import ConfigError

__all__ = ["METHODS", "PHYSICS_FORMS", "SimulateConfig"]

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
        inertia_floor: every ball joint's rest inertia about its lightest axis is lifted, by
            armature on the joint, to at least this fraction of its heaviest axis' [-]. A
            hand's twist about its forearm has ~3% of its bending inertia; on a 0.5x
            character that mode spun up to 300 rad/s (HDM05 bd, frame 5043).
        contact_time_constant_s: floor contact stiffness (soles and body), solref time
            constant [s]; MuJoCo clamps it to >= 2 physics steps, so the default 2 ms makes
            the contacts as stiff as each step allows: 16.7 ms at one step per 120 Hz frame,
            8.3 ms on landing frames (`landing_substeps`), 2.1 ms on a frame the ladder steps
            8x finer
            (`retry_depth_m`). A character twice as tall lands twice as fast and sinks
            speed x time constant: the finer steps its landings take are what keep its soles
            out of the floor (with 10 ms, 2x characters' soles sank 8.6-10.4 mm on CMU 01_01,
            85_02 and HDM05 mm, against at most 6 mm with 2 ms).
        contact_damping_ratio: foot-floor contact damping ratio [-].
        contact_impedance: solimp (d_min, d_max, width_m) of the foot-floor contacts
            [-, -, m]. Where targets ask a foot into the floor, the contact and the marker
            springs pull against each other and MuJoCo weighs each by d / (1 - d): at 0.999
            against the markers' 0.95 the floor wins ~50 to 1 per constraint, enough against
            the dozens of marker springs of a whole leg (at MuJoCo's default 0.95 the giant's
            feet sank 20 mm into the floor where its targets asked 30).
        sole_fit_percentile: where the foot's contact box is put below its landmarks [%]. On
            each frame a sole edge stands on the floor, the data say how far below the
            landmarks the edge is; the edge goes at this percentile of those distances (50 =
            the median; lower = less deep below the landmarks, so the targets hold the foot
            above the floor on fewer planted frames, and the floor contact pushes it up on
            more of them). See `simulate._contacts.fit_soles`.
        friction_planted: foot-floor friction coefficient while the foot is tagged planted [-]
            (MuJoCo's friction, beside the pins: frictionless planted feet slid ~30% more).
        friction_sliding: foot-floor friction coefficient otherwise [-].
        body_contacts: every segment without a foot contact box meets the floor with its
            capsule (hands, knees, hips and back in rolls, kneeling and handstands), with the
            feet's contact softness.
        friction_body: those capsules' friction coefficient against the floor [-].
        pin_time_constant_s: static friction of planted feet, as the solref time constant of
            the sole pins [s] (MuJoCo clamps it to >= 2 physics steps); None = no pins
            (MuJoCo's friction alone, which lets a planted foot creep with its targets). A
            pin holds a sole point (heel or ball) of a planted foot horizontally where it
            came to rest on the floor, for the rest of the contact (native form only; see
            `simulate._physics._Pins`).
        pin_damping_ratio: damping ratio of the pins [-] (their anchors are still: 1 is
            critical damping without lag).
        pin_impedance: solimp (d_min, d_max, width_m) of the pins [-, -, m]: as hard as the
            contacts, for the same reason.
        pin_touch_height_m: a sole point of a planted foot is pinned once it is lower than
            this above the floor [m] ...
        pin_touch_speed_m_per_s: ... and slower than this horizontally [m/s] (a point that
            lands sliding is pinned where it stops, not where it first touched) ...
        pin_release_height_m: ... and released when it rises above this or the tag ends [m].
        pin_tag_margin_s: the pins count a foot as planted this long before and after its
            planted tags too [s]: a sole touches down before the contact detector says so and
            lifts after, and slid there while it was near the floor. Only while the targets
            hold the point still (`pin_still_speed_m_per_s`).
        pin_still_speed_m_per_s: a sole point the targets move horizontally slower than this
            is still for `pin_tag_margin_s` [m/s], for a leg of `REFERENCE_LEG_M` (0.9 m);
            it scales with the character's leg (`simulate._model.size_scale`), as the
            speeds of a motion retargeted onto it do.
        pin_toe_tips: pin the tip of the toes' sole too, where a toe segment has a contact
            box (a foot pushing off pivots there, past its ball).
        landing_substeps: physics steps per step on landing frames (native form): where a
            foot's sole, placed by the targets, comes down faster than
            `landing_speed_m_per_s` and will be within `landing_height_m` of the floor two
            frames on, that frame, the one before and the two after are stepped this many
            times finer, so that the contact, whose stiffness MuJoCo limits to 2 steps,
            stops the foot within a few mm (a giant's feet land at up to 3 m/s, 25 mm per
            frame; at one step per frame they sank 20 mm); 1 = never.
        landing_height_m: see `landing_substeps` [m].
        landing_speed_m_per_s: see `landing_substeps` [m/s] (the synthetic walk's feet,
            which meet the floor at ~0.3 m/s, need none).
        floor_clamp: drive the physics with targets that keep each foot's fitted sole out of
            the floor: where the targets put the sole below it, the foot's landmarks rise by
            that depth and the leg's by a share falling linearly to 0 at the hip. Otherwise
            the contact and the dozens of marker springs of the leg pull against each
            other, and where the targets dive 30-70 mm into the floor (a toon's short legs
            at take-off, a giant's toe-off) the foot sinks 10-20 mm for a frame or two.
            The metrics compare with the targets as given; the IK baseline runs on those.
        planted_snap_m: with `floor_clamp`, where a foot is tagged planted and the targets
            hold its sole above the floor by less than this [m] (for a leg of 0.9 m; scaled
            with the character's leg), the foot's targets are lowered onto the floor (the
            leg's by a share), as they are raised where they put it below; 0 = never.
        planted_sole_max_m: the output's planted tags (`motion.npz` `planted`, the
            metrics) are the contact tags (input or detected) where the targets put the
            foot's lowest sole part (heel, ball or toes, of its fitted contact boxes) within
            this of the floor [m] (for a leg of 0.9 m; scaled with the character's leg): a
            subject rolling on the floor lies still on the side or the top of a foot, its
            markers low and slow (a contact), its sole 20-140 mm up (numediart 03_rolling,
            ~13% of its contact frames). The physics keeps the contact tags (the planted
            friction, the pins, the snap): the foot rests on the floor with whatever face
            meets it. 0 = keep every tag (`planted_roll_max_rad` too).
        planted_roll_max_rad: ... and where its sole (the ankle segment's contact box)
            faces down and is rolled (turned about the foot's long axis) less than this
            [rad]: on its side or its top a foot does not stand on its sole. Pitch is free:
            on its toes or its heel it does (HDM05 mm, pitched 60-75 deg).
        floor_lift: lift, frame by frame, the targets of a foot or a hand the floor cannot hold
            up (native form): where the deepest contact of a foot's boxes (or of a hand's
            and forearm's capsules) is more than `floor_lift_allow_m` into the floor after a
            frame, the targets of its landmarks (the leg's, the arm's by a share falling to
            0 at the hip or shoulder) rise by that excess for the next frame, added up over
            the frames it lasts, and the lift shrinks with the time constant
            `floor_lift_decay_s` once the limb is no deeper. Its markers pull it into the
            floor where the targets do (a 2x character's heel in CMU 85_02's flips sank 35 mm
            against the contact's pushing with `floor_clamp` alone); this takes the floor's
            side. Beside the depth retries (`retry_depth_m`) it cut their count on CMU 01_01
            onto 2x from 85 to 30 and the sole depth's p95 from 4.0 to 3.5 mm.
        floor_lift_allow_m: see `floor_lift` [m].
        floor_lift_decay_s: see `floor_lift` [s].
        floor_lift_max_m: the largest lift [m], for a leg of 0.9 m (scaled with the leg).
        swing_clearance_m: with `floor_clamp`, where a foot is not tagged planted and the
            targets sweep its soles (the bottom corners of its contact boxes) along the floor
            faster than `swing_speed_m_per_s`, its targets rise so that the lowest corner
            clears the floor by this [m] (all of it from twice that speed, smoothly from
            that speed): a swinging foot skimming the floor, or one that lands or takes off
            sliding, is in the air, not skating on it. For a leg of 0.9 m; half of it is a
            fixed margin over the floor, half scales with the leg (6 mm at 0.5x, 12 mm at
            2x); 0 = never.
        swing_speed_m_per_s: see `swing_clearance_m` [m/s], for a leg of 0.9 m (scaled with
            the character's leg).
        settle_s: before the first frame (native form), the first pose (an IK fit) settles
            this long onto the first frame's targets, from rest and with the recovery
            ladder's stronger joint damping, so the springs, servos, gravity and floor start
            in balance [s]; 0 = start from the fit.
        planted_speed_m_per_s: a foot marker slower than this counts as still where the soles
            are fitted to the data (`sole_fit_percentile`) [m/s].
        joint_limits: apply the skeleton's joint ranges (off by default, as in the paper).
        gravity: simulate gravity (9.81 m/s^2 down).
        max_retries: the recovery ladder's first rung retries a frame in trouble with the step
            halved up to this many times; its window rungs step 2^max_retries finer
            (`simulate._ladder`).
        retry_depth_m: a frame after which a contact (a sole, or a capsule of the body) is
            deeper into the floor than this [m] is stepped again 2, 4, ... 2^max_retries times
            finer, with the frame before it, until no frame stepped again ends deeper
            (native form; the contact's stiffness follows the step,
            `contact_time_constant_s`): a landing the contact did not stop in time. Listed in
            `recovered_frames` (method "substeps", diverged false) when a finer step kept it
            out; 0 = never.
        recovery_rollback_s: how far back the ladder's window rungs restart [s] (an
            instability that grew over several frames is stepped over from before it grew).
        recovery_damping_factor: joint damping multiplier of the ladder's damping rung [-].
        ik_iterations: Gauss-Newton iterations per frame in `method = "ik"` (warm-started).
        ik_damping: Levenberg damping of those iterations [m^2 per unit step^2].
        initial_ik_iterations: iterations fitting the first frames, which the physics starts
            from.
        max_joint_speed_rad_per_s: robots (a character from the user's own MJCF): the report
            counts frames where a joint turns faster than this [rad/s].
        rest_keyframe: robots: the model's keyframe the rest-pose servos pull toward; None
            for `qpos0`.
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
    inertia_floor: float = 0.2
    body_contacts: bool = True
    friction_body: float = 1.0
    contact_time_constant_s: float = 0.002
    contact_damping_ratio: float = 1.0
    contact_impedance: tuple[float, float, float] = (0.99, 0.999, 0.001)
    sole_fit_percentile: float = 25.0
    friction_planted: float = 1.0
    friction_sliding: float = 1.0
    pin_time_constant_s: float | None = 0.01
    pin_damping_ratio: float = 1.0
    pin_impedance: tuple[float, float, float] = (0.99, 0.999, 0.001)
    pin_touch_height_m: float = 0.005
    pin_touch_speed_m_per_s: float = 0.1
    pin_release_height_m: float = 0.01
    pin_tag_margin_s: float = 0.1
    pin_still_speed_m_per_s: float = 1.2
    pin_toe_tips: bool = True
    landing_substeps: int = 2
    landing_height_m: float = 0.005
    landing_speed_m_per_s: float = 0.3
    floor_clamp: bool = True
    planted_snap_m: float = 0.02
    planted_sole_max_m: float = 0.02
    planted_roll_max_rad: float = math.radians(60.0)
    floor_lift: bool = True
    floor_lift_allow_m: float = 0.003
    floor_lift_decay_s: float = 0.03
    floor_lift_max_m: float = 0.15
    swing_clearance_m: float = 0.008
    swing_speed_m_per_s: float = 0.25
    settle_s: float = 0.1
    planted_speed_m_per_s: float = 0.3
    joint_limits: bool = False
    gravity: bool = True
    max_retries: int = 3
    retry_depth_m: float = 0.006
    recovery_rollback_s: float = 0.1
    recovery_damping_factor: float = 10.0
    ik_iterations: int = 2
    ik_damping: float = 1e-4
    initial_ik_iterations: int = 40
    max_joint_speed_rad_per_s: float = 3.0 * math.pi
    rest_keyframe: str | None = None

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"[simulate] method must be one of {list(METHODS)}; "
                              f"got {self.method!r}")
        if self.physics_form not in PHYSICS_FORMS:
            raise ConfigError(f"[simulate] physics_form must be one of {list(PHYSICS_FORMS)}; "
                              f"got {self.physics_form!r}")
        if self.steps_per_frame is not None and self.timestep_s is not None:
            raise ConfigError("[simulate] set steps_per_frame or timestep_s, not both")
        for name in ("marker_impedance", "contact_impedance", "pin_impedance"):
            value = getattr(self, name)
            try:
                value = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                raise ConfigError(f"[simulate] {name} must be (d_min, d_max, width_m); "
                                  f"got {value!r}") from None
            if len(value) != 3:
                raise ConfigError(f"[simulate] {name} must be (d_min, d_max, width_m); "
                                  f"got {value!r}")
            d_min, d_max, width = value
            if not (0.0 < d_min < 1.0 and 0.0 < d_max < 1.0 and width > 0.0):
                raise ConfigError(f"[simulate] {name} needs 0 < d_min, d_max < 1 and "
                                  f"width_m > 0; got {value!r}")
            object.__setattr__(self, name, value)
        positive = ("servo_damping_ratio", "marker_time_constant_s", "marker_damping_ratio",
                    "contact_time_constant_s", "contact_damping_ratio",
                    "planted_speed_m_per_s", "planted_roll_max_rad",
                    "pin_damping_ratio", "pin_touch_height_m", "pin_touch_speed_m_per_s",
                    "pin_release_height_m", "landing_height_m", "landing_speed_m_per_s",
                    "recovery_rollback_s", "recovery_damping_factor",
                    "pin_still_speed_m_per_s", "max_joint_speed_rad_per_s",
                    "floor_lift_allow_m", "floor_lift_decay_s", "floor_lift_max_m",
                    "swing_speed_m_per_s")
        non_negative = ("servo_frequency_hz", "settle_s", "retry_depth_m", "swing_clearance_m",
                        "pin_tag_margin_s", "planted_snap_m", "planted_sole_max_m",
                        "body_damping_per_s", "friction_planted", "inertia_floor",
                        "friction_body",
                        "friction_sliding", "ik_damping")
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in positive and not (isinstance(v, int | float) and math.isfinite(v)
                                           and v > 0):
                raise ConfigError(f"[simulate] {f.name} must be > 0; got {v!r}")
            if f.name in non_negative and not (isinstance(v, int | float) and math.isfinite(v)
                                               and v >= 0):
                raise ConfigError(f"[simulate] {f.name} must be >= 0; got {v!r}")
        if self.rest_keyframe is not None and not (isinstance(self.rest_keyframe, str)
                                                   and self.rest_keyframe):
            raise ConfigError(f"[simulate] rest_keyframe must be a keyframe name or unset; got "
                              f"{self.rest_keyframe!r}")
        if self.marker_lead_s is not None and not (math.isfinite(self.marker_lead_s)
                                                   and self.marker_lead_s >= 0):
            raise ConfigError(f"[simulate] marker_lead_s must be >= 0 or None; got "
                              f"{self.marker_lead_s!r}")
        if self.pin_time_constant_s is not None and not (
                isinstance(self.pin_time_constant_s, int | float)
                and math.isfinite(self.pin_time_constant_s) and self.pin_time_constant_s > 0):
            raise ConfigError("[simulate] pin_time_constant_s must be > 0 or None (no pins); "
                              f"got {self.pin_time_constant_s!r}")
        if self.pin_release_height_m < self.pin_touch_height_m:
            raise ConfigError(f"[simulate] pin_release_height_m ({self.pin_release_height_m}) "
                              f"must be >= pin_touch_height_m ({self.pin_touch_height_m})")
        if not (isinstance(self.sole_fit_percentile, int | float)
                and 0.0 <= self.sole_fit_percentile <= 100.0):
            raise ConfigError("[simulate] sole_fit_percentile must be in [0, 100]; got "
                              f"{self.sole_fit_percentile!r}")
        if self.timestep_s is not None and not self.timestep_s > 0:
            raise ConfigError(f"[simulate] timestep_s must be > 0; got {self.timestep_s!r}")
        if self.total_mass_kg is not None and not self.total_mass_kg > 0:
            raise ConfigError(f"[simulate] total_mass_kg must be > 0; got {self.total_mass_kg!r}")
        for name, lo in (("steps_per_frame", 1), ("max_retries", 0),
                         ("ik_iterations", 1), ("landing_substeps", 1),
                         ("initial_ik_iterations", 1)):
            v = getattr(self, name)
            if v is None and name == "steps_per_frame":
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise ConfigError(f"[simulate] {name} must be an integer >= {lo}; got {v!r}")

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
