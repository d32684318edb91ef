"""SAR kinematics (mocap.robot.sar.kinematics, equations.md §b): the DH product against the
closed-form FK, Pinocchio against both, passive joints, joints from a tracked tool.

Expected values come from independent routes (matrix products, Pinocchio, equilibrium, hand
computation, Monte Carlo), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap.robot import sar
from mocap.core.errors import MocapValueError, MocapWarning
from sar_poses import G, L, M1, C1, EZ, random_unit_in_cone, random_q, wrap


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


@pytest.mark.slow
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


@pytest.mark.slow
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
