"""Rigid clusters: markers whose distances stay constant, by spectral clustering.

Kirk, O'Brien and Forsyth (2005), "Skeletal parameter estimation from optical motion capture
data": markers on one bone keep their distances, markers across a joint do not; an affinity
from the spread of each pair's distance over the trial, clustered spectrally. The number of
clusters is not known here (it depends on the lab's layout), so the clustering is the
recursive two-way normalised cut (Shi and Malik 2000) on that affinity: a group is split along
its Fiedler vector while the split's two sides move against each other clearly more than each
moves within itself.
"""

from __future__ import annotations

import numpy as np

# Spread [m] below which a distance is taken as constant whatever the rest does: 1-2 mm of
# camera noise on both markers.
NOISE_M = 0.002
# A split is kept when the pairs across it spread at least this many times more than the
# pairs within its sides (median spreads): within a bone, skin motion; across a joint, the
# joint's turn times the markers' distance from it.
SPLIT_RATIO = 2.5
# ... and by at least this much [m] (a trial in which a joint barely moves cannot split it).
MIN_CROSS_M = 0.006
# A group whose pairs spread more than this [m] (90th percentile) is split whatever its
# sides do: soft clusters (a thorax breathing, sternum against spine) spread 10-30 mm, pairs
# across a joint that moves spread 50 mm and more.
RIGID_MAX_M = 0.030


def rigid_clusters(spread_m: np.ndarray, members: list[int] | None = None) -> list[list[int]]:
    """Markers grouped into rigid clusters (lists of column indices, each sorted).

    Args:
        spread_m: (M, M) spread of each pair's distance [m] (inf: never seen together).
        members: the columns to cluster (default all).
    """
    todo = [sorted(members if members is not None else range(spread_m.shape[0]))]
    floor = rigid_floor_m(spread_m, todo[0])
    done: list[list[int]] = []
    while todo:
        group = todo.pop()
        parts = _split(spread_m, group, floor)
        if parts is None:
            done.append(group)
        else:
            todo.extend(parts)
    return sorted(done, key=lambda g: g[0])


def rigid_floor_m(spread_m: np.ndarray, members: list[int]) -> float:
    """The trial's spread of a rigid pair [m]: the median over markers of the spread to the
    marker's most rigid partner (skin motion and noise: CMU 3-7 mm, HDM05 about 1 mm)."""
    if len(members) < 2:
        return NOISE_M
    s = spread_m[np.ix_(members, members)].copy()
    np.fill_diagonal(s, np.inf)
    best = s.min(axis=1)
    best = best[np.isfinite(best)]
    return max(NOISE_M, float(np.median(best))) if best.size else NOISE_M


def _median_within(spread_m: np.ndarray, group: list[int], floor: float) -> float:
    if len(group) < 2:
        return floor
    sub = spread_m[np.ix_(group, group)][np.triu_indices(len(group), 1)]
    sub = sub[np.isfinite(sub)]
    return max(floor, float(np.median(sub))) if sub.size else floor


def _median_across(spread_m: np.ndarray, a: list[int], b: list[int]) -> float:
    sub = spread_m[np.ix_(a, b)]
    fin = sub[np.isfinite(sub)]
    # Pairs never seen together count as moving apart.
    return float(np.median(fin)) if fin.size * 2 >= sub.size else np.inf


def _split(spread_m: np.ndarray, group: list[int], floor: float) -> list[list[int]] | None:
    """The best normalised cut of `group` in two, or None when it is one rigid body."""
    if len(group) < 2:
        return None
    s = spread_m[np.ix_(group, group)]
    fin = s[np.isfinite(s) & ~np.eye(len(group), dtype=bool)]
    scale = max(NOISE_M, float(np.percentile(fin, 25))) if fin.size else NOISE_M
    w = np.where(np.isfinite(s), np.exp(-s / scale), 0.0) + 1e-9
    np.fill_diagonal(w, 0.0)
    deg = w.sum(axis=1)
    d_half = 1.0 / np.sqrt(deg)
    lap = np.eye(len(group)) - d_half[:, None] * w * d_half[None, :]
    _, vecs = np.linalg.eigh(lap)
    fiedler = vecs[:, 1] * d_half
    order = np.argsort(fiedler, kind="stable")
    best: tuple[float, int] | None = None
    total = deg.sum()
    for k in range(1, len(group)):
        ia, ib = order[:k], order[k:]
        cut = w[np.ix_(ia, ib)].sum()
        vol_a = deg[ia].sum()
        ncut = cut / vol_a + cut / (total - vol_a)
        if best is None or ncut < best[0]:
            best = (ncut, k)
    assert best is not None
    k = best[1]
    a = sorted(group[int(i)] for i in order[:k])
    b = sorted(group[int(i)] for i in order[k:])
    across = _median_across(spread_m, a, b)
    if not fin.size or float(np.percentile(fin, 90)) > RIGID_MAX_M:
        return [a, b] if across >= MIN_CROSS_M else None
    within = max(_median_within(spread_m, a, floor), _median_within(spread_m, b, floor))
    if across >= MIN_CROSS_M and across >= SPLIT_RATIO * within:
        return [a, b]
    return None
