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

Where the range of motion does not fix a centre in some direction (a knee that only flexes
fixes nothing along its axis; a clavicle barely moves), that direction comes from the template
scaled to the actor; with two or three such directions the joint falls back to the template.
Segments without markers between two with markers (lumbar, neck) get the functional centre of
the pair, split evenly at template proportions (see `_model` for why they turn together).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from estimate._frames import hinge_angle_rad, kabsch, so3_exp
from estimate._model import HINGE, MARKERLESS, Topology
from mocap.skeleton import Skeleton

# A sphere fit sees a direction of the centre when the markers' positions spread at least
# this much along it [m] (standard deviation). Along the line from the centre to a marker the
# spread is only the arc's sagitta, so a small range of motion (a clavicle, a wrist seen by
# one finger marker) leaves that direction to noise and soft tissue, which are ~5 mm.
MIN_SPREAD_M = 0.01
# SCoRE sees a direction when the motion turns about the others by at least this much
# (standard deviation of the relative rotation [rad], ~5 deg).
MIN_ROTATION_STD_RAD = 0.08
# SCoRE's ridge toward the template, as a fraction of the information at that threshold: weak
# directions stay at the template, well-seen ones move by a negligible fraction.
_RIDGE_FRACTION = 0.1
# Frames whose residual exceeds this many times the median (and 1 cm) are dropped in the
# second pass of each least-squares fit (mislabeled markers, swaps).
_OUTLIER_FACTOR = 3.0
_OUTLIER_FLOOR_M = 0.01
# Scale of the Cauchy weights of the robust cluster fit [m]: a marker this far from its place
# in the rigid layout weighs half.
_CLUSTER_SCALE_M = 0.01
# Marker pairs on one segment closer than this in the template say little about the scale.
_MIN_PAIR_DISTANCE_M = 0.04

FUNCTIONAL = "functional"
FUNCTIONAL_AXIS_FROM_TEMPLATE = "functional, along one axis from the template"
TEMPLATE = "template"
SPLIT = "functional pair centre split at template proportions"


@dataclass(frozen=True)
class JointMethod:
    """How a joint's initial centre was found.

    Attributes:
        method: FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE, TEMPLATE or SPLIT.
        technique: "score", "sphere", "root", or "none".
        detail: a sentence for the report.
        weak_directions: directions of the centre the motion did not pin down better than
            the template prior (0-3).
        samples_used: marker samples (sphere) or capture frames (SCoRE) the fit used.
    """

    method: str
    technique: str
    detail: str
    weak_directions: int = 3
    samples_used: int = 0

    @property
    def fell_back(self) -> bool:
        return self.method != FUNCTIONAL


@dataclass(frozen=True)
class InitialGuess:
    """theta (see `_model`), the overall scale of the actor against the template, how each
    joint was found, and hinge axis notes."""

    theta: np.ndarray
    scale: float
    joints: dict[str, JointMethod]
    hinge_axes: dict[str, str]


@dataclass
class _Frame:
    rot: np.ndarray  # (T, 3, 3)
    origin: np.ndarray  # (T, 3) world position of the frame origin
    ok: np.ndarray  # (T,) bool


# --- least-squares building blocks --------------------------------------------------------------

