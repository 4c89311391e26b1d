"""The character's MuJoCo model, built from a `mocap.Skeleton` with `mujoco.MjSpec`.

One body per segment (body name = segment name, joint name = segment name), a free root and
ball or hinge joints, a capsule per segment carrying the segment's mass, one site per landmark
(site name = marker name), a contact box under each foot segment (fitted to the trial by
`simulate._contacts.fit_soles`, or the capsule's bounding box), and a floor plane. The marker
springs of the native mapping (a mocap body per marker and a soft `connect` equality) and the
sole pins of planted feet (`add_foot_pins`) are added on top; the character's MJCF text
(`CharacterModel.mjcf_xml`) is written before that, so it holds the character and the floor
only, and the recorded qpos are the character's (the pins' sliders come after them).

MuJoCo's body order is depth-first and may differ from the skeleton's order, so every lookup
goes through names (`model.jnt_qposadr`, `model.body(name)`), never through positions.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from mocap.contacts import Foot, feet
from mocap.errors import SimulateError, SkeletonError
from mocap.mjspec import (
    compile_spec,
    geom_name,
    motion_from_qpos,
    qpos_from_motion,
    skeleton_to_mjspec,
)
from mocap.motion import Motion
from mocap.skeleton import JointType, Segment, Skeleton
from mocap.units import GRAVITY_M_PER_S2

log = logging.getLogger(__name__)

# Segment mass fractions of total body mass (de Leva 1996, male; the trunk split over
# pelvis/lumbar/thorax/clavicles and the foot over foot/toes as in `mocap.human_template`).
# Matched by keyword, first match wins, so "forearm" precedes "arm" and "upleg" precedes "leg".
_DE_LEVA_FRACTIONS: tuple[tuple[tuple[str, ...], float], ...] = (
    (("toe",), 0.0027),
    (("foot", "ankle"), 0.0110),
    (("hand", "wrist", "finger"), 0.0061),
    (("forearm", "lowerarm", "radius", "ulna"), 0.0162),
    (("upperarm", "humerus", "arm"), 0.0271),
    (("clavicle", "collar", "shoulder", "scapula"), 0.0100),
    (("thigh", "upleg", "femur"), 0.1416),
    (("shank", "shin", "calf", "tibia", "leg", "knee"), 0.0433),
    (("head", "skull"), 0.0594),
    (("neck",), 0.0100),
    (("thorax", "chest", "upperback", "torso"), 0.1396),
    (("lumbar", "abdomen", "spine", "lowerback", "back"), 0.1633),
    (("pelvis", "hip", "root"), 0.1117),
)
# Body mass index used when neither the segments nor the config give a mass: 75 kg at 1.75 m.
_DEFAULT_BMI_KG_PER_M2 = 75.0 / 1.75**2

# Geometry collision bits: foot boxes (and, with `body_contacts`, the other segments'
# capsules) collide with the floor only, not with each other.
_FOOT_CONTYPE, _FLOOR_CONAFFINITY = 1, 1

FLOOR_GEOM = "floor"
TARGET_PREFIX = "target_"


@dataclass(frozen=True)
class ModelParams:
    """Everything `build_character` needs, in SI units (filled from `SimulateConfig`).

    Attributes:
        timestep_s: physics step [s].
        servo_frequency_hz: natural frequency of the rest-pose servo at every joint [Hz].
        servo_damping_ratio: damping ratio of that servo [-].
        body_damping_per_s: viscous damping of the free root's 6 DOFs, as a rate [1/s]
            (damping = rate x the DOF's rest inertia).
        total_mass_kg: total mass, or None for the segments' own masses.
        contact_time_constant_s: foot-floor contact stiffness as MuJoCo's solref time
            constant [s].
        contact_damping_ratio: foot-floor contact damping ratio [-].
        friction_sliding: foot friction coefficient while not planted [-].
        joint_limits: apply the skeleton's joint ranges.
        gravity: simulate gravity (9.81 m/s^2 down).
        contact_impedance: solimp (d_min, d_max, width [m]) of the foot-floor contacts.
        inertia_floor: a ball joint's rest inertia about its lightest axis is lifted (by
            armature on its DOFs) to at least this fraction of its heaviest axis' [-].
        body_contacts: every segment without a contact box collides with the floor by its
            capsule.
        friction_body: the capsules' friction coefficient against the floor [-].
    """

    timestep_s: float
    servo_frequency_hz: float
    servo_damping_ratio: float
    body_damping_per_s: float
    total_mass_kg: float | None
    contact_time_constant_s: float
    contact_damping_ratio: float
    friction_sliding: float
    joint_limits: bool
    gravity: bool = True
    contact_impedance: tuple[float, float, float] = (0.99, 0.999, 0.001)
    inertia_floor: float = 0.0
    body_contacts: bool = False
    friction_body: float = 1.0


@dataclass(frozen=True)
class Sole:
    """A foot's contact box, fitted to the trial (see `simulate._contacts.fit_soles`).

    Attributes:
        segment: the segment carrying the box.
        pos_m: box centre in the segment frame [m].
        quat: box orientation in the segment frame (wxyz); its local +Z is the sole's normal
            (up when the foot stands flat), its local +X points forward.
        half_size_m: box half extents along its own axes [m]; the bottom face (-Z) is the
            sole.
    """

    segment: str
    pos_m: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    half_size_m: tuple[float, float, float]


@dataclass(frozen=True)
class Limb:
    """A knee or elbow: the joint of `middle`, between `proximal` and `distal`'s joints."""

    name: str
    proximal: str
    middle: str
    distal: str


