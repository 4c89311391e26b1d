"""The kinematic model of the fits and its CasADi residual and Jacobian functions.

Only *active* segments enter the model: those with markers on them or below them. Each active
segment moves in one of five ways:

- ``free``: the root, a world position and a rotation block;
- ``ball``: a rotation block of its own (3 degrees of freedom);
- ``hinge``: one angle about an axis that is a skeleton parameter (fitted, normalised inside);
- ``relay`` or ``tied``: a segment without markers of its own and a single active child (lumbar
  between pelvis and thorax, neck between thorax and head). A relay has its own rotation
  block (the solvers' split prior keeps the part of the bend no marker sees, the twist split,
  even); a tied segment turns by its child's *same* rotation block (the bend shared evenly).

Rotations use a local parametrisation: a frame's pose holds the current rotation matrix of
every block, and the Jacobians are taken with respect to a rotation-vector increment `d` applied
on the right, `R <- R exp(d)`, at `d = 0`. There is no Euler angle and no singularity.

Per-frame pose vector (length `n_pose`): ``[root position (3), d of each block (3 each, block
0 is the root), hinge angle increments (1 each)]``.

Skeleton parameters `theta`: ``[joint offset of each active non-root segment in its parent
frame (3 each), hinge axes (3 each, any length), landmark offsets in their segment frame (3
each)]``. The first two groups are the "bone" parameters; the landmark offsets are kept last
because each touches only its own marker (the solvers use that structure).

CasADi functions are built once per topology. `functions()` keeps them in a module-level memo
keyed by the topology: a pure cache of compiled expressions (the same topology always builds
the same functions), so no result depends on whether it was filled before.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from estimate._frames import hinge_angle_rad, so3_exp
from mocap.motion import Motion
from mocap.skeleton import Skeleton
from mocap.units import matrix_to_quat, quat_identity, quat_to_matrix

if TYPE_CHECKING:
    import casadi as ca

FREE, BALL, HINGE, TIED, RELAY = "free", "ball", "hinge", "tied", "relay"
MARKERLESS = (TIED, RELAY)


@dataclass(frozen=True)
class Topology:
    """Which segments move how, and where each marker sits (see the module docstring).

    Attributes:
        segment_names: active segments, root first, parents before children.
        parents: index of each active segment's parent in `segment_names` (-1 for the root).
        kinds: FREE, BALL, HINGE, RELAY or TIED per active segment.
        marker_names: markers in the model (those with any visible sample).
        marker_segments: index of each marker's segment in `segment_names`.
    """

    segment_names: tuple[str, ...]
    parents: tuple[int, ...]
    kinds: tuple[str, ...]
    marker_names: tuple[str, ...]
    marker_segments: tuple[int, ...]

    # --- derived layout -----------------------------------------------------------------
    @property
    def n_segments(self) -> int:
        return len(self.segment_names)

    @property
    def n_markers(self) -> int:
        return len(self.marker_names)

    @functools.lru_cache(maxsize=64)  # noqa: B019 (a few topologies per process)
    def block_of(self) -> tuple[int, ...]:
        """Rotation block of each active segment (-1 for hinges); tied ones share the child's."""
        owner = list(range(self.n_segments))
        # A tied segment takes the block of its only active child (following chains of ties).
        for j in reversed(range(self.n_segments)):
            if self.kinds[j] == TIED:
                children = [k for k in range(self.n_segments) if self.parents[k] == j]
                owner[j] = owner[children[0]]
        blocks: dict[int, int] = {}
        out = []
        for j in range(self.n_segments):
            if self.kinds[j] == HINGE:
                out.append(-1)
                continue
            out.append(blocks.setdefault(owner[j], len(blocks)))
        return tuple(out)

    @property
    def n_blocks(self) -> int:
        return len({b for b in self.block_of() if b >= 0})

    @functools.lru_cache(maxsize=64)  # noqa: B019 (a few topologies per process)
    def ancestors(self) -> tuple[tuple[int, ...], ...]:
        """Each active segment's path to the root, the segment itself first."""
        out = []
        for j in range(self.n_segments):
            chain, k = [], j
            while k >= 0:
                chain.append(k)
                k = self.parents[k]
            out.append(tuple(chain))
        return tuple(out)

    @functools.lru_cache(maxsize=64)  # noqa: B019 (a few topologies per process)
    def hinge_of(self) -> tuple[int, ...]:
        """Hinge index of each active segment (-1 when not a hinge)."""
        out, n = [], 0
        for kind in self.kinds:
            out.append(n if kind == HINGE else -1)
            n += kind == HINGE
        return tuple(out)

    @property
    def n_hinges(self) -> int:
        return sum(k == HINGE for k in self.kinds)

    @property
    def n_pose(self) -> int:
        return 3 + 3 * self.n_blocks + self.n_hinges

    def offset_slot(self, j: int) -> int:
        """First theta index of segment j's joint offset (j >= 1)."""
        return 3 * (j - 1)

    def axis_slot(self, h: int) -> int:
        return 3 * (self.n_segments - 1) + 3 * h

    @property
    def n_bone(self) -> int:
        """Number of bone parameters (offsets and hinge axes), the first entries of theta."""
        return 3 * (self.n_segments - 1) + 3 * self.n_hinges

    def landmark_slot(self, m: int) -> int:
        return self.n_bone + 3 * m

    @property
    def n_theta(self) -> int:
        return self.n_bone + 3 * self.n_markers

    def key(self) -> tuple[Any, ...]:
        return (self.segment_names, self.parents, self.kinds, self.marker_names,
                self.marker_segments)

    def validate(self) -> None:
        assert self.parents[0] == -1 and self.kinds[0] == FREE
        for j in range(1, self.n_segments):
            assert 0 <= self.parents[j] < j
            assert self.kinds[j] in (BALL, HINGE, TIED, RELAY)
            if self.kinds[j] in MARKERLESS:
                children = [k for k in range(self.n_segments) if self.parents[k] == j]
                assert len(children) == 1 and self.kinds[children[0]] != HINGE


