"""A DLTdv8 / easyWand project: raw pixels + camera profile + DLT of the undistorted cameras.

The trial is built here from a known Brown camera set; the 3D mocap computes from it is
compared with undistort-then-DLT done independently in the test (cv2.undistortPoints, then
the unweighted linear DLT least squares DLTdv8 solves), and a Brown calibration exported
with ``--dltdv-out`` (coefficients + profile) and read back gives the same 3D.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mocap.camera.cameraset import CameraSet
from mocap.camera.distortion import BrownCamera
from mocap.core.errors import InputFileError
from mocap.pipeline.steps_camera import export_dltdv, profile_path_for, triangulate_trial

cv2 = pytest.importorskip("cv2")

W, H = 1920, 1080
DIST = [(-0.22, 0.06, 6e-4, -4e-4, 0.01), (-0.15, 0.02, -3e-4, 2e-4, 0.0), (-0.3, 0.11, 0.0, 8e-4, -0.02)]


def _cameras():
    """Three Brown cameras about 4 m from the origin, looking at it."""
    cams = []
    for c, (az, f) in enumerate(((0.3, 1450.0), (2.2, 1620.0), (4.1, 1530.0))):
        centre = np.array([4.0 * np.cos(az), 4.0 * np.sin(az), 1.2 + 0.3 * c])
        z = -centre / np.linalg.norm(centre)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = np.array([[f, 0.0, 955.0 + 7 * c], [0.0, f * (1 + 1e-3 * c), 545.0 - 5 * c], [0.0, 0.0, 1.0]])
        cams.append(BrownCamera(K, DIST[c], R, -R @ centre))
    return cams


def _raw_pixels(cams, rng, n_frames=40, noise_px=0.3):
    """(C, T, 2 markers, 2) raw (distorted) pixels of two markers moving through the volume."""
    t = np.linspace(0, 1, n_frames)
    X = np.stack([np.stack([0.5 * np.sin(6 * t), 0.4 * np.cos(5 * t), 0.3 * t], -1),
                  np.stack([0.6 * np.cos(4 * t) - 0.2, -0.5 * np.sin(3 * t), 0.8 - 0.5 * t], -1)], axis=1)
    X = X * [2.0, 2.0, 0.8]
    uv = np.stack([cam.project(X) for cam in cams])
    assert ((uv > 0) & (uv < [W, H])).all()
    return uv + rng.normal(0, noise_px, uv.shape), X


def _write_xypts(path, uv, image_height_px=None):
    C, T, M, _ = uv.shape
    cols, data = [], []
    for m in range(M):
        for c in range(C):
            v = uv[c, :, m, 1] if image_height_px is None else image_height_px - uv[c, :, m, 1]
            cols += [f"pt{m + 1}_cam{c + 1}_X", f"pt{m + 1}_cam{c + 1}_Y"]
            data += [uv[c, :, m, 0], v]
    body = "\n".join(",".join(repr(float(x)) for x in row) for row in np.array(data).T)
    path.write_text(",".join(cols) + "\n" + body + "\n")


def _trial(folder, uv, coef_text, profile_text, image_height_px=None):
    folder.mkdir()
    _write_xypts(folder / "xypts.csv", uv, image_height_px)
    (folder / "coefs.csv").write_text(coef_text)
    (folder / "profile.txt").write_text(profile_text)
    extra = f"image_height_px = {image_height_px}\n" if image_height_px else ""
    (folder / "trial.toml").write_text('calibration = "coefs.csv"\n[tool]\nmarkers = ["T1", "T2"]\n'
                                       f'[dltdv]\nmarkers = ["T1", "T2"]\ncamera_profile = "profile.txt"\n{extra}')
    return folder


def _independent_3d(cams, uv):
    """cv2.undistortPoints with each camera's K and distortion, then the unweighted 2n x 3 DLT least squares."""
    C, T, M, _ = uv.shape
    L = np.array([cam.pinhole_dlt() for cam in cams])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 2000, 1e-15)
    ideal = np.stack([cv2.undistortPoints(uv[c].reshape(-1, 1, 2), cam.K, cam.dist, None, None, cam.K, crit)
                      .reshape(T, M, 2) for c, cam in enumerate(cams)])
    out = np.empty((T, M, 3))
    for t in range(T):
        for m in range(M):
            A, b = [], []
            for c in range(C):
                u, v = ideal[c, t, m]
                l = L[c]
                A += [[l[0] - u * l[8], l[1] - u * l[9], l[2] - u * l[10]],
                      [l[4] - v * l[8], l[5] - v * l[9], l[6] - v * l[10]]]
                b += [u - l[3], v - l[7]]
            out[t, m] = np.linalg.lstsq(np.array(A), np.array(b), rcond=None)[0]
    return out


