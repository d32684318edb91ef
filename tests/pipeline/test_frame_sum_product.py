"""The calibration's trocar sensitivity sums per-frame products in BLAS blocks: against einsum."""

from __future__ import annotations

import numpy as np

from mocap.pipeline.steps_uncertainty import _frame_sum_product


def test_frame_sum_product_matches_einsum():
    rng = np.random.default_rng(9)
    for n, P in ((1, 44), (511, 11), (513, 33), (4096, 44)):      # block edges and a partial last block
        A, B = rng.normal(size=(n, 3, 3)), rng.normal(size=(n, 3, P))
        np.testing.assert_allclose(_frame_sum_product(A, B), np.einsum("tij,tjp->ip", A, B), rtol=1e-12, atol=1e-11)
