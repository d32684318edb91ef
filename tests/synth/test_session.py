"""The foundation on the synthetic lab: calibration recovers the cameras, triangulation
errors scale with the pixel noise."""

import json
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

from mocap.camera.calibration import calibrate_cameras
from mocap.cli import app
from mocap.camera.dlt import camera_center, project
from mocap.core.errors import MocapWarning
from mocap.synth.lab import make_session
from mocap.camera.triangulate import triangulate_dlt

runner = CliRunner()


def _calibrate(session):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        return calibrate_cameras(session.object_points_m, session.calib_uv_px,
                                 camera_names=[f"cam{i}" for i in range(1, 5)],
                                 marker_names=list(session.object_names), leave_one_out=False)


@pytest.mark.slow
def test_calibration_recovers_synthetic_cameras(calibrated_session):
    truth = json.loads((calibrated_session / "truth" / "cameras.json").read_text())
    cal = json.loads((calibrated_session / "calib" / "calibration.json").read_text())
    grid = np.stack(np.meshgrid(np.linspace(-0.4, 1.4, 5), np.linspace(-0.4, 1.4, 5), np.linspace(0.1, 1.4, 4)),
                    axis=-1).reshape(-1, 3)
    for est, true in zip(cal["cameras"], truth["cameras"]):
        assert est["name"] == true["name"]
        d = project(np.array(est["dlt"]), grid) - project(np.array(true["dlt"]), grid)
        # 8 points at 0.5 px noise: the calibrated camera is off by about the noise over the volume.
        assert np.sqrt(np.mean(np.sum(d**2, axis=1))) < 1.5
        assert np.linalg.norm(np.array(est["center_m"]) - camera_center(np.array(true["dlt"]))) < 0.1
        f_est = est["intrinsics"]["focal_px"][0]
        assert f_est == pytest.approx(np.array(true["K"])[0][0], rel=0.05)


@pytest.mark.slow
def test_triangulation_error_scales_with_pixel_noise():
    errs = {}
    for noise in (0.25, 1.0):
        s = make_session(seed=4, duration_s=6.0, pixel_noise_px=noise)
        trial = s.trials[0]
        truth = trial.tool.positions_m[:, :2]
        true_dlt = np.array(s.cameras.dlt)
        # With the true cameras the error is the triangulation's alone.
        e_true = triangulate_dlt(true_dlt, trial.uv_px).points_m - truth
        e_cal = triangulate_dlt(_calibrate(s).cameras.dlt, trial.uv_px).points_m - truth
        errs[noise] = [np.sqrt(np.nanmean(np.sum(e**2, axis=-1))) for e in (e_true, e_cal)]
    for k in range(2):
        # Linear in the noise: 4x the noise, about 4x the error.
        assert 3.0 < errs[1.0][k] / errs[0.25][k] < 5.0
    # At 0.5 px-class noise the papers' +-2 mm is met with calibrated cameras.
    assert errs[0.25][1] < 1.5e-3 and errs[0.25][0] < errs[0.25][1]


@pytest.mark.slow
def test_lens_distortion_shows_in_the_residuals():
    clean = _calibrate(make_session(seed=5, duration_s=8.0, pixel_noise_px=0.1))
    bent = _calibrate(make_session(seed=5, duration_s=8.0, pixel_noise_px=0.1, distortion_k1=-0.2))
    # The 11-parameter DLT has no distortion term: it shows as reprojection residual.
    assert np.mean([s.rms_px for s in bent.solutions]) > 3 * np.mean([s.rms_px for s in clean.solutions])


def test_synth_calibrate_triangulate_commands(tmp_path):
    root = tmp_path / "s"
    r = runner.invoke(app, ["synth", str(root), "--seed", "3", "--duration", "8"])
    assert r.exit_code == 0, r.stderr
    assert runner.invoke(app, ["calibrate", str(root / "calib")]).exit_code == 0
    r = runner.invoke(app, ["triangulate", str(root / "trial_01")])
    assert r.exit_code == 0, r.stderr
    assert "mm" in r.stdout and "% of samples triangulated" in r.stdout
    # A second synth into the same folder refuses to overwrite.
    r = runner.invoke(app, ["synth", str(root)])
    assert r.exit_code == 2 and "not empty" in r.stderr.lower() or "exists" in r.stderr.lower()
