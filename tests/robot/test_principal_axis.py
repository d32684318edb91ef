"""The closed-form principal axis used by the trocar fit against LAPACK's eigh."""

from __future__ import annotations

import numpy as np

from mocap.robot._common import principal_axis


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
