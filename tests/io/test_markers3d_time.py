"""Time and rate of a trial's own markers3d.csv (docs/formats.md, 3D input; docs/errors.md).

The rate comes from ``time_s`` (or from trial.toml's ``rate_hz`` when the file has no time
column, never from the 100 Hz default); ``time_s`` must increase and be evenly spaced, where
evenly means every time stamp is ``t0 + (frame - f0) / rate`` as rounded in the file; frames
absent from the file get the time of their frame number from ``t0``.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from helpers import CONDITIONING_STAGES, invoke, pipeline_toml

from mocap.core.errors import InputFileError
from mocap.io.markers3d import read_markers3d

#: fill, lowpass, derivatives, write_kinematics and export_markers (the C3D/TRC writers,
#: which hold a rate only).
PIPELINE = pipeline_toml("p", *CONDITIONING_STAGES[1:], "export_markers")

NDI_RATE = 21.4     # Hz, sksurgery-pivot-ndi PROVENANCE.md


def _error_line(result):
    assert result.exit_code == 2, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    return lines[0]


def _ndi_tool(real_data):
    """The NDI pivot recording as two tool markers T1, T2 (0 and 150 mm along the tool), (T, 2, 3) m."""
    df = pd.read_csv(real_data("sksurgery-pivot-ndi") / "pivot_poses.csv")
    m = df.iloc[:, 1:17].to_numpy(float).reshape(-1, 4, 4)
    d = np.array([-14.476, 395.143, -7.558])
    d /= np.linalg.norm(d)
    along = np.array([0.0, 150.0])[:, None] * d
    return (np.einsum("tij,kj->tki", m[:, :3, :3], along) + m[:, None, :3, 3]) * 1e-3, df


def _table(points, time_s, frames=None):
    T, M = points.shape[:2]
    frames = np.arange(T) if frames is None else np.asarray(frames)
    return pd.DataFrame({"frame": np.repeat(frames, M), "time_s": np.repeat(time_s, M),
                         "marker": np.tile(["T1", "T2"][:M], T), "x_m": points[..., 0].ravel(),
                         "y_m": points[..., 1].ravel(), "z_m": points[..., 2].ravel()})


def _trial(tmp_path, df, toml=None, name="trial", float_format="%.7f"):
    trial = tmp_path / name
    trial.mkdir()
    df.to_csv(trial / "markers3d.csv", index=False, float_format=float_format)
    if toml is not None:
        (trial / "trial.toml").write_text(toml)
    (tmp_path / "p.toml").write_text(PIPELINE)
    return trial


def _run(tmp_path, trial):
    return invoke(["run", tmp_path / "p.toml", trial])


def _quality(trial):
    return json.loads((trial / "out" / "quality.json").read_text())


def _frame_times(trial):
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    return k.groupby("frame")["time_s"].first()


# ------------------------------------------------------------------ no time_s: the rate must be stated

def test_a_file_without_time_s_needs_rate_hz_in_trial_toml(tmp_path, real_data):
    pts, _ = _ndi_tool(real_data)
    df = _table(pts, np.arange(len(pts)) / NDI_RATE).drop(columns="time_s")
    bare = _trial(tmp_path, df, name="bare")
    line = _error_line(_run(tmp_path, bare))
    assert "markers3d.csv" in line and "time_s" in line and "rate_hz" in line
    assert not (bare / "out" / "quality.json").exists()       # not run at the 100 Hz default

    stated = _trial(tmp_path, df, toml=f"rate_hz = {NDI_RATE}\n", name="stated")
    res = _run(tmp_path, stated)
    assert res.exit_code == 0, res.stderr
    assert _quality(stated)["rate_hz"] == NDI_RATE
    np.testing.assert_allclose(_frame_times(stated).to_numpy(), np.arange(len(pts)) / NDI_RATE, atol=1e-6)


@pytest.mark.parametrize("how", ["decreasing", "constant", "one step back"])
def test_time_s_that_does_not_increase_is_refused(tmp_path, how):
    T = 200
    t = np.arange(T) / 50.0
    t = {"decreasing": t[::-1], "constant": np.zeros(T), "one step back": np.where(np.arange(T) == 120, t[118], t)}[how]
    x = np.stack([np.sin(np.arange(T) / 20.0), np.zeros(T), np.ones(T)], axis=-1)[:, None]
    trial = _trial(tmp_path, _table(x, t), float_format="%.6f")
    line = _error_line(_run(tmp_path, trial))
    assert "markers3d.csv" in line and "field 'time_s'" in line and "must increase" in line
    first_bad = {"decreasing": 1, "constant": 1, "one step back": 120}[how]
    assert f"row {first_bad + 2}," in line                      # one row per frame, after the header


# ------------------------------------------------------------------ rounded time columns

def test_120_hz_written_to_1_ms_runs_at_120_hz(tmp_path):
    """Steps of 8 and 9 ms: every stamp is k/120 rounded to 1 ms, so the data are even."""
    T = 600
    t = np.arange(T) / 120.0
    x = np.stack([0.1 * np.sin(t), 0.2 * np.cos(2 * t), np.full(T, 0.1)], axis=-1)[:, None]
    trial = _trial(tmp_path, _table(x, np.round(t, 3)), float_format="%.5f")
    assert "\n248,0.007" not in (trial / "markers3d.csv").read_text()
    res = _run(tmp_path, trial)
    assert res.exit_code == 0, res.stderr
    assert _quality(trial)["rate_hz"] == 120.0
    from mocap.io.c3d import read_c3d

    assert read_c3d(trial / "out" / "kinematics.c3d").rate_hz == 120.0


def test_winter_table_a1_with_its_1_ms_times_runs(tmp_path, real_data):
    """Winter's Table A.1: 106 frames, times to 1 ms, 0 to 1.501 s (about 69.9 Hz)."""
    rows = [ln.split() for ln in (real_data("bmc-pezzack-winter") / "WinterTableA1.txt").read_text().splitlines()[2:]
            if ln.strip()]
    a = np.array(rows, float)
    frames, t = a[:, 0].astype(int), a[:, 1]
    xy = a[:, 2:].reshape(len(a), 8, 2)[:, :2] * 0.01            # RIB CAGE, RIGHT HIP; cm -> m
    pts = np.concatenate([xy, np.zeros((len(a), 2, 1))], axis=-1)
    trial = _trial(tmp_path, _table(pts, t, frames), float_format="%.4f")
    res = _run(tmp_path, trial)
    assert res.exit_code == 0, res.stderr
    span_rate = (frames[-1] - frames[0]) / (t[-1] - t[0])        # 105 steps in 1.501 s
    assert _quality(trial)["rate_hz"] == pytest.approx(span_rate, rel=1e-3)
    # the times written are the file's own
    np.testing.assert_allclose(_frame_times(trial).to_numpy(), t, atol=1e-6)


