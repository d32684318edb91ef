"""Undistortion over the whole image at strong distortion, and outside the range the lens can produce.

Seen failing on main (issue 25 item 3): with k1 = -0.5, k2 = 0.2 (f = 1000 px, 1920 x 1080)
OpenCV's fixed 50 iterations left hundreds of grid pixels up to 7 px wrong, and with k1 = -0.2
the pixels beyond the radius the lens reaches came back as numbers, hundreds of pixels wrong.
"""

import warnings

import numpy as np
import pytest

from mocap.camera.distortion import distort_normalized, undistort_normalized
from mocap.core.errors import MocapWarning

F, W, H = 1000.0, 1920, 1080
K = np.array([[F, 0.0, (W - 1) / 2], [0.0, F, (H - 1) / 2], [0.0, 0.0, 1.0]])


def _grid(step=12):
    u, v = np.meshgrid(np.arange(0.0, W, step), np.arange(0.0, H, step))
    return np.column_stack([u.ravel(), v.ravel()])


def _distort_px(uv_ideal, dist):
    """Ideal pinhole pixels -> observed pixels, written out here (Brown-Conrady, OpenCV order)."""
    x = (uv_ideal[:, 0] - K[0, 2]) / F
    y = (uv_ideal[:, 1] - K[1, 2]) / F
    k1, k2, p1, p2, k3 = dist
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.column_stack([F * xd + K[0, 2], F * yd + K[1, 2]])


@pytest.mark.parametrize("dist", [(-0.5, 0.2, 0.0, 0.0, 0.0), (-0.5, 0.2, 0.002, -0.001, 0.0)])
def test_strong_distortion_whole_image_converges(dist):
    uv = _grid()
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)          # every pixel is in the lens's range: no warning
        ideal = undistort_normalized(uv, dist, camera_matrix=K, tolerance=1e-9)
    assert np.isfinite(ideal).all()
    err = np.linalg.norm(_distort_px(ideal, dist) - uv, axis=1)
    assert err.max() < 1e-6, f"{(err > 1e-6).sum()} of {len(uv)} pixels wrong, up to {err.max():.3g} px"
    # and the far corners moved a lot (the distortion is strong there)
    assert np.linalg.norm(ideal - uv, axis=1).max() > 100.0


def test_normalized_tolerance_is_met():
    dist = (-0.5, 0.2, 0.0, 0.0, 0.0)
    xy_d = (_grid(40) - K[:2, 2]) / F
    xy = undistort_normalized(xy_d, dist, tolerance=1e-13)
    assert np.abs(distort_normalized(xy, dist) - xy_d).max() < 1e-12


def test_outside_the_lens_range_is_nan_and_counted():
    dist = (-0.2, 0.0, 0.0, 0.0, 0.0)
    uv = _grid()
    # independent: r_d(r) = r (1 + k1 r²) peaks at r² = -1/(3 k1), where r_d = (2/3) r
    r_fold = np.sqrt(-1.0 / (3 * dist[0]))
    rd_max = r_fold * (1 + dist[0] * r_fold ** 2)
    rd = np.linalg.norm((uv - K[:2, 2]) / F, axis=1)
    outside = rd > rd_max * (1 + 1e-9)
    inside = rd < rd_max * (1 - 1e-9)
    assert outside.sum() > 1000 and inside.sum() > 1000            # the radius peaks inside the image
    with pytest.warns(MocapWarning) as rec:
        ideal = undistort_normalized(uv, dist, camera_matrix=K, tolerance=1e-9)
    msg = " ".join(str(w.message) for w in rec)
    assert f"{outside.sum()} of {len(uv)}" in msg
    assert np.isnan(ideal[outside]).all()
    assert np.isfinite(ideal[inside]).all()
    err = np.linalg.norm(_distort_px(ideal[inside], dist) - uv[inside], axis=1)
    assert err.max() < 1e-6
    # the solution is on the lens's own branch (ideal radius below the fold), not beyond it
    r_ideal = np.linalg.norm((ideal[inside] - K[:2, 2]) / F, axis=1)
    assert r_ideal.max() <= r_fold


def test_nan_in_nan_out_and_no_distortion_identity():
    uv = np.array([[10.0, 20.0], [np.nan, 3.0], [1900.0, 1000.0]])
    out = undistort_normalized(uv, (-0.5, 0.2, 0, 0, 0), camera_matrix=K)
    assert np.isnan(out[1]).all() and np.isfinite(out[[0, 2]]).all()
    same = undistort_normalized(uv, np.zeros(5), camera_matrix=K)
    np.testing.assert_array_equal(same[[0, 2]], uv[[0, 2]])
    assert np.isnan(same[1]).all()


def test_positive_k1_pincushion_converges():
    dist = (0.4, 0.1, 0.0, 0.0, 0.05)
    uv = _grid(30)
    ideal = undistort_normalized(uv, dist, camera_matrix=K, tolerance=1e-9)
    assert np.isfinite(ideal).all()
    assert np.linalg.norm(_distort_px(ideal, dist) - uv, axis=1).max() < 1e-6


def test_synthetic_lab_fold_check_matches_its_message():
    """The check refused k1 = -0.3 (it used the full image width as the radius); a lens with
    |k1| below about 0.5 must pass on the default 1280 x 1024 image, a folding one must not."""
    from mocap.core.errors import MocapValueError
    from mocap.synth.lab import make_cameras

    for k1 in (-0.3, -0.5):
        make_cameras(np.random.default_rng(1), distortion_k1=k1)
    with pytest.raises(MocapValueError, match="folds"):
        make_cameras(np.random.default_rng(1), distortion_k1=-1.2)
