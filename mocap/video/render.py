"""Synthetic camera frames: blurred bright discs (reflective markers) on a noisy background.

Pure: plain arrays in, ``uint8`` frames out, no files (:mod:`mocap.io.video` writes them), so
:mod:`mocap.synth` and the tests can render any projected tracks.

Image model, per pixel ``x`` (pixel centres at integer coordinates, the OpenCV convention,
origin upper-left, v down)::

    I(x) = background_level + noise_sd · n(x) + contrast · Σ_m  D(|x - c_m|; radius_px, σ_eff)

where ``D(r; R, σ)`` is the uniform disc of radius ``R`` convolved with an isotropic Gaussian of
SD ``σ``, evaluated exactly: the probability that a 2D Gaussian centred at distance ``r`` from
the disc centre falls inside it, i.e. the non-central chi-square CDF
``chndtr(R²/σ², 2, r²/σ²)``. ``σ_eff² = blur_sigma_px² + 1/12`` adds the box of the pixel's
area, so each value approximates the light collected by the pixel. The profile is radially
symmetric and smooth (its spectrum falls like ``exp(-2π²σ² f²)``), so the intensity centroid of
the sampled disc equals ``c_m`` to well below 1e-3 px for ``blur_sigma_px >= 0.7`` when the
disc does not touch the image border; ``uint8`` rounding leaves < 0.005 px, and the noise sets
the real error of a detector (with the defaults, :func:`mocap.video.detect.detect_blobs` is within
0.01-0.02 px median, < 0.05 px worst case). Values are rounded (half up) and clipped to
``[0, 255]`` (a peak above 255 saturates, flat-topped but still symmetric).
"""

from __future__ import annotations

from typing import Iterator

import numpy as np
from scipy.special import chndtr

from mocap.core.errors import MocapValueError

#: Default image size (width, height), pixels: the lab cameras.
DEFAULT_SIZE_PX = (1280, 1024)


def disc_profile(r_px, *, radius_px, blur_sigma_px: float) -> np.ndarray:
    """Blurred-disc intensity at distance ``r_px`` from the centre, in ``[0, 1]``.

    Parameters
    ----------
    r_px : array_like
        Distances, pixels.
    radius_px : float or array_like broadcastable with ``r_px``
        Disc radius, pixels (> 0).
    blur_sigma_px : float
        SD of the Gaussian blur, pixels (> 0; the pixel box is *not* added here).

    Returns
    -------
    ndarray, the broadcast shape
    """
    r = np.asarray(r_px, dtype=float)
    s2 = float(blur_sigma_px) ** 2
    R = np.asarray(radius_px, dtype=float)
    return chndtr(R * R / s2, 2.0, r * r / s2)


def _patch_half(radius_px: float, sigma_px: float) -> int:
    """Half width of the square patch that holds a disc to < 1e-4 of its contrast."""
    return int(np.ceil(radius_px + 4.5 * sigma_px)) + 1


def _stamp(frame, centres, amplitudes, radii, *, sigma_px):
    """Add blurred discs to ``frame`` (H, W) float32 in place.

    ``centres`` (K, 2) pixels, ``amplitudes`` (K,) grey levels, ``radii`` (K,) pixels.
    Vectorised over discs: one (K, S, S) patch stack, clipped to the image, accumulated with
    ``np.add.at`` (so overlapping discs add up).
    """
    if len(centres) == 0:
        return
    H, W = frame.shape
    h = _patch_half(float(np.max(radii)), sigma_px)
    off = np.arange(-h, h + 1)
    base = np.floor(centres + 0.5).astype(np.int64)                      # nearest pixel (K, 2)
    xs = base[:, 0, None] + off[None, :]                                  # (K, S)
    ys = base[:, 1, None] + off[None, :]
    dx = xs - centres[:, 0, None]
    dy = ys - centres[:, 1, None]
    r = np.sqrt(dx[:, None, :] ** 2 + dy[:, :, None] ** 2)               # (K, S, S) rows = y
    val = amplitudes[:, None, None] * disc_profile(r, radius_px=radii[:, None, None], blur_sigma_px=sigma_px)
    X = np.broadcast_to(xs[:, None, :], val.shape)
    Y = np.broadcast_to(ys[:, :, None], val.shape)
    inside = (X >= 0) & (X < W) & (Y >= 0) & (Y < H)
    np.add.at(frame, (Y[inside], X[inside]), val[inside].astype(np.float32))


