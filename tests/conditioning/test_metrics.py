"""Skill metrics (mocap.metrics) on signals whose values are known independently."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from scipy import integrate

from mocap.core.errors import MocapValueError
from mocap.conditioning.metrics import (count_velocity_peaks, economy_of_volume, idle_time, log_dimensionless_jerk,
                           motion_frequency_95, path_length, skill_metrics, sparc, speed)

MIN_JERK = Polynomial([0, 0, 0, 10, -15, 6])  # x(τ) = 10τ³ − 15τ⁴ + 6τ⁵


def min_jerk_reach(amplitude_m, duration_s, rate_hz, direction=(1.0, 0.0, 0.0), rest_s=0.0):
    """Positions (T, 3) of a minimum-jerk point-to-point movement, then rest."""
    t = np.arange(0, duration_s + rest_s + 1e-12, 1 / rate_hz)
    tau = np.clip(t / duration_s, 0, 1)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return t, amplitude_m * MIN_JERK(tau)[:, None] * d


def test_min_jerk_dimensionless_jerk_matches_the_closed_form():
    # DJ = T³/v_peak² ∫ (d²v/dt²)² dt = ∫₀¹ x'''(τ)² dτ / max x'(τ)², independent of amplitude and duration
    x1, x3 = MIN_JERK.deriv(1), MIN_JERK.deriv(3)
    tau_peak = [r.real for r in MIN_JERK.deriv(2).roots() if 0 < r.real < 1][0]
    integral = (x3 ** 2).integ()
    dj = (integral(1) - integral(0)) / x1(tau_peak) ** 2
    assert tau_peak == pytest.approx(0.5) and dj == pytest.approx(204.8)  # 720 / 1.875²
    rate = 1000.0
    t, p = min_jerk_reach(0.12, 0.8, rate, direction=(1, 2, -2))
    v = np.gradient(p, 1 / rate, axis=0)
    assert log_dimensionless_jerk(v, rate_hz=rate) == pytest.approx(-math.log(dj), abs=0.01)  # measured: 0.002
    # the speed profile gives the same value for a straight movement
    assert log_dimensionless_jerk(np.linalg.norm(v, axis=1), rate_hz=rate) == pytest.approx(-math.log(dj), abs=0.01)


def test_ldlj_orders_smooth_before_jerky_and_skips_gaps():
    rate = 500.0
    _, p = min_jerk_reach(0.1, 1.0, rate)
    v = np.gradient(p, 1 / rate, axis=0)
    two = v.copy()
    two[:, 0] = v[:, 0] * (1 + 0.8 * np.sin(2 * np.pi * 6 * np.arange(len(v)) / rate))  # sub-movements
    assert log_dimensionless_jerk(two, rate_hz=rate) < log_dimensionless_jerk(v, rate_hz=rate) - 1.0
    holed = v.copy()
    holed[200:205] = np.nan  # a gap: no jerk spike across it
    assert abs(log_dimensionless_jerk(holed, rate_hz=rate) - log_dimensionless_jerk(v, rate_hz=rate)) < 0.05


def gaussian_sparc(sigma_s, amp_th=0.05, fc=10.0):
    """SPARC of exp(−t²/2σ²) from its continuous spectrum exp(−2π²σ²f²), with scipy.integrate.quad."""
    f_th = math.sqrt(math.log(1 / amp_th) / (2 * math.pi ** 2 * sigma_s ** 2))
    wc = min(f_th, fc)
    dM = lambda f: -4 * math.pi ** 2 * sigma_s ** 2 * f * math.exp(-2 * math.pi ** 2 * sigma_s ** 2 * f ** 2)  # noqa: E731
    return -integrate.quad(lambda f: math.sqrt((1 / wc) ** 2 + dM(f) ** 2), 0, wc)[0]


@pytest.mark.parametrize("sigma, rate, peak", [(0.1, 100.0, 0.3), (0.25, 200.0, 1.0)])
def test_sparc_of_a_gaussian_speed_profile(sigma, rate, peak):
    expected = gaussian_sparc(sigma)
    assert expected == pytest.approx(-1.416, abs=0.002)  # the same for every width (5 % point below fc)
    t = np.arange(-8 * sigma, 8 * sigma, 1 / rate)
    s = peak * np.exp(-t ** 2 / (2 * sigma ** 2))
    assert sparc(s, rate_hz=rate) == pytest.approx(expected, abs=0.005)  # measured: 0.0011


def test_sparc_is_more_negative_with_submovements_and_refuses_nan():
    rate = 100.0
    t = np.arange(-2, 2, 1 / rate)
    one = np.exp(-t ** 2 / 0.02)
    two = np.exp(-(t - 0.25) ** 2 / 0.02) + np.exp(-(t + 0.25) ** 2 / 0.02)
    assert sparc(two, rate_hz=rate) < sparc(one, rate_hz=rate) - 0.3
    one[10] = np.nan
    with pytest.raises(MocapValueError, match="1 NaN/Inf"):
        sparc(one, rate_hz=rate)


def test_path_length_of_a_circle_and_with_a_gap():
    r, n = 0.05, 4000
    th = np.linspace(0, 3 * 2 * np.pi, 3 * n + 1)
    circle = np.stack([r * np.cos(th), r * np.sin(th), 0.02 + 0 * th], axis=1)
    assert path_length(circle) == pytest.approx(3 * 2 * np.pi * r, rel=1e-6)
    holed = circle.copy()
    holed[n: n + n // 4, 1] = np.nan  # a quarter turn missing: not bridged
    step = 2 * np.pi * r / n
    assert path_length(holed) == pytest.approx(2.75 * 2 * np.pi * r - step, rel=1e-6)


def test_speed_and_idle_time_of_a_signal_with_known_pauses():
    rate = 100.0
    # move 1 s, pause 1.5 s, move 1 s, pause 0.5 s, move 1 s: pauses hold the position exactly
    pieces, x0 = [], 0.0
    for kind, dur in [("move", 1.0), ("pause", 1.5), ("move", 1.0), ("pause", 0.5), ("move", 1.0)]:
        n = int(round(dur * rate))
        tau = (np.arange(n) + 1) / n
        pieces.append(x0 + (0.05 * MIN_JERK(tau) if kind == "move" else np.zeros(n)))
        x0 = pieces[-1][-1]
    x = np.concatenate([[0.0]] + pieces)
    p = np.stack([x, 0 * x, 0 * x], axis=1)
    s = speed(p, rate_hz=rate)
    assert s.max() == pytest.approx(1.875 * 0.05, rel=0.01)  # min-jerk peak speed 1.875 A / T
    idle = idle_time(s, rate_hz=rate, threshold_m_s=0.002)
    # the pauses (2.0 s) plus the slow starts and ends of the three reaches (speed < 2 mm/s there)
    slow = 1 / rate * np.count_nonzero(0.05 * MIN_JERK.deriv()(np.linspace(0, 1, 101)) < 0.002)
    assert idle == pytest.approx(2.0 + 3 * slow, abs=0.06)
    assert 2.0 <= idle < 2.5
    s_gap = s.copy()
    s_gap[110:160] = np.nan  # missing samples inside the first pause are not idle
    assert idle_time(s_gap, rate_hz=rate, threshold_m_s=0.002) == pytest.approx(idle - 0.5, abs=1e-9)


def test_velocity_peaks_count_bumps_not_ripple():
    rate = 100.0
    t = np.arange(0, 6, 1 / rate)
    bumps = sum(0.1 * np.exp(-(t - c) ** 2 / 0.02) for c in (1, 2.2, 3.1, 4.5))
    ripple = 0.002 * np.sin(2 * np.pi * 15 * t)
    s = bumps + ripple + 0.003
    assert count_velocity_peaks(s, rate_hz=rate, min_prominence=0.01) == 4
    assert count_velocity_peaks(s, rate_hz=rate, min_prominence=0.0) > 20  # the ripple is there
    s[300:320] = np.nan  # cuts the peak at 3.1 s
    assert count_velocity_peaks(s, rate_hz=rate, min_prominence=0.01) == 3


def test_economy_of_volume_known_paths():
    L, n = 0.04, 200
    u = np.linspace(0, L, n)
    z = np.zeros(n)
    # three edges of a cube: bounding box L³, path 3L -> ∛(L³)/3L = 1/3
    path = np.concatenate([np.stack([u, z, z], 1), np.stack([L + z, u, z], 1), np.stack([L + z, L + z, u], 1)])
    assert economy_of_volume(path) == pytest.approx(1 / 3, rel=1e-9)
    back_and_forth = np.concatenate([path, path[::-1]])  # twice the path, same box
    assert economy_of_volume(back_and_forth) == pytest.approx(1 / 6, rel=1e-9)
    line = np.stack([u, 2 * u, z], 1)
    assert economy_of_volume(line) == 0.0


def test_motion_frequency_95_of_sums_of_sinusoids():
    rate = 200.0
    t = np.arange(0, 10, 1 / rate)
    for a2, expected in [(0.3, 10.0), (0.2, 2.0)]:
        # power fractions: 1 / (1 + a2²) at 2 Hz = 91.7 % (below 95 %) or 96.2 % (above)
        share_low = 1 / (1 + a2 ** 2)
        assert (share_low < 0.95) == (expected == 10.0)
        x = np.sin(2 * np.pi * 2 * t) + a2 * np.sin(2 * np.pi * 10 * t) + 0.01 * t  # plus a drift
        assert motion_frequency_95(x, rate_hz=rate) == pytest.approx(expected, abs=0.15)
    xyz = np.stack([np.sin(2 * np.pi * 3 * t), 0.1 * np.sin(2 * np.pi * 7 * t), 0 * t], 1)
    assert motion_frequency_95(xyz, rate_hz=rate) == pytest.approx(3.0, abs=0.15)  # 99 % at 3 Hz


def test_skill_metrics_of_a_reach_with_a_gap_and_status():
    rate = 200.0
    t, p = min_jerk_reach(0.1, 1.0, rate, direction=(0, 1, 1), rest_s=2.0)
    m = skill_metrics(t, p, rate_hz=rate)
    assert set(m) >= {"duration_s", "path_length_m", "mean_speed_m_s", "peak_speed_m_s", "n_velocity_peaks",
                      "idle_time_s", "economy_of_volume", "log_dimensionless_jerk", "sparc",
                      "motion_frequency_95_hz"}
    assert m["duration_s"] == pytest.approx(3.0) and m["valid_duration_s"] == pytest.approx(len(t) / rate)
    assert m["path_length_m"] == pytest.approx(0.1, rel=1e-6)
    assert m["peak_speed_m_s"] == pytest.approx(0.1875, rel=1e-3)
    assert m["mean_speed_m_s"] == pytest.approx(0.1 / 3.0, rel=0.01)
    assert m["n_velocity_peaks"] == 1
    assert 2.0 < m["idle_time_s"] < 2.3
    # a straight reach fills a flat box: EOV 0
    assert m["economy_of_volume"] == pytest.approx(0.0, abs=1e-12)
    # T³ scaling: the whole 3.005 s trial (601 samples), not the 1 s reach: -ln(204.8 · 3.005³)
    assert m["log_dimensionless_jerk"] == pytest.approx(-math.log(204.8 * 3.005 ** 3), abs=0.05)  # measured 0.023
    assert m["sparc"] < -1.0 and 0 < m["motion_frequency_95_hz"] < 3.0
    # missing frames by status: the numbers there are ignored
    st = np.zeros(len(t), int)
    st[50:70] = 2
    bad = p.copy()
    bad[50:70] += 1.0  # garbage under the missing status
    g = skill_metrics(t, bad, rate_hz=rate, status=st)
    assert g["path_length_m"] < m["path_length_m"] and g["path_length_m"] > 0.05
    assert g["peak_speed_m_s"] < 0.2 and g["duration_s"] == m["duration_s"]
    assert g["valid_duration_s"] == pytest.approx(m["valid_duration_s"] - 20 / rate)


def test_skill_metrics_all_missing_and_bad_input():
    t = np.arange(10) / 10.0
    m = skill_metrics(t, np.full((10, 3), np.nan), rate_hz=10.0)
    assert m["path_length_m"] == 0.0 and math.isnan(m["sparc"]) and math.isnan(m["peak_speed_m_s"])
    with pytest.raises(MocapValueError, match="shape"):
        skill_metrics(t, np.zeros((9, 3)), rate_hz=10.0)
    with pytest.raises(MocapValueError, match="rate_hz"):
        speed(np.zeros((5, 3)), rate_hz=0)
    with pytest.raises(MocapValueError, match="infinite"):
        path_length(np.array([[0, 0, 0], [np.inf, 0, 0]]))


def test_skill_metrics_refuse_a_rate_that_disagrees_with_the_times():
    """duration comes from time_s and speeds from rate_hz: with the two consistent the mean
    speed (of the central-difference speeds) is path / duration to within a percent; a
    time_s of another rate is refused instead of giving figures that disagree by 2 x."""
    t, x = min_jerk_reach(0.1, 1.0, 100.0, rest_s=0.5)
    m = skill_metrics(t, x, rate_hz=100.0)
    assert m["mean_speed_m_s"] == pytest.approx(m["path_length_m"] / m["duration_s"], rel=0.01)
    with pytest.raises(MocapValueError, match="rate_hz = 100"):
        skill_metrics(2 * t, x, rate_hz=100.0)
