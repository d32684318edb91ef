"""SDs of the joint loads, the drive currents and voltages and their peak / RMS figures
(mocap.robot.load_uncertainty, run_dynamics joint_covariance=) against central differences
and Monte Carlo through the actual inverse dynamics and drive simulation."""

import warnings

import numpy as np
import pytest

from mocap.conditioning import butterworth_sos, central_differences, composite_kernels
from mocap.io.robot import load_robot_config
from mocap.robot.dynamics import build_robot, run_dynamics
from mocap.robot.load_uncertainty import load_jacobians, peak_rms_sd

RATE = 100.0
SIG = np.array([2e-3, 2e-3, 5e-4])            # white joint-level noise before the filter (rad, rad, m)


@pytest.fixture(scope="module")
def setup():
    T = 300
    t = np.arange(T) / RATE
    q0 = np.stack([0.3 * np.sin(2 * np.pi * 0.7 * t) * np.exp(-((t - 1.6) / 0.6) ** 2),
                   0.2 * np.cos(2 * np.pi * 0.5 * t) + 0.1, 0.12 + 0.03 * np.sin(2 * np.pi * 0.4 * t)], axis=1)
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4, dual_pass_correction=False)
    ker = composite_kernels(rate_hz=RATE, sos=sos)
    h = (ker["position"], ker["velocity"], ker["acceleration"])
    cov = np.zeros((T, 9, 9))
    for b1 in range(3):
        for b2 in range(3):
            for i in range(3):
                cov[:, 3 * b1 + i, 3 * b2 + i] = SIG[i] ** 2 * float(h[b1] @ h[b2])
    return {"T": T, "t": t, "q0": q0, "sos": sos, "h": h, "cov": cov, "cfg": load_robot_config("rcm")}


def _table(t, q):
    v, a, _ = central_differences(q, rate_hz=RATE)
    d = {"frame": np.arange(len(t)), "time_s": t}
    for i, c in enumerate(("phi1_rad", "phi2_rad", "s3_m")):
        d[c], d[c + "_s"], d[c + "_s2"] = q[:, i], v[:, i], a[:, i]
    return {k: x[1:-1] for k, x in d.items()}           # the ends have no central difference


def test_load_jacobians_match_central_differences(setup):
    robot = build_robot(setup["cfg"])
    rng = np.random.default_rng(1)
    q = setup["q0"][::40]
    v, a = rng.normal(size=q.shape), rng.normal(size=q.shape) * 5
    G, Gg = load_jacobians(robot, q, v, a)
    h = 1e-6
    for b, name in enumerate("qva"):
        for i in range(3):
            args_p = [x.copy() for x in (q, v, a)]
            args_m = [x.copy() for x in (q, v, a)]
            args_p[b][:, i] += h
            args_m[b][:, i] -= h
            fd = (robot.inverse_dynamics(*args_p) - robot.inverse_dynamics(*args_m)) / (2 * h)
            np.testing.assert_allclose(G[:, :, 3 * b + i], fd, rtol=1e-5, atol=1e-7, err_msg=f"d tau / d {name}{i}")
            if b == 0:
                fdg = (robot.gravity_torques(args_p[0]) - robot.gravity_torques(args_m[0])) / (2 * h)
                np.testing.assert_allclose(Gg[:, :, i], fdg, rtol=1e-5, atol=1e-7)
    assert not Gg[:, :, 3:].any()