def _coef_text(cams):
    L = np.array([cam.pinhole_dlt() for cam in cams])           # (C, 11): 11 rows x C columns
    return "\n".join(",".join(repr(float(x)) for x in row) for row in L.T) + "\n"


def _profile_text(cams, lower_left=False):
    """The cameras' profile lines; ``lower_left``: as DLTdv7 / easyWand state them for lower-left points
    (v = H - v_ul, so y = -y_ul: the principal point's row H - ppy, and t1, which multiplies 2xy in x,
    changes sign)."""
    lines = []
    for c, cam in enumerate(cams):
        K, d = cam.K, np.array(cam.dist, dtype=float)
        ppy = K[1, 2]
        if lower_left:
            ppy, d = H - ppy, d * [1, 1, -1, 1, 1]
        lines.append(" ".join(str(v) for v in (c + 1, K[0, 0], W, H, K[0, 2], ppy, K[1, 1] / K[0, 0], *d)))
    return "\n".join(lines) + "\n"


def test_dltdv8_style_trial_equals_undistort_then_dlt(tmp_path):
    cams = _cameras()
    uv, truth = _raw_pixels(cams, np.random.default_rng(11))
    moved = np.abs(np.stack([c.undistort_pixels(uv[i]) for i, c in enumerate(cams)]) - uv).max()
    assert moved > 10, moved                   # the lenses matter: tens of pixels towards the edges
    trial = _trial(tmp_path / "t", uv, _coef_text(cams), _profile_text(cams))
    expect = _independent_3d(cams, uv)
    markers, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=False)
    err = np.abs(markers.points_m - expect).max()
    assert err < 1e-6, f"{err * 1e6:.3f} um"
    # without the profile, the raw pixels are triangulated with coefficients made for undistorted ones
    (trial / "trial.toml").write_text('calibration = "coefs.csv"\n[dltdv]\nmarkers = ["T1", "T2"]\n')
    plain, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=False)
    assert np.nanmax(np.abs(plain.points_m - expect)) > 1e-3
    assert np.sqrt(np.mean((expect - truth) ** 2)) < 2e-3           # and the independent 3D is the truth's


def test_lower_left_project_converts_pixels_coefficients_and_profile(tmp_path):
    """A DLTdv7 / easyWand project: points, coefficients and profile all lower-left."""
    cams = _cameras()
    uv, _ = _raw_pixels(cams, np.random.default_rng(12), n_frames=10)
    from mocap.camera.dlt import flip_image_origin

    L = flip_image_origin(np.array([c.pinhole_dlt() for c in cams]), H)
    coef = "\n".join(",".join(repr(float(x)) for x in row) for row in L.T) + "\n"
    trial = _trial(tmp_path / "t", uv, coef, _profile_text(cams, lower_left=True), image_height_px=H)
    markers, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=False)
    expect = _independent_3d(cams, uv)
    assert np.abs(markers.points_m - expect).max() < 1e-6
    # the upper-left profile with lower-left points puts the principal points ~10 px off: millimetres
    (trial / "profile.txt").write_text(_profile_text(cams))
    wrong, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=False)
    assert np.abs(wrong.points_m - expect).max() > 1e-4