def find_feet(character: Skeleton) -> tuple[Foot, Foot]:
    """The character's left and right feet (`mocap.contacts.feet`).

    Raises:
        SimulateError: the character has no two feet to stand on.
    """
    try:
        return feet(character)
    except SkeletonError as exc:
        raise SimulateError(f"{exc}; simulate needs two feet") from None


# The leg of a 1.75 m adult, hip joint to sole [m]: sizes are relative to it.
REFERENCE_LEG_M = 0.9


def size_scale(character: Skeleton) -> float:
    """The character's size relative to a 1.75 m adult [-]: its mean leg at rest (hip joint,
    the ankle segment's grandparent, down to the soles) over `REFERENCE_LEG_M`. Speeds of a
    motion retargeted onto it scale so."""
    feet = find_feet(character)
    joints = character.rest_positions_m()
    parents = character.parent_indices()
    legs = []
    for foot in feet:
        ankle = character.index(foot.ankle_segment)
        hip = parents[parents[ankle]] if parents[ankle] >= 0 else ankle
        legs.append(joints[max(int(hip), 0), 2] - character.sole_height_m(foot.segments))
    return max(float(np.mean(legs)), 1e-3) / REFERENCE_LEG_M


def find_limbs(character: Skeleton, feet: tuple[Foot, Foot]) -> tuple[Limb, ...]:
    """Knees (the ankle segment's parent) and elbows (the parent of each side's leaf reaching
    furthest sideways at rest, i.e. the hand in a T-pose)."""
    parents = character.parent_indices()
    names = character.segment_names
    limbs = []
    for foot in feet:
        a = character.index(foot.ankle_segment)
        knee = parents[a]
        if knee > 0 and parents[knee] >= 0:
            limbs.append(Limb(f"{foot.side}_knee", names[parents[knee]], names[knee],
                              foot.ankle_segment))
    joints = character.rest_positions_m()
    has_child = np.zeros(len(names), dtype=bool)
    has_child[parents[parents >= 0]] = True
    foot_segments = {s for f in feet for s in f.segments}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        leaves = [j for j in range(len(names))
                  if not has_child[j] and names[j] not in foot_segments and
                  sign * joints[j, 1] > 1e-6]
        if not leaves:
            continue
        hand = max(leaves, key=lambda j: sign * joints[j, 1])
        elbow = parents[hand]
        if elbow > 0 and parents[elbow] >= 0:
            limbs.append(Limb(f"{side}_elbow", names[parents[elbow]], names[elbow], names[hand]))
    return tuple(limbs)


