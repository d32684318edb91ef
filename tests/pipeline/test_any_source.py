"""`pipelines/kinematics.toml` (and the tool pipelines) on 3D data from any source.

Every C3D file of the real data sets (``../shared/data/real/*/``: Vicon, OptiTrack, BTS,
AMASS; mm and m; integer and float; labels with spaces and ``Subject:`` prefixes) goes
through ``mocap run`` by path. The checks compare with the file itself, read by ezc3d and
by the C3D header bytes, never with our own reader: the rate, the labels, the frame count,
and the coordinates (the file's points converted to metres). Stages that need the tool
skip, with their reason in quality.json and in the report, and the run succeeds.
"""

from __future__ import annotations

import html
import json
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import REAL_DATA, REPO

KINEMATICS = REPO / "pipelines" / "kinematics.toml"
JOINT_INPUTS = REPO / "pipelines" / "joint-inputs.toml"
REAL_C3D = sorted(REAL_DATA.glob("*/*.c3d")) if REAL_DATA.is_dir() else []
UNIT_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
MODEL_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


def mocap(*args, cwd=None):
    exe = Path(sys.executable).with_name("mocap")
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=600)


def trial_with(tmp_path, c3d: Path, toml: str | None = None) -> Path:
    """A trial folder whose markers3d.c3d is the real file (a link: the file is read in place)."""
    trial = tmp_path / c3d.stem
    trial.mkdir()
    (trial / "markers3d.c3d").symlink_to(c3d)
    if toml is not None:
        (trial / "trial.toml").write_text(toml)
    return trial


def header(path: Path) -> dict:
    """Frame count and rate from the 512-byte C3D header (Intel or MIPS byte order)."""
    raw = path.read_bytes()
    param_block = raw[0]
    processor = raw[(param_block - 1) * 512 + 3]
    endian = ">" if processor == 86 else "<"
    words = struct.unpack(endian + "12H", raw[:24])
    rate = struct.unpack(endian + "f", raw[20:24])[0] if processor != 85 else None   # DEC floats differ
    return {"n_points": words[1], "first": words[3], "last": words[4], "rate": rate}


def file_points(path: Path):
    """(labels, points in metres (T, M, 3) with NaN where invalid) read by ezc3d."""
    import ezc3d

    c = ezc3d.c3d(str(path))
    point = c["parameters"]["POINT"]
    labels = [s.strip() for s in point["LABELS"]["value"]]
    if "LABELS2" in point:
        labels += [s.strip() for s in point["LABELS2"]["value"]]
    units = point["UNITS"]["value"][0].strip().lower() if "UNITS" in point else "mm"
    pts = np.asarray(c["data"]["points"], float)[:3].transpose(2, 1, 0) * UNIT_M[units]
    res = np.asarray(c["data"]["meta_points"]["residuals"], float)[0].T
    bad = ~np.isfinite(pts).all(axis=2) | (res < 0) | ~np.isfinite(res) | (pts == 0).all(axis=2)
    pts[bad] = np.nan
    model = {s.strip() for g in MODEL_GROUPS if g in point for s in point[g]["value"]}
    keep = [i for i, lab in enumerate(labels[: pts.shape[1]]) if lab not in model]
    return [labels[i] for i in keep], pts[:, keep], float(point["RATE"]["value"][0])


def html_text(path: Path) -> str:
    return path.read_text(encoding="utf-8")


