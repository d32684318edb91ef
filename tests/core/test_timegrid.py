"""One test of "these times lie on one grid" (mocap.core.timegrid, docs/formats.md "Sample times").

Analytic cases: exact grids, times rounded as they are written (1 ms, 6 decimals, 9
significant digits), offset clocks, frames absent, jitter just inside and just outside the
tolerance, and what is refused (drift, skipped steps, decreasing, repeated, NaN). Then the
callers that use it agree with one another: a file a reader accepts is even for the C3D
writer and the robot.
"""

from __future__ import annotations

import numpy as np
import pytest

from mocap.core.timegrid import GRID_JITTER, time_grid, written_resolution_s

NTSC_70 = 70000.0 / 1001.0          # 69.93 Hz: a 14.3 ms step (Winter's Table A.1)


def nine_digits(t):
    return np.array([float("%.9g" % x) for x in t])


# ------------------------------------------------------------------ what the written values can carry

def test_written_resolution_of_fixed_decimals_and_significant_digits():
    k = np.arange(1, 7201)
    assert np.all(written_resolution_s(np.round(k / 120.0, 3)) == 5e-4)
    assert np.all(written_resolution_s(np.round(k / 120.0, 6)) == 5e-7)
    q = written_resolution_s(nine_digits(37.1234567 + k / 100.0))         # 37.x to 108.x s at 9 digits
    assert q[0] == pytest.approx(5e-8) and q[-1] == pytest.approx(5e-7)  # 108.123457 carries 1e-6 s steps
    q = written_resolution_s(nine_digits(k / 120.0))                      # 0.00833333333 ... 60 s
    assert q[0] == pytest.approx(5e-12) and q[-1] == pytest.approx(5e-8)
    assert np.all(written_resolution_s(k / 120.0) == 0.0)                 # floats never written as text
    assert written_resolution_s([0.0, np.nan, 0.5])[1] == 0.0


# ------------------------------------------------------------------ exact and rounded grids

@pytest.mark.parametrize("rate", [NTSC_70, 100.0, 120.0, 1000.0])
@pytest.mark.parametrize("t0", [0.0, 3.0, 37.1234567])
def test_exact_grids_give_their_step_and_origin(rate, t0):
    t = t0 + np.arange(2000) / rate
    g = time_grid(t)
    assert g.ok and g.problem == "" and g.index is None
    assert g.step_s == pytest.approx(1.0 / rate, rel=1e-12) and g.t0_s == pytest.approx(t0, abs=1e-12)
    assert time_grid(t, rate_hz=rate).ok
    assert not time_grid(t, rate_hz=rate * 1.01).ok                       # not the grid of another rate


@pytest.mark.parametrize("rate", [NTSC_70, 120.0, 1000.0])
@pytest.mark.parametrize("t0", [0.0, 0.123456789, 37.1234567])
def test_times_written_to_nine_digits_lie_on_the_grid(rate, t0):
    t = nine_digits(t0 + np.arange(3000) / rate)
    g = time_grid(t)
    assert g.ok and g.step_s == pytest.approx(1.0 / rate, rel=1e-7)
    assert time_grid(t, rate_hz=rate).ok


def test_a_servo_grid_late_in_a_long_run_at_nine_digits_needs_its_rounding():
    """1080 Hz ticks (9 per 120 Hz frame) around 10 000 s: 9 digits keep 0.1 ms, so ticks are
    up to 0.05 ms = 5.4 % of a 0.93 ms step off the grid, which only the written rounding
    explains (not the 0.5 % jitter allowance)."""
    exact = 10000.0 + np.arange(2000) / 1080.0
    t = nine_digits(exact)
    assert np.abs(t - exact).max() > 0.045e-3
    g = time_grid(t, rate_hz=1080.0)
    assert g.ok and g.resolution_s == pytest.approx(5e-5)
    assert time_grid(t).ok
    assert not time_grid(t, rate_hz=1080.0, resolution_s=0.0).ok


