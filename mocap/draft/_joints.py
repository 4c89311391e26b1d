"""Joints between rigid clusters: the point fixed in both (a sphere fit in one cluster's frame).

A cluster of three or more markers has a frame on every frame that sees three of them
(weighted Kabsch onto its median shape). The markers of a neighbouring cluster, seen from that
frame, move on spheres about the joint between the two (Kirk et al. 2005; the linear sphere
fit of Gamage and Lasenby 2002 with one radius per marker); the fit's radial residual says how
well one ball joint explains the pair, which is the cost of their edge in the cluster tree.
Two clusters without a frame (one or two markers each) are joined through their most rigid
pair: the joint is taken at that pair's midpoint and the cost is the pair's spread.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.rigid import kabsch

# Spread [m] -> the standard deviation a sphere fit's residual is compared with: the 5-95
# percentile range of a normal distribution is 3.29 standard deviations.
SPREAD_PER_SIGMA = 3.29
# Markers that move less than this [m] (RMS about their mean, in the other cluster's frame)
# give no centre: they are rigid with that cluster, and their mean stands for the joint.
STILL_M = 0.01
# A frame needs this many of its cluster's markers seen.
FRAME_MARKERS = 3
# Cost [m] added per metre that the joint lies away from the nearest marker of each side: a
# joint sits among its two bones' markers (5-20 cm away); a good sphere fit with its centre
# half a metre off is two bones away (a thigh seen from the thorax turns about the hip).
REACH_COST = 0.05


@dataclass(frozen=True)
class ClusterFrames:
    """Per-frame pose of a rigid cluster (world = R @ local + t).

    Attributes:
        rotation: (F, 3, 3).
        origin_m: (F, 3) [m].
        ok: (F,) frames that see enough of its markers.
    """

    rotation: np.ndarray
    origin_m: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class Joint:
    """The fitted joint between two clusters.

    Attributes:
        cost_m: RMS radial residual of the fit [m] (lower: a ball joint explains them better).
        centre_m: (F, 3) the joint's world position on each sampled frame [m] (NaN unseen).
    """

    cost_m: float
    centre_m: np.ndarray


def cluster_frames(positions_m: np.ndarray, members: list[int]) -> ClusterFrames | None:
    """The frames of a cluster of >= 3 markers (None for smaller ones)."""
    if len(members) < FRAME_MARKERS:
        return None
    p = positions_m[:, members]
    seen = np.isfinite(p).all(axis=2)
    full = seen.all(axis=1)
    ref_frames = p[full] if full.any() else p[seen.sum(axis=1) >= FRAME_MARKERS]
    if not len(ref_frames):
        return None
    centred = ref_frames - np.nanmean(ref_frames, axis=1, keepdims=True)
    shape = np.nanmedian(centred, axis=0)
    if not np.isfinite(shape).all():
        return None
    rot, t, ok = kabsch(shape, p, seen.astype(float))
    ok &= seen.sum(axis=1) >= FRAME_MARKERS
    return ClusterFrames(rot, t, ok)


def sphere_joint(frames: ClusterFrames, positions_m: np.ndarray, others: list[int]
                 ) -> Joint | None:
    """The joint of a cluster (its `frames`) with the markers `others` (columns)."""
    world = positions_m[:, others]  # (F, K, 3)
    local = np.einsum("fji,fkj->fki", frames.rotation, world - frames.origin_m[:, None])
    local[~frames.ok] = np.nan
    good = np.isfinite(local).all(axis=2)  # (F, K)
    if good.sum() < 10:
        return None
    pts = local[good]
    which = np.nonzero(good)[1]
    k = len(others)
    centred = pts - np.array([np.mean(pts[which == j], axis=0) if (which == j).any()
                              else np.zeros(3) for j in range(k)])[which]
    motion = float(np.sqrt(np.mean(np.sum(centred**2, axis=1))))
    if motion < STILL_M:
        centre = np.mean(pts, axis=0)
        cost = motion
    else:
        a = np.zeros((len(pts), 3 + k))
        a[:, :3] = 2.0 * pts
        a[np.arange(len(pts)), 3 + which] = 1.0
        b = np.sum(pts**2, axis=1)
        # Normal equations (3 + K unknowns; a tiny ridge keeps a hinge's line of centres
        # from making them singular).
        ata = a.T @ a
        ata[np.diag_indices_from(ata)] += 1e-9 * np.trace(ata)
        sol = np.linalg.solve(ata, a.T @ b)
        centre = sol[:3]
        dist = np.linalg.norm(pts - centre, axis=1)
        radius = np.array([np.median(dist[which == j]) if (which == j).any() else 0.0
                           for j in range(k)])
        cost = float(np.sqrt(np.mean((dist - radius[which]) ** 2)))
    world_c = np.einsum("fij,j->fi", frames.rotation, centre) + frames.origin_m
    world_c[~frames.ok] = np.nan
    return Joint(cost, world_c)


def fit_joint(positions_m: np.ndarray, spread_m: np.ndarray, a: list[int], b: list[int],
              frames: dict[int, ClusterFrames | None], ia: int, ib: int) -> Joint:
    """The joint between clusters `a` and `b` (column lists; `frames` by cluster index)."""
    fits = []
    fa, fb = frames.get(ia), frames.get(ib)
    if fa is not None:
        fits.append(sphere_joint(fa, positions_m, b))
    if fb is not None:
        fits.append(sphere_joint(fb, positions_m, a))
    good = [f for f in fits if f is not None]
    if good:
        best = min(good, key=lambda j: j.cost_m + REACH_COST * _reach_m(positions_m, a, b,
                                                                          j.centre_m))
        return Joint(best.cost_m + REACH_COST * _reach_m(positions_m, a, b, best.centre_m),
                     best.centre_m)
    sub = spread_m[np.ix_(a, b)]
    i, j = np.unravel_index(np.argmin(sub), sub.shape)
    centre = 0.5 * (positions_m[:, a[i]] + positions_m[:, b[j]])
    return Joint(float(sub[i, j]) / SPREAD_PER_SIGMA + REACH_COST * _reach_m(
        positions_m, a, b, centre), centre)


def _reach_m(positions_m: np.ndarray, a: list[int], b: list[int], centre_m: np.ndarray
             ) -> float:
    """Median distance [m] from the joint to the nearest marker of `a`, plus to `b`'s."""
    total = 0.0
    for side in (a, b):
        d = np.linalg.norm(positions_m[:, side] - centre_m[:, None], axis=2)
        near = np.nanmin(np.where(np.isnan(d), np.inf, d), axis=1)
        near = near[np.isfinite(near)]
        total += float(np.median(near)) if near.size else 1.0
    return total
