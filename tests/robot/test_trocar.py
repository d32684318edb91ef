"""Trocar estimation (mocap.robot.trocar): exact lines, the constrained-line optimum, the bias of
equations.md §g by Monte Carlo, weights, drift windows and a real NDI pivot recording.

Expected values come from independent computations (explicit rotations, finite differences,
scipy, Monte Carlo, equations.md §g, a published pivot), never from the code under test.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import optimize

from conftest import real_data_path
from mocap import robot as rcm
from mocap.core.errors import MocapValueError, MocapWarning
from helpers import C_LAB, tilt_directions, two_marker_shafts


# ------------------------------------------------------------------------- trocar


def simulate_pivot(seed, *, T, alpha_deg, sigma_m=1.15e-3, delta=0.15, d_c=0.175, C=C_LAB):
    rng = np.random.default_rng(seed)
    a = math.radians(alpha_deg)
    u = tilt_directions(rng.uniform(-a, a, T), rng.uniform(-a, a, T))
    markers = two_marker_shafts(C, u, d_c=d_c, delta=delta)
    return markers + rng.normal(0.0, sigma_m, markers.shape), u


def test_trocar_exact_lines():
    rng = np.random.default_rng(20)
    a = math.radians(15)
    u = tilt_directions(rng.uniform(-a, a, 300), rng.uniform(-a, a, 300))
    markers = two_marker_shafts(C_LAB, u, d_c=0.2, delta=0.1)
    est = rcm.estimate_trocar(markers)
    assert np.abs(est.point_m - C_LAB).max() < 1e-9
    assert np.abs(est.closest_point_m - C_LAB).max() < 1e-12
    assert est.converged and est.rms_miss_m < 1e-9
    lam = np.linalg.eigvalsh(np.sum(np.eye(3) - u[:, :, None] * u[:, None, :], axis=0))
    assert est.lambda_min == pytest.approx(lam[0], rel=1e-9)
    assert est.condition_number == pytest.approx(lam[2] / lam[0], rel=1e-9)
    assert est.along_axis_sd_factor == pytest.approx(1 / math.sqrt(lam[0]), rel=1e-9)
    mean = u.mean(axis=0) / np.linalg.norm(u.mean(axis=0))
    sin2 = np.sum(1 - (u @ mean) ** 2)
    assert est.lambda_min == pytest.approx(sin2, rel=1e-2)      # §g: lambda_min ~ sum sin^2
    np.testing.assert_allclose(est.mean_direction, mean, atol=1e-12)
    # excursion: +/-15 deg uniform on both tilt axes -> about 15 deg by definition
    assert est.excursion_deg == pytest.approx(15.0, rel=0.06)


def test_trocar_ml_is_the_constrained_line_optimum():
    """The returned point minimises sum_k sum_j |P_k (M_jk - c)|^2 over c and lines through c."""
    markers, _ = simulate_pivot(21, T=120, alpha_deg=6)

    def residuals(c):  # best line through c per frame via SVD: distance = smallest sigma
        return np.linalg.svd(markers - c, compute_uv=False)[:, 1] * 1e3   # (T,), mm

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        est = rcm.estimate_trocar(markers)
    res = optimize.least_squares(residuals, est.closest_point_m, method="lm", xtol=1e-15, ftol=1e-15)
    assert np.linalg.norm(est.point_m - res.x) < 1e-7
    assert np.sum(residuals(est.point_m) ** 2) <= np.sum(res.fun**2) * (1 + 1e-9)
    assert np.linalg.norm(est.point_m - est.closest_point_m) > 1e-3  # LS start is off


@pytest.mark.slow
@pytest.mark.parametrize("alpha_deg", [5.0, 10.0])
def test_trocar_bias_ls_vs_ml_monte_carlo(alpha_deg):
    """§g: LS along-axis bias ~ -kappa d_c toward the markers; ML ~ unbiased."""
    sigma_m, delta, d_c = 1.15e-3, 0.15, 0.175
    sigma_u = math.sqrt(2) * sigma_m / delta
    sigma_theta = math.radians(alpha_deg) / math.sqrt(3)          # SD of U(-a, a)
    kappa = sigma_u**2 / (sigma_theta**2 + sigma_u**2)
    predicted = -kappa * d_c
    ls, ml = [], []
    for seed in range(24):
        markers, u = simulate_pivot(100 + seed, T=400, alpha_deg=alpha_deg)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MocapWarning)
            est = rcm.estimate_trocar(markers)
        assert est.converged
        axis = u.mean(axis=0) / np.linalg.norm(u.mean(axis=0))     # into the patient
        ls.append((est.closest_point_m - C_LAB) @ axis)
        ml.append((est.point_m - C_LAB) @ axis)
    ls_bias, ml_bias = np.mean(ls), np.mean(ml)
    # SE of the means: ~0.1 mm (LS), ~0.3 mm (ML) at +/-5 deg; ~half at +/-10 deg
    assert ls_bias == pytest.approx(predicted, rel=0.2)
    assert abs(ml_bias) < 1e-3
    assert abs(ml_bias) < 0.3 * abs(ls_bias)


def test_small_excursion_warns_and_parallel_lines_raise():
    markers, _ = simulate_pivot(30, T=200, alpha_deg=3)
    with pytest.warns(MocapWarning, match="excursion"):
        est = rcm.estimate_trocar(markers)
    assert est.excursion_deg < 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rcm.estimate_trocar(simulate_pivot(31, T=200, alpha_deg=15)[0])
    # all lines parallel
    u = np.tile([0.0, 0.0, -1.0], (50, 1))
    shift = np.random.default_rng(0).normal(0, 0.01, (50, 1, 3)) * [1, 1, 0]
    with pytest.raises(MocapValueError, match="parallel"):
        rcm.estimate_trocar(two_marker_shafts(C_LAB, u, d_c=0.2, delta=0.1) + shift)
    # fewer than two usable frames
    one = simulate_pivot(32, T=5, alpha_deg=15)[0]
    one[1:, 0] = np.nan
    with pytest.raises(MocapValueError, match="at least 2 frames"):
        rcm.estimate_trocar(one)


def test_trocar_weights_drop_frames():
    good, _ = simulate_pivot(40, T=200, alpha_deg=15, sigma_m=0.0)
    bad, _ = simulate_pivot(41, T=100, alpha_deg=15, sigma_m=0.0, C=C_LAB + [0.05, 0, 0])
    markers = np.concatenate([good, bad])
    w = np.r_[np.ones(200), np.zeros(100)]
    assert np.abs(rcm.estimate_trocar(markers, weights=w).point_m - C_LAB).max() < 1e-9
    assert np.abs(rcm.estimate_trocar(markers).point_m - C_LAB).max() > 1e-3
    with pytest.raises(MocapValueError, match="weights"):
        rcm.estimate_trocar(markers, weights=-w)


def test_trocar_windows_follow_drift():
    rate, T = 50.0, 1000                      # 20 s
    t = np.arange(T) / rate
    drift = np.array([0.0, 0.001, 0.004]) / 20.0   # m/s
    C_t = C_LAB + t[:, None] * drift
    tx = np.radians(15) * np.sin(2 * np.pi * 0.5 * t)
    ty = np.radians(15) * np.cos(2 * np.pi * 0.35 * t)
    u = tilt_directions(tx, ty)
    markers = np.stack([C_t - 0.3 * u, C_t - 0.15 * u], axis=1)
    markers += np.random.default_rng(50).normal(0, 1e-4, markers.shape)
    times, points, summary = rcm.estimate_trocar_windows(markers, rate_hz=rate, window_s=4.0, step_s=2.0)
    assert len(times) == summary.n_windows == 9 and summary.n_failed == 0
    np.testing.assert_allclose(times, 2.0 + 2.0 * np.arange(9) - 0.5 / rate)
    truth = C_LAB + times[:, None] * drift
    assert np.linalg.norm(points - truth, axis=1).max() < 3e-4
    np.testing.assert_allclose(summary.drift_rate_m_s, drift, atol=2e-5)
    assert summary.max_deviation_m == pytest.approx(np.linalg.norm(drift) * 8, rel=0.2)
    with pytest.raises(MocapValueError, match="longer than the trial"):
        rcm.estimate_trocar_windows(markers, rate_hz=rate, window_s=30.0, step_s=1.0)


def _sksurgery_poses():
    import pandas as pd

    path = real_data_path("sksurgery-pivot-ndi") / "pivot_poses.csv"
    m = pd.read_csv(path).iloc[:, 1:17].to_numpy(dtype=float).reshape(-1, 4, 4)
    return m[:, :3, :3], m[:, :3, 3]


@pytest.mark.slow
def test_trocar_on_real_ndi_pivot_data():
    """Real NDI pointer pivoting about a fixed point (PROVENANCE.md reference values).

    Shaft lines come from the tracked poses: two virtual markers on the pointer's long
    axis, at 0 and 150 mm from the tool-frame origin along the unit tip-offset
    direction d = (-14.476, 395.143, -7.558)/|.| (only this direction, not the tip
    length or the pivot, is taken from the reference). Tolerance 2 mm: the reference is a
    different estimator (rigid 6-unknown pivot calibration); the lines miss the pivot by
    ~3 mm RMS, and with 1151 poses and an along-axis SD factor ~0.13 the statistical SD
    is a few tenths of a mm, so 2 mm allows for the estimators' different weighting.
    """
    R, t = _sksurgery_poses()
    d = np.array([-14.476, 395.143, -7.558])
    d /= np.linalg.norm(d)
    pivot_mm = np.array([-805.285, -85.448, -2112.066])

    def lines(direction):
        local = np.array([0.0, 150.0])[:, None] * direction            # tool frame, mm
        return (np.einsum("tij,kj->tki", R, local) + t[:, None, :]) * 1e-3  # tracker frame, m

    est = rcm.estimate_trocar(lines(d))
    dist_mm = np.linalg.norm(est.point_m * 1e3 - pivot_mm)
    assert dist_mm < 2.0, dist_mm                                        # measured ~0.59 mm
    assert np.linalg.norm(est.closest_point_m * 1e3 - pivot_mm) < 2.0    # measured ~0.08 mm
    assert est.converged and est.excursion_deg > 10
    assert est.rms_miss_m < 0.01
    # negative control: the tool-frame y axis misses the tip by ~16 mm, so lines along it
    # are not concurrent at the pivot and the estimate must be far off
    est_y = rcm.estimate_trocar(lines(np.array([0.0, 1.0, 0.0])))
    assert np.linalg.norm(est_y.point_m * 1e3 - pivot_mm) > 10.0


def test_closed_form_2x2_inverse_agrees_with_numpy_and_refuses_singular():
    from mocap.robot.trocar import _inv2

    A = np.random.default_rng(4).normal(size=(6, 2, 2)) + 3 * np.eye(2)
    np.testing.assert_allclose(_inv2(A), np.linalg.inv(A), rtol=1e-12)
    A[3] = [[1.0, 2.0], [2.0, 4.0]]
    with pytest.raises(np.linalg.LinAlgError):
        _inv2(A)


def test_model_covariance_matches_the_stacked_matrix_formulas():
    """The entry-wise 2 x 2 algebra of trocar_covariance against the textbook stacked form
    (numpy.linalg.inv / solve per frame), with a missing marker and anisotropic noise."""
    from mocap.robot.trocar import trocar_covariance

    rng = np.random.default_rng(11)
    T, K = 3000, 3
    c = np.array([0.1, -0.2, 0.3])
    u = rng.normal(size=(T, 3)) * [0.2, 0.2, 1.0]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    M = c + np.array([0.1, 0.2, 0.3])[None, :, None] * u[:, None] + rng.normal(0, 1e-4, (T, K, 3))
    M[::7, 1] = np.nan                                                    # frames with a marker missing
    A = rng.normal(size=(T, K, 3, 3)) * 1e-4
    S = A @ np.swapaxes(A, -1, -2) + 1e-9 * np.eye(3)
    got = trocar_covariance(M, S, c)

    valid = np.isfinite(M).all(axis=-1)
    D = np.where(valid[..., None], M - c, 0.0)
    _, vec = np.linalg.eigh(np.swapaxes(D, 1, 2) @ D)
    uu, B = vec[:, :, 2], vec[:, :, :2]
    d, z = (D @ uu[..., None])[..., 0], D @ B
    S2 = np.swapaxes(B, 1, 2)[:, None] @ np.where(valid[..., None, None], S, 0.0) @ B[:, None]
    S2[~valid] = np.eye(2)
    W = np.linalg.inv(S2) * valid[..., None, None]
    Wd, Wdd = (d[..., None, None] * W).sum(axis=1), ((d * d)[..., None, None] * W).sum(axis=1)
    tilt = np.linalg.solve(Wdd, (d[..., None] * (W @ z[..., None])[..., 0]).sum(axis=1)[..., None])[..., 0]
    resid = z - d[..., None] * tilt[:, None, :]
    chi2 = np.sum(resid * (W @ resid[..., None])[..., 0])
    BWd = B @ Wd
    F = (B @ W.sum(axis=1) @ np.swapaxes(B, 1, 2)).sum(axis=0) \
        - (BWd @ np.linalg.inv(Wdd) @ np.swapaxes(BWd, 1, 2)).sum(axis=0)
    dof = 2 * valid.sum() - 2 * T - 3
    assert got.dof == dof
    np.testing.assert_allclose(got.chi2_per_dof, chi2 / dof, rtol=1e-10)
    np.testing.assert_allclose(got.covariance_m2, np.linalg.inv(F) * max(1.0, chi2 / dof), rtol=1e-9)
