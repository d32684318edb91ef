"""`mocap digitize CALIB --calibration` finds the cube in every frame (issue 25 item 4).

Seen failing on main: the calibration video's frames were averaged into one image and one
row written, so the calibration weighted the cube's corners as one frame however long the
video was.
"""

import numpy as np
import pytest

from mocap.camera.dlt import camera_center, project
from mocap.io.calibration import default_object_path, read_object
from mocap.io.points2d import read_points2d
from mocap.io.video import write_video
from mocap.pipeline.digitize import digitize_calibration
from mocap.pipeline.steps_camera import _calibration_inputs
from mocap.video.render import render_video_array
from helpers import small_cameras

SIZE = (320, 256)
NAMES = ("cam1", "cam2", "cam3", "cam4")
T = 12


@pytest.fixture(scope="module")
def cube_videos(tmp_path_factory):
    names, X = read_object(default_object_path())
    dlt = small_cameras(focal=450.0, target=(0.5, 0.5, 0.5))
    calib = tmp_path_factory.mktemp("cube") / "calib"
    uv = project(dlt, X)                                          # (C, 8, 2)
    dist = np.linalg.norm(X[None] - camera_center(dlt)[:, None], axis=-1)
    radius = 2.5 * dist.mean() / dist
    for c, cam in enumerate(NAMES):
        frames = render_video_array(uv[c][None].repeat(T, axis=0), size=SIZE, radius_px=radius[c], rng=c,
                                    noise_sd=12.0)
        write_video(calib / "video" / f"{cam}.avi", frames, fps=25)
    seed = {cam: {"P1": tuple(uv[c, 0] + 2.0)} for c, cam in enumerate(NAMES)}
    return calib, uv, seed


def test_every_frame_is_digitised_and_weighs_in_the_calibration(cube_videos):
    calib, uv, seed = cube_videos
    obs = digitize_calibration(calib, seed=seed, overlay=False, overwrite=True)
    assert obs.uv.shape == (4, T, 8, 2) and list(obs.frames) == list(range(T))
    assert obs.seen.all()
    err = obs.uv - uv[:, None]
    assert np.abs(err).max() < 0.5
    # the frames' noise is independent: their mean is closer to the truth than one frame
    rms_one = np.sqrt(np.mean(err ** 2))
    rms_mean = np.sqrt(np.mean(err.mean(axis=1) ** 2))
    assert rms_mean < 0.6 * rms_one
    # the file holds every frame, and the calibration counts them per camera and point
    back = read_points2d(calib / "points2d.csv")
    assert back.uv.shape == (4, T, 8, 2)
    *_, full, cams, n_frames = _calibration_inputs(calib, None, None, None, counts=True)
    assert (n_frames == T).all()
    np.testing.assert_allclose(full, obs.uv.mean(axis=1), atol=1e-3)      # the file rounds to 1e-4 px


def test_averaged_frame_only_when_asked(cube_videos):
    calib, uv, seed = cube_videos
    one = digitize_calibration(calib, seed=seed, overlay=False, output=False, every_frame=False)
    assert one.uv.shape == (4, 1, 8, 2)
    assert np.abs(one.uv[:, 0] - uv).max() < 0.2
