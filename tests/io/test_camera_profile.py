"""easyWand / DLTdv8 / Argus camera profiles: reading, writing, and the lens they state."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.core.errors import InputFileError
from mocap.io.camera_profile import (PROFILE_FIELDS, CameraProfile, profile_from_camera, read_camera_profile,
                                     write_camera_profile)

# two cameras as easyWand writes them (space separated), camera 2 listed first
TEXT = ("2 1612.5 1920 1080 955.25 541.75 1 -0.21 0.083 0.0004 -0.0007 -0.012\n"
        "\n# a comment\n"
        "1\t1498.0\t1280\t800\t640.5\t399.5\t1.002\t-0.1\t0\t0\t0\t0\n")


def test_reads_fields_in_order(tmp_path):
    p = tmp_path / "profile.txt"
    p.write_text(TEXT)
    one, two = read_camera_profile(p)
    assert (one.camera, two.camera) == (1, 2)
    assert (two.focal_px, two.width_px, two.height_px, two.ppx_px, two.ppy_px) == (1612.5, 1920, 1080, 955.25, 541.75)
    assert (two.k1, two.k2, two.t1, two.t2, two.k3) == (-0.21, 0.083, 0.0004, -0.0007, -0.012)
    assert one.aspect_ratio == 1.002
    np.testing.assert_array_equal(two.distortion(), [-0.21, 0.083, 0.0004, -0.0007, -0.012])
    np.testing.assert_array_equal(one.camera_matrix(), [[1498.0, 0, 640.5], [0, 1.002 * 1498.0, 399.5], [0, 0, 1]])


def test_round_trip(tmp_path):
    profiles = (CameraProfile(1, 1234.567890123, 1920, 1080, 960.1, 540.2, 0.999, -0.3, 0.12, 1e-4, -2e-4, 0.01),
                CameraProfile(2, 800.0, 640, 480, 320, 240))
    p = tmp_path / "out.txt"
    write_camera_profile(p, profiles)
    assert read_camera_profile(p) == profiles
    assert all(len(line.split()) == 12 for line in p.read_text().splitlines())


def test_profile_from_camera_inverts_camera_matrix():
    K = np.array([[1500.0, 0.0, 950.0], [0.0, 1503.0, 530.0], [0.0, 0.0, 1.0]])
    d = [-0.2, 0.05, 1e-3, -2e-3, 0.01]
    prof = profile_from_camera(K, d, (1920, 1080), camera=3)
    np.testing.assert_allclose(prof.camera_matrix(), K, rtol=1e-15)
    np.testing.assert_array_equal(prof.distortion(), d)
    assert prof.camera == 3 and prof.image_size_px == (1920.0, 1080.0)


def test_matrix_and_distortion_are_opencv_projection():
    """The profile's K and distortion projected by OpenCV agree with the profile's own formulas (Bouguet/DLTdv8:
    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 t1 x y + t2 (r² + 2x²), pixel = f x_d + ppx, AR f y_d + ppy)."""
    cv2 = pytest.importorskip("cv2")
    prof = CameraProfile(1, 1400.0, 1920, 1080, 970.0, 530.0, 1.01, -0.25, 0.09, 8e-4, -5e-4, -0.02)
    rng = np.random.default_rng(3)
    xy = rng.uniform(-0.5, 0.5, (50, 2))
    X = np.column_stack([xy, np.ones(50)])
    uv_cv = cv2.projectPoints(X, np.zeros(3), np.zeros(3), prof.camera_matrix(), prof.distortion())[0].reshape(-1, 2)
    x, y = xy.T
    r2 = x * x + y * y
    rad = 1 + prof.k1 * r2 + prof.k2 * r2 ** 2 + prof.k3 * r2 ** 3
    xd = x * rad + 2 * prof.t1 * x * y + prof.t2 * (r2 + 2 * x * x)
    yd = y * rad + prof.t1 * (r2 + 2 * y * y) + 2 * prof.t2 * x * y
    expect = np.column_stack([prof.focal_px * xd + prof.ppx_px, prof.aspect_ratio * prof.focal_px * yd + prof.ppy_px])
    np.testing.assert_allclose(uv_cv, expect, atol=1e-8)


@pytest.mark.parametrize("text, row, field, words", [
    ("1 1500 1920 1080 960 540 1 -0.2 0 0 0\n", 1, None, "11 values, expected 12"),
    ("1 1500 1920 1080 960 540 1 -0.2 0 0 0 0\n2 1500 1920 1080 960 540 1 abc 0 0 0 0\n", 2, "k1", "'abc' is not a number"),
    ("1 0 1920 1080 960 540 1 0 0 0 0 0\n", 1, "f", "positive"),
    ("1 1500 1920 -5 960 540 1 0 0 0 0 0\n", 1, "height", "positive"),
    ("1 1500 1920 1080 960 540 0 0 0 0 0 0\n", 1, "AR", "positive"),
    ("1.5 1500 1920 1080 960 540 1 0 0 0 0 0\n", 1, "cam", "camera number"),
    ("1 1500 1920 1080 960 540 1 0 0 0 0 0\n1 1500 1920 1080 960 540 1 0 0 0 0 0\n", 2, "cam", "listed twice"),
    ("1 1500 1920 1080 960 540 1 0 0 0 0 nan\n", 1, "k3", "finite"),
    ("1 1500 1920 1080 960 540 1 0 0 0 0 0 7 8 9\n", 1, None, "omnidirectional"),
])
def test_bad_input_names_file_line_field(tmp_path, text, row, field, words):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(InputFileError) as err:
        read_camera_profile(p)
    msg = str(err.value)
    assert str(p) in msg and words in msg and "\n" not in msg
    assert err.value.row == row and err.value.field == field
    if row is not None:
        assert f"row {row}" in msg


def test_missing_camera_number(tmp_path):
    p = tmp_path / "gap.txt"
    p.write_text("1 1500 1920 1080 960 540 1 0 0 0 0 0\n3 1500 1920 1080 960 540 1 0 0 0 0 0\n")
    with pytest.raises(InputFileError, match="no line for camera 2"):
        read_camera_profile(p)


def test_empty_and_comment_only(tmp_path):
    p = tmp_path / "c.txt"
    p.write_text("# nothing\n\n")
    with pytest.raises(InputFileError, match="no camera"):
        read_camera_profile(p)
    assert len(PROFILE_FIELDS) == 12


def _distort_px(uv, f, ar, ppx, ppy, k1, k2, t1, t2, k3):
    """The Brown/OpenCV lens written out here (independent of mocap.camera.distortion): ideal pixels
    (N, 2) -> distorted pixels; t1 multiplies 2xy in x, t2 2xy in y."""
    x, y = (uv[:, 0] - ppx) / f, (uv[:, 1] - ppy) / (ar * f)
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * radial + 2 * t1 * x * y + t2 * (r2 + 2 * x * x)
    yd = y * radial + t1 * (r2 + 2 * y * y) + 2 * t2 * x * y
    return np.column_stack([f * xd + ppx, ar * f * yd + ppy])


def test_flipped_profile_distorts_flipped_points_as_the_profile_does_before_the_flip():
    """A profile in lower-left pixels, flipped with its points (v -> H - v): the flipped profile applied
    to the flipped ideal points gives the flipped distorted points (ppy -> H - ppy, t1 -> -t1)."""
    H = 1080.0
    lower_left = CameraProfile(1, 1600.0, 1920, 1080, 970.0, 520.0, 1.01, -0.22, 0.09, 0.004, -0.003, -0.01)
    up = lower_left.flipped(H)
    assert (up.ppy_px, up.t1, up.t2, up.ppx_px, up.k1) == (H - 520.0, -0.004, -0.003, 970.0, -0.22)
    uv = np.random.default_rng(3).uniform([0, 0], [1920, 1080], (400, 2))
    p = lower_left
    d_ll = _distort_px(uv, p.focal_px, p.aspect_ratio, p.ppx_px, p.ppy_px, p.k1, p.k2, p.t1, p.t2, p.k3)

    def flip(a):
        return np.column_stack([a[:, 0], H - a[:, 1]])

    d_up = _distort_px(flip(uv), up.focal_px, up.aspect_ratio, up.ppx_px, up.ppy_px, up.k1, up.k2, up.t1, up.t2,
                       up.k3)
    np.testing.assert_allclose(d_up, flip(d_ll), atol=1e-9)
    # the tangential terms are large enough here that the unflipped t1 would miss by pixels
    wrong = _distort_px(flip(uv), up.focal_px, up.aspect_ratio, up.ppx_px, up.ppy_px, up.k1, up.k2, -up.t1, up.t2,
                        up.k3)
    assert np.abs(wrong - flip(d_ll)).max() > 1.0
    # mocap's own lens model agrees: undistorting the flipped distorted points gives the flipped ideal ones
    from mocap.camera.distortion import ProfileLens

    np.testing.assert_allclose(ProfileLens(up.camera_matrix(), up.distortion()).undistort_pixels(d_up), flip(uv),
                               atol=1e-6)
    assert up.flipped(H) == lower_left                          # the flip undoes itself
