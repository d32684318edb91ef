"""Blob detection (mocap.detect) on frames rendered by mocap.render."""

import numpy as np
import pytest

from mocap.video.detect import background_stats, detect_blobs, static_reflection_mask
from mocap.core.errors import MocapValueError
from mocap.video.render import disc_profile, render_frames, render_video_array

SIZE = (160, 128)


def _separated_centres(rng, T, M, size=SIZE, margin=15, min_sep=20):
    W, H = size
    out = np.empty((T, M, 2))
    for t in range(T):
        while True:
            c = rng.uniform([margin, margin], [W - margin, H - margin], (M, 2))
            d = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(M) * 1e9
            if d.min() > min_sep:
                out[t] = c
                break
    return out


def _match(found, truth):
    """Distance from each true centre to the nearest detection (inf if none)."""
    if len(found) == 0:
        return np.full(len(truth), np.inf)
    return np.linalg.norm(truth[:, None] - found[None], axis=-1).min(axis=1)


# ------------------------------------------------------------------ rendering

def test_rendered_disc_centroid_is_its_centre_without_noise():
    rng = np.random.default_rng(0)
    c = rng.uniform(20, 60, (40, 1, 2))
    frames = render_video_array(c, size=(80, 80), noise_sd=0.0, background_level=0.0,
                                radius_px=rng.uniform(2, 6, (40, 1)), rng=0)
    y, x = np.mgrid[:80, :80]
    f = frames.astype(float)
    cu = (f * x).sum(axis=(1, 2)) / f.sum(axis=(1, 2))
    cv = (f * y).sum(axis=(1, 2)) / f.sum(axis=(1, 2))
    # Only the uint8 rounding is left: << 0.1 px.
    assert np.abs(cu - c[:, 0, 0]).max() < 0.01
    assert np.abs(cv - c[:, 0, 1]).max() < 0.01


def test_disc_profile_is_a_blurred_unit_disc():
    r = np.array([0.0, 4.0, 20.0])
    p = disc_profile(r, radius_px=4.0, blur_sigma_px=1.0)
    assert p[0] == pytest.approx(1.0, abs=1e-3) and p[1] == pytest.approx(0.5, abs=0.1) and p[2] < 1e-9


def test_render_visibility_reflection_and_errors():
    uv = np.array([[[40.0, 30.0]], [[50.0, 30.0]]])
    frames = render_video_array(uv, size=(100, 60), visible=[[True], [False]], reflection=[[80, 20, 3]],
                                noise_sd=0, rng=1)
    assert frames.shape == (2, 60, 100) and frames.dtype == np.uint8
    assert frames[0, 30, 40] > 150 and frames[1, 30, 50] < 30     # second frame: marker hidden
    assert frames[0, 20, 80] > 150 and frames[1, 20, 80] > 150     # reflection in every frame
    with pytest.raises(MocapValueError, match="uv must be"):
        list(render_frames(np.zeros((3, 2))))
    with pytest.raises(MocapValueError, match="visible"):
        list(render_frames(uv, visible=np.ones((3, 1), bool)))
    with pytest.raises(MocapValueError, match="radius_px"):
        list(render_frames(uv, radius_px=-1))


# ------------------------------------------------------------------ detection

def test_centroids_within_a_small_fraction_of_a_pixel():
    rng = np.random.default_rng(3)
    T, M = 60, 3
    truth = _separated_centres(rng, T, M)
    errs, counts = [], []
    for f, c in zip(render_frames(truth, size=SIZE, radius_px=3.0, noise_sd=2.0, rng=4), truth):
        b = detect_blobs(f)
        counts.append(len(b.centroids))
        errs.append(_match(b.centroids, c))
    errs = np.concatenate(errs)
    assert set(counts) == {M}
    assert np.median(errs) < 0.03
    assert errs.max() < 0.1


def test_blob_figures_and_types():
    c = np.array([[[50.3, 40.7]]])
    f = next(render_frames(c, size=(100, 80), radius_px=4.0, noise_sd=1.0, rng=0))
    b = detect_blobs(f)
    centroids, areas, roundness, peak = b              # unpacks as a tuple
    assert centroids.shape == (1, 2) and areas.dtype.kind == "i"
    assert 0.9 < roundness[0] <= 1.0
    assert 180 < peak[0] <= 255
    assert 30 < areas[0] < 150
    # uint16 and float frames give the same centroid (same threshold on the scaled data).
    b16 = detect_blobs(f.astype(np.uint16) * 257)
    bfl = detect_blobs(f.astype(np.float32))
    np.testing.assert_allclose(b16.centroids, centroids, atol=1e-6)
    np.testing.assert_allclose(bfl.centroids, centroids, atol=1e-6)


