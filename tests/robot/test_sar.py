"""Tests of mocap.sar (equations.md §b-§e).

Expected values come from independent routes: the DH matrix product vs the closed-form FK,
Pinocchio vs both, equilibrium of forces and moments about arbitrary points, hand-computed
error figures, and Monte Carlo spreads vs reported standard errors.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap.robot import sar
from mocap.core.errors import MocapValueError, MocapWarning

G = 9.81
L = 0.40
M1, C1 = 1.611, 0.115  # Table 2, manipulator 1
B0 = np.array([0.02, 0.30, 0.55])  # support point in frame 0 (m)
EZ = np.array([0.0, 0.0, 1.0])


def horizontal_poses(n=20, lo=0.12, hi=0.35):
    """Horizontal protocol of §c: stick along +Z0, A moved along it, |AB| in [lo, hi]."""
    ab = np.linspace(lo, hi, n)
    return B0 - ab[:, None] * EZ, ab


def random_unit_in_cone(rng, n, half_angle_deg, axis=EZ):
    """Unit vectors within a cone about ``axis`` (uniform in angle, random azimuth)."""
    th = np.radians(half_angle_deg) * rng.uniform(0, 1, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return (np.cos(th)[:, None] * a + np.sin(th)[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2))


def random_poses(rng, n, cone_deg=25.0, lo=0.12, hi=0.33, axis=EZ):
    u = random_unit_in_cone(rng, n, cone_deg, axis=axis)
    ab = rng.uniform(lo, hi, n)
    return B0 - ab[:, None] * u, ab, u


def random_q(rng, n, q5_max_deg=75.0):
    q = np.empty((n, 5))
    q[:, :3] = rng.uniform(-0.3, 0.3, (n, 3))
    q[:, 3] = rng.uniform(-np.pi, np.pi, n)
    q[:, 4] = np.radians(rng.uniform(-q5_max_deg, q5_max_deg, n))
    return q


def wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ======================================================================================
# §b kinematics
# ======================================================================================
def test_dh_product_equals_closed_form_fk():
    rng = np.random.default_rng(1)
    q = random_q(rng, 50)
    p_home = np.array([0.1, -0.2, 0.3])
    for d in (0.0, 0.015):
        T = sar.dh_transforms(q, d=d, L=L)
        assert T.shape == (50, 5, 4, 4)
        P = np.tile(np.eye(4), (50, 1, 1))
        P[:, :3, 3] = p_home
        for i in range(5):
            P = P @ T[:, i]
        fk = sar.forward_kinematics(q, L=L, d=d, p_home=p_home, com_m=C1)
        np.testing.assert_allclose(P[:, :3, 3], fk.point_d_m, atol=1e-14)
        np.testing.assert_allclose(P[:, :3, 0], fk.tool_axis, atol=1e-14)
        np.testing.assert_allclose(P[:, :3, 2], fk.q5_axis, atol=1e-14)
        # A = O3 = O4 from the partial product.
        P3 = np.tile(np.eye(4), (50, 1, 1))
        P3[:, :3, 3] = p_home
        for i in range(3):
            P3 = P3 @ T[:, i]
        np.testing.assert_allclose(P3[:, :3, 3], fk.point_a_m, atol=1e-14)
        np.testing.assert_allclose(P3[0, :3, :3], [[0, 0, 1], [0, -1, 0], [1, 0, 0]], atol=1e-15)
        # C on the shaft axis at |AC| from the U-joint end (D at L).
        np.testing.assert_allclose(fk.point_c_m, fk.point_d_m - (L - C1) * fk.tool_axis, atol=1e-14)


def test_prismatic_axes_and_zero_pose():
    # §b.1: dA/dq1 = +Z0, dA/dq2 = +Y0, dA/dq3 = +X0; zero joints -> stick along +Z0.
    q0 = np.zeros(5)
    fk0 = sar.forward_kinematics(q0, L=L)
    np.testing.assert_allclose(fk0.tool_axis, EZ, atol=1e-15)
    np.testing.assert_allclose(fk0.point_d_m, L * EZ, atol=1e-15)
    for j, axis in enumerate(([0, 0, 1], [0, 1, 0], [1, 0, 0])):
        dq = np.zeros(5)
        dq[j] = 0.01
        T = sar.dh_transforms(dq, L=L)
        a = (T[0] @ T[1] @ T[2])[:3, 3]
        np.testing.assert_allclose(a / 0.01, axis, atol=1e-12)


def test_pinocchio_chain_equals_closed_form():
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(2)
    p_home = np.array([0.05, 0.1, -0.2])
    for d in (0.0, 0.015):
        model = sar.build_pinocchio_model(L=L, d=d, p_home=p_home, mass_kg=M1, com_m=C1)
        assert (model.nq, model.nv) == (5, 5)
        data = model.createData()
        ids = {k: model.getFrameId(k) for k in "ACD"}
        for q in random_q(rng, 20):
            pin.framesForwardKinematics(model, data, q)
            fk = sar.forward_kinematics(q, L=L, d=d, p_home=p_home, com_m=C1)
            oD = data.oMf[ids["D"]]
            np.testing.assert_allclose(oD.translation, fk.point_d_m, atol=1e-12)
            np.testing.assert_allclose(oD.rotation[:, 0], fk.tool_axis, atol=1e-12)
            np.testing.assert_allclose(data.oMf[ids["A"]].translation, fk.point_a_m, atol=1e-12)
            np.testing.assert_allclose(data.oMf[ids["C"]].translation, fk.point_c_m, atol=1e-12)
            # Gravity torques = dV/dq with V = m g C_y (Y0 up):
            # q2 (along Y0) holds m g; q1, q3 nothing; q4: m g d(C_y)/dq4.
            tau = pin.rnea(model, data, q, np.zeros(5), np.zeros(5))
            q4, q5 = q[3], q[4]
            dCy_dq4 = -C1 * np.cos(q4) * np.cos(q5) - d * np.sin(q4)
            dCy_dq5 = C1 * np.sin(q4) * np.sin(q5)
            np.testing.assert_allclose(tau, M1 * G * np.array([0, 1, 0, dCy_dq4, dCy_dq5]), atol=1e-12)


def test_passive_joints_round_trip_from_fk():
    rng = np.random.default_rng(3)
    q = random_q(rng, 500, q5_max_deg=80)
    for d in (0.0, 0.015, -0.02):
        fk = sar.forward_kinematics(q, L=L, d=d)
        t = rng.uniform(0.05, 0.39, 500)
        B = fk.point_a_m + d * fk.q5_axis + t[:, None] * fk.tool_axis  # on the (offset) shaft axis
        q4, q5 = sar.passive_joints(fk.point_a_m, B, d=d)
        np.testing.assert_allclose(wrap(q4 - q[:, 3]), 0, atol=1e-12)
        np.testing.assert_allclose(q5, q[:, 4], atol=1e-12)


def _line_distance(P, origin, axis):
    v = P - origin
    return np.linalg.norm(v - np.sum(v * axis, -1)[:, None] * axis, axis=-1), np.sum(v * axis, -1)


@pytest.mark.parametrize("d", [0.0, 0.015])
def test_passive_joints_put_random_B_on_the_shaft_axis(d):
    rng = np.random.default_rng(4)
    n = 1000
    A = rng.uniform(-0.3, 0.3, (n, 3))
    # Random B in front of A (z > 0 side, away from the X0 gimbal-lock direction).
    r = rng.normal(size=(n, 3))
    r[:, 2] = np.abs(r[:, 2]) + 0.5
    r *= rng.uniform(0.05, 0.4, n)[:, None] / np.linalg.norm(r, axis=1)[:, None]
    B = A + r
    q4, q5 = sar.passive_joints(A, B, d=d)
    assert np.all(np.abs(q5) < np.pi / 2)
    x5, z4 = sar.tool_axes(q4, q5)
    dist, along = _line_distance(B, A + d * z4, x5)
    assert np.max(dist) < 1e-14
    np.testing.assert_allclose(along, np.sqrt(np.sum(r**2, 1) - d * d), atol=1e-14)  # B ahead of A


@settings(max_examples=60, deadline=None)
@given(
    q4=st.floats(-3.1, 3.1),
    q5=st.floats(-1.3, 1.3),
    t=st.floats(0.03, 0.5),
    d=st.sampled_from([0.0, 0.01, 0.03]),
)
def test_passive_joints_property(q4, q5, t, d):
    x5, z4 = sar.tool_axes(q4, q5)
    A = np.array([0.1, -0.2, 0.05])
    B = A + d * z4 + t * x5
    r4, r5 = sar.passive_joints(A, B, d=d)
    assert abs(wrap(r4 - q4)) < 1e-9 and abs(r5 - q5) < 1e-9


def test_passive_joints_bad_geometry():
    A = np.zeros(3)
    with pytest.raises(MocapValueError, match="too close"):
        sar.passive_joints(A, A)
    with pytest.raises(MocapValueError, match="too close"):
        sar.passive_joints(A, [0.0, 0.0, 0.01], d=0.015)  # |r| <= d
    with pytest.raises(MocapValueError, match="no stick orientation"):
        sar.passive_joints(A, [0.3, 0.0, 0.005], d=0.015)  # r_y² + r_z² < d²
    with pytest.warns(MocapWarning, match="gimbal lock"):
        q4, q5 = sar.passive_joints(A, [0.3, 0.0, 0.01])  # stick nearly along X0
    assert np.cos(q5) < 0.1


def test_sar_joints_from_tool_lab_frame():
    rng = np.random.default_rng(5)
    T = 200
    support_lab = np.array([0.6, -0.1, 0.9])
    # Default mapping: lab X -> Z0, so a tool along +X_lab is the zero pose; lab Z is up (Y0).
    np.testing.assert_allclose(sar.R_SAR_LAB_DEFAULT @ [0, 0, 1.0], [0, 1.0, 0])
    np.testing.assert_allclose(sar.R_SAR_LAB_DEFAULT @ [1.0, 0, 0], [0, 0, 1.0])
    u_lab = random_unit_in_cone(rng, T, 30, axis=[1.0, 0, -0.3])
    depth = rng.uniform(0.05, 0.2, T)  # tip beyond the trocar
    tip_lab = support_lab + depth[:, None] * u_lab
    p_home = np.array([-0.3, 0.2, -0.1])
    t_sar_lab = np.array([0.01, 0.02, 0.03])
    res = sar.sar_joints_from_tool(
        tip_lab, 3.0 * u_lab, support_m=support_lab, L=L, p_home=p_home, t_sar_lab=t_sar_lab
    )
    R = sar.R_SAR_LAB_DEFAULT
    fk = sar.forward_kinematics(res.q, L=L, p_home=p_home)
    np.testing.assert_allclose(fk.point_d_m, tip_lab @ R.T + t_sar_lab, atol=1e-13)
    np.testing.assert_allclose(fk.tool_axis, u_lab @ R.T, atol=1e-13)
    np.testing.assert_allclose(res.ab_m, L - depth, atol=1e-13)
    assert np.max(res.miss_m) < 1e-13 and not res.near_gimbal_lock.any()
    np.testing.assert_allclose(res.support_m, R @ support_lab + t_sar_lab)


def test_sar_joints_from_tool_errors_and_warnings():
    support = np.array([0.5, 0.0, 0.8])
    u = np.array([[1.0, 0.0, 0.0]])
    with pytest.raises(MocapValueError, match="not between"):
        sar.sar_joints_from_tool(support - 0.05 * u, u, support_m=support, L=L)  # tip before the trocar
    with pytest.raises(MocapValueError, match="not between"):
        sar.sar_joints_from_tool(support + 0.05 * u, -u, support_m=support, L=L)  # reversed direction
    with pytest.raises(MocapValueError, match="rotation"):
        sar.sar_joints_from_tool(support + 0.05 * u, u, support_m=support, L=L, R_sar_lab=np.diag([1, 1, -1]))
    with pytest.warns(MocapWarning, match="from the measured tool line"):
        res = sar.sar_joints_from_tool(support + 0.05 * u + [0, 0.01, 0], u, support_m=support, L=L)
    assert res.miss_m[0] == pytest.approx(0.01)


# ======================================================================================
# Statics and sensor conventions
# ======================================================================================
def test_static_forces_are_in_equilibrium():
    rng = np.random.default_rng(6)
    A, ab, u = random_poses(rng, 300, cone_deg=60)
    FD = rng.normal(scale=5.0, size=(300, 3))
    sf = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=FD)
    C, D = A + C1 * u, A + L * u
    FC = np.array([0, -M1 * G, 0])
    total = sf.sensor_force_n + sf.support_force_n + FC + FD
    assert np.max(np.abs(total)) < 1e-12
    O = np.array([1.3, -0.7, 2.1])  # arbitrary moment centre
    mom = (
        np.cross(A - O, sf.sensor_force_n)
        + np.cross(B0 - O, sf.support_force_n)
        + np.cross(C - O, FC)
        + np.cross(D - O, FD)
    )
    assert np.max(np.abs(mom)) < 1e-12
    assert np.max(np.abs(np.sum(sf.support_force_n * u, 1))) < 1e-12  # frictionless support


def test_static_forces_horizontal_eq27():
    A, ab = horizontal_poses()
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    np.testing.assert_allclose(F[:, 1], M1 * G - M1 * G * C1 / ab, atol=1e-12)  # eq 27
    np.testing.assert_allclose(F[:, [0, 2]], 0, atol=1e-12)
    assert np.all(F[:, 1] > 0)  # sign convention of §0


def test_quasi_static_flag():
    A, _ = horizontal_poses(n=4)
    acc = np.array([[0, 0, 0.1], [0, 0, 0.5], [2.0, 0, 0], [0, -3.0, 0]])
    with pytest.warns(MocapWarning, match="not quasi-static"):
        sf = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, accel_com=acc, quasi_static_ratio=0.1)
    np.testing.assert_allclose(sf.inertial_ratio, np.linalg.norm(acc, axis=1) / G)
    assert sf.quasi_static.tolist() == [True, True, False, False]


def test_sensor_conventions_and_noise():
    F_A = np.array([0.3, 12.0, -1.0])  # on the manipulator, mostly up
    for mount in ("Zhoriz", "Zvert"):
        F_S = sar.frame0_to_sensor(F_A, R_0S=mount)
        np.testing.assert_allclose(sar.sensor_to_frame0(F_S, R_0S=mount), F_A, atol=1e-14)
    # Zvert: sensor Z is vertical; the sensor feels the load (down), i.e. -12 N on its Z.
    np.testing.assert_allclose(sar.frame0_to_sensor(F_A, R_0S="Zvert")[2], -12.0)
    np.testing.assert_allclose(sar.sensor_noise_cov(R_0S="Zvert"), np.diag([0.04, 0.64, 0.04]), atol=1e-15)
    np.testing.assert_allclose(sar.sensor_noise_cov(R_0S="Zhoriz"), np.diag([0.04, 0.04, 0.64]), atol=1e-15)
    rng = np.random.default_rng(7)
    noisy = sar.add_sensor_noise(np.tile(F_A, (40000, 1)), rng=rng, R_0S="Zvert")
    # SD of a sample variance from 40000 normal draws is sqrt(2/40000) = 0.7 %; allow 4 %.
    np.testing.assert_allclose(np.cov(noisy.T), np.diag([0.04, 0.64, 0.04]), rtol=0.04, atol=0.003)
    with pytest.raises(MocapValueError, match="mounting"):
        sar.sensor_rotation("sideways")


# ======================================================================================
# §c inertial identification
# ======================================================================================
@pytest.mark.parametrize("method", ["lstsq", "regression"])
def test_identification_noise_free_horizontal(method):
    A, _ = horizontal_poses()
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    est = sar.identify_inertial(A, B0, F, method=method)
    assert est.mass_kg == pytest.approx(M1, rel=1e-13)
    assert est.com_m == pytest.approx(C1, rel=1e-13)
    assert est.b0_n == pytest.approx(M1 * G, rel=1e-13) and est.b1_nm == pytest.approx(-M1 * G * C1, rel=1e-13)
    assert est.sign_ok and est.n_poses == 20 and est.residual_rms_n < 1e-12 and est.lateral_rms_n < 1e-12


def test_identification_noise_free_inclined_lstsq():
    rng = np.random.default_rng(8)
    A, _, _ = random_poses(rng, 30, cone_deg=40)
    F = sar.static_forces(A, B0, mass_kg=3.198, com_m=0.125, L=L).sensor_force_n
    est = sar.identify_inertial(A, B0, F, method="lstsq")
    assert est.mass_kg == pytest.approx(3.198, rel=1e-12)
    assert est.com_m == pytest.approx(0.125, rel=1e-12)
    with pytest.raises(MocapValueError, match="horizontal protocol"):
        sar.identify_inertial(A, B0, F, method="regression")


def test_identification_tare_bias_sensitivity():
    # An untared +0.2 N on F_Ay moves b0 by exactly 0.2 N: m + 0.2/g (§c: +1.27 % for 1.611 kg).
    A, _ = horizontal_poses()
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n + [0, 0.2, 0]
    est = sar.identify_inertial(A, B0, F, method="regression")
    assert est.mass_kg == pytest.approx(M1 + 0.2 / G, rel=1e-12)
    assert (est.mass_kg - M1) / M1 == pytest.approx(0.0127, abs=5e-5)


def _monte_carlo(A, B, F0, mount, n_trials, rng, method, cov=None):
    out = np.empty((n_trials, 4))
    for k in range(n_trials):
        F = sar.add_sensor_noise(F0, rng=rng, R_0S=mount)
        e = sar.identify_inertial(A, B, F, method=method, force_cov_n2=cov)
        out[k] = e.mass_kg, e.com_m, e.mass_se_kg, e.com_se_m
    return out


@pytest.mark.parametrize("mount", ["Zvert", "Zhoriz"])
def test_identification_monte_carlo_horizontal(mount):
    """Unbiased within 4 SE of the MC mean; reported SE within 10 % of the empirical SD.

    With N = 800 trials the empirical SD has a relative sampling error of 1/sqrt(2N) = 2.5 %;
    the residual-based SE is low by E[s]/σ ≈ 0.986 (18 dof) and the delta method for
    |AC| = M/m is accurate to O(noise²) (~0.1 %): 10 % is about 4 sampling SDs.
    """
    rng = np.random.default_rng(9)
    A, _ = horizontal_poses()
    F0 = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    N = 800
    mc = _monte_carlo(A, B0, F0, mount, N, rng, "regression")
    sd = mc[:, :2].std(axis=0, ddof=1)
    mean = mc[:, :2].mean(axis=0)
    assert np.all(np.abs(mean - [M1, C1]) < 4 * sd / np.sqrt(N))
    np.testing.assert_allclose(mc[:, 2:].mean(axis=0) / sd, 1.0, atol=0.10)
    # Propagated SE (known sensor covariance) is deterministic for fixed poses.
    cov = sar.sensor_noise_cov(R_0S=mount)
    e = sar.identify_inertial(A, B0, F0, method="lstsq", force_cov_n2=cov)
    np.testing.assert_allclose([e.mass_se_kg, e.com_se_m] / sd, 1.0, atol=0.10)
    # Correlation of the errors (§c: about +0.76); sampling SE of r here ≈ 0.015.
    r_emp = np.corrcoef(mc[:, 0], mc[:, 1])[0, 1]
    assert abs(e.correlation - r_emp) < 0.06
    assert 0.6 < r_emp < 0.9


def test_identification_monte_carlo_inclined_lstsq_propagated_se():
    """Inclined poses make the noise heteroscedastic and, off the Z0 axis, correlate the two
    rows of a pose (at 45° azimuth fully): the propagated SE must still match the spread."""
    rng = np.random.default_rng(10)
    A, _, _ = random_poses(rng, 25, cone_deg=15, axis=[1.0, 0.2, 1.0])
    F0 = sar.static_forces(A, B0, mass_kg=2.593, com_m=0.103, L=L).sensor_force_n
    cov = sar.sensor_noise_cov(R_0S="Zhoriz")
    N = 800
    mc = _monte_carlo(A, B0, F0, "Zhoriz", N, rng, "lstsq", cov=cov)
    sd = mc[:, :2].std(axis=0, ddof=1)
    assert np.all(np.abs(mc[:, :2].mean(axis=0) - [2.593, 0.103]) < 4 * sd / np.sqrt(N))
    np.testing.assert_allclose(mc[0, 2:] / sd, 1.0, atol=0.10)


def test_identification_fewer_poses_than_unknowns():
    A, _ = horizontal_poses(n=1)
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    with pytest.raises(MocapValueError, match="fewer poses than unknowns"):
        sar.identify_inertial(A, B0, F)
    A2, _ = horizontal_poses(n=2)
    F2 = sar.static_forces(A2, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    with pytest.warns(MocapWarning, match="no standard errors"):
        e = sar.identify_inertial(A2, B0, F2)
    assert e.mass_kg == pytest.approx(M1, rel=1e-12) and np.isnan(e.mass_se_kg)


def test_identification_all_poses_at_one_distance():
    rng = np.random.default_rng(11)
    u = random_unit_in_cone(rng, 10, 20)
    A = B0 - 0.25 * u  # different directions, same |AB|
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    with pytest.raises(MocapValueError, match=r"same distance \|AB\|.*cannot be separated.*move A along the stick"):
        sar.identify_inertial(A, B0, F)


def test_identification_narrow_range_warns():
    A, _ = horizontal_poses(lo=0.250, hi=0.252)
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    with pytest.warns(MocapWarning, match="poorly conditioned"):
        e = sar.identify_inertial(A, B0, F)
    assert e.condition_number > 50


def test_identification_vertical_pose():
    A, _ = horizontal_poses()
    A = np.vstack([A, B0 - [0, 0.2, 0]])  # last pose: stick vertical
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    with pytest.raises(MocapValueError, match="vertical.*pose 20.*on_vertical='exclude'"):
        sar.identify_inertial(A, B0, F)
    with pytest.warns(MocapWarning, match="excluded"):
        e = sar.identify_inertial(A, B0, F, on_vertical="exclude")
    assert e.n_poses == 20 and not e.used[20] and e.used[:20].all()
    assert e.mass_kg == pytest.approx(M1, rel=1e-12)


def test_identification_wrong_sign_convention():
    A, _ = horizontal_poses()
    F_A = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    F_S = sar.frame0_to_sensor(F_A, R_0S="Zvert")  # what the sensor reports (load on it)
    wrong = sar.sensor_to_frame0(F_S, R_0S="Zvert", reports="force_on_tool")  # sign not flipped
    for method in ("lstsq", "regression"):
        with pytest.raises(MocapValueError, match="sign test failed.*flip the sensor sign"):
            sar.identify_inertial(A, B0, wrong, method=method)
    with pytest.warns(MocapWarning, match="flip the sensor sign"):
        e = sar.identify_inertial(A, B0, wrong, sign_check="warn")
    assert not e.sign_ok and e.b0_n < 0
    right = sar.sensor_to_frame0(F_S, R_0S="Zvert")
    assert sar.identify_inertial(A, B0, right).mass_kg == pytest.approx(M1, rel=1e-12)


# ======================================================================================
# §d tip force
# ======================================================================================
def test_tip_force_noise_free_round_trip_both_methods():
    rng = np.random.default_rng(12)
    A, ab, u = random_poses(rng, 400, cone_deg=50, lo=0.05, hi=0.34)
    FD = rng.normal(scale=5.0, size=(400, 3))
    sf = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=FD)
    ests = {}
    for method in ("lstsq", "closed_form"):
        est = sar.estimate_tip_force(A, B0, sf.sensor_force_n, mass_kg=M1, com_m=C1, L=L, method=method)
        assert est.valid.all()
        np.testing.assert_allclose(est.force_n, FD, atol=1e-11)
        np.testing.assert_allclose(est.support_force_n, sf.support_force_n, atol=1e-11)
        np.testing.assert_allclose(est.noise_gain, ab / (L - ab), rtol=1e-12)
        ests[method] = est
    np.testing.assert_allclose(ests["lstsq"].force_n, ests["closed_form"].force_n, atol=1e-12)
    np.testing.assert_allclose(ests["lstsq"].support_components_n, ests["closed_form"].support_components_n, atol=1e-12)


def test_tip_force_support_basis_directions():
    rng = np.random.default_rng(13)
    _, _, u = random_poses(rng, 50, cone_deg=60)
    u1, u2, vert = sar.support_basis(0.2 * u)
    assert not vert.any()
    np.testing.assert_allclose(u1[:, 1], 0, atol=1e-15)  # horizontal
    np.testing.assert_allclose(np.sum(u1 * u, 1), 0, atol=1e-15)
    np.testing.assert_allclose(np.sum(u2 * u, 1), 0, atol=1e-15)
    assert np.all(u2[:, 1] > 0)  # points up


def test_tip_force_singular_configurations_flagged():
    A = np.array(
        [
            B0 - 0.25 * EZ,  # fine
            B0 - 0.37 * EZ,  # L - |AB| = 0.03 < margin
            B0 - 0.45 * EZ,  # support beyond the tip
            B0 - 1e-4 * EZ,  # |AB| -> 0
            B0 - 0.20 * EZ,  # NaN force below
        ]
    )
    FD = np.array([0.0, -10.0, 0.0])
    F = sar.static_forces(A[[0, 1, 2, 4]], B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=FD).sensor_force_n
    F = np.insert(F, 3, [1.0, 2.0, 3.0], axis=0)
    F[4] = np.nan
    for method in ("lstsq", "closed_form"):
        with pytest.warns(MocapWarning, match="4 of 5 pose"):
            est = sar.estimate_tip_force(A, B0, F, mass_kg=M1, com_m=C1, L=L, method=method, margin_m=0.05)
        assert est.valid.tolist() == [True, False, False, False, False]
        assert est.reason.tolist() == ["ok", "tip_near_support", "tip_near_support", "support_at_A", "nonfinite_input"]
        np.testing.assert_allclose(est.force_n[0], FD, atol=1e-11)
        assert np.isnan(est.force_n[1:]).all() and np.isnan(est.noise_gain[1:]).all()
    assert set(est.reason) <= set(sar.REASONS)


@pytest.mark.parametrize("method", ["lstsq", "closed_form"])
def test_tip_force_vertical_stick(method):
    A = np.array([B0 + [0, 0.2, 0], B0 - [0, 0.2, 0], B0 - [1e-9, 0.2, 0]])  # hanging down / pointing up
    FD = np.array([[1.0, -3.0, 2.0], [0.5, 4.0, -1.0], [0.0, 1.0, 0.0]])
    sf = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=FD)
    est = sar.estimate_tip_force(A, B0, sf.sensor_force_n, mass_kg=M1, com_m=C1, L=L, method=method)
    assert est.valid.all() and est.vertical_stick.tolist() == [True, True, True]
    np.testing.assert_allclose(est.force_n, FD, atol=1e-11)
    np.testing.assert_allclose(est.support_force_n, sf.support_force_n, atol=1e-11)


def test_tip_force_noise_gain_monte_carlo():
    """Horizontal stick, |AB| = 0.25 m: F_D axial noise = sensor axial noise (gain 1), F_D
    vertical noise = gain · sensor vertical noise with gain = |AB|/(L - |AB|) = 5/3 (§d.2)."""
    rng = np.random.default_rng(14)
    n = 4000
    A = np.tile(B0 - 0.25 * EZ, (n, 1))
    FD = np.array([0.0, -5.0, 1.0])
    F0 = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=FD).sensor_force_n
    F = sar.add_sensor_noise(F0, rng=rng, R_0S="Zhoriz")  # sigma (0.2, 0.2, 0.8) on (X0, Y0, Z0)
    est = sar.estimate_tip_force(A, B0, F, mass_kg=M1, com_m=C1, L=L)
    err = est.force_n - FD
    # SD of an SD estimate from 4000 samples: 1.1 %; tolerance 5 %.
    np.testing.assert_allclose(err.std(axis=0), [0.2 * 5 / 3, 0.2 * 5 / 3, 0.8], rtol=0.05)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * err.std(axis=0) / np.sqrt(n))
    np.testing.assert_allclose(est.noise_gain, 5 / 3)


# ======================================================================================
# §e error figures
# ======================================================================================
def test_absolute_relative_error_by_hand():
    est = [1.0, 2.0, 3.0, 4.0]
    meas = [1.0, 1.0, 4.0, 4.0]  # Σ|e| = 2, mean 2.5, Σ|τ - τ̄| = 6
    assert sar.absolute_relative_error(est, meas) == pytest.approx(1 / 3)
    s = sar.error_summary(est, meas)
    assert s.eps_ra == pytest.approx(1 / 3) and s.max_abs_error == 1.0
    assert s.rmse == pytest.approx(np.sqrt(0.5)) and s.bias == 0.0 and s.n == 4
    # Predicting the mean scores exactly 1.
    m = np.array([3.0, 5.0, 4.0, 9.0])
    assert sar.absolute_relative_error(np.full(4, m.mean()), m) == pytest.approx(1.0)
    # Per column.
    two = sar.absolute_relative_error(np.column_stack([est, m.mean() + 0 * m]), np.column_stack([meas, m]))
    np.testing.assert_allclose(two, [1 / 3, 1.0])


def test_absolute_relative_error_constant_signal():
    with pytest.raises(MocapValueError, match="constant"):
        sar.absolute_relative_error([1.0, 2.0, 3.0], [2.0, 2.0, 2.0])
    with pytest.warns(MocapWarning, match="constant"):
        s = sar.error_summary([1.0, 2.0, 3.0], [2.0, 2.0, 2.0])
    assert np.isnan(s.eps_ra) and s.max_abs_error == 1.0 and s.rmse == pytest.approx(np.sqrt(2 / 3))
    with pytest.raises(MocapValueError, match="same shape"):
        sar.error_summary([1.0, 2.0], [1.0, 2.0, 3.0])


def test_no_warnings_on_clean_input():
    A, _ = horizontal_poses()
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=[0, -5.0, 0]).sensor_force_n
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sar.estimate_tip_force(A[:-1], B0, F[:-1], mass_kg=M1, com_m=C1, L=L)  # |AB| <= 0.338 < L - margin
        sar.passive_joints(A, B0)