def observed_segments(character: Skeleton) -> set[str]:
    """Segments with a landmark on them or on a descendant (their pose is seen)."""
    parents = character.parent_indices()
    seen = {character.index(lm.segment) for lm in character.landmarks}
    out: set[int] = set()
    for j in seen:
        while j >= 0 and j not in out:
            out.add(j)
            j = parents[j]
    return {character.segments[j].name for j in out}


def segment_masses_kg(character: Skeleton, total_mass_kg: float | None) -> np.ndarray:
    """(J,) segment masses [kg].

    The segments' own masses when all are given (rescaled to `total_mass_kg` if set);
    otherwise de Leva fractions matched by name, with unmatched segments given mass in
    proportion to their capsule volume, all scaled to `total_mass_kg` or, without one, to a
    body mass index of 24.5 kg/m^2 at the skeleton's standing height.
    """
    own = [s.mass_kg for s in character.segments]
    if all(m is not None for m in own):
        masses = np.array(own, dtype=float)
        if total_mass_kg is not None:
            masses *= total_mass_kg / masses.sum()
        return masses
    total = total_mass_kg if total_mass_kg is not None else (
        _DEFAULT_BMI_KG_PER_M2 * character.height_m() ** 2)
    fractions = np.full(len(character.segments), np.nan)
    volumes = np.zeros(len(character.segments))
    for j, s in enumerate(character.segments):
        ends = s.capsule_ends_m
        length = float(np.linalg.norm(ends[1] - ends[0]))
        volumes[j] = np.pi * s.radius_m**2 * length + 4.0 / 3.0 * np.pi * s.radius_m**3
        key = s.name.lower()
        for words, fraction in _DE_LEVA_FRACTIONS:
            if any(w in key for w in words):
                fractions[j] = fraction
                break
    matched = ~np.isnan(fractions)
    if matched.any():
        density = fractions[matched].sum() / volumes[matched].sum()
        fractions[~matched] = volumes[~matched] * density
    else:
        fractions = volumes
    return total * fractions / fractions.sum()


@dataclass
class CharacterModel:
    """A compiled model plus the name-based index maps the stage needs (internal, mutable)."""

    character: Skeleton
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    mjcf_xml: str
    floor_height_m: float
    feet: tuple[Foot, Foot]
    limbs: tuple[Limb, ...]
    masses_kg: np.ndarray
    body_ids: np.ndarray  # (J,) body id per skeleton segment
    qpos_adr: np.ndarray  # (J,) first qpos index of each segment's joint
    dof_adr: np.ndarray  # (J,) first dof index of each segment's joint
    site_ids: np.ndarray  # (M,) site id per landmark, skeleton.landmarks order
    foot_geom_ids: tuple[np.ndarray, np.ndarray]  # contact boxes of the left / right foot
    servo_stiffness: np.ndarray  # (J,) rest-pose servo stiffness per joint [N m/rad]
    servo_damping: np.ndarray  # (J,) servo damping per joint [N m s/rad]
    mocap_ids: np.ndarray | None = None  # (M,) mocap index per landmark's target
    eq_ids: np.ndarray | None = None  # (M,) equality id per landmark's connect
    pin_side: np.ndarray | None = None  # (P,) foot (0 left, 1 right) of each sole pin
    pin_site_ids: np.ndarray | None = None  # (P,) site of each pin on its foot
    pin_mocap_ids: np.ndarray | None = None  # (P,) mocap index of each pin's anchor
    pin_eq_ids: np.ndarray | None = None  # (P,) equality id of each pin
    pin_slider_qpos: np.ndarray | None = None  # (P,) qpos index of each pin's slider
    pin_slider_dof: np.ndarray | None = None  # (P,) dof index of each pin's slider
    nq_character: int = 0  # qpos entries of the character itself (the pins' come after)

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.character.landmark_names

    # --- qpos <-> Motion ------------------------------------------------------------------
    def qpos_from_motion(self, motion: Motion) -> np.ndarray:
        """(T, nq) generalised positions of a motion of the character."""
        return qpos_from_motion(self.character, motion, self.model, self.qpos_adr)

    def motion_from_qpos(self, qpos: np.ndarray, rate_hz: float) -> Motion:
        """The Motion of (T, nq) generalised positions."""
        return motion_from_qpos(self.character, qpos, rate_hz, self.model, self.qpos_adr)


