"""The tree of rigid clusters: a minimum spanning tree over the clusters' joint costs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.draft._joints import Joint, cluster_frames, fit_joint


@dataclass(frozen=True)
class ClusterTree:
    """Rigid clusters joined by the joints of a minimum spanning tree.

    Attributes:
        clusters: the clusters (column lists into the sampled positions).
        edges: {(a, b): Joint} for a < b, the tree's edges (cluster indices).
    """

    clusters: tuple[tuple[int, ...], ...]
    edges: dict[tuple[int, int], Joint]

    def neighbours(self, node: int) -> list[int]:
        return sorted([b for a, b in self.edges if a == node] +
                      [a for a, b in self.edges if b == node])

    def joint(self, a: int, b: int) -> Joint:
        return self.edges[(min(a, b), max(a, b))]

    def subtree(self, node: int, away_from: int) -> list[int]:
        """The nodes reached from `node` without passing `away_from` (node included)."""
        out, todo = [], [(node, away_from)]
        while todo:
            n, parent = todo.pop()
            out.append(n)
            todo.extend((m, n) for m in self.neighbours(n) if m != parent)
        return out

    def path(self, a: int, b: int) -> list[int]:
        """The nodes from `a` to `b` along the tree."""
        prev: dict[int, int | None] = {a: None}
        todo = [a]
        while todo:
            n = todo.pop()
            for m in self.neighbours(n):
                if m not in prev:
                    prev[m] = n
                    todo.append(m)
        if b not in prev:
            return []
        out = [b]
        while prev[out[-1]] is not None:
            out.append(prev[out[-1]])  # type: ignore[arg-type]
        return out[::-1]


# Cost [m] added to an edge that joins a cluster named all on the left to one named all on the
# right (L_TH2 to R_FLE): the body's two sides meet only through the trunk, so such an edge
# joins two alike limbs directly (legs held together move as one); the tree takes it only
# when nothing else joins them (far above any joint's cost, 5-30 mm). Only clusters that are
# limbs by their names pay it: each holds a marker whose mirror name is in the trial (LTH1 and
# RTH1). A cluster named on one side with no mirror is a trunk part that carries one side's
# markers (c3d.org sample_02's pelvis RPV1-3 with no LPV): it may join either side.
ACROSS_SIDES_COST_M = 1.0


def cluster_side(cols: list[int] | tuple[int, ...], sides: list[str]) -> str:
    """'l' or 'r' when every named marker of a cluster is on that side (one at least)."""
    named = {sides[c] for c in cols if sides[c]}
    return next(iter(named)) if len(named) == 1 else ""


def cluster_tree(positions_m: np.ndarray, spread_m: np.ndarray,
                 clusters: list[list[int]], sides: list[str] | None = None,
                 mirrored: list[bool] | None = None) -> ClusterTree:
    """The minimum spanning tree of the clusters under their joint costs (`_joints`).

    Args:
        positions_m: (F, M, 3) sampled positions [m].
        spread_m: (M, M) pair spreads [m].
        clusters: the rigid clusters (column lists).
        sides: per column 'l', 'r' or '' from the names (None: names not used); an edge
            between a left-named and a right-named cluster costs ACROSS_SIDES_COST_M more.
    """
    from scipy.sparse.csgraph import minimum_spanning_tree

    frames = {i: cluster_frames(positions_m, c) for i, c in enumerate(clusters)}

    def limb_named(c: list[int]) -> bool:
        return mirrored is None or any(mirrored[i] for i in c)

    k = len(clusters)
    joints: dict[tuple[int, int], Joint] = {}
    cost = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            joint = fit_joint(positions_m, spread_m, clusters[i], clusters[j], frames, i, j)
            joints[(i, j)] = joint
            cost[i, j] = cost[j, i] = joint.cost_m + 1e-9
            if sides is not None and {cluster_side(clusters[i], sides),
                                      cluster_side(clusters[j], sides)} == {"l", "r"} \
                    and limb_named(clusters[i]) and limb_named(clusters[j]):
                cost[i, j] = cost[j, i] = cost[i, j] + ACROSS_SIDES_COST_M
    edges: dict[tuple[int, int], Joint] = {}
    if k > 1:
        mst = minimum_spanning_tree(cost).toarray()
        for i, j in zip(*np.nonzero(mst), strict=True):
            a, b = int(min(i, j)), int(max(i, j))
            edges[(a, b)] = joints[(a, b)]
    return ClusterTree(tuple(tuple(c) for c in clusters), edges)
