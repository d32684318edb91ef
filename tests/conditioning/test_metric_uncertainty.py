"""SDs of the path length and mean speed against finite differences and Monte Carlo."""

import numpy as np
import pytest

from mocap.conditioning import butterworth_sos, composite_kernels, lowpass_butterworth
from mocap.conditioning.metrics import metric_gradients, metric_standard_deviations, path_length, skill_metrics

RATE = 100.0


def _path(T=1500):
    t = np.arange(T) / RATE
    return np.stack([0.05 * np.sin(1.1 * t), 0.04 * np.cos(0.7 * t), 0.02 * np.sin(2.3 * t) + 0.01 * t], axis=1)


def _mean_speed(p):
    return skill_metrics(np.arange(len(p)) / RATE, p, rate_hz=RATE)["mean_speed_m_s"]


def test_gradients_match_finite_differences_with_a_gap():
    p = _path(400)
    p[150:160] = np.nan                                            # two segments
    grads = metric_gradients(p, rate_hz=RATE)
    rng = np.random.default_rng(1)
    for _ in range(5):
        dp = np.where(np.isfinite(p), rng.normal(size=p.shape), 0.0) * 1e-7
        for key, f in (("path_length_m", path_length), ("mean_speed_m_s", _mean_speed)):
            fd = (f(p + dp) - f(p - dp)) / 2
            assert np.sum(grads[key] * dp) == pytest.approx(fd, rel=1e-5, abs=1e-13)
    assert not grads["path_length_m"][150:160].any()


def test_sds_match_monte_carlo_of_filtered_noise_plus_a_calibration_draw():
    """Noise: white, then the same low-pass (so ρ is the filter's); calibration: δp_t = S_t ξ."""
    rng = np.random.default_rng(5)
    T, P = 1500, 4
    p = _path(T)
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    h = composite_kernels(rate_hz=RATE, sos=sos)["position"]
    raw_sd = 1e-3 * np.array([1.0, 0.6, 1.5])
    noise_cov = np.broadcast_to(np.diag(raw_sd**2) * np.sum(h * h), (T, 3, 3))   # the filtered samples' covariance
    c = p - p.mean(axis=0)
    S = np.zeros((T, 3, P))
    S[:, :, 0] = 2e-3 * c                                          # a scale error: changes the path length
    S[:, :, 1] = 2e-3 * np.stack([c[:, 1], -c[:, 0], 0 * c[:, 0]], axis=1)   # a rotation: does not
    S[:, :, 2:] = 1e-4 * rng.normal(size=(1, 3, P - 2))            # common shifts: do not
    pred = metric_standard_deviations(p, rate_hz=RATE, noise_cov_m2=noise_cov, noise_kernel=h,
                                      calibration_sensitivity=S)
    n = 400
    white_noise = rng.normal(size=(T + 400, n, 3)) * raw_sd
    q = p[:, None] + lowpass_butterworth(white_noise, rate_hz=RATE, cutoff_hz=5.0, order=4)[200:-200] \
        + np.einsum("tip,np->tni", S, rng.normal(size=(n, P)))                    # (T, n, 3)
    pl = np.linalg.norm(np.diff(q, axis=0), axis=-1).sum(axis=0)
    ms = np.linalg.norm(np.gradient(q, 1 / RATE, axis=0), axis=-1).mean(axis=0)  # one segment: as skill_metrics
    mc = np.std(pl, ddof=1), np.std(ms, ddof=1)
    assert pred["path_length_sd_m"] == pytest.approx(mc[0], rel=0.15)              # 400 draws: SE of an SD 3.5 %
    assert pred["mean_speed_sd_m_s"] == pytest.approx(mc[1], rel=0.15)
    white = metric_standard_deviations(p, rate_hz=RATE, noise_cov_m2=noise_cov, noise_kernel=[1.0])
    no_cal = metric_standard_deviations(p, rate_hz=RATE, noise_cov_m2=noise_cov, noise_kernel=h)
    # independent samples would be 25 % off: the filter's correlation matters
    assert abs(white["mean_speed_sd_m_s"] / no_cal["mean_speed_sd_m_s"] - 1) > 0.2