# --- numeric pose state -------------------------------------------------------------------------

@dataclass
class PoseState:
    """Poses of many frames: root position (T, 3) [m], block rotations (T, B, 3, 3), hinge
    angles (T, H) [rad]. Mutable working state of the solvers (never leaves the stage)."""

    root_m: np.ndarray
    rotations: np.ndarray
    angles_rad: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.root_m.shape[0])

    def copy(self) -> PoseState:
        return PoseState(self.root_m.copy(), self.rotations.copy(), self.angles_rad.copy())

    def take(self, frames: np.ndarray) -> PoseState:
        return PoseState(self.root_m[frames].copy(), self.rotations[frames].copy(),
                         self.angles_rad[frames].copy())

    def put(self, frames: np.ndarray, other: PoseState) -> None:
        self.root_m[frames] = other.root_m
        self.rotations[frames] = other.rotations
        self.angles_rad[frames] = other.angles_rad


# --- symbolic model -----------------------------------------------------------------------------

def _rodrigues(axis_unit: ca.SX, angle: ca.SX) -> ca.SX:
    import casadi as ca

    k = ca.skew(axis_unit)
    return ca.SX.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def _symbolic(top: Topology) -> dict[str, Any]:
    """Symbols and expressions of one frame (residuals at d = 0 and their Jacobians)."""
    import casadi as ca  # not at import: a run with a given skeleton never builds these

    nb, nh, nm = top.n_blocks, top.n_hinges, top.n_markers
    blocks = top.block_of()
    hinges = top.hinge_of()
    rot_in = ca.SX.sym("rotations", 9, nb)  # column-major 3x3 per block
    root_in = ca.SX.sym("root_m", 3)
    ang_in = ca.SX.sym("angles_rad", max(nh, 1))
    theta = ca.SX.sym("theta", top.n_theta)
    obs = ca.SX.sym("markers_m", 3 * max(nm, 1))
    d = ca.SX.sym("d", top.n_pose)

    # Local rotation of each block with its increment; (I + [d]x) has the exact first
    # derivative of exp([d]x) at d = 0, which is all the Jacobians need.
    local_block = []
    for b in range(nb):
        r_bar = ca.reshape(rot_in[:, b], 3, 3)
        db = d[3 + 3 * b: 6 + 3 * b]
        local_block.append(r_bar @ (ca.SX.eye(3) + ca.skew(db)))
    world_r: list[ca.SX] = []
    world_p: list[ca.SX] = []
    for j in range(top.n_segments):
        if j == 0:
            world_r.append(local_block[blocks[0]])
            world_p.append(root_in + d[0:3])
            continue
        p = top.parents[j]
        off = theta[top.offset_slot(j): top.offset_slot(j) + 3]
        if top.kinds[j] == HINGE:
            h = hinges[j]
            a = theta[top.axis_slot(h): top.axis_slot(h) + 3]
            a_unit = a / ca.sqrt(ca.sumsqr(a))
            local = _rodrigues(a_unit, ang_in[h] + d[3 + 3 * nb + h])
        else:
            local = local_block[blocks[j]]
        world_p.append(world_p[p] + world_r[p] @ off)
        world_r.append(world_r[p] @ local)
    res, lm_jac = [], []
    for m in range(nm):
        s = top.marker_segments[m]
        c = theta[top.landmark_slot(m): top.landmark_slot(m) + 3]
        x = world_p[s] + world_r[s] @ c
        res.append(x - obs[3 * m: 3 * m + 3])
        lm_jac.append(ca.jacobian(res[-1], c))
    r = ca.vertcat(*res) if res else ca.SX.zeros(3)
    jac_pose = ca.jacobian(r, d)
    jac_bone = ca.jacobian(r, theta[: top.n_bone])
    jac_lm = ca.vertcat(*lm_jac) if lm_jac else ca.SX.zeros(3, 3)
    zero = ca.DM.zeros(top.n_pose)
    r0, jp0, jb0, jl0 = ca.substitute([r, jac_pose, jac_bone, jac_lm], [d], [zero])
    joints = ca.horzcat(*world_p)
    joints = ca.substitute(joints, d, zero)
    return {"inputs": [rot_in, root_in, ang_in, theta, obs], "r": r0, "jp": jp0, "jb": jb0,
            "jl": jl0, "joints": joints}