@pytest.fixture(scope="module")
def monte_carlo(setup):
    """120 draws of filtered noise on the joints through run_dynamics (the servo drives too)."""
    T, t, q0, sos = setup["T"], setup["t"], setup["q0"], setup["sos"]
    from scipy import signal

    rng = np.random.default_rng(0)
    cols = ("tau_phi1_nm", "tau_phi2_nm", "f_s3_n", "tau_phi1_gravity_nm", "f_s3_gravity_n")
    mcols = ("phi1_current_a", "phi2_current_a", "s3_current_a", "phi1_voltage_v", "s3_voltage_v")
    draws = {c: [] for c in cols + mcols}
    figs = []
    for _ in range(120):
        e = signal.sosfiltfilt(sos, rng.normal(size=(T + 400, 3)) * SIG, axis=0, padtype=None)[200:-200]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tq, mo, su = run_dynamics(_table(t, q0 + e), setup["cfg"], check_limits=False)
        for c in cols:
            draws[c].append(tq[c].to_numpy())
        for c in mcols:
            draws[c].append(mo[c].to_numpy())
        figs.append([su["torques"]["phi1"]["peak_nm"], su["torques"]["phi1"]["rms_nm"],
                     su["torques"]["phi1"]["rms_gravity_nm"], su["drives"]["phi1"]["peak_current_a"],
                     su["drives"]["phi1"]["peak_power_w"]])
    noise = (setup["h"], np.broadcast_to(np.diag(SIG**2), (T - 2, 3, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tq, mo, su = run_dynamics(_table(t, q0), setup["cfg"], check_limits=False,
                                  joint_covariance={"cov": setup["cov"][1:-1], "noise": noise})
    return {k: np.array(v) for k, v in draws.items()}, np.array(figs), tq, mo, su


def test_torque_sds_match_monte_carlo(monte_carlo):
    draws, _, tq, _, _ = monte_carlo
    for c in ("tau_phi1_nm", "tau_phi2_nm", "f_s3_n", "tau_phi1_gravity_nm", "f_s3_gravity_n"):
        sd = tq[c.replace("_nm", "_sd_nm") if c.endswith("_nm") else c[:-2] + "_sd_n"].to_numpy()
        ratio = draws[c].std(axis=0)[20:-20] / sd[20:-20]
        # 120 draws: an SD is good to ±6.5 % (1σ) per sample; the mean over samples far better
        assert 0.94 < np.mean(ratio) < 1.06, (c, np.mean(ratio))
        assert 0.75 < ratio.min() and ratio.max() < 1.3, c


def test_current_and_voltage_sds_quasi_static_within_15_percent(monte_carlo):
    """The drive's own dynamics (PID, motor) make the currents 5-12 % noisier than the
    quasi-static inverse says (docs/uncertainty.md); the test bounds that."""
    draws, _, _, mo, _ = monte_carlo
    for c in ("phi1_current_a", "phi2_current_a", "s3_current_a", "phi1_voltage_v", "s3_voltage_v"):
        sd = mo[c[:-2] + "_sd" + c[-2:]].to_numpy()
        ratio = draws[c].std(axis=0)[20:-20] / sd[20:-20]
        assert 0.97 < np.nanmean(ratio) < 1.15, (c, np.nanmean(ratio))


def test_peak_and_rms_sds_match_monte_carlo(monte_carlo):
    _, figs, _, _, su = monte_carlo
    t1 = su["torques"]["phi1"]
    mc = figs.std(axis=0)
    # 120 draws: an SD is good to ±6.5 % (1σ)
    assert abs(mc[0] / t1["peak_sd_nm"] - 1) < 0.2
    assert abs(mc[1] / t1["rms_sd_nm"] - 1) < 0.2
    assert abs(mc[2] / t1["rms_gravity_sd_nm"] - 1) < 0.2
    assert abs(mc[3] / su["drives"]["phi1"]["peak_current_sd_a"] - 1) < 0.25
    assert abs(mc[4] / su["drives"]["phi1"]["peak_power_sd_w"] - 1) < 0.25
    assert any("phi1: peak motor torque" in line and " ± " in line and "rated" in line for line in su["ratings_check"])


def test_rms_sd_with_independent_samples_is_none_and_peak_is_the_sample_sd():
    y = np.sin(np.linspace(0, 3, 50))
    sd = np.full(50, 0.1)
    sd[np.argmax(np.abs(y))] = 0.37
    p, r = peak_rms_sd(y, sd)
    assert p == pytest.approx(0.37) and r is None


def test_rms_sd_matches_monte_carlo_of_filtered_noise():
    """y_t = s_t + g_t·δx_t with δx = (h0*ε, h1*ε, h2*ε) for one joint: exact linear case."""
    from scipy import signal

    rng = np.random.default_rng(5)
    T = 600
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4, dual_pass_correction=False)
    ker = composite_kernels(rate_hz=RATE, sos=sos)
    h = (ker["position"], ker["velocity"], ker["acceleration"])
    s = 1.0 + np.sin(np.arange(T) / 40.0)
    # one joint, (T, 3): each block adds a few per cent of s per sample (first order holds)
    g = 0.05 * np.stack([np.full(T, 0.5), 0.05 * np.cos(np.arange(T) / 30.0), np.full(T, 2e-3)], axis=1)
    rms = []
    for _ in range(2000):
        eps = rng.normal(size=T + 600)
        x = [np.convolve(eps, hb, mode="same")[300:-300] for hb in h]
        y = s + sum(g[:, b] * x[b] for b in range(3))
        rms.append(np.sqrt(np.mean(y * y)))
    _, r = peak_rms_sd(s, np.zeros(T), gradients=g, noise=(h, np.ones((T, 1, 1))))
    assert np.std(rms) / r == pytest.approx(1.0, abs=0.05)


def test_sd_columns_alone_give_diagonal_sds(setup):
    t, q0 = setup["t"], setup["q0"]
    table = _table(t, q0)
    rng = np.random.default_rng(2)
    for c in ("phi1_rad", "phi2_rad", "s3_m"):
        for sfx in ("", "_s", "_s2"):
            unit = c.split("_", 1)[1]
            table[f"{c.split('_')[0]}_sd_{unit}{sfx}"] = rng.uniform(1e-4, 1e-3, len(t) - 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tq, _, _ = run_dynamics(table, setup["cfg"], check_limits=False, simulate=False)
    robot = build_robot(setup["cfg"].with_gravity(setup["cfg"].gravity_m_s2))
    q = np.column_stack([table[c] for c in ("phi1_rad", "phi2_rad", "s3_m")])
    v = np.column_stack([table[c + "_s"] for c in ("phi1_rad", "phi2_rad", "s3_m")])
    a = np.column_stack([table[c + "_s2"] for c in ("phi1_rad", "phi2_rad", "s3_m")])
    sds = np.column_stack([table[n] for n in ("phi1_sd_rad", "phi2_sd_rad", "s3_sd_m", "phi1_sd_rad_s", "phi2_sd_rad_s",
                                              "s3_sd_m_s", "phi1_sd_rad_s2", "phi2_sd_rad_s2", "s3_sd_m_s2")])
    G, _ = load_jacobians(robot, q, v, a)
    expect = np.sqrt(np.einsum("tip,tp->ti", G**2, sds**2))
    np.testing.assert_allclose(tq[["tau_phi1_sd_nm", "tau_phi2_sd_nm", "f_s3_sd_n"]].to_numpy(), expect, rtol=1e-10)


def test_kernel_correlation_is_the_direct_correlation_summed_over_blocks():
    from mocap.robot.load_uncertainty import kernel_correlation

    rng = np.random.default_rng(7)
    T, n = 700, 3
    x = rng.normal(size=(T, 3, n))
    kernels = [rng.normal(size=61), rng.normal(size=21), rng.normal(size=61)]
    want = np.zeros((T, n))
    for b, h in enumerate(kernels):                  # c_s = sum_j h_j x_{s+j}, j = -half..half
        half = len(h) // 2
        for s in range(T):
            for j in range(-half, half + 1):
                if 0 <= s + j < T:
                    want[s] += h[j + half] * x[s + j, b]
    np.testing.assert_allclose(kernel_correlation(x, kernels), want, atol=1e-12 * np.abs(want).max())
