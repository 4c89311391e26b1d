"""The simulation model of a robot the user brings (`mocap.RobotModel`): their own MJCF, with
what the mapping adds.

Kept from the user's model: bodies, joints (ranges, armature, damping, friction loss), geoms,
inertias, keyframes, actuators (switched off while mapping: the marker springs and rest-pose
servos move the robot). Added (`build_robot`):

- one site per landmark (site name = marker name) on the body it rides on;
- a floor plane; every collision geom meets it (the geoms that collide in the model; where
  none does, as in the collision-only G1, those outside the visual groups 0-2 when there are
  any, else all);
- the feet: on each side, the collision geoms of the foot's bodies (`mocap.contacts.feet` on
  the character's skeleton, whose segments are the bodies) reaching within `FOOT_TOLERANCE_M`
  of the foot's lowest point at rest; their sliding friction switches with the planted tags;
- self-collision, where the model lets no geoms of two bodies that are not parent and child
  collide: every collision geom pair of other bodies, except pairs of bodies that already
  touch at rest (within `REST_GAP_M`; excluded, counted as adjacent);
- joint limits as stiff as the floor contacts, acting from `LIMIT_MARGIN_RAD` inside the range
  (the ranges are the model's; the stage also puts a joint past its range back onto its stop
  after every step, `simulate._robot_physics`);
- with `add_robot_pins`, the sole pins of `simulate._model.add_foot_pins` at the heel and
  ball points of each foot's sole;
- rest-pose servos toward `qpos0` or a named keyframe (hinges; ball joints toward `qpos0`):
  joint stiffness w^2 I and damping 2 zeta w I (added to the model's own), I the joint's
  smallest rest-pose mass-matrix diagonal entry, as for the built-in characters.

The marker bodies and their `connect` equalities are added by `simulate._model.
add_marker_targets` as for every character. `mjcf_xml` is the model before them: the user's
model, the sites, the floor, the contacts and the servos. Its `nq` is the user's model's.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.errors import SimulateError
from mocap.motion import Motion
from mocap.robot import RobotModel
from mocap.skeleton import Skeleton
from mocap.units import GRAVITY_M_PER_S2, matrix_to_quat
from simulate._ik import IKSolver
from simulate._model import (
    FLOOR_GEOM,
    CharacterModel,
    ModelParams,
    add_pin,
    find_feet,
    register_pins,
)

log = logging.getLogger(__name__)

# Geoms of a foot reaching this close to its lowest point at rest stand on the floor [m].
FOOT_TOLERANCE_M = 0.005
# Bodies whose collision geoms are closer than this at rest are adjacent: they neither collide
# nor count for self-penetration [m].
REST_GAP_M = 0.005
# Joint limits act this far inside the range [rad] (see `build_robot`).
LIMIT_MARGIN_RAD = 0.005
# Collision bits of what the mapping adds (high bits, clear of the usual low ones a model uses).
FLOOR_BIT = 1 << 20
SELF_BIT = 1 << 21
# Geom groups MuJoCo models (the Menagerie's) keep their visual-only geoms in.
_VISUAL_GROUPS = (0, 1, 2)
_FREE = int(mujoco.mjtJoint.mjJNT_FREE)
_BALL = int(mujoco.mjtJoint.mjJNT_BALL)
_HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)


@dataclass
class RobotParts:
    """What the robot path needs of the model beyond `CharacterModel` (internal).

    Attributes:
        joint_names: the non-free joints, in the model's order.
        joint_qpos, joint_dof: (n,) their qpos / dof address (hinges only carry one).
        hinge: (n,) bool, the joint is a hinge.
        limited: (n,) bool, the joint has a range; joint_range: (n, 2) [rad].
        force_limited: (n,) bool, the joint has an actuator force range;
            force_range: (n, 2) [N m].
        root_qpos: qpos address of the free root joint (-1 without one).
        collision_geoms: ids of the collision geoms.
        self_pairs: (K, 2) collision geom pairs of non-adjacent bodies (self-penetration).
        excluded_pairs: body name pairs that touch at rest (adjacent).
        added_self_collision: whether the mapping added the self-collision.
        sole_bodies: (2,) body id of each foot's ankle body.
        sole_points_m: (2, 2, 3) heel and ball point of each foot's sole, in that body's frame.
        rest_qpos: the rest pose the servos pull toward.
        plain: the model without the marker bodies (for the metrics).
        dynamics: the user's model with the sites, floor and contacts, without the mapping's
            servos (for inverse dynamics).
    """

    joint_names: tuple[str, ...]
    joint_qpos: np.ndarray
    joint_dof: np.ndarray
    hinge: np.ndarray
    limited: np.ndarray
    joint_range: np.ndarray
    force_limited: np.ndarray
    force_range: np.ndarray
    root_qpos: int
    collision_geoms: np.ndarray
    self_pairs: np.ndarray
    excluded_pairs: tuple[tuple[str, str], ...]
    added_self_collision: bool
    sole_bodies: np.ndarray
    sole_points_m: np.ndarray
    rest_qpos: np.ndarray
    plain: mujoco.MjModel
    dynamics: mujoco.MjModel


def _compile(spec: mujoco.MjSpec, where: str) -> mujoco.MjModel:
    try:
        return spec.compile()
    except ValueError as exc:
        raise SimulateError(f"robot model {where}: MuJoCo cannot compile it: {exc}") from None


def _collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    """Ids of the geoms that collide in the model; where none does, those outside the visual
    groups when there are any, else all (never the world's)."""
    own = np.flatnonzero(model.geom_bodyid > 0)
    colliding = own[(model.geom_contype[own] | model.geom_conaffinity[own]) != 0]
    if colliding.size:
        return colliding
    outside = own[~np.isin(model.geom_group[own], _VISUAL_GROUPS)]
    return outside if outside.size else own


def _adjacent(model: mujoco.MjModel, b1: int, b2: int) -> bool:
    return (b1 == b2 or int(model.body_parentid[b1]) == b2
            or int(model.body_parentid[b2]) == b1)


def _rest_pose(model: mujoco.MjModel, keyframe: str | None, where: str) -> np.ndarray:
    if keyframe is None:
        return np.array(model.qpos0)
    names = [model.key(i).name for i in range(model.nkey)]
    if keyframe not in names:
        raise SimulateError(
            f"robot model {where}: no keyframe {keyframe!r} for [simulate] rest_keyframe; "
            f"keyframes: {names or 'none'} (leave rest_keyframe unset for qpos0)")
    return np.array(model.key_qpos[names.index(keyframe)])


def _pairs(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray
           ) -> tuple[list[tuple[int, int]], set[tuple[int, int]]]:
    """Collision geom pairs of bodies that are not parent and child, and the body pairs of
    those that touch at rest (data at the rest pose)."""
    pairs, touching = [], set()
    for i, g1 in enumerate(geoms):
        for g2 in geoms[i + 1:]:
            b1, b2 = int(model.geom_bodyid[g1]), int(model.geom_bodyid[g2])
            if _adjacent(model, b1, b2):
                continue
            pairs.append((int(g1), int(g2)))
            if mujoco.mj_geomDistance(model, data, int(g1), int(g2), REST_GAP_M,
                                      None) < REST_GAP_M:
                touching.add((min(b1, b2), max(b1, b2)))
    return pairs, touching


def _model_self_contacts(model: mujoco.MjModel, pairs: list[tuple[int, int]]) -> bool:
    """Whether the model lets any geoms of non-adjacent bodies collide (bits or pairs)."""
    if model.npair:
        return True
    ct, ca = model.geom_contype, model.geom_conaffinity
    return any((ct[a] & ca[b]) or (ct[b] & ca[a]) for a, b in pairs)


def _lowest_z_m(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> float:
    """Height of a geom's lowest point in the data's pose [m] (its bounding box for meshes)."""
    kind = int(model.geom_type[geom])
    size = model.geom_size[geom]
    centre = data.geom_xpos[geom]
    rot = data.geom_xmat[geom].reshape(3, 3)
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return float(centre[2] - size[0])
    if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        return float(centre[2] - abs(rot[2, 2]) * size[1] - size[0])
    half = size[:3] if kind in (int(mujoco.mjtGeom.mjGEOM_BOX),
                                int(mujoco.mjtGeom.mjGEOM_ELLIPSOID)) \
        else model.geom_aabb[geom][3:]
    return float(centre[2] - np.abs(rot[2]) @ half)


def _extent_points_m(model: mujoco.MjModel, data: mujoco.MjData, geom: int) -> np.ndarray:
    """(K, 3) world points bounding a geom in the data's pose: box corners, capsule ends."""
    size = model.geom_size[geom]
    kind = int(model.geom_type[geom])
    centre = data.geom_xpos[geom]
    rot = data.geom_xmat[geom].reshape(3, 3)
    if kind in (int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_CYLINDER)):
        ends = np.array([centre - size[1] * rot[:, 2], centre + size[1] * rot[:, 2]])
        return np.concatenate([ends + [s * size[0], 0.0, -size[0]] for s in (-1.0, 1.0)])
    if kind == int(mujoco.mjtGeom.mjGEOM_SPHERE):
        return centre + size[0] * np.array([[-1.0, 0.0, -1.0], [1.0, 0.0, -1.0]])
    half = size[:3] if kind == int(mujoco.mjtGeom.mjGEOM_BOX) else model.geom_aabb[geom][3:]
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return centre + (signs * half) @ rot.T


def _joints(model: mujoco.MjModel) -> tuple[list[int], int]:
    moving = [j for j in range(model.njnt) if int(model.jnt_type[j]) != _FREE]
    free = [j for j in range(model.njnt) if int(model.jnt_type[j]) == _FREE]
    return moving, int(model.jnt_qposadr[free[0]]) if free else -1


def build_robot(robot: RobotModel, character: Skeleton, floor_height_m: float,
                params: ModelParams, keyframe: str | None = None
                ) -> tuple[CharacterModel, RobotParts]:
    """Compile the user's model with what the mapping adds (see the module docstring).

    Args:
        robot: the user's model.
        character: its skeleton (one segment per body, `mocap.io.mjcf_character`), with the
            landmarks retarget carried onto it.
        floor_height_m: the floor [m].
        params: the character model's settings (step, servos, contacts, friction, gravity).
        keyframe: the rest pose's keyframe name, None for `qpos0`.

    Raises:
        SimulateError: the model does not compile, a landmark's body is not in it, the
            keyframe does not exist, or the skeleton has no two feet.
    """
    where = robot.source or robot.name
    try:
        spec = mujoco.MjSpec.from_string(robot.xml, assets=dict(robot.assets))
    except ValueError as exc:
        raise SimulateError(f"robot model {where}: MuJoCo cannot read it: {exc}") from None
    base = _compile(spec, where)
    names = {base.body(i).name for i in range(base.nbody)}
    missing = sorted({s.name for s in character.segments} - names)
    if missing:
        raise SimulateError(
            f"robot model {where}: the character's segments {missing} are not bodies of it; "
            "the character must be read from the same file (--character)")
    rest = _rest_pose(base, keyframe, where)
    data = mujoco.MjData(base)
    data.qpos[:] = base.qpos0
    mujoco.mj_kinematics(base, data)
    xmat0 = np.array(data.xmat).reshape(-1, 3, 3)

    # Sites at the landmarks: offsets are in world axes at qpos0 (segment frames are parallel
    # to the world there), sites in the body's own frame.
    for lm in character.landmarks:
        b = base.body(lm.segment).id
        spec.body(lm.segment).add_site(name=lm.marker, pos=(xmat0[b].T @ lm.offset_m).tolist(),
                                       size=[0.01, 0.0, 0.0], rgba=[1.0, 0.3, 0.1, 1.0])

    geoms = _collision_geoms(base)
    data.qpos[:] = rest
    mujoco.mj_forward(base, data)
    pairs, touching = _pairs(base, data, geoms)
    add_self = not _model_self_contacts(base, pairs)
    solref = [params.contact_time_constant_s, params.contact_damping_ratio]
    solimp = [*params.contact_impedance, 0.5, 2.0]
    for g in geoms:
        geom = spec.geoms[int(g)]
        geom.contype = int(geom.contype) | FLOOR_BIT | (SELF_BIT if add_self else 0)
        if add_self:
            geom.conaffinity = int(geom.conaffinity) | SELF_BIT
        geom.condim = 3
        geom.friction = [params.friction_body, 0.0, 0.0]
        geom.solref = solref
        geom.solimp = solimp
    excluded = []
    if add_self:
        for b1, b2 in sorted(touching):
            n1, n2 = base.body(b1).name, base.body(b2).name
            spec.add_exclude(bodyname1=n1, bodyname2=n2)
            excluded.append((n1, n2))

    # The feet and their soles.
    try:
        feet = find_feet(character)
    except SimulateError as exc:
        raise SimulateError(f"robot model {where}: {exc}") from None
    foot_geoms, sole_bodies, sole_points = [], [], []
    for foot in feet:
        bodies = {base.body(s).id for s in foot.segments}
        mine = [int(g) for g in geoms if int(base.geom_bodyid[g]) in bodies]
        if not mine:
            raise SimulateError(
                f"robot model {where}: the {foot.side} foot ({list(foot.segments)}) has no "
                "collision geom to stand on; give its body one")
        low = np.array([_lowest_z_m(base, data, g) for g in mine])
        standing = [g for g, z in zip(mine, low, strict=True) if z < low.min() + FOOT_TOLERANCE_M]
        foot_geoms.append(np.array(standing, dtype=int))
        points = np.concatenate([_extent_points_m(base, data, g) for g in standing])
        bottom = float(low.min())
        mid_y = 0.5 * (points[:, 1].min() + points[:, 1].max())
        heel_ball = np.array([[points[:, 0].min(), mid_y, bottom],
                              [points[:, 0].max(), mid_y, bottom]])
        ankle = base.body(foot.ankle_segment).id
        sole_bodies.append(ankle)
        turn = data.xmat[ankle].reshape(3, 3)
        sole_points.append((heel_ball - data.xpos[ankle]) @ turn)
    friction_ids = {int(g) for f in foot_geoms for g in f}
    for g in friction_ids:
        spec.geoms[g].friction = [params.friction_sliding, 0.0, 0.0]
        spec.geoms[g].priority = 1
    spec.worldbody.add_geom(name=FLOOR_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE,
                            pos=[0.0, 0.0, floor_height_m], size=[0.0, 0.0, 0.05],
                            contype=0, conaffinity=FLOOR_BIT, condim=3,
                            friction=[0.0, 0.0, 0.0], solref=solref, solimp=solimp,
                            rgba=[0.8, 0.8, 0.8, 1.0])
    # The world's geoms come first: the floor renumbers every body's geom by one.
    geoms = geoms + 1
    foot_geoms = [f + 1 for f in foot_geoms]
    pairs = [(a + 1, b + 1) for a, b in pairs]

    # Options of the mapping.
    spec.option.timestep = params.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -GRAVITY_M_PER_S2 if params.gravity else 0.0]
    spec.option.iterations = max(int(spec.option.iterations), 100)
    spec.option.ls_iterations = max(int(spec.option.ls_iterations), 50)

    # Rest-pose servos from the rest-pose mass matrix.
    model = _compile(spec, where)
    dynamics = model
    data = mujoco.MjData(model)
    data.qpos[:] = rest
    mujoco.mj_forward(model, data)
    mass = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass)
    diag = np.diag(mass)
    w = 2.0 * np.pi * params.servo_frequency_hz
    for j in range(model.njnt):
        joint = spec.joint(model.joint(j).name) if model.joint(j).name else spec.joints[j]
        kind, dof = int(model.jnt_type[j]), int(model.jnt_dofadr[j])
        own = np.array(joint.damping, dtype=float)
        if kind == _FREE:
            own[0] += params.body_damping_per_s * float(diag[dof:dof + 6].min())
            joint.damping = own.tolist()
            continue
        inertia = float(diag[dof:dof + (3 if kind == _BALL else 1)].min())
        stiff = np.array(joint.stiffness, dtype=float)
        stiff[0] += w * w * inertia
        own[0] += 2.0 * params.servo_damping_ratio * w * inertia
        joint.stiffness = stiff.tolist()
        joint.damping = own.tolist()
        if kind == _HINGE:
            joint.springref = float(rest[int(model.jnt_qposadr[j])])
        # The range as hard as the floor: a marker pulling a light link beyond its stop
        # sank a model's soft limit (solimp from 0) by 10 degrees.
        joint.solref_limit = solref
        joint.solimp_limit = [0.9999, 0.9999, 0.001, 0.5, 2.0]
        # Active from just inside the range: the stage's hard stop leaves a joint exactly on
        # its stop, where a limit without margin is off and a contact pushing the body through
        # the stop is undone by the next stop (a foot held in the floor, HDM05 mm: 33 mm).
        joint.margin = LIMIT_MARGIN_RAD
    model = _compile(spec, where)
    if not np.array_equal(model.geom_bodyid[geoms], base.geom_bodyid[geoms - 1]):
        raise SimulateError(f"internal: robot model {where}: geoms renumbered unexpectedly")
    mjcf_xml = spec.to_xml()
    # The user's actuators stay in the model but do not act while mapping. The robot on the
    # floor is one constraint island: MuJoCo's island discovery only costs (~5 % of a step).
    spec.option.disableflags = int(spec.option.disableflags) | int(
        mujoco.mjtDisableBit.mjDSBL_ACTUATION) | int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    model = _compile(spec, where)
    if not params.joint_limits:
        model.jnt_limited[:] = 0

    moving, root_qpos = _joints(model)
    jnt = np.array(moving, dtype=int)
    seg_joint = []
    for s in character.segments:
        b = model.body(s.name).id
        js = [j for j in range(model.njnt) if int(model.jnt_bodyid[j]) == b]
        seg_joint.append(js[0] if js else -1)
    masses = np.array([float(model.body_mass[model.body(s.name).id])
                       for s in character.segments])
    frc_limited = np.array(model.jnt_actfrclimited[jnt], dtype=bool) if jnt.size else \
        np.zeros(0, dtype=bool)
    cm = CharacterModel(
        character=character, spec=spec, model=model, mjcf_xml=mjcf_xml,
        floor_height_m=float(floor_height_m), feet=feet, limbs=(), masses_kg=masses,
        body_ids=np.array([model.body(s.name).id for s in character.segments]),
        qpos_adr=np.array([model.jnt_qposadr[j] if j >= 0 else -1 for j in seg_joint]),
        dof_adr=np.array([model.jnt_dofadr[j] if j >= 0 else -1 for j in seg_joint]),
        site_ids=np.array([model.site(lm.marker).id for lm in character.landmarks]),
        foot_geom_ids=(foot_geoms[0], foot_geoms[1]),
        servo_stiffness=np.zeros(len(character.segments)),
        servo_damping=np.zeros(len(character.segments)), nq_character=model.nq)
    self_pairs = np.array([(a, b) for a, b in pairs
                           if (min(int(model.geom_bodyid[a]), int(model.geom_bodyid[b])),
                               max(int(model.geom_bodyid[a]), int(model.geom_bodyid[b])))
                           not in touching], dtype=int).reshape(-1, 2)
    parts = RobotParts(
        joint_names=tuple(model.joint(j).name for j in moving),
        joint_qpos=np.array([model.jnt_qposadr[j] for j in moving], dtype=int),
        joint_dof=np.array([model.jnt_dofadr[j] for j in moving], dtype=int),
        hinge=np.array([int(model.jnt_type[j]) == _HINGE for j in moving], dtype=bool),
        limited=np.array([bool(model.jnt_limited[j]) for j in moving], dtype=bool),
        joint_range=np.array(model.jnt_range[jnt]).reshape(-1, 2),
        force_limited=frc_limited,
        force_range=np.array(model.jnt_actfrcrange[jnt]).reshape(-1, 2),
        root_qpos=root_qpos, collision_geoms=geoms, self_pairs=self_pairs,
        excluded_pairs=tuple(excluded), added_self_collision=add_self,
        sole_bodies=np.array(sole_bodies, dtype=int), sole_points_m=np.array(sole_points),
        rest_qpos=rest, plain=model, dynamics=dynamics)
    log.info("robot %s: %d collision geoms, self-collision %s (%d body pairs touching at "
             "rest excluded), feet %s", robot.name, len(geoms),
             "added" if add_self else "the model's own", len(excluded),
             [[model.geom(int(g)).name for g in f] for f in foot_geoms])
    return cm, parts


