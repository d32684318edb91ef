"""RCM kinematics (mocap.robot.rcm): forward / inverse kinematics, joint rates, the RCM frame.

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
from scipy.spatial.transform import Rotation

from mocap import robot as rcm
from mocap.core.errors import MocapValueError, MocapWarning
from helpers import C_LAB, random_rotation, rx, ry, tilt_directions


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
