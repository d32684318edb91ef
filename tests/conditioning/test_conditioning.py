"""Tests of mocap.conditioning: gap filling, low-pass, residual analysis, derivatives, status.

Expected values come from analytic signals (polynomials, sinusoids), from independent
reference code written here (plain loops, scipy called directly), from the numbers quoted in
equations.md §i, or from measured data (complete C3D file, accelerometer, rigid box).
"""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
from conftest import real_data_path
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from mocap import conditioning as cond
from mocap.conditioning import FILLED, MEASURED, MISSING
from mocap.core.errors import MocapValueError, MocapWarning

RATE = 100.0


# --------------------------------------------------------------------------------------
# helpers (independent of the code under test)
# --------------------------------------------------------------------------------------
def surgeon_tracks(T, M, *, rate=RATE, seed=0, fmax=2.0, speed_rms=0.1):
    """Smooth 3-D tracks (T, M, 3) in m: sums of 12 sinusoids 0.1-fmax Hz, 1/f amplitudes."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / rate
    out = np.empty((T, M, 3))
    for m in range(M):
        f = rng.uniform(0.1, fmax, (12, 3))
        ph = rng.uniform(0, 2 * np.pi, (12, 3))
        x = (np.sin(2 * np.pi * f * t[:, None, None] + ph) / f).sum(axis=1)
        v = (np.cos(2 * np.pi * f * t[:, None, None] + ph) * 2 * np.pi).sum(axis=1)
        out[:, m] = x * speed_rms / np.sqrt((v**2).sum(axis=1).mean())
    return out


def random_gap_mask(T, M, *, seed, min_len, max_len, min_sep=20, max_sep=60, margin=30):
    """(T, M) True = removed: interior gaps of min_len..max_len frames."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((T, M), dtype=bool)
    for m in range(M):
        t = margin
        while t < T - margin - max_len:
            t += int(rng.integers(min_sep, max_sep))
            n = int(rng.integers(min_len, max_len + 1))
            mask[t : t + n, m] = True
            t += n
    return mask


def reference_status(valid, max_gap):
    """Loop reference of the status rule for a (T, C) validity array."""
    T, C = valid.shape
    out = np.where(valid, MEASURED, MISSING)
    for c in range(C):
        idx = np.flatnonzero(valid[:, c])
        for a, b in zip(idx[:-1], idx[1:]):
            if 1 < b - a <= max_gap + 1:
                out[a + 1 : b, c] = FILLED
    return out


def rms3(e):
    """3-D RMS of (N, 3) errors."""
    return float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))


def read_c3d_points(path):
    """(T, M, 3) points in metres from a C3D; residual < 0 or NaN -> NaN."""
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d(str(path))
    pts = c["data"]["points"][:3].transpose(2, 1, 0).astype(float)
    res = c["data"]["meta_points"]["residuals"][0].T
    pts[(res < 0) | np.isnan(res)] = np.nan
    unit = c["parameters"]["POINT"]["UNITS"]["value"][0].strip()
    scale = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}[unit]
    rate = float(c["parameters"]["POINT"]["RATE"]["value"][0])
    labels = [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    return pts * scale, rate, labels


# --------------------------------------------------------------------------------------
# find_segments
# --------------------------------------------------------------------------------------
def test_find_segments_simple_cases():
    s, e = cond.find_segments([0, 1, 1, 0, 0, 1, 0, 1, 1, 1])
    assert s.tolist() == [1, 5, 7] and e.tolist() == [3, 6, 10]
    s, e = cond.find_segments(np.zeros(5, bool))
    assert s.size == 0 and e.size == 0
    s, e = cond.find_segments(np.ones(4, bool))
    assert s.tolist() == [0] and e.tolist() == [4]
    with pytest.raises(MocapValueError, match="1-D"):
        cond.find_segments(np.ones((3, 2), bool))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=0, max_size=40))
def test_find_segments_matches_loop(v):
    runs, start = [], None
    for i, b in enumerate(v + [False]):
        if b and start is None:
            start = i
        if not b and start is not None:
            runs.append((start, i))
            start = None
    s, e = cond.find_segments(np.array(v, dtype=bool))
    assert list(zip(s.tolist(), e.tolist())) == runs


