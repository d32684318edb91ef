"""Tool pose from partial views (mocap.robot.reconstruct, equations.md §g.5)."""

import numpy as np
import pytest

from mocap.camera.dlt import project
from mocap.robot.reconstruct import (
    MISS_SD_FLOOR_M,
    fit_tool_poses,
    reconstruct_tool_markers,
    tool_offsets,
    trocar_miss_scatter,
)
from helpers import four_cameras

C_TROCAR = np.array([0.5, 0.5, 0.6])
OFFSETS = np.array([0.0, 0.15])


def _cameras():
    return four_cameras(target=(0.5, 0.5, 0.7))[0]


def _shafts(T, seed):
    """T pivoting two-marker shafts through C_TROCAR: markers (T, 2, 3), directions (T, 3)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(-0.5, 0.5, (T, 2))
    u = np.stack([np.sin(th[:, 0]), np.sin(th[:, 1]), -np.ones(T)], axis=1)
    u /= np.linalg.norm(u, axis=1, keepdims=True)                 # pointing down into the port
    lam = rng.uniform(0.25, 0.35, T)                              # first marker -> trocar
    X1 = C_TROCAR[None] - lam[:, None] * u
    return X1[:, None, :] + OFFSETS[None, :, None] * u[:, None, :], u


def test_exact_pose_from_one_camera_per_marker():
    L = _cameras()
    X, u = _shafts(40, seed=1)
    uv = project(L, X)                                            # (C, T, 2, 2), noise-free
    uv[:, :, 0][[1, 2, 3]] = np.nan                               # T1 only in cam1
    uv[:, :, 1][[0, 2, 3]] = np.nan                               # T2 only in cam2
    rng = np.random.default_rng(2)
    start_u = u + rng.normal(0, 0.05, u.shape)
    poses = fit_tool_poses(L, uv, np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=1e-4,
                           point_init_m=X[:, 0] + rng.normal(0, 0.01, (40, 3)), direction_init=start_u)
    assert poses.converged.all()
    np.testing.assert_allclose(poses.markers_m, X, atol=1e-8)
    assert poses.residual_px.max() < 1e-6 and (poses.n_observations == 2).all()
    assert poses.plausible().all()


def test_covariance_matches_monte_carlo():
    """One pose observed 4000 times with fresh pixel noise (each marker by one camera): the
    scatter of the placed markers agrees with the first-order covariance."""
    L = _cameras()
    X, u = _shafts(1, seed=3)
    n = 4000
    sd = np.array([0.5, 0.7, 0.5, 0.6])
    uv0 = project(L, np.repeat(X, n, axis=0))                     # (C, n, 2, 2)
    rng = np.random.default_rng(4)
    uv = uv0 + rng.normal(0, 1, uv0.shape) * sd[:, None, None, None]
    uv[:, :, 0][[2, 3]] = np.nan                                  # T1 in cam1 and cam2
    uv[:, :, 1][[0, 1, 3]] = np.nan                               # T2 in cam3 only
    poses = fit_tool_poses(L, uv, sd, OFFSETS, C_TROCAR, miss_sd_m=5e-4, point_init_m=np.repeat(X[:, 0], n, 0),
                           direction_init=np.repeat(u, n, 0))
    for k in range(2):
        emp = np.cov(poses.markers_m[:, k].T)
        pred = poses.covariance_m2[:, k].mean(axis=0)
        np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(pred)), rtol=0.08)
        np.testing.assert_allclose(poses.markers_m[:, k].mean(axis=0), X[0, k],
                                   atol=4 * np.sqrt(np.diag(pred)).max() / np.sqrt(n))
    # the two markers move together: the 6 x 6 scatter against the pixel part's blocks (the
    # prior's residual is the same in every draw here, so the scatter is the pixel noise's)
    emp = np.cov(poses.markers_m.reshape(n, 6).T)
    pred = poses.pixel_cross_m2.mean(axis=0).transpose(0, 2, 1, 3).reshape(6, 6)
    scale = np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    np.testing.assert_array_less(np.abs(emp - pred), 0.08 * scale)
    assert np.abs(emp[:3, 3:] / scale[:3, 3:]).max() > 0.5        # strongly correlated: worth carrying


def test_calibration_covariance_matches_monte_carlo():
    """DLT parameters drawn from their covariance (one draw per frame here): the placed
    markers' scatter agrees with the calibration part of the covariance."""
    L = _cameras()
    X, u = _shafts(1, seed=5)
    rng = np.random.default_rng(6)
    # a small DLT covariance: 1e-3 relative on every parameter, random correlations
    A = rng.normal(0, 1, (4, 11, 11)) * 1e-4 * np.abs(L)[:, :, None]
    SL = A @ A.transpose(0, 2, 1) / 11
    n = 600
    uv_true = project(L, X)                                       # (C, 1, 2, 2), the true cameras
    pts = []
    for _ in range(n):
        Lp = L + np.einsum("cij,cj->ci", np.linalg.cholesky(SL + 1e-30 * np.eye(11)), rng.normal(0, 1, (4, 11)))
        uv = uv_true.copy()
        uv[:, :, 0][[2, 3]] = np.nan
        uv[:, :, 1][[0, 1, 3]] = np.nan
        p = fit_tool_poses(Lp, uv, np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=5e-4, point_init_m=X[:, 0],
                           direction_init=u)
        pts.append(p.markers_m[0])
    pts = np.array(pts)
    uv = uv_true.copy()
    uv[:, :, 0][[2, 3]] = np.nan
    uv[:, :, 1][[0, 1, 3]] = np.nan
    ref = fit_tool_poses(L, uv, np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=5e-4, point_init_m=X[:, 0],
                         direction_init=u, dlt_covariances=SL)
    for k in range(2):
        emp = np.sqrt(np.diag(np.cov(pts[:, k].T)))
        pred = np.sqrt(np.diag(ref.calibration_covariance_m2[0, k]))
        np.testing.assert_allclose(emp, pred, rtol=0.15)


