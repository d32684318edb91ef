"""Pinhole + Brown–Conrady camera model: agreement with OpenCV, inversion, triangulation, file form."""

import json

import numpy as np
import pytest

from mocap.camera.distortion import BrownCamera, distort_normalized, undistort_normalized
from mocap.camera.cameraset import CameraSet
from mocap.camera.dlt import decompose_dlt, project
from mocap.core.errors import MocapValueError
from mocap.synth import make_session

cv2 = pytest.importorskip("cv2")


def _random_camera(rng, dist):
    from scipy.spatial.transform import Rotation

    R = Rotation.from_rotvec(rng.normal(0, 0.3, 3)).as_matrix()
    K = np.array([[rng.uniform(1200, 1800), 0, rng.uniform(600, 680)],
                  [0, rng.uniform(1200, 1800), rng.uniform(480, 540)], [0, 0, 1]])
    return BrownCamera(K, dist, R, np.array([0.1, -0.2, 4.0]))


def _points_in_view(cam, rng, n=500):
    """Points whose normalised coordinates cover |x|, |y| < 0.4 at 3-5 m depth."""
    xy = rng.uniform(-0.4, 0.4, (n, 2))
    z = rng.uniform(3.0, 5.0, n)
    Xc = np.column_stack([xy * z[:, None], z])
    return (Xc - cam.t_m) @ cam.R                       # R^T (Xc - t)


@pytest.mark.parametrize("dist", [[-0.3, 0.1, 0.001, -0.002, 0.02], [0.5, 0.0, 0.0, 0.0, 0.0], [0, 0, 0, 0, 0]])
def test_projection_agrees_with_cv2_project_points(dist):
    rng = np.random.default_rng(3)
    cam = _random_camera(rng, dist)
    X = _points_in_view(cam, rng)
    rvec, _ = cv2.Rodrigues(cam.R)
    ref, _ = cv2.projectPoints(X, rvec, cam.t_m, cam.K, np.array(dist, dtype=float))
    np.testing.assert_allclose(cam.project(X), ref.reshape(-1, 2), atol=1e-8)


def test_without_distortion_the_camera_is_its_pinhole_dlt():
    rng = np.random.default_rng(4)
    cam = _random_camera(rng, np.zeros(5))
    X = _points_in_view(cam, rng)
    np.testing.assert_allclose(project(cam.pinhole_dlt(), X), cam.project(X), atol=1e-8)
    # The decomposition of that DLT gives the camera back (zero skew kept).
    again = BrownCamera.from_dlt(cam.pinhole_dlt())
    np.testing.assert_allclose(again.K, cam.K, rtol=1e-9)
    np.testing.assert_allclose(again.R, cam.R, atol=1e-9)
    np.testing.assert_allclose(again.t_m, cam.t_m, atol=1e-9)


@pytest.mark.parametrize("dist", [[-0.2, 0.05, 0.001, 0.002, 0.0], [0.6, 0.1, 0.0, 0.0, 0.05]])
def test_undistortion_inverts_distortion_to_the_ideal_pinhole(dist):
    rng = np.random.default_rng(5)
    cam = _random_camera(rng, dist)
    X = _points_in_view(cam, rng)
    ideal = project(cam.pinhole_dlt(), X)
    observed = cam.project(X)
    assert np.abs(observed - ideal).max() > 20.0        # the distortion is not negligible
    np.testing.assert_allclose(cam.undistort_pixels(observed), ideal, atol=1e-6)
    xy = rng.uniform(-0.4, 0.4, (100, 2))
    np.testing.assert_allclose(undistort_normalized(distort_normalized(xy, dist), dist), xy, atol=1e-9)


def test_undistortion_keeps_nan_rows():
    cam = _random_camera(np.random.default_rng(6), [-0.2, 0, 0, 0, 0])
    uv = np.array([[640.0, 512.0], [np.nan, np.nan], [100.0, 100.0]])
    out = cam.undistort_pixels(uv)
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2]]).all()


def _true_brown_cameras(session):
    return session.cameras.camera_set()


def test_camera_set_with_brown_cameras_triangulates_distorted_observations_exactly():
    s = make_session(seed=3, duration_s=6.0, n_short_windows=1, n_long_windows=1, distortion_k1=-0.2)
    trial = s.trials[0]
    cams = _true_brown_cameras(s)
    X = trial.tool.positions_m[:, :2]
    np.testing.assert_allclose(cams.project(X), trial.uv_true_px, atol=1e-8)
    tri = cams.triangulate(trial.uv_true_px)
    np.testing.assert_allclose(tri.points_m, X, atol=1e-7)
    assert np.nanmax(tri.residual_px) < 1e-5
    # The DLT of the same pinholes, ignoring the lens, misplaces the cube corners (which
    # spread further out in the images than the tool) by millimetres.
    plain = CameraSet(cams.names, cams.dlt)
    corners = plain.triangulate(s.calib_uv_true_px).points_m
    assert np.linalg.norm(corners - s.object_points_m, axis=1).max() > 3e-3
    np.testing.assert_allclose(cams.triangulate(s.calib_uv_true_px).points_m, s.object_points_m, atol=1e-7)
    # Residuals are measured in the observed (distorted) image.
    noisy = cams.triangulate(trial.uv_px)
    direct = np.linalg.norm(trial.uv_px - cams.project(noisy.points_m), axis=-1)
    np.testing.assert_allclose(noisy.camera_residual_px, direct, equal_nan=True, atol=1e-9)