def test_real_ndi_clock_jitter_is_still_refused(tmp_path, real_data):
    """The NDI tracker's own timestamps step from 40 to 52 ms: not evenly spaced."""
    pts, df = _ndi_tool(real_data)
    t = (df["timestamp_ns"] - df["timestamp_ns"].iloc[0]).to_numpy() / 1e9
    trial = _trial(tmp_path, _table(pts, t))
    line = _error_line(_run(tmp_path, trial))
    assert "field 'time_s'" in line and "not evenly spaced" in line


def test_even_time_rate_keeps_small_step_jitter_and_refuses_drift():
    from mocap.io.tables import even_time_rate

    f = np.arange(1000)
    jitter = np.where(f % 2 == 0, 0.0, 0.004 / 100)               # 0.4 % of a step, alternating
    assert even_time_rate("x.csv", np.round(f / 100 + jitter, 6), f) == pytest.approx(100.0, rel=1e-4)
    two_rates = np.where(f < 500, f / 100.0, 5.0 + (f - 500) / 110.0)  # 100 Hz then 110 Hz
    with pytest.raises(InputFileError, match="not evenly spaced"):
        even_time_rate("x.csv", np.round(two_rates, 6), f)


@pytest.mark.slow
def test_a_wobbling_clock_the_reader_accepts_is_exported_to_c3d(tmp_path):
    """Stamps 0.4 % of a step off the 100 Hz grid on every other frame lie on one grid
    (mocap.core.timegrid): the C3D export at the file's rate takes them too (it refused them,
    steps differing by more than 0.1 %, and the run failed after reading the file)."""
    T = 300
    f = np.arange(T)
    t = f / 100 + np.where(f % 2 == 0, 0.0, 0.004 / 100)
    x = np.stack([0.1 * np.sin(t), np.zeros(T), np.ones(T)], axis=-1)[:, None]
    trial = _trial(tmp_path, _table(x, t), float_format="%.6f")
    res = _run(tmp_path, trial)
    assert res.exit_code == 0, res.stderr
    from mocap.io.c3d import read_c3d

    assert read_c3d(trial / "out" / "kinematics.c3d").rate_hz == pytest.approx(100.0, rel=1e-4)


# ------------------------------------------------------------------ absent frames and empty times

@pytest.mark.parametrize("how", ["rows removed", "time empty"])
def test_absent_frames_get_the_time_of_their_frame_number(tmp_path, real_data, how):
    pts, _ = _ndi_tool(real_data)
    t0 = 3.0                                                       # the recording does not start at 0
    t = t0 + np.arange(len(pts)) / NDI_RATE
    df = _table(pts, t)
    gone = df.frame.between(100, 104)
    if how == "rows removed":
        df = df[~gone]
    else:
        df.loc[gone, "time_s"] = np.nan
    trial = _trial(tmp_path, df)
    res = _run(tmp_path, trial)
    assert res.exit_code == 0, res.stderr
    assert _quality(trial)["rate_hz"] == NDI_RATE
    got = _frame_times(trial)
    np.testing.assert_allclose(got.loc[95:110].to_numpy(), t[95:111], atol=1e-6)


