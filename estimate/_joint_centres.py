"""The initial guess of the skeleton: rigid segment frames, functional joint centres, hinge axes.

Per segment, a rigid frame per capture frame comes from its markers (Kabsch onto the template's
landmark layout, refined to the actor's own layout), or, for a segment with only one or two
markers, from those markers and its joint centre once that is known. Joint centres are found
down the tree in the frame of the nearest ancestor that has a frame:

- SCoRE when the child has a frame of its own (a point fixed in both frames: linear least
  squares over capture frames);
- a sphere fit when it has one or two markers (each marker keeps its distance from the centre,
  in the ancestor's frame: linear least squares);
- SARA for the axis of a segment fitted as a hinge (an axis fixed in both frames).

Where the range of motion does not pin a centre down in some direction to `SEEN_STD_M` (a knee
that mostly flexes says little about its place along the flexion axis; a clavicle barely
moves; a wrist seen by one finger marker), that direction comes from the template, scaled to
the actor and anchored on the ancestor's nearest markers; with two or three such directions
the joint falls back to the template entirely. Those directions are returned, and the skeleton
fit keeps holding them at the template (`_fit.WEAK_AXIS_WEIGHT`). A hinge's centre along its
own axis is only a convention: the template places it, and a ball joint that the motion turns
about one axis in a leg the template holds straight (a knee with one or two markers below
it) goes on the leg's mechanical axis, midway along that axis between the joints above and
below (placed again once the joint below is known). Segments without markers between two
with markers (lumbar, neck) get the functional centre of the pair, split evenly at template
proportions. The fits are robust (Cauchy-reweighted) against mislabeled samples, and the frames
of segments with mirror-symmetric template layouts (pelvis, thorax, head) are turned so that
their XZ plane is the actor's mid-sagittal plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from estimate._frames import hinge_angle_rad, kabsch, so3_exp
from estimate._model import HINGE, MARKERLESS, Topology
from mocap.skeleton import Skeleton

# A direction of a joint centre counts as seen by the motion when the data pin the centre
# along it to this standard deviation [m] or better; in the other directions the template
# (scaled to the actor, anchored on nearby markers) decides, here and in the skeleton fit.
SEEN_STD_M = 0.01
# The marker error the fits expect [m] (soft tissue, a few millimetres, dominates the noise)...
ASSUMED_MARKER_ERROR_M = 0.005
# ...and how long it stays correlated [s]: one independent error sample per this much time.
ERROR_CORRELATION_S = 1.0
# SCoRE's ridge toward the template, as a fraction of the information at the threshold above:
# weak directions stay at the template, well-seen ones move by a negligible fraction.
_RIDGE_FRACTION = 0.1
# The functional fits are reweighted (Cauchy) this many times, with this scale [m]: a sample
# 1 cm off weighs half, a swapped marker 10 cm off weighs 1 %.
_ROBUST_ITERATIONS = 6
_ROBUST_SCALE_M = 0.01
# Scale of the Cauchy weights of the robust cluster fit [m]: a marker this far from its place
# in the rigid layout weighs half.
_CLUSTER_SCALE_M = 0.01
# Marker pairs on one segment closer than this in the template say little about the scale.
_MIN_PAIR_DISTANCE_M = 0.04

# A joint whose segment turns on its parent's mostly about one axis (the ratio of SARA's two
# smallest singular values below this: one axis dominates the others by 2x; free ball joints
# give 0.7-0.8, knees 0.12-0.48), in a leg the template holds straight at it (its bones within
# `_STRAIGHT_LIMB_RAD` of one line: the knee, not the hip or the ankle), is fitted as the
# hinge it moves like: its centre along the axis is only a convention, and the convention is
# the leg's mechanical axis (the centre midway, along the axis, between the joints above and
# below it: hip, knee and ankle in line in the frontal plane, within a few degrees in adults).
# Not the elbow: its carrying angle (10-15 deg in adults) puts it off the shoulder-wrist line
# (measured: a drafted elbow moved so puts one forearm 13 % longer than the other). A leg is a
# limb whose template rest pose reaches below `_LEG_REACH_FRACTION` of the root's height.
_HINGE_LIKE_RATIO = 0.5
_STRAIGHT_LIMB_RAD = np.deg2rad(20.0)
_LEG_REACH_FRACTION = 0.5

FUNCTIONAL = "functional"
FUNCTIONAL_AXIS_FROM_TEMPLATE = "functional, along one axis from the template"
TEMPLATE = "template"
SPLIT = "functional pair centre split at template proportions"
ANATOMICAL = "anatomical"


@dataclass(frozen=True)
class JointMethod:
    """How a joint's initial centre was found.

    Attributes:
        method: FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE, TEMPLATE, SPLIT or ANATOMICAL
            (placed by the marker set's `[joints]` rules, the fit then combining them with the
            motion).
        technique: "score", "sphere", "root", "rule" or "none".
        detail: a sentence for the report.
        weak_directions: directions of the centre the motion did not pin down better than
            the template prior (0-3).
        samples_used: marker samples (sphere) or capture frames (SCoRE) the fit used.
        weak_axes: the unseen directions themselves (unit vectors in the frame of the nearest
            ancestor with markers, at rest parallel to the parent's).
    """

    method: str
    technique: str
    detail: str
    weak_directions: int = 3
    samples_used: int = 0
    weak_axes: tuple[tuple[float, ...], ...] = ()

    @property
    def fell_back(self) -> bool:
        return self.method not in (FUNCTIONAL, ANATOMICAL)


@dataclass(frozen=True)
class InitialGuess:
    """theta (see `_model`), the overall scale of the actor against the template, how each
    joint was found, hinge axis notes, and per model segment the directions of its joint
    centre that the motion did not pin down (unit rows in the parent frame at rest)."""

    theta: np.ndarray
    scale: float
    joints: dict[str, JointMethod]
    hinge_axes: dict[str, str]
    weak_axes: dict[int, np.ndarray]


@dataclass
class _Frame:
    rot: np.ndarray  # (T, 3, 3)
    origin: np.ndarray  # (T, 3) world position of the frame origin
    ok: np.ndarray  # (T,) bool


# --- least-squares building blocks --------------------------------------------------------------

def sphere_centre(points_m: np.ndarray, valid: np.ndarray, prior_m: np.ndarray,
                  frames_per_sample: float = 1.0, fixed_axes: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, int]:
    """Centre of the spheres that each of K markers moves on, in a parent frame.

    Each sample gives 2 x.c + d_k = |x|^2 (d_k per marker), linear in the centre c. In the
    eigenbasis of the normal equations the directions decouple: along each, the centre's
    standard deviation is 2 r e sqrt(f / lambda) (r the markers' distance from the centre, e
    `ASSUMED_MARKER_ERROR_M`, f `frames_per_sample`, lambda the eigenvalue). Directions pinned
    to `SEEN_STD_M` come from the data, the others from the template prior.

    Args:
        points_m: (T, K, 3) marker positions in the parent frame [m].
        valid: (T, K) bool, usable samples.
        prior_m: (3,) the template's centre [m].
        frames_per_sample: frames per independent error sample.
        fixed_axes: (k, 3) orthonormal directions to take from the prior whatever the data say
            (a hinge's axis, along which its centre is only a convention); the others then all
            come from the data.

    Returns:
        centre (3,) [m], the unseen directions (k, 3) (unit rows, k = 0..3), samples used.
    """
    prior_m = np.asarray(prior_m, dtype=float)
    centre = prior_m.copy()
    weak = np.eye(3)
    n_used = 0
    # Iteratively reweighted from the template's centre: a sample whose distance from the
    # centre is off the marker's typical distance by more than `_ROBUST_SCALE_M` weighs less
    # (mislabeled or swapped samples, which a first unweighted fit would follow).
    w = valid.astype(float)
    for _ in range(_ROBUST_ITERATIONS):
        info = np.zeros((3, 3))
        rhs = np.zeros(3)
        radius2 = 0.0
        n_used = 0
        for k in range(points_m.shape[1]):
            sel = valid[:, k]
            x, wk = points_m[sel, k], w[sel, k]
            if x.shape[0] < 4 or wk.sum() <= 0:
                continue
            mean = (wk[:, None] * x).sum(axis=0) / wk.sum()
            xc = x - mean
            q = np.einsum("ti,ti->t", x, x)
            qc = q - (wk * q).sum() / wk.sum()
            info += 4.0 * (wk[:, None] * xc).T @ xc
            rhs += 2.0 * (wk[:, None] * xc).T @ qc
            radius2 += float((wk * np.sum((x - centre) ** 2, axis=1)).sum())
            n_used += int(sel.sum())
        if n_used == 0:
            return prior_m.copy(), np.eye(3), 0
        if fixed_axes is not None:
            # Solve in the plane across the fixed directions: c = prior + B y.
            basis = np.linalg.svd(np.eye(3) - fixed_axes.T @ fixed_axes)[0][:, :3 - len(
                fixed_axes)]
            y = np.linalg.solve(basis.T @ info @ basis, basis.T @ (rhs - info @ prior_m))
            centre = prior_m + basis @ y
            weak = np.asarray(fixed_axes, dtype=float).reshape(-1, 3)
        else:
            lam, vec = np.linalg.eigh(info)
            radius2 /= max(float(w[valid].sum()), 1e-12)
            var = 4.0 * radius2 * ASSUMED_MARKER_ERROR_M**2 * frames_per_sample / np.maximum(
                lam, 1e-300)
            seen = var < SEEN_STD_M**2
            coef = vec.T @ prior_m
            coef[seen] = (vec[:, seen].T @ rhs) / lam[seen]
            centre = vec @ coef
            weak = vec[:, ~seen].T
        dist = np.linalg.norm(points_m - centre, axis=2)
        for k in range(points_m.shape[1]):
            sel = valid[:, k]
            if sel.any():
                dev = dist[sel, k] - np.median(dist[sel, k])
                w[sel, k] = 1.0 / (1.0 + (dev / _ROBUST_SCALE_M) ** 2)
    return centre, weak, n_used


def score_centre(rot_a: np.ndarray, org_a: np.ndarray, rot_b: np.ndarray, org_b: np.ndarray,
                 valid: np.ndarray, prior_a_m: np.ndarray, prior_b_m: np.ndarray,
                 frames_per_sample: float = 1.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """SCoRE: the point fixed in frame a and in frame b.

    Solves R_a c_a + o_a = R_b c_b + o_b in the least-squares sense over valid frames, with a
    ridge toward the template. Once c_b is eliminated the information on c_a is
    n (I - M M^T), M = mean R_a^T R_b; a direction whose standard deviation
    e sqrt(f / eigenvalue) (e `ASSUMED_MARKER_ERROR_M`, f `frames_per_sample`) exceeds
    `SEEN_STD_M` is unseen, and the ridge keeps it near the template.

    Returns:
        c_a (3,), c_b (3,) [m], the unseen directions of c_a (k, 3), frames used.
    """
    prior = np.concatenate([prior_a_m, prior_b_m])
    x = prior.copy()
    weak = np.eye(3)
    # The information at which a direction just counts as seen, per frame.
    threshold = ASSUMED_MARKER_ERROR_M**2 * frames_per_sample / SEEN_STD_M**2
    n = int(valid.sum())
    if n < 4:
        return prior_a_m.copy(), prior_b_m.copy(), np.eye(3), n
    ra, rb = rot_a[valid], rot_b[valid]
    a = np.concatenate([ra, -rb], axis=2)  # (n, 3, 6)
    b = org_b[valid] - org_a[valid]
    m = np.einsum("tki,tkj->ij", ra, rb) / n
    lam, vec = np.linalg.eigh(n * (np.eye(3) - m @ m.T))
    weak = vec[:, lam < threshold].T
    mu = _RIDGE_FRACTION * threshold
    w = np.ones(n)
    # Iteratively reweighted from the template: frames whose two frames disagree about the
    # centre by more than `_ROBUST_SCALE_M` weigh less.
    for _ in range(_ROBUST_ITERATIONS):
        ata = np.einsum("t,tki,tkj->ij", w, a, a)
        atb = np.einsum("t,tki,tk->i", w, a, b)
        x = np.linalg.solve(ata + mu * w.mean() * np.eye(6), atb + mu * w.mean() * prior)
        res = np.linalg.norm(np.einsum("tki,i->tk", a, x) - b, axis=1)
        w = 1.0 / (1.0 + ((res - np.median(res)) / _ROBUST_SCALE_M) ** 2)
    return x[:3], x[3:], weak, n


def sara_axis(rot_a: np.ndarray, rot_b: np.ndarray, valid: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, float]:
    """SARA: the axis fixed in both frames, a_a in frame a and a_b in frame b (unit vectors).

    Returns:
        a_a (3,), a_b (3,), and the ratio of the two smallest singular values (small = a clean
        hinge; near 1 = no single axis).
    """
    ra, rb = rot_a[valid], rot_b[valid]
    a = np.concatenate([ra, -rb], axis=2)
    ata = np.einsum("tki,tkj->ij", a, a)
    w, v = np.linalg.eigh(ata)
    axis = v[:, 0]
    a_a, a_b = axis[:3], axis[3:]
    a_a = a_a / np.linalg.norm(a_a)
    a_b = a_b / np.linalg.norm(a_b)
    return a_a, a_b, float(np.sqrt(max(w[0], 0.0) / max(w[1], 1e-300)))


# --- frames ---------------------------------------------------------------------------------------

_MIRROR = np.array([1.0, -1.0, 1.0])
_LATERAL = np.array([[0.0, 1.0, 0.0]])  # the sideways axis of template-aligned frames


def symmetry_of(ref_m: np.ndarray) -> tuple[list[int], list[tuple[int, int]]]:
    """Markers a (template) layout puts on its mid-sagittal plane (y = 0), and mirrored pairs
    (left, right) of it."""
    mid = [i for i, p in enumerate(ref_m) if abs(p[1]) < 1e-9]
    pairs = []
    for i, p in enumerate(ref_m):
        for k, q in enumerate(ref_m):
            if p[1] > 1e-9 and np.allclose(p, q * _MIRROR, atol=1e-9):
                pairs.append((i, k))
    return mid, pairs


def _symmetric_turn(ref_m: np.ndarray, mid: list[int], pairs: list[tuple[int, int]]
                    ) -> np.ndarray:
    """The rotation that makes a layout most mirror-symmetric about a plane y = const.

    Mid-plane markers should lie on the plane and mirrored pairs mirror each other across it;
    alternating Kabsch onto the nearest such layout (with the plane's offset free) converges in
    a few rounds. Only the rotation is returned: where the plane sits is not a convention.
    """
    turn = np.eye(3)
    idx = mid + [i for pair in pairs for i in pair]
    if len(idx) < 3:
        return turn
    for _ in range(10):
        p = ref_m @ turn.T
        centres = [p[mid, 1]] + [np.array([0.5 * (p[a, 1] + p[b, 1])]) for a, b in pairs]
        y0 = float(np.mean(np.concatenate(centres)))
        target = p.copy()
        target[mid, 1] = y0
        for left, right in pairs:
            mirrored = p[right].copy()
            mirrored[1] = 2.0 * y0 - mirrored[1]
            avg = 0.5 * (p[left] + mirrored)
            target[left] = avg
            target[right] = avg
            target[right, 1] = 2.0 * y0 - avg[1]
        rot, _, ok = kabsch(p[idx], target[idx], np.ones(len(idx)))
        if not ok:
            break
        turn = rot @ turn
        if np.linalg.norm(rot - np.eye(3)) < 1e-10:
            break
    return turn


def _cluster_frame(ref_m: np.ndarray, obs_m: np.ndarray) -> tuple[_Frame, np.ndarray]:
    """Kabsch frames of a marker cluster, with the reference refined to the actor's layout.

    When the template layout is mirror-symmetric (mid-plane markers, left/right pairs), the
    frame is then turned so that the actor's layout is as symmetric as it can be: the frame's
    XZ plane is the actor's mid-sagittal plane, whatever the template got wrong about where a
    marker sits.

    Returns the frame (origin where the reference's origin lands) and the refined reference.
    """
    mid, pairs = symmetry_of(ref_m)
    seen = np.isfinite(obs_m).all(axis=2)
    w = seen.astype(float)
    ref = ref_m.copy()
    for _ in range(3):
        rot, t, ok = kabsch(ref, obs_m, w)
        local = np.einsum("tji,tmj->tmi", rot, obs_m - t[:, None, :])
        use = ok[:, None] & seen
        for m in range(ref.shape[0]):
            if use[:, m].sum() >= 3:
                ref[m] = np.median(local[use[:, m], m], axis=0)
        # A marker that slides on the segment (or is mislabeled) in some frames weighs less
        # there (Cauchy weights on its distance from the rigid layout).
        err = np.linalg.norm(local - ref, axis=2)
        w = np.where(seen, 1.0 / (1.0 + (np.nan_to_num(err) / _CLUSTER_SCALE_M) ** 2), 0.0)
    ref = ref @ _symmetric_turn(ref, mid, pairs).T
    rot, t, ok = kabsch(ref, obs_m, w)
    return _Frame(rot, t, ok), ref


def _pinned_frame(ref_m: np.ndarray, obs_m: np.ndarray, origin_m: np.ndarray,
                  origin_ok: np.ndarray) -> tuple[_Frame, np.ndarray]:
    """Frames turning about a known joint (origin) that best carry ref onto the markers."""
    rel = obs_m - origin_m[:, None, :]
    w = (np.isfinite(rel).all(axis=2) & origin_ok[:, None]).astype(float)
    ref = ref_m.copy()
    for _ in range(2):
        rot, _, ok = kabsch(ref, rel, w, with_translation=False)
        local = np.einsum("tji,tmj->tmi", rot, rel)
        use = ok[:, None] & (w > 0)
        for m in range(ref.shape[0]):
            if use[:, m].sum() >= 3:
                ref[m] = local[use[:, m], m].mean(axis=0)
    rot, _, ok = kabsch(ref, rel, w, with_translation=False)
    return _Frame(rot, origin_m.copy(), ok & origin_ok), ref


def _to_frame(frame: _Frame, points_m: np.ndarray) -> np.ndarray:
    """World points (T, K, 3) in the frame's coordinates."""
    return np.einsum("tji,tkj->tki", frame.rot, points_m - frame.origin[:, None, :])


def _from_frame(frame: _Frame, local_m: np.ndarray) -> np.ndarray:
    """A point fixed in the frame (3,) -> its world positions (T, 3)."""
    return frame.origin + np.einsum("tij,j->ti", frame.rot, local_m)


def _anchored(joint_rest: np.ndarray, markers_rest: np.ndarray, markers_actor: np.ndarray,
              default: np.ndarray) -> np.ndarray:
    """The template's joint placed relative to the actor's nearest markers: each marker
    within 1.5 times the nearest distance (in the template) predicts the joint as its actor
    position plus the template's marker-to-joint vector; the predictions are averaged."""
    if markers_rest.shape[0] == 0:
        return default
    dist = np.linalg.norm(markers_rest - joint_rest, axis=1)
    near = dist <= 1.5 * dist.min() + 1e-9
    return np.mean(markers_actor[near] + (joint_rest - markers_rest[near]), axis=0)


# --- the walk down the tree -----------------------------------------------------------------------

def overall_scale(top: Topology, template_landmarks_m: np.ndarray, markers_m: np.ndarray,
                  markers: Sequence[int] | None = None) -> float:
    """Median ratio of the actor's marker distances to the template's, over marker pairs on one
    segment (1.0 when no segment has two markers)."""
    ratios = []
    for s in range(top.n_segments):
        idx = [m for m in (range(top.n_markers) if markers is None else markers)
               if top.marker_segments[m] == s]
        for i, a in enumerate(idx):
            for b in idx[i + 1:]:
                d0 = float(np.linalg.norm(template_landmarks_m[a] - template_landmarks_m[b]))
                d = np.linalg.norm(markers_m[:, a] - markers_m[:, b], axis=1)
                d = d[np.isfinite(d)]
                if d0 >= _MIN_PAIR_DISTANCE_M and d.size:
                    ratios.append(float(np.median(d)) / d0)
    return float(np.median(ratios)) if ratios else 1.0


def initial_guess(top: Topology, template: Skeleton, template_landmarks_m: np.ndarray,
                  markers_m: np.ndarray, rate_hz: float, *,
                  rules: dict[int, tuple[np.ndarray, str]] | None = None,
                  virtual: frozenset[int] = frozenset()) -> InitialGuess:
    """theta for `top` from the cleaned markers (model-marker order, NaN = missing).

    The steps: scale the template to the actor (`overall_scale`), frame the root, place each
    joint down the tree (`_place_joint`: its centre, then its segment's frame and hinge axis),
    re-origin the root between its legs, and pack theta.

    Args:
        top: the model.
        template: the template skeleton (unscaled); its offsets and hinge axes are the fallbacks.
        template_landmarks_m: (M, 3) the template's landmark offsets of the model markers [m].
        markers_m: (T, M, 3) cleaned marker positions [m].
        rate_hz: frame rate [Hz] (how many frames make one independent error sample).
        rules: per model segment, its joint centre from the marker set's `[joints]` rules:
            (world positions per frame (T, 3) [m], NaN where none, a description). Such a
            joint is placed there (in the ancestor's frame) instead of by the functional fit
            or the template, and has no weak directions.
        virtual: model markers that are not real markers (the rules' joint points): they are
            left out of every cluster and fit here; their landmark offsets stay 0.
    """
    frames_per_sample = max(1.0, ERROR_CORRELATION_S * rate_hz)
    real = [m for m in range(top.n_markers) if m not in virtual]
    k = overall_scale(top, template_landmarks_m, markers_m, real)
    walk = _walk(top, template, template_landmarks_m * k, markers_m, frames_per_sample, k,
                 virtual, dict(rules or {}))
    along = _mechanical_axes(walk)
    if along:
        # Placed again: those joints on their axes, and every joint below them (their frames
        # turn about the moved joints); the rest of the tree does not depend on them.
        walk.along_axis = along
        ancestors = top.ancestors()
        again: set[int] = set()
        for j in range(1, top.n_segments):
            if j not in again and any(h in ancestors[j] for h in along):
                again.update(_place_joint(walk, j))
    _reorigin_root(walk)
    return InitialGuess(_theta(walk), k, walk.methods, walk.hinge_notes, walk.weak_axes)


def _walk(top: Topology, template: Skeleton, tpl_lm: np.ndarray, markers_m: np.ndarray,
          frames_per_sample: float, k: float, virtual: frozenset[int],
          rules: dict[int, tuple[np.ndarray, str]]) -> _Walk:
    """One walk down the tree: the root framed, then every joint placed."""
    walk = _start_walk(top, template, tpl_lm, markers_m, frames_per_sample, k, virtual)
    walk.rules = rules
    _frame_root(walk)
    done: set[int] = {0}
    for j in range(1, top.n_segments):
        if j not in done:
            done.update(_place_joint(walk, j))
    return walk


def _mechanical_axes(w: _Walk) -> dict[int, tuple[np.ndarray, float]]:
    """The hinge-like leg joints of a walk (`_HINGE_LIKE_RATIO`) that a sphere fit placed (a
    segment with one or two markers, in its parent's frame), by segment: their SARA axis in the
    parent's frame and the place along it midway between the joint above (the parent's) and
    the joint below (the child's, which the walk placed after it)."""
    top = w.top
    out: dict[int, tuple[np.ndarray, float]] = {}
    lowest_m = float(w.tpl_rest[:, 2].min())  # the template's feet, below its root
    for j in range(1, top.n_segments):
        p, a = top.parents[j], w.framed_ancestor(j)
        below = [c for c in range(top.n_segments) if j in top.ancestors()[c]]
        if float(w.tpl_rest[below, 2].min()) > _LEG_REACH_FRACTION * lowest_m:
            continue  # not a leg
        kids = w.children[j]
        method = w.methods.get(top.segment_names[j])
        if (j in w.rules or a != p or a < 0 or j not in w.frames or len(kids) != 1
                or top.kinds[j] == HINGE or method is None or method.technique != "sphere"):
            continue
        c = kids[0]
        if c not in w.joint_in:
            continue
        bone_in, bone_out = w.tpl_off[j], w.tpl_off[c]
        cos = bone_in @ bone_out / max(float(np.linalg.norm(bone_in) * np.linalg.norm(bone_out)),
                                       1e-12)
        if np.arccos(np.clip(cos, -1.0, 1.0)) > _STRAIGHT_LIMB_RAD:
            continue
        fa, fj = w.frames[a], w.frames[j]
        ok = fa.ok & fj.ok
        if ok.sum() < 4:
            continue
        axis, _, ratio = sara_axis(fa.rot, fj.rot, ok)
        if ratio > _HINGE_LIKE_RATIO:
            continue
        c_frame, c_local = w.joint_in[c]
        fc = w.frames[c_frame]
        ok &= fc.ok
        below_a = _to_frame(fa, _from_frame(fc, c_local)[:, None, :])[ok, 0]
        if below_a.shape[0] < 4:
            continue
        above_a = w.joint_in[p][1] if w.joint_in[p][0] == a else np.zeros(3)
        out[j] = (axis, 0.5 * float(axis @ above_a + np.median(below_a @ axis)))
    return out


@dataclass
class _Walk:
    """What the walk down the tree knows so far (filled in joint by joint).

    Attributes:
        top: the model.
        markers_m: (T, M, 3) cleaned marker positions [m].
        frames_per_sample: capture frames per independent error sample.
        tpl_off: (S, 3) the template's joint offsets, scaled to the actor [m].
        tpl_lm: (M, 3) the template's landmark offsets, scaled [m].
        tpl_rest: (S, 3) the template's rest joint positions, scaled [m].
        tpl_rest_lm: (M, 3) the template's rest landmark positions, scaled [m].
        children: child segment indices of each segment.
        seg_markers: marker indices of each segment.
        offsets: (S, 3) the joint offsets found so far [m] (the template's until placed).
        landmarks: (M, 3) the landmark offsets found so far [m].
        hinge_axes: (H, 3) hinge axes (the template's until SARA finds them).
        hinge_index: hinge index of each segment (-1: not a hinge).
        frames: rigid frames of the segments that have one.
        joint_in: segment -> (framed ancestor A, the joint's position in A's frame [m]).
        methods: segment name -> how its joint was found.
        weak_axes: segment -> the unseen directions of its joint centre (k, 3).
        joint_world_of: better per-frame joint positions [m], by segment...
        joint_ok_of: ...and the frames where they hold.
        hinge_notes: hinge segment name -> how its axis was found.
    """

    top: Topology
    markers_m: np.ndarray
    frames_per_sample: float
    tpl_off: np.ndarray
    tpl_lm: np.ndarray
    tpl_rest: np.ndarray
    tpl_rest_lm: np.ndarray
    children: list[list[int]]
    seg_markers: list[list[int]]
    offsets: np.ndarray
    landmarks: np.ndarray
    hinge_axes: np.ndarray
    hinge_index: tuple[int, ...]
    frames: dict[int, _Frame] = field(default_factory=dict)
    joint_in: dict[int, tuple[int, np.ndarray]] = field(default_factory=dict)
    methods: dict[str, JointMethod] = field(default_factory=dict)
    weak_axes: dict[int, np.ndarray] = field(default_factory=dict)
    joint_world_of: dict[int, np.ndarray] = field(default_factory=dict)
    joint_ok_of: dict[int, np.ndarray] = field(default_factory=dict)
    hinge_notes: dict[str, str] = field(default_factory=dict)
    rules: dict[int, tuple[np.ndarray, str]] = field(default_factory=dict)
    along_axis: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)

    def framed_ancestor(self, j: int) -> int:
        """The nearest ancestor of segment j that has a frame (-1: none)."""
        a = self.top.parents[j]
        while a >= 0 and a not in self.frames:
            a = self.top.parents[a]
        return a


def _start_walk(top: Topology, template: Skeleton, tpl_lm: np.ndarray, markers_m: np.ndarray,
                frames_per_sample: float, k: float, virtual: frozenset[int] = frozenset()
                ) -> _Walk:
    """The walk's starting state: the template scaled by k, nothing placed yet."""
    tpl_off = np.array([template.segment(n).offset_m * k for n in top.segment_names])
    tpl_rest = np.zeros((top.n_segments, 3))  # the template's rest joints, scaled [m]
    for j in range(1, top.n_segments):
        tpl_rest[j] = tpl_rest[top.parents[j]] + tpl_off[j]
    tpl_rest_lm = tpl_rest[list(top.marker_segments)] + tpl_lm
    children = [[c for c in range(top.n_segments) if top.parents[c] == j]
                for j in range(top.n_segments)]
    seg_markers = [[m for m in range(top.n_markers)
                    if top.marker_segments[m] == j and m not in virtual]
                   for j in range(top.n_segments)]
    hinge_axes = np.array([template.segment(top.segment_names[j]).axis
                           for j in range(top.n_segments) if top.kinds[j] == HINGE]
                          ).reshape(-1, 3)
    return _Walk(top=top, markers_m=markers_m, frames_per_sample=frames_per_sample,
                 tpl_off=tpl_off, tpl_lm=tpl_lm, tpl_rest=tpl_rest, tpl_rest_lm=tpl_rest_lm,
                 children=children, seg_markers=seg_markers, offsets=tpl_off.copy(),
                 landmarks=tpl_lm.copy(), hinge_axes=hinge_axes, hinge_index=top.hinge_of())


def _frame_root(w: _Walk) -> None:
    """The root's cluster frame from its markers (origin at the template's root joint for now)."""
    root_idx = w.seg_markers[0]
    if len(root_idx) >= 3:
        frame, ref = _cluster_frame(w.tpl_lm[root_idx], w.markers_m[:, root_idx])
        if frame.ok.any():
            w.frames[0] = frame
            w.landmarks[root_idx] = ref
    w.joint_in[0] = (0, np.zeros(3))
    w.methods[w.top.segment_names[0]] = JointMethod(
        TEMPLATE if 0 not in w.frames else FUNCTIONAL, "root",
        "root origin at the midpoint of its two functional leg joints" if 0 in w.frames else
        "root has fewer than three markers: its frame follows the template",
        0 if 0 in w.frames else 3)


@dataclass
class _CentreFit:
    """One joint's fitted centre.

    Attributes:
        centre_a: the effective centre (mid-chain for a chain without markers) in the
            framed ancestor's frame [m].
        method: how it was found.
        owner_frame: the owner segment's frame when the fit gave one (SCoRE), else None.
        sphere_inputs: what a sphere fit ran on (local points, valid, prior, carrier, frame),
            for the hinge refit; None for SCoRE or no fit.
    """

    centre_a: np.ndarray
    method: JointMethod
    owner_frame: _Frame | None = None
    sphere_inputs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, _Frame] | None = None


def _place_joint(w: _Walk, j: int) -> list[int]:
    """Place joint j (and the chain of markerless segments it starts); returns the chain.

    A chain runs from j through segments without markers to the first one with markers (the
    owner, whose markers decide the chain's effective centre).
    """
    top = w.top
    chain = [j]
    while top.kinds[chain[-1]] in MARKERLESS:
        chain.append(w.children[chain[-1]][0])
    owner = chain[-1]
    p = top.parents[j]
    a = w.framed_ancestor(j)
    idx = w.seg_markers[owner]
    span = w.tpl_off[chain[1:]].sum(axis=0) if len(chain) > 1 else np.zeros(3)
    parent_pos = w.joint_in[p][1] if p in w.joint_in else np.zeros(3)
    prior_eff = _centre_prior(w, j, a, parent_pos, span)
    fit = _fit_centre(w, chain, a, span, prior_eff)
    if j in w.rules and len(chain) == 1 and a >= 0:
        fit = _apply_rule(w, j, a, fit)
    _place_chain(w, chain, a, parent_pos, span, prior_eff, fit)

    owner_frame = fit.owner_frame
    if owner_frame is None and a >= 0 and idx:
        owner_frame = _owner_frame(w, chain, a)
    if owner_frame is not None and top.kinds[owner] == HINGE and a >= 0:
        owner_frame = _fit_hinge(w, chain, a, parent_pos, owner_frame, fit.sphere_inputs)
    elif top.kinds[owner] == HINGE:
        w.hinge_notes[top.segment_names[owner]] = (
            "no frame for SARA (too few markers): the template's axis")
    if owner_frame is not None and owner_frame.ok.any():
        w.frames[owner] = owner_frame
        w.joint_in[owner] = (owner, np.zeros(3))
    return chain


def _apply_rule(w: _Walk, j: int, a: int, fit: _CentreFit) -> _CentreFit:
    """Joint j placed at its `[joints]` rule centre (the median of its place in the framed
    ancestor's frame), with no weak direction; the owner's frame and landmarks (from SCoRE)
    are moved to the new centre. Unchanged when the rule and the frame never coincide."""
    points, source = w.rules[j]
    fa = w.frames[a]
    ok = fa.ok & np.isfinite(points).all(axis=1)
    if ok.sum() < 1:
        return fit
    centre_a = np.median(_to_frame(_Frame(fa.rot[ok], fa.origin[ok], fa.ok[ok]),
                                   points[ok][:, None, :])[:, 0], axis=0)
    owner_frame = fit.owner_frame
    if owner_frame is not None:
        ok_o = owner_frame.ok & np.isfinite(points).all(axis=1)
        if ok_o.any():
            local = np.median(np.einsum("tji,tj->ti", owner_frame.rot[ok_o],
                                        points[ok_o] - owner_frame.origin[ok_o]), axis=0)
            idx = w.seg_markers[j]
            w.landmarks[idx] -= local
            owner_frame = _Frame(owner_frame.rot, _from_frame(owner_frame, local),
                                 owner_frame.ok)
    w.weak_axes[j] = np.zeros((0, 3))
    # The joint's world path is the rule's now (not the sphere fit's carrier), and a hinge
    # keeps this centre rather than refitting it along its axis.
    w.joint_world_of.pop(j, None)
    w.joint_ok_of.pop(j, None)
    method = JointMethod(ANATOMICAL, "rule",
                         f"{source} (over {int(ok.sum())} frames); the fit weighs it against "
                         "the motion by its uncertainty", 0, int(ok.sum()))
    return _CentreFit(centre_a, method, owner_frame, None)


def _centre_prior(w: _Walk, j: int, a: int, parent_pos: np.ndarray, span: np.ndarray
                  ) -> np.ndarray:
    """Where the template puts joint j's (effective) centre, in the ancestor's frame [m]."""
    prior_first = parent_pos + w.tpl_off[j]
    if a >= 0 and w.seg_markers[a]:
        # Anchored on the ancestor's nearest markers rather than on its joint, which may
        # itself be a guess (the template knows a clavicle's joint sits behind CLAV).
        prior_first = _anchored(w.tpl_rest[j], w.tpl_rest_lm[w.seg_markers[a]],
                                w.landmarks[w.seg_markers[a]] + w.joint_in[a][1], prior_first)
    return prior_first + span / 2.0


def _fit_centre(w: _Walk, chain: list[int], a: int, span: np.ndarray, prior_eff: np.ndarray
                ) -> _CentreFit:
    """The functional centre of the chain's joint: SCoRE when its owner has three markers or
    more, else a sphere fit; the template's where the motion does not pin it down."""
    j, owner = chain[0], chain[-1]
    idx = w.seg_markers[owner]
    if not (a >= 0 and idx):
        return _CentreFit(prior_eff, JointMethod(
            TEMPLATE, "none", "no framed ancestor: template proportions",
            weak_axes=tuple(tuple(r) for r in np.eye(3).tolist())))
    owner_frame = None
    sphere_inputs = None
    if len(idx) >= 3:
        centre_a, weak, used, owner_frame = _score_fit(w, a, idx, span, prior_eff)
        technique = "score"
    else:
        centre_a, weak, used, sphere_inputs = _sphere_fit(w, chain, a, prior_eff)
        technique = "sphere"
    n_weak = weak.shape[0]
    kind = (FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE, TEMPLATE, TEMPLATE)[n_weak]
    if kind == TEMPLATE:
        centre_a = prior_eff
        weak = np.eye(3)
    on_mechanical_axis = j in w.along_axis and len(chain) == 1
    if on_mechanical_axis:
        # Placed by the convention along its axis, and held there by the fit like an unseen
        # direction (the motion of a hinge says nothing about it).
        axis, place = w.along_axis[j]
        centre_a = centre_a + (place - axis @ centre_a) * axis
        basis, sv, _ = np.linalg.svd(np.vstack([weak, axis[None, :]]).T, full_matrices=False)
        weak = basis[:, sv > 1e-6].T
    if len(chain) == 1:
        w.weak_axes[j] = weak
    detail = {FUNCTIONAL: f"{technique} fit over {used} samples",
              FUNCTIONAL_AXIS_FROM_TEMPLATE:
                  f"{technique} fit over {used} samples; the motion pins the centre "
                  "in two directions only (to 1 cm), the third is the template's",
              TEMPLATE: f"too little range of motion for a {technique} fit "
                        f"({n_weak} of 3 directions unseen): template proportions "
                        "scaled to the actor"}[kind]
    if on_mechanical_axis:
        detail += ("; along the axis it turns about (it moves like a hinge), midway between "
                   "the joints above and below it (the limb's mechanical axis)")
    method = JointMethod(kind, technique, detail, n_weak, used,
                         tuple(tuple(float(v) for v in row) for row in weak))
    return _CentreFit(centre_a, method, owner_frame, sphere_inputs)


def _score_fit(w: _Walk, a: int, idx: list[int], span: np.ndarray, prior_eff: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, int, _Frame]:
    """SCoRE between the ancestor's frame and the owner's cluster frame; sets the owner's
    landmarks. Returns (centre in the ancestor's frame, weak axes, samples used, the owner's
    frame with its origin at its joint)."""
    fa = w.frames[a]
    fo, ref = _cluster_frame(w.tpl_lm[idx], w.markers_m[:, idx])
    valid = fa.ok & fo.ok
    prior_b = -span / 2.0  # the owner's cluster origin sits at its joint
    c_a, c_b, weak, used = score_centre(fa.rot, fa.origin, fo.rot, fo.origin, valid, prior_eff,
                                        prior_b, w.frames_per_sample)
    owner_local_joint = c_b + span / 2.0
    owner_frame = _Frame(fo.rot, _from_frame(fo, owner_local_joint), fo.ok)
    w.landmarks[idx] = ref - owner_local_joint
    return c_a, weak, used, owner_frame


def _sphere_fit(w: _Walk, chain: list[int], a: int, prior_eff: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, int,
                           tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, _Frame]]:
    """A sphere fit of the owner's one or two markers in the ancestor's frame. Returns (centre
    in the ancestor's frame, weak axes, samples used, the fit's inputs)."""
    owner = chain[-1]
    p = w.top.parents[chain[0]]
    idx = w.seg_markers[owner]
    fa = w.frames[a]
    # When the parent has no frame but one marker (a clavicle's acromion marker), the joint
    # moves with that marker far more than with the ancestor: fit in the ancestor's
    # orientation carried along by the parent's marker.
    carrier = np.zeros(3)
    fit_frame = fa
    if p != a and len(w.seg_markers[p]) == 1:
        pm = w.markers_m[:, w.seg_markers[p][0]]
        pm_ok = np.isfinite(pm).all(axis=1) & fa.ok
        if pm_ok.sum() >= 4:
            carrier = _to_frame(fa, pm[:, None, :])[pm_ok, 0].mean(axis=0)
            fit_frame = _Frame(fa.rot, np.where(pm_ok[:, None], pm, 0.0), pm_ok)
    local = _to_frame(fit_frame, w.markers_m[:, idx])
    valid = np.isfinite(local).all(axis=2) & fit_frame.ok[:, None]
    centre_f, weak, used = sphere_centre(local, valid, prior_eff - carrier, w.frames_per_sample)
    sphere_inputs = (local, valid, prior_eff - carrier, carrier, fit_frame)
    if fit_frame is not fa:
        w.joint_world_of[owner] = _from_frame(fit_frame, centre_f)
        w.joint_ok_of[owner] = fit_frame.ok
    return centre_f + carrier, weak, used, sphere_inputs


def _place_chain(w: _Walk, chain: list[int], a: int, parent_pos: np.ndarray, span: np.ndarray,
                 prior_eff: np.ndarray, fit: _CentreFit) -> None:
    """Offsets, joint positions and methods of the chain's joints from its fitted centre (the
    joints between split evenly at template proportions)."""
    top = w.top
    j, owner = chain[0], chain[-1]
    p = top.parents[j]
    centre_a = fit.centre_a
    method = fit.method
    if len(chain) > 1:
        # The joints of a chain without markers (the spine, the neck) lie on the
        # mid-sagittal plane: their sideways place is the template's, here and in the fit.
        centre_a = centre_a.copy()
        centre_a[1] = prior_eff[1]
        for c in chain:
            w.weak_axes[c] = _LATERAL
    first = centre_a - span / 2.0
    w.offsets[j] = first - parent_pos
    w.joint_in[j] = (a, first)
    w.methods[top.segment_names[j]] = method
    for i, c in enumerate(chain[1:], start=1):
        w.offsets[c] = w.tpl_off[c]
        w.joint_in[c] = (a, first + w.tpl_off[chain[1:i + 1]].sum(axis=0))
        w.methods[top.segment_names[c]] = method
    for c in chain[:-1]:
        w.methods[top.segment_names[c]] = JointMethod(
            SPLIT, method.technique,
            f"no markers on {top.segment_names[c]!r}: the {method.technique} centre of "
            f"{top.segment_names[p]!r}-{top.segment_names[owner]!r} split evenly at "
            "template proportions", method.weak_directions, method.samples_used)
    if len(chain) > 1:
        w.methods[top.segment_names[owner]] = w.methods[top.segment_names[chain[0]]]


def _owner_frame(w: _Walk, chain: list[int], a: int) -> _Frame | None:
    """The owner's frame, now that its joint is known: turning about the joint when it has two
    markers or more; otherwise no frame, and each landmark its mean place relative to the joint
    in the ancestor's frame."""
    owner = chain[-1]
    idx = w.seg_markers[owner]
    joint_world = w.joint_world_of.get(owner, _from_frame(w.frames[a], w.joint_in[owner][1]))
    joint_ok = w.joint_ok_of.get(owner, w.frames[a].ok)
    if len(idx) >= 2 and len(chain) == 1:
        owner_frame, ref = _pinned_frame(w.tpl_lm[idx], w.markers_m[:, idx], joint_world,
                                         joint_ok)
        w.landmarks[idx] = ref
        return owner_frame
    # One marker (or a tied chain without a cluster): no frame; the landmark is its mean place
    # in the ancestor frame, relative to the joint.
    local = _to_frame(w.frames[a], w.markers_m[:, idx])
    for i, m in enumerate(idx):
        ok = np.isfinite(local[:, i]).all(axis=1) & w.frames[a].ok
        if ok.any():
            w.landmarks[m] = local[ok, i].mean(axis=0) - w.joint_in[owner][1]
    return None


def _fit_hinge(w: _Walk, chain: list[int], a: int, parent_pos: np.ndarray, owner_frame: _Frame,
               sphere_inputs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, _Frame]
               | None) -> _Frame:
    """The hinge owner's SARA axis and its frame turned only about it; sets the axis, its note
    and the owner's landmarks in that frame. Returns the hinge frame."""
    owner = chain[-1]
    idx = w.seg_markers[owner]
    h = w.hinge_index[owner]
    owner_frame, axis, note = _hinge_frame(w.frames[a], owner_frame, w.hinge_axes[h])
    if sphere_inputs is not None and len(chain) == 1 and len(idx) >= 2:
        owner_frame, axis, note = _refit_hinge_centre(w, chain[0], a, parent_pos, axis,
                                                      sphere_inputs)
    w.hinge_axes[h] = axis
    w.hinge_notes[w.top.segment_names[owner]] = note
    local = np.einsum("tji,tmj->tmi", owner_frame.rot,
                      w.markers_m[:, idx] - owner_frame.origin[:, None, :])
    for i, m in enumerate(idx):
        ok = np.isfinite(local[:, i]).all(axis=1) & owner_frame.ok
        if ok.any():
            w.landmarks[m] = local[ok, i].mean(axis=0)
    return owner_frame


