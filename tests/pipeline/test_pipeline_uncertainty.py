"""Uncertainty through the pipeline: the off switch, the outputs, and Monte Carlo coverage."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from mocap.core.vocabulary import MARKERS3D_COLUMNS
from mocap.pipeline.runner import load_pipeline, run_trial
from helpers import make_calibrated_session
from uncertainty_harness import trial_coverage, write_coverage_pipeline


def _run(trial, tmp_path, *, uncertainty):
    pipe = write_coverage_pipeline(tmp_path / f"p_{uncertainty}.toml", uncertainty=uncertainty)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_trial(load_pipeline(pipe), trial, force=True)
    assert r.status == "ok", r.reason
    out = trial / "out"
    return {name: pd.read_csv(out / name) for name in ("markers3d.csv", "kinematics.csv", "joints.csv")}, \
        json.loads((out / "quality.json").read_text())


def test_off_switch_gives_the_round_one_files_and_on_only_adds_columns(copy_trial, tmp_path):
    trial = copy_trial()
    off, q_off = _run(trial, tmp_path, uncertainty=False)
    assert tuple(off["markers3d.csv"].columns) == MARKERS3D_COLUMNS
    for df in off.values():
        assert not [c for c in df.columns if "_sd_" in c]
    assert "trocar_cov_m2" not in q_off["rcm"]
    on, q_on = _run(trial, tmp_path, uncertainty=True)
    for name, df in off.items():
        added = [c for c in on[name].columns if c not in df.columns]
        assert added and all("_sd_" in c for c in added)
        pd.testing.assert_frame_equal(on[name][list(df.columns)], df)          # values untouched
    j = on["joints.csv"]
    for col in ("phi1_sd_rad", "phi2_sd_rad", "s3_sd_m", "phi1_sd_rad_s", "s3_sd_m_s2", "tip_x_sd_m"):
        v = j[col].to_numpy()
        assert np.nanmin(v) > 0 and np.isfinite(v).mean() > 0.9
    cov = np.asarray(q_on["rcm"]["trocar_cov_m2"])
    assert cov.shape == (3, 3)
    np.testing.assert_allclose(cov, cov.T)
    assert np.linalg.eigvalsh(cov).min() > 0


@pytest.mark.slow
def test_coverage_on_synthetic_sessions(tmp_path):
    """±1.96σ holds the (tremor-free, same-filter) truth in about 95 % of interior samples.

    Pooled over four 20 s sessions; the samples of one session are strongly correlated (a
    calibration error is one draw per session), so the pooled share still varies by a few
    percent with the seeds. s3 is the known weak spot (docs/uncertainty.md).
    """
    totals, d2 = {}, []
    for seed in range(4):
        root = tmp_path / f"s{seed}"
        session = make_calibrated_session(root, seed=seed, duration_s=20.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = run_trial(load_pipeline(write_coverage_pipeline(root / "p.toml")), root / "trial_01", force=True)
        assert r.status == "ok", r.reason
        res = trial_coverage(root / "trial_01", session.trials[0])
        d2.append(res.pop("trocar_mahalanobis2"))
        for key, (hit, n) in res.items():
            h0, n0 = totals.get(key, (0, 0))
            totals[key] = (h0 + hit, n0 + n)
    share = {key: hit / n for key, (hit, n) in totals.items()}
    for key in ("position", "velocity", "phi1", "phi2"):
        assert 0.90 <= share[key] <= 0.99, (key, share)
    assert 0.80 <= share["s3"] <= 0.99, share
    assert np.mean(d2) < 3 * 3                                # E[χ²₃] = 3


@pytest.mark.slow
def test_a_trial_too_short_for_the_trocar_blocks_still_runs(tmp_path):
    """3 s: fewer blocks than the trocar's sandwich covariance needs; the pixel-noise model
    alone gives the trocar's covariance, with a warning, and every output is written."""
    root = tmp_path / "s"
    make_calibrated_session(root, seed=3, duration_s=3.0, n_trials=1)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        r = run_trial(load_pipeline("joint-inputs"), root / "trial_01", force=True)
    assert r.status == "ok", r.reason
    q = json.loads((root / "trial_01" / "out" / "quality.json").read_text())
    assert any("pixel noise only" in w for w in q["warnings"])
    cov = np.asarray(q["rcm"]["trocar_cov_m2"])
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.slow
def test_coverage_holds_in_each_class_of_sample(tmp_path):
    """Filled samples, their neighbours and segment ends are covered like interior ones.

    Eight 20 s sessions with six filled windows and three long ones (segment ends) each.
    Velocity and the angles: their error is mostly the pixel noise, redrawn every few
    tenths of a second, so eight sessions pin the share to a few percent (the propagation by
    the interior kernel alone gave velocity 81 % / 88 % / 89 % on filled / next to a fill /
    at segment ends, and φ1 77 % on filled samples, on 32 sessions).
    """
    from uncertainty_harness import trial_coverage_by_class, write_class_coverage_pipeline

    totals = {}
    for seed in range(8):
        root = tmp_path / f"c{seed}"
        session = make_calibrated_session(root, seed=1000 + seed, duration_s=20.0, n_short_windows=6,
                                          n_long_windows=3, edge_windows=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = run_trial(load_pipeline(write_class_coverage_pipeline(root / "p.toml")), root / "trial_01",
                          force=True)
        assert r.status == "ok", r.reason
        for q, by in trial_coverage_by_class(root / "trial_01", session.trials[0]).items():
            for c, (hit, n) in by.items():
                h0, n0 = totals.get((q, c), (0, 0))
                totals[(q, c)] = (h0 + hit, n0 + n)
    for q in ("velocity", "phi1", "phi2"):
        for c in ("filled", "near_fill", "edge", "interior"):
            hit, n = totals[(q, c)]
            assert n > 300 and 0.90 <= hit / n <= 0.985, (q, c, hit / n, n)


@pytest.mark.slow
def test_off_switch_changes_no_value_of_the_shipped_pipeline_with_reconstructed_samples(copy_trial, tmp_path):
    """joint-inputs.toml (reconstruct stage on) with and without the uncertainty: the same
    numbers in every column both write, reconstructed samples included (the stage's trocar
    prior once weighted its fit by covariances only the uncertainty made: 0.9 mm apart)."""
    from pathlib import Path

    from mocap.core.vocabulary import RECONSTRUCTED

    shipped = Path(__file__).resolve().parents[2] / "pipelines" / "joint-inputs.toml"
    text = shipped.read_text()
    assert text.count('stage = "triangulate"\n') == 1
    off_toml = tmp_path / "off.toml"
    off_toml.write_text(text.replace('stage = "triangulate"\n', 'stage = "triangulate"\nuncertainty = false\n'))
    tables = {}
    for name, pipe in (("on", shipped), ("off", off_toml)):
        trial = copy_trial()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = run_trial(load_pipeline(pipe), trial, force=True)
        assert r.status == "ok", r.reason
        tables[name] = {f: pd.read_csv(trial / "out" / f) for f in ("kinematics.csv", "joints.csv", "torques.csv")}
        trial.rename(tmp_path / f"trial_{name}")
    assert (tables["on"]["kinematics.csv"]["status"] == "reconstructed").any() or \
        (tables["on"]["kinematics.csv"]["status"] == RECONSTRUCTED).any()
    for f, off in tables["off"].items():
        on = tables["on"][f]
        assert [c for c in on.columns if c not in off.columns]                 # the SD columns
        pd.testing.assert_frame_equal(on[list(off.columns)], off)