# --------------------------------------------------------------------------------------
# gap filling: exactness on polynomials
# --------------------------------------------------------------------------------------
def _poly_signal(T, coeffs_per_coord, rate=RATE):
    t = np.arange(T) / rate - 0.37  # off-centre on purpose
    return np.stack([np.polyval(c, t) for c in coeffs_per_coord], axis=-1)


CUBIC = [[2.0, -1.0, 0.3, 0.1], [-3.0, 0.5, 0.0, -0.2], [1.0, 2.0, -0.7, 0.05]]  # m, t in s
QUADRATIC = [[1.5, -0.4, 0.2], [-0.8, 0.1, 0.0], [0.3, 0.9, -0.1]]


def test_cubic_filled_exactly_by_interpolating_cubic():
    T = 300
    x = np.stack([_poly_signal(T, CUBIC), _poly_signal(T, CUBIC[::-1])], axis=1)  # (T, 2, 3)
    xg = x.copy()
    for a, n in [(10, 1), (40, 5), (90, 12), (150, 20)]:
        xg[a : a + n, 0] = np.nan
    xg[200:215, 1] = np.nan
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, order=3, neighbours=2)
    assert (status == FILLED).sum() == 1 + 5 + 12 + 20 + 15
    np.testing.assert_allclose(filled, x, rtol=0, atol=1e-9)
    # the default (least-squares cubic over 8 + 8) is exact on a cubic too
    filled, _ = cond.fill_gaps_lagrange(xg, rate_hz=RATE)
    np.testing.assert_allclose(filled, x, rtol=0, atol=1e-9)


def test_quadratic_filled_exactly_by_least_squares_quadratic_not_cubic_data():
    T = 300
    x = _poly_signal(T, QUADRATIC)[:, None, :]
    xg = x.copy()
    xg[50:65] = np.nan
    xg[120:122] = np.nan
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, order=2, neighbours=5)
    np.testing.assert_allclose(filled, x, rtol=0, atol=1e-9)
    # the same quadratic least squares is *not* exact on a cubic (it is not interpolation)
    xc = _poly_signal(T, CUBIC)[:, None, :]
    xcg = xc.copy()
    xcg[50:65] = np.nan
    fc, _ = cond.fill_gaps_lagrange(xcg, rate_hz=RATE, order=2, neighbours=5)
    assert np.abs(fc - xc)[50:65].max() > 1e-6


def test_neighbours_may_lie_beyond_another_short_gap():
    # gaps at 100-104 and 106-109 with one valid sample (105) between: the 2 right-hand
    # neighbours of the first gap are frames 105 and 110, so the cubic is still exact.
    T = 200
    x = _poly_signal(T, CUBIC)[:, None, :]
    xg = x.copy()
    xg[100:105] = np.nan
    xg[106:110] = np.nan
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, order=3, neighbours=2)
    assert (status[100:110] == FILLED).sum() == 9 and status[105] == MEASURED
    np.testing.assert_allclose(filled, x, atol=1e-9)


def test_fit_never_uses_samples_across_a_long_gap():
    # quadratic before a long gap, the same quadratic + 1 m after it. The short gap at
    # 95-97 has only 2 valid samples (98, 99) before the long gap: the fit must use them
    # (degree drops to what the samples determine) and nothing after the long gap.
    T = 200
    x = _poly_signal(T, QUADRATIC)[:, None, :]
    x[130:] += 1.0
    xg = x.copy()
    xg[95:98] = np.nan
    xg[100:130] = np.nan  # 0.3 s > max_gap_s
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, max_gap_s=0.2, order=2, neighbours=3)
    assert (status[95:98] == FILLED).all() and (status[100:130] == MISSING).all()
    assert np.isnan(filled[100:130]).all()
    np.testing.assert_allclose(filled[95:98], x[95:98], atol=1e-9)


