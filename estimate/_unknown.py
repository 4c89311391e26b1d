"""Starting offsets for markers the template does not know, from where the data puts them.

A marker set may name markers the template skeleton has no landmark for (another lab's
names, a cluster on a thigh wand). Their landmark offsets must still start near the truth: a
segment's cluster frame is fitted onto the layout of its markers, and markers that all start
at one point give no frame. The data say where they are relative to each other; the template
says where the segments are at rest. In one reference frame of the capture (the static trial
when there is one: standing is the rest pose of the legs and trunk; else the frame that sees
the most markers; for a subject lying there, the most upright frame that sees nearly as many)
the subject is taken to stand as the template does, turned by its heading (or, when even that
frame's trunk leans more than 45 deg, turned to lie along the trunk):

- the heading (which way the body faces) from the markers named as left/right pairs (LASI and
  RASI, L.Knee and R.Knee, LeftHip and RightHip: the left one is +Y), preferring pairs on the
  root segment; without pairs, from the direction the root travels over the trial;
- the root placed so that its markers' centroid sits where the template's root landmarks
  have theirs;
- each marker's offset is then its place relative to its segment's rest joint.

This is a start only: the cluster fits, the joint-centre fits and the skeleton fit move the
offsets to where the motion puts them. Arms in a static trial hang down where the template
holds them out (a T-pose), so arm markers unknown to the template start rotated; their
segment frames and centres come from the fits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from estimate._joint_centres import _LEG_REACH_FRACTION
from mocap.draft import common_prefix
from mocap.markers import MarkerSet
from mocap.skeleton import Skeleton


def _mirror_name(name: str) -> str | None:
    """The right-side name of a left-side marker name (None when it does not look left)."""
    for left, right in (("Left", "Right"), ("left", "right"), ("LEFT", "RIGHT")):
        if name.startswith(left):
            return right + name[len(left):]
        if name.endswith(left):
            return name[: -len(left)] + right
    for left, right in (("L_", "R_"), ("l_", "r_"), ("L.", "R."), ("l.", "r.")):
        if name.startswith(left):
            return right + name[len(left):]
    for left, right in (("_L", "_R"), (".L", ".R"), ("_l", "_r"), (".l", ".r")):
        if name.endswith(left):
            return name[: -len(left)] + right
    if len(name) > 1 and name[0] == "L" and (name[1].isupper() or name[1].isdigit()):
        return "R" + name[1:]
    return None


def left_right_pairs(names: Sequence[str]) -> list[tuple[str, str]]:
    """Marker names that form (left, right) pairs by the usual naming conventions, after the
    prefix every name shares is trimmed (a subject letter: numediart's `LL_IAS` / `LR_IAS`)."""
    prefix = common_prefix(list(names))
    have = set(names)
    pairs = []
    for n in names:
        m = _mirror_name(n[len(prefix):])
        if m is not None and prefix + m in have and prefix + m != n:
            pairs.append((n, prefix + m))
    return pairs


# A body whose trunk leans further than this from vertical is not standing [rad].
_UPRIGHT_TILT_RAD = np.deg2rad(45.0)
# Frames seeing at least this fraction of the best-seen frame's markers may be the reference.
_WELL_SEEN_FRACTION = 0.9
# The legs' length is read from how far below the root's markers the lowest marker lies, when
# that is at least this fraction of the template's same depth (the legs are in the set); else
# the template's legs are kept.
_LEGS_SEEN_FRACTION = 0.5


def _trunk_up_z(positions_m: np.ndarray, root: Sequence[int], upper: Sequence[int]
                ) -> np.ndarray:
    """(T,) vertical component of the unit direction from the root markers' centroid to the
    upper body's (thorax and head markers); NaN where either is unseen."""
    out = np.full(positions_m.shape[0], np.nan)
    low_ok = np.isfinite(positions_m[:, list(root)]).all(axis=2).any(axis=1)
    high_ok = np.isfinite(positions_m[:, list(upper)]).all(axis=2).any(axis=1)
    ok = low_ok & high_ok
    if ok.any():
        low = np.nanmean(positions_m[ok][:, list(root)], axis=1)
        high = np.nanmean(positions_m[ok][:, list(upper)], axis=1)
        v = high - low
        n = np.linalg.norm(v, axis=1)
        out[ok] = np.where(n > 1e-6, v[:, 2] / np.maximum(n, 1e-12), np.nan)
    return out


def _reference_frame(positions_m: np.ndarray, root: Sequence[int] = (),
                     upper: Sequence[int] = ()) -> int:
    """The frame that sees the most markers; when the body lies there (its trunk leans more
    than `_UPRIGHT_TILT_RAD`), the most upright of the frames that see nearly as many."""
    seen = np.isfinite(positions_m).all(axis=2).sum(axis=1)
    best = np.flatnonzero(seen == seen.max())
    choice = int(best[len(best) // 2])
    if not root or not upper:
        return choice
    up_z = _trunk_up_z(positions_m, root, upper)
    if not np.isfinite(up_z[choice]) or up_z[choice] >= np.cos(_UPRIGHT_TILT_RAD):
        return choice
    candidates = np.flatnonzero((seen >= _WELL_SEEN_FRACTION * seen.max()) & np.isfinite(up_z))
    if candidates.size == 0:
        return choice
    return int(candidates[np.argmax(up_z[candidates])])


def _body_turn(ref: Mapping[str, np.ndarray], root_markers: Sequence[str],
               upper_markers: Sequence[str], heading: np.ndarray) -> np.ndarray:
    """The rotation that turns the template to lie as the subject does in the reference frame
    when its trunk is far from vertical there (up along the trunk, left from the heading's
    left axis made square to it); the heading alone otherwise."""
    low = [ref[n] for n in root_markers if n in ref]
    high = [ref[n] for n in upper_markers if n in ref]
    if not low or not high:
        return heading
    up = np.mean(high, axis=0) - np.mean(low, axis=0)
    if np.linalg.norm(up) < 1e-6:
        return heading
    up /= np.linalg.norm(up)
    if up[2] >= np.cos(_UPRIGHT_TILT_RAD):
        return heading
    left = heading[:, 1] - (heading[:, 1] @ up) * up
    if np.linalg.norm(left) < 1e-6:
        return heading
    left /= np.linalg.norm(left)
    return np.stack([np.cross(left, up), left, up], axis=1)


def _leg_scale(ref: Mapping[str, np.ndarray], root_markers: Sequence[str], turn: np.ndarray,
               template: Skeleton) -> float:
    """How much longer the actor's legs are than the template's, in the reference frame: the
    depth of the lowest marker below the root markers' centroid along the body's up axis, over
    the template's lowest landmark's below its root landmarks' centroid (1 where the set shows
    no legs or no root markers)."""
    root = template.segment_names[0]
    rest = template.rest_positions_m()
    tpl_root = [rest[0] + lm.offset_m for lm in template.landmarks if lm.segment == root]
    tpl_all = [rest[template.index(lm.segment)] + lm.offset_m for lm in template.landmarks]
    low = [ref[n] for n in root_markers if n in ref]
    if not tpl_root or not low or not ref:
        return 1.0
    tpl_depth = float(np.mean(tpl_root, axis=0)[2] - min(p[2] for p in tpl_all))
    centre = np.mean(low, axis=0)
    depth = float(max((centre - p) @ turn[:, 2] for p in ref.values()))
    if tpl_depth <= 0 or depth < _LEGS_SEEN_FRACTION * tpl_depth:
        return 1.0
    return depth / tpl_depth


def _legs_scaled(template: Skeleton, scale: float) -> np.ndarray:
    """The template's rest joints [m] with each leg stretched by `scale` about its hip (a leg:
    a child of the root whose joints reach below `_LEG_REACH_FRACTION` of the root's height,
    as the knees' mechanical-axis rule tells legs, and all below it)."""
    rest = template.rest_positions_m()
    parents = template.parent_indices()
    hip_of = np.full(len(rest), -1)
    for j in range(1, len(rest)):
        hip_of[j] = j if parents[j] == 0 else hip_of[parents[j]]
    out = rest.copy()
    for hip in set(hip_of[1:].tolist()):
        legs = np.flatnonzero(hip_of == hip)
        if rest[legs, 2].min() < _LEG_REACH_FRACTION * rest[0, 2]:
            out[legs] = rest[hip] + scale * (rest[legs] - rest[hip])
    return out


def _heading(ref: Mapping[str, np.ndarray], root_markers: Sequence[str],
             positions: Mapping[str, np.ndarray]) -> np.ndarray:
    """The rotation about z that turns the template (facing +X) to face like the subject."""
    for pool in (list(root_markers), list(ref)):
        pairs = [(a, b) for a, b in left_right_pairs(pool) if a in ref and b in ref]
        if pairs:
            left = np.mean([ref[a] - ref[b] for a, b in pairs], axis=0)
            left[2] = 0.0
            if np.linalg.norm(left) > 1e-6:
                y = left / np.linalg.norm(left)
                x = np.cross(y, [0.0, 0.0, 1.0])
                return np.stack([x, y, [0.0, 0.0, 1.0]], axis=1)
    # No pairs: face the way the root travels.
    tracks = [positions[n] for n in root_markers if n in positions]
    if tracks:
        centre = np.nanmean(np.stack(tracks), axis=0)
        ok = np.isfinite(centre).all(axis=1)
        if ok.sum() >= 2:
            travel = centre[ok][-1] - centre[ok][0]
            travel[2] = 0.0
            if np.linalg.norm(travel) > 0.2:
                x = travel / np.linalg.norm(travel)
                return np.stack([x, np.cross([0.0, 0.0, 1.0], x), [0.0, 0.0, 1.0]], axis=1)
    return np.eye(3)


def data_offsets(template: Skeleton, marker_set: MarkerSet, unknown: Sequence[str],
                 names: Sequence[str], positions_m: np.ndarray,
                 static_names: Sequence[str] = (), static_m: np.ndarray | None = None
                 ) -> dict[str, np.ndarray]:
    """Starting landmark offsets [m] of the `unknown` markers (see the module docstring).

    Args:
        template: the template skeleton (its rest pose and root landmarks).
        marker_set: which segment each marker is on.
        unknown: the markers to place (a subset of `names` and `static_names`).
        names, positions_m: the motion trial's markers (T, M, 3) [m].
        static_names, static_m: the static trial's, when there is one.
    """
    if static_m is not None and len(static_names):
        ref_names, ref_frames = list(static_names), static_m
    else:
        ref_names, ref_frames = list(names), positions_m
    root = template.segment_names[0]
    upper_segments = {"thorax", "head"} & set(template.segment_names)
    root_cols = [i for i, n in enumerate(ref_names)
                 if n in marker_set.names and marker_set[n].segment == root]
    upper_cols = [i for i, n in enumerate(ref_names)
                  if n in marker_set.names and marker_set[n].segment in upper_segments]
    t_ref = _reference_frame(ref_frames, root_cols, upper_cols)
    ref = {n: ref_frames[t_ref, i] for i, n in enumerate(ref_names)
           if np.isfinite(ref_frames[t_ref, i]).all()}
    # Markers the reference frame misses: their median over the frames that see them.
    for i, n in enumerate(ref_names):
        if n not in ref and np.isfinite(ref_frames[:, i]).all(axis=1).any():
            ref[n] = np.nanmedian(ref_frames[:, i], axis=0)
    root_markers = [m.name for m in marker_set.markers if m.segment == root and m.name in ref]
    upper_markers = [m.name for m in marker_set.markers
                     if m.segment in upper_segments and m.name in ref]
    tracks = {n: positions_m[:, i] for i, n in enumerate(names)}
    turn = _body_turn(ref, root_markers, upper_markers, _heading(ref, root_markers, tracks))
    rest = template.rest_positions_m()
    tpl_root = [lm.offset_m for lm in template.landmarks if lm.segment == root]
    tpl_centroid = np.mean(tpl_root, axis=0) if tpl_root else np.zeros(3)
    if root_markers:
        root_world = np.mean([ref[n] for n in root_markers], axis=0) - turn @ tpl_centroid
    else:
        root_world = np.mean(list(ref.values()), axis=0) - turn @ tpl_centroid
    # The legs as long as the actor's: the joints that the template then places anchored on
    # these markers land where the actor's are (at the template's length a shorter actor's
    # ankles sat under the floor and a drafted set's simulation missed its markers by 5 cm).
    rest = _legs_scaled(template, _leg_scale(ref, root_markers, turn, template))
    out = {}
    for name in unknown:
        if name not in ref:
            continue
        j = template.index(marker_set[name].segment)
        out[name] = turn.T @ (ref[name] - root_world) - (rest[j] - rest[0])
    return out
