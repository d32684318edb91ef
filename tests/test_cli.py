"""`mocap calibrate` and `mocap triangulate` end to end, and their bad-input contract."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from helpers import CUBE, four_cameras
from mocap.cli import app
from mocap.camera.dlt import project

runner = CliRunner()
CAMS = ["cam1", "cam2", "cam3", "cam4"]


def _long(uv, markers, frames=None):
    """Long-format rows (frame, camera, marker, u, v) of a (C, T, M, 2) array, seen only."""
    C, T, M, _ = uv.shape
    rows = []
    for t in range(T):
        for c in range(C):
            for m in range(M):
                if np.isfinite(uv[c, t, m]).all():
                    rows.append((t if frames is None else frames[t], CAMS[c], markers[m], *uv[c, t, m]))
    return pd.DataFrame(rows, columns=["frame", "camera", "marker", "u_px", "v_px"])


@pytest.fixture
def lab(tmp_path):
    """A small session: calib/ with the cube and one trial of two markers."""
    rng = np.random.default_rng(11)
    dlt, *_ = four_cameras()
    calib = tmp_path / "calib"
    calib.mkdir()
    names = [f"P{i}" for i in range(1, 9)]
    pd.DataFrame({"marker": names, "x_m": CUBE[:, 0], "y_m": CUBE[:, 1], "z_m": CUBE[:, 2]}).to_csv(
        calib / "object.csv", index=False)
    uv = project(dlt, CUBE)[:, None] + rng.normal(0, 0.3, (4, 1, 8, 2))
    _long(uv, names).to_csv(calib / "points2d.csv", index=False)
    trial = tmp_path / "trial_01"
    trial.mkdir()
    T = 50
    t = np.arange(T) / 100
    X = np.stack([0.5 + 0.1 * np.sin(2 * t), 0.5 + 0.1 * np.cos(2 * t), 0.8 + 0.05 * t], axis=-1)
    X = np.stack([X, X + [0, 0, 0.15]], axis=1)                       # (T, 2, 3)
    uv = project(dlt, X) + rng.normal(0, 0.3, (4, T, 2, 2))
    uv[1:, 10:15, 0] = np.nan                                          # only cam1 sees T1 there
    _long(uv, ["T1", "T2"]).to_csv(trial / "points2d.csv", index=False)
    (trial / "trial.toml").write_text('rate_hz = 100\ncalibration = "../calib/calibration.json"\n')
    return {"root": tmp_path, "calib": calib, "trial": trial, "X": X, "dlt": dlt}


def _ok(args):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 0, r.stderr + r.stdout
    return r


def _bad(args, *fragments):
    r = runner.invoke(app, [str(a) for a in args])
    assert r.exit_code == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error: ")
    assert "Traceback" not in r.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


def test_calibrate_and_triangulate(lab):
    r = _ok(["calibrate", lab["calib"], "--dltdv-out", lab["calib"] / "coefs.csv"])
    assert "cam4" in r.stdout and "mm RMS" in r.stdout
    cal = json.loads((lab["calib"] / "calibration.json").read_text())
    assert cal["format"] == "mocap.calibration/1"
    assert [c["name"] for c in cal["cameras"]] == CAMS
    for c, true in zip(cal["cameras"], lab["dlt"]):
        assert len(c["dlt"]) == 11 and c["n_points"] == 8 and 0 < c["rms_px"] < 1.0
        assert set(c["residuals_px"]) == {f"P{i}" for i in range(1, 9)}
        # Same camera: projections of the volume agree to a fraction of a pixel.
        grid = np.random.default_rng(0).uniform(0, 1, (20, 3))
        assert np.abs(project(np.array(c["dlt"]), grid) - project(true, grid)).max() < 1.5
    assert 0 < cal["reconstruction_rms_m"] < cal["leave_one_out_rms_m"] < 0.005
    coefs = np.loadtxt(lab["calib"] / "coefs.csv", delimiter=",")
    np.testing.assert_allclose(coefs.T, [c["dlt"] for c in cal["cameras"]], rtol=1e-10)

    r = _ok(["triangulate", lab["trial"]])
    assert "triangulated" in r.stdout
    out = pd.read_csv(lab["trial"] / "out" / "markers3d.csv")
    assert list(out.columns) == ["frame", "time_s", "marker", "x_m", "y_m", "z_m", "residual_px", "n_cameras",
                                 "x_sd_m", "y_sd_m", "z_sd_m"]    # the pipeline stage's file (docs/formats.md)
    assert (out[["x_sd_m", "y_sd_m", "z_sd_m"]].isna().to_numpy() == out[["x_m", "y_m", "z_m"]].isna().to_numpy()).all()
    assert len(out) == 100 and list(out["marker"][:2]) == ["T1", "T2"]
    t1 = out[out.marker == "T1"].set_index("frame")
    assert t1.loc[10:14, "x_m"].isna().all() and (t1.loc[10:14, "n_cameras"] == 1).all()
    assert (t1.drop(range(10, 15))["n_cameras"] == 4).all()
    np.testing.assert_allclose(t1["time_s"], np.arange(50) / 100)
    X = lab["X"][:, 0]
    err = t1[["x_m", "y_m", "z_m"]].to_numpy() - X
    ok = np.isfinite(err).all(axis=1)
    assert np.sqrt(np.mean(np.sum(err[ok] ** 2, axis=1))) < 0.004
    assert (lab["trial"] / "out" / "triangulation.json").is_file()
    _ok(["triangulate", lab["trial"], "--no-uncertainty"])
    plain = pd.read_csv(lab["trial"] / "out" / "markers3d.csv")
    assert list(plain.columns) == list(out.columns[:8])
    pd.testing.assert_frame_equal(plain, out[plain.columns])


def test_dltdv_inputs(lab):
    """xypts.csv and the 11 x C coefficient file, both with a lower-left origin (DLTdv7/Argus):
    ``[dltdv] image_height_px`` converts both, so mocap reads back its own lower-left export."""
    _ok(["calibrate", lab["calib"], "--image-height", 1024, "--dltdv-out", lab["calib"] / "coefs.csv"])
    ref = pd.read_csv(_ok(["triangulate", lab["trial"]]) and lab["trial"] / "out" / "markers3d.csv")
    H = 1024.0
    d2 = lab["root"] / "dltdv_trial"
    d2.mkdir()
    long = pd.read_csv(lab["trial"] / "points2d.csv")
    wide = {}
    for p, mk in enumerate(["T1", "T2"], start=1):
        for c, cam in enumerate(CAMS, start=1):
            sel = long[(long.marker == mk) & (long.camera == cam)].set_index("frame").reindex(range(50))
            wide[f"pt{p}_cam{c}_X"] = sel["u_px"]
            wide[f"pt{p}_cam{c}_Y"] = H - sel["v_px"]
    pd.DataFrame(wide).to_csv(d2 / "xypts.csv", index=False, na_rep="NaN")
    (d2 / "trial.toml").write_text(
        'calibration = "../calib/coefs.csv"\n[dltdv]\nmarkers = ["T1", "T2"]\nimage_height_px = 1024\n')
    r = _ok(["triangulate", d2])
    assert "warning" not in r.stderr, r.stderr
    out = pd.read_csv(d2 / "out" / "markers3d.csv")
    np.testing.assert_allclose(out[["x_m", "y_m", "z_m"]], ref[["x_m", "y_m", "z_m"]], atol=2e-6)
    assert list(out["marker"][:2]) == ["T1", "T2"]


def _vaila_lower_left(base, root, n_frames):
    """The vaila 8-camera frame as DLTdv7/Argus would hold it: calib/ (object.csv, one frame of
    xypts.csv) and trial/ (n_frames copies of xypts.csv), pixels with a lower-left origin."""
    X = np.loadtxt(base / "ref3d" / "ref3d_realworld.csv", delimiter=",")
    rows = [pd.read_csv(base / "pixelcoords" / f"c0{c}_markers_1_line.csv").iloc[0].to_numpy(float)[1:].reshape(-1, 2)
            for c in range(1, 9)]
    wide = {}
    for p in range(len(X)):
        for c in range(8):
            wide[f"pt{p + 1}_cam{c + 1}_X"] = [rows[c][p, 0]]
            wide[f"pt{p + 1}_cam{c + 1}_Y"] = [1080.0 - rows[c][p, 1]]
    calib, trial = root / "calib", root / "trial"
    calib.mkdir()
    trial.mkdir()
    pd.DataFrame({"marker": [f"p{i + 1}" for i in range(len(X))], "x_m": X[:, 0], "y_m": X[:, 1],
                  "z_m": X[:, 2]}).to_csv(calib / "object.csv", index=False)
    pd.DataFrame(wide).to_csv(calib / "xypts.csv", index=False)
    pd.DataFrame(wide).iloc[[0] * n_frames].to_csv(trial / "xypts.csv", index=False)
    return X, calib, trial


def test_dltdv_lower_left_round_trip_real_vaila(real_data, tmp_path):
    """Audit s5 #1: `calibrate --image-height H --dltdv-out coefs.csv`, then a trial naming
    coefs.csv with [dltdv] image_height_px = H, gave 220-370 px RMS and 3D points 1.8 m off,
    exit 0. The points must be the surveyed ones (within the calibration's own error)."""
    X, calib, trial = _vaila_lower_left(real_data("vaila-dlt3d-8cam"), tmp_path, 2)
    _ok(["calibrate", calib, "--method", "lstsq", "--image-height", 1080, "--dltdv-out", trial / "coefs.csv",
         "--no-loo"])
    (trial / "trial.toml").write_text('rate_hz = 100\ncalibration = "coefs.csv"\n[dltdv]\nimage_height_px = 1080\n')
    r = _ok(["triangulate", trial])
    assert "median reprojection residual" not in r.stderr, r.stderr
    out = pd.read_csv(trial / "out" / "markers3d.csv")
    got = out[out.frame == 0][["x_m", "y_m", "z_m"]].to_numpy()
    d = np.linalg.norm(got - X, axis=1)
    # PROVENANCE.md: vailá's own DLT rebuilds these points to 41 mm RMS, 86 mm at worst.
    assert np.sqrt(np.mean(d**2)) < 0.06 and d.max() < 0.12
    tri = json.loads((trial / "out" / "triangulation.json").read_text())
    assert all(c["rms_px"] < 15 for c in tri["cameras"].values())


def test_wrong_pixel_origin_warns_real_vaila(real_data, tmp_path):
    """The safety net: coefficients whose pixel origin disagrees with the 2D data give median
    residuals of ~200-350 px, which the median-scaled gross-error rule cannot catch: one
    warning line names the cameras and the median residual."""
    from mocap.camera.cameraset import CameraSet
    from mocap.io.calibration import write_dltdv_coefficients

    X, calib, trial = _vaila_lower_left(real_data("vaila-dlt3d-8cam"), tmp_path, 2)
    _ok(["calibrate", calib, "--method", "lstsq", "--image-height", 1080, "--no-loo"])
    # calibration.json is upper-left: written as a coefficient file it does not match
    # [dltdv] image_height_px (which says the coefficients are lower-left).
    write_dltdv_coefficients(trial / "coefs.csv", CameraSet.load(calib / "calibration.json").dlt)
    (trial / "trial.toml").write_text('rate_hz = 100\ncalibration = "coefs.csv"\n[dltdv]\nimage_height_px = 1080\n')
    r = _ok(["triangulate", trial])
    lines = [ln for ln in r.stderr.splitlines() if "median reprojection residual" in ln]
    assert len(lines) == 1, r.stderr
    assert "xypts.csv" in lines[0] and "coefs.csv" in lines[0] and "image_height_px" in lines[0]
    assert all(f"cam{c}" in lines[0] for c in range(1, 9))
    # and the fixed round trip (calibration.json, upper-left, read as is) is silent
    (trial / "trial.toml").write_text('rate_hz = 100\ncalibration = "../calib/calibration.json"\n'
                                      '[dltdv]\nimage_height_px = 1080\n')
    assert "median reprojection residual" not in _ok(["triangulate", trial]).stderr


def test_calibrate_uses_shipped_cube_when_no_object_file(lab):
    (lab["calib"] / "object.csv").unlink()
    r = _ok(["calibrate", lab["calib"]])
    assert "cube_1m.csv" in r.stdout


def test_shipped_cube_copies_agree():
    repo = Path(__file__).resolve().parents[1]
    assert (repo / "calib" / "cube_1m.csv").read_text() == (repo / "mocap" / "data" / "cube_1m.csv").read_text()
    cube = pd.read_csv(repo / "calib" / "cube_1m.csv")
    assert sorted(map(tuple, cube[["x_m", "y_m", "z_m"]].to_numpy().tolist())) == sorted(map(tuple, CUBE.tolist()))


# ------------------------------------------------------------------ bad input

def _edit(path, fn):
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    fn(df)
    df.to_csv(path, index=False)


def test_misspelt_column(lab):
    _edit(lab["calib"] / "points2d.csv", lambda df: setattr(df, "columns", ["frame", "camera", "marker", "u_pix", "v_px"]))
    _bad(["calibrate", lab["calib"]], "points2d.csv", "field 'u_px'", "u_pix")
    assert not (lab["calib"] / "calibration.json").exists()


def test_non_numeric_value(lab):
    def f(df):
        df.loc[3, "v_px"] = "12,5x"
    _edit(lab["calib"] / "points2d.csv", f)
    _bad(["calibrate", lab["calib"]], "points2d.csv", "row 5", "field 'v_px'", "not a number")


def test_duplicate_observation(lab):
    path = lab["trial"] / "points2d.csv"
    df = pd.read_csv(path)
    pd.concat([df, df.iloc[[7]]]).to_csv(path, index=False)
    _bad(["triangulate", lab["trial"]], "points2d.csv", f"row {len(df) + 2}", "duplicate", "row 9")
    assert not (lab["trial"] / "out" / "markers3d.csv").exists()


def test_camera_with_too_few_points(lab):
    path = lab["calib"] / "points2d.csv"
    df = pd.read_csv(path)
    df = df[~((df.camera == "cam3") & df.marker.isin(["P1", "P2", "P3"]))]
    df.to_csv(path, index=False)
    _bad(["calibrate", lab["calib"]], "points2d.csv", "cam3", "5 control points", "at least 6")


def test_coplanar_control_points(lab):
    def f(df):
        df["z_m"] = "0"
    _edit(lab["calib"] / "object.csv", f)
    _bad(["calibrate", lab["calib"]], "object.csv", "plane")


def test_marker_not_in_object_file(lab):
    def f(df):
        df.loc[df.marker == "P8", "marker"] = "P9"
    _edit(lab["calib"] / "points2d.csv", f)
    _bad(["calibrate", lab["calib"]], "points2d.csv", "field 'marker'", "'P9'", "object")


def test_empty_file(lab):
    (lab["trial"] / "points2d.csv").write_text("")
    _bad(["triangulate", lab["trial"]], "points2d.csv", "empty")
    (lab["trial"] / "points2d.csv").write_text("frame,camera,marker,u_px,v_px\n")
    _bad(["triangulate", lab["trial"]], "points2d.csv", "no data rows")


def test_trial_camera_not_in_calibration(lab):
    _ok(["calibrate", lab["calib"]])
    _ok(["triangulate", lab["trial"]])
    before = (lab["trial"] / "out" / "markers3d.csv").read_bytes()

    def f(df):
        df.loc[df.camera == "cam4", "camera"] = "cam5"
    _edit(lab["trial"] / "points2d.csv", f)
    _bad(["triangulate", lab["trial"]], "points2d.csv", "field 'camera'", "'cam5'", "calibration")
    # The earlier output is left as it was.
    assert (lab["trial"] / "out" / "markers3d.csv").read_bytes() == before


def test_missing_calibration_and_bad_toml(lab):
    _bad(["triangulate", lab["trial"]], "calibration.json", "not found")
    (lab["trial"] / "trial.toml").write_text("rate_hz = -5\n")
    _bad(["triangulate", lab["trial"]], "trial.toml", "field 'rate_hz'", "positive")
    (lab["trial"] / "trial.toml").write_text("rate_hz = = 5\n")
    _bad(["triangulate", lab["trial"]], "trial.toml", "TOML")


def test_inputs_never_modified(lab):
    files = [lab["calib"] / "points2d.csv", lab["calib"] / "object.csv", lab["trial"] / "points2d.csv"]
    before = [f.read_bytes() for f in files]
    _ok(["calibrate", lab["calib"]])
    _ok(["triangulate", lab["trial"]])
    assert [f.read_bytes() for f in files] == before


@pytest.mark.slow
def test_console_script_exit_status_without_traceback(lab):
    exe = Path(sys.executable).with_name("mocap")
    (lab["calib"] / "points2d.csv").write_text("frame,camera,marker,u_px\n0,cam1,P1,3\n")
    p = subprocess.run([str(exe), "calibrate", str(lab["calib"])], capture_output=True, text=True)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr and "field 'v_px'" in p.stderr


def test_frame_number_typo_is_refused_not_allocated(lab):
    path = lab["trial"] / "points2d.csv"
    df = pd.read_csv(path)
    df.loc[5, "frame"] = 99_999_999
    df.to_csv(path, index=False)
    _bad(["triangulate", lab["trial"]], "points2d.csv", "row 7", "field 'frame'", "jump")


def test_singular_dlt_in_calibration_is_refused(lab):
    _ok(["calibrate", lab["calib"]])
    cal_path = lab["calib"] / "calibration.json"
    cal = json.loads(cal_path.read_text())
    cal["cameras"][1]["dlt"] = [0.0] * 11
    cal_path.write_text(json.dumps(cal))
    _bad(["triangulate", lab["trial"]], "calibration.json", "cam2", "no camera")


@pytest.mark.slow
def test_nothing_reconstructed_warns(lab):
    _ok(["calibrate", lab["calib"]])
    path = lab["trial"] / "points2d.csv"
    df = pd.read_csv(path)
    df[df.camera == "cam1"].to_csv(path, index=False)          # one camera: nothing to triangulate
    from mocap.pipeline.runner import load_pipeline, run_trial

    res = run_trial(load_pipeline(Path(__file__).resolve().parents[1] / "pipelines" / "joint-inputs.toml"),
                    lab["trial"])
    # One line naming the only camera, before any stage has run (issue 13: it used to be
    # warnings about every marker and an error from a later stage).
    assert res.status == "failed" and res.bad_input and "only camera 'cam1'" in res.reason
    assert res.warnings == []
    r = runner.invoke(app, ["triangulate", str(lab["trial"])])
    assert r.exit_code == 2 and "only camera 'cam1'" in r.stderr
    assert not (lab["trial"] / "out" / "markers3d.csv").exists()