def default_sole(segment: Segment) -> Sole:
    """The contact box of a foot segment without a fitted sole: its capsule's bounding box
    in the segment frame (the rest pose's flat sole)."""
    ends = segment.capsule_ends_m
    lo = ends.min(axis=0) - segment.radius_m
    hi = ends.max(axis=0) + segment.radius_m
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return Sole(segment.name, (float(centre[0]), float(centre[1]), float(centre[2])),
                (1.0, 0.0, 0.0, 0.0), (float(half[0]), float(half[1]), float(half[2])))


def _add_contacts(spec: mujoco.MjSpec, character: Skeleton, floor_height_m: float,
                  params: ModelParams, soles: Mapping[str, Sole | None]) -> None:
    """The floor plane, every foot segment's contact box, and capsules that touch nothing."""
    contact_solref = [params.contact_time_constant_s, params.contact_damping_ratio]
    solimp = [*params.contact_impedance, 0.5, 2.0]
    spec.worldbody.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE,
                            pos=[0.0, 0.0, floor_height_m], size=[0.0, 0.0, 0.05],
                            contype=0, conaffinity=_FLOOR_CONAFFINITY, condim=3,
                            friction=[0.0, 0.0, 0.0], solref=contact_solref, solimp=solimp,
                            rgba=[0.8, 0.8, 0.8, 1.0])
    for seg in character.segments:
        shape = spec.geom(geom_name(seg.name))
        shape.contype, shape.conaffinity = 0, 0
        shape.rgba = [0.7, 0.6, 0.5, 1.0]
        if params.body_contacts and seg.name not in soles:
            # The whole body meets the floor (hands, knees, hips, back in rolls and
            # kneeling); a foot segment meets it with its box instead.
            shape.contype = _FOOT_CONTYPE
            shape.condim = 3
            shape.friction = [params.friction_body, 0.0, 0.0]
            shape.solref = contact_solref
            shape.solimp = solimp
        sole = soles.get(seg.name)
        if sole is not None:
            spec.body(seg.name).add_geom(
                name=f"{seg.name}_contact", type=mujoco.mjtGeom.mjGEOM_BOX, pos=list(sole.pos_m),
                quat=list(sole.quat), size=list(sole.half_size_m), density=0.0,
                contype=_FOOT_CONTYPE, conaffinity=0, condim=3, priority=1,
                friction=[params.friction_sliding, 0.0, 0.0], solref=contact_solref,
                solimp=solimp, rgba=[0.3, 0.3, 0.8, 0.4])