def test_max_gap_boundary_and_no_extrapolation():
    T = 120
    x = np.linspace(0, 1, T)[:, None] * [1.0, 2.0, 3.0]
    xg = x[:, None, :].copy()
    xg[:5] = np.nan  # leading
    xg[20:40] = np.nan  # 20 frames = 0.2 s: filled
    xg[60:81] = np.nan  # 21 frames: missing
    xg[110:] = np.nan  # trailing
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, max_gap_s=0.2)
    s = status[:, 0]
    assert (s[:5] == MISSING).all() and (s[110:] == MISSING).all()
    assert (s[20:40] == FILLED).all() and (s[60:81] == MISSING).all()
    assert np.isnan(filled[:5]).all() and np.isnan(filled[110:]).all() and np.isnan(filled[60:81]).all()
    np.testing.assert_allclose(filled[20:40, 0], x[20:40], atol=1e-12)
    assert status.dtype == np.int8 and status.shape == (T, 1)


def test_marker_never_seen_and_all_nan_input():
    T = 50
    x = np.tile(np.linspace(0, 1, T)[:, None, None], (1, 3, 3))
    x[:, 1] = np.nan  # marker 1 never seen
    x[10:13, 0] = np.nan
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning for a marker that is simply absent
        filled, status = cond.fill_gaps_lagrange(x, rate_hz=RATE)
    assert (status[:, 1] == MISSING).all() and np.isnan(filled[:, 1]).all()
    assert (status[10:13, 0] == FILLED).all() and np.isfinite(filled[:, [0, 2]]).all()
    for shape in [(T,), (T, 4), (T, 2, 3)]:
        f, s = cond.fill_gaps_lagrange(np.full(shape, np.nan), rate_hz=RATE)
        assert f.shape == shape and np.isnan(f).all()
        assert s.shape == (shape if len(shape) < 3 else shape[:2]) and (s == MISSING).all()


@settings(max_examples=40, deadline=None)
@given(
    mask=st.lists(st.lists(st.booleans(), min_size=3, max_size=3), min_size=2, max_size=45),
    max_gap=st.integers(0, 6),
    order_nb=st.sampled_from([(1, 1), (2, 2), (3, 2), (3, 6), (5, 3), (2, 8)]),
)
def test_status_rule_and_linear_signal_reproduced(mask, max_gap, order_nb):
    """Any gap pattern: status as the loop reference, measured samples untouched, a
    straight line reproduced exactly (every fit has degree >= 1), NaN nowhere else."""
    valid = ~np.array(mask, dtype=bool)  # (T, C)
    T, C = valid.shape
    t = np.arange(T, dtype=float)
    x = (0.3 + 0.01 * t[:, None]) * np.arange(1, C + 1)
    xg = np.where(valid, x, np.nan)
    order, nb = order_nb
    filled, status = cond.fill_gaps_lagrange(
        xg, rate_hz=10.0, max_gap_s=max_gap / 10.0, order=order, neighbours=nb
    )
    np.testing.assert_array_equal(status, reference_status(valid, max_gap))
    assert np.array_equal(filled[valid], xg[valid])
    np.testing.assert_allclose(filled[status == FILLED], x[status == FILLED], atol=1e-9)
    assert np.isnan(filled[status == MISSING]).all() and np.isfinite(filled[status != MISSING]).all()


def test_shapes_one_and_two_dims_match_three():
    T = 80
    x = surgeon_tracks(T, 2, seed=3)
    x[20:27, 0] = np.nan
    x[50:52, 1] = np.nan
    f3, s3 = cond.fill_gaps_lagrange(x, rate_hz=RATE)
    f2, s2 = cond.fill_gaps_lagrange(x.reshape(T, 6), rate_hz=RATE)
    np.testing.assert_allclose(f2.reshape(T, 2, 3), f3, atol=1e-15)
    np.testing.assert_array_equal(s2.reshape(T, 2, 3), np.repeat(s3[:, :, None], 3, axis=2))
    f1, s1 = cond.fill_gaps_lagrange(x[:, 0, 1], rate_hz=RATE)
    np.testing.assert_allclose(f1, f3[:, 0, 1], atol=1e-15)
    assert s1.shape == (T,) and (s1 == s3[:, 0]).all()