@dataclass(frozen=True)
class Functions:
    """CasADi functions of one frame; inputs (rotations 9xB, root 3, angles H, theta, markers 3M).

    residual -> r (3M); pose_jac -> (r, J_pose 3M x n_pose); full_jac -> (r, J_pose, J_bone
    3M x n_bone, J_landmark 3M x 3, the block of each marker's own landmark offset);
    joints -> world joint positions 3 x J.
    """

    residual: ca.Function
    pose_jac: ca.Function
    full_jac: ca.Function
    joints: ca.Function


_MEMO: dict[tuple[Any, ...], Functions] = {}
_MAP_MEMO: dict[tuple[Any, ...], ca.Function] = {}

_OUTPUT_NAMES = {
    "residual": ("r",),
    "pose_jac": ("r", "jp"),
    "full_jac": ("r", "jp", "jb", "jl"),
    "joints": ("joints",),
}


def functions(top: Topology) -> Functions:
    """The CasADi functions of a topology (built on first use; see the module docstring)."""
    import casadi as ca  # not at import: a run with a given skeleton never builds these

    key = top.key()
    if key not in _MEMO:
        top.validate()
        sym = _symbolic(top)
        ins = sym["inputs"]
        names = ["rotations", "root_m", "angles_rad", "theta", "markers_m"]
        _MEMO[key] = Functions(
            residual=ca.Function("residual", ins, [sym["r"]], names, ["r"]),
            pose_jac=ca.Function("pose_jac", ins, [sym["r"], sym["jp"]], names, ["r", "jp"]),
            full_jac=ca.Function("full_jac", ins, [sym["r"], sym["jp"], sym["jb"], sym["jl"]],
                                 names, ["r", "jp", "jb", "jl"]),
            joints=ca.Function("joints", ins[:4], [sym["joints"]], names[:4], ["joints"]),
        )
    return _MEMO[key]


