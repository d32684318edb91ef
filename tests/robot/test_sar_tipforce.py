"""Tip force (mocap.robot.sar.tipforce, equations.md §d): round trips, the support basis, singular
and vertical configurations, noise gain by Monte Carlo; clean input warns nowhere.

Expected values come from independent routes (matrix products, Pinocchio, equilibrium, hand
computation, Monte Carlo), never from the code under test.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mocap.robot import sar
from mocap.core.errors import MocapWarning
from sar_poses import L, M1, C1, B0, EZ, horizontal_poses, random_poses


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




def test_no_warnings_on_clean_input():
    A, _ = horizontal_poses()
    F = sar.static_forces(A, B0, mass_kg=M1, com_m=C1, L=L, tip_force_n=[0, -5.0, 0]).sensor_force_n
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sar.estimate_tip_force(A[:-1], B0, F[:-1], mass_kg=M1, com_m=C1, L=L)  # |AB| <= 0.338 < L - margin
        sar.passive_joints(A, B0)
