"""Bright-blob detection in one grey frame: threshold, connected components, sub-pixel centroids.

Pure (arrays in, arrays out). One frame costs a threshold, a connected-components pass
(:func:`cv2.connectedComponents`) and array work proportional to the number of bright
pixels: every per-blob figure comes from ``np.bincount`` over the blob pixels' labels, never a
Python loop over blobs or pixels.

Centroid
    Intensity-weighted mean of the pixel coordinates (pixel centres at integer coordinates,
    the OpenCV convention; origin upper-left, v down), with weights ``I - background`` over the
    blob's pixels *grown by* ``margin_px`` (so the blurred edge below the threshold is included
    and the weighted function is the whole smooth spot, not a truncated one). Weights are not
    clipped at zero, so background noise averages out instead of pulling the centroid towards
    the patch centre. ``background`` is the median grey level of the frame (or ROI) unless
    given; with ``threshold="adaptive"`` it is the local mean (the same box as the
    threshold's), which follows illumination gradients. Pixels under ``mask`` are left out of
    both the blob and its weights.
Roundness
    ``sqrt(λ_min / λ_max)`` of the covariance of the blob's pixel coordinates (each pixel taken
    as a unit square, +1/12 px² per axis): 1 for a disc, 0.5 for a 2 × 1 px blob, → 0 for a line.
Threshold (``threshold=``)
    ``"auto"`` (default): ``background + max(6 · noise SD, min_contrast)``, the background the
    median of a sub-sample of the frame, the noise SD from its neighbouring-pixel differences; ``"otsu"``: Otsu's level
    (poor when the blobs cover a tiny share of the frame; for well-exposed images);
    ``"adaptive"``: a pixel is bright when it exceeds the mean of its ``adaptive_block_px``
    neighbourhood by ``adaptive_offset`` (uneven illumination); a number: a fixed grey level
    (in the frame's units). Blobs are pixels strictly above the level, 8-connected.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from mocap.core.errors import MocapValueError

#: Default minimum contrast of a blob over the background, on a 0-255 scale.
MIN_CONTRAST_8BIT = 20.0


class Blobs(NamedTuple):
    """Blobs found in one frame (K of them); unpacks as ``centroids, areas, roundness, peak``.

    Attributes
    ----------
    centroids : ndarray, shape (K, 2)
        ``(u, v)`` pixels, full-frame coordinates (ROI offset added back).
    areas : ndarray of int, shape (K,)
        Pixels above the threshold.
    roundness : ndarray, shape (K,)
        See the module notes, in (0, 1].
    peak : ndarray, shape (K,)
        Brightest grey level of the blob.
    """

    centroids: np.ndarray
    areas: np.ndarray
    roundness: np.ndarray
    peak: np.ndarray


def _empty() -> Blobs:
    return Blobs(np.zeros((0, 2)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))


def full_scale(frame) -> float:
    """Full-scale grey level of a frame: 255 (uint8), 65535 (uint16), else 255 or 1.

    Float frames are taken on the 0-255 scale unless their maximum is at most 1.
    """
    if frame.dtype == np.uint8:
        return 255.0
    if frame.dtype == np.uint16:
        return 65535.0
    return 1.0 if float(np.nanmax(frame)) <= 1.0 else 255.0


def _check_frame(frame) -> np.ndarray:
    a = np.asarray(frame)
    if a.ndim != 2:
        raise MocapValueError(f"a frame must be one grey image (H, W), got shape {a.shape}; "
                              "convert colour frames to grey first")
    if a.dtype not in (np.uint8, np.uint16):
        a = a.astype(np.float32, copy=False)
    return a


def background_stats(frame, *, step: int = 4) -> tuple[float, float]:
    """Robust background level and noise SD of a frame from a sub-sample.

    Parameters
    ----------
    frame : ndarray, shape (H, W)
    step : int
        Every ``step``-th row and column is used.

    Returns
    -------
    level : float
        Median grey level.
    noise_sd : float
        ``1.4826 · median(|d|) / √2`` of the differences ``d`` between horizontally adjacent
        pixels: insensitive to smooth illumination gradients and to the few bright blobs.
        Integer frames with a result of 0 get 0.5 (quantisation).
    """
    a = np.asarray(frame)
    rows = a[::step]
    sub = rows[:, ::step].ravel()
    n = (a.shape[1] - 1) // step * step
    if a.dtype == np.uint8:
        # Histogram medians: a few hundred microseconds less than sorting.
        counts = np.bincount(sub, minlength=256)
        med = float(np.searchsorted(np.cumsum(counts), 0.5 * sub.size))
        d = np.abs(rows[:, 1:n + 1:step].astype(np.int16) - rows[:, 0:n:step]).ravel()
        dc = np.bincount(d, minlength=256)
        mad = float(np.searchsorted(np.cumsum(dc), 0.5 * d.size)) if d.size else 0.0
    else:
        med = float(np.median(sub.astype(np.float32)))
        d = np.abs(rows[:, 1:n + 1:step].astype(np.float32) - rows[:, 0:n:step]).ravel()
        mad = float(np.median(d)) if d.size else 0.0
    sd = 1.4826 * mad / np.sqrt(2.0)
    if sd == 0 and a.dtype.kind in "ui":
        sd = 0.5
    return med, sd


def _level(a, threshold, background, noise_sd, min_contrast):
    """Fixed threshold level for ``threshold`` in {"auto", number}."""
    if isinstance(threshold, str):
        return background + max(6.0 * noise_sd, min_contrast)
    return float(threshold)


def bright_pixels(frame, *, threshold="auto", min_contrast=None, adaptive_block_px: int = 51,
                  adaptive_offset=None, background=None) -> tuple[np.ndarray, float]:
    """Binary image of the pixels above the threshold (see the module notes).

    Parameters
    ----------
    frame : ndarray, shape (H, W), uint8, uint16 or float
    threshold : {"auto", "otsu", "adaptive"} or float
    min_contrast : float, optional
        Least blob contrast over the background for ``"auto"`` (and the default
        ``adaptive_offset``), frame units. Default: 20/255 of full scale.
    adaptive_block_px : int
        Odd neighbourhood size for ``"adaptive"``; several blob diameters.
    adaptive_offset : float, optional
        Frame units above the local mean, for ``"adaptive"``.
    background : float, optional
        Background level; default the frame's median (sub-sampled).

    Returns
    -------
    binary : ndarray of uint8, shape (H, W)
        255 where bright.
    background : float or ndarray (H, W)
        The background level used (for the centroid weights): the local mean image for
        ``"adaptive"`` unless ``background`` was given.
    """
    import cv2

    a = _check_frame(frame)
    scale = full_scale(a)
    if min_contrast is None:
        min_contrast = MIN_CONTRAST_8BIT / 255.0 * scale
    bg, sd = background_stats(a)
    if background is not None:
        bg = float(background)
    if isinstance(threshold, str) and threshold not in ("auto", "otsu", "adaptive"):
        raise MocapValueError(f"unknown threshold {threshold!r}; expected 'auto', 'otsu', 'adaptive' or a number")
    if threshold is None:
        threshold = "auto"
    if threshold in ("otsu", "adaptive"):
        a8 = a if a.dtype == np.uint8 else cv2.convertScaleAbs(a, alpha=255.0 / scale)
        if threshold == "otsu":
            level8, _ = cv2.threshold(a8, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
            level = level8 * scale / 255.0
        else:
            block = int(adaptive_block_px) | 1
            if block < 3:
                raise MocapValueError(f"adaptive_block_px must be >= 3, got {adaptive_block_px}")
            off = max(6.0 * sd, min_contrast) if adaptive_offset is None else float(adaptive_offset)
            binary = cv2.adaptiveThreshold(a8, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY, block,
                                           -off * 255.0 / scale)
            if background is None:
                # The local mean is the background of the centroid weights (follows gradients).
                bg = cv2.boxFilter(a.astype(np.float32, copy=False), cv2.CV_32F, (block, block),
                                   borderType=cv2.BORDER_REPLICATE)
            return binary, bg
    else:
        level = _level(a, threshold, bg, sd, min_contrast)
    if a.dtype == np.uint8:
        if level >= 255:
            return np.zeros(a.shape, np.uint8), bg
        _, binary = cv2.threshold(a, int(np.floor(level)), 255, cv2.THRESH_BINARY)
    else:
        binary = (a > level).view(np.uint8) * np.uint8(255)
    return binary, bg


def detect_blobs(
    frame,
    *,
    threshold="auto",
    min_area_px: int = 3,
    max_area_px: int = 5000,
    min_roundness: float = 0.5,
    roi=None,
    mask=None,
    background=None,
    min_contrast=None,
    margin_px: int = 2,
    drop_border: bool = True,
    adaptive_block_px: int = 51,
    adaptive_offset=None,
) -> Blobs:
    """Find bright round blobs in one frame and their sub-pixel centroids.

    Parameters
    ----------
    frame : array_like, shape (H, W)
        Grey image: uint8, uint16 or float.
    threshold : {"auto", "otsu", "adaptive"} or float or None
        How bright pixels are chosen (module notes); None = "auto".
    min_area_px, max_area_px : int
        Limits on the pixels above the threshold.
    min_roundness : float
        Least roundness kept (module notes), 0 keeps every shape.
    roi : (x, y, width, height), optional
        Region of interest, pixels; blobs are searched there only.
    mask : array_like of bool, shape (H, W), optional
        True = pixels ignored (e.g. static reflections, see :func:`static_reflection_mask`).
    background : float, optional
        Background level for the weights and the ``"auto"`` threshold; default the median
        of the frame (or ROI).
    min_contrast : float, optional
        See :func:`bright_pixels`.
    margin_px : int
        Pixels by which each blob is grown for the centroid weights.
    drop_border : bool
        Drop blobs whose grown region leaves the frame or ROI (their centroid would be
        biased towards the inside).
    adaptive_block_px, adaptive_offset
        See :func:`bright_pixels`.

    Returns
    -------
    Blobs
        ``(centroids (K, 2), areas (K,), roundness (K,), peak (K,))``, in raster order of
        the blobs' first pixel; K = 0 on a frame with no blob (empty arrays, no error).
    """
    import cv2

    a = _check_frame(frame)
    H0, W0 = a.shape
    x0 = y0 = 0
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != a.shape:
            raise MocapValueError(f"mask must have the frame's shape {a.shape}, got {mask.shape}")
    if roi is not None:
        x0, y0, w, h = (int(round(v)) for v in roi)
        if w <= 0 or h <= 0 or x0 < 0 or y0 < 0 or x0 + w > W0 or y0 + h > H0:
            raise MocapValueError(f"roi (x, y, width, height) = {tuple(roi)} is not inside the {W0} x {H0} frame")
        a = a[y0:y0 + h, x0:x0 + w]
        if mask is not None:
            mask = mask[y0:y0 + h, x0:x0 + w]
    H, W = a.shape
    binary, bg = bright_pixels(a, threshold=threshold, min_contrast=min_contrast, background=background,
                               adaptive_block_px=adaptive_block_px, adaptive_offset=adaptive_offset)
    keep_px = None
    if mask is not None and mask.any():
        keep_px = np.logical_not(mask)
        binary = cv2.bitwise_and(binary, binary, mask=keep_px.view(np.uint8))
    # Labels only (the per-blob statistics below come from the bright pixels alone, several
    # times cheaper than connectedComponentsWithStats on a mostly dark frame).
    n, labels = cv2.connectedComponents(binary, connectivity=8, ltype=cv2.CV_32S)
    if n <= 1:
        return _empty()
    pts = cv2.findNonZero(binary).reshape(-1, 2).astype(np.int64)      # (N, 2) x, y
    lab0 = labels[pts[:, 1], pts[:, 0]] - 1                            # 0 .. n-2
    area = np.bincount(lab0, minlength=n - 1)
    ok = (area >= min_area_px) & (area <= max_area_px)
    if drop_border:
        m = int(margin_px)
        lo_x = np.full(n - 1, W)
        lo_y = np.full(n - 1, H)
        hi_x = np.full(n - 1, -1)
        hi_y = np.full(n - 1, -1)
        np.minimum.at(lo_x, lab0, pts[:, 0])
        np.minimum.at(lo_y, lab0, pts[:, 1])
        np.maximum.at(hi_x, lab0, pts[:, 0])
        np.maximum.at(hi_y, lab0, pts[:, 1])
        ok &= (lo_x - m >= 0) & (lo_y - m >= 0) & (hi_x + m < W) & (hi_y + m < H)
    if not ok.any():
        return _empty()
    # Relabel the kept components 0..K-1 (-1 = rejected).
    newid = np.full(n - 1, -1, dtype=np.int64)
    newid[ok] = np.arange(int(ok.sum()))
    K = int(ok.sum())
    lab = newid[lab0]
    sel = lab >= 0
    pts, lab = pts[sel], lab[sel]
    px, py = pts[:, 0].astype(float), pts[:, 1].astype(float)

    # Roundness from the second moments of the blob pixels.
    cnt = np.bincount(lab, minlength=K).astype(float)
    mx = np.bincount(lab, px, K) / cnt
    my = np.bincount(lab, py, K) / cnt
    sxx = np.bincount(lab, px * px, K) / cnt - mx * mx + 1.0 / 12.0
    syy = np.bincount(lab, py * py, K) / cnt - my * my + 1.0 / 12.0
    sxy = np.bincount(lab, px * py, K) / cnt - mx * my
    half_tr = 0.5 * (sxx + syy)
    disc = np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
    lmax, lmin = half_tr + disc, np.maximum(half_tr - disc, 0.0)
    roundness = np.sqrt(lmin / lmax)

    # Peak grey level.
    vals = a[pts[:, 1], pts[:, 0]].astype(float)
    peak = np.full(K, -np.inf)
    np.maximum.at(peak, lab, vals)

    # Grow every blob by margin_px (square neighbourhood) for the weights.
    m = int(margin_px)
    if m > 0:
        oy, ox = np.mgrid[-m:m + 1, -m:m + 1]
        gx = (pts[:, 0, None] + ox.ravel()[None, :]).ravel()
        gy = (pts[:, 1, None] + oy.ravel()[None, :]).ravel()
        glab = np.repeat(lab, ox.size)
        inside = (gx >= 0) & (gx < W) & (gy >= 0) & (gy < H)
        gx, gy, glab = gx[inside], gy[inside], glab[inside]
        lin = gy * W + gx
        order = np.lexsort((glab, lin))               # per pixel, the lowest blob label wins
        lin, glab = lin[order], glab[order]
        first = np.ones(lin.size, dtype=bool)
        first[1:] = lin[1:] != lin[:-1]
        lin, glab = lin[first], glab[first]
        gy, gx = np.divmod(lin, W)
        if keep_px is not None:
            k = keep_px[gy, gx]
            gx, gy, glab = gx[k], gy[k], glab[k]
    else:
        gx, gy, glab = pts[:, 0], pts[:, 1], lab
    w = a[gy, gx].astype(float) - (bg[gy, gx] if isinstance(bg, np.ndarray) else bg)
    sw = np.bincount(glab, w, K)
    with np.errstate(invalid="ignore", divide="ignore"):
        cu = np.bincount(glab, w * gx, K) / sw
        cv = np.bincount(glab, w * gy, K) / sw
    good = (sw > 0) & (roundness >= min_roundness)
    cent = np.stack([cu + x0, cv + y0], axis=1)
    return Blobs(cent[good], area[ok][good], roundness[good], peak[good])


def static_reflection_mask(frames, *, threshold="auto", min_fraction: float = 0.8, dilate_px: int = 3,
                           min_contrast=None, background=None) -> np.ndarray:
    """Pixels bright in most frames: static reflections to ignore when detecting markers.

    Parameters
    ----------
    frames : iterable of ndarray (H, W) or ndarray (N, H, W)
        A sample of the video (e.g. 20-50 frames spread over the recording). A marker that
        stays still for more than ``min_fraction`` of the sample is masked too: sample
        frames from the whole recording.
    threshold, min_contrast, background
        As for :func:`detect_blobs`.
    min_fraction : float
        Share of the frames in which a pixel must be bright, in (0, 1].
    dilate_px : int
        Grow the mask by this many pixels (a reflection's blurred rim).

    Returns
    -------
    mask : ndarray of bool, shape (H, W)
        True = ignore.

    Raises
    ------
    MocapValueError
        No frames, or frames of different sizes.
    """

    if not 0 < min_fraction <= 1:
        raise MocapValueError(f"min_fraction must be in (0, 1], got {min_fraction}")
    count = None
    n = 0
    for f in frames:
        binary, _ = bright_pixels(f, threshold=threshold, min_contrast=min_contrast, background=background)
        if count is None:
            count = np.zeros(binary.shape, np.int32)
        elif binary.shape != count.shape:
            raise MocapValueError(f"frames of different sizes: {binary.shape} after {count.shape}")
        count += binary > 0
        n += 1
    if count is None:
        raise MocapValueError("no frames to build a static-reflection mask from")
    return static_reflection_mask_from_counts(count, n, min_fraction=min_fraction, dilate_px=dilate_px)


def static_reflection_mask_from_counts(count, n_frames: int, *, min_fraction: float = 0.8,
                                       dilate_px: int = 3) -> np.ndarray:
    """:func:`static_reflection_mask` from per-pixel counts of bright frames (accumulated
    by the caller during its own pass over a video).

    Parameters
    ----------
    count : ndarray of int, shape (H, W)
        In how many of ``n_frames`` frames each pixel was bright.
    n_frames : int

    Returns
    -------
    mask : ndarray of bool, shape (H, W)
    """
    import cv2

    mask = (np.asarray(count) >= np.ceil(min_fraction * n_frames)).astype(np.uint8)
    if dilate_px > 0 and mask.any():
        d = int(dilate_px)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * d + 1, 2 * d + 1))
        mask = cv2.dilate(mask, kernel)
    return mask.astype(bool)