def test_noise_bias_of_a_norm_is_the_noncentral_chi_mean():
    from mocap.conditioning.metrics import _norm_bias

    rng = np.random.default_rng(2)
    sigma = 0.3
    for mu in (0.0, 0.2, 1.0, 5.0):
        x = np.array([mu, 0, 0]) + sigma * rng.normal(size=(200_000, 3))
        excess = np.linalg.norm(x, axis=1).mean() - mu
        # at the true ‖μ‖ (‖x‖² - 3σ² = μ² on average): the exact mean of the noncentral chi
        pred = _norm_bias(np.array([np.sqrt(mu**2 + 3 * sigma**2)]), np.array([sigma**2]))[0]
        assert pred == pytest.approx(excess, rel=0.02, abs=2e-3)


def test_noise_bias_estimate_matches_monte_carlo_excess_on_a_slow_path():
    """Filtered noise on a path that slows down: the excess path length and mean speed, estimated from one draw."""
    from mocap.conditioning.metrics import metric_noise_bias

    rng = np.random.default_rng(9)
    T, n = 1500, 200
    p = 0.3 * _path(T)                                             # 3-15 mm/s: comparable to the noise
    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    k = composite_kernels(rate_hz=RATE, sos=sos)
    raw_sd = 3e-4
    noise = lowpass_butterworth(rng.normal(size=(T + 400, n, 3)) * raw_sd, rate_hz=RATE, cutoff_hz=5.0,
                                order=4)[200:-200]
    q = p[:, None] + noise
    pl = np.linalg.norm(np.diff(q, axis=0), axis=-1).sum(axis=0) - path_length(p)
    ms = np.linalg.norm(np.gradient(q, 1 / RATE, axis=0), axis=-1).mean(axis=0) \
        - np.linalg.norm(np.gradient(p, 1 / RATE, axis=0), axis=-1).mean()
    pos_cov = np.broadcast_to(np.eye(3) * raw_sd**2 * np.sum(k["position"] ** 2), (T, 3, 3))
    vel_cov = np.broadcast_to(np.eye(3) * raw_sd**2 * np.sum(k["velocity"] ** 2), (T, 3, 3))
    est = np.array([list(metric_noise_bias(q[:, i], rate_hz=RATE, noise_cov_m2=pos_cov, velocity_noise_cov_m2_s2=vel_cov,
                                           noise_kernel=k["position"]).values()) for i in range(20)])
    assert est[:, 0].mean() == pytest.approx(pl.mean(), rel=0.15)
    assert est[:, 1].mean() == pytest.approx(ms.mean(), rel=0.15)
    assert pl.mean() > 3 * pl.std()                                # a bias, well above the scatter


@pytest.mark.parametrize("case", ["one frame", "all missing"])
def test_sds_of_undefined_metrics_are_nan_not_zero(case):
    tip = np.array([[0.0, 0.0, 0.1]]) if case == "one frame" else np.full((5, 3), np.nan)
    h = np.hanning(11) / np.hanning(11).sum()
    sd = metric_standard_deviations(tip, rate_hz=100.0, noise_cov_m2=np.tile(np.eye(3) * 1e-8, (len(tip), 1, 1)),
                                    noise_kernel=h)
    assert np.isnan(sd["path_length_sd_m"]) and np.isnan(sd["mean_speed_sd_m_s"])