def render_frames(
    uv,
    *,
    size=DEFAULT_SIZE_PX,
    radius_px: float = 4.0,
    blur_sigma_px: float = 1.0,
    contrast: float = 200.0,
    background_level: float = 20.0,
    noise_sd: float = 2.0,
    visible=None,
    reflection=None,
    reflection_level: float = 230.0,
    rng=None,
) -> Iterator[np.ndarray]:
    """Render one camera's marker tracks as grey frames, one at a time.

    Parameters
    ----------
    uv : array_like, shape (T, M, 2)
        Projected marker centres, pixels (origin upper-left, v down, pixel centres at
        integer coordinates); NaN = not drawn.
    size : (int, int)
        Image (width, height), pixels.
    radius_px : float or array_like, shape (M,) or (T, M)
        Marker disc radius, pixels (per marker and frame, e.g. shrinking with depth).
    blur_sigma_px : float
        SD of the optical blur, pixels (>= 0.5 keeps the centroid unbiased).
    contrast : float
        Grey levels a marker adds at its centre (plateau of the disc).
    background_level : float
        Mean grey level of the background.
    noise_sd : float
        SD of the independent Gaussian noise of every pixel and frame, grey levels (drawn
        through a 65536-level quantile table, tails cut at 4.3 SD).
    visible : array_like of bool, shape (T, M), optional
        False = occluded in this frame (not drawn). Default: every finite ``uv``.
    reflection : array_like, shape (K, 3), optional
        Static reflections ``(u_px, v_px, radius_px)``: discs drawn in every frame at
        ``reflection_level`` above the background, with the same blur.
    reflection_level : float
        Contrast of the reflections, grey levels.
    rng : numpy.random.Generator or int, optional
        Noise source (a seed gives reproducible frames).

    Yields
    ------
    frame : ndarray of uint8, shape (H, W)
        ``T`` frames.

    Raises
    ------
    MocapValueError
        Bad shapes or non-positive sizes.

    Examples
    --------
    >>> frames = np.stack(list(render_frames(uv, size=(320, 240), rng=0)))   # doctest: +SKIP
    """
    uv = np.asarray(uv, dtype=float)
    if uv.ndim != 3 or uv.shape[-1] != 2:
        raise MocapValueError(f"uv must be (T, M, 2) pixels for one camera, got shape {uv.shape}")
    W, H = (int(s) for s in size)
    if W <= 0 or H <= 0:
        raise MocapValueError(f"image size must be positive (width, height), got {size}")
    T, M, _ = uv.shape
    try:
        radii = np.broadcast_to(np.asarray(radius_px, dtype=float), (T, M))
    except ValueError:
        raise MocapValueError(f"radius_px must be a number or (M,) or (T, M) = {(T, M)} values, "
                              f"got shape {np.shape(radius_px)}") from None
    if not np.all(radii > 0) or not blur_sigma_px > 0:
        raise MocapValueError(f"radius_px and blur_sigma_px must be > 0, got {radius_px}, {blur_sigma_px}")
    vis = np.isfinite(uv).all(axis=-1)
    if visible is not None:
        visible = np.asarray(visible, dtype=bool)
        if visible.shape != (T, M):
            raise MocapValueError(f"visible must be (T, M) = {(T, M)}, got {visible.shape}")
        vis &= visible
    refl = np.zeros((0, 3)) if reflection is None else np.atleast_2d(np.asarray(reflection, dtype=float))
    if refl.ndim != 2 or refl.shape[1] != 3:
        raise MocapValueError(f"reflection must be (K, 3) rows of (u_px, v_px, radius_px), got {refl.shape}")
    rng = np.random.default_rng(rng)
    sigma = float(np.sqrt(blur_sigma_px ** 2 + 1.0 / 12.0))

    # The static part (background level + reflections) is rendered once.
    static = np.full((H, W), background_level, dtype=np.float32)
    if len(refl):
        if not np.all(refl[:, 2] > 0):
            raise MocapValueError("reflection radii must be > 0")
        _stamp(static, refl[:, :2], np.full(len(refl), float(reflection_level)), refl[:, 2], sigma_px=sigma)
    amp = np.full(M, float(contrast))
    static += np.float32(0.5)                       # round half up by truncation below
    table = _gaussian_table() * np.float32(noise_sd)
    for t in range(T):
        if noise_sd > 0:
            frame = np.take(table, rng.integers(0, table.size, (H, W), dtype=np.uint16))
            frame += static
        else:
            frame = static.copy()
        _stamp(frame, uv[t, vis[t]], amp[vis[t]], radii[t, vis[t]], sigma_px=sigma)
        np.clip(frame, 0, 255, out=frame)
        yield frame.astype(np.uint8)


def _gaussian_table() -> np.ndarray:
    """Standard normal quantiles at the 65536 mid-probabilities (float32).

    Indexing it with uniform ``uint16`` draws gives Gaussian noise (tails cut at 4.3 σ) about
    four times faster than ``Generator.standard_normal``: the noise of a 1280 x 1024 frame
    then costs ~5 ms instead of ~15-20 ms.
    """
    global _TABLE
    if _TABLE is None:
        from scipy.special import ndtri

        _TABLE = ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)
    return _TABLE


_TABLE = None


def render_video_array(uv, **options) -> np.ndarray:
    """All frames of :func:`render_frames` stacked, shape (T, H, W) uint8 (small clips only)."""
    W, H = options.get("size", DEFAULT_SIZE_PX)
    frames = list(render_frames(uv, **options))
    return np.stack(frames) if frames else np.zeros((0, int(H), int(W)), np.uint8)