def build_character(character: Skeleton, floor_height_m: float, params: ModelParams,
                    soles: Mapping[str, Sole | None] | None = None) -> CharacterModel:
    """Compile the character with its servo gains set from its rest-pose mass matrix.

    Every foot segment gets a contact box: `soles[segment]` when given (None there: no
    contact box on that segment), else `default_sole` (its capsule's bounding box).

    Gains (Zordan & Hodgins 2002, scaled by inertia): with w = 2 pi servo_frequency_hz and I
    the smallest diagonal entry of the joint-space mass matrix over the joint's DOFs at rest,
    stiffness = w^2 I [N m/rad] and damping = 2 zeta w I [N m s/rad]. The smallest entry keeps
    every axis at or below the servo frequency (a ball joint has one scalar stiffness), which
    keeps light segments stable at one step per frame. The spring's rest pose
    (`model.qpos_spring`) is the skeleton's rest pose.
    """
    if not character.landmarks:
        raise SimulateError(f"character {character.name!r} has no landmarks, so no marker "
                            "can pull on it; give it landmarks (estimate or retarget stage)")
    feet = find_feet(character)
    limbs = find_limbs(character, feet)
    masses = segment_masses_kg(character, params.total_mass_kg)
    boxes: dict[str, Sole | None] = {s: default_sole(character.segment(s))
                                     for f in feet for s in f.segments}
    if soles is not None:
        boxes.update({k: v for k, v in soles.items() if k in boxes})
    spec = skeleton_to_mjspec(character, masses_kg=masses, joint_limits=params.joint_limits)
    spec.option.timestep = params.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -GRAVITY_M_PER_S2 if params.gravity else 0.0]
    _add_contacts(spec, character, floor_height_m, params, boxes)
    model = _compile(spec, character)

    # Servo gains from the rest-pose mass matrix.
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mass_matrix = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    diag = np.diag(mass_matrix)
    stiffness = np.zeros(len(character.segments))
    damping = np.zeros(len(character.segments))
    parents = set(character.parent_indices().tolist())
    for j, seg in enumerate(character.segments):
        jid = model.joint(seg.name).id
        dof = model.jnt_dofadr[jid]
        if seg.joint is JointType.FREE:
            damping[j] = params.body_damping_per_s * float(diag[dof:dof + 6].min())
            spec.joint(seg.name).damping = [float(damping[j]), 0.0, 0.0]
            continue
        n = 3 if seg.joint is JointType.BALL else 1
        w = 2.0 * np.pi * params.servo_frequency_hz
        inertia_min = float(diag[dof:dof + n].min())
        stiffness[j] = w * w * inertia_min
        damping[j] = 2.0 * params.servo_damping_ratio * w * inertia_min
        joint = spec.joint(seg.name)
        if n == 3 and params.inertia_floor > 0.0 and j not in parents:
            # A light segment's twist (a hand about its forearm) has a small fraction of
            # its other axes' inertia; that mode spun up and diverged on small characters.
            lift = params.inertia_floor * float(diag[dof:dof + n].max()) - inertia_min
            if lift > 0.0:
                joint.armature = lift
        # MuJoCo 4 joints take polynomial coefficients; only the linear term is used.
        joint.stiffness = [float(stiffness[j]), 0.0, 0.0]
        joint.damping = [float(damping[j]), 0.0, 0.0]
    model = _compile(spec, character)
    mjcf_xml = spec.to_xml()

    body_ids = np.array([model.body(s.name).id for s in character.segments])
    jids = [model.joint(s.name).id for s in character.segments]
    return CharacterModel(
        character=character, spec=spec, model=model, mjcf_xml=mjcf_xml, nq_character=model.nq,
        floor_height_m=float(floor_height_m), feet=feet, limbs=limbs, masses_kg=masses,
        body_ids=body_ids,
        qpos_adr=np.array([model.jnt_qposadr[i] for i in jids]),
        dof_adr=np.array([model.jnt_dofadr[i] for i in jids]),
        site_ids=np.array([model.site(lm.marker).id for lm in character.landmarks]),
        foot_geom_ids=tuple(  # type: ignore[arg-type]
            np.array([model.geom(f"{s}_contact").id for s in f.segments
                      if boxes[s] is not None], dtype=int) for f in feet),
        servo_stiffness=stiffness, servo_damping=damping)


