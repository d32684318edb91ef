"""The tool's shaft line and tip (mocap.robot.tool): total least squares against an SVD, the
distal-marker rule of the scalar tip offset.

Expected values come from independent computations (explicit rotations, finite differences,
scipy, Monte Carlo, equations.md §g, a published pivot), never from the code under test.
"""

from __future__ import annotations

import numpy as np

from mocap import robot as rcm
from helpers import tilt_directions, C_LAB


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
