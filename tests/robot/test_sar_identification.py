"""Inertial identification (mocap.robot.sar.identification, equations.md §c): noise-free recovery,
Monte Carlo spreads against the reported standard errors, refused and warned inputs.

Expected values come from independent routes (matrix products, Pinocchio, equilibrium, hand
computation, Monte Carlo), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap.robot import sar
from mocap.core.errors import MocapValueError, MocapWarning
from sar_poses import G, L, M1, C1, B0, horizontal_poses, random_unit_in_cone, random_poses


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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.parametrize("mount", ["Zvert", "Zhoriz"])
def test_identification_residual_se_follows_the_sensors_anisotropic_noise(mount):
    """Without force_cov_n2 the SEs come from the scatter of the per-pose residuals. Under
    the HEX-6 noise (0.2/0.2/0.8 N, anisotropic) on inclined poses their mean square stays
    within 7 % of the SE propagated from the true covariance (measured 0.95-1.00; the
    sampling error of the mean over 1000 draws is about 1 %). An isotropic noise model of
    all residual rows, tried in review, was 13-15 % high in SE (about 30 % here)."""
    rng = np.random.default_rng(11)
    A, _, _ = random_poses(rng, 20, cone_deg=15, axis=[1.0, 0.2, 1.0])
    F0 = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L).sensor_force_n
    cov = sar.sensor_noise_cov(R_0S=mount)
    chol = np.linalg.cholesky(cov)
    ratios = []
    for _ in range(1000):
        F = F0 + rng.standard_normal(F0.shape) @ chol.T
        est = sar.identify_inertial(A, B0, F, method="lstsq")
        true = sar.identify_inertial(A, B0, F, method="lstsq", force_cov_n2=cov)
        ratios.append([(est.mass_se_kg / true.mass_se_kg) ** 2, (est.com_se_m / true.com_se_m) ** 2])
    np.testing.assert_allclose(np.mean(ratios, axis=0), 1.0, atol=0.07)
    assert est.se_dof == 20 - 2 and true.se_dof == np.inf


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
