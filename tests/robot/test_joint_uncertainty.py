"""Trocar covariance (model and sandwich), its sensitivity, and the IK Jacobian."""

import warnings

import numpy as np
import pytest

from helpers import rx, ry
from mocap.robot import (
    estimate_trocar,
    ik_jacobian,
    inverse_kinematics,
    joint_covariance,
    trocar_covariance,
    trocar_covariance_sandwich,
    trocar_point_sensitivity,
)
from uncertainty_harness import simulated_trocar_session

CHI2_3_95 = 7.814727903251178       # scipy.stats.chi2.ppf(0.95, 3)


def _fit(M):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_trocar(M).point_m


def _shaft(T=40, seed=0):
    rng = np.random.default_rng(seed)
    C = np.array([0.1, 0.2, 0.8])
    R = rx(0.3) @ ry(-0.2)
    a = rng.uniform(-0.3, 0.3, (T, 2))
    u = np.stack([np.sin(a[:, 1]), -np.sin(a[:, 0]) * np.cos(a[:, 1]), np.cos(a[:, 0]) * np.cos(a[:, 1])], 1) @ R.T
    s3 = rng.uniform(0.05, 0.12, T)
    M = C + np.stack([s3 - 0.4, s3 - 0.25], 1)[..., None] * u[:, None]
    return M, C, R


def test_ik_jacobian_predicts_a_small_perturbation():
    M, C, R = _shaft()
    J = ik_jacobian(M, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.25)
    d = np.random.default_rng(1).normal(size=M.shape) * 1e-6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = inverse_kinematics(M, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.25)
        b = inverse_kinematics(M + d, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.25)
    change = np.column_stack([b.phi1_rad - a.phi1_rad, b.phi2_rad - a.phi2_rad, b.s3_m - a.s3_m, b.tip_m - a.tip_m])
    np.testing.assert_allclose(np.einsum("tij,tj->ti", J, d.reshape(len(M), -1)), change, atol=3e-10)   # 2nd order: (1e-6 / 0.15)² rad


def test_joint_covariance_adds_the_trocar_on_s3_only():
    M, C, R = _shaft(T=5)
    J = ik_jacobian(M, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.25)
    cov = np.broadcast_to(np.eye(3) * 1e-6, M.shape + (3,))
    base = joint_covariance(J, cov)
    u = (M[:, 1] - M[:, 0]) / np.linalg.norm(M[:, 1] - M[:, 0], axis=1)[:, None]
    with_trocar = joint_covariance(J, cov, trocar_covariance=np.eye(3) * 4e-6, s3_trocar_gradient=-u)
    diff = with_trocar - base
    np.testing.assert_allclose(diff[:, 2, 2], 4e-6)
    diff[:, 2, 2] = 0
    assert np.abs(diff).max() == 0


def test_trocar_sensitivity_is_the_derivative_of_the_fit_and_a_common_shift_moves_it_alike():
    rng = np.random.default_rng(0)
    M, _, _ = simulated_trocar_session(rng, n_frames=60)
    c0 = _fit(M)
    G = trocar_point_sensitivity(M, c0)
    np.testing.assert_allclose(G.sum(axis=(0, 1)), np.eye(3), atol=1e-9)
    d = rng.normal(size=M.shape) * 1e-7
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        c1 = estimate_trocar(M + d, tol_m=1e-14, max_iter=2000).point_m
        c0 = estimate_trocar(M, tol_m=1e-14, max_iter=2000).point_m
    np.testing.assert_allclose(np.einsum("tkij,tkj->i", G, d), c1 - c0, rtol=0.05, atol=2e-10)


@pytest.mark.slow
def test_trocar_within_its_95_percent_ellipsoid_in_95_percent_of_sessions():
    rng = np.random.default_rng(11)
    inside_model, inside_sandwich, n = 0, 0, 300
    for _ in range(n):
        M, cov, C = simulated_trocar_session(rng, n_frames=120)
        c = _fit(M)
        e = c - C
        model = trocar_covariance(M, cov, c)
        inside_model += e @ np.linalg.solve(model.covariance_m2, e) <= CHI2_3_95
        sandwich = trocar_covariance_sandwich(M, c)
        inside_sandwich += e @ np.linalg.solve(sandwich, e) <= CHI2_3_95
    # binomial SE of a share near 0.95 over 300 sessions: 1.3 %
    assert 0.91 <= inside_model / n <= 0.99
    assert 0.89 <= inside_sandwich / n <= 0.99


def test_closed_form_two_marker_jacobian_equals_central_differences():
    from mocap.robot.rcm import _ik_jacobian_fd

    rng = np.random.default_rng(11)
    C = np.array([0.1, -0.2, 0.9])
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.linalg.det(R)                                        # a rotation
    u = rng.normal(size=(50, 3)) * 0.2 + [0, 0, -1]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    s3 = rng.uniform(0.05, 0.2, 50)
    M = C + (s3[:, None, None] - np.array([0.40, 0.25])[None, :, None]) * u[:, None, :]
    M[7] = np.nan                                                 # a frame without markers stays NaN
    closed = ik_jacobian(M, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.25)
    fd = _ik_jacobian_fd(M, C, R, 0.25, 1e-6)
    ok = np.isfinite(fd).all(axis=(1, 2))
    assert not ok[7] and not np.isfinite(closed[7]).any()
    np.testing.assert_allclose(closed[ok], fd[ok], rtol=1e-6, atol=1e-6)
