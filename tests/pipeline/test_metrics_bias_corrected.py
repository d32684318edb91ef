"""Bias-corrected path length and mean speed (metrics.json) against the truth of synthetic sessions.

Measured (seeds 0-7, 20 s, tremor off, 4 cameras, the default 5 Hz low-pass; truth = the
tip of ``truth/joints.csv`` over the frames where the pipeline's tip is valid):

=======  ==============  ==============================  ===========  ==============
noise    raw path        corrected path, per seed        within 3 %   max |z| (SD)
=======  ==============  ==============================  ===========  ==============
0.2 px   +7.8 … +13.5 %  −0.3 … +2.8 %                   8 of 8       1.68
0.5 px   +21 … +37 %     −1.5 … +6.4 %                   5 of 8       1.38
1 px     +48 … +81 %     −5.2 … +13.1 %                  4 of 8       1.30
=======  ==============  ==============================  ===========  ==============

(bench/metric_bias.py; z = (corrected − truth) / path_length_corrected_sd_m, RMS 0.72 over
path and speed; the raw path's own SD is 4-6 % at 1 px, so 3 % cannot hold for every seed
there.) This test runs seed 0:
0.2 px +0.7 %, 0.5 px +0.8 %, 1 px +2.1 % (raw +7.8, +21.5, +48.3 %). Seen failing first: the plug-in estimate of
commit 2d61f4f left seed 0 at 1 px 4.5 % above the same-filter truth (bias 0.436 m of an
excess of 0.481 m). docs/uncertainty.md §6.
"""


import numpy as np
import pytest

from helpers import run_bias_session
from mocap.conditioning.metrics import path_length, skill_metrics


def _run(tmp_path, px):
    r, m, truth = run_bias_session(tmp_path / f"s{px}", seed=0, px=px)
    assert r.status == "ok", r.reason
    speed = skill_metrics(np.arange(len(truth)) / 100.0, truth, rate_hz=100.0)["mean_speed_m_s"]
    return m, path_length(truth), speed


@pytest.mark.slow
@pytest.mark.parametrize("px", [0.2, 0.5, 1.0])
def test_corrected_path_is_within_3_percent_of_the_truth_where_the_raw_is_high(tmp_path, px):
    m, truth, truth_speed = _run(tmp_path, px)
    raw, corr, sd = m["path_length_m"], m["path_length_corrected_m"], m["path_length_corrected_sd_m"]
    assert raw / truth - 1 > 0.05                                    # the noise lengthens the raw path
    assert abs(corr / truth - 1) < 0.03
    assert abs(corr - truth) < 3 * sd                                # the SD covers the correction
    assert sd > m["path_length_sd_m"]                                # ... and includes its own uncertainty
    assert corr == pytest.approx(raw - m["path_length_noise_bias_m"])
    # the mean speed: the same correction (seed 0: raw +7.7/+21/+48 %, corrected +0.7/+1.2/+2.5 %)
    v, vc, vsd = m["mean_speed_m_s"], m["mean_speed_corrected_m_s"], m["mean_speed_corrected_sd_m_s"]
    assert v / truth_speed - 1 > 0.05
    assert abs(vc / truth_speed - 1) < 0.03
    assert abs(vc - truth_speed) < 3 * vsd
    assert vsd > m["mean_speed_sd_m_s"]
    assert "raw" in m["raw_and_corrected"] and "corrected" in m["raw_and_corrected"]
    keys = list(m)
    assert keys.index("path_length_m") < keys.index("path_length_corrected_m") < keys.index("mean_speed_m_s")


def test_empirical_bayes_excess_is_exact_with_the_true_lambda_distribution_and_beats_the_plug_in():
    """Independent samples, half standing still (λ = 0): the plug-in is ≥ 10 % low there."""
    from mocap.conditioning.metrics import _norm_bias, _norm_bias_eb

    rng = np.random.default_rng(4)
    N = 20000
    sigma = rng.uniform(0.5, 2.0, N)
    lam = np.where(rng.random(N) < 0.5, 0.0, rng.uniform(0.5, 10, N))
    d = rng.normal(size=(N, 3))
    mu = (lam * sigma)[:, None] * d / np.linalg.norm(d, axis=1, keepdims=True)
    x = np.linalg.norm(mu + sigma[:, None] * rng.normal(size=(N, 3)), axis=1)
    true = x.sum() - np.linalg.norm(mu, axis=1).sum()
    plug = _norm_bias(x, sigma**2).sum() / true
    eb = _norm_bias_eb(x, sigma**2).sum() / true
    assert plug < 0.9
    assert plug < eb < 1.05
    assert np.all(np.isnan(_norm_bias_eb(np.array([np.nan, 1.0]), np.array([1.0, 1.0]))[:1]))