def model_soles(cm: CharacterModel) -> dict[str, Sole]:
    """The contact boxes `cm`'s model carries (fitted or default), by foot segment."""
    m = cm.model
    out = {}
    for foot in cm.feet:
        for segment in foot.segments:
            try:
                g = m.geom(f"{segment}_contact")
            except KeyError:
                continue
            x, q, h = g.pos, g.quat, g.size
            out[segment] = Sole(segment, (float(x[0]), float(x[1]), float(x[2])),
                                (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                                (float(h[0]), float(h[1]), float(h[2])))
    return out


def add_marker_targets(cm: CharacterModel, time_constants_s: np.ndarray, damping_ratio: float,
                       impedance: tuple[float, float, float]) -> None:
    """Add a mocap body per landmark and a soft `connect` equality from it to the landmark's
    site, then recompile `cm.model` in place (the MJCF text is left as the character only).

    Args:
        cm: the character model to extend.
        time_constants_s: (M,) solref time constant per marker [s] (stiffer = smaller).
        damping_ratio: solref damping ratio [-]; it damps the landmark's absolute velocity.
        impedance: solimp (d_min, d_max, width [m]).
    """
    spec = cm.spec
    rest = cm.character.rest_landmarks_m()
    for i, lm in enumerate(cm.character.landmarks):
        body = spec.worldbody.add_body(name=TARGET_PREFIX + lm.marker, mocap=True,
                                       pos=rest[i].tolist())
        body.add_site(name=TARGET_PREFIX + lm.marker, size=[0.005, 0, 0])
        spec.add_equality(type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_SITE,
                          name=TARGET_PREFIX + lm.marker, name1=lm.marker,
                          name2=TARGET_PREFIX + lm.marker,
                          solref=[float(time_constants_s[i]), float(damping_ratio)],
                          solimp=[*impedance, 0.5, 2.0])
    model = _compile(spec, cm.character)
    cm.model = model
    cm.mocap_ids = np.array([model.body_mocapid[model.body(TARGET_PREFIX + lm.marker).id]
                             for lm in cm.character.landmarks])
    cm.eq_ids = np.array([model.equality(TARGET_PREFIX + lm.marker).id
                          for lm in cm.character.landmarks])


PIN_PREFIX = "pin_"
# A pin's slider weighs this fraction of its foot segment: light enough to follow the foot up
# and down without load, heavy enough to keep the constraint well conditioned.
_PIN_SLIDER_MASS_FRACTION = 0.01
# Where on a foot's sole the pins hold it: the middle of the heel's and of the ball's edge.
PIN_POINTS = ("heel", "ball")


def sole_points_m(cm: CharacterModel, side: int) -> tuple[str, np.ndarray]:
    """The ankle segment of foot `side` and (2, 3) heel and ball points of its sole in that
    segment's frame [m]: the middles of the back and front bottom edges of its contact box."""
    m = cm.model
    foot = cm.feet[side]
    gid = m.geom(f"{foot.ankle_segment}_contact").id
    turn = np.empty(9)
    mujoco.mju_quat2Mat(turn, m.geom_quat[gid])
    size = m.geom_size[gid]
    local = np.array([[-size[0], 0.0, -size[2]], [size[0], 0.0, -size[2]]])
    return foot.ankle_segment, m.geom_pos[gid] + local @ turn.reshape(3, 3).T


def toe_tip_m(cm: CharacterModel, side: int) -> tuple[str, np.ndarray] | None:
    """The toe segment of foot `side` and the tip of its sole in that segment's frame [m]:
    the middle of the front bottom edge of its contact box; None without a toe box."""
    m = cm.model
    foot = cm.feet[side]
    if foot.toe_segment == foot.ankle_segment:
        return None
    try:
        gid = m.geom(f"{foot.toe_segment}_contact").id
    except KeyError:
        return None
    turn = np.empty(9)
    mujoco.mju_quat2Mat(turn, m.geom_quat[gid])
    size = m.geom_size[gid]
    return foot.toe_segment, m.geom_pos[gid] + turn.reshape(3, 3) @ np.array(
        [size[0], 0.0, -size[2]])


def add_pin(spec: mujoco.MjSpec, body: Any, name: str, pos_m: np.ndarray,
            slider_mass_kg: float, time_constant_s: float, damping_ratio: float,
            impedance: tuple[float, float, float]) -> None:
    """One static-friction pin: a site `name` on `body` at `pos_m` (body frame [m]), a mocap
    anchor body with a light slider [kg] on a vertical slide joint below it, and a soft
    `connect` equality between the two sites, inactive until the stage pins the point. The
    anchor holds x, y; the slider leaves the height free, so the pin never fights the floor
    contact (a `connect` alone constrains all three axes)."""
    body.add_site(name=name, pos=np.asarray(pos_m).tolist(), size=[0.005, 0, 0])
    anchor = spec.worldbody.add_body(name=name, mocap=True)
    slider = anchor.add_body(name=f"{name}_slider", gravcomp=1.0)
    slider.add_joint(name=f"{name}_slider", type=mujoco.mjtJoint.mjJNT_SLIDE,
                     axis=[0.0, 0.0, 1.0])
    slider.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.005, 0.0, 0.0],
                    mass=slider_mass_kg, contype=0, conaffinity=0)
    slider.add_site(name=f"{name}_anchor", size=[0.005, 0, 0])
    spec.add_equality(type=mujoco.mjtEq.mjEQ_CONNECT, objtype=mujoco.mjtObj.mjOBJ_SITE,
                      name=name, name1=name, name2=f"{name}_anchor", active=False,
                      solref=[float(time_constant_s), float(damping_ratio)],
                      solimp=[*impedance, 0.5, 2.0])


