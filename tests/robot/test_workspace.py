"""Workspace volume, joint ranges and limits (mocap.robot.workspace), against scipy quadrature and
Monte Carlo.

Expected values come from independent computations (explicit rotations, finite differences,
scipy, Monte Carlo, equations.md §g, a published pivot), never from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from mocap import robot as rcm
from mocap.core.errors import MocapValueError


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


@pytest.mark.slow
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