@pytest.mark.parametrize("rate, n", [(120.0, 600), (NTSC_70, 106)])
def test_times_rounded_to_1_ms_lie_on_the_grid(rate, n):
    """120 Hz to 1 ms steps 8 and 9 ms (6 % of a step off the grid), 69.93 Hz steps 14 and
    15 ms (3.5 %): the rounding, 0.5 ms, is what they may be off."""
    t = np.round(np.arange(n) / rate, 3)
    steps = np.unique(np.round(np.diff(t), 6))
    assert steps.size == 2
    for g in (time_grid(t), time_grid(t, rate_hz=rate)):
        assert g.ok and g.step_s == pytest.approx(1.0 / rate, rel=2e-3)
    assert time_grid(t, rate_hz=rate).resolution_s == 5e-4
    assert not time_grid(t, rate_hz=rate, resolution_s=0.0).ok             # without its rounding: uneven


def test_winter_table_a1_lies_on_the_69_93_hz_grid(real_data):
    rows = [ln.split() for ln in (real_data("bmc-pezzack-winter") / "WinterTableA1.txt").read_text().splitlines()[2:]
            if ln.strip()]
    a = np.array(rows, float)
    frames, t = a[:, 0].astype(int), a[:, 1]
    g = time_grid(t, frames, rate_hz=NTSC_70)
    assert g.ok and abs(g.deviation_s) == pytest.approx(5e-4, abs=1e-12)  # some stamps are off by all their rounding
    assert time_grid(t, frames).ok
    assert not time_grid(t, frames, rate_hz=70.0).ok                      # 1.501 s is not 105 / 70 s


def test_real_ndi_clock_is_not_on_a_grid(real_data):
    import pandas as pd

    ns = pd.read_csv(real_data("sksurgery-pivot-ndi") / "pivot_poses.csv")["timestamp_ns"].to_numpy()
    g = time_grid((ns - ns[0]) / 1e9)
    assert not g.ok and g.problem == "off the grid" and abs(g.deviation_s) > g.tolerance_s


def test_absent_frames_are_counted_by_the_grid():
    f = np.r_[np.arange(100), np.arange(105, 200)]
    t = np.round(3.0 + f / 120.0, 6)
    g = time_grid(t, f)
    assert g.ok and g.step_s == pytest.approx(1 / 120.0, rel=1e-6) and g.t0_s == pytest.approx(3.0, abs=1e-6)
    assert not time_grid(t).ok                                          # numbered without the gap: a skipped step


# ------------------------------------------------------------------ jitter, drift and skips

@pytest.mark.parametrize("rate", [100.0, 120.0, 1000.0])
def test_jitter_just_inside_and_just_outside_the_tolerance(rate):
    """Stamps alternately ±δ off an exact grid (written in full, no rounding): on the grid for
    δ = 0.49 % of a step, off it for δ = 0.51 %."""
    k = np.arange(1000)
    h = 1.0 / rate
    for frac, ok in ((0.99, True), (1.01, False)):
        t = 5.0 + k * h + np.where(k % 2, 1.0, -1.0) * frac * GRID_JITTER * h
        for g in (time_grid(t, resolution_s=0.0), time_grid(t, rate_hz=rate, resolution_s=0.0)):
            assert g.ok is ok, (frac, g)
            assert abs(g.deviation_s) == pytest.approx(frac * GRID_JITTER * h, rel=1e-6)


def test_jitter_on_top_of_the_written_rounding():
    """Stamps written to 1 ms may be off by the 0.5 ms of rounding and 0.5 % of a step more:
    120 Hz stamps alternately ±(0.5 ms + δ), δ just inside and just outside 0.5 % of a step."""
    k = np.arange(600)
    h = 1 / 120.0
    for frac, ok in ((0.99, True), (1.01, False)):
        t = k * h + np.where(k % 2, 1.0, -1.0) * (5e-4 + frac * GRID_JITTER * h)
        assert time_grid(t, rate_hz=120.0, resolution_s=5e-4).ok is ok
        assert time_grid(t, resolution_s=5e-4).ok is ok


def test_a_drift_is_refused_although_every_step_is_within_1_percent():
    """100 Hz then 100.9 Hz: each step within 0.9 % of the mean one, but the stamps are more
    than a step off any one grid."""
    f = np.arange(1000)
    t = np.where(f < 500, f / 100.0, 5.0 + (f - 500) / 100.9)
    assert np.abs(np.diff(t) * 100.45 - 1).max() < 0.01
    g = time_grid(np.round(t, 6))
    assert not g.ok and g.problem == "off the grid" and abs(g.deviation_s) > g.step_s


