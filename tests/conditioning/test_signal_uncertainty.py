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


# --------------------------------------------------------------------------------------
# exact rows at segment ends and across filled gaps (issue 26)
# --------------------------------------------------------------------------------------
def _fill_matrix(nan_mask, T):
    """The fill as a T × T matrix, by filling unit impulses (the fill is linear in the samples)."""
    W = np.empty((T, T))
    for i in range(T):
        e = np.zeros(T)
        e[i] = 1.0
        e[nan_mask] = np.nan
        W[:, i] = np.nan_to_num(fill_gaps_lagrange(e, rate_hz=RATE, max_gap_s=0.2)[0])
    W[:, nan_mask] = 0.0                                 # missing samples are no input
    return W


def _series_with_gaps(T, gaps, seed=3):
    from mocap.conditioning import fill_gaps_with_weights

    rng = np.random.default_rng(seed)
    t = np.arange(T) / RATE
    x = np.stack([np.sin(t), np.cos(2 * t), t], axis=1)[:, None] + rng.normal(size=(T, 1, 3)) * 1e-3
    nan = np.zeros(T, bool)
    for a, b in gaps:
        nan[a:b] = True
    x[nan] = np.nan
    sd = 1e-3 * (1 + 0.5 * np.sin(t / 3))
    cov = _diag_cov(np.repeat(sd[:, None, None] ** 2, 3, axis=2))
    filled, status, fcov, weights = fill_gaps_with_weights(x, cov, rate_hz=RATE, max_gap_s=0.2)
    return nan, sd, filled, status, fcov, weights


@pytest.mark.parametrize("T, gaps", [(300, [(120, 135)]),                   # shorter than the edge block
                                     (1200, [(300, 315), (600, 660), (900, 903)])])  # long segments, a split
def test_exact_propagation_matches_the_full_operator_at_ends_and_across_filled_gaps(T, gaps):
    """Var(y) = diag(G diag(σ²) Gᵀ), G = D · filtfilt · fill, each built here as a T × T matrix."""
    from mocap.conditioning import filtfilt_padlen, propagate_covariance_exact

    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    nan, sd, filled, status, fcov, weights = _series_with_gaps(T, gaps)
    segments = np.isfinite(filled).all(axis=-1)
    out = propagate_covariance_exact(fcov, composite_kernels(rate_hz=RATE, sos=sos), rate_hz=RATE, sos=sos,
                                     segments=segments, fill=weights)
    W = _fill_matrix(nan, T)
    present = segments[:, 0]
    edges = np.flatnonzero(np.diff(np.r_[0, present.astype(int), 0]))
    checked = {"edge": 0, "filled": 0}
    for s, e in zip(edges[::2], edges[1::2]):
        A = signal.sosfiltfilt(sos, np.eye(e - s), axis=0, padtype="odd", padlen=filtfilt_padlen(sos))
        for name, Op in zip(("position", "velocity", "acceleration", "jerk"),
                            (A,) + central_differences(A, rate_hz=RATE)):
            G = np.nan_to_num(Op) @ W[s:e]
            exact = (G**2) @ sd**2
            got = out[name][s:e, 0, 0, 0]
            ok = np.isfinite(got)
            assert ok.sum() >= (e - s) - 4
            np.testing.assert_allclose(got[ok], exact[ok], rtol=1e-6)
            near_end = np.zeros(e - s, bool)
            near_end[:20] = near_end[-20:] = True
            checked["edge"] += int((ok & near_end).sum())
            checked["filled"] += int((ok & (status[s:e, 0] == FILLED)).sum())
    assert checked["edge"] > 0 and checked["filled"] > 0


