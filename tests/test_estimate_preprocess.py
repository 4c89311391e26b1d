"""Pre-processing of the estimate stage: spike rejection, spline gap filling, zero-phase low-pass.

Each test plants a known signal, damages it in a known way and checks the repair.
"""

from __future__ import annotations

import numpy as np

from estimate import _gaps

RATE_HZ = 120.0
# A cubic spline through samples of a 1 Hz sinusoid of 0.1 m amplitude, 1/120 s apart, is off by
# about h^4 f'''' / 384 ~ 1e-8 m inside a 10-frame gap... the gap itself adds (gap h)^4: 1e-5 m
# over 0.1 s. 1e-4 m leaves margin and still catches a linear fill (errors of millimetres).
SPLINE_ATOL_M = 1e-4
# A 2nd-order Butterworth run forwards and backwards at 10 Hz passes 1 Hz with gain
# 1 / (1 + (1/10)^4) ~ 0.9999: 1e-4 relative of 0.1 m. Edge transients stay within 1e-3 m.
LOW_PASS_PASSBAND_ATOL_M = 1e-3
SPIKE_SPEED_M_PER_S = 20.0


def _smooth(n_frames: int, n_markers: int) -> np.ndarray:
    t = np.arange(n_frames) / RATE_HZ
    phases = np.arange(n_markers * 3).reshape(n_markers, 3)
    return 0.1 * np.sin(2 * np.pi * 1.0 * t[:, None, None] + phases[None])


def test_short_gaps_are_filled_by_the_spline_and_long_ones_stay_open() -> None:
    truth = _smooth(600, 2)
    pos = truth.copy()
    pos[100:110, 0] = np.nan  # 10 frames: filled (max 30)
    pos[300:360, 0] = np.nan  # 60 frames: left open
    pos[:5, 1] = np.nan  # at the start: left open (no sample before it)
    filled_pos, filled = _gaps.fill_gaps(pos, max_gap_frames=30)
    np.testing.assert_allclose(filled_pos[100:110, 0], truth[100:110, 0], atol=SPLINE_ATOL_M)
    assert filled[100:110, 0].all() and filled.sum() == 10
    assert np.isnan(filled_pos[300:360, 0]).all() and np.isnan(filled_pos[:5, 1]).all()


def test_spikes_are_rejected_and_a_lasting_relabel_is_kept() -> None:
    truth = _smooth(400, 2)
    pos = truth.copy()
    pos[50, 0] += [0.3, 0.0, 0.0]  # one-frame spike: 36 m/s
    pos[200:203, 0] += [0.0, 0.2, 0.0]  # three-frame spike
    pos[300:, 1] += [0.5, 0.0, 0.0]  # a marker that jumps for good (relabel)
    cleaned, spikes = _gaps.reject_spikes(pos, RATE_HZ, SPIKE_SPEED_M_PER_S, max_spike_frames=30)
    assert spikes[50, 0] and spikes[200:203, 0].all()
    assert spikes[:, 0].sum() == 4
    assert not spikes[:, 1].any(), "a lasting jump is not a spike"
    assert np.isnan(cleaned[50, 0]).all()
    result = _gaps.clean(pos, RATE_HZ, max_gap_s=0.25, spike_speed_m_per_s=SPIKE_SPEED_M_PER_S,
                         cutoff_hz=None)
    np.testing.assert_allclose(result.positions_m[:250, 0], truth[:250, 0], atol=SPLINE_ATOL_M)
    assert result.filled[:, 0].sum() == 4 and not result.missing[:, 0].any()


def test_low_pass_keeps_slow_motion_and_removes_fast_noise(rng: np.random.Generator) -> None:
    truth = _smooth(1200, 1)
    noisy = truth + rng.normal(scale=0.005, size=truth.shape)
    noisy[500:520] = np.nan  # runs are filtered separately
    out = _gaps.low_pass(noisy, RATE_HZ, cutoff_hz=10.0)
    ok = np.isfinite(out[:, 0, 0])
    inner = ok.copy()
    inner[:20] = inner[480:540] = inner[-20:] = False  # edge transients
    err = np.abs(out - truth)[inner]
    assert err.max() < LOW_PASS_PASSBAND_ATOL_M + 4 * 0.005 * np.sqrt(2 * 10 / RATE_HZ)
    # The white noise's power above 10 Hz is gone: the residual is much smaller than the noise.
    assert np.std((out - truth)[inner]) < 0.5 * 0.005
    assert np.isnan(out[500:520]).all()
