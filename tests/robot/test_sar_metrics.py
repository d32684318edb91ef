"""Error figures (mocap.robot.sar.metrics, equations.md §e), computed by hand.

Expected values come from independent routes (matrix products, Pinocchio, equilibrium, hand
computation, Monte Carlo), never from the code under test.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap.robot import sar
from mocap.core.errors import MocapValueError, MocapWarning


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