def test_calibration_sensitivity_matches_refits_with_perturbed_cameras():
    """∂X/∂ξ against central differences: refit with one whitened DLT error ξ_j = ±h at a
    time (δL_c = chol(Σ_Lc) ξ_c), noise-free views, one camera per marker."""
    L = _cameras()
    X, u = _shafts(3, seed=9)
    rng = np.random.default_rng(10)
    A = rng.normal(0, 1, (4, 11, 11)) * 1e-4 * np.abs(L)[:, :, None]
    SL = A @ A.transpose(0, 2, 1) / 11 + 1e-14 * np.eye(11)
    chol = np.linalg.cholesky(SL)
    uv = project(L, X)
    uv[:, :, 0][[1, 2, 3]] = np.nan                               # T1 in cam1 only
    uv[:, :, 1][[0, 2, 3]] = np.nan                               # T2 in cam2 only

    def fit(Lp, **kw):
        return fit_tool_poses(Lp, uv, np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=5e-4, point_init_m=X[:, 0],
                              direction_init=u, n_iter=60, **kw)

    ref = fit(L, dlt_covariances=SL)
    S = ref.calibration_sensitivity                               # (3, 2, 3, 44)
    h = 1e-3
    for c, j in ((0, 0), (0, 9), (1, 3), (1, 10), (2, 5)):        # cameras 3-4 see nothing: zero columns
        xi = np.zeros(11)
        xi[j] = h
        d = [fit(L + np.eye(4)[c][:, None] * (chol[c] @ (sgn * xi))[None]).markers_m for sgn in (1, -1)]
        fd = (d[0] - d[1]) / (2 * h)
        np.testing.assert_allclose(S[..., 11 * c + j], fd, rtol=1e-3, atol=1e-3 * np.abs(fd).max() + 1e-12)
    np.testing.assert_allclose(S[..., 22:], 0.0, atol=1e-15)


def test_trocar_sensitivity_matches_monte_carlo_of_the_miss():
    """Noise-free views, each marker in one camera; the true line misses the trocar the prior
    is given by a random 2D offset of SD σ_m across it (a trocar moving with the tissue):
    the markers' scatter agrees with S Sᵀ of ∂X/∂ε, and S Sᵀ is less than the whole
    covariance (the pixel noise has the rest)."""
    L = _cameras()
    X, u = _shafts(1, seed=11)
    rng = np.random.default_rng(12)
    n, sd_miss = 3000, 1e-3
    a = np.array([1.0, 0.0, 0.0]) - u[0] * u[0, 0]
    e1 = a / np.linalg.norm(a)
    e2 = np.cross(u[0], e1)
    offsets = rng.normal(0, sd_miss, (n, 2)) @ np.stack([e1, e2])  # the true line misses C by this
    uv = project(L, np.repeat(X, n, axis=0))
    uv[:, :, 0][[1, 2, 3]] = np.nan
    uv[:, :, 1][[0, 2, 3]] = np.nan
    pts = np.array([fit_tool_poses(L, uv[:, i:i + 1], np.full(4, 0.5), OFFSETS, C_TROCAR + offsets[i],
                                   miss_sd_m=sd_miss, point_init_m=X[:, 0], direction_init=u).markers_m[0]
                    for i in range(0, n, 10)])
    ref = fit_tool_poses(L, uv[:, :1], np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=sd_miss,
                         point_init_m=X[:, 0], direction_init=u)
    S = ref.trocar_sensitivity[0]                                 # (2, 3, 2)
    for k in range(2):
        pred = S[k] @ S[k].T
        emp = np.cov(pts[:, k].T)
        np.testing.assert_allclose(np.sqrt(np.diag(emp)), np.sqrt(np.diag(pred)), rtol=0.12)
        assert np.all(np.diag(pred) < np.diag(ref.covariance_m2[0, k]))