def test_partial_nan_marker_frame_warns_and_counts_as_missing():
    x = np.tile(np.linspace(0, 1, 30)[:, None, None], (1, 1, 3))
    x[10, 0, 1] = np.nan  # only y missing
    with pytest.warns(MocapWarning, match="some but not all"):
        filled, status = cond.fill_gaps_lagrange(x, rate_hz=RATE)
    assert status[10, 0] == FILLED
    np.testing.assert_allclose(filled[10, 0], [10 / 29] * 3, atol=1e-12)


def test_fill_option_errors():
    x = np.zeros((20, 1, 3))
    for kw, msg in [
        (dict(order=4, neighbours=2), "neighbours >= 3"),
        (dict(order=0), r"order .*must be an integer >= 1"),
        (dict(order=2.5), r"order .*must be an integer >= 1"),
        (dict(neighbours=0), r"neighbours .*must be an integer >= 1"),
        (dict(max_gap_s=-1), "max_gap_s"),
    ]:
        with pytest.raises(MocapValueError, match=msg):
            cond.fill_gaps_lagrange(x, rate_hz=RATE, **kw)
    for bad in (0, -5, np.nan, "fast"):
        with pytest.raises(MocapValueError, match="rate_hz"):
            cond.fill_gaps_lagrange(x, rate_hz=bad)
    with pytest.raises(MocapValueError, match="infinite"):
        cond.fill_gaps_lagrange(np.array([0.0, np.inf, 1.0]), rate_hz=RATE)
    with pytest.raises(MocapValueError, match="shape"):
        cond.fill_gaps_lagrange(np.zeros((4, 2, 3, 1)), rate_hz=RATE)


# --------------------------------------------------------------------------------------
# gap filling: the default against linear on noisy data
# --------------------------------------------------------------------------------------
def test_default_fill_beats_linear_on_noisy_simulated_tracks():
    """1 mm white noise, 100 Hz, gaps 0.03-0.2 s: error on filled samples vs the truth.

    Measured (this signal): linear 2.2 mm, cubic 2+2 6.1 mm, default 1.5 mm (3-D RMS);
    a least-squares quadratic over 4+4 is no better than linear (2.2 mm).
    """
    T, M = 12000, 3
    truth = surgeon_tracks(T, M, seed=11)
    noisy = truth + 1e-3 * np.random.default_rng(5).standard_normal(truth.shape)
    mask = random_gap_mask(T, M, seed=2, min_len=3, max_len=20)
    noisy[mask] = np.nan

    def err(**kw):
        f, s = cond.fill_gaps_lagrange(noisy, rate_hz=RATE, **kw)
        assert (s == FILLED).sum() == mask.sum()
        return rms3((f - truth)[s == FILLED])

    e_default, e_cubic22 = err(), err(order=3, neighbours=2)
    f_lin, _ = cond.fill_gaps_linear(noisy, rate_hz=RATE)
    e_lin = rms3((f_lin - truth)[mask])
    assert e_cubic22 > 1.5 * e_lin  # the premise: 2+2 cubic amplifies noise
    assert e_default <= 0.85 * e_lin  # measured ratio 0.69
    assert e_default < 2.0e-3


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


# --------------------------------------------------------------------------------------
# derivatives
# --------------------------------------------------------------------------------------
def test_derivatives_of_sinusoid_within_truncation_bounds():
    rate, f, A = 100.0, 3.0, 0.05
    w = 2 * np.pi * f
    t = np.arange(500) / rate
    v, a, j = cond.central_differences(A * np.sin(w * t), rate_hz=rate)
    dt = 1 / rate
    for est, true, bound in [
        (v, A * w * np.cos(w * t), A * w**3 * dt**2 / 6),  # |x'''| dt^2/6
        (a, -A * w**2 * np.sin(w * t), A * w**4 * dt**2 / 12),
        (j, -A * w**3 * np.cos(w * t), A * w**5 * dt**2 / 4),
    ]:
        err = np.abs(est - true)[2:-2]
        assert err.max() <= bound * 1.0001
        assert err.max() >= 0.9 * bound  # the bound is the actual leading error, not slack


