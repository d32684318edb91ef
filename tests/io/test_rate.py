"""Rates inferred from time columns (mocap.io.tables.rate_from_time) and where they go."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from helpers import CONDITIONING_STAGES, pipeline_toml, run_ok

from mocap.io.tables import rate_from_time

FRAMES = np.arange(1200)


@pytest.mark.parametrize("rate, decimals", [
    (120.0, 6),            # the case: the median step gives 120.0048 Hz
    (120.0, 3),            # 0.008, 0.017, 0.025: steps of 8 and 9 ms
    (100.0, 2),
    (250.0, 4),
    (60.0, 5),
    (123.4, 4),            # one decimal
    (59.94, 6),            # two decimals
    (30000 / 1001, 6),     # NTSC 29.97...
    (120.0, 12),
])
def test_rounded_time_columns_give_the_nominal_rate(rate, decimals):
    t = np.round(FRAMES / rate, decimals)
    assert rate_from_time(t) == pytest.approx(rate, rel=1e-12)
    if decimals == 6 and rate == 120.0:
        assert 1 / np.median(np.diff(t)) == pytest.approx(120.0048, abs=1e-4)  # what the old rule wrote


def test_time_column_offset_text_round_trip_and_frame_gaps():
    t = np.round(10.0 + FRAMES / 120.0, 6)
    parsed = np.array([float(f"{x:.6f}") for x in t])  # as read back from a CSV
    assert rate_from_time(parsed) == 120.0
    keep = np.ones(FRAMES.size, bool)
    keep[300:340] = False                               # frames absent from the file
    assert rate_from_time(parsed[keep], FRAMES[keep]) == 120.0
    with_nan = parsed.copy()
    with_nan[5] = np.nan
    assert rate_from_time(with_nan) == 120.0


def test_a_rate_that_is_not_nominal_is_kept():
    exact = FRAMES / 120.0048                            # full precision: 120.0048 Hz is what it is
    assert rate_from_time(exact) == pytest.approx(120.0048, rel=1e-9)
    six = np.round(FRAMES / 119.7, 6)                    # 119.7 Hz is one decimal: snapped to it, not to 120
    assert rate_from_time(six) == pytest.approx(119.7, rel=1e-12)
    drift = np.round(FRAMES / 120.0 * (1 + 2e-5), 6)     # a clock 20 ppm slow: more than rounding
    got = rate_from_time(drift)
    assert got != 120.0 and got == pytest.approx(120.0 / (1 + 2e-5), rel=1e-7)


def test_degenerate_time_columns():
    assert rate_from_time([0.0]) is None
    assert rate_from_time([0.0, np.nan, np.nan]) is None
    assert rate_from_time([0.0, 0.01, 0.005]) is None    # not increasing


def test_rate_of_a_3d_trial_written_to_6_decimals_goes_into_the_trc_and_c3d(calibrated_session, tmp_path):
    """markers3d.csv from another system at 120 Hz, time to 6 decimals, no rate in trial.toml."""
    from mocap.io.c3d import read_c3d
    from mocap.io.opensim import read_trc

    t = pd.read_csv(calibrated_session / "truth" / "markers3d.csv")
    t = t[t.marker.isin(["T1", "T2"]) & (t.frame < 600)].copy()
    t["time_s"] = t.frame / 120.0
    trial = tmp_path / "at120"
    trial.mkdir()
    t[["frame", "time_s", "marker", "x_m", "y_m", "z_m"]].to_csv(trial / "markers3d.csv", index=False,
                                                                 float_format="%.6f")
    assert "0.008333" in (trial / "markers3d.csv").read_text()
    (trial / "trial.toml").write_text("[tool]\nmarkers = ['T1', 'T2']\ntip_offset_m = 0.25\n")
    (tmp_path / "p.toml").write_text(pipeline_toml("p", *CONDITIONING_STAGES[1:], "export_markers"))
    run_ok(tmp_path / "p.toml", trial)
    trc_lines = (trial / "out" / "kinematics.trc").read_text().splitlines()
    assert trc_lines[2].split("\t")[:2] == ["120", "120"]
    assert read_trc(trial / "out" / "kinematics.trc").rate_hz == 120.0
    assert read_c3d(trial / "out" / "kinematics.c3d").rate_hz == 120.0
