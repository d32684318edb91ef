"""3D marker trajectories: ``markers3d.csv`` (docs/formats.md).

``frame,time_s,marker,x_m,y_m,z_m,residual_px,n_cameras``, one row per frame and
marker (frame-major), NaN coordinates where fewer than two cameras saw the marker.
Files from other systems may leave out ``residual_px`` and ``n_cameras``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from ..core.types import Markers3D  # noqa: F401  (re-exported: the type this module reads and writes)
from ..core.vocabulary import MARKERS3D_COLUMNS, MARKERS3D_SD_COLUMNS
from .tables import check_frame_jumps, first_duplicate, read_csv_checked, tiled_names, write_table

HEADER = ",".join(MARKERS3D_COLUMNS)


def write_markers3d(path, m: Markers3D) -> None:
    """Write ``markers3d.csv`` atomically.

    Parameters
    ----------
    path : path-like
    m : Markers3D
        points (T, M, 3) m, residual (T, M) px, cameras (T, M); one row per frame and marker.
    """
    import pandas as pd

    T, M = m.points_m.shape[:2]
    df = pd.DataFrame({
        "frame": np.repeat(m.frames, M),
        "time_s": np.repeat(m.time_s, M),
        "marker": tiled_names(m.markers, T),
        "x_m": m.points_m[..., 0].ravel(),
        "y_m": m.points_m[..., 1].ravel(),
        "z_m": m.points_m[..., 2].ravel(),
        "residual_px": m.residual_px.ravel(),
        "n_cameras": m.n_cameras.ravel(),
    })
    sd = m.sd_m
    if sd is not None:           # optional columns (docs/formats.md), after the contract's; write_table
        for i, name in enumerate(MARKERS3D_SD_COLUMNS):   # gives them 3 significant digits
            df[name] = sd[..., i].ravel()
    # 1 µm and 1e-4 px resolution; shorter numbers keep 10-minute trials quick to write.
    write_table(path, df, float_format="%.6f")


def read_markers3d(path, *, rate_hz: float | None = None) -> Markers3D:
    """Read ``markers3d.csv``; ``time_s`` may be omitted when ``rate_hz`` is given.

    Parameters
    ----------
    path : path-like
        A ``markers3d.csv`` (formats.md).
    rate_hz : float, optional
        Sampling rate, Hz, for files without ``time_s``.

    Returns
    -------
    Markers3D
        points (T, M, 3) m, residual (T, M) px, cameras (T, M).
    """
    path = Path(path)
    required = ["frame", "marker", "x_m", "y_m", "z_m"] + ([] if rate_hz else ["time_s"])
    df = read_csv_checked(path, required=required,
                          numeric=["time_s", "x_m", "y_m", "z_m", "residual_px", *MARKERS3D_SD_COLUMNS],
                          integer=["frame", "n_cameras"], text=["marker"], header=HEADER)
    check_frame_jumps(path, df["frame"].to_numpy())
    dup = first_duplicate(df, ["frame", "marker"])
    if dup is not None:
        raise InputFileError(path, f"same frame and marker as row {dup[1]}", row=dup[0], field="marker")
    import pandas as pd

    mk_codes, markers = pd.factorize(df["marker"].to_numpy(), sort=False)
    frame = df["frame"].to_numpy()
    f0, T, M = int(frame.min()), int(frame.max() - frame.min()) + 1, len(markers)
    pts = np.full((T, M, 3), np.nan)
    pts[frame - f0, mk_codes] = df[["x_m", "y_m", "z_m"]].to_numpy(float)
    res = np.full((T, M), np.nan)
    ncam = np.full((T, M), -1, dtype=np.int64)
    if "residual_px" in df.columns:
        res[frame - f0, mk_codes] = df["residual_px"].to_numpy(float)
    if "n_cameras" in df.columns:
        ncam[frame - f0, mk_codes] = df["n_cameras"].to_numpy()
    cov = None
    if all(c in df.columns for c in MARKERS3D_SD_COLUMNS):
        sd = np.full((T, M, 3), np.nan)
        sd[frame - f0, mk_codes] = df[list(MARKERS3D_SD_COLUMNS)].to_numpy(float)
        cov = np.zeros((T, M, 3, 3))
        idx3 = np.arange(3)
        cov[..., idx3, idx3] = sd**2
        cov[~np.isfinite(sd).all(axis=-1)] = np.nan
    frames = np.arange(f0, f0 + T)
    if "time_s" in df.columns:
        time = np.full(T, np.nan)
        time[frame - f0] = df["time_s"].to_numpy(float)
        if np.isnan(time).any():
            if not rate_hz:
                raise InputFileError(path, "frames missing from the file; cannot infer their time", field="frame")
            time = np.where(np.isnan(time), frames / rate_hz, time)
    else:
        time = frames / float(rate_hz)
    return Markers3D(frames, time, tuple(map(str, markers)), pts, res, ncam, covariance_m2=cov)
