"""Rigid clusters: markers whose distances stay constant, by spectral clustering.

Kirk, O'Brien and Forsyth (2005), "Skeletal parameter estimation from optical motion capture
data": markers on one bone keep their distances, markers across a joint do not; an affinity
from the spread of each pair's distance over the trial, clustered spectrally. The number of
clusters is not known here (it depends on the lab's layout), so the clustering is the
recursive two-way normalised cut (Shi and Malik 2000) on that affinity: a group is split along
its Fiedler vector while the split's two sides move against each other clearly more than each
moves within itself. A member left far less rigid with its cluster than the cluster is within
itself then moves to the cluster it is rigid with, or stands alone (`make_rigid`).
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
    # Wherever the cuts put a marker, it stays only in a cluster it is rigid with.
    return make_rigid(spread_m, done)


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


# A member is not rigid with its group when its distances to the group's other markers
# spread more than this many times the spread within the rest of the group (medians) ...
LOOSE_RATIO = 3.0
# ... and by more than this [m]: skin over a bone and a breathing thorax keep a marker's
# distances to its bone's markers within 5-30 mm over a trial (an upper-arm wand against the
# elbow in a 2 s slice of HDM05: 35 mm); a marker across a joint that moves spreads 40 mm and
# more (c3d.org sample_04: LTOE 61 mm against LTIB, 2 mm against LFOO; sample_02: RFA3 141 mm
# against RTH2).
LOOSE_MIN_M = 0.040


def _to_rest_m(spread_m: np.ndarray, i: int, group: list[int]) -> float:
    """Median spread [m] of `i` to the other members of `group` (inf: seen with none)."""
    s = spread_m[i, [j for j in group if j != i]]
    s = s[np.isfinite(s)]
    return float(np.median(s)) if s.size else np.inf


def _typical_m(spread_m: np.ndarray, group: list[int]) -> float:
    """A group's own spread [m]: the median over its members of each one's median spread to
    the others (a minority of loose members moves each member's median little)."""
    if len(group) < 2:
        return NOISE_M
    per = np.array([_to_rest_m(spread_m, i, group) for i in group])
    per = per[np.isfinite(per)]
    return max(NOISE_M, float(np.median(per))) if per.size else NOISE_M


def loose_members(spread_m: np.ndarray, group: list[int]) -> list[tuple[int, float, float]]:
    """The members of `group` not rigid with the rest, worst first, as (column, its median
    spread to the rest [m], the rest's own spread [m], `_typical_m`).

    The worst member is taken out while it spreads more than LOOSE_RATIO times, and more than
    LOOSE_MIN_M, against the rest than the rest does within itself; groups of fewer than three
    cannot tell which member is the odd one.
    """
    rest = list(group)
    out = []
    while len(rest) >= 3:
        to_rest = [_to_rest_m(spread_m, i, rest) for i in rest]
        k = int(np.argmax(to_rest))
        i = rest[k]
        others = [j for j in rest if j != i]
        own = _typical_m(spread_m, others)
        if not (to_rest[k] > LOOSE_MIN_M and to_rest[k] > LOOSE_RATIO * own):
            break
        out.append((i, to_rest[k], own))
        rest = others
    return out


def rigid_with(spread_m: np.ndarray, i: int, groups: list[list[int]], loose_m: float = np.inf
               ) -> int | None:
    """The index of the group `i` is most rigid with (median spread to its members) among
    those it is rigid with by `loose_members`' rule and at least LOOSE_RATIO times more rigid
    than with the group it left (`loose_m`, its spread there); None when there is none."""
    best, best_s = None, np.inf
    for g, group in enumerate(groups):
        members = [j for j in group if j != i]
        if not members:
            continue
        to = _to_rest_m(spread_m, i, members + [i])
        own = _typical_m(spread_m, members)
        if np.isfinite(to) and (to <= LOOSE_MIN_M or to <= LOOSE_RATIO * own) and \
                LOOSE_RATIO * to <= loose_m and to < best_s:
            best, best_s = g, to
    return best


def make_rigid(spread_m: np.ndarray, clusters: list[list[int]]) -> list[list[int]]:
    """The clusters with every loose member (`loose_members`) moved to the cluster it is
    clearly rigid with (`rigid_with`), or made a cluster of its own for the tree to place."""
    groups = [list(c) for c in clusters]
    loose: list[tuple[int, float]] = []
    for g in groups:
        for i, to, _ in loose_members(spread_m, g):
            g.remove(i)
            loose.append((i, to))
    for i, to in loose:
        home = rigid_with(spread_m, i, groups, to)
        if home is None:
            groups.append([i])
        else:
            groups[home].append(i)
    return sorted((sorted(g) for g in groups if g), key=lambda g: g[0])
