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
- Ground: a box sole per foot segment against a plane at the estimated floor, friction 1 when
  planted and 0.05 when sliding, contact time constant clamped by MuJoCo to 2 steps.
- Stability: MuJoCo's warnings (it resets the simulation silently on NaN/huge values) and a
  velocity bound are checked every frame; a bad frame is restored and retried with the step
  halved, up to 3 times, then `SimulateError` names the frame. MuJoCo's warnings go to the
  log while the stage runs instead of MUJOCO_LOG.TXT.
"""

from simulate._config import SimulateConfig
from simulate._stage import SimulateInputs, SimulateOutput, SimulateReport, Status, run

# Bumped by hand whenever the stage's results change.
STAGE_VERSION = 1

__all__ = [
    "STAGE_VERSION",
    "SimulateConfig",
    "SimulateInputs",
    "SimulateOutput",
    "SimulateReport",
    "Status",
    "run",
]