def _refit_hinge_centre(w: _Walk, j: int, a: int, parent_pos: np.ndarray, axis: np.ndarray,
                        sphere_inputs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                             _Frame]) -> tuple[_Frame, np.ndarray, str]:
    """A hinge's centre along its axis is only a convention: fit it across the SARA axis
    alone, take the template's place along it, and redo the frames. Returns (hinge frame,
    axis, note)."""
    idx = w.seg_markers[j]
    local, valid, prior_f, carrier, fit_frame = sphere_inputs
    centre_f, weak, used = sphere_centre(local, valid, prior_f, w.frames_per_sample,
                                         fixed_axes=axis[None, :])
    first = centre_f + carrier
    w.offsets[j] = first - parent_pos
    w.joint_in[j] = (a, first)
    w.weak_axes[j] = weak
    w.methods[w.top.segment_names[j]] = JointMethod(
        FUNCTIONAL_AXIS_FROM_TEMPLATE, "sphere",
        f"sphere fit across the hinge axis over {used} samples; along the axis "
        "(a convention for a hinge) the template's place", 1, used,
        (tuple(float(v) for v in axis),))
    world = _from_frame(fit_frame, centre_f)
    pinned, _ = _pinned_frame(w.landmarks[idx], w.markers_m[:, idx], world, fit_frame.ok)
    return _hinge_frame(w.frames[a], pinned, axis)