@pytest.mark.slow
@pytest.mark.parametrize("c3d", REAL_C3D, ids=[f"{p.parent.name}/{p.name}" for p in REAL_C3D])
def test_every_real_c3d_runs_through_the_kinematics_pipeline(tmp_path, c3d):
    trial = trial_with(tmp_path, c3d)
    p = mocap("run", KINEMATICS, trial)
    assert p.returncode == 0, p.stdout + p.stderr
    q = json.loads((trial / "out" / "quality.json").read_text())

    labels, pts, rate = file_points(c3d)
    h = header(c3d)
    assert q["rate_hz"] == pytest.approx(rate)
    if h["rate"] is not None:
        assert q["rate_hz"] == pytest.approx(h["rate"], rel=1e-6)
    n_frames = h["last"] - h["first"] + 1
    assert q["input"]["n_frames"] == n_frames == pts.shape[0]
    assert q["input"]["markers"] == labels

    # Coordinates: the gap-filled (unfiltered) positions equal the file's valid points in metres.
    k = pd.read_csv(trial / "out" / "kinematics.csv", keep_default_na=False, na_values=[""])
    assert k["marker"].drop_duplicates().tolist() == labels
    filled = k[["x_filled_m", "y_filled_m", "z_filled_m"]].to_numpy(float).reshape(n_frames, len(labels), 3)
    valid = np.isfinite(pts).all(axis=2)
    assert valid.any()
    np.testing.assert_allclose(filled[valid], pts[valid], rtol=0, atol=1e-8)   # CSV: 8 digits
    status = k["status"].to_numpy().reshape(n_frames, len(labels))
    assert (status[valid] == "measured").all()
    assert (status[~valid] != "measured").all()
    np.testing.assert_allclose(k["time_s"].to_numpy().reshape(n_frames, -1)[:, 0], np.arange(n_frames) / rate,
                               atol=1e-6)

    # No tool in a gait or sports file: the tool stages skip with a reason; nothing fails.
    assert set(q["skipped"]) == {"shaft_check", "metrics"}
    assert "T1" in q["skipped"]["shaft_check"] and "[tool] markers" in q["skipped"]["shaft_check"]
    assert not (trial / "out" / "metrics.json").exists()
    page = html_text(trial / "out" / "report" / "report.html")
    for stage, reason in q["skipped"].items():
        assert f"<td>{stage}</td><td>{html.escape(reason)}</td>" in page
    assert f"<span id='n-warnings'>{len(q['warnings'])}</span>" in page

    # The exports hold the same frames and labels (read back by ezc3d).
    import ezc3d

    out = ezc3d.c3d(str(trial / "out" / "kinematics.c3d"))
    assert [s.strip() for s in out["parameters"]["POINT"]["LABELS"]["value"]] == labels
    assert out["data"]["points"].shape[2] == n_frames


@pytest.fixture
def tennis(real_data):
    return real_data("ktk-tennis-serve-gaps") / "kinematics_tennis_serve_nan.c3d"


@pytest.mark.slow
def test_named_tool_markers_run_the_shaft_check_and_named_markers_get_metrics(tmp_path, tennis):
    toml = ('[tool]\nmarkers = ["Derrick:RELB", "Derrick:RWRA"]\n'
            '[metrics]\nmarkers = ["Derrick:RFIN", "Derrick:RSHO"]\n')
    trial = trial_with(tmp_path, tennis, toml)
    p = mocap("run", KINEMATICS, trial)
    assert p.returncode == 0, p.stdout + p.stderr
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["skipped"] == {}
    labels, pts, _ = file_points(tennis)
    a, b = pts[:, labels.index("Derrick:RELB")], pts[:, labels.index("Derrick:RWRA")]
    d = np.linalg.norm(a - b, axis=1)
    assert q["shaft"]["markers"] == ["Derrick:RELB", "Derrick:RWRA"]
    assert q["shaft"]["raw"]["mean_m"] == pytest.approx(np.nanmean(d), rel=1e-9)
    assert q["shaft"]["raw"]["sd_m"] == pytest.approx(np.nanstd(d), rel=0.01)

    m = json.loads((trial / "out" / "metrics.json").read_text())
    assert set(m["markers"]) == {"Derrick:RFIN", "Derrick:RSHO"}
    # The distal tool marker is the top-level signal; path length of a named marker equals the
    # sum of the steps of its filtered positions (kinematics.csv) between valid frames.
    assert m["signal"] == "marker Derrick:RWRA"
    k = pd.read_csv(trial / "out" / "kinematics.csv", keep_default_na=False, na_values=[""])
    fin = k[k["marker"] == "Derrick:RFIN"]
    x = fin[["x_m", "y_m", "z_m"]].to_numpy(float).copy()
    x[fin["status"].to_numpy() == "missing"] = np.nan
    steps = np.linalg.norm(np.diff(x, axis=0), axis=1)
    assert m["markers"]["Derrick:RFIN"]["path_length_m"] == pytest.approx(np.nansum(steps), rel=1e-9)
    page = html_text(trial / "out" / "report" / "report.html")
    assert "marker Derrick:RSHO" in page and "Stages skipped" not in page


@pytest.mark.slow
def test_a_tool_marker_named_in_trial_toml_but_absent_is_a_one_line_error(tmp_path, tennis):
    trial = trial_with(tmp_path, tennis, '[tool]\nmarkers = ["Derrick:RELB", "Derrick:RWRX"]\n')
    p = mocap("run", KINEMATICS, trial)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in p.stderr
    # RWRA and RWRB are equally near RWRX: either hint is right
    assert "tool.markers" in err[0] and "'Derrick:RWRX'" in err[0]
    assert re.search(r"did you mean 'Derrick:RWR[AB]'", err[0])


