"""Low-pass filtering and residual analysis (mocap.conditioning.filters): gains against scipy,
equations.md §i's dual-pass cutoffs, segments, and filtered acceleration against an accelerometer.

Expected values come from analytic signals, independent reference code written here (plain
loops, scipy called directly), equations.md §i, or measured data.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from conftest import real_data_path
from scipy import signal

from helpers import surgeon_tracks

from mocap import conditioning as cond
from mocap.core.errors import MocapValueError

RATE = 100.0


# --------------------------------------------------------------------------------------
# low-pass
# --------------------------------------------------------------------------------------
def _gain(y, f, rate, sl):
    """Amplitude of the f-Hz component of y[sl] (least squares sin/cos fit)."""
    t = np.arange(y.shape[0])[sl] / rate
    A = np.column_stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)])
    c, *_ = np.linalg.lstsq(A, y[sl], rcond=None)
    return float(np.hypot(*c))


@pytest.mark.parametrize("order", [2, 4])
def test_filter_gain_at_cutoff_plain_and_corrected(order):
    T = 4000
    t = np.arange(T) / RATE
    sl = slice(1000, 3000)
    x = np.sin(2 * np.pi * 5.0 * t + 0.3)
    y = cond.lowpass_butterworth(x, rate_hz=RATE, cutoff_hz=5.0, order=order)
    assert _gain(y, 5.0, RATE, sl) == pytest.approx(0.5, abs=1e-4)  # -6 dB
    y = cond.lowpass_butterworth(x, rate_hz=RATE, cutoff_hz=5.0, order=order, dual_pass_correction=True)
    assert _gain(y, 5.0, RATE, sl) == pytest.approx(1 / math.sqrt(2), abs=1e-4)  # -3 dB
    # whole response: measured gain = |H|^2 of scipy's own design, at several frequencies
    sos = signal.butter(order, 5.0, fs=RATE, output="sos")
    for f in (1.0, 3.0, 8.0, 15.0):
        x = np.sin(2 * np.pi * f * t)
        y = cond.lowpass_butterworth(x, rate_hz=RATE, cutoff_hz=5.0, order=order)
        _, h = signal.sosfreqz(sos, worN=[f], fs=RATE)
        assert _gain(y, f, RATE, sl) == pytest.approx(abs(h[0]) ** 2, abs=1e-4)


def test_dual_pass_cutoffs_of_equations_md():
    assert cond.dual_pass_cutoff(5.0, rate_hz=100, order=2) == pytest.approx(6.20, abs=0.005)
    assert cond.dual_pass_cutoff(5.0, rate_hz=100, order=4) == pytest.approx(5.57, abs=0.005)
    # near Nyquist the un-warped formula fc / C = 45 / 0.8957 = 50.2 Hz would be above
    # Nyquist; the pre-warped one stays below and still gives -3 dB at 45 Hz
    fd = cond.dual_pass_cutoff(45.0, rate_hz=100, order=4)
    assert 45.0 < fd < 50.0
    t = np.arange(4000) / RATE
    y = cond.lowpass_butterworth(np.sin(2 * np.pi * 45.0 * t), rate_hz=RATE, cutoff_hz=45.0,
                                 dual_pass_correction=True)
    assert _gain(y, 45.0, RATE, slice(1000, 3000)) == pytest.approx(1 / math.sqrt(2), abs=1e-4)


def test_cutoff_and_rate_errors():
    x = np.zeros(100)
    for fc in (50.0, 60.0, 0.0, -1.0, np.nan):
        with pytest.raises(MocapValueError, match="cutoff_hz"):
            cond.lowpass_butterworth(x, rate_hz=100, cutoff_hz=fc)
    with pytest.raises(MocapValueError, match="Nyquist"):
        cond.lowpass_butterworth(x, rate_hz=100, cutoff_hz=50.0)
    with pytest.raises(MocapValueError, match="rate_hz"):
        cond.lowpass_butterworth(x, rate_hz=0, cutoff_hz=5)
    with pytest.raises(MocapValueError, match="short_segments"):
        cond.lowpass_butterworth(x, rate_hz=100, short_segments="ignore")


def test_segments_filtered_separately_nan_stays_nan():
    T = 400
    x = surgeon_tracks(T, 3, seed=1) + 1e-3 * np.random.default_rng(0).standard_normal((T, 3, 3))
    x[100:120, 0] = np.nan
    x[300:, 1] = np.nan
    x[:50, 2] = np.nan
    y = cond.lowpass_butterworth(x, rate_hz=RATE, cutoff_hz=6.0)
    assert np.array_equal(np.isnan(y), np.isnan(x))
    sos = signal.butter(4, 6.0, fs=RATE, output="sos")
    for m, c in itertools.product(range(3), range(3)):
        col = x[:, m, c]
        for a, b in zip(*cond.find_segments(np.isfinite(col))):
            np.testing.assert_allclose(y[a:b, m, c], signal.sosfiltfilt(sos, col[a:b]), atol=1e-13)
    # the other segment's values do not leak across the gap
    x2 = x.copy()
    x2[120:, 0] += 5.0
    y2 = cond.lowpass_butterworth(x2, rate_hz=RATE, cutoff_hz=6.0)
    np.testing.assert_array_equal(y2[:100, 0], y[:100, 0])


def test_short_segments_error_keep_drop():
    T = 100
    x = np.sin(np.arange(T) / 7.0)[:, None, None] * np.ones((1, 2, 3))
    x[40:, 1] = np.nan
    x[:30, 1] = np.nan  # marker 1 is seen on frames 30-39 only: 10 samples
    assert cond.filtfilt_padlen(signal.butter(4, 5, fs=RATE, output="sos")) == 15
    with pytest.raises(MocapValueError, match=r"marker 1.*10 samples.*at least 16"):
        cond.lowpass_butterworth(x, rate_hz=RATE)
    y = cond.lowpass_butterworth(x, rate_hz=RATE, short_segments="keep")
    assert np.array_equal(y[30:40, 1], x[30:40, 1]) and not np.allclose(y[:, 0], x[:, 0])
    y = cond.lowpass_butterworth(x, rate_hz=RATE, short_segments="drop")
    assert np.isnan(y[:, 1]).all() and np.isfinite(y[:, 0]).all()
    # a 2nd-order filter needs only 10 samples (padlen 9): marker 1 is filtered
    y = cond.lowpass_butterworth(x, rate_hz=RATE, order=2)
    assert np.isfinite(y[30:40, 1]).all() and not np.array_equal(y[30:40, 1], x[30:40, 1])
    # min_segment_s raises the threshold to 0.5 s = 50 samples: marker 1 (10) is short,
    # marker 0 (100) is not
    y = cond.lowpass_butterworth(x, rate_hz=RATE, order=2, min_segment_s=0.5, short_segments="drop")
    assert np.isnan(y[:, 1]).all() and np.isfinite(y[:, 0]).all()


def test_lowpass_all_nan_and_shapes():
    for shape in [(30,), (30, 2), (30, 2, 3)]:
        y = cond.lowpass_butterworth(np.full(shape, np.nan), rate_hz=RATE)
        assert y.shape == shape and np.isnan(y).all()


# --------------------------------------------------------------------------------------
# residual analysis
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_residual_analysis_on_known_content_plus_noise():
    T = 3000
    t = np.arange(T) / RATE
    clean = sum(0.01 * np.sin(2 * np.pi * f * t + f) for f in (0.7, 2.0, 4.0))
    sigma = 1e-3
    x = clean + sigma * np.random.default_rng(4).standard_normal(T)
    ra = cond.winter_residual_cutoff(x, rate_hz=RATE)
    assert 4.0 < ra.cutoff_hz < 15.0  # above the highest component, far below Nyquist
    assert ra.noise_rms == pytest.approx(sigma, rel=0.2)
    assert ra.residuals.shape == ra.cutoffs_hz.shape and np.all(np.diff(ra.cutoffs_hz) > 0)
    # more noise -> residual curve higher -> intercept higher
    x3 = clean + 3 * sigma * np.random.default_rng(4).standard_normal(T)
    assert cond.winter_residual_cutoff(x3, rate_hz=RATE).noise_rms == pytest.approx(3 * sigma, rel=0.2)
    with pytest.raises(MocapValueError, match="fit range"):
        cond.winter_residual_cutoff(x, rate_hz=RATE, cutoffs_hz=[1, 2, 3])


@pytest.mark.slow
def test_pezzack_filtered_acceleration_against_accelerometer():
    """Vint & Hinrichs' ISB benchmark: angle digitised from film vs accelerometer.

    Residual analysis chooses the cut-off of a 2nd-order two-pass (4th-order zero-lag)
    Butterworth, as Winter does; the double central difference of the filtered angle is
    compared with the accelerometer. Measured: cut-off 7.0 Hz, RMSE 4.2 rad/s^2 (the
    reference has RMS 23.8 rad/s^2; cut-offs 5-6 Hz give 4.5-5.0); unfiltered differencing
    gives 10.9 rad/s^2.
    """
    path = real_data_path("bmc-pezzack-winter") / "Pezzack.txt"
    t, raw, _noisy, acc = np.loadtxt(path, skiprows=6).T
    rate = 1.0 / np.mean(np.diff(t))
    assert rate == pytest.approx(49.75, abs=0.01)
    ra = cond.winter_residual_cutoff(raw, rate_hz=rate, order=2)
    assert 3.0 < ra.cutoff_hz < 9.0
    y = cond.lowpass_butterworth(raw, rate_hz=rate, cutoff_hz=ra.cutoff_hz, order=2)
    _, a, _ = cond.central_differences(y, rate_hz=rate)
    _, a_raw, _ = cond.central_differences(raw, rate_hz=rate)
    rmse = np.sqrt(np.nanmean((a - acc) ** 2))
    rmse_raw = np.sqrt(np.nanmean((a_raw - acc) ** 2))
    assert rmse < 6.0  # measured 4.2; 5.0 at 5 Hz: >= 20 % margin
    assert rmse < 0.6 * rmse_raw
