"""Tests of mocap.rcm: RCM kinematics, trocar estimation, RCM frame and workspace.

Expected values come from independent computations in this file (explicit rotation
matrices, finite differences, scipy quadrature and optimisation, Monte Carlo, the
closed-form bias prediction of equations.md §g, and the published pivot of a real data
set), never from the code under test.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, optimize
from scipy.spatial.transform import Rotation

from conftest import real_data_path
from mocap import robot as rcm
from mocap.core.errors import MocapValueError, MocapWarning
from helpers import rx, ry

# ------------------------------------------------------------------------ helpers




def random_rotation(seed):
    return Rotation.random(random_state=seed).as_matrix()


def tilt_directions(tx, ty, *, axis=np.array([0.0, 0.0, -1.0])):
    """Unit directions tilted by angles tx, ty (rad) on two axes about ``axis``."""
    axis = axis / np.linalg.norm(axis)
    e1 = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    u = axis + np.tan(tx)[:, None] * e1 + np.tan(ty)[:, None] * e2
    return u / np.linalg.norm(u, axis=1)[:, None]


def two_marker_shafts(C, u, *, d_c, delta):
    """Markers on lines through C: centroid at distance d_c from C, separation delta."""
    m1 = C - (d_c + delta / 2) * u
    m2 = C - (d_c - delta / 2) * u
    return np.stack([m1, m2], axis=1)


C_LAB = np.array([0.41, -0.27, 1.13])


# ---------------------------------------------------------------- FK / IK


def test_forward_kinematics_matches_rotation_product():
    """u = R Rx(phi1) Ry(phi2) e_z and tip = C + s3 u, built from explicit matrices."""
    rng = np.random.default_rng(0)
    R = random_rotation(1)
    phi1 = rng.uniform(-3, 3, 50)
    phi2 = rng.uniform(-1.5, 1.5, 50)
    s3 = rng.uniform(-0.1, 0.4, 50)
    tip, u = rcm.forward_kinematics(phi1, phi2, s3, trocar_m=C_LAB, R_lab_rcm=R)
    expected_u = np.array([R @ rx(a) @ ry(b) @ [0, 0, 1] for a, b in zip(phi1, phi2)])
    np.testing.assert_allclose(u, expected_u, atol=1e-14)
    np.testing.assert_allclose(tip, C_LAB + s3[:, None] * expected_u, atol=1e-14)
    # at phi1 = phi2 = 0 the tool points along z_C
    _, u0 = rcm.forward_kinematics(0.0, 0.0, 0.1, trocar_m=C_LAB, R_lab_rcm=R)
    np.testing.assert_allclose(u0, R[:, 2], atol=1e-15)


def _random_joints(seed, n):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-math.pi, math.pi, n), rng.uniform(-1.45, 1.45, n), rng.uniform(0.01, 0.4, n))


def test_ik_from_tip_round_trip():
    phi1, phi2, s3 = _random_joints(2, 5000)
    R = random_rotation(3)
    tip, u = rcm.forward_kinematics(phi1, phi2, s3, trocar_m=C_LAB, R_lab_rcm=R)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)  # some |phi2| > 70 deg on purpose
        j = rcm.ik_from_tip(tip, trocar_m=C_LAB, R_lab_rcm=R, unwrap=False)
    assert np.abs(j.phi1_rad - phi1).max() < 1e-12
    assert np.abs(j.phi2_rad - phi2).max() < 1e-12
    assert np.abs(j.s3_m - s3).max() < 1e-12
    np.testing.assert_allclose(j.direction, u, atol=1e-12)
    assert np.all(np.isnan(j.miss_m))


@pytest.mark.parametrize("order", ["two", "four_with_gaps"])
def test_ik_from_markers_round_trip(order):
    phi1, phi2, s3 = _random_joints(4, 4000)
    R = random_rotation(5)
    tip, u = rcm.forward_kinematics(phi1, phi2, s3, trocar_m=C_LAB, R_lab_rcm=R)
    ell = 0.25  # distal marker -> tip
    if order == "two":
        dist = np.array([ell + 0.15, ell])
    else:
        dist = np.array([ell + 0.21, ell + 0.14, ell + 0.05, ell])
    markers = tip[:, None, :] - dist[None, :, None] * u[:, None, :]
    offsets = ell
    if order == "four_with_gaps":
        markers[::7, 1] = np.nan          # a middle marker missing: fit still fine
        markers[3::11, 0] = np.nan
        offsets = dist                   # per-marker distances -> survives missing markers
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        j = rcm.inverse_kinematics(markers, trocar_m=C_LAB, R_lab_rcm=R, tip_offset_m=offsets, unwrap=False)
    assert np.abs(j.phi1_rad - phi1).max() < 1e-12
    assert np.abs(j.phi2_rad - phi2).max() < 1e-12
    assert np.abs(j.s3_m - s3).max() < 1e-12
    assert np.abs(j.tip_m - tip).max() < 1e-12
    assert j.miss_m.max() < 1e-12
    np.testing.assert_allclose(j.direction, u, atol=1e-12)


def test_tool_tip_scalar_offset_needs_distal_marker():
    u = np.array([[0.0, 0.6, 0.8]] * 3)
    markers = np.stack([np.zeros((3, 3)), 0.1 * u, 0.2 * u], axis=1)
    markers[1, 2] = np.nan   # distal missing
    tip = rcm.tool_tip(markers, tip_offset_m=0.3)
    np.testing.assert_allclose(tip[0], 0.5 * u[0], atol=1e-15)
    assert np.all(np.isnan(tip[1]))
    tip = rcm.tool_tip(markers, tip_offset_m=[0.5, 0.4, 0.3])
    np.testing.assert_allclose(tip[1], 0.5 * u[0], atol=1e-15)


def test_shaft_axis_tls_matches_svd_and_is_oriented():
    rng = np.random.default_rng(6)
    T, K = 30, 5
    u_true = tilt_directions(rng.uniform(-0.5, 0.5, T), rng.uniform(-0.5, 0.5, T))
    along = np.array([0.0, 0.04, 0.09, 0.13, 0.2])
    markers = C_LAB + along[None, :, None] * u_true[:, None, :] + rng.normal(0, 2e-3, (T, K, 3))
    markers[5, 2] = np.nan
    point, u = rcm.shaft_axis(markers)
    for t in range(T):
        ok = np.all(np.isfinite(markers[t]), axis=1)
        X = markers[t][ok]
        _, _, vt = np.linalg.svd(X - X.mean(axis=0))
        assert abs(abs(vt[0] @ u[t]) - 1) < 1e-12
        np.testing.assert_allclose(point[t], X.mean(axis=0), atol=1e-15)
    assert np.all(np.einsum("ti,ti->t", u, u_true) > 0.99)          # proximal -> distal
    _, u_rev = rcm.shaft_axis(markers[:, ::-1])
    np.testing.assert_allclose(u_rev, -u, atol=1e-12)
    # fewer than two markers -> NaN
    markers[7, 1:] = np.nan
    point, u = rcm.shaft_axis(markers)
    assert np.all(np.isnan(u[7])) and np.all(np.isnan(point[7]))


def test_phi1_is_unwrapped_over_time():
    t = np.linspace(0, 10, 2001)
    phi1 = -3.0 + 1.2 * t          # -3 .. 9 rad: crosses +-pi twice
    phi2 = 0.3 * np.sin(t)
    s3 = 0.1 + 0.0 * t
    R = random_rotation(7)
    tip, u = rcm.forward_kinematics(phi1, phi2, s3, trocar_m=C_LAB, R_lab_rcm=R)
    j = rcm.ik_from_tip(tip, trocar_m=C_LAB, R_lab_rcm=R)
    assert np.abs(j.phi1_rad - phi1).max() < 1e-9
    markers = np.stack([tip - 0.3 * u, tip - 0.1 * u], axis=1)
    markers[100:110, 0] = np.nan                       # a gap does not break the unwrapping
    j = rcm.inverse_kinematics(markers, trocar_m=C_LAB, R_lab_rcm=R, tip_offset_m=0.1)
    ok = np.isfinite(j.phi1_rad)
    assert ok.sum() == len(t) - 10
    assert np.abs(j.phi1_rad[ok] - phi1[ok]).max() < 1e-9
    raw = rcm.ik_from_tip(tip, trocar_m=C_LAB, R_lab_rcm=R, unwrap=False).phi1_rad
    assert np.abs(np.diff(raw)).max() > 6          # the wrapped angle does jump


def test_near_singular_flags_and_warning():
    R = np.eye(3)
    phi2 = np.radians([10.0, 75.0, 10.0, -72.0])
    s3 = np.array([0.1, 0.1, 0.002, 0.1])
    tip, _ = rcm.forward_kinematics(0.2, phi2, s3, trocar_m=C_LAB, R_lab_rcm=R)
    with pytest.warns(MocapWarning, match="3 of 4 frames"):
        j = rcm.ik_from_tip(tip, trocar_m=C_LAB, R_lab_rcm=R)
    assert j.near_singular.tolist() == [False, True, True, True]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        j = rcm.ik_from_tip(tip, trocar_m=C_LAB, R_lab_rcm=R, max_phi2_rad=1.4, min_s3_m=0.001)
    assert not j.near_singular.any()


def test_miss_distance_measures_trocar_offset():
    R = np.eye(3)
    tip, u = rcm.forward_kinematics(np.zeros(3), np.zeros(3), np.full(3, 0.1), trocar_m=C_LAB, R_lab_rcm=R)
    markers = np.stack([tip - 0.4 * u, tip - 0.2 * u], axis=1) + np.array([0.003, 0.004, 0.0])
    j = rcm.inverse_kinematics(markers, trocar_m=C_LAB, R_lab_rcm=R, tip_offset_m=0.2)
    np.testing.assert_allclose(j.miss_m, 0.005, atol=1e-15)


# ---------------------------------------------------------------- velocities (eqs 6-7)


class SumOfSines:
    """f(t) = c + sum a sin(w t + p), with exact derivatives."""

    def __init__(self, c, terms):
        self.c, self.terms = c, terms

    def __call__(self, t, order=0):
        out = np.full_like(t, self.c if order == 0 else 0.0, dtype=float)
        for a, w, p in self.terms:
            out += a * w**order * np.sin(w * t + p + order * np.pi / 2)
        return out


PHI1 = SumOfSines(0.3, [(0.5, 1.3, 0.0), (0.2, 2.9, 0.4)])
PHI2 = SumOfSines(-0.2, [(0.4, 1.7, 1.0), (0.1, 3.1, 2.0)])
S3 = SumOfSines(0.12, [(0.05, 2.3, 0.0), (0.01, 4.0, 0.3)])
R_V = random_rotation(11)


def _joint_state(t):
    return [f(t, k) for k in range(3) for f in (PHI1, PHI2, S3)]  # phi1, phi2, s3, dphi1, ...


def _fk_tip(t):
    return rcm.forward_kinematics(PHI1(t), PHI2(t), S3(t), trocar_m=C_LAB, R_lab_rcm=R_V)[0]


def _tool_rotation(t):
    return np.array([R_V @ rx(a) @ ry(b) for a, b in zip(PHI1(t), PHI2(t))])


def _d1(f, t, h):   # 5-point first derivative, error h^4 f^(5)/30
    return (f(t - 2 * h) - 8 * f(t - h) + 8 * f(t + h) - f(t + 2 * h)) / (12 * h)


def _d2(f, t, h):   # 5-point second derivative, error h^4 f^(6)/90
    return (-f(t - 2 * h) + 16 * f(t - h) - 30 * f(t) + 16 * f(t + h) - f(t + 2 * h)) / (12 * h * h)


def _vee(A):
    return 0.5 * np.stack([A[:, 2, 1] - A[:, 1, 2], A[:, 0, 2] - A[:, 2, 0], A[:, 1, 0] - A[:, 0, 1]], axis=1)


def test_velocities_match_finite_differences_of_fk():
    """omega, eps, V, a (with sliding insertion) against 5-point FD of the FK.

    h = 1e-3 s: truncation ~h^4 |f^(5,6)| / 30 ~ 1e-12 for these signals (|f^(6)| < 1e3),
    round-off ~eps |f| / h^2 ~ 1e-9 for second derivatives; tolerances 1e-8 (first
    derivatives) and 1e-6 (second) leave a wide margin yet are 5 orders below the terms.
    """
    t = np.linspace(0.0, 5.0, 41)
    h = 1e-3
    out = rcm.tool_velocities(*_joint_state(t), R_lab_rcm=R_V)
    V_fd = _d1(_fk_tip, t, h)
    a_fd = _d2(_fk_tip, t, h)
    Rt = _tool_rotation(t)
    omega_fd = _vee(_d1(_tool_rotation, t, h) @ np.transpose(Rt, (0, 2, 1)))
    eps_fd = _vee(_d2(_tool_rotation, t, h) @ np.transpose(Rt, (0, 2, 1)))  # vee(R'' R^T) = eps
    np.testing.assert_allclose(out["tip_velocity_m_s"], V_fd, atol=1e-8)
    np.testing.assert_allclose(out["tip_acceleration_m_s2"], a_fd, atol=1e-6)
    np.testing.assert_allclose(out["omega_rad_s"], omega_fd, atol=1e-8)
    np.testing.assert_allclose(out["epsilon_rad_s2"], eps_fd, atol=1e-6)
    np.testing.assert_allclose(out["tip_rel_m"], _fk_tip(t) - C_LAB, atol=1e-15)
    # the sliding terms matter: eq (6)/(7) for a rigidly attached point would miss by far
    rigid_V = np.cross(out["omega_rad_s"], out["tip_rel_m"])
    assert np.abs(rigid_V - V_fd).max() > 1e-2
    rigid_a = np.cross(out["epsilon_rad_s2"], out["tip_rel_m"]) + np.cross(out["omega_rad_s"], rigid_V)
    assert np.abs(rigid_a - a_fd).max() > 1e-2


def test_joint_rates_and_accelerations_from_tip_motion():
    t = np.linspace(0.0, 5.0, 41)
    h = 1e-3
    r = _fk_tip(t) - C_LAB
    V_fd, a_fd = _d1(_fk_tip, t, h), _d2(_fk_tip, t, h)
    d1, d2, ds = rcm.joint_rates_from_velocity(r, V_fd, R_lab_rcm=R_V)
    np.testing.assert_allclose(d1, PHI1(t, 1), atol=1e-7)
    np.testing.assert_allclose(d2, PHI2(t, 1), atol=1e-7)
    np.testing.assert_allclose(ds, S3(t, 1), atol=1e-8)
    dd1, dd2, dds = rcm.joint_accelerations_from_acceleration(r, V_fd, a_fd, R_lab_rcm=R_V)
    np.testing.assert_allclose(dd1, PHI1(t, 2), atol=1e-5)
    np.testing.assert_allclose(dd2, PHI2(t, 2), atol=1e-5)
    np.testing.assert_allclose(dds, S3(t, 2), atol=1e-6)


def test_velocity_inversion_recovers_random_rates():
    rng = np.random.default_rng(12)
    n = 2000
    phi1, phi2, s3 = _random_joints(13, n)
    rates = rng.normal(0, 1, (6, n))
    rates[2] *= 0.1
    rates[5] *= 0.1
    R = random_rotation(14)
    out = rcm.tool_velocities(phi1, phi2, s3, *rates, R_lab_rcm=R)
    d = rcm.joint_rates_from_velocity(out["tip_rel_m"], out["tip_velocity_m_s"], R_lab_rcm=R)
    dd = rcm.joint_accelerations_from_acceleration(out["tip_rel_m"], out["tip_velocity_m_s"],
                                                   out["tip_acceleration_m_s2"], R_lab_rcm=R)
    # 1/cos^2(phi2) amplifies round-off near |phi2| = 1.45 (cos^2 ~ 0.015)
    np.testing.assert_allclose(np.array(d), rates[:3], atol=1e-11)
    np.testing.assert_allclose(np.array(dd), rates[3:], atol=1e-10)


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


# ----------------------------------------------------------------------- RCM frame


def test_rcm_frame_keeps_phi2_small_for_planar_motion():
    rng = np.random.default_rng(60)
    T = 500
    big = np.radians(40) * np.sin(np.linspace(0, 6 * np.pi, T))        # mostly in one plane
    small = np.radians(3) * rng.uniform(-1, 1, T)
    for base in (np.eye(3), Rotation.from_euler("xy", [25, -10], degrees=True).as_matrix()):
        # swing about the lab y axis (motion in the x-z plane), shaft pointing down
        u = np.array([base @ rx(b) @ ry(a) @ [0, 0, -1.0] for a, b in zip(big, small)])
        R = rcm.rcm_frame_from_data(u)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        mean = u.mean(axis=0) / np.linalg.norm(u.mean(axis=0))
        np.testing.assert_allclose(R[:, 2], mean, atol=1e-12)
        phi2 = np.arcsin(np.clip(u @ R[:, 0], -1, 1))
        assert np.degrees(np.abs(phi2)).max() < 5.0
        # the horizontal axis alone would put the swing into phi2
        R_h = rcm.rcm_frame_from_data(u, horizontal_tolerance=math.inf)
        assert np.degrees(np.abs(np.arcsin(u @ R_h[:, 0]))).max() > 25.0


def test_rcm_frame_isotropic_spread_uses_horizontal_axis():
    rng = np.random.default_rng(61)
    axis = np.array([0.3, -0.2, -0.93])
    a = np.radians(12)
    u = tilt_directions(rng.uniform(-a, a, 4000), rng.uniform(-a, a, 4000), axis=axis)
    up = np.array([0.0, 0.0, 1.0])
    R = rcm.rcm_frame_from_data(u, up=up)
    assert abs(R[:, 0] @ up) < 1e-12                                   # x_C horizontal
    np.testing.assert_allclose(np.cross(R[:, 2], R[:, 0]), R[:, 1], atol=1e-12)
    # vertical mean direction: falls back to the lab x axis
    u_v = tilt_directions(rng.uniform(-a, a, 4000), rng.uniform(-a, a, 4000))
    u_v[:, :2] -= u_v[:, :2].mean(axis=0)
    R_v = rcm.rcm_frame_from_data(u_v / np.linalg.norm(u_v, axis=1)[:, None])
    assert R_v[0, 0] > 0.999


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=9, max_size=30))
def test_rcm_frame_is_a_rotation(vals):
    v = np.array(vals[: len(vals) // 3 * 3]).reshape(-1, 3) + [0.0, 0.0, -2.0]
    R = rcm.rcm_frame_from_data(v)
    rcm.validate_rotation(R, atol=1e-12)


def test_validate_rotation():
    R = random_rotation(70)
    np.testing.assert_array_equal(rcm.validate_rotation(R), R)
    with pytest.raises(MocapValueError, match="orthonormal"):
        rcm.validate_rotation(1.01 * R)
    shear = R.copy()
    shear[:, 1] += 0.01 * shear[:, 0]
    with pytest.raises(MocapValueError, match="orthonormal"):
        rcm.validate_rotation(shear)
    with pytest.raises(MocapValueError, match="reflection"):
        rcm.validate_rotation(R @ np.diag([1, 1, -1]))
    with pytest.raises(MocapValueError, match="3x3"):
        rcm.validate_rotation(np.eye(4))
    bad = R.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MocapValueError, match="non-finite"):
        rcm.validate_rotation(bad)
    with pytest.raises(MocapValueError, match="orthonormal"):
        rcm.inverse_kinematics(np.zeros((2, 2, 3)) + [[0, 0, 0], [0, 0, 1]], trocar_m=C_LAB,
                               R_lab_rcm=2 * np.eye(3), tip_offset_m=0.1)


# ----------------------------------------------------------------------- workspace


@pytest.mark.parametrize("ranges", [
    ((-0.6, 0.6), (-0.5, 0.5), 0.02, 0.25),
    ((-0.2, 1.1), (-1.2, 0.3), 0.0, 0.3),
    ((-math.pi, math.pi), (-0.9, 1.4), 0.1, 0.2),
])
def test_workspace_volume_against_quadrature(ranges):
    (a1, b1), (a2, b2), s0, s1 = ranges
    expected, err = integrate.tplquad(lambda s, p2, p1: s**2 * np.cos(p2), a1, b1, a2, b2, s0, s1,
                                      epsabs=1e-14, epsrel=1e-12)
    assert rcm.workspace_volume((a1, b1), (a2, b2), s0, s1) == pytest.approx(expected, rel=1e-9)


def test_workspace_volume_symmetric_widths_and_monte_carlo():
    Phi1, Phi2, s0, s1 = 1.4, 1.1, 0.05, 0.3
    v = rcm.workspace_volume(Phi1, Phi2, s0, s1)
    assert v == pytest.approx(rcm.workspace_volume((-0.7, 0.7), (-0.55, 0.55), s0, s1), rel=1e-15)
    # Cartesian Monte Carlo in the box [-s1, s1]^3, joint coordinates computed here
    rng = np.random.default_rng(80)
    n = 2_000_000
    p = rng.uniform(-s1, s1, (n, 3))
    s = np.linalg.norm(p, axis=1)
    phi2 = np.arcsin(p[:, 0] / s)
    phi1 = np.arctan2(-p[:, 1], p[:, 2])
    inside = (s >= s0) & (s <= s1) & (np.abs(phi1) <= Phi1 / 2) & (np.abs(phi2) <= Phi2 / 2)
    frac = inside.mean()
    box = (2 * s1) ** 3
    sd = box * math.sqrt(frac * (1 - frac) / n)
    assert abs(v - frac * box) < 4 * sd
    # the printed eq (5) read literally, (2/3) Phi1 cos(Phi2) s^3, is wrong at Phi2 = 90 deg
    assert rcm.workspace_volume(Phi1, math.pi / 2, 0, s1) > 0.1 * (2 / 3) * Phi1 * s1**3


def test_workspace_full_sphere_and_errors():
    s = 0.37
    assert rcm.workspace_volume(2 * math.pi, math.pi, 0.0, s) == pytest.approx(4 / 3 * math.pi * s**3, rel=1e-14)
    assert rcm.workspace_volume((-math.pi, math.pi), (-math.pi / 2, math.pi / 2), 0.1, s) == pytest.approx(
        4 / 3 * math.pi * (s**3 - 0.1**3), rel=1e-14)
    with pytest.raises(MocapValueError, match="phi2"):
        rcm.workspace_volume(1.0, 3.5, 0.0, 0.1)
    with pytest.raises(MocapValueError, match="2 pi"):
        rcm.workspace_volume(7.0, 1.0, 0.0, 0.1)
    with pytest.raises(MocapValueError, match="s3_min_m"):
        rcm.workspace_volume(1.0, 1.0, -0.1, 0.1)
    with pytest.raises(MocapValueError, match="s3_min_m"):
        rcm.workspace_volume(1.0, 1.0, 0.2, 0.1)
    with pytest.raises(MocapValueError, match="low <= high"):
        rcm.workspace_volume((0.5, -0.5), 1.0, 0.0, 0.1)


def test_joint_ranges_and_limits():
    phi1 = np.array([0.1, -0.4, np.nan, 0.9, 0.2])
    phi2 = np.array([0.0, 0.1, 0.2, -0.3, 1.3])
    s3 = np.array([0.05, 0.1, 0.15, 0.2, 0.31])
    r = rcm.joint_ranges(phi1, phi2, s3)
    assert r == {"phi1_rad": (-0.4, 0.9), "phi2_rad": (-0.3, 1.3), "s3_m": (0.05, 0.31)}
    rep = rcm.check_joint_limits(phi1, phi2, s3, {"phi1_rad": (-0.5, 0.5), "phi2_rad": (-1.2, 1.2),
                                                  "s3_m": (0.0, 0.3)})
    assert rep["phi1_rad"].frames_outside.tolist() == [3] and rep["phi1_rad"].n_valid == 4
    assert rep["phi2_rad"].frames_outside.tolist() == [4]
    assert rep["s3_m"].frames_outside.tolist() == [4] and not rep["s3_m"].within_limits
    assert rep["phi1_rad"].min == -0.4 and rep["phi1_rad"].max == 0.9
    ok = rcm.check_joint_limits(phi1, phi2, s3, {"phi2_rad": (-2, 2)})
    assert list(ok) == ["phi2_rad"] and ok["phi2_rad"].within_limits
    with pytest.raises(MocapValueError, match="unknown joint"):
        rcm.check_joint_limits(phi1, phi2, s3, {"phi3": (0, 1)})


# ------------------------------------------------------------------------ input errors


def test_input_validation_messages():
    with pytest.raises(MocapValueError, match=r"\(T, K, 3\)"):
        rcm.shaft_axis(np.zeros((4, 3)))
    with pytest.raises(MocapValueError, match="at least 2 markers"):
        rcm.shaft_axis(np.zeros((4, 1, 3)))
    with pytest.raises(MocapValueError, match="infinite"):
        rcm.shaft_axis(np.full((4, 2, 3), np.inf))
    with pytest.raises(MocapValueError, match="tip_offset_m"):
        rcm.tool_tip(np.zeros((4, 3, 3)), tip_offset_m=[0.1, 0.2])
    with pytest.raises(MocapValueError, match="trocar_m"):
        rcm.ik_from_tip(np.zeros((4, 3)), trocar_m=[0, 0], R_lab_rcm=np.eye(3))
    with pytest.raises(MocapValueError, match="same shape"):
        rcm.forward_kinematics(np.zeros(3), np.zeros(4), 0.1, trocar_m=C_LAB, R_lab_rcm=np.eye(3))