def test_brown_calibration_round_trip_through_profile_and_coefficients(tmp_path):
    """mocap (Brown) -> --dltdv-out coefficients + profile -> a DLTdv8-style trial -> the same 3D."""
    cams = _cameras()
    brown = CameraSet.from_models(["cam1", "cam2", "cam3"], cams)
    uv, _ = _raw_pixels(cams, np.random.default_rng(13), n_frames=15)
    folder = tmp_path / "t"
    folder.mkdir()
    profile = export_dltdv(brown, folder / "coefs.csv", image_size_px=(W, H))
    assert profile == profile_path_for(folder / "coefs.csv") == folder / "coefs_profile.txt"
    lines = [ln.split() for ln in profile.read_text().splitlines()]
    for c, (cam, ln) in enumerate(zip(cams, lines)):          # the profile states the Brown lens exactly
        vals = [float(v) for v in ln]
        assert vals[0] == c + 1 and vals[2:4] == [W, H]
        assert vals[1] == cam.K[0, 0] and vals[4:6] == [cam.K[0, 2], cam.K[1, 2]]
        assert vals[6] == pytest.approx(cam.K[1, 1] / cam.K[0, 0], rel=1e-15)
        assert vals[7:] == list(cam.dist)
    _write_xypts(folder / "xypts.csv", uv)
    (folder / "trial.toml").write_text('calibration = "coefs.csv"\n[dltdv]\nmarkers = ["T1", "T2"]\n'
                                       'camera_profile = "coefs_profile.txt"\n')
    back, _ = triangulate_trial(folder, write=False, uncertainty=False)
    direct = brown.triangulate(uv)
    assert np.abs(back.points_m - direct.points_m).max() < 1e-6
    # the residuals are in raw pixels, as the Brown calibration's
    np.testing.assert_allclose(back.residual_px, direct.residual_px.reshape(back.residual_px.shape), atol=1e-6)


def test_lower_left_round_trip_through_profile_and_coefficients(tmp_path):
    """--dltdv-out with image_height_px writes coefficients and profile lower-left (as easyWand would),
    and a lower-left trial read back with them gives the Brown calibration's 3D."""
    cams = _cameras()
    brown = CameraSet.from_models(["cam1", "cam2", "cam3"], cams)
    uv, _ = _raw_pixels(cams, np.random.default_rng(14), n_frames=15)
    folder = tmp_path / "t"
    folder.mkdir()
    profile = export_dltdv(brown, folder / "coefs.csv", image_height_px=H, image_size_px=(W, H))
    lines = [[float(v) for v in ln.split()] for ln in profile.read_text().splitlines()]
    for cam, vals in zip(cams, lines):                          # the lower-left profile, stated independently
        assert vals[5] == H - cam.K[1, 2] and vals[9] == -cam.dist[2] and vals[10] == cam.dist[3]
    _write_xypts(folder / "xypts.csv", uv, image_height_px=H)
    (folder / "trial.toml").write_text('calibration = "coefs.csv"\n[dltdv]\nmarkers = ["T1", "T2"]\n'
                                       f'camera_profile = "coefs_profile.txt"\nimage_height_px = {H}\n')
    back, _ = triangulate_trial(folder, write=False, uncertainty=False)
    direct = brown.triangulate(uv)
    assert np.abs(back.points_m - direct.points_m).max() < 1e-6


def test_calibration_json_keeps_the_profile(tmp_path):
    cams = _cameras()
    dlt = CameraSet(("cam1", "cam2", "cam3"), np.array([c.pinhole_dlt() for c in cams]))
    with_lens = dlt.with_profiles([(c.K, c.dist) for c in cams])
    again = CameraSet.from_dict(json.loads(json.dumps(with_lens.to_dict())))
    assert again.models == ("dlt",) * 3
    X = np.array([[0.1, 0.2, 0.3], [-0.3, 0.1, 0.5]])
    np.testing.assert_allclose(again.project(X), np.stack([c.project(X) for c in cams]), atol=1e-9)


