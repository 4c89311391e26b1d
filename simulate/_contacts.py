"""Feet tagged planted or sliding from the marker targets, and the floor height under them.

Both work on each foot's heel and toe markers (the foot landmarks furthest back and forward at
rest). A marker's *lift* is its height above the floor minus its height above the sole in the
character's rest pose, so a flat foot on the floor has lift 0 whatever the marker placement.
Speeds are central differences over +-25 ms, which keeps 1 mm marker noise at 120 Hz from
reading as tens of cm/s.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from mocap.skeleton import Skeleton
from simulate._model import Foot

log = logging.getLogger(__name__)

_SPEED_HALF_WINDOW_S = 0.025


@dataclass(frozen=True)
class PlantedThresholds:
    """Thresholds of the planted-foot detector (see `SimulateConfig`).

    Attributes:
        heel_height_m: heel marker lift below which the heel is down [m].
        toe_height_m: toe marker lift below which the toe is down [m].
        speed_m_per_s: marker speed below which it is still [m/s].
        hysteresis_ratio: a planted foot is released only when its markers exceed the
            thresholds times this factor [-] (>= 1).
    """

    heel_height_m: float
    toe_height_m: float
    speed_m_per_s: float
    hysteresis_ratio: float


def _rest_heights_above_sole(character: Skeleton, markers: list[str]) -> np.ndarray:
    joints = character.rest_positions_m()
    lows = [float((joints[j] + s.capsule_ends_m)[:, 2].min() - s.radius_m)
            for j, s in enumerate(character.segments)]
    sole = min(lows)
    rest = {lm.marker: p for lm, p in zip(character.landmarks, character.rest_landmarks_m(),
                                          strict=True)}
    return np.array([rest[m][2] - sole for m in markers])


def marker_speeds_m_per_s(positions_m: np.ndarray, rate_hz: float) -> np.ndarray:
    """(T, K) speeds [m/s] of (T, K, 3) trajectories by central differences over +-25 ms
    (one-sided at the ends); NaN where a needed sample is NaN."""
    n = positions_m.shape[0]
    k = max(1, int(round(_SPEED_HALF_WINDOW_S * rate_hz)))
    if n < 2:
        return np.zeros(positions_m.shape[:2])
    idx = np.arange(n)
    hi = np.minimum(idx + k, n - 1)
    lo = np.maximum(idx - k, 0)
    dt = (hi - lo) / rate_hz
    vel = (positions_m[hi] - positions_m[lo]) / dt[:, None, None]
    return np.linalg.norm(vel, axis=-1)


def _foot_markers(feet: tuple[Foot, Foot]) -> list[tuple[int, str, str]]:
    """(side index, 'heel' | 'toe', marker) for every foot marker the feet name."""
    out = []
    for side, foot in enumerate(feet):
        if foot.heel_marker is not None:
            out.append((side, "heel", foot.heel_marker))
        if foot.toe_marker is not None and foot.toe_marker != foot.heel_marker:
            out.append((side, "toe", foot.toe_marker))
    return out


def _foot_tracks(character: Skeleton, feet: tuple[Foot, Foot], target_names: tuple[str, ...],
                 targets_m: np.ndarray) -> tuple[list[tuple[int, str, str]], np.ndarray,
                                                 np.ndarray]:
    entries = [e for e in _foot_markers(feet) if e[2] in target_names]
    if not entries:
        return [], np.zeros((targets_m.shape[0], 0, 3)), np.zeros(0)
    cols = [target_names.index(e[2]) for e in entries]
    return entries, targets_m[:, cols], _rest_heights_above_sole(character,
                                                                  [e[2] for e in entries])


def estimate_floor_height_m(character: Skeleton, feet: tuple[Foot, Foot],
                            target_names: tuple[str, ...], targets_m: np.ndarray,
                            rate_hz: float, speed_m_per_s: float) -> float | None:
    """The floor height [m] under the still foot markers, or None without foot markers.

    Each foot marker sample taken while the marker is still (speed below `speed_m_per_s`)
    puts the floor at its height minus the marker's rest height above the sole; the floor is
    the median of those. A trial with no still foot sample (all flight or sliding) falls back
    to the 5th percentile of all samples.
    """
    entries, tracks, rest_h = _foot_tracks(character, feet, target_names, targets_m)
    if not entries:
        return None
    speeds = marker_speeds_m_per_s(tracks, rate_hz)
    floor = tracks[:, :, 2] - rest_h[None, :]
    still = (speeds < speed_m_per_s) & np.isfinite(floor)
    if still.any():
        return float(np.median(floor[still]))
    finite = floor[np.isfinite(floor)]
    if finite.size == 0:
        return None
    log.warning("no still foot marker sample; the floor is the 5th percentile of foot heights")
    return float(np.percentile(finite, 5.0))


def detect_planted(character: Skeleton, feet: tuple[Foot, Foot], target_names: tuple[str, ...],
                   targets_m: np.ndarray, rate_hz: float, floor_height_m: float,
                   thresholds: PlantedThresholds) -> np.ndarray:
    """(T, 2) bool: left / right foot planted per frame.

    A foot becomes planted when its heel or its toe marker is down and still (lift and speed
    below the thresholds); it stays planted until every one of its markers is up or moving
    beyond the thresholds times `hysteresis_ratio`. A frame where all of a foot's markers are
    occluded keeps the previous state. A foot without markers is never planted.
    """
    n = targets_m.shape[0]
    planted = np.zeros((n, 2), dtype=bool)
    entries, tracks, rest_h = _foot_tracks(character, feet, target_names, targets_m)
    if not entries:
        log.warning("the feet carry no markers with targets; no foot is ever tagged planted")
        return planted
    speeds = marker_speeds_m_per_s(tracks, rate_hz)
    lift = tracks[:, :, 2] - floor_height_m - rest_h[None, :]
    h_on = np.array([thresholds.heel_height_m if e[1] == "heel" else thresholds.toe_height_m
                     for e in entries])
    v_on = thresholds.speed_m_per_s
    ratio = thresholds.hysteresis_ratio
    known = np.isfinite(lift) & np.isfinite(speeds)
    down_on = known & (lift < h_on) & (speeds < v_on)
    down_off = known & (lift < h_on * ratio) & (speeds < v_on * ratio)
    for side in (0, 1):
        cols = [i for i, e in enumerate(entries) if e[0] == side]
        if not cols:
            continue
        state = False
        for t in range(n):
            if not known[t, cols].any():
                planted[t, side] = state
                continue
            state = bool(down_off[t, cols].any()) if state else bool(down_on[t, cols].any())
            planted[t, side] = state
    return planted