@pytest.mark.slow
def test_the_tool_pipelines_run_on_a_file_without_a_tool(tmp_path, real_data):
    c3d = real_data("c3d-org-samples") / "Sample01_Eb015pi.c3d"
    for pipeline in (JOINT_INPUTS, REPO / "pipelines" / "sar-forces.toml"):
        (tmp_path / pipeline.stem).mkdir()
        trial = trial_with(tmp_path / pipeline.stem, c3d)
        p = mocap("run", pipeline, trial)
        assert p.returncode == 0, p.stdout + p.stderr
        q = json.loads((trial / "out" / "quality.json").read_text())
        expected = {"shaft_check", "rcm", "export", "metrics", "dynamics"} | (
            {"sar"} if pipeline.stem == "sar-forces" else set())
        assert set(q["skipped"]) == expected
        assert not (trial / "out" / "joints.csv").exists()
        assert q["triangulation"] == {"skipped": "the trial holds 3D data"}
        page = html_text(trial / "out" / "report" / "report.html")
        assert "The RCM stage skipped: needs the tool" in page


@pytest.mark.slow
def test_a_markers3d_csv_with_one_named_point_goes_through(tmp_path):
    rate, T = 120.0, 360
    t = np.arange(T) / rate
    x = np.stack([0.1 * np.sin(2 * np.pi * 0.5 * t), 0.05 * t, np.full(T, 1.0)], axis=1)
    x[100:104] = np.nan                                     # a short gap, filled
    trial = tmp_path / "point"
    trial.mkdir()
    pd.DataFrame({"frame": np.arange(T), "time_s": t, "marker": "wand tip", "x_m": x[:, 0], "y_m": x[:, 1],
                  "z_m": x[:, 2]}).to_csv(trial / "markers3d.csv", index=False)
    (trial / "trial.toml").write_text('[metrics]\nmarkers = ["wand tip"]\n')
    p = mocap("run", KINEMATICS, trial)
    assert p.returncode == 0, p.stdout + p.stderr
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["rate_hz"] == pytest.approx(rate, rel=1e-4)
    assert set(q["skipped"]) == {"shaft_check"}
    m = json.loads((trial / "out" / "metrics.json").read_text())
    assert m["signal"] == "marker wand tip"
    # A 0.5 Hz sine of 0.1 m amplitude plus 0.05 m/s drift: peak speed about 0.32 m/s. Away
    # from the ends (the zero-phase filter's edge transient), the speed follows the analytic one;
    # the metric is the peak of the speed the pipeline wrote.
    v = np.hypot(0.1 * np.pi * np.cos(np.pi * t), 0.05)
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    speed = np.linalg.norm(k[["vx_m_s", "vy_m_s", "vz_m_s"]].to_numpy(float), axis=1)
    inner = slice(30, T - 30)
    np.testing.assert_allclose(speed[inner], v[inner], rtol=0.02)
    assert m["peak_speed_m_s"] == pytest.approx(np.nanmax(speed), rel=1e-6)
    assert re.search(r"<span id='n-filled'>(\d+)</span>", html_text(trial / "out" / "report" / "report.html"))


@pytest.mark.slow
def test_a_real_trc_runs_through_the_kinematics_pipeline(tmp_path):
    """A trial holding markers3d.trc (the pyomeca TRC, a comma-separated Motion Analysis
    variant in mm): its measured samples reach kinematics.csv as the file holds them, read
    here with pandas, at the file's 100 Hz."""
    src = REAL_DATA / "pyomeca-markers-analogs" / "markers.trc"
    if not src.is_file():
        pytest.skip(f"real data file {src} not found")
    trial = tmp_path / "trc"
    trial.mkdir()
    (trial / "markers3d.trc").symlink_to(src)
    run = mocap("run", KINEMATICS, trial)
    assert run.returncode == 0, run.stderr
    names = [c for c in pd.read_csv(src, skiprows=3, nrows=0).columns[2:] if not c.startswith("Unnamed")]
    raw = pd.read_csv(src, skiprows=6, header=None).to_numpy(float)[:, 2:2 + 3 * len(names)] * 1e-3
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    measured = k[k.status == "measured"]
    col = {name: i for i, name in enumerate(names)}
    idx = measured.frame.to_numpy() * 3 * len(names)        # rows in file order, frame 0 first
    want = raw.reshape(-1)[(idx[:, None] + 3 * measured.marker.map(col).to_numpy()[:, None] + np.arange(3))]
    np.testing.assert_allclose(measured[["x_filled_m", "y_filled_m", "z_filled_m"]].to_numpy(), want, atol=1e-9)
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["rate_hz"] == 100.0 and len(measured) > 0.9 * len(k)