def test_profile_mismatch_and_brown_refused(tmp_path):
    cams = _cameras()
    uv, _ = _raw_pixels(cams, np.random.default_rng(14), n_frames=5)
    trial = _trial(tmp_path / "t", uv, _coef_text(cams), "\n".join(_profile_text(cams).splitlines()[:2]) + "\n")
    with pytest.raises(InputFileError) as err:
        triangulate_trial(trial, write=False, uncertainty=False)
    assert "profile.txt" in str(err.value) and "2 camera profile(s) for 3 cameras" in str(err.value)
    brown = CameraSet.from_models(["cam1", "cam2", "cam3"], cams)
    with pytest.raises(ValueError, match="twice"):
        brown.with_profiles([(c.K, c.dist) for c in cams])


def test_dltdv8_style_trial_covariance_goes_through_the_profiles_lens(tmp_path):
    """With a camera profile the observed pixels' noise reaches the undistorted pixels through
    the profile's undistortion Jacobian (issue 26, item 3): the trial's covariance is that of
    the Brown formula with the profile's K and distortion, and not the pinhole one."""
    from mocap.camera.triangulate import triangulation_covariance

    cams = _cameras()
    uv, _ = _raw_pixels(cams, np.random.default_rng(12))
    trial = _trial(tmp_path / "t", uv, _coef_text(cams), _profile_text(cams))
    markers, _ = triangulate_trial(trial, weighting="none", write=False, uncertainty=True, pixel_sd_px=0.5)
    L = np.array([cam.pinhole_dlt() for cam in cams])
    used = np.isfinite(uv).all(axis=-1)
    bent = triangulation_covariance(L, markers.points_m, used, pixel_sd_px=0.5,
                                    lenses=[(cam.K, cam.dist) for cam in cams])
    flat = triangulation_covariance(L, markers.points_m, used, pixel_sd_px=0.5)
    got = markers.covariance_m2
    ok = np.isfinite(got).all(axis=(-1, -2))
    assert ok.mean() > 0.9
    np.testing.assert_allclose(got[ok], bent[ok], rtol=1e-6, atol=1e-16)
    assert np.abs(flat[ok] / bent[ok] - 1).max() > 0.01      # the lens matters here


def test_cube_calibration_with_a_lower_left_profile_equals_the_upper_left_one(tmp_path):
    """calibrate --camera-profile --image-height: lower-left control points with the profile lower-left
    too (DLTdv7 / easyWand) calibrate the same cameras as the upper-left points with the upper-left profile."""
    from mocap.io.calibration import default_object_path, read_object
    from mocap.pipeline.steps_camera import calibrate_folder

    cams = _cameras()
    _, xyz = read_object(default_object_path())
    grid = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, 3)] * 3), -1).reshape(-1, 3) * [1.0, 1.0, 0.8]
    # the cube's corners as control points, seen once (C, 1 frame, 8 points, 2)
    uv = np.stack([cam.project(xyz) for cam in cams])[:, None]
    assert ((uv > 0) & (uv < [W, H])).all()
    results = []
    for name, ll in (("ul", False), ("ll", True)):
        folder = tmp_path / name
        folder.mkdir()
        _write_xypts(folder / "xypts.csv", uv, H if ll else None)
        (folder / "profile.txt").write_text(_profile_text(cams, lower_left=ll))
        result, _, _ = calibrate_folder(folder, camera_profile=folder / "profile.txt", leave_one_out=False,
                                        image_height_px=H if ll else None)
        results.append(result.cameras)
    # raw pixels of points inside the cube, triangulated with each calibration
    probe = np.stack([cam.project(grid) for cam in cams])
    up, low = (c.triangulate(probe).points_m for c in results)
    assert np.abs(up - grid).max() < 1e-6                    # noise-free: the profile's lens is the truth
    assert np.abs(low - up).max() < 1e-9
