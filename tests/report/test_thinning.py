"""Figures of long trials are drawn from decimated data that look the same on screen."""

from __future__ import annotations

import numpy as np

from mocap.report.figures import MAX_LINE_POINTS, _thin, _thin_marks


def test_thin_keeps_every_bins_extremes_and_gaps():
    n = 60_000
    t = np.arange(n) / 100.0
    rng = np.random.default_rng(0)
    y = np.sin(t) + 0.01 * rng.normal(size=n)
    y[30_000:30_050] = np.nan            # a gap the line must still break at
    y[12_345] = 5.0                      # a one-sample spike must survive
    tt, yy = _thin(t, y)
    assert len(tt) <= 1.5 * MAX_LINE_POINTS and np.all(np.diff(tt) >= 0)
    assert np.nanmax(yy) == 5.0 and np.nanmin(yy) == np.nanmin(y)
    assert np.isnan(yy[(tt >= 300.0) & (tt < 300.5)]).any()
    # every drawn point is a sample of the series (or a gap marker)
    k = np.searchsorted(t, tt)
    ok = np.isfinite(yy)
    np.testing.assert_array_equal(yy[ok], y[k[ok]])
    # per bin of the thinning, the envelope equals the data's min and max
    w = int(np.ceil(n / (MAX_LINE_POINTS // 2)))
    for b in (0, 17, 613, 1999):
        sl = slice(b * w, min((b + 1) * w, n))
        drawn = yy[(tt >= t[sl][0]) & (tt <= t[sl][-1])]
        assert np.nanmax(drawn) == np.nanmax(y[sl]) and np.nanmin(drawn) == np.nanmin(y[sl])
    short_t, short_y = _thin(t[:500], y[:500])
    np.testing.assert_array_equal(short_y, y[:500])


def test_thin_marks_keeps_one_per_bin():
    mask = np.zeros(60_000, bool)
    mask[::3] = True
    idx = _thin_marks(mask, most=1000)
    assert len(idx) <= 1000 and mask[idx].all() and len(np.unique(idx // 60)) == len(idx)
    few = np.zeros(100, bool)
    few[[3, 50]] = True
    np.testing.assert_array_equal(_thin_marks(few), [3, 50])