def mapped(top: Topology, which: str, n_frames: int) -> ca.Function:
    """`functions(top).<which>` mapped over n_frames frames, theta shared by all frames
    (memoised like `functions`)."""
    key = (top.key(), which, n_frames)
    if key not in _MAP_MEMO:
        base = getattr(functions(top), which)
        _MAP_MEMO[key] = base.map(f"{which}_map{n_frames}", "serial", n_frames, [3], [])
    return _MAP_MEMO[key]


class Evaluator:
    """One mapped function bound to numpy buffers (no conversion through CasADi matrices).

    Each instance owns its buffers: make one per solver run, never share one between threads.
    """

    def __init__(self, top: Topology, which: str, n_frames: int) -> None:
        self.top, self.which, self.n = top, which, n_frames
        f = mapped(top, which, n_frames)
        base = getattr(functions(top), which)
        self._buf, self._trigger = f.buffer()
        self._ins = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        self._outs = [np.zeros(f.nnz_out(i)) for i in range(f.n_out())]
        for i, a in enumerate(self._ins):
            self._buf.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        for i, a in enumerate(self._outs):
            self._buf.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type]
        # Frame t's nonzeros are the t-th contiguous run of the mapped output (column-major,
        # frames side by side); scatter them into a dense (rows, cols) matrix per frame.
        self._scatter = []
        for i in range(base.n_out()):
            sp = base.sparsity_out(i)
            rows, cols = (np.asarray(v, dtype=np.intp) for v in sp.get_triplet())
            self._scatter.append((sp.shape, rows * sp.shape[1] + cols))

    def __call__(self, state: PoseState, theta: np.ndarray,
                 markers_m: np.ndarray | None = None) -> list[np.ndarray]:
        """Outputs for every frame of `state` (see `evaluate`)."""
        top, n = self.top, self.n
        if state.n_frames != n:
            raise ValueError(f"evaluator for {n} frames called with {state.n_frames}")
        self._ins[0][:] = np.swapaxes(state.rotations, -1, -2).reshape(-1)
        self._ins[1][:] = state.root_m.reshape(-1)
        if top.n_hinges:
            self._ins[2][:] = state.angles_rad.reshape(-1)
        self._ins[3][:] = theta
        if self.which != "joints" and markers_m is not None and top.n_markers:
            self._ins[4][:] = np.nan_to_num(markers_m.reshape(-1), nan=0.0)
        self._trigger()
        result = []
        for name, raw, (shape, flat) in zip(_OUTPUT_NAMES[self.which], self._outs,
                                            self._scatter, strict=True):
            dense = np.zeros((n, shape[0] * shape[1]))
            dense[:, flat] = raw.reshape(n, -1)
            dense = dense.reshape(n, *shape)
            if name == "r":
                dense = dense[:, :, 0]
            elif name == "joints":
                dense = np.swapaxes(dense, 1, 2)
            result.append(dense)
        return result


def evaluate(top: Topology, which: str, state: PoseState, theta: np.ndarray,
             markers_m: np.ndarray | None = None) -> list[np.ndarray]:
    """Evaluate a function on every frame of `state` in one mapped call.

    Args:
        which: "residual", "pose_jac", "full_jac" or "joints".
        state: poses of T frames.
        theta: (n_theta,) skeleton parameters.
        markers_m: (T, M, 3) observed markers [m]; NaN becomes 0 (callers weight those
            residuals zero); not used by "joints".

    Returns:
        Frame-major arrays: r (T, 3M); jp (T, 3M, n_pose); jb (T, 3M, n_bone); jl (T, 3M, 3);
        joints (T, J, 3).
    """
    return Evaluator(top, which, state.n_frames)(state, theta, markers_m)


