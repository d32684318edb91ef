"""The closed-form principal axis used by the trocar fit against LAPACK's eigh."""

from __future__ import annotations

import numpy as np

from mocap.robot._common import (
    orthonormal_complement,
    principal_axis,
    principal_axis_components,
    rows_times,
    scatter_principal_axis,
)


def test_principal_axis_matches_eigh():
    rng = np.random.default_rng(4)
    T = 5000
    u = rng.normal(size=(T, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    shaft = np.stack([0.15 * u, 0.3 * u], axis=1) + rng.normal(0, 1e-4, (T, 2, 3))  # two markers on a line
    A = rng.normal(size=(T, 3, 3))
    near = np.eye(3) + 1e-9 * rng.normal(size=(50, 3, 3))                        # nearly isotropic: eigh path
    for S in (np.einsum("tki,tkj->tij", shaft, shaft), A @ A.transpose(0, 2, 1), (near + near.transpose(0, 2, 1)) / 2,
              np.zeros((3, 3, 3))):
        lam, v = principal_axis(S)
        ev, vec = np.linalg.eigh(S)
        np.testing.assert_allclose(lam, ev[:, 2], rtol=1e-12, atol=1e-15)
        sep = ev[:, 2] - ev[:, 1] > 1e-6 * np.maximum(ev[:, 2], 1e-300)   # the vector is defined
        np.testing.assert_allclose(np.abs(np.einsum("ti,ti->t", v, vec[:, :, 2]))[sep], 1.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1)[np.linalg.norm(S, axis=(1, 2)) > 0], 1.0, atol=1e-12)


def test_scatter_principal_axis_matches_the_assembled_matrices():
    rng = np.random.default_rng(5)
    T = 4000
    u = rng.normal(size=(T, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for K in (2, 3):
        D = np.linspace(0.1, 0.3, K)[None, :, None] * u[:, None] + rng.normal(0, 1e-3, (T, K, 3))
        D[:7] = 0.0                                                 # all-zero scatter: the eigh path
        S = np.einsum("tki,tkj->tij", D, D)
        lam, v, trace = scatter_principal_axis(np.ascontiguousarray(np.transpose(D, (2, 1, 0))))
        ev, vec = np.linalg.eigh(S)
        np.testing.assert_allclose(lam, ev[:, 2], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(trace, np.trace(S, axis1=1, axis2=2), rtol=1e-14)
        np.testing.assert_allclose(np.abs(np.einsum("ti,ti->t", v, vec[:, :, 2]))[7:], 1.0, atol=1e-12)
        if K == 2:                     # two markers: the very numbers of principal_axis on the stack
            lam0, v0 = principal_axis(S)
            assert np.array_equal(lam, lam0) and np.array_equal(v, v0)
            assert np.array_equal(trace, np.trace(S, axis1=1, axis2=2))


def test_principal_axis_components_takes_eigh_where_not_separated():
    rng = np.random.default_rng(6)
    A = rng.normal(size=(300, 3, 3))
    S = A @ A.transpose(0, 2, 1)
    S[:100] = np.eye(3) * rng.uniform(1, 2, (100, 1, 1))              # isotropic: no separated axis
    S[100:110] = 0.0
    lam, v = principal_axis_components(S[:, 0, 0], S[:, 1, 1], S[:, 2, 2], S[:, 0, 1], S[:, 0, 2], S[:, 1, 2])
    ev, vec = np.linalg.eigh(S)
    np.testing.assert_allclose(lam, ev[:, 2], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1)[100:110], 1.0)   # eigh still gives a unit vector
    np.testing.assert_allclose(np.abs(np.einsum("ti,ti->t", v, vec[:, :, 2]))[110:], 1.0, atol=1e-12)


def test_orthonormal_complement():
    rng = np.random.default_rng(7)
    u = rng.normal(size=(2000, 3))
    u[:4] = [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1e-9, -1]]           # poles and the z-sign switch
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    B = orthonormal_complement(u)
    frame = np.concatenate([B, u[:, :, None]], axis=2)                    # (T, 3, 3): b1, b2, u as columns
    np.testing.assert_allclose(np.swapaxes(frame, 1, 2) @ frame, np.broadcast_to(np.eye(3), frame.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, atol=1e-14)
    np.testing.assert_allclose(B @ np.swapaxes(B, 1, 2), np.eye(3) - u[:, :, None] * u[:, None, :], atol=1e-14)


def test_rows_times_is_the_product():
    rng = np.random.default_rng(8)
    X = rng.normal(size=(40000, 3))
    for A in (rng.normal(size=(3, 3)), rng.normal(size=3), rng.normal(size=(3, 5))):
        assert np.array_equal(rows_times(X, A), X @ A)          # row blocks: the very same numbers
        assert np.array_equal(rows_times(X[:10], A), X[:10] @ A)