def test_derivatives_of_quartic_have_exact_leading_error():
    rate = 50.0
    dt = 1 / rate
    t = np.arange(40) / rate
    c = np.array([0.7, -1.2, 0.4, 2.0, -0.3])  # 0.7 t^4 - 1.2 t^3 + ...
    x = np.polyval(c, t)
    d = [np.polyval(np.polyder(c, k), t) for k in range(6)]
    v, a, j = cond.central_differences(x, rate_hz=rate)
    sl = slice(2, -2)
    np.testing.assert_allclose(v[sl], (d[1] + d[3] * dt**2 / 6)[sl], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a[sl], (d[2] + d[4] * dt**2 / 12)[sl], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(j[sl], d[3][sl], rtol=1e-5, atol=1e-5)  # exact for quartics


def test_derivative_nan_edges_and_units():
    x = np.arange(20, dtype=float) ** 2 * 0.01  # m, rate 10 Hz -> x = 0.01 (10 t)^2 = t^2
    x[10] = np.nan
    v, a, j = cond.central_differences(x[:, None, None] * np.ones((1, 2, 3)), rate_hz=10.0)
    nan_v = np.isnan(v[:, 0, 0])
    assert np.flatnonzero(nan_v).tolist() == [0, 9, 10, 11, 19]
    assert np.array_equal(np.isnan(a), np.isnan(v))
    assert np.flatnonzero(np.isnan(j[:, 0, 0])).tolist() == [0, 1, 8, 9, 10, 11, 12, 18, 19]
    t = np.arange(20) / 10.0
    np.testing.assert_allclose(v[~nan_v, 1, 2], 2 * t[~nan_v], atol=1e-12)  # m/s
    np.testing.assert_allclose(a[~nan_v, 0, 0], 2.0, atol=1e-10)  # m/s^2
    # too short for a stencil: all NaN, no error
    v, a, j = cond.central_differences(np.ones(2), rate_hz=1.0)
    assert np.isnan(v).all() and np.isnan(j).all()


# --------------------------------------------------------------------------------------
# status propagation
# --------------------------------------------------------------------------------------
def test_derivative_status_examples():
    M_, F_, X_ = MEASURED, FILLED, MISSING
    s = np.array([M_, M_, M_, F_, M_, M_, M_, X_, M_, M_])
    out = cond.derivative_status(s, half_width=1)
    assert out.tolist() == [X_, M_, F_, F_, F_, M_, X_, X_, X_, X_]
    out = cond.derivative_status(s, half_width=2)
    assert out.tolist() == [X_, X_, F_, F_, F_, X_, X_, X_, X_, X_]
    assert cond.derivative_status(s, half_width=0).tolist() == s.tolist()
    with pytest.raises(MocapValueError, match="status codes"):
        cond.derivative_status(np.array([0, 3]), half_width=1)
    with pytest.raises(MocapValueError, match="half_width"):
        cond.derivative_status(s, half_width=-1)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.sampled_from([0, 1, 2]), min_size=2, max_size=2), min_size=1, max_size=25),
       st.integers(1, 3))
def test_derivative_status_matches_loop_and_nan_pattern(rows, h):
    s = np.array(rows, dtype=np.int8)
    T = s.shape[0]
    ref = np.full_like(s, MISSING)
    for k in range(h, T - h):
        w = s[k - h : k + h + 1]
        ref[k] = np.where((w == MISSING).any(0), MISSING, np.where((w == FILLED).any(0), FILLED, MEASURED))
    np.testing.assert_array_equal(cond.derivative_status(s, half_width=h), ref)
    # consistent with the NaN pattern of central_differences
    x = np.where(s == MISSING, np.nan, 1.0)
    v, _, j = cond.central_differences(x, rate_hz=1.0)
    assert np.array_equal(np.isnan(v), cond.derivative_status(s, half_width=1) == MISSING)
    assert np.array_equal(np.isnan(j), cond.derivative_status(s, half_width=2) == MISSING)