def _reorigin_root(w: _Walk) -> None:
    """Re-origin the root at the midpoint of its mirrored leg joints (the template's
    convention)."""
    top = w.top
    legs = [c for c in w.children[0] if top.segment_names[c].startswith(("l_", "r_"))]
    pairs = {top.segment_names[c][2:] for c in legs}
    if 0 in w.frames and len(legs) == 2 and len(pairs) == 1:
        shift = w.offsets[legs].mean(axis=0)
        for c in w.children[0]:
            w.offsets[c] = w.offsets[c] - shift
        w.landmarks[w.seg_markers[0]] -= shift
    elif 0 in w.frames:
        w.methods[top.segment_names[0]] = JointMethod(
            FUNCTIONAL, "root", "root origin where the template puts it relative to its markers",
            0)


def _theta(w: _Walk) -> np.ndarray:
    """theta packed from the walk's offsets, hinge axes and landmarks."""
    top = w.top
    theta = np.zeros(top.n_theta)
    for j in range(1, top.n_segments):
        theta[top.offset_slot(j): top.offset_slot(j) + 3] = w.offsets[j]
    for h in range(top.n_hinges):
        theta[top.axis_slot(h): top.axis_slot(h) + 3] = w.hinge_axes[h]
    for m in range(top.n_markers):
        theta[top.landmark_slot(m): top.landmark_slot(m) + 3] = w.landmarks[m]
    return theta


def _hinge_frame(parent: _Frame, child: _Frame, template_axis: np.ndarray
                 ) -> tuple[_Frame, np.ndarray, str]:
    """The child's frame turned only about the SARA axis from the parent's frame."""
    valid = parent.ok & child.ok
    if valid.sum() < 4:
        return child, template_axis, "too few frames for SARA: the template's axis"
    a_p, _, ratio = sara_axis(parent.rot, child.rot, valid)
    if a_p @ template_axis < 0:
        a_p = -a_p
    rel = np.einsum("tji,tjk->tik", parent.rot, child.rot)
    angle = hinge_angle_rad(rel, a_p)
    rot = parent.rot @ so3_exp(angle[:, None] * a_p)
    note = (f"SARA axis over {int(valid.sum())} frames (off-axis motion ratio {ratio:.3f})")
    return _Frame(rot, child.origin, valid), a_p, note
