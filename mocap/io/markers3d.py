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
from .tables import (check_frame_jumps, even_time_rate, first_duplicate, rate_from_time, read_csv_checked, tiled_names,
                     write_table)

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
        points (T, M, 3) m, residual (T, M) px, cameras (T, M); frames ``f0 .. f_last``,
        a frame absent from the file (or with an empty ``time_s``) timed at
        ``t0 + (frame - f0) / rate`` from the times present.

    Raises
    ------
    InputFileError
        No ``time_s`` and no ``rate_hz``; a time that does not increase with the frame or
        differs between rows of one frame; a negative frame number or standard deviation;
        some but not all of the SD columns ``x_sd_m, y_sd_m, z_sd_m``, or one of them empty
        in every row while the others are given.
    """
    return _read(path, rate_hz, check_even=False)[0]


def read_markers3d_input(path, *, rate_hz: float | None = None) -> tuple[Markers3D, float | None]:
    """Read a trial's own ``markers3d.csv`` and the rate of its time column.

    As :func:`read_markers3d`, and ``time_s`` must be evenly spaced
    (:func:`~mocap.io.tables.even_time_rate`, on the frames the file has); absent frames
    get their times at that rate.

    Parameters
    ----------
    path : path-like
    rate_hz : float, optional
        Sampling rate, Hz, for files without ``time_s`` (the rate stated in trial.toml).

    Returns
    -------
    Markers3D
    float or None
        Hz, of the time column (of ``frames / rate_hz`` without one); None for a single frame.
    """
    return _read(path, rate_hz, check_even=True)


def _read(path, rate_hz, *, check_even):
    path = Path(path)
    df = read_csv_checked(path, required=["frame", "marker", "x_m", "y_m", "z_m"],
                          numeric=["time_s", "x_m", "y_m", "z_m", "residual_px", *MARKERS3D_SD_COLUMNS],
                          integer=["frame", "n_cameras"], text=["marker"], header=HEADER)
    if "time_s" not in df.columns and not rate_hz:
        raise InputFileError(path, "missing column: without time_s the rate must be given (rate_hz in "
                                   f"trial.toml); expected header '{HEADER}'", field="time_s")
    neg = df["frame"].to_numpy() < 0
    if neg.any():
        raise InputFileError(path, "negative frame number (frames are sample indices from 0)",
                             row=int(np.flatnonzero(neg)[0]) + 2, field="frame")
    check_frame_jumps(path, df["frame"].to_numpy())
    dup = first_duplicate(df, ["frame", "marker"])
    if dup is not None:
        raise InputFileError(path, f"same frame and marker as row {dup[1]}", row=dup[0], field="marker")
    _check_sd_columns(path, df)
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
    time = None
    if "time_s" in df.columns:
        time = _frame_times(path, df["time_s"].to_numpy(float), frame - f0, frames, rate_hz)
    if time is None:                 # no time_s, or an empty one: the rate given
        time = frames / float(rate_hz)
    present = np.isfinite(time)
    rate = None
    if check_even:
        rate = even_time_rate(path, time[present], frames[present])
    if not present.all():            # absent frames: their frame number's time, from the first present one's
        rate_fill = rate or rate_from_time(time[present], frames[present])
        if rate_fill is None:
            raise InputFileError(path, f"only frame {frames[present][0]} has a time: the times of the other frames "
                                       "cannot be inferred", field="time_s")
        time[~present] = time[present][0] + (frames[~present] - frames[present][0]) / rate_fill
    return Markers3D(frames, time, tuple(map(str, markers)), pts, res, ncam, covariance_m2=cov), rate


def _check_sd_columns(path, df) -> None:
    """Standard deviations are >= 0, and the three SD columns come together: a file with only
    some of them, or with one empty in every row while the others are given, would make every
    sample's SD unknown (it is refused rather than read without uncertainty)."""
    present = [c for c in MARKERS3D_SD_COLUMNS if c in df.columns]
    if 0 < len(present) < len(MARKERS3D_SD_COLUMNS):
        absent = [c for c in MARKERS3D_SD_COLUMNS if c not in present]
        raise InputFileError(path, f"missing column(s) {', '.join(absent)}: the file has {', '.join(present)}; give "
                                   f"all three of {', '.join(MARKERS3D_SD_COLUMNS)} or none", field=absent[0])
    for col in present:
        neg = df[col].to_numpy() < 0
        if neg.any():
            raise InputFileError(path, f"negative standard deviation {df[col].iloc[int(np.flatnonzero(neg)[0])]:g}, "
                                       "expected >= 0 m", row=int(np.flatnonzero(neg)[0]) + 2, field=col)
    if len(present) == len(MARKERS3D_SD_COLUMNS):
        empty = [c for c in present if df[c].isna().all()]
        if 0 < len(empty) < len(present):
            given = ", ".join(c for c in present if c not in empty)
            raise InputFileError(path, f"empty in every row while {given} are given: give all three "
                                       f"{', '.join(MARKERS3D_SD_COLUMNS)} or leave them out", field=empty[0])


def _frame_times(path, t_rows, index, frames, rate_hz):
    """Time of every frame from the rows' ``time_s``, shape (T,) s: NaN for a frame absent
    from the file or whose rows leave ``time_s`` empty; None when no row has a time and
    ``rate_hz`` is given.

    Rows of the same frame must give the same time, and time must increase with the frame
    number.
    """
    time = np.full(frames.size, np.nan)
    given = np.isfinite(t_rows)
    _, first = np.unique(index[given], return_index=True)     # the first row of a frame sets its time
    time[index[given][first]] = t_rows[given][first]
    differ = given & (t_rows != time[index])
    if differ.any():
        i = int(np.flatnonzero(differ)[0])
        raise InputFileError(path, f"time {t_rows[i]:.9g} s differs from {time[index[i]]:.9g} s in an earlier row "
                                   f"of frame {frames[index[i]]}", row=i + 2, field="time_s")
    present = np.isfinite(time)
    tp, fp = time[present], frames[present]
    if tp.size == 0:
        if rate_hz:
            return None
        raise InputFileError(path, "empty in every row: expected times in seconds, or no time_s column and "
                                   "the rate given (rate_hz in trial.toml)", field="time_s")
    back = np.flatnonzero(np.diff(tp) <= 0)
    if back.size:
        k = int(back[0])
        row = int(np.flatnonzero(index == fp[k + 1] - frames[0])[0]) + 2
        raise InputFileError(path, f"time {tp[k + 1]:.9g} s at frame {fp[k + 1]} is not after {tp[k]:.9g} s at frame "
                                   f"{fp[k]}: time must increase with the frame number", row=row, field="time_s")
    return time
