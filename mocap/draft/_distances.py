"""Pairwise marker distances over a trial and how much they vary (the rigidity evidence)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Frames used for the distance statistics: evenly spaced, at most this many (the spread of a
# distance needs the trial's range of poses, not every frame; 400 frames of 70 markers are
# 2 M distances, well under a second).
MAX_FRAMES = 400
# A pair seen together on fewer frames than this has no spread (too few to tell).
MIN_PAIR_FRAMES = 10
# Spread of a pair's distance: its 5-95 percentile range, robust to a few glitch frames.
SPREAD_PERCENTILES = (5.0, 95.0)


@dataclass(frozen=True)
class PairStats:
    """Distance statistics of every marker pair over the sampled frames.

    Attributes:
        frames: (F,) the frames of the trial used.
        positions_m: (F, M, 3) the markers on those frames [m], NaN where unseen.
        seen: (M,) fraction of the trial's frames each marker is seen in [-].
        n_together: (M, M) frames both were seen.
        spread_m: (M, M) 5-95 percentile range of the distance [m]; inf where not enough
            frames together.
        median_m: (M, M) median distance [m]; inf where never seen together.
    """

    frames: np.ndarray
    positions_m: np.ndarray
    seen: np.ndarray
    n_together: np.ndarray
    spread_m: np.ndarray
    median_m: np.ndarray


def sample_frames(n_frames: int, most: int = MAX_FRAMES) -> np.ndarray:
    """Evenly spaced frame indices, at most `most` of them."""
    if n_frames <= most:
        return np.arange(n_frames)
    return np.unique(np.linspace(0, n_frames - 1, most).round().astype(int))


def pair_stats(positions_m: np.ndarray, most: int = MAX_FRAMES) -> PairStats:
    """The distance statistics of every marker pair of a (T, M, 3) trial."""
    seen = (~np.isnan(positions_m).any(axis=2)).mean(axis=0)
    frames = sample_frames(positions_m.shape[0], most)
    p = positions_m[frames]
    d = np.linalg.norm(p[:, :, None, :] - p[:, None, :, :], axis=3)  # (F, M, M), NaN unseen
    ok = ~np.isnan(d)
    n = ok.sum(axis=0)
    m = d.shape[1]
    spread = np.full((m, m), np.inf)
    median = np.full((m, m), np.inf)
    # Sorting puts NaN last: the percentiles of each pair read from its first n values.
    s = np.sort(d, axis=0)
    for q, out in ((None, median), (SPREAD_PERCENTILES, spread)):
        has = n >= (MIN_PAIR_FRAMES if q is not None else 1)
        idx = np.nonzero(has)
        k = n[idx]
        if q is None:
            out[idx] = _quantile(s, idx, k, 50.0)
        else:
            out[idx] = _quantile(s, idx, k, q[1]) - _quantile(s, idx, k, q[0])
    np.fill_diagonal(spread, 0.0)
    np.fill_diagonal(median, 0.0)
    return PairStats(frames, p, seen, n, spread, median)


def _quantile(s: np.ndarray, idx: tuple[np.ndarray, ...], k: np.ndarray, q: float
              ) -> np.ndarray:
    """Linear-interpolated q-th percentile of the first k sorted values of each pair."""
    pos = (k - 1) * q / 100.0
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, k - 1)
    w = pos - lo
    a = s[lo, idx[0], idx[1]]
    b = s[hi, idx[0], idx[1]]
    return np.asarray(a * (1 - w) + b * w)