def test_reconstruct_places_only_what_is_missing_and_drops_a_gross_error():
    L = _cameras()
    X, _ = _shafts(300, seed=7)
    rng = np.random.default_rng(8)
    uv = project(L, X) + rng.normal(0, 0.3, (4, 300, 2, 2))
    hidden = np.zeros((300, 2), bool)
    uv[:, 100:140, 1] = np.nan                                    # T2 blind: T1 still in 4 cameras
    hidden[100:140, 1] = True
    uv[1:, 200:230, 0] = np.nan                                   # T1 in cam1 only, T2 in cam4 only
    uv[:3, 200:230, 1] = np.nan
    hidden[200:230] = True
    uv[0, 215, 0] += 60.0                                         # one gross error there
    pts = np.where(hidden[..., None], np.nan, X + rng.normal(0, 2e-4, X.shape))
    rec = reconstruct_tool_markers(L, uv, pts, np.full(4, 0.3), OFFSETS, C_TROCAR, miss_sd_m=3e-4)
    assert rec.attempted.sum() == 70
    assert rec.dropped.tolist().count(True) == 1 and rec.dropped[215]
    expect = hidden.copy()
    expect[215] = False
    np.testing.assert_array_equal(rec.placed, expect)
    e = np.linalg.norm(rec.points_m[rec.placed] - X[rec.placed], axis=-1)
    assert e.max() < 0.01
    z = np.abs(rec.points_m - X)[rec.placed] / np.sqrt(np.diagonal(rec.covariance_m2[rec.placed], axis1=-2, axis2=-1))
    assert z.max() < 5 and 0.9 < np.mean(z < 1.96) <= 1.0


def test_nothing_to_do_is_nothing_placed():
    L = _cameras()
    X, _ = _shafts(20, seed=9)
    rec = reconstruct_tool_markers(L, project(L, X), X, np.full(4, 0.5), OFFSETS, C_TROCAR)
    assert not rec.attempted.any() and not rec.placed.any() and np.isnan(rec.points_m).all()


def test_offsets_and_miss_scatter():
    X, u = _shafts(2000, seed=10)
    np.testing.assert_allclose(tool_offsets(X), OFFSETS, atol=1e-12)
    rng = np.random.default_rng(11)
    sig = 3e-4
    noisy = X + rng.normal(0, sig, X.shape)
    cov = np.broadcast_to(sig**2 * np.eye(3), X.shape + (3,))
    s = trocar_miss_scatter(noisy, cov, C_TROCAR)
    assert s["observed_rms_m"] == pytest.approx(s["noise_rms_m"], rel=0.05)
    assert s["sd_m"] == pytest.approx(MISS_SD_FLOOR_M, rel=0.6)
    # lines that truly miss the trocar by 2 mm per axis (a moving port): recovered
    shift = rng.normal(0, 2e-3, (2000, 3))
    shift -= np.einsum("ti,ti->t", shift, u)[:, None] * u     # across the line: 2 mm on each of its two axes
    s = trocar_miss_scatter(noisy + shift[:, None], cov, C_TROCAR)
    assert s["sd_m"] == pytest.approx(2e-3, rel=0.1)


def test_one_marker_seen_takes_the_shaft_side_of_the_trocar_from_the_measured_frames():
    """Markers named distal first (the trocar behind the first marker): with only one marker
    seen, the cost cannot tell u from -u, so the start must not put the hidden marker on the
    trocar's side of the seen one (0.3 m off with no warning)."""
    L = _cameras()
    X, _ = _shafts(300, seed=7)
    X = X[:, ::-1].copy()                                         # distal marker first
    rng = np.random.default_rng(8)
    uv = project(L, X) + rng.normal(0, 0.3, (4, 300, 2, 2))
    uv[:, 100:140, 1] = np.nan                                    # the proximal one blind
    pts = X + rng.normal(0, 2e-4, X.shape)
    pts[100:140, 1] = np.nan
    rec = reconstruct_tool_markers(L, uv, pts, np.full(4, 0.3), OFFSETS, C_TROCAR, miss_sd_m=3e-4)
    assert rec.placed[100:140, 1].all()
    e = np.linalg.norm(rec.points_m[rec.placed] - X[rec.placed], axis=-1)
    assert e.max() < 0.01


def test_a_shaft_along_the_only_cameras_ray_is_dropped_not_placed_with_a_confident_sd():
    """One camera sees both markers and the shaft points at it: the depth along the ray is
    barely determined and the first-order SD no longer describes the error. Kept frames must
    have errors their SDs cover (none over 5 SDs); the rest are dropped."""
    from mocap.camera.dlt import camera_center

    L = _cameras()
    u = C_TROCAR - camera_center(L[0])
    u /= np.linalg.norm(u)
    X1 = C_TROCAR - 0.3 * u
    X = np.stack([X1, X1 + 0.15 * u])[None]
    n = 300
    rng = np.random.default_rng(11)
    uv = project(L, np.repeat(X, n, 0)) + rng.normal(0, 0.5, (4, n, 2, 2))
    uv[1:] = np.nan                                               # cam1 alone
    p = fit_tool_poses(L, uv, np.full(4, 0.5), OFFSETS, C_TROCAR, miss_sd_m=3e-4,
                       point_init_m=np.repeat(X[:, 0], n, 0) + 0.003, direction_init=np.repeat(u[None], n, 0))
    ok = p.plausible()
    sd = np.sqrt(np.diagonal(p.covariance_m2[ok], axis1=-2, axis2=-1))
    z = np.abs(p.markers_m[ok] - X) / sd
    assert not ok.any() or z.max() < 5
