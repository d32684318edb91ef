"""The batched window fit (mocap.robot.trocar_windows) equals estimate_trocar on each window."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from helpers import C_LAB, tilt_directions
from mocap import robot as rcm
from mocap.core.errors import MocapWarning


def drifting_trial(T=1500, rate=50.0, seed=7):
    t = np.arange(T) / rate
    C_t = C_LAB + t[:, None] * np.array([0.0, 2e-5, 1e-4])
    amp = np.radians(np.where(t < 12, 15.0, 4.0))       # the last windows pivot little (slow ML)
    u = tilt_directions(amp * np.sin(2 * np.pi * 0.5 * t), amp * np.cos(2 * np.pi * 0.35 * t))
    markers = np.stack([C_t - 0.3 * u, C_t - 0.2 * u, C_t - 0.15 * u], axis=1)
    markers += np.random.default_rng(seed).normal(0, 2e-4, markers.shape)
    markers[100:130, 1] = np.nan                         # a marker lost
    markers[400:460] = np.nan                            # a gap in every marker
    markers[600:700, 1:] = np.nan                        # one marker left: no shaft line
    return markers, rate


def test_every_window_equals_the_single_window_fit():
    markers, rate = drifting_trial()
    weights = np.random.default_rng(1).uniform(0.5, 2.0, len(markers))
    weights[800:820] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        times, points, drift = rcm.estimate_trocar_windows(markers, rate_hz=rate, window_s=2.0, step_s=1.0,
                                                           weights=weights)
    n_win = 100
    for i, t0 in enumerate(times):
        s0 = int(round(t0 * rate - (n_win - 1) / 2))
        sl = slice(s0, s0 + n_win)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MocapWarning)
                est = rcm.estimate_trocar(markers[sl], weights=weights[sl])
        except Exception:
            assert np.all(np.isnan(points[i])), f"window {i} should have failed"
            continue
        np.testing.assert_allclose(points[i], est.point_m, atol=1e-8, err_msg=f"window {i}")
        assert drift.converged[i] == est.converged
        assert drift.excursion_deg[i] == pytest.approx(est.excursion_deg, rel=1e-6)
        assert drift.along_axis_sd_factor[i] == pytest.approx(est.along_axis_sd_factor, rel=1e-4)
        assert drift.rms_miss_m[i] == pytest.approx(est.rms_miss_m, rel=1e-6)
    assert drift.n_failed == int(np.isnan(points[:, 0]).sum()) >= 1


def test_closest_point_only_and_iteration_cap():
    markers, rate = drifting_trial(T=600)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        _, ls, d0 = rcm.estimate_trocar_windows(markers, rate_hz=rate, window_s=4.0, step_s=4.0, max_iter=0)
        _, capped, d2 = rcm.estimate_trocar_windows(markers, rate_hz=rate, window_s=4.0, step_s=4.0, max_iter=2)
        for i in range(3):
            sl = slice(200 * i, 200 * i + 200)
            np.testing.assert_allclose(ls[i], rcm.estimate_trocar(markers[sl], max_iter=0).point_m, atol=1e-10)
            one = rcm.estimate_trocar(markers[sl], max_iter=2)
            np.testing.assert_allclose(capped[i], one.point_m, atol=1e-10)
            assert d2.converged[i] == one.converged
    assert not d0.converged.any() and not d2.converged.all()
