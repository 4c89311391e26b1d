"""Static calibration: markers placed only for a standing trial, carried into the motion trial.

Labs put anatomical markers (medial femoral condyles, medial malleoli) on the subject for a
short static trial and take them off for walking. Each such marker is rigid with its segment's
technical cluster (the segment's markers present in both trials): its place relative to the
cluster is read in the static trial (median over its frames) and carried into every frame of
the motion trial by the cluster's rigid fit (Cappozzo et al. 1995, "calibrated anatomical
systems technique"). The `[joints]` rules then read them like any marker, e.g. the knee at the
midpoint of the lateral and medial condyles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mocap.errors import EstimateError
from mocap.markers import MarkerSet, MarkerTrial
from mocap.rigid import kabsch

# Fewest cluster markers a static-only marker can be carried by (a rigid frame needs three).
MIN_CLUSTER_MARKERS = 3
# Fewest markers the static and the motion trial must share (a static trial of the same
# marker layout shares most of them).
MIN_SHARED_MARKERS = 3


@dataclass(frozen=True)
class CarriedMarkers:
    """Static-only markers reconstructed in the motion trial.

    Attributes:
        names: the markers.
        positions_m: (T, K, 3) their positions in the motion trial [m] (NaN where their
            cluster is not seen).
        clusters: marker -> the cluster markers that carried it.
        notes: markers that could not be carried, and why.
    """

    names: tuple[str, ...]
    positions_m: np.ndarray
    clusters: dict[str, tuple[str, ...]]
    notes: tuple[str, ...]


def check_layout(static: MarkerTrial, trial: MarkerTrial, marker_set: MarkerSet) -> None:
    """Raises EstimateError when the static trial is of another marker layout than the motion
    trial (fewer than `MIN_SHARED_MARKERS` of the set's markers in both)."""
    shared = [n for n in marker_set.names if n in static.names and n in trial.names]
    if len(shared) < MIN_SHARED_MARKERS:
        raise EstimateError(
            f"the static trial {static.source or ''} shares {len(shared)} of marker set "
            f"{marker_set.name!r}'s markers with {trial.source or 'the motion trial'} "
            f"({shared}); a static trial must be of the same marker layout. The static trial "
            f"has {list(static.names)[:10]}, the motion trial {list(trial.names)[:10]}")


def carry(static: MarkerTrial, trial_positions_m: np.ndarray, trial_names: Sequence[str],
          marker_set: MarkerSet) -> CarriedMarkers:
    """Reconstruct the set's markers that only the static trial has in the motion trial.

    Args:
        static: the standing trial (metres, NaN = not seen).
        trial_positions_m: (T, M, 3) the motion trial's cleaned positions [m].
        trial_names: names of its columns.
        marker_set: which segment each marker is on.
    """
    names = list(trial_names)
    seen_static = np.asarray(static.visible().any(axis=0)).tolist()
    in_static = {n for n, s in zip(static.names, seen_static, strict=True) if s}
    in_trial = {n for i, n in enumerate(names)
                if np.isfinite(trial_positions_m[:, i]).all(axis=1).any()}
    only = [m.name for m in marker_set.markers if m.name in in_static and m.name not in in_trial]
    n_frames = trial_positions_m.shape[0]
    out = np.full((n_frames, len(only), 3), np.nan)
    clusters: dict[str, tuple[str, ...]] = {}
    notes: list[str] = []
    median_static = {n: np.nanmedian(static.positions_m[:, static.index(n)], axis=0)
                     for n in in_static}
    for k, name in enumerate(only):
        segment = marker_set[name].segment
        cluster = tuple(m.name for m in marker_set.markers
                        if m.segment == segment and m.name in in_static and m.name in in_trial)
        if len(cluster) < MIN_CLUSTER_MARKERS:
            notes.append(f"static-only marker {name!r} on {segment!r}: its segment has "
                         f"{len(cluster)} markers in both trials ({list(cluster)}); "
                         f"{MIN_CLUSTER_MARKERS} are needed to carry it into the motion trial")
            continue
        ref = np.array([median_static[c] for c in cluster])
        obs = trial_positions_m[:, [names.index(c) for c in cluster]]
        weights = np.isfinite(obs).all(axis=2).astype(float)
        rot, t, ok = kabsch(ref, obs, weights)
        ok &= weights.sum(axis=1) >= MIN_CLUSTER_MARKERS
        carried = np.einsum("tij,j->ti", rot, median_static[name]) + t
        out[ok, k] = carried[ok]
        clusters[name] = cluster
    return CarriedMarkers(tuple(only), out, clusters, tuple(notes))