def sphere_centre(points_m: np.ndarray, valid: np.ndarray, prior_m: np.ndarray
                  ) -> tuple[np.ndarray, int, int]:
    """Centre of the spheres that each of K markers moves on, in a parent frame.

    Each sample gives 2 x.c + d_k = |x|^2 (d_k per marker), linear in the centre c. In the
    eigenbasis of the normal equations the directions decouple: the ones the markers spread
    along by `MIN_SPREAD_M` or more come from the data, the others from the template prior.

    Args:
        points_m: (T, K, 3) marker positions in the parent frame [m].
        valid: (T, K) bool, usable samples.
        prior_m: (3,) the template's centre [m].

    Returns:
        centre (3,) [m], number of directions left to the prior (0-3), samples used.
    """
    prior_m = np.asarray(prior_m, dtype=float)
    keep = valid.copy()
    centre = prior_m.copy()
    n_weak = 3
    for pass_ in range(2):
        info = np.zeros((3, 3))
        rhs = np.zeros(3)
        n_used = 0
        for k in range(points_m.shape[1]):
            x = points_m[keep[:, k], k]
            if x.shape[0] < 4:
                continue
            xc = x - x.mean(axis=0)
            q = np.einsum("ti,ti->t", x, x)
            info += 4.0 * xc.T @ xc
            rhs += 2.0 * xc.T @ (q - q.mean())
            n_used += x.shape[0]
        if n_used == 0:
            return prior_m.copy(), 3, 0
        lam, vec = np.linalg.eigh(info)
        seen = np.sqrt(np.clip(lam, 0.0, None) / (4.0 * n_used)) >= MIN_SPREAD_M
        n_weak = int(np.sum(~seen))
        coef = vec.T @ prior_m
        coef[seen] = (vec[:, seen].T @ rhs) / lam[seen]
        centre = vec @ coef
        if pass_ == 1:
            break
        # Second pass without the samples whose distance from the centre is off.
        dist = np.linalg.norm(points_m - centre, axis=2)
        new_keep = valid.copy()
        for k in range(points_m.shape[1]):
            d = dist[valid[:, k], k]
            if d.size:
                dev = np.abs(d - np.median(d))
                lim = max(_OUTLIER_FACTOR * 1.4826 * np.median(dev), _OUTLIER_FLOOR_M)
                new_keep[valid[:, k], k] = dev <= lim
        keep = new_keep
    return centre, n_weak, int(keep.sum())


