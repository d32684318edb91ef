import numpy as np
import pytest

from helpers import four_cameras
from mocap.camera.cameraset import CameraSet
from mocap.camera.dlt import project
from mocap.core.errors import MocapValueError
from mocap.camera.triangulate import triangulate_dlt

DLT, *_ = four_cameras()


def _points(rng, shape):
    return rng.uniform(0, 1, shape + (3,)) * [1.5, 1.5, 1.2] + [-0.25, -0.25, 0.0]


def test_noise_free_exact_for_every_camera_subset():
    rng = np.random.default_rng(0)
    X = _points(rng, (50, 2))
    uv = project(DLT, X)
    for mask in [(1, 1, 0, 0), (0, 1, 0, 1), (1, 1, 1, 0), (1, 1, 1, 1)]:
        sub = uv.copy()
        sub[~np.array(mask, bool)] = np.nan
        tri = triangulate_dlt(DLT, sub)
        np.testing.assert_allclose(tri.points_m, X, atol=1e-9)
        assert np.all(tri.n_cameras == sum(mask))
        assert np.all(tri.residual_px < 1e-6)


def test_fewer_than_two_cameras_is_nan():
    rng = np.random.default_rng(1)
    X = _points(rng, (10,))
    uv = project(DLT, X)
    uv[1:, :5] = np.nan           # only camera 0 sees points 0-4
    uv[:, 7] = np.nan             # nobody sees point 7
    tri = triangulate_dlt(DLT, uv)
    assert np.isnan(tri.points_m[:5]).all() and np.isnan(tri.points_m[7]).all()
    assert np.isnan(tri.residual_px[:5]).all()
    assert list(tri.n_cameras[:5]) == [1] * 5 and tri.n_cameras[7] == 0
    assert np.isfinite(tri.points_m[[5, 6, 8, 9]]).all()


def test_unweighted_equals_per_point_lstsq_of_eq4():
    rng = np.random.default_rng(2)
    X = _points(rng, (200,))
    uv = project(DLT, X) + rng.normal(0, 0.5, (4, 200, 2))
    uv[rng.random((4, 200)) < 0.3] = np.nan
    tri = triangulate_dlt(DLT, uv, weighting="none")
    for n in range(200):
        rows, rhs = [], []
        for c in range(4):
            u, v = uv[c, n]
            if np.isnan(u):
                continue
            L = DLT[c]
            rows += [[L[0] - L[8] * u, L[1] - L[9] * u, L[2] - L[10] * u],
                     [L[4] - L[8] * v, L[5] - L[9] * v, L[6] - L[10] * v]]
            rhs += [u - L[3], v - L[7]]
        if len(rows) < 4:
            assert np.isnan(tri.points_m[n]).all()
            continue
        ref = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
        np.testing.assert_allclose(tri.points_m[n], ref, atol=1e-10)


def _predicted_rms(dlt, X, sigma, eps=1e-6):
    """sqrt(trace(σ² (JᵀJ)⁻¹)): the error of reprojection least squares, first order."""
    out = []
    for x in X:
        J = np.zeros((2 * len(dlt), 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = eps
            J[:, k] = ((project(dlt, x + d) - project(dlt, x - d)) / (2 * eps)).ravel()
        out.append(np.trace(np.linalg.inv(J.T @ J)) * sigma**2)
    return np.sqrt(np.mean(out))


def test_error_consistent_with_pixel_noise():
    rng = np.random.default_rng(4)
    sigma = 0.5
    X = _points(rng, (40,))
    Xr = np.repeat(X[None], 200, axis=0)             # 200 noisy trials of 40 points
    uv = project(DLT, Xr) + rng.normal(0, sigma, (4,) + Xr.shape[:2] + (2,))
    tri = triangulate_dlt(DLT, uv)
    rms = np.sqrt(np.mean(np.sum((tri.points_m - Xr) ** 2, axis=-1)))
    assert rms == pytest.approx(_predicted_rms(DLT, X, sigma), rel=0.05)
    # Residual: 8 equations, 3 unknowns -> E[residual²] = 2σ² (8-3)/8 per camera.
    assert np.sqrt(np.mean(tri.residual_px**2)) == pytest.approx(sigma * np.sqrt(2 * 5 / 8), rel=0.03)


def test_depth_weighting_lowers_reprojection_error():
    rng = np.random.default_rng(5)
    X = _points(rng, (2000,))
    uv = project(DLT, X) + rng.normal(0, 1.0, (4, 2000, 2))
    plain = triangulate_dlt(DLT, uv, weighting="none")
    depth = triangulate_dlt(DLT, uv, weighting="depth")
    assert np.mean(depth.residual_px**2) < np.mean(plain.residual_px**2)


def test_outlier_camera_rejected():
    rng = np.random.default_rng(6)
    X = _points(rng, (300,))
    uv = project(DLT, X) + rng.normal(0, 0.5, (4, 300, 2))
    bad = uv.copy()
    bad[2, :100, 0] += 25.0                           # camera 2 mislabels 100 points
    keep = triangulate_dlt(DLT, bad)
    rej = triangulate_dlt(DLT, bad, reject_outliers=True)
    err_keep = np.linalg.norm(keep.points_m - X, axis=-1)
    err_rej = np.linalg.norm(rej.points_m - X, axis=-1)
    assert err_keep[:100].mean() > 5 * err_rej[:100].mean()
    assert not rej.used[2, :100].any() and rej.used[:, 100:].all()
    assert np.all(rej.n_cameras[:100] == 3)
    # The rejected camera's residual is still reported.
    assert np.all(rej.camera_residual_px[2, :100] > 10)
    assert 1.0 < rej.outlier_threshold_px < 4.0


def test_outlier_rejection_keeps_two_cameras():
    rng = np.random.default_rng(7)
    X = _points(rng, (20,))
    uv = project(DLT, X)
    uv[2:] = np.nan
    uv[0, :, 0] += 50.0                               # with two cameras nothing can be dropped
    tri = triangulate_dlt(DLT, uv, reject_outliers=True, outlier_threshold_px=1.0)
    assert np.all(tri.n_cameras == 2)


def test_camera_set_shape_and_errors():
    cams = CameraSet(("a", "b", "c", "d"), DLT)
    X = np.zeros((7, 3, 3)) + 0.5
    uv = cams.project(X)
    assert uv.shape == (4, 7, 3, 2)
    tri = cams.triangulate(uv)
    assert tri.points_m.shape == (7, 3, 3) and tri.used.shape == (4, 7, 3)
    np.testing.assert_allclose(cams.residuals(X, uv), 0, atol=1e-9)
    with pytest.raises(MocapValueError):
        triangulate_dlt(DLT, uv[:3])
    with pytest.raises(MocapValueError, match="not in the calibration"):
        cams.subset(["a", "z"])
    back = CameraSet.from_dict(cams.to_dict())
    np.testing.assert_array_equal(back.dlt, cams.dlt)
    assert back.names == cams.names
