"""SAR statics and sensor conventions (mocap.robot.sar.statics): equilibrium of forces and moments
about arbitrary points, eq 27, the quasi-static flag, sensor mountings and noise.

Expected values come from independent routes (matrix products, Pinocchio, equilibrium, hand
computation, Monte Carlo), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap.robot import sar
from mocap.core.errors import MocapValueError, MocapWarning
from sar_poses import G, L, M1, C1, B0, horizontal_poses, random_poses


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
