"""Pre-processing of marker trajectories: spike rejection, short-gap filling, low-pass filter.

All functions take (T, M, 3) positions [m] with NaN for missing samples and return new arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Order of the Butterworth low-pass (applied forwards and backwards: zero phase, twice the order).
_FILTER_ORDER = 2


@dataclass(frozen=True)
class Cleaned:
    """Result of `clean`: positions and what was done to which sample.

    Attributes:
        positions_m: (T, M, 3) cleaned positions [m]; NaN where still missing.
        spikes: (T, M) bool, samples rejected as spikes.
        filled: (T, M) bool, samples filled by the spline.
        missing: (T, M) bool, samples still missing after filling.
    """

    positions_m: np.ndarray
    spikes: np.ndarray
    filled: np.ndarray
    missing: np.ndarray


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a 1-D bool array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def reject_spikes(positions_m: np.ndarray, rate_hz: float, spike_speed_m_per_s: float,
                  max_spike_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Remove short excursions that a marker could not have made.

    A step between two consecutive samples of a marker is a jump when the marker would have
    moved faster than `spike_speed_m_per_s`. A run of samples entered by a jump and left by a
    jump, at most `max_spike_frames` long, whose neighbours before and after are consistent with
    each other (reachable at that speed), is a spike. A jump without a jump back in time is a
    lasting move (e.g. a relabeling): kept, the robust loss of the fits deals with it.

    Returns:
        (positions with spikes set to NaN, (T, M) bool spike mask).
    """
    pos = np.array(positions_m, dtype=float, copy=True)
    n_frames, n_markers = pos.shape[:2]
    spikes = np.zeros((n_frames, n_markers), dtype=bool)
    dt = 1.0 / rate_hz
    for m in range(n_markers):
        valid = np.flatnonzero(np.isfinite(pos[:, m]).all(axis=1))
        if valid.size < 3:
            continue
        x = pos[valid, m]
        speeds = np.linalg.norm(np.diff(x, axis=0), axis=1) / (np.diff(valid) * dt)
        jumps = np.flatnonzero(speeds > spike_speed_m_per_s)  # step k: sample k -> k + 1
        i = 0
        while i < jumps.size:
            k = int(jumps[i])
            exit_step = None
            for j in jumps[i + 1:]:
                j = int(j)
                if valid[j] - valid[k] > max_spike_frames:
                    break
                reach = spike_speed_m_per_s * dt * (valid[j + 1] - valid[k])
                if np.linalg.norm(x[j + 1] - x[k]) <= reach:
                    exit_step = j
                    break
            if exit_step is None:
                i += 1
                continue
            spikes[valid[k + 1: exit_step + 1], m] = True
            i = int(np.searchsorted(jumps, exit_step, side="right"))
    pos[spikes] = np.nan
    return pos, spikes


def fill_gaps(positions_m: np.ndarray, max_gap_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Fill interior runs of missing samples up to `max_gap_frames` long by a cubic spline.

    The spline interpolates every valid sample of the marker; gaps at the start or end of the
    trial and longer gaps stay NaN.

    Returns:
        (filled positions, (T, M) bool mask of the filled samples).
    """
    pos = np.array(positions_m, dtype=float, copy=True)
    n_frames, n_markers = pos.shape[:2]
    filled = np.zeros((n_frames, n_markers), dtype=bool)
    if max_gap_frames < 1:
        return pos, filled
    for m in range(n_markers):
        missing = ~np.isfinite(pos[:, m]).all(axis=1)
        valid = np.flatnonzero(~missing)
        if valid.size < 4 or not missing.any():
            continue
        targets = [np.arange(a, b) for a, b in _runs(missing)
                   if a > valid[0] and b <= valid[-1] and b - a <= max_gap_frames]
        if not targets:
            continue
        from scipy.interpolate import CubicSpline  # ~0.2 s to import: only for a gap

        frames = np.concatenate(targets)
        spline = CubicSpline(valid, pos[valid, m], axis=0)
        pos[frames, m] = spline(frames)
        filled[frames, m] = True
    return pos, filled


def low_pass(positions_m: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """Zero-phase Butterworth low-pass over every contiguous run of valid samples.

    Runs too short for the filter's padding are left as they are.
    """
    from scipy.signal import butter, sosfiltfilt  # ~1 s to import: only when filtering

    pos = np.array(positions_m, dtype=float, copy=True)
    sos = butter(_FILTER_ORDER, cutoff_hz, btype="low", fs=rate_hz, output="sos")
    pad = 3 * (2 * len(sos) + 1)
    for m in range(pos.shape[1]):
        valid = np.isfinite(pos[:, m]).all(axis=1)
        for a, b in _runs(valid):
            if b - a > pad:
                pos[a:b, m] = sosfiltfilt(sos, pos[a:b, m], axis=0, padlen=pad)
    return pos


def clean(positions_m: np.ndarray, rate_hz: float, *, max_gap_s: float,
          spike_speed_m_per_s: float, cutoff_hz: float | None) -> Cleaned:
    """Spikes out, short gaps filled, then (optionally) low-pass filtered."""
    max_gap_frames = int(np.floor(max_gap_s * rate_hz + 1e-9))
    pos, spikes = reject_spikes(positions_m, rate_hz, spike_speed_m_per_s,
                                max(max_gap_frames, 1))
    pos, filled = fill_gaps(pos, max_gap_frames)
    if cutoff_hz is not None:
        pos = low_pass(pos, rate_hz, cutoff_hz)
    missing = ~np.isfinite(pos).all(axis=2)
    pos[missing] = np.nan
    return Cleaned(pos, spikes, filled, missing)
