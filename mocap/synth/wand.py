"""A synthetic wand-only calibration: a wand waved through the volume, axis points, no cube.

:func:`make_wand_calibration` draws, for a session's true cameras, ``n_frames`` wand poses
(midpoint uniform in the capture box, direction uniform on the sphere), projects both ends
(distortion included), adds Gaussian pixel noise, and hides an end where it falls outside an
image or at random (``dropout``). The lab frame's axis points are an L-frame on the floor:
its corner at ``(0.5, 0.5, 0)`` below the volume's centre (``[frame] origin_m``), a point
0.4 m along +x and one along +y (``axes = "origin,+x,+y"``), each
digitised in ``axis_frames`` frames of the static L-frame with the same pixel noise (the
reader averages them). :func:`write_wand_calibration` writes them as a
calibration folder in the wand-only layout of docs/formats.md (``wand_xypts.csv``,
``axis_xypts.csv``, ``calib.toml``; no ``object.csv``). Random numbers come from
``numpy.random.default_rng([seed, WAND_STREAM])``: the session's own streams are untouched.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mocap.core.errors import MocapValueError

#: Second entropy word of the wand's random stream (the session uses ``seed`` alone).
WAND_STREAM = 25
#: Capture box the wand's midpoint is drawn in (lab frame, metres): low and high corners.
WAND_BOX_M = ((0.0, 0.0, 0.1), (1.0, 1.0, 1.2))
#: The L-frame's points (origin, +x, +y), metres, and their axes.
AXIS_POINTS_M = ((0.5, 0.5, 0.0), (0.9, 0.5, 0.0), (0.5, 0.9, 0.0))
AXIS_NAMES = "origin,+x,+y"


@dataclass(frozen=True, eq=False)
class SyntheticWand:
    """A wand-only calibration's observations and truth.

    Attributes
    ----------
    length_m : float
    ends_m : ndarray, shape (T, 2, 3)
        True wand ends.
    uv_px : ndarray, shape (C, T, 2, 2)
        Noisy pixels, NaN where hidden.
    axis_points_m : ndarray, shape (K, 3)
    axis_uv_px : ndarray, shape (C, F, K, 2)
        F digitised frames of the K axis points.
    axes : str
    pixel_noise_px : float
    image_size_px : (int, int)
    """

    length_m: float
    ends_m: np.ndarray
    uv_px: np.ndarray
    axis_points_m: np.ndarray
    axis_uv_px: np.ndarray
    axes: str
    pixel_noise_px: float
    image_size_px: tuple


def make_wand_calibration(cameras, *, seed: int = 0, n_frames: int = 2000, length_m: float = 0.5,
                          pixel_noise_px: float = 0.5, dropout: float = 0.05, box_m=WAND_BOX_M,
                          axis_frames: int = 20) -> SyntheticWand:
    """Wand frames and axis points for the true ``cameras`` (:class:`mocap.synth.lab.SyntheticCameras`).

    Parameters
    ----------
    cameras : SyntheticCameras
    seed : int
    n_frames : int
    length_m : float
        Distance between the wand's two ends.
    pixel_noise_px : float
        SD of the Gaussian noise per pixel axis.
    dropout : float
        Share of ends hidden at random per camera (0 <= dropout < 0.5).
    box_m : ((3,), (3,))
        Low and high corners of the midpoints' box.
    axis_frames : int
        Frames of the static L-frame digitised, each with its own noise.

    Returns
    -------
    SyntheticWand
    """
    if int(n_frames) != n_frames or n_frames < 20:
        raise MocapValueError(f"wand frames: expected an integer of at least 20, got {n_frames}")
    if not length_m > 0 or not pixel_noise_px >= 0 or not 0 <= dropout < 0.5:
        raise MocapValueError(f"wand: length_m > 0, pixel_noise_px >= 0 and 0 <= dropout < 0.5 expected, got "
                              f"{length_m}, {pixel_noise_px}, {dropout}")
    rng = np.random.default_rng([int(seed), WAND_STREAM])
    pose_rng, noise_rng, drop_rng, axis_rng = rng.spawn(4)
    lo, hi = (np.asarray(b, dtype=float) for b in box_m)
    mid = lo + (hi - lo) * pose_rng.random((int(n_frames), 3))
    d = pose_rng.normal(size=(int(n_frames), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ends = np.stack([mid - 0.5 * length_m * d, mid + 0.5 * length_m * d], axis=1)    # (T, 2, 3)
    uv_true = cameras.project(ends)                                                  # (C, T, 2, 2)
    w, h = cameras.image_size_px
    inside = ((uv_true[..., 0] >= 0) & (uv_true[..., 0] <= w - 1) & (uv_true[..., 1] >= 0)
              & (uv_true[..., 1] <= h - 1) & (cameras.depth_m(ends) > 0.1))
    uv = uv_true + noise_rng.normal(size=uv_true.shape) * pixel_noise_px
    hidden = ~inside | (drop_rng.random(inside.shape) < dropout)
    uv[hidden] = np.nan
    axis_X = np.array(AXIS_POINTS_M, dtype=float)
    if int(axis_frames) != axis_frames or axis_frames < 1:
        raise MocapValueError(f"axis_frames: expected a positive integer, got {axis_frames}")
    axis_uv = cameras.project(axis_X)[:, None] + axis_rng.normal(
        size=(cameras.n_cameras, int(axis_frames), len(axis_X), 2)) * pixel_noise_px
    return SyntheticWand(length_m=float(length_m), ends_m=ends, uv_px=uv, axis_points_m=axis_X, axis_uv_px=axis_uv,
                         axes=AXIS_NAMES, pixel_noise_px=float(pixel_noise_px), image_size_px=(int(w), int(h)))


def xypts_frame(uv):
    """DLTdv/Argus xypts table of observations (C, T, P, 2): columns ``pt{p}_cam{c}_X/Y``, one row per frame."""
    import pandas as pd

    C, T, P = uv.shape[:3]
    cols = {}
    for p in range(P):
        for c in range(C):
            cols[f"pt{p + 1}_cam{c + 1}_X"] = uv[c, :, p, 0]
            cols[f"pt{p + 1}_cam{c + 1}_Y"] = uv[c, :, p, 1]
    return pd.DataFrame(cols)


def calib_toml(wand: SyntheticWand) -> str:
    """The ``calib.toml`` text of a wand-only calibration folder."""
    w, h = wand.image_size_px
    return ("# Synthetic wand-only calibration written by mocap.synth (docs/calibration.md, wand alone)\n"
            "[wand]\n"
            f"length_m = {wand.length_m!r}\n"
            "\n[cameras]\n"
            f"image_size_px = [{w}, {h}]\n"
            "\n[frame]\n"
            f'axes = "{wand.axes}"\n'
            f"origin_m = [{', '.join(repr(float(v)) for v in wand.axis_points_m[0])}]\n")


def write_wand_calibration(wand: SyntheticWand, calib_dir, *, truth_dir=None) -> list:
    """Write ``wand_xypts.csv``, ``axis_xypts.csv`` and ``calib.toml`` to ``calib_dir`` (and the truth).

    Returns
    -------
    list of Path
        The files written.
    """
    import json

    from mocap.io.atomic import atomic_write, write_text_atomic

    calib = Path(calib_dir)
    calib.mkdir(parents=True, exist_ok=True)
    written = []
    for name, df in (("wand_xypts.csv", xypts_frame(wand.uv_px)),
                     ("axis_xypts.csv", xypts_frame(wand.axis_uv_px))):
        with atomic_write(calib / name) as f:
            df.to_csv(f, index=False, float_format="%.6f", na_rep="NaN")
        written.append(calib / name)
    write_text_atomic(calib / "calib.toml", calib_toml(wand))
    written.append(calib / "calib.toml")
    if truth_dir is not None:
        truth = Path(truth_dir)
        truth.mkdir(parents=True, exist_ok=True)
        write_text_atomic(truth / "wand.json", json.dumps({
            "format": "mocap.synth.wand/1", "length_m": wand.length_m, "pixel_noise_px": wand.pixel_noise_px,
            "axes": wand.axes, "axis_points_m": wand.axis_points_m.tolist(), "n_frames": int(wand.ends_m.shape[0]),
            "ends_m": wand.ends_m.tolist()}, indent=1) + "\n")
        written.append(truth / "wand.json")
    return written
