"""Variance through gap filling, the low-pass and central differences, against exact linear algebra and Monte Carlo."""

import numpy as np
import pytest
from scipy import signal

from mocap.conditioning import (
    FILLED,
    butterworth_sos,
    carry_nearest,
    central_differences,
    composite_kernels,
    fill_gaps_lagrange,
    fill_gaps_with_covariance,
    propagate_covariance,
)

RATE = 100.0


def _diag_cov(var):
    """(T, M, 3) variances -> (T, M, 3, 3) diagonal covariances."""
    cov = np.zeros(var.shape + (3,))
    i = np.arange(3)
    cov[..., i, i] = var
    return cov


def test_fill_values_unchanged_and_prediction_variance_matches_monte_carlo():
    rng = np.random.default_rng(0)
    T = 200
    t = np.arange(T) / RATE
    truth = np.stack([np.sin(2 * t), np.cos(3 * t), 0.1 * t], axis=1)[:, None]          # (T, 1, 3)
    sd = 1e-3 * (1 + np.arange(T) / T)[:, None, None] * np.ones((1, 1, 3))
    x = truth + rng.normal(size=truth.shape) * sd
    x[90:105] = np.nan
    filled, status, cov = fill_gaps_with_covariance(x, _diag_cov(sd**2), rate_hz=RATE)
    ref, ref_status = fill_gaps_lagrange(x, rate_hz=RATE)
    np.testing.assert_array_equal(status, ref_status)
    np.testing.assert_allclose(filled, ref, rtol=0, atol=1e-15)
    draws = []
    for _ in range(1200):
        xi = truth + rng.normal(size=truth.shape) * sd
        xi[90:105] = np.nan
        draws.append(fill_gaps_lagrange(xi, rate_hz=RATE)[0][90:105, 0])
    mc_var = np.var(np.array(draws), axis=0)                                            # (15, 3)
    pred = np.diagonal(cov[90:105, 0], axis1=-2, axis2=-1)
    np.testing.assert_allclose(pred, mc_var, rtol=0.15)   # 1200 draws: 4 % SE
    # measured samples keep their own covariance; the middle of the gap is the least certain
    np.testing.assert_allclose(np.diagonal(cov[:90, 0], axis1=-2, axis2=-1), sd[:90, 0] ** 2)
    assert (status[90:105, 0] == FILLED).all()
    assert pred[7, 0] > pred[0, 0]


def test_composite_kernels_are_the_filter_and_difference_of_an_impulse():
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    k = composite_kernels(rate_hz=RATE, sos=sos)
    assert {len(v) for v in k.values()} == {len(k["position"])}
    assert k["position"].sum() == pytest.approx(1.0, abs=1e-6)          # a low-pass keeps a constant (trimmed at 1e-6)
    np.testing.assert_allclose(k["velocity"], -k["velocity"][::-1], atol=1e-12)   # odd operator
    # the derivative kernels applied to a ramp / parabola give its slope / curvature
    n = np.arange(len(k["position"])) - len(k["position"]) // 2
    t = -n / RATE
    assert np.dot(k["velocity"], 3.0 * t) == pytest.approx(3.0, rel=1e-5)
    assert np.dot(k["acceleration"], 2.5 * t**2) == pytest.approx(5.0, rel=1e-3)   # trimmed tails, weighted by t²
    no_filter = composite_kernels(rate_hz=RATE)
    np.testing.assert_allclose(no_filter["velocity"], [0, RATE / 2, 0, -RATE / 2, 0])   # jerk sets the length