def test_frame_with_no_blobs_gives_empty_arrays():
    f = next(render_frames(np.full((1, 1, 2), np.nan), size=(64, 48), rng=0))
    b = detect_blobs(f)
    assert b.centroids.shape == (0, 2) and b.areas.shape == (0,) and b.roundness.shape == (0,)
    assert detect_blobs(np.zeros((48, 64), np.uint8)).centroids.shape == (0, 2)


@pytest.mark.parametrize("threshold", ["auto", "otsu", "adaptive", 60])
def test_threshold_modes_find_the_marker(threshold):
    c = np.array([[[30.2, 25.6], [70.0, 40.0]]])
    f = next(render_frames(c, size=(100, 64), radius_px=3.0, rng=2))
    b = detect_blobs(f, threshold=threshold)
    assert len(b.centroids) == 2
    assert _match(b.centroids, c[0]).max() < 0.1


def test_adaptive_threshold_copes_with_uneven_lighting():
    c = np.array([[[30.0, 30.0], [120.0, 30.0]]])
    f = next(render_frames(c, size=(160, 64), radius_px=3.0, contrast=80, rng=5)).astype(float)
    f += np.linspace(0, 120, 160)[None, :]                       # a bright gradient to the right
    f = np.clip(f, 0, 255).astype(np.uint8)
    b = detect_blobs(f, threshold="adaptive", adaptive_block_px=31)
    assert len(b.centroids) == 2
    assert _match(b.centroids, c[0]).max() < 0.1          # local-mean weights follow the gradient


def test_area_roundness_and_border_limits():
    f = np.full((80, 120), 20, np.uint8)
    f[10, 10] = 250                                  # hot pixel: area 1
    f[40:43, 20:60] = 250                            # a line: roundness ~0.07
    f[30:70, 70:110] = 250                           # big blob
    f[0:4, 20:24] = 250                              # touches the border
    b = detect_blobs(f, min_area_px=3, max_area_px=5000, min_roundness=0.5)
    assert len(b.centroids) == 1                     # only the big blob survives
    assert detect_blobs(f, max_area_px=500, min_roundness=0.5).centroids.shape == (0, 2)
    b = detect_blobs(f, min_area_px=1, min_roundness=0.0, drop_border=False)
    assert len(b.centroids) == 4


def test_roi_and_mask():
    c = np.array([[[30.0, 30.0], [90.0, 40.0]]])
    f = next(render_frames(c, size=(128, 64), radius_px=3.0, rng=3))
    b = detect_blobs(f, roi=(60, 10, 60, 50))
    assert len(b.centroids) == 1 and _match(b.centroids, c[0, 1:]).max() < 0.1   # full-frame coordinates
    mask = np.zeros((64, 128), bool)
    mask[20:40, 20:40] = True
    b = detect_blobs(f, mask=mask)
    assert len(b.centroids) == 1 and abs(b.centroids[0, 0] - 90) < 0.1
    with pytest.raises(MocapValueError, match="roi"):
        detect_blobs(f, roi=(100, 0, 60, 10))
    with pytest.raises(MocapValueError, match="mask"):
        detect_blobs(f, mask=np.zeros((3, 3), bool))
    with pytest.raises(MocapValueError, match="grey image"):
        detect_blobs(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(MocapValueError, match="unknown threshold"):
        detect_blobs(f, threshold="bright")


def test_static_reflection_mask_covers_the_reflection_not_the_moving_marker():
    T = 20
    uv = np.stack([np.linspace(20, 100, T), np.full(T, 30.0)], axis=-1)[:, None, :]
    frames = render_video_array(uv, size=(128, 64), reflection=[[60, 50, 4]], rng=0)
    mask = static_reflection_mask(frames)
    assert mask[50, 60] and mask[50, 64]
    assert not mask[30, 20:101].any()
    b = detect_blobs(frames[5], mask=mask)
    assert len(b.centroids) == 1 and abs(b.centroids[0, 1] - 30) < 0.1
    with pytest.raises(MocapValueError, match="no frames"):
        static_reflection_mask([])


def test_background_stats():
    rng = np.random.default_rng(0)
    f = np.clip(rng.normal(40, 3, (200, 200)), 0, 255).astype(np.uint8)
    level, sd = background_stats(f)
    assert level == pytest.approx(40, abs=1) and sd == pytest.approx(3, rel=0.25)
    level, sd = background_stats(f.astype(np.float32))
    assert level == pytest.approx(40, abs=1) and sd == pytest.approx(3, rel=0.25)