# --- conversions between the model and the vocabulary ----------------------------------------

def build_topology(skeleton: Skeleton, marker_names: Sequence[str],
                   marker_segments: Sequence[str], hinge_joints: Sequence[str] = (),
                   markerless: str = TIED) -> Topology:
    """The model of `skeleton` for markers on the given segments.

    Active segments are those with markers on or below them. An active segment without markers
    whose only active child is not a hinge is `markerless` (RELAY or TIED); one without markers
    and several active children keeps a BALL block of its own. Callers check `hinge_joints`
    beforehand.
    """
    names = skeleton.segment_names
    parents_all = skeleton.parent_indices()
    has_marker = {names.index(s) for s in marker_segments}
    active = set()
    for j in has_marker:
        while j >= 0:
            active.add(j)
            j = int(parents_all[j])
    active.add(0)
    order = [j for j in range(len(names)) if j in active]
    new_index = {j: i for i, j in enumerate(order)}
    parents = tuple(-1 if parents_all[j] < 0 else new_index[int(parents_all[j])] for j in order)
    kinds = []
    for i, j in enumerate(order):
        if i == 0:
            kinds.append(FREE)
        elif names[j] in hinge_joints:
            kinds.append(HINGE)
        else:
            kinds.append(BALL)
    for i in reversed(range(1, len(order))):
        children = [k for k in range(len(order)) if parents[k] == i]
        if order[i] not in has_marker and len(children) == 1 and kinds[children[0]] != HINGE \
                and kinds[i] == BALL:
            kinds[i] = markerless
    seg_names = tuple(names[j] for j in order)
    top = Topology(seg_names, parents, tuple(kinds), tuple(marker_names),
                   tuple(seg_names.index(s) for s in marker_segments))
    top.validate()
    return top


def theta_from_skeleton(top: Topology, skeleton: Skeleton) -> np.ndarray:
    """Skeleton parameters of `top` read from a skeleton (offsets, hinge axes, landmarks)."""
    theta = np.zeros(top.n_theta)
    hinges = top.hinge_of()
    for j, name in enumerate(top.segment_names):
        seg = skeleton.segment(name)
        if j > 0:
            theta[top.offset_slot(j): top.offset_slot(j) + 3] = seg.offset_m
        if hinges[j] >= 0:
            theta[top.axis_slot(hinges[j]): top.axis_slot(hinges[j]) + 3] = seg.axis
    for m, marker in enumerate(top.marker_names):
        lm = skeleton.landmark(marker)
        theta[top.landmark_slot(m): top.landmark_slot(m) + 3] = lm.offset_m
    return theta


def local_rotations(top: Topology, state: PoseState, theta: np.ndarray) -> np.ndarray:
    """(T, J_active, 3, 3) rotation of each active segment relative to its parent (root: world)."""
    blocks, hinges = top.block_of(), top.hinge_of()
    out = np.empty((state.n_frames, top.n_segments, 3, 3))
    for j in range(top.n_segments):
        if hinges[j] >= 0:
            h = hinges[j]
            a = theta[top.axis_slot(h): top.axis_slot(h) + 3]
            a = a / np.linalg.norm(a)
            out[:, j] = so3_exp(state.angles_rad[:, h, None] * a)
        else:
            out[:, j] = state.rotations[:, blocks[j]]
    return out


def state_to_motion(top: Topology, skeleton: Skeleton, state: PoseState, theta: np.ndarray,
                    rate_hz: float) -> Motion:
    """The motion of `skeleton` (segments outside the model stay at rest)."""
    quats = quat_identity((state.n_frames, len(skeleton.segments)))
    local = local_rotations(top, state, theta)
    for j, name in enumerate(top.segment_names):
        quats[:, skeleton.index(name)] = matrix_to_quat(local[:, j])
    return Motion(rate_hz, skeleton.segment_names, state.root_m.copy(), quats)


