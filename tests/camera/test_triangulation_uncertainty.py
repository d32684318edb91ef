"""Triangulation covariance, pixel-noise estimates and calibration sensitivities against Monte Carlo."""

import numpy as np
import pytest

from helpers import four_cameras
from mocap.camera.dlt import project, solve_dlt
from mocap.camera.triangulate import (
    pixel_sd_from_residuals,
    pixel_sd_from_tracks,
    triangulate_dlt,
    triangulation_covariance,
)
from mocap.camera.uncertainty import calibration_sensitivity, dlt_parameter_covariance


def _project(dlt, X):
    return project(dlt, X)


def test_covariance_matches_monte_carlo_scatter():
    dlt = four_cameras()[0]
    X = np.array([[0.3, 0.6, 0.4], [0.9, 0.1, 1.2]])
    sd = np.array([0.4, 0.8, 0.5, 1.0])
    rng = np.random.default_rng(0)
    n = 4000
    uv = _project(dlt, X)[:, None] + rng.normal(size=(4, n, 2, 2)) * sd[:, None, None, None]
    tri = triangulate_dlt(dlt, uv)
    mc = np.array([np.cov(tri.points_m[:, p].T) for p in range(2)])
    cov = triangulation_covariance(dlt, X, np.ones((4, 2), bool), pixel_sd_px=sd)
    # the sample covariance of 4000 draws is good to ~2.2 % per entry on the diagonal
    np.testing.assert_allclose(np.diagonal(cov, axis1=1, axis2=2), np.diagonal(mc, axis1=1, axis2=2), rtol=0.08)
    np.testing.assert_allclose(cov, mc, atol=0.1 * np.abs(mc).max())


def test_covariance_nan_with_fewer_than_two_cameras_and_grows_when_one_drops():
    dlt = four_cameras()[0]
    X = np.array([[0.5, 0.5, 0.5]] * 3)
    used = np.array([[1, 1, 1], [1, 1, 0], [1, 0, 0], [1, 0, 0]], bool)
    cov = triangulation_covariance(dlt, X, used, pixel_sd_px=0.5)
    assert np.isnan(cov[2]).all()
    assert np.trace(cov[1]) > np.trace(cov[0])


def test_pixel_sd_estimates_recover_the_simulated_noise():
    dlt = four_cameras()[0]
    rng = np.random.default_rng(1)
    t = np.arange(3000) / 100.0
    X = np.stack([0.5 + 0.2 * np.sin(2 * np.pi * 0.5 * t), 0.5 + 0.1 * np.cos(2 * np.pi * 0.3 * t),
                  0.6 + 0.05 * t / t[-1]], axis=1)[:, None]                    # (T, 1, 3)
    sd = np.array([0.3, 0.5, 0.7, 0.4])
    uv = _project(dlt, X.reshape(-1, 3)).reshape(4, -1, 1, 2) + rng.normal(size=(4, len(t), 1, 2)) * sd[:, None, None, None]
    np.testing.assert_allclose(pixel_sd_from_tracks(uv), sd, rtol=0.06)
    tri = triangulate_dlt(dlt, uv)
    pooled = pixel_sd_from_residuals(tri.camera_residual_px, tri.used)
    assert np.all(np.isfinite(pooled))
    # residuals pool all cameras: the overall level is right within a few percent
    assert np.sqrt(np.mean(pooled**2)) == pytest.approx(np.sqrt(np.mean(sd**2)), rel=0.1)


def test_calibration_sensitivity_predicts_the_shift_from_a_parameter_error():
    dlt = four_cameras()[0]
    X = np.array([[0.2, 0.7, 0.4], [0.8, 0.3, 1.0]])
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pcov = np.stack([dlt_parameter_covariance(L, cube, pixel_sd_px=0.5) for L in dlt])
    S = calibration_sensitivity(dlt, pcov, X, np.ones((4, 2), bool))
    xi = np.random.default_rng(2).normal(size=44) * 1e-2
    chol = np.linalg.cholesky(pcov)
    dL = np.stack([chol[c] @ xi[11 * c:11 * c + 11] for c in range(4)])
    uv = _project(dlt, X)                                                       # pixels fixed by the true cameras
    shifted = triangulate_dlt(dlt + dL, uv, depth_iterations=6).points_m
    exact = triangulate_dlt(dlt, uv, depth_iterations=6).points_m
    np.testing.assert_allclose(shifted - exact, S @ xi, atol=2e-3 * np.abs(S @ xi).max() + 1e-9, rtol=0.05)


