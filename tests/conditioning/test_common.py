"""find_segments (mocap.conditioning._common): the runs of valid frames.

Expected values come from analytic signals, independent reference code written here (plain
loops, scipy called directly), equations.md §i, or measured data.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap import conditioning as cond
from mocap.core.errors import MocapValueError


# --------------------------------------------------------------------------------------
# find_segments
# --------------------------------------------------------------------------------------
def test_find_segments_simple_cases():
    s, e = cond.find_segments([0, 1, 1, 0, 0, 1, 0, 1, 1, 1])
    assert s.tolist() == [1, 5, 7] and e.tolist() == [3, 6, 10]
    s, e = cond.find_segments(np.zeros(5, bool))
    assert s.size == 0 and e.size == 0
    s, e = cond.find_segments(np.ones(4, bool))
    assert s.tolist() == [0] and e.tolist() == [4]
    with pytest.raises(MocapValueError, match="1-D"):
        cond.find_segments(np.ones((3, 2), bool))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=0, max_size=40))
def test_find_segments_matches_loop(v):
    runs, start = [], None
    for i, b in enumerate(v + [False]):
        if b and start is None:
            start = i
        if not b and start is not None:
            runs.append((start, i))
            start = None
    s, e = cond.find_segments(np.array(v, dtype=bool))
    assert list(zip(s.tolist(), e.tolist())) == runs
