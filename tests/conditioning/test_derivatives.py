"""Derivatives and their status (mocap.conditioning.derivatives): truncation bounds on analytic
signals, NaN edges, status propagation against a loop.

Expected values come from analytic signals, independent reference code written here (plain
loops, scipy called directly), equations.md §i, or measured data.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap import conditioning as cond
from mocap.conditioning import FILLED, MEASURED, MISSING
from mocap.core.errors import MocapValueError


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
        cond.derivative_status(np.array([0, 4]), half_width=1)      # 3 is RECONSTRUCTED since issue 29
    # reconstructed ranks between measured and filled: measured < reconstructed < filled < missing
    R_ = cond.RECONSTRUCTED
    s = np.array([M_, M_, R_, M_, M_, F_, R_, M_, M_])
    assert cond.derivative_status(s, half_width=1).tolist() == [X_, R_, R_, R_, F_, F_, F_, R_, X_]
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