@pytest.mark.slow
def test_dlt_parameter_covariance_matches_refits():
    dlt = four_cameras()[0][0]
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    rng = np.random.default_rng(3)
    uv = project(dlt[None], cube)[0]
    fits = np.array([solve_dlt(cube, uv + rng.normal(size=uv.shape) * 0.5, refine=True).dlt for _ in range(600)])
    cov = dlt_parameter_covariance(dlt, cube, pixel_sd_px=0.5)
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), fits.std(axis=0), rtol=0.15)


def test_calibration_covariance_equals_the_sensitivities_outer_product():
    from mocap.camera.uncertainty import calibration_covariance

    dlt = four_cameras()[0]
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pcov = np.stack([dlt_parameter_covariance(L, cube, pixel_sd_px=0.5) for L in dlt])
    X = np.array([[0.2, 0.7, 0.4], [0.8, 0.3, 1.0], [0.5, 0.5, 0.5]])
    used = np.array([[1, 1, 1], [1, 0, 1], [1, 1, 0], [0, 1, 0]], bool)
    S = calibration_sensitivity(dlt, pcov, X, used)
    np.testing.assert_allclose(calibration_covariance(dlt, pcov, X, used), S @ np.swapaxes(S, 1, 2), rtol=1e-9)


def test_decimated_calibration_field_matches_the_full_computation():
    """Every 10th frame exact, interpolated between, exact where the cameras change or a marker is lost."""
    from mocap.camera.uncertainty import calibration_covariance, decimated_field, expand_field

    dlt = four_cameras()[0]
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    pcov = np.stack([dlt_parameter_covariance(L, cube, pixel_sd_px=0.5) for L in dlt])
    T = 3000                                                       # 30 s at 100 Hz, two markers
    t = np.arange(T) / 100.0
    path = np.stack([0.5 + 0.3 * np.sin(0.9 * t), 0.5 + 0.2 * np.cos(1.3 * t), 0.5 + 0.1 * np.sin(2.1 * t)], -1)
    X = np.stack([path, path + [0.05, 0.0, 0.1]], axis=1)                            # (T, 2, 3)
    X += np.random.default_rng(3).normal(size=X.shape) * 5e-4                          # raw points' noise
    used = np.ones((4, T, 2), bool)
    used[1, 1003:1017, 0] = False                                  # a camera lost between knots
    used[2, 2500:2600, 1] = False
    X[1500:1504, 1] = np.nan                                       # a marker lost
    used[:, 1500:1504, 1] = False

    def field(P, U):
        return calibration_covariance(dlt, pcov, P, U)

    full = field(X.reshape(-1, 3), used.reshape(4, -1)).reshape(T, 2, 3, 3)
    approx = expand_field(*decimated_field(field, X, used, step=10)).reshape(T, 2, 3, 3)
    np.testing.assert_array_equal(np.isnan(approx), np.isnan(full))
    sd_full, sd = (np.sqrt(np.diagonal(c, axis1=-2, axis2=-1)) for c in (full, approx))
    ok = np.isfinite(sd_full)
    assert np.max(np.abs(sd[ok] / sd_full[ok] - 1)) < 0.01          # the documented bound
    np.testing.assert_array_equal(approx[::10], full[::10])        # knots are exact
    for t, m in ((1002, 0), (1003, 0), (1016, 0), (1017, 0), (1499, 1), (1504, 1), (2499, 1), (2600, 1)):
        np.testing.assert_array_equal(approx[t, m], full[t, m])    # so are both sides of a camera change
    every = expand_field(*decimated_field(field, X, used, step=1)).reshape(T, 2, 3, 3)
    np.testing.assert_array_equal(every, full)                     # step 1 is the full computation


def test_inv3_agrees_with_numpy():
    from mocap.camera.uncertainty import inv3

    A = np.random.default_rng(0).normal(size=(500, 3, 3))
    A = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
    np.testing.assert_allclose(inv3(A), np.linalg.inv(A), rtol=1e-9, atol=1e-9 * np.abs(np.linalg.inv(A)).max())


def test_inv3_refuses_a_singular_matrix_as_numpy_does():
    from mocap.camera.uncertainty import inv3

    A = np.tile(np.eye(3), (4, 1, 1))
    A[2] = 0.0
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.inv(A)
    with pytest.raises(np.linalg.LinAlgError):
        inv3(A)
    A[2] = np.nan                                   # missing data stays missing, as in numpy
    assert np.isnan(inv3(A)[2]).all() and np.allclose(inv3(A)[[0, 1, 3]], np.eye(3))