def clamp_to_ranges(qpos: np.ndarray, parts: RobotParts) -> None:
    """Clip the limited hinges of (nq,) or (T, nq) qpos into their ranges, in place."""
    idx = parts.joint_qpos[parts.hinge & parts.limited]
    rng = parts.joint_range[parts.hinge & parts.limited]
    qpos[..., idx] = np.clip(qpos[..., idx], rng[:, 0], rng[:, 1])


def kinematics_of(cm: CharacterModel, qpos: np.ndarray, rate_hz: float
                  ) -> tuple[Motion, np.ndarray]:
    """The character's Motion of (T, nq) qpos on the robot's own model, and (T, J, 3) its
    segments' joint positions [m]: each segment turns as its body does from qpos0, where
    segment frames are parallel to the world (`mocap.io.mjcf_character`)."""
    model = cm.model
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # qpos0
    bodies = cm.body_ids
    rest = np.array(data.xmat[bodies]).reshape(-1, 3, 3)
    n_frames, n_seg = qpos.shape[0], len(bodies)
    world = np.empty((n_frames, n_seg, 3, 3))
    joints = np.empty((n_frames, n_seg, 3))
    for t in range(n_frames):
        data.qpos[:cm.nq_character] = qpos[t]
        mujoco.mj_kinematics(model, data)
        world[t] = data.xmat[bodies].reshape(-1, 3, 3) @ np.swapaxes(rest, -1, -2)
        joints[t] = data.xpos[bodies]
    parents = cm.character.parent_indices()
    local = world.copy()
    for j in range(1, n_seg):
        local[:, j] = np.swapaxes(world[:, parents[j]], -1, -2) @ world[:, j]
    motion = Motion(rate_hz, cm.character.segment_names, joints[:, 0], matrix_to_quat(local))
    return motion, joints