def test_mixed_camera_set_projects_and_subsets():
    s = make_session(seed=3, duration_s=6.0, n_short_windows=1, n_long_windows=1, distortion_k1=-0.2)
    brown = _true_brown_cameras(s)
    models = [brown.dlt[0]] + list(brown.lenses[1:])
    mixed = CameraSet.from_models(brown.names, models)
    assert mixed.models == ("dlt", "brown", "brown", "brown")
    X = s.object_points_m
    uv = mixed.project(X)
    np.testing.assert_allclose(uv[0], project(brown.dlt[0], X))
    np.testing.assert_allclose(uv[1:], brown.project(X)[1:])
    sub = mixed.subset(["cam3", "cam1"])
    assert sub.models == ("brown", "dlt")
    np.testing.assert_allclose(sub.project(X), uv[[2, 0]])


def test_calibration_dict_round_trip_records_the_model():
    s = make_session(seed=3, duration_s=6.0, n_short_windows=1, n_long_windows=1, distortion_k1=-0.2)
    cams = _true_brown_cameras(s)
    data = json.loads(json.dumps(cams.to_dict()))
    cam = data["cameras"][0]
    assert cam["model"] == "brown" and cam["distortion"]["k1"] == -0.2 and len(cam["K"]) == 3
    back = CameraSet.from_dict(data)
    assert back.models == cams.models
    X = s.object_points_m
    np.testing.assert_allclose(back.project(X), cams.project(X), atol=1e-9)


def test_round_one_calibration_without_model_reads_as_dlt():
    # The layout of formats.md as written by round 1: no "model" field.
    L = [1500.0, 10.0, -300.0, 700.0, -50.0, 20.0, -1500.0, 900.0, 0.05, 0.1, -0.2]
    data = {"format": "mocap.calibration/1", "object": "object.csv",
            "cameras": [{"name": "cam1", "dlt": L, "rms_px": 0.4, "n_points": 8, "center_m": [0, 0, 0],
                         "residuals_px": {"P1": [0.1, -0.2]}},
                        {"name": "cam2", "dlt": [x * 1.01 for x in L]}],
            "reconstruction_rms_m": 0.0012, "leave_one_out_rms_m": 0.0019}
    cams = CameraSet.from_dict(data)
    assert cams.models == ("dlt", "dlt") and not cams.has_distortion
    np.testing.assert_array_equal(cams.dlt[0], L)
    # Written again, a DLT set still has no model field (round-1 readers see what they expect).
    assert "model" not in cams.to_dict()["cameras"][0]


@pytest.mark.parametrize("change, field", [
    ({"model": "fisheye"}, "model"),
    ({"model": "brown"}, "K"),
    ({"model": "brown", "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "R": np.eye(3).tolist(), "t_m": [0, 0, 1],
      "distortion": {"k9": 0.1}}, "distortion"),
])
def test_bad_camera_model_fields_are_named(change, field):
    data = {"cameras": [{"name": "cam1", "dlt": [1.0] * 11, **change}]}
    with pytest.raises(MocapValueError, match=field):
        CameraSet.from_dict(data)


def test_decomposition_of_brown_initial_drops_the_skew():
    rng = np.random.default_rng(8)
    cam = _random_camera(rng, np.zeros(5))
    P = cam.K @ np.column_stack([cam.R, cam.t_m])
    P[0, :3] += 0.002 * P[1, :3]                          # a skewed DLT camera
    from mocap.camera.dlt import dlt_from_projection

    L = dlt_from_projection(P)
    assert abs(decompose_dlt(L).skew_px) > 1.0
    assert BrownCamera.from_dlt(L).K[0, 1] == 0.0


def test_camera_set_undistort_and_distort_are_inverse():
    # The digitizer labels tracks on the ideal pinhole's pixels and maps the labels back.
    s = make_session(seed=3, duration_s=6.0, n_short_windows=1, n_long_windows=1, distortion_k1=0.4)
    cams = _true_brown_cameras(s)
    uv = s.trials[0].uv_px                                           # (C, T, M, 2) with NaN
    ideal = cams.undistort(uv)
    corners = cams.undistort(s.calib_uv_true_px)
    np.testing.assert_allclose(corners, project(cams.dlt, s.object_points_m), atol=1e-6)
    assert np.abs(s.calib_uv_true_px - corners).max() > 10.0          # the corners are visibly distorted
    np.testing.assert_allclose(cams.distort(ideal), uv, atol=1e-7, equal_nan=True)
    np.testing.assert_array_equal(np.isnan(ideal), np.isnan(uv))
