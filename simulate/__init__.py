"""simulate: the character's motion by physical simulation (Zordan & Van Der Horst 2003).

Per data frame, marker springs pull the character's landmarks towards the marker targets,
weak PD servos pull every joint towards the rest pose, and the feet meet a floor at the height
estimated from the planted foot markers, with friction that resists sliding while a foot is
tagged planted. The body's inertia filters marker noise instead of passing it on, and with no
joint limits a straight leg in the data is straight in the output. `method = "ik"` runs
per-frame IK on the same character for comparison; both are measured by the same metrics.

    output, report = simulate.run(simulate.SimulateInputs(character, targets),
                                  simulate.SimulateConfig())

Choices, with what they were measured on (tests/synthetic_scenes.py walk, 1 mm noise, and
bench/simulate.py; ../shared/MEASUREMENTS.md for the formulations):

- Form: MuJoCo-native by default (a mocap body per marker, a soft `connect` equality to its
  site, joint springs toward `qpos_spring`, MuJoCo contacts, one step per 120 Hz frame). The
  paper's explicit forces (numpy springs and servo torques, 8 substeps) run ~20x slower and
  fit worse (3.7 vs 1.7 mm), because their stiffness is limited by the explicit step.
- Marker springs: time constant 25 ms (3 steps) and damping ratio 0.5. MuJoCo damps the
  landmark's absolute velocity, so a moving landmark trails its target by v (2 tau zeta^2 - h);
  the targets are read that far ahead (`marker_lead_s`), which removes the lag. At 17 ms
  (2 steps) the spring is nearly dead-beat and passes the noise on like IK does; at 25 ms the
  landmarks' jerk is ~9x lower than IK's and planted feet skate ~3x less, at 1.7 mm mean
  marker error (1.0 mm from the noise-free truth).
- Servo rest pose: the skeleton's own rest pose (the T-pose for the template), as in the
  paper, at 3 Hz (stiffness (2 pi 3)^2 I, I the joint's smallest rest inertia). The T-pose is
  an odd rest for the arms, but 3 Hz is weak next to the marker springs: on the walk (arms
  hanging 75 deg below it) it moves the landmarks 0.4 mm from the truth (1.03 vs 0.66 mm at
  0 Hz; 2.1 mm at 10 Hz), while it cuts the segment-orientation error that the markers leave
  undetermined (the head/neck split, twists) from 7.7 deg at 0 Hz to 2.2 deg.
- Segments with no landmark on or below them (the template's toes) are welded to their
  parent at the rest pose: nothing says how they move, and a weak servo lets them flap (into
  the floor at take-off).
- Ground: a box sole per foot segment against a plane at the estimated floor, friction 1,
  contact time constant clamped by MuJoCo to 2 steps. The contacts are nearly hard (solimp
  0.99/0.999 [-]) next to the marker springs (0.9/0.95): MuJoCo weighs conflicting soft
  constraints by d / (1 - d), and at its default the dozens of marker springs of a leg held
  a giant's foot 20 mm into the floor. (Friction 0.05 off the planted tags let a sole that
  touched down before its tag, or lifted after it, slide: on CMU 01_01 onto five
  characters the sole-corner skate fell from 0.50-0.56x IK's to 0.32-0.42x at friction 1.)
- The whole body meets the floor (`body_contacts`): every segment without a contact box
  collides with it by its capsule (hands, knees, hips, back), with the soles' softness. On
  CMU 85_02 (flips, rolls) the deepest capsule went from 50-217 mm into the floor to 5-24 mm
  (0.5x-2x); the toon's long arms are retargeted up to 0.6 m below the floor in its
  handstands, which the floor holds at the price of marker error.
- Soles fitted to the data (`simulate._contacts.fit_soles`): the template's foot capsule,
  scaled with the character, does not sit where the sole under the captured markers is (on
  CMU 01_01 the actor's box stood 5-12 mm in the floor, tilted 4 deg). The box of each foot
  is placed from its own landmarks on the frames it stands on the floor: a heel edge below
  the heel marker and a ball edge below the toe marker, each at the 25th percentile
  (`sole_fit_percentile` [%]) of the depths that put it on the floor, so the floor, the
  contact geometry and the targets agree.
- Floor clamp (`floor_clamp`): the physics follows targets lifted wherever they would put a
  fitted sole below the floor (foot landmarks by the depth, the leg's by a share falling to
  0 at the hip); the metrics compare with the targets as given, IK runs on those.
- Static friction (`pin_time_constant_s` [s], clamped by MuJoCo to 2 steps; `pin_*`): a
  planted foot's heel and ball points, and the tip of its toes' box (`pin_toe_tips`: a foot
  pushing off pivots there), are pinned horizontally where they came to rest on the floor
  (slower than 0.1 m/s, lower than 5 mm) for the rest of the contact, released when they
  rise 10 mm or the tag ends. Each pin is a soft `connect` from the point to a light slider
  on a vertical slide joint under a mocap anchor: it resists sliding only, never the
  contact. MuJoCo's friction alone let planted feet creep with their targets (a stance whose
  targets drift 60 mm moved the feet 60 mm; pinned, 10 mm). The pins count a foot as tagged
  0.1 s before and after its tags too (`pin_tag_margin_s`) on the frames where its targets
  hold the point still (slower than `pin_still_speed_m_per_s`, 1.2 m/s for a 0.9 m leg,
  scaled with the leg): the retarget's tags start after touchdown and end before lift-off.
- Planted snap (`planted_snap_m`): where a foot is tagged planted and its targets hold the
  sole up to 20 mm (for a 0.9 m leg, scaled) above the floor, the physics follows them
  lowered onto it, as the floor clamp raises them where they are below (on CMU 01_01 onto
  2x and 1.8x characters the planted float p95 fell from 9.3 and 7.9 mm to 2.9 and 2.7).
- Planted soles (`planted_sole_max_m`, `planted_roll_max_rad`): the output's planted tags
  are the contact tags where the targets hold the sole within 20 mm (scaled) of the floor,
  facing down and rolled under 60 deg; a subject rolling on the floor lies still on the side
  or top of a foot (numediart 03_rolling: float p95 24-109 mm -> 1.8-4.4). The physics runs
  on the contact tags either way.
- Light bodies (`inertia_floor`): a leaf ball joint's inertia about its lightest axis is
  lifted by armature to 0.2x its heaviest (a hand's twist is 3% of its bending inertia; on
  HDM05 bd onto a 0.5x character it spun up to 300 rad/s at frame 5043). Lifting every
  joint's also lowered marker error, but deepened the toon's landings (6 -> 18 mm on CMU
  01_01). Welded (unobserved) joints carry their parent's largest inertia as armature and
  an implicit damping of armature / step, so a toe whose box meets the floor does not spin
  against its weld (speed jumps of 5 -> 45 rad/s on the actor's landings in HDM05 mm).
- Sizes: `simulate._model.size_scale` is the character's leg over a 1.75 m adult's 0.9 m;
  the thresholds on speeds and heights that a motion retargeted onto the character scales
  (`pin_still_speed_m_per_s`, `planted_snap_m`) follow it. Time constants do not: MuJoCo's
  soft constraints are set per unit of effective mass, so they hold at every size.
- Landings (`landing_substeps` [-]): frames where a sole comes down faster than 0.3 m/s
  onto the floor are stepped 4x finer, so the contact stops a giant's 3 m/s landing within
  a few mm instead of 20.
- Skate is measured where a foot slides: at the sole's heel and ball points while they are
  planted on the floor (the ankle and toe joints, `joint_skate_mm_per_frame`, also count a
  foot rolling over its heel or ball, ~2 mm/frame on those frames in either method).
- Stability (`simulate._ladder`): after every frame, MuJoCo's warnings (it resets the
  simulation silently on NaN/huge values), finite positions, a speed bound and a speed jump
  are checked. A frame in trouble is recovered from the last good state: the frame stepped
  2-8x finer, then the 0.1 s before it and the frame stepped 8x finer, then that with 10x
  joint damping, then the frame's IK pose at rest. The report lists each recovered frame and
  its rung; only a frame none can map raises `SimulateError` (naming the frame, the character
  and what each rung met). On HDM05 bd onto a 0.5x
  character, where the stage gave up at frame 5043 (a light hand spinning up), the window
  rung maps it without the inertia floor (with it, nothing is in trouble). The state kept for a
  rollback is the one `mj_getState` per frame a single retry needed already. MuJoCo's
  warnings go to the log while the stage runs instead of MUJOCO_LOG.TXT.
"""

from typing import TYPE_CHECKING

from mocap._lazy import lazy_getattr
from simulate._headline import headline
from simulate.config import SimulateConfig

if TYPE_CHECKING:
    from simulate.stage import SimulateInputs, SimulateOutput, SimulateReport, Status, run

# The stage's code (mujoco) loads on the first use of one of these names, so reading the
# config, the version or the headline (`marionette status`, a cached run) imports none of it.
_LAZY = dict.fromkeys(("SimulateInputs", "SimulateOutput", "SimulateReport", "Status", "run"),
                      "simulate.stage")


__getattr__ = lazy_getattr(__name__, _LAZY)


# Bumped by hand whenever the stage's results change.
STAGE_VERSION = 5

__all__ = [
    "STAGE_VERSION",
    "SimulateConfig",
    "SimulateInputs",
    "SimulateOutput",
    "SimulateReport",
    "Status",
    "headline",
    "run",
]
