"""The chain from video: `mocap synth --video`, `mocap digitize` (cube and trial), then 3D."""

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from mocap.cli import app
from mocap.synth.session import write_session
from mocap.synth.lab import make_session

runner = CliRunner()


@pytest.fixture(scope="module")
def video_session(tmp_path_factory):
    root = tmp_path_factory.mktemp("video") / "s"
    s = make_session(seed=11, duration_s=1.5, n_short_windows=0, n_long_windows=0)
    write_session(s, root, video=True, video_codec="MJPG")
    return root


@pytest.mark.slow
def test_synth_writes_videos_and_their_table(video_session):
    toml = (video_session / "trial_01" / "trial.toml").read_text()
    assert "[video]" in toml and 'cam4 = "video/cam4.avi"' in toml
    for c in range(1, 5):
        assert (video_session / "trial_01" / "video" / f"cam{c}.avi").stat().st_size > 10_000
        assert (video_session / "calib" / "video" / f"cam{c}.png").is_file()
    seed = json.loads((video_session / "calib" / "video" / "seed.json").read_text())
    assert set(seed) == {"cam1", "cam2", "cam3", "cam4"} and "P1" in seed["cam1"]


@pytest.mark.slow
def test_digitize_cube_and_trial_match_the_truth(video_session):
    r = runner.invoke(app, ["digitize", str(video_session / "calib"), "--calibration", "--no-overlay", "--overwrite"])
    assert r.exit_code == 0, r.stderr
    truth_cal = json.loads((video_session / "truth" / "cameras.json").read_text())
    from mocap.camera.dlt import project
    from mocap.io.calibration import read_object
    from mocap.io.points2d import read_points2d

    names, xyz = read_object(video_session / "calib" / "object.csv")
    obs = read_points2d(video_session / "calib" / "points2d.csv")
    for c, cam in enumerate(truth_cal["cameras"]):
        true_uv = project(np.array(cam["dlt"]), xyz)
        got = obs.uv[obs.cameras.index(cam["name"]), 0]
        idx = [obs.markers.index(n) for n in names]
        # Right labels, sub-pixel centroids (MJPG video, blurred discs on noise).
        assert np.abs(got[idx] - true_uv).max() < 0.3
    assert runner.invoke(app, ["calibrate", str(video_session / "calib")]).exit_code == 0

    trial = video_session / "trial_01"
    r = runner.invoke(app, ["digitize", str(trial), "--no-overlay", "--overwrite"])
    assert r.exit_code == 0, r.stderr
    got = pd.read_csv(trial / "points2d.csv")
    truth = pd.read_csv(video_session / "truth" / "points2d.csv")
    truth = truth[truth.visible == 1]
    m = truth.merge(got, on=["frame", "camera", "marker"], suffixes=("_t", ""), how="left")
    found = m.u_px.notna()
    assert found.mean() > 0.98                       # every visible sighting, under its own name
    # The found share is over the visible sightings (the truth knows them), not over every
    # camera x frame x marker slot, occluded ones included (issue 24: 89.5 % for 2865 of 2866).
    sight = json.loads((trial / "out" / "digitize.json").read_text())["sightings"]
    assert sight["visible"] == len(truth) and sight["found_visible"] == int(found.sum())
    assert sight["slots"] > sight["visible"]          # the trial has occlusions
    assert f"{int(found.sum())} of {len(truth)} visible marker sightings found" in r.stdout
    err = np.hypot(m.u_px - m.u_px_t, m.v_px - m.v_px_t)[found]
    assert np.median(err) < 0.1 and err.max() < 0.5
    # 3D from video against 3D from the true 2D points.
    assert runner.invoke(app, ["triangulate", str(trial)]).exit_code == 0
    m3 = pd.read_csv(trial / "out" / "markers3d.csv")
    t3 = pd.read_csv(video_session / "truth" / "markers3d.csv")
    mm = m3.merge(t3, on=["frame", "marker"], suffixes=("", "_t"))
    e = mm[["x_m", "y_m", "z_m"]].to_numpy() - mm[["x_m_t", "y_m_t", "z_m_t"]].to_numpy()
    ok = np.isfinite(e).all(axis=1)
    assert ok.mean() > 0.95 and np.sqrt(np.mean(np.sum(e[ok] ** 2, axis=1))) < 1e-3


@pytest.mark.slow
def test_digitize_missing_video_is_a_clear_error(video_session, tmp_path):
    import shutil

    trial = tmp_path / "trial"
    shutil.copytree(video_session / "trial_01", trial)
    shutil.copytree(video_session / "calib", tmp_path / "calib")
    assert runner.invoke(app, ["calibrate", str(tmp_path / "calib")]).exit_code == 0
    (trial / "video" / "cam2.avi").unlink()
    r = runner.invoke(app, ["digitize", str(trial), "--no-overlay", "--overwrite"])
    assert r.exit_code == 2
    assert "cam2.avi" in r.stderr and "Traceback" not in r.stderr