def add_foot_pins(cm: CharacterModel, time_constant_s: float, damping_ratio: float,
                  impedance: tuple[float, float, float], toe_tips: bool = False) -> None:
    """Add the static-friction pins: per foot, a site at the heel and at the ball of the sole
    (`sole_points_m`) and, with `toe_tips`, at the tip of the toes' sole (`toe_tip_m`), a
    mocap anchor body per site and a soft `connect` equality between them, inactive until the
    stage pins the point; then recompile `cm.model`.

    Args:
        cm: the character model, with its contact boxes.
        time_constant_s: solref time constant of the pins [s].
        damping_ratio: solref damping ratio of the pins [-].
        impedance: solimp (d_min, d_max, width [m]).
        toe_tips: pin the toes' tips too (a foot pushing off pivots there).
    """
    spec = cm.spec
    names = []
    geoms = {cm.model.geom(i).name for i in range(cm.model.ngeom)}
    for side, foot in enumerate(cm.feet):
        if f"{foot.ankle_segment}_contact" not in geoms:
            continue
        segment, points = sole_points_m(cm, side)
        where = [(segment, point, p) for point, p in zip(PIN_POINTS, points, strict=True)]
        tip = toe_tip_m(cm, side) if toe_tips else None
        if tip is not None:
            where.append((tip[0], "tip", tip[1]))
        for segment, point, p in where:
            body = spec.body(segment)
            slider_mass = _PIN_SLIDER_MASS_FRACTION * float(
                cm.masses_kg[cm.character.index(foot.ankle_segment)])
            name = f"{PIN_PREFIX}{foot.side}_{point}"
            add_pin(spec, body, name, p, slider_mass, time_constant_s, damping_ratio,
                    impedance)
            names.append((side, name))
    register_pins(cm, _compile(spec, cm.character), names)