def test_rows_of_one_frame_with_different_times_are_refused(tmp_path):
    p = tmp_path / "markers3d.csv"
    p.write_text("frame,time_s,marker,x_m,y_m,z_m\n0,0.0,A,0,0,0\n0,0.0,B,0,0,0\n1,0.01,A,0,0,0\n1,0.02,B,0,0,0\n")
    with pytest.raises(InputFileError, match="differs") as e:
        read_markers3d(p)
    assert e.value.row == 5 and e.value.field == "time_s"


# ------------------------------------------------------------------ frame numbers and SD columns

def _read_error(tmp_path, text):
    p = tmp_path / "markers3d.csv"
    p.write_text(text)
    with pytest.raises(InputFileError) as e:
        read_markers3d(p)
    return e.value


def test_negative_frame_numbers_are_refused_on_reading(tmp_path):
    e = _read_error(tmp_path, "frame,time_s,marker,x_m,y_m,z_m\n-1,0.0,A,0,0,0\n0,0.01,A,0,0,0\n")
    assert (e.row, e.field) == (2, "frame") and "negative" in str(e)


def test_negative_standard_deviation_is_refused(tmp_path):
    e = _read_error(tmp_path, "frame,time_s,marker,x_m,y_m,z_m,x_sd_m,y_sd_m,z_sd_m\n"
                              "0,0.0,A,0,0,0,0.001,0.001,0.001\n1,0.01,A,0,0,0,-0.001,0.001,0.001\n")
    assert (e.row, e.field) == (3, "x_sd_m") and "negative" in str(e)


def test_an_sd_column_empty_in_every_row_is_refused(tmp_path):
    e = _read_error(tmp_path, "frame,time_s,marker,x_m,y_m,z_m,x_sd_m,y_sd_m,z_sd_m\n"
                              "0,0.0,A,0,0,0,0.001,0.001,\n1,0.01,A,0,0,0,0.001,0.002,\n")
    assert e.field == "z_sd_m" and "every row" in str(e)
    # all three left empty is no information, as before (every SD unknown)
    p = tmp_path / "none.csv"
    p.write_text("frame,time_s,marker,x_m,y_m,z_m,x_sd_m,y_sd_m,z_sd_m\n0,0.0,A,0,0,0,,,\n1,0.01,A,0,0,0,,,\n")
    assert np.isnan(read_markers3d(p).covariance_m2).all()


def test_only_some_sd_columns_are_refused(tmp_path):
    """x_sd_m and z_sd_m without y_sd_m: an error naming the missing column, not a file read
    silently without uncertainty."""
    e = _read_error(tmp_path, "frame,time_s,marker,x_m,y_m,z_m,x_sd_m,z_sd_m\n"
                              "0,0.0,A,0,0,0,0.001,0.001\n1,0.01,A,0,0,0,0.001,0.001\n")
    assert e.field == "y_sd_m" and "y_sd_m" in e.detail and "x_sd_m" in e.detail


def test_only_some_sd_columns_exit_2_through_the_cli(tmp_path):
    """One line on stderr naming the file and every missing SD column, exit status 2, nothing written."""
    x = np.stack([np.linspace(0, 0.1, 50), np.zeros(50), np.ones(50)], axis=-1)[:, None]
    df = _table(x, np.arange(50) / 100.0)
    df["x_sd_m"] = 1e-3
    trial = _trial(tmp_path, df)
    line = _error_line(_run(tmp_path, trial))
    assert str(trial / "markers3d.csv") in line and "y_sd_m" in line and "z_sd_m" in line, line
    assert not (trial / "out" / "kinematics.csv").exists()


def test_a_rate_within_1_percent_of_the_default_is_the_files_own(tmp_path):
    """100.5 Hz without rate_hz in trial.toml runs at 100.5 Hz, not at the 100 Hz default."""
    T = 400
    t = np.arange(T) / 100.5
    x = np.stack([0.1 * np.sin(t), np.zeros(T), np.ones(T)], axis=-1)[:, None]
    trial = _trial(tmp_path, _table(x, t), float_format="%.6f")
    res = _run(tmp_path, trial)
    assert res.exit_code == 0, res.stderr
    assert _quality(trial)["rate_hz"] == 100.5
    from mocap.io.c3d import read_c3d

    assert read_c3d(trial / "out" / "kinematics.c3d").rate_hz == pytest.approx(100.5, rel=1e-6)
