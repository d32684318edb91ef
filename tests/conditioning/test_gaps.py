"""Gap filling (mocap.conditioning.gaps): exact on polynomials, the status rule, against linear
filling on simulated and measured data (a complete C3D file with its gappy copy).

Expected values come from analytic signals, independent reference code written here (plain
loops, scipy called directly), equations.md §i, or measured data.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import real_data_path
from hypothesis import given, settings
from hypothesis import strategies as st

from helpers import surgeon_tracks, random_gap_mask, reference_status, rms3, read_c3d_points

from mocap import conditioning as cond
from mocap.conditioning import FILLED, MEASURED, MISSING
from mocap.core.errors import MocapValueError, MocapWarning

RATE = 100.0


# --------------------------------------------------------------------------------------
# gap filling: exactness on polynomials
# --------------------------------------------------------------------------------------
def _poly_signal(T, coeffs_per_coord, rate=RATE):
    t = np.arange(T) / rate - 0.37  # off-centre on purpose
    return np.stack([np.polyval(c, t) for c in coeffs_per_coord], axis=-1)


def _with_gaps(x, *spans):
    """Copy of ``x`` (T, ...) with the frames ``a`` to ``b - 1`` of each ``(a, b)`` in ``spans`` set to NaN."""
    xg = x.copy()
    for a, b in spans:
        xg[a:b] = np.nan
    return xg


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
    xg = _with_gaps(x, (50, 65), (120, 122))
    filled, status = cond.fill_gaps_lagrange(xg, rate_hz=RATE, order=2, neighbours=5)
    np.testing.assert_allclose(filled, x, rtol=0, atol=1e-9)
    # the same quadratic least squares is *not* exact on a cubic (it is not interpolation)
    xc = _poly_signal(T, CUBIC)[:, None, :]
    xcg = _with_gaps(xc, (50, 65))
    fc, _ = cond.fill_gaps_lagrange(xcg, rate_hz=RATE, order=2, neighbours=5)
    assert np.abs(fc - xc)[50:65].max() > 1e-6


def test_neighbours_may_lie_beyond_another_short_gap():
    # gaps at 100-104 and 106-109 with one valid sample (105) between: the 2 right-hand
    # neighbours of the first gap are frames 105 and 110, so the cubic is still exact.
    T = 200
    x = _poly_signal(T, CUBIC)[:, None, :]
    xg = _with_gaps(x, (100, 105), (106, 110))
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
    xg = _with_gaps(x, (95, 98), (100, 130))  # the second: 0.3 s > max_gap_s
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