def register_pins(cm: CharacterModel, model: mujoco.MjModel,
                  names: list[tuple[int, str]]) -> None:
    """Make `model` (compiled with the pins `names`: (side, pin name) each, see `add_pin`)
    `cm`'s model and record where its pins are."""
    # MuJoCo scales a constraint's softness by its bodies' inverse weights at qpos0; a light
    # slider's would make the pin as soft as the slider is light. The slider only carries the
    # height, so the pin's softness is the foot's alone.
    for _, n in names:
        model.body_invweight0[model.body(f"{n}_slider").id] = 0.0
    cm.model = model
    # Sites are numbered body by body: the new ones on the feet renumber the landmarks'.
    cm.site_ids = np.array([model.site(lm.marker).id for lm in cm.character.landmarks])
    cm.pin_side = np.array([side for side, _ in names], dtype=int)
    cm.pin_site_ids = np.array([model.site(n).id for _, n in names], dtype=int)
    cm.pin_mocap_ids = np.array([model.body_mocapid[model.body(n).id] for _, n in names],
                                dtype=int)
    cm.pin_eq_ids = np.array([model.equality(n).id for _, n in names], dtype=int)
    cm.pin_slider_qpos = np.array([model.jnt_qposadr[model.joint(f"{n}_slider").id]
                                   for _, n in names], dtype=int)
    cm.pin_slider_dof = np.array([model.jnt_dofadr[model.joint(f"{n}_slider").id]
                                  for _, n in names], dtype=int)


# The welds of unobserved segments are as stiff as MuJoCo allows at the step (solref time
# constant clamped to 2 steps) and critically damped.
_WELD_SOLREF = (0.02, 1.0)
# As hard as the contacts (see `SimulateConfig.contact_impedance`): at MuJoCo's default 0.9-0.95 a
# welded toe carrying the body at push-off bent against its weld (CMU 85_02, HDM05 bd onto 2x).
_WELD_SOLIMP = (0.99, 0.999, 0.001)
WELD_PREFIX = "weld_"


def weld_unobserved(cm: CharacterModel) -> None:
    """Weld each segment with no landmark on it or below it (the toes of the CMU set) to its
    parent at the rest pose with a stiff soft `weld` equality, and recompile `cm.model`.

    Nothing in the data says how such a segment moves; a servo soft enough not to bias the
    observed joints lets it flap under the foot's accelerations (into the floor at take-off).
    """
    observed = observed_segments(cm.character)
    loose = [s for s in cm.character.segments if s.parent is not None and s.name not in observed]
    if not loose:
        return
    # The welded joint turns as hard as its parent's heaviest axis: a light toe whose contact
    # box meets the floor otherwise spun against its weld (speed jumps of 5 -> 45 rad/s on
    # the actor's landings in HDM05 mm), where a rigid foot takes the load on the foot.
    data = mujoco.MjData(cm.model)
    mujoco.mj_forward(cm.model, data)
    mass_matrix = np.zeros((cm.model.nv, cm.model.nv))
    mujoco.mj_fullM(cm.model, data, mass_matrix)
    diag = np.diag(mass_matrix)
    for seg in loose:
        parent = cm.model.joint(seg.parent)
        width = {0: 6, 1: 3}.get(int(parent.type[0]), 1)
        dof = int(parent.dofadr[0])
        joint = cm.spec.joint(seg.name)
        joint.armature = float(diag[dof:dof + width].max())
        # Implicit (stable at any gain): the joint's relative speed decays within a step.
        joint.damping = [joint.armature / cm.model.opt.timestep, 0.0, 0.0]
        cm.spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name=WELD_PREFIX + seg.name, name1=seg.name, name2=seg.parent,
                             solref=list(_WELD_SOLREF), solimp=[*_WELD_SOLIMP, 0.5, 2.0])
    cm.model = _compile(cm.spec, cm.character)
    log.debug("welded unobserved segments %s at their rest pose", [s.name for s in loose])


def _compile(spec: mujoco.MjSpec, character: Skeleton) -> mujoco.MjModel:
    """`mocap.mjspec.compile_spec`, its refusal raised as the stage's error."""
    try:
        return compile_spec(spec, character)
    except SkeletonError as exc:
        raise SimulateError(str(exc)) from None