def motion_to_state(top: Topology, skeleton: Skeleton, motion: Motion) -> PoseState:
    """Model poses of a motion (a tied segment takes its child's rotation)."""
    mats = quat_to_matrix(motion.joint_rotations)
    blocks, hinges = top.block_of(), top.hinge_of()
    rot = np.tile(np.eye(3), (motion.n_frames, top.n_blocks, 1, 1))
    ang = np.zeros((motion.n_frames, top.n_hinges))
    for j, name in enumerate(top.segment_names):
        r = mats[:, skeleton.index(name)]
        if hinges[j] >= 0:
            ang[:, hinges[j]] = hinge_angle_rad(r, skeleton.segment(name).axis)
        elif top.kinds[j] != TIED:
            rot[:, blocks[j]] = r
    return PoseState(np.array(motion.root_position_m, dtype=float), rot, ang)


# --- the pose Jacobian in numpy (pass one's fast path) -----------------------------------------

class NumpyPoseJacobian:
    """Residuals and pose Jacobians of many frames in numpy, the same maths as `pose_jac`.

    The forward kinematics runs segment by segment over all frames at once. The Jacobian is
    written down, not differentiated: with the increment `d` applied on the right of a world
    rotation `W_j`, a point `x` carried by segment j (or any segment below it) moves by
    `W_j (d x v) = -[x - p_j]x W_j d`, so a rotation block's three columns for a marker are the
    cross products of `W_j`'s axes with `(x - p_j)` (`p_j` the joint's world position); a hinge
    angle's column is `(W_j a) x (x - p_j)` with `a` the unit axis; the root position's columns
    are the identity. A tied segment shares its child's block: both terms add. It avoids the
    per-call cost of the CasADi map (about 40 us per frame on the CMU set).

    Call with `(state, theta, markers_m)` like an `Evaluator` of "pose_jac" (any frame count);
    returns `[r (T, 3M), jp (T, 3M, n_pose)]`.
    """

    def __init__(self, top: Topology) -> None:
        top.validate()
        self.top = top
        nm, nb = top.n_markers, top.n_blocks
        self._blocks, self._hinges = top.block_of(), top.hinge_of()
        ancestors = top.ancestors()
        # (marker, segment) pairs for every segment on the marker's path to the root; rotation
        # pairs go into layers in which each (marker, block) cell appears at most once.
        rot_pairs: list[list[tuple[int, int]]] = []
        seen: dict[tuple[int, int], int] = {}
        hinge_m, hinge_s = [], []
        for m in range(nm):
            for j in ancestors[top.marker_segments[m]]:
                if self._hinges[j] >= 0:
                    hinge_m.append(m)
                    hinge_s.append(j)
                    continue
                cell = (m, self._blocks[j])
                layer = seen.get(cell, 0)
                seen[cell] = layer + 1
                while len(rot_pairs) <= layer:
                    rot_pairs.append([])
                rot_pairs[layer].append((m, j))
        n_pose = top.n_pose
        i3 = np.arange(3)
        self._layers = []
        for pairs in rot_pairs:
            pm = np.array([p[0] for p in pairs], dtype=np.intp)
            ps = np.array([p[1] for p in pairs], dtype=np.intp)
            pb = np.array([self._blocks[j] for j in ps], dtype=np.intp)
            flat = ((3 * pm[:, None, None] + i3[None, :, None]) * n_pose
                    + 3 + 3 * pb[:, None, None] + i3[None, None, :]).reshape(-1)
            self._layers.append((pm, ps, flat))
        hm = np.array(hinge_m, dtype=np.intp)
        self._hinge_pairs = (hm, np.array(hinge_s, dtype=np.intp),
                             ((3 * hm[:, None] + i3[None, :]) * n_pose + 3 + 3 * nb
                              + np.array([self._hinges[j] for j in hinge_s], dtype=np.intp
                                         )[:, None]).reshape(-1))
        self._root_flat = ((3 * np.arange(nm)[:, None] + i3[None, :]) * n_pose
                           + i3[None, :]).reshape(-1)
        self._mseg = np.array(top.marker_segments, dtype=np.intp)

    def forward(self, state: PoseState, theta: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (T, J, 3, 3) and joint positions (T, J, 3) of every segment."""
        top = self.top
        n, nseg = state.n_frames, top.n_segments
        world_r = np.empty((n, nseg, 3, 3))
        world_p = np.empty((n, nseg, 3))
        world_r[:, 0] = state.rotations[:, self._blocks[0]]
        world_p[:, 0] = state.root_m
        for j in range(1, nseg):
            p = top.parents[j]
            off = theta[top.offset_slot(j): top.offset_slot(j) + 3]
            world_p[:, j] = world_p[:, p] + world_r[:, p] @ off
            h = self._hinges[j]
            if h >= 0:
                a = theta[top.axis_slot(h): top.axis_slot(h) + 3]
                local = so3_exp(state.angles_rad[:, h, None] * (a / np.linalg.norm(a)))
            else:
                local = state.rotations[:, self._blocks[j]]
            world_r[:, j] = world_r[:, p] @ local
        return world_r, world_p

    def residual(self, state: PoseState, theta: np.ndarray, markers_m: np.ndarray
                 ) -> np.ndarray:
        """Residuals (T, 3M) [m] (model minus observed; NaN observations count as 0)."""
        return self._markers(state, theta, markers_m)[0]

    def _markers(self, state: PoseState, theta: np.ndarray, markers_m: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        top = self.top
        n = state.n_frames
        world_r, world_p = self.forward(state, theta)
        lms = theta[top.n_bone:].reshape(-1, 3)
        x = world_p[:, self._mseg] + np.einsum("tmij,mj->tmi", world_r[:, self._mseg], lms)
        r = (x - np.nan_to_num(markers_m)).reshape(n, 3 * top.n_markers)
        return r, x, world_r, world_p

    def __call__(self, state: PoseState, theta: np.ndarray,
                 markers_m: np.ndarray) -> list[np.ndarray]:
        r, x, world_r, world_p = self._markers(state, theta, markers_m)
        return [r, self.jacobian(x, world_r, world_p, theta)]

    def jacobian(self, x: np.ndarray, world_r: np.ndarray, world_p: np.ndarray,
                 theta: np.ndarray) -> np.ndarray:
        """(T, 3M, n_pose) pose Jacobian at marker positions x (T, M, 3) and segment poses."""
        top = self.top
        n, nm = x.shape[0], top.n_markers
        jac = np.zeros((n, 3 * nm * top.n_pose))
        jac[:, self._root_flat] = 1.0
        for layer, (pm, ps, flat) in enumerate(self._layers):
            arm = x[:, pm] - world_p[:, ps]  # (T, P, 3)
            w = world_r[:, ps]  # (T, P, 3, 3): column k is the world axis k
            # Column k: w[..., :, k] x arm, i.e. -skew(arm) @ w.
            cols = np.empty(w.shape)
            a0, a1, a2 = arm[:, :, 0, None], arm[:, :, 1, None], arm[:, :, 2, None]
            cols[:, :, 0] = w[:, :, 1] * a2 - w[:, :, 2] * a1
            cols[:, :, 1] = w[:, :, 2] * a0 - w[:, :, 0] * a2
            cols[:, :, 2] = w[:, :, 0] * a1 - w[:, :, 1] * a0
            if layer == 0:
                jac[:, flat] = cols.reshape(n, -1)
            else:
                jac[:, flat] += cols.reshape(n, -1)
        hm, hs, hflat = self._hinge_pairs
        if hm.size:
            axes = np.stack([theta[top.axis_slot(self._hinges[j]): top.axis_slot(
                self._hinges[j]) + 3] for j in hs])
            axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
            world_a = np.einsum("tpij,pj->tpi", world_r[:, hs], axes)
            jac[:, hflat] = np.cross(world_a, x[:, hm] - world_p[:, hs]).reshape(n, -1)
        return jac.reshape(n, 3 * nm, top.n_pose)