def test_propagated_variance_equals_the_exact_operator_in_the_interior():
    """Var(y) = diag(A diag(σ²) Aᵀ) with A the filtfilt + difference matrix, built column by column."""
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    T = 400
    var = (1e-3 * (1 + 0.8 * np.sin(np.arange(T) / 30.0))) ** 2                         # time-varying σ²
    eye = np.eye(T)
    A_pos = signal.sosfiltfilt(sos, eye, axis=0)                                        # (T, T) columns = impulses
    A_vel, A_acc, A_jerk = central_differences(A_pos, rate_hz=RATE)
    cov = _diag_cov(np.repeat(var[:, None, None], 3, axis=2).reshape(T, 1, 3))
    out = propagate_covariance(cov, composite_kernels(rate_hz=RATE, sos=sos))
    interior = slice(80, T - 80)
    for name, A in (("position", A_pos), ("velocity", A_vel), ("acceleration", A_acc), ("jerk", A_jerk)):
        exact = (np.nan_to_num(A) ** 2) @ var
        np.testing.assert_allclose(out[name][interior, 0, 0, 0], exact[interior], rtol=1e-5)


def test_propagated_covariance_matches_monte_carlo_with_correlated_axes():
    from mocap.conditioning import lowpass_butterworth

    rng = np.random.default_rng(4)
    T = 600
    L = np.array([[1.0, 0, 0], [0.5, 1.0, 0], [0.2, -0.3, 0.7]]) * 1e-3
    cov = np.broadcast_to(L @ L.T, (T, 1, 3, 3)).copy()
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    out = propagate_covariance(cov, composite_kernels(rate_hz=RATE, sos=sos))
    x = rng.normal(size=(T, 2000, 3)) @ L.T                 # 2000 realisations as markers
    y = lowpass_butterworth(x, rate_hz=RATE, cutoff_hz=5.0, order=4)
    mc = np.cov(central_differences(y, rate_hz=RATE)[0][300].T)
    np.testing.assert_allclose(out["velocity"][300, 0], mc, atol=0.12 * np.abs(mc).max())


def test_carry_nearest_fills_gaps_from_neighbours():
    cov = np.full((5, 1, 3, 3), np.nan)
    cov[1] = 1.0
    cov[4] = 4.0
    filled = carry_nearest(cov)
    np.testing.assert_array_equal(filled[:, 0, 0, 0], [1, 1, 1, 4, 4])


def test_fft_propagation_equals_the_direct_sum_everywhere_including_the_ends():
    """The FFT route (symmetric entries only) against scipy's direct convolution, 'nearest' ends."""
    from scipy import ndimage

    rng = np.random.default_rng(7)
    T, M = 700, 2
    A = rng.normal(size=(T, M, 3, 3)) * 1e-3
    cov = A @ np.swapaxes(A, -1, -2)                                 # random SPD, time-varying
    cov[100:110, 1] = np.nan                                         # carried from the neighbours
    kernels = composite_kernels(rate_hz=RATE, sos=butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4))
    out = propagate_covariance(cov, kernels)
    carried = carry_nearest(cov).reshape(T, -1)
    for name, h in kernels.items():
        direct = ndimage.convolve1d(carried, h**2, axis=0, mode="nearest").reshape(T, M, 3, 3)
        ok = np.isfinite(out[name])
        assert ok.sum() == ok.size - 10 * 9                          # the missing samples stay NaN
        np.testing.assert_allclose(out[name][ok], direct[ok], rtol=1e-9, atol=1e-12 * np.abs(direct).max())


def test_propagated_variances_stay_non_negative_over_a_wide_dynamic_range():
    """The FFT's rounding must not turn a zero variance next to a large one negative (NaN SD)."""
    from mocap.conditioning import propagate_covariance, sd_from_covariance

    cov = np.zeros((200, 1, 3, 3))
    cov[100, 0] = np.eye(3) * 1e-2
    out = propagate_covariance(cov, {"position": np.hanning(41)})["position"]
    sd = sd_from_covariance(out)
    assert np.isfinite(sd).all() and (sd >= 0).all()
    np.testing.assert_allclose(sd[100, 0], 0.1 * np.hanning(41)[20])        # the centre weight, exactly
    assert propagate_covariance(cov, {}) == {}