def test_corrected_metrics_subtract_the_bias_and_add_its_uncertainty():
    from mocap.conditioning.metrics import NOISE_BIAS_RELATIVE_SD, corrected_metrics
    from mocap.core.errors import MocapValueError

    m = {"path_length_m": 1.2, "path_length_sd_m": 0.02, "path_length_noise_bias_m": 0.2,
         "mean_speed_m_s": 0.01, "mean_speed_sd_m_s": 0.001, "mean_speed_noise_bias_m_s": 0.015}
    c = corrected_metrics(m)
    assert c["path_length_corrected_m"] == pytest.approx(1.0)
    assert c["path_length_corrected_sd_m"] == pytest.approx(np.hypot(0.02, NOISE_BIAS_RELATIVE_SD * 0.2))
    assert c["mean_speed_corrected_m_s"] == 0.0                     # never below zero
    assert set(corrected_metrics({"path_length_m": 1.0, "path_length_sd_m": 0.1})) == set()   # no bias: left out
    nan = corrected_metrics({**m, "path_length_noise_bias_m": float("nan")})
    assert np.isnan(nan["path_length_corrected_m"]) and np.isnan(nan["path_length_corrected_sd_m"])
    with pytest.raises(MocapValueError):
        corrected_metrics(m, relative_bias_sd=-0.1)


def test_noise_bias_with_edge_gains_handles_segments_too_short_to_filter():
    """A 10-sample segment (short_segments = "keep" leaves it unfiltered) beside a long one."""
    from mocap.conditioning.metrics import _edge_gains, metric_noise_bias

    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    h = composite_kernels(rate_hz=RATE, sos=sos)["position"]
    p = _path(600)
    p[10:20] = np.nan                                              # segments of 10 and 580 samples
    cov = np.broadcast_to(np.eye(3) * 1e-8, (600, 3, 3))
    out = metric_noise_bias(p, rate_hz=RATE, noise_cov_m2=cov, velocity_noise_cov_m2_s2=cov * 1e3,
                            noise_kernel=h, sos=sos)
    assert np.isfinite(out["path_length_noise_bias_m"]) and out["path_length_noise_bias_m"] > 0
    step, vel = _edge_gains(10, sos, h, {})
    assert np.all(step == 1) and np.all(vel == 1)
    step, vel = _edge_gains(580, sos, h, {})
    assert step[0] > 2 and step[-1] > 2 and abs(step[290] - 1) < 0.05   # odd padding: noisier ends, interior 1


def test_noise_bias_from_exact_edge_covariances_counts_the_edges_once():
    """Given the exact edge variances (propagate_covariance_exact), ``exact_edges=True`` gives
    what the interior kernel's variances with the edge gains gave (the gains are not applied twice)."""
    from mocap.conditioning import propagate_covariance, propagate_covariance_exact
    from mocap.conditioning.metrics import metric_noise_bias

    sos = butterworth_sos(rate_hz=RATE, cutoff_hz=5.0, order=4)
    k = composite_kernels(rate_hz=RATE, sos=sos)
    T = 1500
    p = _path(T)
    p[700:760] = np.nan                                            # two segments, four ends
    cov = np.full((T, 1, 3, 3), np.nan)
    cov[np.isfinite(p).all(axis=1), 0] = np.eye(3) * 1e-8
    seg = np.isfinite(cov).all(axis=(-1, -2))
    exact = propagate_covariance_exact(cov, k, rate_hz=RATE, sos=sos, segments=seg)
    naive = propagate_covariance(cov, k)
    kw = dict(rate_hz=RATE, noise_kernel=k["position"], sos=sos)
    old = metric_noise_bias(p, noise_cov_m2=naive["position"][:, 0], velocity_noise_cov_m2_s2=naive["velocity"][:, 0],
                            **kw)
    new = metric_noise_bias(p, noise_cov_m2=exact["position"][:, 0], velocity_noise_cov_m2_s2=exact["velocity"][:, 0],
                            exact_edges=True, **kw)
    twice = metric_noise_bias(p, noise_cov_m2=exact["position"][:, 0],
                              velocity_noise_cov_m2_s2=exact["velocity"][:, 0], **kw)
    for key in ("path_length_noise_bias_m", "mean_speed_noise_bias_m_s"):
        assert new[key] == pytest.approx(old[key], rel=0.03), key
    assert twice["mean_speed_noise_bias_m_s"] > 1.02 * old["mean_speed_noise_bias_m_s"]
