"""`mocap calibrate CALIB_DIR --wand TRIAL_DIR`: files, summary, bad inputs, either camera model downstream."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mocap.cli import app
from mocap.synth import make_session, write_session

pytest.importorskip("cv2")
runner = CliRunner()


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("wand") / "session"
    write_session(make_session(seed=5, duration_s=8.0, n_short_windows=1, n_long_windows=1,
                               distortion_k1=-0.1), root)
    return root


def _run(args):
    return runner.invoke(app, [str(a) for a in args])


def _bad(args, *fragments):
    r = _run(args)
    assert r.exit_code == 2, r.stdout + r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["dlt", "brown"])
def test_wand_calibration_file_summary_and_triangulation(session_dir, tmp_path, model):
    calib, trial = session_dir / "calib", session_dir / "trial_01"
    out = tmp_path / "calibration.json"
    loo = model == "dlt"                     # the leave-one-out refits cost time: check them once
    r = _run(["calibrate", calib, "--wand", trial, "--model", model, "--wand-frames", "150", "-o", out]
             + ([] if loo else ["--no-loo"]))
    assert r.exit_code == 0, r.stdout + r.stderr
    assert "before -> after" in r.stdout and "length SD" in r.stdout and ("leave-one-out" in r.stdout) == loo
    data = json.loads(out.read_text())
    assert data["model"] == model and data["method"] == "wand bundle adjustment"
    assert {c["model"] for c in data["cameras"]} == {model}
    if model == "brown":
        assert set(data["cameras"][0]["distortion"]) == {"k1", "k2", "p1", "p2", "k3"}
        assert np.array(data["cameras"][0]["K"]).shape == (3, 3)
    w = data["wand"]["trials"][0]
    assert w["distance_estimated"] and w["distance_m"] == pytest.approx(0.15, rel=0.01)
    if loo:
        assert data["leave_one_out_rms_m"] > 0 and data["cube_only"]["leave_one_out_rms_m"] > 0
    else:
        assert data["leave_one_out_rms_m"] is None
    # Downstream stages read either model: triangulate the trial against this calibration.
    toml = trial / "trial.toml"
    text = toml.read_text()
    try:
        toml.write_text(text.replace('calibration = "../calib/calibration.json"', f'calibration = "{out}"'))
        t = _run(["triangulate", trial])
        assert t.exit_code == 0, t.stdout + t.stderr
        m3 = pd.read_csv(trial / "out" / "markers3d.csv")
        assert m3["x_m"].notna().mean() > 0.9
        if model == "brown":
            # a Brown calibration exports coefficients of the undistorted cameras plus a camera profile,
            # which states the image size: refused without it, before any work
            _bad(["calibrate", calib, "--wand", trial, "--model", "brown", "--wand-frames", "60", "--no-loo",
                  "-o", tmp_path / "b.json", "--dltdv-out", tmp_path / "c.csv"], "--image-size", "camera profile")
            assert not (tmp_path / "b.json").exists()
            # the round trip mocap -> coefficients + profile -> mocap gives the same 3D (issue 25 item 2)
            r = _run(["calibrate", calib, "--wand", trial, "--model", "brown", "--wand-frames", "60", "--no-loo",
                      "-o", tmp_path / "b.json", "--dltdv-out", tmp_path / "c.csv", "--image-size", "1280,1024"])
            assert r.exit_code == 0, r.stdout + r.stderr
            assert "c_profile.txt" in r.stdout
            assert all(len(ln.split()) == 12 for ln in (tmp_path / "c_profile.txt").read_text().splitlines())
            toml.write_text(text.replace('calibration = "../calib/calibration.json"', f'calibration = "{tmp_path / "b.json"}"'))
            assert _run(["triangulate", trial]).exit_code == 0
            direct = pd.read_csv(trial / "out" / "markers3d.csv")
            toml.write_text(text.replace('calibration = "../calib/calibration.json"',
                                         f'calibration = "{tmp_path / "c.csv"}"')
                            + f'\n[dltdv]\ncamera_profile = "{tmp_path / "c_profile.txt"}"\n')
            t = _run(["triangulate", trial])
            assert t.exit_code == 0, t.stdout + t.stderr
            back = pd.read_csv(trial / "out" / "markers3d.csv")
            cols = ["x_m", "y_m", "z_m"]
            assert np.nanmax(np.abs(back[cols].to_numpy() - direct[cols].to_numpy())) < 1e-6
    finally:
        toml.write_text(text)


def test_brown_without_a_wand_is_refused(session_dir):
    _bad(["calibrate", session_dir / "calib", "--model", "brown"], "--wand")


def test_unknown_model_is_refused(session_dir):
    _bad(["calibrate", session_dir / "calib", "--wand", session_dir / "trial_01", "--model", "fisheye"], "--model")


def _copy_trial(session_dir, tmp_path, edit_points=None, toml_extra=""):
    trial = tmp_path / "trial_w"
    trial.mkdir()
    df = pd.read_csv(session_dir / "trial_01" / "points2d.csv")
    if edit_points is not None:
        df = edit_points(df)
    df.to_csv(trial / "points2d.csv", index=False)
    text = (session_dir / "trial_01" / "trial.toml").read_text()
    (trial / "trial.toml").write_text(text.replace("tip_offset_m = 0.25", "tip_offset_m = 0.25\n" + toml_extra))
    return trial


def test_wand_camera_not_in_the_calibration_names_the_trial(session_dir, tmp_path):
    trial = _copy_trial(session_dir, tmp_path, lambda df: df.replace({"camera": {"cam3": "cam9"}}))
    _bad(["calibrate", session_dir / "calib", "--wand", trial, "-o", tmp_path / "c.json"],
         "trial_w", "'cam9'", "not in the calibration")


def test_too_few_wand_frames_names_the_trial(session_dir, tmp_path):
    trial = _copy_trial(session_dir, tmp_path, lambda df: df[(df["frame"] < 20) | (df["camera"] == "cam1")])
    _bad(["calibrate", session_dir / "calib", "--wand", trial, "-o", tmp_path / "c.json"],
         "trial_w", "frames where two or more cameras see both tool markers")


def test_disagreeing_marker_spacing_names_the_trial(session_dir, tmp_path):
    trial = _copy_trial(session_dir, tmp_path, toml_extra="marker_spacing_m = 0.17")
    _bad(["calibrate", session_dir / "calib", "--wand", trial, "-o", tmp_path / "c.json"],
         "trial_w", "marker distance 0.17 m disagrees")


def test_missing_tool_marker_names_the_trial(session_dir, tmp_path):
    trial = _copy_trial(session_dir, tmp_path, lambda df: df[df["marker"] != "T2"])
    _bad(["calibrate", session_dir / "calib", "--wand", trial, "-o", tmp_path / "c.json"],
         "trial_w", "two tool markers")


@pytest.mark.slow
def test_strong_distortion_keeps_the_cube_only_dlt_with_a_warning(tmp_path):
    root = tmp_path / "strong"
    write_session(make_session(seed=5, duration_s=8.0, n_short_windows=1, n_long_windows=1, distortion_k1=0.5),
                  root)
    calib, trial = root / "calib", root / "trial_01"
    assert _run(["calibrate", calib, "--no-loo", "-o", tmp_path / "cube.json"]).exit_code == 0
    r = _run(["calibrate", calib, "--wand", trial, "--wand-frames", "150", "--no-loo", "-o", tmp_path / "w.json"])
    assert r.exit_code == 0, r.stdout + r.stderr
    warned = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:") and "cube-only DLT" in ln]
    assert len(warned) == 1 and "--model brown" in warned[0]
    assert "rejected" in r.stdout
    cube, wand = (json.loads((tmp_path / f).read_text()) for f in ("cube.json", "w.json"))
    assert wand["method"].startswith("cube-only DLT") and wand["wand"]["rejected"]
    assert wand["wand"]["cube_check"]["p_value"] < 1e-3
    np.testing.assert_array_equal([c["dlt"] for c in wand["cameras"]], [c["dlt"] for c in cube["cameras"]])
    # The Brown model fits the same data: no warning, the refinement is kept.
    r = _run(["calibrate", calib, "--wand", trial, "--model", "brown", "--wand-frames", "150", "--no-loo",
              "-o", tmp_path / "b.json"])
    assert r.exit_code == 0 and "cube-only DLT" not in r.stderr, r.stderr
    assert json.loads((tmp_path / "b.json").read_text())["wand"]["rejected"] is None


def test_several_digitised_cube_frames_are_averaged_and_counted(tmp_path):
    from mocap.pipeline.steps_camera import _calibration_inputs

    root = tmp_path / "s"
    r = _run(["synth", root, "--seed", "3", "--duration", "1", "--calib-frames", "4"])
    assert r.exit_code == 0, r.stdout + r.stderr
    pts = pd.read_csv(root / "calib" / "points2d.csv")
    assert sorted(pts["frame"].unique()) == [0, 1, 2, 3]
    drop = (pts["frame"] == 2) & (pts["camera"] == "cam2") & (pts["marker"] == "P5")
    pts[~drop].to_csv(root / "calib" / "points2d.csv", index=False)
    *_, names, xyz, uv, cams, n = _calibration_inputs(root / "calib", None, None, None, counts=True)
    s = make_session(seed=3, duration_s=1.0, calib_frames=4)
    j = names.index("P5")
    expected = np.array(s.calib_uv_px)
    expected[1, j] = np.delete(s.calib_uv_frames_px[1, :, j], 2, axis=0).mean(axis=0)
    np.testing.assert_allclose(uv, expected, atol=1e-5)          # points2d.csv keeps 6 decimals
    assert n[1, j] == 3 and np.sum(n == 4) == n.size - 1