def test_short_decimals_cannot_hide_a_skipped_step():
    """100 Hz to 2 decimals reads as 5 ms of rounding, half a step; it counts for a quarter of
    one at most, so one step of 20 ms is refused while the exact 100 Hz column is accepted."""
    f = np.arange(400)
    exact = np.round(f / 100.0, 2)
    assert time_grid(exact).ok and time_grid(exact, rate_hz=100.0).ok
    skipped = np.round(np.where(f < 200, f, f + 1) / 100.0, 2)
    g = time_grid(skipped, rate_hz=100.0)
    assert not g.ok and g.resolution_s == pytest.approx(0.0025)
    assert not time_grid(skipped).ok


# ------------------------------------------------------------------ what is not a grid at all

@pytest.mark.parametrize("t, problem, index", [
    ([0.0, 0.01, 0.02, 0.015, 0.04], "not increasing", 3),
    ([0.3, 0.2, 0.1], "not increasing", 1),
    ([0.0, 0.01, 0.01, 0.03], "not increasing", 2),                      # a repeated time
    ([0.0, 0.0, 0.0], "not increasing", 1),
    ([0.0, 0.01, np.nan, 0.03], "not finite", 2),
    ([np.inf, 0.01], "not finite", 0),
])
def test_decreasing_repeated_and_nan_times_are_refused(t, problem, index):
    g = time_grid(t)
    assert (g.ok, g.problem, g.index, g.step_s) == (False, problem, index, None)


def test_repeated_frames_and_degenerate_input():
    assert time_grid([0.0, 0.01, 0.02], [0, 1, 1]).problem == "not increasing"
    one = time_grid([2.5])
    assert one.ok and one.step_s is None and one.rate_hz is None
    assert time_grid([]).ok
    with pytest.raises(ValueError, match="rate_hz"):
        time_grid([0.0, 0.01], rate_hz=0.0)
    with pytest.raises(ValueError, match="shape"):
        time_grid([0.0, 0.01], [0, 1, 2])


# ------------------------------------------------------------------ the callers agree

def test_what_the_reader_accepts_the_c3d_writer_and_the_robot_take_as_even(tmp_path):
    """A 100 Hz column wobbling by 0.4 % of a step (even_time_rate accepts it): the C3D writer
    at that rate writes it, and the servo grid lifts it, as they refused before."""
    from mocap.io.c3d import read_c3d, write_c3d
    from mocap.io.markers3d import Markers3D
    from mocap.io.tables import even_time_rate
    from mocap.robot.servo import servo_grid

    f = np.arange(300)
    t = np.round(f / 100 + np.where(f % 2 == 0, 0.0, 0.004 / 100), 6)
    rate = even_time_rate("x.csv", t, f)
    assert rate == pytest.approx(100.0, rel=1e-4)
    pts = np.stack([np.sin(t), np.cos(t), t], axis=-1)[:, None]
    m = Markers3D(f, t, ("A",), pts, np.zeros((300, 1)), np.full((300, 1), 2))
    write_c3d(tmp_path / "x.c3d", m, rate_hz=rate)
    assert read_c3d(tmp_path / "x.c3d").rate_hz == pytest.approx(rate, rel=1e-6)
    assert servo_grid(t, 1000.0)[1] == 10


def test_the_reader_refuses_a_drift_and_a_skipped_step_naming_the_frame():
    from mocap.core.errors import InputFileError
    from mocap.io.tables import even_time_rate

    f = np.arange(1000)
    drift = np.round(np.where(f < 500, f / 100.0, 5.0 + (f - 500) / 100.9), 6)
    with pytest.raises(InputFileError, match="not evenly spaced: frame") as e:
        even_time_rate("x.csv", drift, f)
    assert e.value.field == "time_s" and "x.csv" in str(e.value) and "0.5% of a step" in str(e.value)
    skipped = np.round(np.where(f < 200, f, f + 1) / 100.0, 2)
    with pytest.raises(InputFileError, match="not evenly spaced"):
        even_time_rate("x.csv", skipped, f)