# --------------------------------------------------------------------------------------
# rigid distance
# --------------------------------------------------------------------------------------
def test_rigid_distance_statistics():
    T = 6
    rng = np.random.default_rng(0)
    xa = rng.normal(size=(T, 3))
    u = rng.normal(size=(T, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    dist = np.array([0.100, 0.102, 0.098, 0.101, 0.099, 0.5])
    xb = xa + u * dist[:, None]
    xb[5] = np.nan
    r = cond.rigid_distance(xa, xb)
    np.testing.assert_allclose(r.distance_m[:5], dist[:5], atol=1e-12)
    assert np.isnan(r.distance_m[5]) and r.n_frames == 5
    assert r.mean_m == pytest.approx(0.100, abs=1e-12)
    assert r.sd_m == pytest.approx(math.sqrt((4 + 4 + 1 + 1) * 1e-6 / 4), rel=1e-9)
    assert r.max_abs_dev_m == pytest.approx(0.002, abs=1e-12)
    with pytest.warns(MocapWarning, match="never valid"):
        r = cond.rigid_distance(np.full((3, 3), np.nan), np.zeros((3, 3)))
    assert r.n_frames == 0 and math.isnan(r.mean_m)
    with pytest.raises(MocapValueError, match="shape"):
        cond.rigid_distance(np.zeros((3, 3)), np.zeros((4, 3)))


# --------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------
def test_tennis_serve_gaps_against_complete_file():
    """ktk tennis serve, 50 Hz, marker RSHO (index 30) has 10 artificial gaps (4-42 frames).

    The OptiTrack data are nearly noise-free (residual analysis: ~1 mm) but very fast
    (up to 3 m/s during the serve), so gaps in the fast phase err by tens of mm whatever
    the method. Measured (3-D RMS on filled samples):
      default max_gap_s=0.2 (3 gaps of 4-8 frames): default 24 mm, linear 38 mm;
      max_gap_s=1 (all 145 samples): default 44 mm, linear 81 mm;
      the three gaps of <= 14 frames in slow phases (< 1 m/s): default 3.4-3.6 mm.
    Bounds carry about 25 % margin (1.7x on the slow gaps, where mm-level noise dominates).
    """
    folder = real_data_path("ktk-tennis-serve-gaps")
    full, rate, labels = read_c3d_points(folder / "kinematics_tennis_serve.c3d")
    gappy, rate2, _ = read_c3d_points(folder / "kinematics_tennis_serve_nan.c3d")
    assert rate == rate2 == 50.0 and labels[30].endswith("RSHO")
    assert np.isfinite(full).all()
    missing = np.isnan(gappy).any(axis=2)
    assert missing[:, 30].sum() == 145 and missing.sum() == 145

    # default gap length: gaps of more than 10 frames stay missing
    f, s = cond.fill_gaps_lagrange(gappy, rate_hz=rate)
    fl, sl = cond.fill_gaps_linear(gappy, rate_hz=rate)
    np.testing.assert_array_equal(s, sl)
    starts, stops = cond.find_segments(missing[:, 30])
    for a, b in zip(starts, stops):
        assert (s[a:b, 30] == (FILLED if b - a <= 10 else MISSING)).all()
    filled = s == FILLED
    assert filled.sum() == 4 + 8 + 7
    e_def, e_lin = rms3((f - full)[filled]), rms3((fl - full)[filled])
    assert e_def < 0.030 and e_def < 0.8 * e_lin

    # all gaps
    f, s = cond.fill_gaps_lagrange(gappy, rate_hz=rate, max_gap_s=1.0)
    fl, _ = cond.fill_gaps_linear(gappy, rate_hz=rate, max_gap_s=1.0)
    assert (s[:, 30] == FILLED).sum() == 145 and (s != MISSING).all()
    assert np.array_equal(f[s == MEASURED], gappy[s == MEASURED])
    e_def, e_lin = rms3((f - full)[missing]), rms3((fl - full)[missing])
    assert e_def < 0.055 and e_def < 0.7 * e_lin

    # slow-phase short gaps (peak true speed < 1 m/s over the gap, <= 14 frames)
    speed = np.linalg.norm(np.gradient(full[:, 30], 1 / rate, axis=0), axis=1)
    slow = [(a, b) for a, b in zip(starts, stops) if b - a <= 14 and speed[a - 1 : b + 1].max() < 1.0]
    assert len(slow) == 3
    for a, b in slow:
        assert rms3(f[a:b, 30] - full[a:b, 30]) < 0.006


def test_pyomeca_box_keeps_its_distances_through_filled_frames():
    """Vicon box (markers 0-7, rigid; measured distance SD <= 0.41 mm per PROVENANCE).

    1) the file's own gaps (1-6 frames on markers 0-3) and 2) artificial gaps of 5-20
    frames on markers 4-7 (no gaps of their own) are filled; the distances of every filled
    marker to the other box markers are compared with the spread of the measured frames.
    Measured: natural gaps -- filled distances stay within the measured range widened by
    0.42 mm; artificial gaps -- RMS position error 1.7 mm (linear 3.7 mm), distance
    deviation from the measured median RMS 0.73 mm, max 5.8 mm (linear RMS 2.4 mm), against
    a measured-frame SD of 0.13 mm (median pair; the box moves at up to 1 m/s).
    """
    folder = real_data_path("pyomeca-markers-analogs")
    pts, rate, labels = read_c3d_points(folder / "markers_analogs.c3d")
    assert rate == 100.0 and all(lab.startswith("boite:") for lab in labels[:8])
    box = pts[:, :8]
    natural = np.isnan(box).any(axis=2)
    assert natural[:, :4].sum() == 6 + 5 + 10 + 3 and not natural[:, 4:].any()

    pairs = list(itertools.combinations(range(8), 2))
    ref = {p: cond.rigid_distance(box[:, p[0]], box[:, p[1]]) for p in pairs}  # measured only
    med = {p: np.nanmedian(ref[p].distance_m) for p in pairs}

    # 1) natural gaps
    f, s = cond.fill_gaps_lagrange(box, rate_hz=rate)
    assert (s == FILLED).sum() == natural.sum() and (s != MISSING).all()
    n_checked = 0
    for p in pairs:
        d = cond.rigid_distance(f[:, p[0]], f[:, p[1]]).distance_m
        fl = (s[:, p[0]] == FILLED) | (s[:, p[1]] == FILLED)
        if fl.any():
            dev = np.abs(d[fl] - med[p]).max()
            measured_dev = np.nanmax(np.abs(ref[p].distance_m - med[p]))
            assert dev <= measured_dev + 1e-3
            n_checked += 1
    assert n_checked == 4 * 7 - 6  # every pair touching markers 0-3

    # 2) artificial gaps on markers 4-7, where the box moves
    gapped = box.copy()
    rng = np.random.default_rng(8)
    art = np.zeros(natural.shape, dtype=bool)
    for m in range(4, 8):
        for a in rng.choice(np.arange(40, 520, 40), size=6, replace=False):
            art[a : a + int(rng.integers(5, 21)), m] = True
    gapped[art] = np.nan
    f, s = cond.fill_gaps_lagrange(gapped, rate_hz=rate)
    fl_lin, _ = cond.fill_gaps_linear(gapped, rate_hz=rate)
    assert (s[art] == FILLED).all()
    e_def, e_lin = rms3((f - box)[art]), rms3((fl_lin - box)[art])
    assert e_def < 3e-3 and e_def <= 0.7 * e_lin  # measured 1.7 mm, ratio 0.45
    devs, measured_sd = [], []
    for p in pairs:
        touched = art[:, p[0]] | art[:, p[1]]
        if touched.any() and not natural[touched][:, list(p)].any():
            d = cond.rigid_distance(f[:, p[0]], f[:, p[1]]).distance_m
            devs.append(d[touched] - med[p])
            measured_sd.append(ref[p].sd_m)
    devs = np.concatenate(devs)
    # distances through filled frames: RMS deviation below 1.5 mm (measured 0.73 mm) and
    # no filled frame off by more than 10 mm (measured 5.8 mm; the box is 35-502 mm across)
    assert np.sqrt(np.mean(devs**2)) < 1.5e-3 and np.abs(devs).max() < 10e-3
    assert max(measured_sd) < 0.5e-3  # the box is rigid on measured frames (PROVENANCE)