def run_ik(cm: CharacterModel, parts: RobotParts, solver: IKSolver, targets_m: np.ndarray,
           visible: np.ndarray, qpos0: np.ndarray, iterations: int) -> np.ndarray:
    """`method = "ik"` on the robot: warm-started Gauss-Newton iterations per frame, the
    hinges clipped into their ranges after each (a projected step); (T, nq) qpos."""
    qpos = np.empty((targets_m.shape[0], cm.model.nq))
    q = qpos0.copy()
    for t in range(targets_m.shape[0]):
        for _ in range(iterations):
            solver.iterate(q, targets_m[t], visible[t])
            clamp_to_ranges(q, parts)
        qpos[t] = q
    return qpos


# A pin's slider weighs this fraction of its foot body (as `simulate._model.add_foot_pins`).
_PIN_SLIDER_MASS_FRACTION = 0.01
_PIN_POINTS = ("heel", "ball")


def add_robot_pins(cm: CharacterModel, parts: RobotParts, time_constant_s: float,
                   damping_ratio: float, impedance: tuple[float, float, float]) -> None:
    """The static-friction pins of `simulate._model.add_foot_pins` on the robot's soles: per
    foot, a site at the heel and at the ball point of its sole (`RobotParts.sole_points_m`,
    on the ankle body), a mocap anchor with a light vertical slider below it and a soft
    `connect` between them, inactive until the stage pins the point; then recompile
    `cm.model` (after `add_marker_targets`: the markers' mocap bodies stay first).

    Args:
        cm: the robot's model.
        parts: its parts (`build_robot`).
        time_constant_s, damping_ratio: solref of the pins [s, -].
        impedance: solimp (d_min, d_max, width [m]).
    """
    spec = cm.spec
    names = []
    for side, foot in enumerate(cm.feet):
        body_id = int(parts.sole_bodies[side])
        body = spec.body(cm.model.body(body_id).name)
        slider_mass = _PIN_SLIDER_MASS_FRACTION * float(cm.model.body_mass[body_id])
        for point, p in zip(_PIN_POINTS, parts.sole_points_m[side], strict=True):
            name = f"pin_{foot.side}_{point}"
            add_pin(spec, body, name, p, slider_mass, time_constant_s, damping_ratio,
                    impedance)
            names.append((side, name))
    register_pins(cm, _compile(spec, cm.character.name), names)
