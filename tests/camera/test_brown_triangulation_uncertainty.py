"""The triangulation covariance of Brown cameras carries the lens's Jacobian (issue 26, item 3).

The reference is written here, independently of mocap.camera: the Brown projection, its
inverse by Newton's method, and the least-squares point of the undistorted pixels (what
the triangulation estimates), differentiated by central differences with respect to every
observed pixel. ``σ² J Jᵀ`` of that is the first-order covariance the code must give.
"""

import numpy as np
import pytest

from helpers import four_cameras
from mocap.camera.cameraset import CameraSet
from mocap.camera.distortion import BrownCamera, distort_normalized, distortion_jacobian
from mocap.camera.triangulate import triangulation_covariance

DIST = np.array([0.3, 0.05, 0.002, -0.001, 0.0])   # k1 k2 p1 p2 k3


def _brown(xy, d):
    x, y = xy
    r2 = x * x + y * y
    rad = 1 + d[0] * r2 + d[1] * r2**2 + d[4] * r2**3
    return np.array([x * rad + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x),
                     y * rad + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y])


def _undistort(uv, K, d):
    """Observed pixel -> ideal pinhole pixel, Newton on the test's own distortion."""
    f, c = np.array([K[0, 0], K[1, 1]]), K[:2, 2]
    target = (uv - c) / f
    xy = target.copy()
    for _ in range(30):
        h = 1e-7
        J = np.column_stack([(_brown(xy + h * e, d) - _brown(xy - h * e, d)) / (2 * h) for e in np.eye(2)])
        xy = xy - np.linalg.solve(J, _brown(xy, d) - target)
    return xy * f + c


def _point(P_list, uv_obs, K, d, X0):
    """Least squares of the undistorted pixels against the pinholes (Gauss-Newton)."""
    ideal = [_undistort(uv, K, d) for uv in uv_obs]
    X = X0.copy()
    for _ in range(20):
        r, J = [], []
        for P, u in zip(P_list, ideal):
            h = P @ np.append(X, 1.0)
            r.append(h[:2] / h[2] - u)
            J.append((P[:2, :3] * h[2] - np.outer(h[:2], P[2, :3])) / h[2] ** 2)
        r, J = np.concatenate(r), np.concatenate(J)
        X = X - np.linalg.lstsq(J, r, rcond=None)[0]
    return X


def _rig():
    dlt, K, Rs, Cs = four_cameras()
    lenses = [BrownCamera(K, DIST, R, -R @ C) for R, C in zip(Rs, Cs)]
    P_list = [K @ np.column_stack([R, -R @ C]) for R, C in zip(Rs, Cs)]
    return K, lenses, P_list


def _observe(lenses, X):
    return [lens.project(X) for lens in lenses]


@pytest.mark.parametrize("X", [np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0]), np.array([1.0, 0.0, 1.0])])
def test_covariance_matches_finite_differences_of_the_brown_triangulation(X):
    K, lenses, P_list = _rig()
    uv = _observe(lenses, X)
    sd = np.array([0.5, 0.7, 0.4, 0.6])
    h = 1e-4
    J = np.zeros((3, 8))
    for c in range(4):
        for a in range(2):
            plus = [u.copy() for u in uv]
            minus = [u.copy() for u in uv]
            plus[c][a] += h
            minus[c][a] -= h
            J[:, 2 * c + a] = (_point(P_list, plus, K, DIST, X) - _point(P_list, minus, K, DIST, X)) / (2 * h)
    ref = J @ np.diag(np.repeat(sd**2, 2)) @ J.T

    cams = CameraSet(("a", "b", "c", "d"), np.stack([lens.pinhole_dlt() for lens in lenses]), lenses=tuple(lenses))
    tri = cams.triangulate(np.stack(uv)[:, None])
    np.testing.assert_allclose(tri.points_m[0], X, atol=1e-7)          # the estimator the reference differentiates
    used = np.ones((4, 1), bool)
    cov = triangulation_covariance(cams.dlt, tri.points_m, used, pixel_sd_px=sd,
                                   lenses=[(lens.K, lens.dist) for lens in lenses])[0]
    np.testing.assert_allclose(cov, ref, rtol=2e-4, atol=1e-6 * np.abs(ref).max())
    # without the lens's Jacobian the variances are off by several per cent at a cube corner
    plain = triangulation_covariance(cams.dlt, tri.points_m, used, pixel_sd_px=sd)[0]
    ratio = np.diag(plain) / np.diag(ref)
    assert np.max(np.abs(ratio - 1)) > 0.01


def test_distortion_jacobian_matches_central_differences():
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.4, 0.4, (20, 2))
    d = np.array([0.3, -0.1, 0.01, -0.02, 0.05])
    J = distortion_jacobian(xy, d)
    h = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (distort_normalized(xy + e, d) - distort_normalized(xy - e, d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, rtol=1e-7, atol=1e-9)


def test_no_distortion_gives_the_pinhole_covariance():
    K, lenses, _ = _rig()
    flat = [BrownCamera(lens.K, np.zeros(5), lens.R, lens.t_m) for lens in lenses]
    dlt = np.stack([lens.pinhole_dlt() for lens in flat])
    X = np.array([[0.2, 0.7, 0.4]])
    used = np.ones((4, 1), bool)
    a = triangulation_covariance(dlt, X, used, pixel_sd_px=0.5)
    b = triangulation_covariance(dlt, X, used, pixel_sd_px=0.5, lenses=[(x.K, x.dist) for x in flat])
    np.testing.assert_allclose(a, b, rtol=1e-12)


def test_ideal_pixel_covariance_with_skew_is_the_undistortions_jacobian():
    """A lens profile's K may carry skew: the covariance of the undistorted pixel is then
    σ² (∂u_ideal/∂u_obs)(∂u_ideal/∂u_obs)ᵀ, here by central differences of the test's own
    inverse (Newton on its Brown formula with the full K)."""
    from mocap.camera.distortion import ideal_pixel_covariance

    K = np.array([[1500.0, 12.0, 640.0], [0.0, 1480.0, 500.0], [0.0, 0.0, 1.0]])
    Kinv = np.linalg.inv(K)

    def observed(uv_ideal):
        xy = (Kinv @ np.append(uv_ideal, 1.0))[:2]
        return (K @ np.append(_brown(xy, DIST), 1.0))[:2]

    def ideal(uv_obs):
        u = uv_obs.copy()
        for _ in range(30):                   # Newton on observed(u) = uv_obs, its Jacobian by differences
            h = 1e-4
            J = np.column_stack([(observed(u + h * e) - observed(u - h * e)) / (2 * h) for e in np.eye(2)])
            u = u - np.linalg.solve(J, observed(u) - uv_obs)
        return u

    sigma = 0.7
    for uv in ([1100.0, 900.0], [200.0, 120.0], [650.0, 480.0]):
        uv = np.asarray(uv)
        obs = observed(uv)
        h = 1e-3
        D = np.column_stack([(ideal(obs + h * e) - ideal(obs - h * e)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(ideal_pixel_covariance(uv, K, DIST, sigma), sigma**2 * D @ D.T, rtol=1e-5)
