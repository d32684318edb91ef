"""The pipeline runner and its steps on the synthetic session, against the truth."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import copy_trial_to, run_ok
from scipy.io import loadmat
from typer.testing import CliRunner

from mocap.cli import app
from mocap.core.errors import InputFileError
from mocap.pipeline.runner import load_pipeline, run_pipeline, run_trial

REPO = Path(__file__).resolve().parents[2]
JOINT_INPUTS = REPO / "pipelines" / "joint-inputs.toml"
KINEMATICS = REPO / "pipelines" / "kinematics.toml"
runner = CliRunner()


@pytest.fixture(scope="module")
def processed(calibrated_session, tmp_path_factory):
    """trial_01 of the session run through joint-inputs (in a copy)."""
    root = tmp_path_factory.mktemp("processed")
    trial = copy_trial_to(calibrated_session, root)
    shutil.copytree(calibrated_session / "truth", root / "truth")
    run_ok(JOINT_INPUTS, trial)
    return root


@pytest.fixture(scope="module")
def processed_off(calibrated_session, tmp_path_factory):
    """The same with the reconstruct stage off: what triangulation and the fill alone give
    (the session's occlusion windows stay gaps, filled or missing)."""
    root = tmp_path_factory.mktemp("processed_off")
    trial = copy_trial_to(calibrated_session, root)
    shutil.copytree(calibrated_session / "truth", root / "truth")
    text = JOINT_INPUTS.read_text()
    assert text.count("enabled = true") == 1
    (root / "off.toml").write_text(text.replace("enabled = true", "enabled = false"))
    run_ok(root / "off.toml", trial)
    return root


def _truth_markers(root):
    t = pd.read_csv(root / "truth" / "markers3d.csv")
    return t[t.marker != "tip"]


@pytest.mark.slow
def test_outputs_and_columns(processed):
    out = processed / "trial_01" / "out"
    for name in ("markers3d.csv", "kinematics.csv", "joints.csv", "joints.mat", "quality.json"):
        assert (out / name).is_file(), name
    k = pd.read_csv(out / "kinematics.csv")
    expected = ["frame", "time_s", "marker", "status", "x_filled_m", "y_filled_m", "z_filled_m", "x_m", "y_m", "z_m",
                "vx_m_s", "vy_m_s", "vz_m_s", "ax_m_s2", "ay_m_s2", "az_m_s2", "jx_m_s3", "jy_m_s3", "jz_m_s3"]
    assert list(k.columns[: len(expected)]) == expected
    assert set(k.status) <= {"measured", "filled", "missing", "reconstructed"}
    j = pd.read_csv(out / "joints.csv")
    for col in ("frame", "time_s", "phi1_rad", "phi2_rad", "s3_m", "phi1_rad_s", "phi1_rad_s2", "s3_m_s",
                "s3_m_s2", "tip_x_m", "tip_y_m", "tip_z_m", "rcm_miss_m", "status"):
        assert col in j.columns, col
    q = json.loads((out / "quality.json").read_text())
    assert len(q["rcm"]["trocar_m"]) == 3
    R = np.array(q["rcm"]["frame_rotation"])
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert q["lowpass"]["cutoff_hz"] == 5.0 and q["lowpass"]["order_per_pass"] == 4
    assert [p["stage"] for p in q["parameters"]] == [s for s, _ in load_pipeline(JOINT_INPUTS).stages]


@pytest.mark.slow
def test_occlusion_windows_are_reconstructed(processed):
    """In every window the other marker is still triangulated (and the hidden one may have
    one camera): the tool's pose places the hidden marker, status reconstructed."""
    k = pd.read_csv(processed / "trial_01" / "out" / "kinematics.csv")
    windows = pd.read_csv(processed / "truth" / "occlusions.csv", keep_default_na=False)
    assert len(windows) >= 2
    for w in windows.itertuples():
        st = k[(k.marker == w.marker) & k.frame.between(w.frame_first, w.frame_last)].status
        assert set(st) == {"reconstructed"}, (w, set(st))


@pytest.mark.slow
def test_status_matches_occlusion_windows(processed_off):
    processed = processed_off
    k = pd.read_csv(processed / "trial_01" / "out" / "kinematics.csv")
    windows = pd.read_csv(processed / "truth" / "occlusions.csv", keep_default_na=False)
    assert len(windows) >= 2
    for w in windows.itertuples():
        st = k[(k.marker == w.marker) & k.frame.between(w.frame_first, w.frame_last)].status
        # Short windows are filled, windows longer than max_gap_s (0.2 s) stay missing.
        assert set(st) == ({"filled"} if w.duration_s <= 0.2 else {"missing"}), (w, set(st))
    # Derivatives carry the status of their stencil.
    t1 = k[k.marker == windows.marker[0]].reset_index(drop=True)
    first = windows.frame_first[0]
    assert t1.v_status[first - 1] != "measured" and t1.status[first - 1] == "measured"
    assert t1.j_status[first - 2] != "measured" and t1.a_status[first - 2] == "measured"


@pytest.mark.slow
def test_reconstructed_kinematics_against_truth(processed):
    k = pd.read_csv(processed / "trial_01" / "out" / "kinematics.csv")
    m = k.merge(_truth_markers(processed), on=["frame", "marker"], suffixes=("", "_t"))
    pos = m[["x_m", "y_m", "z_m"]].to_numpy() - m[["x_m_t", "y_m_t", "z_m_t"]].to_numpy()
    rec = (m.status == "reconstructed").to_numpy()
    assert rec.sum() > 50
    assert np.sqrt(np.mean(np.sum(pos[rec] ** 2, axis=1))) < 4e-3          # as filled samples (below)
    z = np.abs(pos[rec]) / m.loc[rec, ["x_sd_m", "y_sd_m", "z_sd_m"]].to_numpy()
    assert 0.85 < np.mean(z <= 1.96) and z.max() < 5


@pytest.mark.slow
def test_kinematics_against_truth(processed_off):
    processed = processed_off
    k = pd.read_csv(processed / "trial_01" / "out" / "kinematics.csv")
    m = k.merge(_truth_markers(processed), on=["frame", "marker"], suffixes=("", "_t"))
    pos = m[["x_m", "y_m", "z_m"]].to_numpy() - m[["x_m_t", "y_m_t", "z_m_t"]].to_numpy()
    ok = m.status.isin(["measured", "filled"]).to_numpy()
    rms = np.sqrt(np.mean(np.sum(pos[ok] ** 2, axis=1)))
    assert rms < 2e-3                                          # the papers' ±2 mm
    filled = (m.status == "filled").to_numpy()
    assert np.sqrt(np.mean(np.sum(pos[filled] ** 2, axis=1))) < 4e-3
    vel = m[["vx_m_s", "vy_m_s", "vz_m_s"]].to_numpy() - m[["vx_m_s_t", "vy_m_s_t", "vz_m_s_t"]].to_numpy()
    okv = np.isfinite(vel).all(axis=1)
    truth_speed = np.sqrt(np.mean(np.sum(m[["vx_m_s_t", "vy_m_s_t", "vz_m_s_t"]].to_numpy()[okv] ** 2, axis=1)))
    assert np.sqrt(np.mean(np.sum(vel[okv] ** 2, axis=1))) < 0.15 * truth_speed


@pytest.mark.slow
def test_shaft_length_check(processed):
    q = json.loads((processed / "trial_01" / "out" / "quality.json").read_text())
    sh = q["shaft"]
    assert sh["raw"]["mean_m"] == pytest.approx(0.15, abs=1e-3)
    assert sh["filtered"]["sd_m"] < sh["raw"]["sd_m"] < 2e-3


@pytest.mark.slow
def test_rcm_against_truth(processed):
    q = json.loads((processed / "trial_01" / "out" / "quality.json").read_text())
    truth = json.loads((processed / "truth" / "trocar.json").read_text())
    assert np.linalg.norm(np.array(q["rcm"]["trocar_m"]) - truth["trocar_m"]) < 2e-3
    assert q["rcm"]["trocar_estimate"]["excursion_deg"] > 10
    j = pd.read_csv(processed / "trial_01" / "out" / "joints.csv")
    tj = pd.read_csv(processed / "truth" / "joints.csv")
    ok = (j.status != "missing").to_numpy()
    tip = j[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy()[ok] - tj[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy()[ok]
    assert np.sqrt(np.mean(np.sum(tip**2, axis=1))) < 3e-3
    # s3 does not depend on the frame orientation: compare directly.
    assert np.sqrt(np.mean((j.s3_m[ok] - tj.s3_m[ok]) ** 2)) < 2e-3
    assert np.nanmax(j.rcm_miss_m) < 0.01


@pytest.mark.slow
def test_rcm_joints_in_the_true_frame(copy_trial, calibrated_session):
    trial = copy_trial()
    truth = json.loads((calibrated_session / "truth" / "trocar.json").read_text())
    with open(trial / "trial.toml", "a") as fh:
        fh.write(f"\n# appended by the test\n")
    text = (trial / "trial.toml").read_text().replace('trocar_m = "estimate"', f"trocar_m = {truth['trocar_m']}")
    text = text.replace("[rcm]\n", f"[rcm]\nframe_rotation = {truth['frame_rotation']}\n")
    (trial / "trial.toml").write_text(text)
    res = run_trial(load_pipeline(JOINT_INPUTS), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["rcm"]["frame_source"] == "trial" and q["rcm"]["trocar_source"] == "given"
    j = pd.read_csv(trial / "out" / "joints.csv")
    tj = pd.read_csv(calibrated_session / "truth" / "joints.csv")
    ok = (j.status == "measured").to_numpy()
    for col, tol in (("phi1_rad", 0.01), ("phi2_rad", 0.01), ("s3_m", 2e-3), ("phi1_rad_s", 0.1), ("s3_m_s", 0.02)):
        err = np.sqrt(np.nanmean((j[col].to_numpy()[ok] - tj[col].to_numpy()[ok]) ** 2))
        assert err < tol, (col, err)


@pytest.mark.slow
def test_fdm_joint_rates_agree_with_velocity_inversion(calibrated_session, tmp_path):
    """§f.4: joint rates by finite differences of the IK equal those inverted from the tip
    velocity, on noise-free markers (the truth) run through the whole chain."""
    from mocap.conditioning import central_differences
    from mocap.robot import forward_kinematics, joint_rates_from_velocity

    truth = json.loads((calibrated_session / "truth" / "trocar.json").read_text())
    trial = tmp_path / "exact"
    trial.mkdir()
    _truth_markers(calibrated_session)[["frame", "time_s", "marker", "x_m", "y_m", "z_m"]].to_csv(
        trial / "markers3d.csv", index=False)
    (trial / "trial.toml").write_text(f"[rcm]\ntrocar_m = {truth['trocar_m']}\nframe_rotation = {truth['frame_rotation']}\n")
    assert run_trial(load_pipeline(JOINT_INPUTS), trial).status == "ok"
    j = pd.read_csv(trial / "out" / "joints.csv")
    R, C = np.array(truth["frame_rotation"]), np.array(truth["trocar_m"])
    tip, _ = forward_kinematics(j.phi1_rad, j.phi2_rad, j.s3_m, trocar_m=C, R_lab_rcm=R)
    V, _, _ = central_differences(tip, rate_hz=100.0)
    d1, d2, ds = joint_rates_from_velocity(tip - C, V, R_lab_rcm=R)
    ok = np.isfinite(d1) & np.isfinite(j.phi1_rad_s.to_numpy())
    assert ok.sum() > 1000
    for inv, col in ((d1, "phi1_rad_s"), (d2, "phi2_rad_s"), (ds, "s3_m_s")):
        fdm = j[col].to_numpy()[ok]
        # Two second-order routes through the same data: O((2 pi f dt)^2 / 6) apart, < 1 %.
        assert np.sqrt(np.mean((inv[ok] - fdm) ** 2)) < 0.01 * np.sqrt(np.mean(fdm**2)), col
    from scipy.signal import butter, filtfilt

    tj = pd.read_csv(calibrated_session / "truth" / "joints.csv")
    # And against the exact derivatives: the 5 Hz low-pass removes the 8-12 Hz tremor only,
    # so the rates equal the truth's rates through the same zero-phase filter (order 2 per
    # pass), and differ from the unfiltered truth by what that filter takes out.
    exact = tj.phi1_rad_s.to_numpy()
    filtered = filtfilt(*butter(2, 5.0 / 50.0), exact)
    rms = np.sqrt(np.mean(exact**2))
    assert np.sqrt(np.nanmean((j.phi1_rad_s - filtered) ** 2)) < 0.02 * rms
    err, removed = np.sqrt(np.nanmean((j.phi1_rad_s - exact) ** 2)), np.sqrt(np.mean((exact - filtered) ** 2))
    assert abs(err - removed) < 0.2 * removed


@pytest.mark.slow
def test_mat_export_for_simulink(processed_off):
    processed = processed_off                        # the long occlusion left as a gap
    mat = loadmat(processed / "trial_01" / "out" / "joints.mat", squeeze_me=False)
    j = pd.read_csv(processed / "trial_01" / "out" / "joints.csv")
    ok = j[["phi1_rad", "phi2_rad", "s3_m"]].notna().all(axis=1).to_numpy()
    assert 0 < (~ok).sum() < 0.1 * len(j)           # the long occlusion is left out, not NaN
    np.testing.assert_allclose(mat["time"][:, 0], j.time_s[ok], atol=1e-12)
    np.testing.assert_allclose(mat["phi1_rad"][:, 1], j.phi1_rad[ok], atol=1e-9)
    vals = mat["joints"]["signals"][0, 0]["values"][0, 0]
    np.testing.assert_allclose(vals, j.loc[ok, ["phi1_rad", "phi2_rad", "s3_m"]], atol=1e-9)
    assert np.isfinite(vals).all()
    d = mat["s3_m_s2"]
    np.testing.assert_allclose(d[:, 1], j.s3_m_s2[ok & j.s3_m_s2.notna().to_numpy()], atol=1e-9)
    assert [str(u[0]) for u in mat["joints_units"][0]] == ["rad", "rad", "m"]
    assert mat["trocar_m"].size == 3 and mat["frame_rotation"].shape == (3, 3)


@pytest.mark.slow
def test_trial_toml_overrides_are_recorded(copy_trial):
    trial = copy_trial()
    text = (trial / "trial.toml").read_text().replace("cutoff_hz = 5.0", "cutoff_hz = 6.5")
    (trial / "trial.toml").write_text(text)
    assert run_trial(load_pipeline(JOINT_INPUTS), trial).status == "ok"
    q = json.loads((trial / "out" / "quality.json").read_text())
    lp = next(p for p in q["parameters"] if p["stage"] == "lowpass")
    assert lp["parameters"]["cutoff_hz"] == 6.5 and lp["sources"]["cutoff_hz"] == "trial.toml"
    assert q["lowpass"]["cutoff_hz"] == 6.5


@pytest.mark.slow
def test_automatic_cutoff(copy_trial, tmp_path):
    trial = copy_trial()
    text = JOINT_INPUTS.read_text().replace("cutoff_hz = 5.0", 'cutoff_hz = "auto"')
    # on the triangulated samples alone: reconstructed ones are noisier than the white noise
    # this bound assumes (with them the residual analysis chose 2.95 Hz)
    (tmp_path / "auto.toml").write_text(text.replace("enabled = true", "enabled = false"))
    (trial / "trial.toml").write_text((trial / "trial.toml").read_text().replace("[lowpass]\ncutoff_hz = 5.0\n", "[lowpass]\n"))
    res = run_trial(load_pipeline(tmp_path / "auto.toml"), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    # The voluntary motion is below ~3 Hz and the noise is white: a sensible cut-off lies between.
    assert 3.0 < q["lowpass"]["automatic"]["cutoff_hz"] < 15.0


@pytest.mark.slow
def test_up_to_date_and_force(copy_trial):
    trial = copy_trial()
    spec = load_pipeline(JOINT_INPUTS)
    assert run_trial(spec, trial).status == "ok"
    assert run_trial(spec, trial).status == "up-to-date"
    assert run_trial(spec, trial, force=True).status == "ok"
    toml = (trial / "trial.toml").read_text()
    # trial.toml counts by what it says: a comment changes no output, a setting does
    (trial / "trial.toml").write_text(toml + "\n# edited\n")
    assert run_trial(spec, trial).status == "up-to-date"
    assert "max_gap_s = 0.2" in toml
    (trial / "trial.toml").write_text(toml.replace("max_gap_s = 0.2", "max_gap_s = 0.15", 1))
    assert run_trial(spec, trial).status == "ok"


def test_session_toml_is_an_input_of_the_fingerprint(copy_trial, tmp_path):
    """Editing, removing or adding the session.toml a trial inherits makes it stale."""
    trial = copy_trial()
    session = trial.parent / "session.toml"
    assert session.is_file()
    pipeline = tmp_path / "triangulate.toml"
    pipeline.write_text('name = "triangulate"\n[[stages]]\nstage = "triangulate"\n')
    spec = load_pipeline(pipeline)
    assert run_trial(spec, trial).status == "ok"
    assert run_trial(spec, trial).status == "up-to-date"
    text = session.read_text()
    session.write_text(text + "\n# the robot was moved\n")
    assert run_trial(spec, trial).status == "ok"
    session.unlink()
    assert run_trial(spec, trial).status == "ok"
    assert run_trial(spec, trial).status == "up-to-date"
    session.write_text(text)
    assert run_trial(spec, trial).status == "ok"


@pytest.mark.slow
def test_batch_isolates_failures(copy_trial):
    good1 = copy_trial("trial_01")
    good2 = copy_trial("trial_02")
    bad = good1.parent / "trial_bad"
    shutil.copytree(good1, bad)
    (bad / "points2d.csv").write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,abc,3\n")
    r = runner.invoke(app, ["run", str(JOINT_INPUTS), str(good1), str(bad), str(good2), "--jobs", "2"])
    assert r.exit_code == 1, r.stdout + r.stderr
    assert "trial_bad" in r.stderr and "not a number" in r.stderr
    for t in (good1, good2):
        assert (t / "out" / "kinematics.csv").is_file()
    assert not (bad / "out" / "kinematics.csv").exists()
    assert "failed" in r.stdout and r.stdout.count(" ok ") + r.stdout.count(" ok\n") >= 2


@pytest.mark.slow
def test_single_bad_trial_exits_2(copy_trial):
    trial = copy_trial()
    (trial / "trial.toml").write_text("[tool]\nmarkers = ['T1', 'X9']\n")
    r = runner.invoke(app, ["run", str(JOINT_INPUTS), str(trial)])
    assert r.exit_code == 2
    assert "trial.toml" in r.stderr and "tool.markers" in r.stderr and "X9" in r.stderr


@pytest.mark.slow
def test_start_from_3d_data(calibrated_session, tmp_path):
    """A trial holding markers3d.csv from another system: no calibration needed."""
    t = _truth_markers(calibrated_session)
    rng = np.random.default_rng(0)
    trial = tmp_path / "external"
    trial.mkdir()
    df = t[["frame", "time_s", "marker", "x_m", "y_m", "z_m"]].copy()
    df[["x_m", "y_m", "z_m"]] += rng.normal(0, 5e-4, (len(df), 3))
    df.loc[(df.marker == "T1") & df.frame.between(300, 310), ["x_m", "y_m", "z_m"]] = np.nan
    df.to_csv(trial / "markers3d.csv", index=False)
    before = (trial / "markers3d.csv").read_bytes()
    (trial / "trial.toml").write_text("rate_hz = 100\n[tool]\nmarkers = ['T1', 'T2']\ntip_offset_m = 0.25\n")
    res = run_pipeline(load_pipeline(JOINT_INPUTS), [trial])[0]
    assert res.status == "ok", res.reason
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    assert set(k[(k.marker == "T1") & k.frame.between(300, 310)].status) == {"filled"}
    assert (trial / "out" / "joints.csv").is_file()
    assert (trial / "markers3d.csv").read_bytes() == before


@pytest.mark.slow
def test_kinematics_pipeline_needs_3d_data(copy_trial):
    trial = copy_trial()
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "failed" and "3D" in res.reason and "mocap triangulate" in res.reason
    runner.invoke(app, ["triangulate", str(trial)])
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["input"]["source"].endswith("out/markers3d.csv") and "rcm" not in q


def test_pipeline_file_errors(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text('[[stages]]\nstage = "lowpas"\n')
    with pytest.raises(InputFileError, match=r"stages\[0\]\.stage.*did you mean 'lowpass'"):
        load_pipeline(bad)
    bad.write_text('[[stages]]\nstage = "lowpass"\ncutof_hz = 5\n')
    with pytest.raises(InputFileError, match=r"stages\[0\]\.cutof_hz.*did you mean 'cutoff_hz'"):
        load_pipeline(bad)
    r = runner.invoke(app, ["run", str(bad), str(tmp_path)])
    assert r.exit_code == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr


@pytest.mark.slow
def test_cutoff_above_nyquist_is_a_clear_error(copy_trial):
    trial = copy_trial()
    (trial / "trial.toml").write_text((trial / "trial.toml").read_text().replace("cutoff_hz = 5.0", "cutoff_hz = 60.0"))
    res = run_trial(load_pipeline(JOINT_INPUTS), trial)
    assert res.status == "failed" and res.bad_input
    assert "Nyquist" in res.reason or "50" in res.reason


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_default_fill_no_worse_than_linear_on_synthetic_sessions(seed):
    """The default gap filler beats linear interpolation on triangulated synthetic data."""
    import warnings

    from mocap.camera.calibration import calibrate_cameras
    from mocap.conditioning import FILLED, fill_gaps_lagrange, fill_gaps_linear
    from mocap.synth.lab import make_session
    from mocap.camera.triangulate import triangulate_dlt

    s = make_session(seed=seed, duration_s=40.0, n_short_windows=15)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cal = calibrate_cameras(s.object_points_m, s.calib_uv_px, camera_names=[f"c{i}" for i in range(4)],
                                marker_names=list(s.object_names), leave_one_out=False)
    trial = s.trials[0]
    X = triangulate_dlt(cal.cameras.dlt, trial.uv_px).points_m
    truth = trial.tool.positions_m[:, :2]
    f, st = fill_gaps_lagrange(X, rate_hz=100.0)
    fl, stl = fill_gaps_linear(X, rate_hz=100.0)
    assert (st == FILLED).sum() > 50 and np.array_equal(st, stl)
    err = np.sqrt(np.mean(np.sum((f - truth)[st == FILLED] ** 2, axis=-1)))
    err_lin = np.sqrt(np.mean(np.sum((fl - truth)[st == FILLED] ** 2, axis=-1)))
    assert err <= err_lin


@pytest.mark.slow
def test_start_from_c3d(calibrated_session, tmp_path):
    """A trial holding markers3d.c3d (e.g. from Vicon/Qualisys): units, labels and rate from the file."""
    from mocap.io.c3d import write_c3d
    from mocap.io.markers3d import Markers3D

    t = _truth_markers(calibrated_session)
    names = ("T1", "T2")
    pts = np.stack([t[t.marker == n].sort_values("frame")[["x_m", "y_m", "z_m"]].to_numpy() for n in names], axis=1)
    pts[200:208, 0] = np.nan
    T = len(pts)
    m = Markers3D(np.arange(T), np.arange(T) / 100.0, names, pts, np.full((T, 2), np.nan), np.full((T, 2), -1))
    trial = tmp_path / "c3d_trial"
    trial.mkdir()
    write_c3d(trial / "markers3d.c3d", m, rate_hz=100.0, units="mm")
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "ok", res.reason
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    assert list(k.marker[:2]) == ["T1", "T2"]
    assert set(k[(k.marker == "T1") & k.frame.between(200, 207)].status) == {"filled"}
    x = k[k.marker == "T2"].sort_values("frame")[["x_filled_m", "y_filled_m", "z_filled_m"]].to_numpy()
    np.testing.assert_allclose(x, pts[:, 1], atol=1e-5)          # metres, from a file in mm
    (trial / "trial.toml").write_text("rate_hz = 50\n")            # disagrees with the file's 100 Hz
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "failed" and "POINT:RATE" in res.reason and "100" in res.reason


@pytest.mark.slow
def test_trajectory_exports_and_metrics(processed):
    """kinematics.c3d read back by ezc3d itself; TRC and MOT parse back; metrics.json."""
    import ezc3d

    from mocap.io.opensim import read_mot, read_trc

    out = processed / "trial_01" / "out"
    k = pd.read_csv(out / "kinematics.csv")
    c = ezc3d.c3d(str(out / "kinematics.c3d"))
    labels = [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    assert labels == ["T1", "T2"] and c["parameters"]["POINT"]["UNITS"]["value"][0].strip() == "mm"
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == pytest.approx(100.0)
    pts = c["data"]["points"]                            # (4, M, T), mm
    res = c["data"]["meta_points"]["residuals"][0]       # (M, T)
    for j, name in enumerate(labels):
        km = k[k.marker == name].sort_values("frame")
        st = km.status.to_numpy()
        xyz = km[["x_m", "y_m", "z_m"]].to_numpy() * 1e3
        ok = st != "missing"
        np.testing.assert_allclose(pts[:3, j, ok].T, xyz[ok], atol=1e-3)
        # ezc3d 1.7 reads the residual byte and the camera byte swapped: only validity here;
        # the residual and camera words are checked with the c3d package in tests/io/test_clients.py
        assert np.all(res[j, st == "missing"] < 0) and np.all(res[j, ok] >= 0)
    trc = read_trc(out / "kinematics.trc")
    t1 = k[k.marker == "T1"].sort_values("frame")[["x_m", "y_m", "z_m"]].to_numpy()
    np.testing.assert_allclose(trc.markers3d.points_m[:, 0], t1, atol=1e-6, equal_nan=True)
    mot = read_mot(out / "joints.mot").data
    j = pd.read_csv(out / "joints.csv")
    complete = j[["time_s"] + [c for c in mot.columns if c != "time_s"]].dropna()   # rows with a NaN are left out
    np.testing.assert_allclose(mot.time_s, complete.time_s, atol=1e-12)
    np.testing.assert_allclose(mot.phi1_rad, complete.phi1_rad, atol=1e-9)
    met = json.loads((out / "metrics.json").read_text())
    truth = pd.read_csv(processed / "truth" / "joints.csv")
    tip = truth[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy()
    true_path = np.sum(np.linalg.norm(np.diff(tip, axis=0), axis=1))
    # The filter removes the tremor's path, but the residual noise of the tip (extrapolated
    # 0.25 m beyond the distal marker) adds some: measured +16 % at 0.5 px noise.
    assert 0.9 * true_path < met["path_length_m"] < 1.3 * true_path
    assert met["peak_speed_m_s"] == pytest.approx(0.6, abs=0.1)
    assert met["signal"] == "tip (RCM stage)" and np.isfinite(met["sparc"])


@pytest.mark.slow
def test_dynamics_stage_outputs(processed_off):
    out = processed_off / "trial_01" / "out"                # the long occlusion left as a gap
    t = pd.read_csv(out / "torques.csv")
    m = pd.read_csv(out / "motors.csv")
    assert list(t.columns[:8]) == ["frame", "time_s", "tau_phi1_nm", "tau_phi2_nm", "f_s3_n", "tau_phi1_gravity_nm",
                                   "tau_phi2_gravity_nm", "f_s3_gravity_n"]
    for j, err in (("phi1", "rad"), ("phi2", "rad"), ("s3", "m")):
        for c in ("voltage_v", "current_a", "torque_nm", "speed_rad_s", f"error_{err}"):
            assert f"{j}_{c}" in m.columns
    q = json.loads((out / "quality.json").read_text())
    R = np.array(q["rcm"]["frame_rotation"])
    np.testing.assert_allclose(q["dynamics"]["gravity_m_s2"], R.T @ [0, 0, -9.81], atol=1e-12)
    # Frames bridged across the long occlusion are marked; the rest are the trial's own.
    assert 0 < t.bridged.sum() < 0.1 * len(t)
    # Good tracking: the drives follow phi1 to well under a degree.
    assert np.abs(m.phi1_error_rad).max() < np.radians(1.0)
    assert q["rcm"]["workspace"]["limits"]["phi2_rad"]["within_limits"] is True
    # every row carries its frame's status from joints.csv (the bridged gap stays "missing")
    j = pd.read_csv(out / "joints.csv").set_index("frame")
    for table in (t, m):
        np.testing.assert_array_equal(table.status.to_numpy(), j.loc[table.frame, "status"].to_numpy())
    assert (t.status[t.bridged == 1] == "missing").any() and (t.status == "filled").any()
    assert q["dynamics"]["method"] == "servo" and q["dynamics"]["solver"]["servo_rate_hz"] == 1000.0


@pytest.mark.slow
def test_dynamics_command_and_bad_robot_file(processed, tmp_path):
    import shutil

    trial = tmp_path / "trial"
    shutil.copytree(processed / "trial_01", trial)
    r = runner.invoke(app, ["dynamics", str(trial), "--no-simulate"])
    assert r.exit_code == 0, r.stderr
    assert "tau" not in r.stdout and "phi1: peak" in r.stdout
    summary = json.loads((trial / "out" / "dynamics.json").read_text())
    assert summary["torques"]["phi1"]["peak_nm"] > 0
    robot = (REPO / "mocap" / "data" / "rcm_robot.toml").read_text().replace("mass_kg = 2.0", "mass_kg = -2.0", 1)
    (trial / "robot.toml").write_text(robot)
    r = runner.invoke(app, ["dynamics", str(trial), "--robot", "robot.toml"])
    assert r.exit_code == 2
    assert "robot.toml" in r.stderr and "mass_kg" in r.stderr and "Traceback" not in r.stderr


def _edit_toml(trial, old, new):
    text = (trial / "trial.toml").read_text()
    assert old in text
    (trial / "trial.toml").write_text(text.replace(old, new))


@pytest.mark.slow
def test_trocar_given_outside_the_volume_is_refused(copy_trial, calibrated_session):
    trial = copy_trial()
    _edit_toml(trial, 'trocar_m = "estimate"', "trocar_m = [500.0, 500.0, 778.0]")   # millimetres by mistake
    res = run_trial(load_pipeline(JOINT_INPUTS), trial)
    assert res.status == "failed" and res.bad_input
    assert "rcm.trocar_m" in res.reason and "shaft lines" in res.reason
    truth = json.loads((calibrated_session / "truth" / "trocar.json").read_text())
    _edit_toml(trial, "trocar_m = [500.0, 500.0, 778.0]", f"trocar_m = {truth['trocar_m']}")
    assert run_trial(load_pipeline(JOINT_INPUTS), trial).status == "ok"


@pytest.mark.slow
def test_tool_that_barely_moves_warns(calibrated_session, tmp_path):
    """Markers of a tool held still (±1°): the trocar cannot be placed along the shaft."""
    rng = np.random.default_rng(3)
    T = 600
    C = np.array([0.5, 0.5, 0.8])
    tilt = np.radians(1.0) * np.sin(np.linspace(0, 6 * np.pi, T))
    u = np.stack([np.sin(tilt), 0 * tilt, -np.cos(tilt)], axis=1)
    s3 = 0.12
    T2 = C + (s3 - 0.25) * u
    T1 = T2 - 0.15 * u
    rows = []
    for f in range(T):
        for name, p in (("T1", T1[f]), ("T2", T2[f])):
            rows.append((f, f / 100, name, *(p + rng.normal(0, 3e-4, 3))))
    trial = tmp_path / "still"
    trial.mkdir()
    pd.DataFrame(rows, columns=["frame", "time_s", "marker", "x_m", "y_m", "z_m"]).to_csv(trial / "markers3d.csv",
                                                                                        index=False)
    res = run_trial(load_pipeline(JOINT_INPUTS), trial)
    assert res.status == "ok", res.reason
    assert any("excursion" in w for w in res.warnings), res.warnings


@pytest.mark.slow
def test_singular_pose_is_flagged(calibrated_session, tmp_path):
    """Tip at the trocar (s3 <= 0) in part of the trial: flagged per frame and warned about."""
    t = _truth_markers(calibrated_session)
    truth = json.loads((calibrated_session / "truth" / "trocar.json").read_text())
    trial = tmp_path / "singular"
    trial.mkdir()
    t[["frame", "time_s", "marker", "x_m", "y_m", "z_m"]].to_csv(trial / "markers3d.csv", index=False)
    # A tip offset shorter than the insertion puts the modelled tip outside the patient.
    (trial / "trial.toml").write_text(f"[tool]\ntip_offset_m = 0.02\n[rcm]\ntrocar_m = {truth['trocar_m']}\n")
    # The robot cannot follow it (s3 below its limit): the dynamics stage refuses, clearly.
    res = run_trial(load_pipeline(JOINT_INPUTS), trial)
    assert res.status == "failed" and "s3" in res.reason and "limit" in res.reason
    text = JOINT_INPUTS.read_text()
    (tmp_path / "no-dynamics.toml").write_text(text[: text.index('[[stages]]\nstage = "dynamics"')])
    res = run_trial(load_pipeline(tmp_path / "no-dynamics.toml"), trial)
    assert res.status == "ok", res.reason
    j = pd.read_csv(trial / "out" / "joints.csv")
    assert (j.near_singular == 1).all() and (j.s3_m < 0).all()
    assert any("singular" in w for w in res.warnings)


@pytest.mark.slow
def test_markers3d_rate_is_taken_from_the_file_or_checked(calibrated_session, tmp_path):
    t = _truth_markers(calibrated_session)
    trial = tmp_path / "rate"
    trial.mkdir()
    df = t[["frame", "time_s", "marker", "x_m", "y_m", "z_m"]].copy()
    df["time_s"] = df.frame / 200.0                       # the same samples, said to be 200 Hz
    df.to_csv(trial / "markers3d.csv", index=False)
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    assert q["rate_hz"] == pytest.approx(200.0)
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    v100 = pd.read_csv(calibrated_session / "truth" / "markers3d.csv")
    # Velocities at 200 Hz are twice those of the same samples at 100 Hz.
    a = k[(k.marker == "T1") & (k.status == "measured")].set_index("frame").vx_m_s.dropna()
    b = v100[v100.marker == "T1"].set_index("frame").vx_m_s.loc[a.index]
    assert np.corrcoef(a, b)[0, 1] > 0.9 and 1.6 < np.std(a) / np.std(b) < 2.4
    (trial / "trial.toml").write_text("rate_hz = 100\n")
    res = run_trial(load_pipeline(KINEMATICS), trial, force=True)
    assert res.status == "failed" and "time_s" in res.reason and "200" in res.reason


@pytest.mark.slow
def test_stage_errors_name_the_trial_and_stage(copy_trial, tmp_path):
    from helpers import CONDITIONING_STAGES, pipeline_toml

    trial = copy_trial()
    # the sar stage's own refusal (no stick given): only the run can tell
    (tmp_path / "p.toml").write_text(pipeline_toml("p", *CONDITIONING_STAGES, "rcm", "sar"))
    res = run_trial(load_pipeline(tmp_path / "p.toml"), trial)
    assert res.status == "failed" and str(trial) in res.reason and "'sar'" in res.reason
    assert "length_m" in res.reason


def test_a_value_no_stage_takes_is_refused_on_loading(tmp_path):
    text = JOINT_INPUTS.read_text().replace('weighting = "depth"', 'weighting = "sideways"')
    (tmp_path / "p.toml").write_text(text)
    with pytest.raises(InputFileError, match=r"p\.toml, field 'stages\[0\]\.weighting': expected \"depth\" or \"none\""):
        load_pipeline(tmp_path / "p.toml")


@pytest.mark.slow
def test_cli_run_option_and_file_errors(copy_trial, tmp_path):
    trial = copy_trial()
    r = runner.invoke(app, ["run", str(KINEMATICS), str(trial), "--jobs", "0"])
    assert r.exit_code == 2 and "--jobs" in r.stderr
    r = runner.invoke(app, ["run", str(KINEMATICS), str(trial), "--table", str(tmp_path / "nope" / "t.csv")])
    assert r.exit_code == 2 and "--table" in r.stderr and not (tmp_path / "nope").exists()
    (tmp_path / "latin1.toml").write_bytes("# caf\xe9\n[[stages]]\nstage = 'fill'\n".encode("latin-1"))
    r = runner.invoke(app, ["run", str(tmp_path / "latin1.toml"), str(trial)])
    assert r.exit_code == 2 and "UTF-8" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_dynamics_command_bad_inputs(processed, tmp_path):
    import shutil

    trial = tmp_path / "t"
    shutil.copytree(processed / "trial_01", trial)
    j = pd.read_csv(trial / "out" / "joints.csv")
    j2 = j.copy().astype({"phi1_rad": object})
    j2.loc[10, "phi1_rad"] = "abc"
    j2.to_csv(trial / "out" / "joints.csv", index=False)
    r = runner.invoke(app, ["dynamics", str(trial), "--no-simulate"])
    assert r.exit_code == 2 and "joints.csv" in r.stderr and "row 12" in r.stderr and "phi1_rad" in r.stderr
    j.iloc[::-1].to_csv(trial / "out" / "joints.csv", index=False)
    r = runner.invoke(app, ["dynamics", str(trial), "--no-simulate"])
    assert r.exit_code == 2 and "increase" in r.stderr and "Traceback" not in r.stderr
    j.to_csv(trial / "out" / "joints.csv", index=False)
    (trial / "out" / "quality.json").write_text("{")
    r = runner.invoke(app, ["dynamics", str(trial), "--no-simulate"])
    assert r.exit_code == 2 and "quality.json" in r.stderr
    r = runner.invoke(app, ["dynamics", str(trial), "--method", "FOO"])
    assert r.exit_code == 2 and "--method" in r.stderr


@pytest.mark.slow
def test_robot_file_edit_triggers_a_rerun(copy_trial):
    trial = copy_trial()
    shutil.copy(REPO / "mocap" / "data" / "rcm_robot.toml", trial / "robot.toml")
    (trial / "trial.toml").write_text((trial / "trial.toml").read_text() + '\n[dynamics]\nrobot = "robot.toml"\n'
                                      'simulate = false\n')
    spec = load_pipeline(JOINT_INPUTS)
    assert run_trial(spec, trial).status == "ok"
    assert run_trial(spec, trial).status == "up-to-date"
    import os
    import time as _t

    text = (trial / "robot.toml").read_text().replace("mass_kg = 2.0", "mass_kg = 2.5", 1)
    _t.sleep(0.01)
    (trial / "robot.toml").write_text(text)
    os.utime(trial / "robot.toml")
    assert run_trial(spec, trial).status == "ok"


@pytest.mark.slow
def test_failed_run_leaves_the_previous_outputs_as_they_were(copy_trial):
    trial = copy_trial()
    spec = load_pipeline(JOINT_INPUTS)
    assert run_trial(spec, trial).status == "ok"
    out = trial / "out"
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert len(before) > 10
    text = (trial / "trial.toml").read_text().replace('markers = ["T1", "T2"]', 'markers = ["T1", "T9"]')
    (trial / "trial.toml").write_text(text)
    res = run_trial(spec, trial)
    assert res.status == "failed" and "T9" in res.reason
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before                       # no half-new set of outputs, no staging left over
    assert not any(p.name.startswith(".staging") for p in out.iterdir())


def test_shipped_pipelines_load_and_extend_each_other():
    ji = [s for s, _ in load_pipeline(JOINT_INPUTS).stages]
    sf = [s for s, _ in load_pipeline(REPO / "pipelines" / "sar-forces.toml").stages]
    kin = [s for s, _ in load_pipeline(KINEMATICS).stages]
    assert [s for s in sf if s != "sar"] == ji and "sar" in sf    # joint-inputs plus the SAR
    assert kin[:3] == ["fill", "lowpass", "derivatives"] and "rcm" not in kin