def score_centre(rot_a: np.ndarray, org_a: np.ndarray, rot_b: np.ndarray, org_b: np.ndarray,
                 valid: np.ndarray, prior_a_m: np.ndarray, prior_b_m: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """SCoRE: the point fixed in frame a and in frame b.

    Solves R_a c_a + o_a = R_b c_b + o_b in the least-squares sense over valid frames, with a
    ridge toward the template (see `_RIDGE_FRACTION`).

    Returns:
        c_a (3,), c_b (3,) [m], number of directions about which the motion turns less than
        `MIN_ROTATION_STD_RAD` (those stay near the template), frames used.
    """
    keep = valid.copy()
    prior = np.concatenate([prior_a_m, prior_b_m])
    x = prior.copy()
    n_weak = 3
    for pass_ in range(2):
        n = int(keep.sum())
        if n < 4:
            return prior_a_m.copy(), prior_b_m.copy(), 3, n
        ra, rb = rot_a[keep], rot_b[keep]
        a = np.concatenate([ra, -rb], axis=2)  # (n, 3, 6)
        b = org_b[keep] - org_a[keep]
        ata = np.einsum("tki,tkj->ij", a, a)
        atb = np.einsum("tki,tk->i", a, b)
        # Information on c_a once c_b is eliminated: n (I - M M^T), M = mean R_a^T R_b; its
        # eigenvalues / n are the squared angular spreads of the relative rotation.
        m = np.einsum("tki,tkj->ij", ra, rb) / n
        spread = np.sqrt(np.clip(np.linalg.eigvalsh(np.eye(3) - m @ m.T), 0.0, None))
        n_weak = int(np.sum(spread < MIN_ROTATION_STD_RAD))
        mu = _RIDGE_FRACTION * MIN_ROTATION_STD_RAD**2 * n
        x = np.linalg.solve(ata + mu * np.eye(6), atb + mu * prior)
        if pass_ == 1:
            break
        res = np.linalg.norm(np.einsum("tki,i->tk", a, x) - b, axis=1)
        lim = max(_OUTLIER_FACTOR * np.median(res), _OUTLIER_FLOOR_M)
        new_keep = valid.copy()
        new_keep[np.flatnonzero(keep)[res > lim]] = False
        keep = new_keep
    return x[:3], x[3:], n_weak, int(keep.sum())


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

def overall_scale(top: Topology, template_landmarks_m: np.ndarray, markers_m: np.ndarray
                  ) -> float:
    """Median ratio of the actor's marker distances to the template's, over marker pairs on one
    segment (1.0 when no segment has two markers)."""
    ratios = []
    for s in range(top.n_segments):
        idx = [m for m in range(top.n_markers) if top.marker_segments[m] == s]
        for i, a in enumerate(idx):
            for b in idx[i + 1:]:
                d0 = float(np.linalg.norm(template_landmarks_m[a] - template_landmarks_m[b]))
                d = np.linalg.norm(markers_m[:, a] - markers_m[:, b], axis=1)
                d = d[np.isfinite(d)]
                if d0 >= _MIN_PAIR_DISTANCE_M and d.size:
                    ratios.append(float(np.median(d)) / d0)
    return float(np.median(ratios)) if ratios else 1.0


def initial_guess(top: Topology, template: Skeleton, template_landmarks_m: np.ndarray,
                  markers_m: np.ndarray) -> InitialGuess:
    """theta for `top` from the cleaned markers (model-marker order, NaN = missing).

    Args:
        top: the model.
        template: the template skeleton (unscaled); its offsets and hinge axes are the fallbacks.
        template_landmarks_m: (M, 3) the template's landmark offsets of the model markers [m].
        markers_m: (T, M, 3) cleaned marker positions [m].
    """
    k = overall_scale(top, template_landmarks_m, markers_m)
    tpl_off = np.array([template.segment(n).offset_m * k for n in top.segment_names])
    tpl_lm = template_landmarks_m * k
    tpl_rest = np.zeros((top.n_segments, 3))  # the template's rest joints, scaled [m]
    for j in range(1, top.n_segments):
        tpl_rest[j] = tpl_rest[top.parents[j]] + tpl_off[j]
    tpl_rest_lm = tpl_rest[list(top.marker_segments)] + tpl_lm
    children = [[c for c in range(top.n_segments) if top.parents[c] == j]
                for j in range(top.n_segments)]
    seg_markers = [[m for m in range(top.n_markers) if top.marker_segments[m] == j]
                   for j in range(top.n_segments)]
    frames: dict[int, _Frame] = {}
    joint_in: dict[int, tuple[int, np.ndarray]] = {}  # j -> (framed ancestor A, position in A)
    offsets = tpl_off.copy()
    landmarks = tpl_lm.copy()
    methods: dict[str, JointMethod] = {}
    joint_world_of: dict[int, np.ndarray] = {}  # better per-frame joint positions, by segment
    joint_ok_of: dict[int, np.ndarray] = {}
    hinge_axes = np.array([template.segment(top.segment_names[j]).axis
                           for j in range(top.n_segments) if top.kinds[j] == HINGE]
                          ).reshape(-1, 3)
    hinge_notes: dict[str, str] = {}
    hinge_index = top.hinge_of()

    def framed_ancestor(j: int) -> int:
        a = top.parents[j]
        while a >= 0 and a not in frames:
            a = top.parents[a]
        return a

    # Root: cluster frame of its markers (origin at the template's root joint for now).
    root_idx = seg_markers[0]
    if len(root_idx) >= 3:
        frame, ref = _cluster_frame(tpl_lm[root_idx], markers_m[:, root_idx])
        if frame.ok.any():
            frames[0] = frame
            landmarks[root_idx] = ref
    joint_in[0] = (0, np.zeros(3))
    methods[top.segment_names[0]] = JointMethod(
        TEMPLATE if 0 not in frames else FUNCTIONAL, "root",
        "root origin at the midpoint of its two functional leg joints" if 0 in frames else
        "root has fewer than three markers: its frame follows the template")

    done: set[int] = {0}
    for j in range(1, top.n_segments):
        if j in done:
            continue
        chain = [j]
        while top.kinds[chain[-1]] in MARKERLESS:
            chain.append(children[chain[-1]][0])
        owner = chain[-1]
        p = top.parents[j]
        a = framed_ancestor(j)
        name = top.segment_names[j]
        idx = seg_markers[owner]
        span = tpl_off[chain[1:]].sum(axis=0) if len(chain) > 1 else np.zeros(3)
        # Where the template puts the (effective) centre, in the ancestor's frame.
        parent_pos = joint_in[p][1] if p in joint_in else np.zeros(3)
        prior_first = parent_pos + tpl_off[j]
        if a >= 0 and seg_markers[a]:
            # Anchored on the ancestor's nearest markers rather than on its joint, which may
            # itself be a guess (the template knows a clavicle's joint sits behind CLAV).
            prior_first = _anchored(tpl_rest[j], tpl_rest_lm[seg_markers[a]],
                                    landmarks[seg_markers[a]] + joint_in[a][1], prior_first)
        prior_eff = prior_first + span / 2.0
        centre_a = prior_eff
        method = JointMethod(TEMPLATE, "none", "no framed ancestor: template proportions")
        owner_frame: _Frame | None = None
        owner_local_joint: np.ndarray | None = None
        if a >= 0 and idx:
            fa = frames[a]
            if len(idx) >= 3:
                fo, ref = _cluster_frame(tpl_lm[idx], markers_m[:, idx])
                valid = fa.ok & fo.ok
                prior_b = -span / 2.0  # the owner's cluster origin sits at its joint
                c_a, c_b, n_weak, used = score_centre(fa.rot, fa.origin, fo.rot, fo.origin,
                                                      valid, prior_eff, prior_b)
                centre_a = c_a
                owner_local_joint = c_b + span / 2.0
                owner_frame = _Frame(fo.rot, _from_frame(fo, owner_local_joint), fo.ok)
                landmarks[idx] = ref - owner_local_joint
                technique = "score"
            else:
                # When the parent has no frame but one marker (a clavicle's acromion marker),
                # the joint moves with that marker far more than with the ancestor: fit in the
                # ancestor's orientation carried along by the parent's marker.
                carrier = np.zeros(3)
                fit_frame = fa
                if p != a and len(seg_markers[p]) == 1:
                    pm = markers_m[:, seg_markers[p][0]]
                    pm_ok = np.isfinite(pm).all(axis=1) & fa.ok
                    if pm_ok.sum() >= 4:
                        carrier = _to_frame(fa, pm[:, None, :])[pm_ok, 0].mean(axis=0)
                        fit_frame = _Frame(fa.rot, np.where(pm_ok[:, None], pm, 0.0), pm_ok)
                local = _to_frame(fit_frame, markers_m[:, idx])
                valid = np.isfinite(local).all(axis=2) & fit_frame.ok[:, None]
                centre_f, n_weak, used = sphere_centre(local, valid, prior_eff - carrier)
                centre_a = centre_f + carrier
                if fit_frame is not fa:
                    joint_world_of[owner] = _from_frame(fit_frame, centre_f)
                    joint_ok_of[owner] = fit_frame.ok
                technique = "sphere"
            kind = (FUNCTIONAL, FUNCTIONAL_AXIS_FROM_TEMPLATE, TEMPLATE, TEMPLATE)[n_weak]
            if kind == TEMPLATE:
                centre_a = prior_eff
            detail = {FUNCTIONAL: f"{technique} fit over {used} samples",
                      FUNCTIONAL_AXIS_FROM_TEMPLATE:
                          f"{technique} fit over {used} samples; the motion pins the centre "
                          "in two directions only, the third is the template's",
                      TEMPLATE: f"too little range of motion for a {technique} fit "
                                f"({n_weak} of 3 directions unseen): template proportions "
                                "scaled to the actor"}[kind]
            method = JointMethod(kind, technique, detail, n_weak, used)
        first = centre_a - span / 2.0
        offsets[j] = first - parent_pos
        joint_in[j] = (a, first)
        methods[name] = method
        for i, c in enumerate(chain[1:], start=1):
            offsets[c] = tpl_off[c]
            joint_in[c] = (a, first + tpl_off[chain[1:i + 1]].sum(axis=0))
            methods[top.segment_names[c]] = method
        for c in chain[:-1]:
            methods[top.segment_names[c]] = JointMethod(
                SPLIT, method.technique,
                f"no markers on {top.segment_names[c]!r}: the {method.technique} centre of "
                f"{top.segment_names[p]!r}-{top.segment_names[owner]!r} split evenly at "
                "template proportions", method.weak_directions, method.samples_used)
        if len(chain) > 1:
            methods[top.segment_names[owner]] = methods[top.segment_names[chain[0]]]
        done.update(chain)

        # The owner's frame, now that its joint is known.
        if owner_frame is None and a >= 0 and idx:
            joint_world = joint_world_of.get(owner, _from_frame(frames[a], joint_in[owner][1]))
            joint_ok = joint_ok_of.get(owner, frames[a].ok)
            if len(idx) >= 2 and len(chain) == 1:
                owner_frame, ref = _pinned_frame(tpl_lm[idx], markers_m[:, idx], joint_world,
                                                 joint_ok)
                landmarks[idx] = ref
            else:
                # One marker (or a tied chain without a cluster): no frame; the landmark is
                # its mean place in the ancestor frame, relative to the joint.
                local = _to_frame(frames[a], markers_m[:, idx])
                for i, m in enumerate(idx):
                    ok = np.isfinite(local[:, i]).all(axis=1) & frames[a].ok
                    if ok.any():
                        landmarks[m] = local[ok, i].mean(axis=0) - joint_in[owner][1]
        if owner_frame is not None and top.kinds[owner] == HINGE and a >= 0:
            owner_frame, axis, note = _hinge_frame(frames[a], owner_frame,
                                                   hinge_axes[hinge_index[owner]])
            hinge_axes[hinge_index[owner]] = axis
            hinge_notes[top.segment_names[owner]] = note
            local = np.einsum("tji,tmj->tmi", owner_frame.rot,
                              markers_m[:, idx] - owner_frame.origin[:, None, :])
            for i, m in enumerate(idx):
                ok = np.isfinite(local[:, i]).all(axis=1) & owner_frame.ok
                if ok.any():
                    landmarks[m] = local[ok, i].mean(axis=0)
        elif top.kinds[owner] == HINGE:
            hinge_notes[top.segment_names[owner]] = (
                "no frame for SARA (too few markers): the template's axis")
        if owner_frame is not None and owner_frame.ok.any():
            frames[owner] = owner_frame
            joint_in[owner] = (owner, np.zeros(3))

    # Re-origin the root at the midpoint of its mirrored leg joints (the template's convention).
    legs = [c for c in children[0] if top.segment_names[c].startswith(("l_", "r_"))]
    pairs = {top.segment_names[c][2:] for c in legs}
    if 0 in frames and len(legs) == 2 and len(pairs) == 1:
        shift = offsets[legs].mean(axis=0)
        for c in children[0]:
            offsets[c] = offsets[c] - shift
        landmarks[seg_markers[0]] -= shift
    elif 0 in frames:
        methods[top.segment_names[0]] = JointMethod(
            FUNCTIONAL, "root", "root origin where the template puts it relative to its markers")

    theta = np.zeros(top.n_theta)
    for j in range(1, top.n_segments):
        theta[top.offset_slot(j): top.offset_slot(j) + 3] = offsets[j]
    for h in range(top.n_hinges):
        theta[top.axis_slot(h): top.axis_slot(h) + 3] = hinge_axes[h]
    for m in range(top.n_markers):
        theta[top.landmark_slot(m): top.landmark_slot(m) + 3] = landmarks[m]
    return InitialGuess(theta, k, methods, hinge_notes)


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
