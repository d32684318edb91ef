"""The dynamics stage's SDs in a pipeline run (issue 26, item 4): off writes the files of
before, on adds only SD columns and keys, and the torque SDs cover the truth (the true
markers through the same filter, differences, trocar, frame and robot: tests/torque_harness.py)."""

import json
import warnings

import numpy as np
import pandas as pd
import pytest

from helpers import make_calibrated_session, run_ok
from torque_harness import CLASSES, TORQUE_QUANTITIES, torque_coverage, write_torque_pipeline

TORQUE_SD = ["tau_phi1_sd_nm", "tau_phi2_sd_nm", "f_s3_sd_n",
             "tau_phi1_gravity_sd_nm", "tau_phi2_gravity_sd_nm", "f_s3_gravity_sd_n"]
MOTOR_SD = [f"{j}_{q}" for j in ("phi1", "phi2", "s3") for q in ("voltage_sd_v", "current_sd_a", "torque_sd_nm")]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("torque_unc")
    session = make_calibrated_session(root, seed=0, duration_s=20.0, tremor_scale=0.0)
    trial = root / "trial_01"
    out = {}
    for unc in (False, True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run_ok(write_torque_pipeline(root / f"p{int(unc)}.toml", uncertainty=unc), trial, force=True)
        o = trial / "out"
        out[unc] = {n: (o / n).read_text() for n in ("torques.csv", "motors.csv")}
        out[unc]["quality"] = json.loads((o / "quality.json").read_text())
        out[unc]["coverage"] = torque_coverage(trial, session.trials[0]) if unc else None
    return out


def _csv(text):
    import io

    return pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False)


def test_off_writes_no_sd_and_on_changes_no_value(runs):
    for name, extra in (("torques.csv", TORQUE_SD), ("motors.csv", MOTOR_SD)):
        off, on = _csv(runs[False][name]), _csv(runs[True][name])
        assert not [c for c in off.columns if "_sd_" in c]
        assert [c for c in on.columns if c not in off.columns] == extra
        assert [c for c in on.columns if c in off.columns] == list(off.columns)
        pd.testing.assert_frame_equal(on[list(off.columns)], off)             # the same text, column by column
    d_off, d_on = runs[False]["quality"]["dynamics"], runs[True]["quality"]["dynamics"]
    assert "ratings_check" not in d_off and "ratings_check" in d_on
    for joint, rec in d_off["torques"].items():
        assert not [k for k in rec if "_sd_" in k]
        unit = "n" if joint == "s3" else "nm"
        assert set(d_on["torques"][joint]) - set(rec) == {f"peak_sd_{unit}", f"rms_sd_{unit}",
                                                          f"peak_gravity_sd_{unit}", f"rms_gravity_sd_{unit}"}
        assert {k: d_on["torques"][joint][k] for k in rec} == rec
    for joint, rec in d_off["drives"].items():
        assert {k: d_on["drives"][joint][k] for k in rec} == rec
        added = set(d_on["drives"][joint]) - set(rec)
        assert added == {"peak_voltage_sd_v", "peak_current_sd_a", "rms_current_sd_a", "peak_torque_sd_nm",
                         "rms_torque_sd_nm", "peak_speed_sd_rad_s", "peak_power_sd_w"}
        assert all(d_on["drives"][joint][k] is None or d_on["drives"][joint][k] > 0 for k in added)


def test_sds_are_positive_where_the_joints_have_theirs_and_absent_on_bridged_frames(runs):
    t = pd.read_csv(__import__("io").StringIO(runs[True]["torques.csv"]))
    sd = t[TORQUE_SD].to_numpy()
    bridged = t["bridged"].to_numpy() == 1
    assert np.isnan(sd[bridged]).all()
    assert (sd[~bridged] > 0).mean() > 0.95


def test_torque_sds_cover_the_truth_in_the_interior(runs):
    cov = runs[True]["coverage"]
    hits = sum(cov[q]["interior"][0] for q in TORQUE_QUANTITIES)
    n = sum(cov[q]["interior"][1] for q in TORQUE_QUANTITIES)
    assert n > 5000
    # one 20 s session: its calibration's and trocar's errors are one draw each, so a single
    # quantity's share scatters by several per cent; the six together are steadier
    assert 0.88 <= hits / n <= 0.99, {q: cov[q]["interior"] for q in TORQUE_QUANTITIES}
    for q in TORQUE_QUANTITIES:
        assert 0.8 < cov[q]["rms_z"]["interior"] < 1.25, (q, cov[q]["rms_z"])
    assert set(cov["tau_phi1"]) == set(CLASSES) | {"rms_z"}


TORQUE_COLUMNS = ("tau_phi1_nm", "tau_phi2_nm", "f_s3_n", "tau_phi1_gravity_nm", "tau_phi2_gravity_nm",
                  "f_s3_gravity_n")


def class_torque_totals(root, seeds):
    """Pooled ``{(column, class): (hits, n)}`` of the torques' ±1.96σ on the per-class sessions
    of tests/uncertainty_harness.py (six filled windows, three long ones, the RCM dynamics)."""
    from mocap.pipeline.runner import load_pipeline, run_trial
    from uncertainty_harness import trial_coverage_by_class, write_class_coverage_pipeline

    totals = {}
    for seed in seeds:
        base = root / f"c{seed}"
        session = make_calibrated_session(base, seed=1000 + seed, duration_s=20.0, n_short_windows=6,
                                          n_long_windows=3, edge_windows=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            r = run_trial(load_pipeline(write_class_coverage_pipeline(base / "p.toml", torques=True)),
                          base / "trial_01", force=True)
        assert r.status == "ok", r.reason
        for q, by in trial_coverage_by_class(base / "trial_01", session.trials[0]).items():
            for c, (hit, n) in by.items():
                h0, n0 = totals.get((q, c), (0, 0))
                totals[(q, c)] = (h0 + hit, n0 + n)
    return totals


@pytest.mark.slow
def test_torque_sds_cover_the_truth_in_each_class_of_sample(tmp_path):
    """Filled samples, their neighbours and segment ends are covered like the interior, for
    all six loads (the sessions of bench/uncertainty.py's per-class table, seeds 1000-1031).
    32 sessions, because a filled window is 5-15 samples whose errors move together (six
    windows a session), so eight sessions scatter the filled share by about 3 %. With the
    interior kernel alone (before the exact rows at segment ends and fills) these sessions
    give 84-86 % (full loads) and 74-77 % (gravity-only) on filled samples: seen failing."""
    totals = class_torque_totals(tmp_path, range(32))
    for q in TORQUE_COLUMNS:
        for c in ("filled", "near_fill", "edge", "interior"):
            hit, n = totals[(q, c)]
            assert n > 1000 and 0.90 <= hit / n <= 0.985, (q, c, hit / n, n)