def test_interior_kernel_alone_was_wrong_at_ends_and_in_filled_gaps():
    """What the exact rows correct: the FFT kernel alone misses the odd padding and the fill's correlations."""
    from mocap.conditioning import propagate_covariance_exact

    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    nan, sd, filled, status, fcov, weights = _series_with_gaps(1200, [(300, 315), (600, 660)])
    k = composite_kernels(rate_hz=RATE, sos=sos)
    exact = propagate_covariance_exact(fcov, k, rate_hz=RATE, sos=sos, segments=np.isfinite(filled).all(axis=-1),
                                       fill=weights)
    naive = propagate_covariance(fcov, k)
    ratio = np.sqrt(exact["velocity"][:, 0, 0, 0] / naive["velocity"][:, 0, 0, 0])
    assert np.nanmax(ratio[1:10]) > 2.0                       # next to the trial's start
    assert np.nanmax(ratio[661:670]) > 2.0                    # next to the long gap
    pos = np.sqrt(exact["position"][300:315, 0, 0, 0] / naive["position"][300:315, 0, 0, 0])
    assert pos.min() > 1.5                                     # inside the filled gap
    np.testing.assert_allclose(ratio[400:520], 1.0, rtol=1e-4)  # interior: the kernel is the operator (trimmed at 1e-6)


def test_exact_propagation_matches_monte_carlo_through_the_pipeline_functions():
    """Fill, low-pass and differences applied to 4000 noisy copies: sample variances against the SDs."""
    from mocap.conditioning import fill_gaps_with_weights, lowpass_butterworth, propagate_covariance_exact

    rng = np.random.default_rng(11)
    T, n = 400, 4000
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    sd = 1e-3
    nan = np.zeros(T, bool)
    nan[150:165] = True
    x = rng.normal(size=(T, n, 3)) * sd
    x[nan] = np.nan
    cov = _diag_cov(np.full((T, n, 3), sd**2))
    filled, _, fcov, weights = fill_gaps_with_weights(x[:, :1], cov[:, :1], rate_hz=RATE)
    out = propagate_covariance_exact(fcov, composite_kernels(rate_hz=RATE, sos=sos), rate_hz=RATE, sos=sos,
                                     segments=np.isfinite(filled).all(axis=-1), fill=weights)
    xf, _ = fill_gaps_lagrange(x, rate_hz=RATE)
    y = lowpass_butterworth(xf, rate_hz=RATE, cutoff_hz=5.0, order=4)
    v = central_differences(y, rate_hz=RATE)[0]
    for arr, name in ((y, "position"), (v, "velocity")):
        for t in (1, 3, 8, 150, 157, 170, 398):
            mc = np.var(arr[t, :, 0])
            assert out[name][t, 0, 0, 0] == pytest.approx(mc, rel=0.1), (name, t)   # 4000 draws: 2.2 % SE


def test_fill_weights_reproduce_the_filled_values():
    nan, sd, filled, status, fcov, w = _series_with_gaps(300, [(120, 135), (200, 203)])
    np.testing.assert_allclose(w.weights.sum(axis=1), 1.0, atol=1e-12)     # a constant is filled exactly
    rebuilt = np.einsum("fn,fnd->fd", w.weights, filled[w.neighbour_frames, 0])
    np.testing.assert_allclose(rebuilt, filled[w.frame, 0], atol=1e-12)
    assert (status[w.frame, 0] == FILLED).all() and set(w.frame) == set(np.flatnonzero(nan))


def test_sample_classes_take_the_first_that_applies():
    from mocap.conditioning.uncertainty import SAMPLE_CLASSES, coverage_by_class, sample_classes

    T = 400
    st = np.zeros((T, 2), np.int8)
    st[200:205, 0] = FILLED
    st[300:340, 1] = 2                                     # missing: two segments
    c = sample_classes(st, rate_hz=100.0, cutoff_hz=5.0)
    assert SAMPLE_CLASSES == ("filled", "near_fill", "edge", "interior")
    assert (c[200:205, 0] == 0).all()
    assert (c[180:200, 0] == 1).all() and (c[205:225, 0] == 1).all() and c[179, 0] == 3 and c[225, 0] == 3
    assert (c[:60, 0] == 2).all() and c[60, 0] == 3 and (c[T - 60:, 0] == 2).all() and c[T - 61, 0] == 3
    assert (c[240:300, 1] == 2).all() and c[239, 1] == 3 and (c[340:, 1] == 2).all()
    assert (c[300:340, 1] == -1).all()
    cov = coverage_by_class(np.zeros(T), np.ones(T), np.where(np.arange(T) < 100, 3.0, 0.5), c[:, 0])
    assert cov["edge"] == (60, 120)                        # the first 60 are off by 3σ
    assert cov["interior"] == (T - 120 - 45 - 40, T - 120 - 45) and cov["filled"] == (5, 5)
