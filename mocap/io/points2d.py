"""2D marker observations: the long ``points2d.csv`` and DLTdv/Argus ``xypts.csv``.

Long format (docs/formats.md): ``frame,camera,marker,u_px,v_px``, one row per observation;
``frame`` may be omitted in calibration files (then 0). DLTdv/Argus: one row per frame,
columns ``pt1_cam1_X, pt1_cam1_Y, pt1_cam2_X, ...``, NaN when not seen; those tools
put the pixel origin at the lower-left, so give ``image_height_px`` to convert
(``v = H - y``), or leave it out for files already in upper-left pixels (DLTdv8).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError, MocapValueError
from ..core.types import Observations2D, observations_from_codes
from .atomic import atomic_write
from .tables import check_frame_jumps, csv_header, first_duplicate, read_csv_checked

LONG_HEADER = "frame,camera,marker,u_px,v_px"
_XYPTS = re.compile(r"^pt(\d+)_cam(\d+)_([XY])$", re.IGNORECASE)


def sniff_header(path) -> list[str]:
    """The column names of a 2D file, in its own CSV dialect (:func:`~mocap.io.tables.csv_header`)."""
    return csv_header(path)


def read_points2d(path, *, image_height_px: float | None = None, marker_names=None,
                  require_frame: bool = False) -> Observations2D:
    """Read 2D observations in long or DLTdv format (detected from the header).

    Parameters
    ----------
    path : path-like
    image_height_px : float, optional
        DLTdv/Argus files only: convert their lower-left origin to upper-left.
    marker_names : sequence of str, optional
        DLTdv/Argus files only: names for pt1, pt2, ... (default ``pt1`` ...).
    require_frame : bool
        Long format: insist on a ``frame`` column (trials); calibrations may omit it.

    Returns
    -------
    Observations2D
    """
    header = sniff_header(path)
    if header and all(_XYPTS.match(c) for c in header if c):
        return read_xypts(path, image_height_px=image_height_px, marker_names=marker_names)
    return read_points2d_long(path, require_frame=require_frame)


def read_points2d_long(path, *, require_frame: bool = False) -> Observations2D:
    """Read the long ``frame,camera,marker,u_px,v_px`` table."""
    path = Path(path)
    required = ["camera", "marker", "u_px", "v_px"] + (["frame"] if require_frame else [])
    df = read_csv_checked(path, required=required, numeric=["u_px", "v_px"], integer=["frame"],
                          text=["camera", "marker"], header=LONG_HEADER, categorical=True)
    if "frame" not in df.columns:
        df["frame"] = 0
    neg = df["frame"].to_numpy() < 0
    if neg.any():
        raise InputFileError(path, "negative frame number", row=int(np.flatnonzero(neg)[0]) + 2, field="frame")
    half = df["u_px"].isna() ^ df["v_px"].isna()
    if half.any():
        i = int(np.flatnonzero(half.to_numpy())[0])
        field = "u_px" if np.isnan(df["u_px"].iloc[i]) else "v_px"
        raise InputFileError(path, "only one of u_px, v_px given; give both or neither", row=i + 2, field=field)
    check_frame_jumps(path, df["frame"].to_numpy())
    dup = first_duplicate(df, ["frame", "camera", "marker"])
    if dup is not None:
        raise InputFileError(path, f"duplicate observation of the same frame, camera and marker as row {dup[1]}",
                             row=dup[0], field="marker")
    cam_codes, cams = _in_order_of_appearance(df["camera"])
    mk_codes, mks = _in_order_of_appearance(df["marker"])
    try:
        return observations_from_codes(df["frame"].to_numpy(), cam_codes, cams, mk_codes, mks,
                                       df["u_px"].to_numpy(), df["v_px"].to_numpy())
    except MocapValueError as exc:
        raise InputFileError(path, str(exc)) from None


def _in_order_of_appearance(column):
    """Codes and names of a categorical column, the names numbered as they first appear in
    the file (cameras and markers keep the file's order, as pandas.factorize gives it)."""
    codes = column.cat.codes.to_numpy()
    used, first = np.unique(codes, return_index=True)
    order = used[np.argsort(first)]                     # category codes by first row
    renumber = np.empty(len(column.cat.categories), np.int64)
    renumber[order] = np.arange(order.size)
    return renumber[codes], [str(column.cat.categories[c]) for c in order]


def read_xypts(path, *, image_height_px: float | None = None, marker_names=None) -> Observations2D:
    """Read a DLTdv/Argus ``xypts.csv`` (one row per frame, frames numbered from 0)."""
    path = Path(path)
    header = sniff_header(path)
    parsed = []
    for col in header:
        m = _XYPTS.match(col)
        if not m:
            raise InputFileError(path, "expected DLTdv columns named like 'pt1_cam1_X'", field=col)
        parsed.append((int(m.group(1)), int(m.group(2)), m.group(3).upper()))
        if parsed[-1][0] < 1 or parsed[-1][1] < 1:
            raise InputFileError(path, "points and cameras are numbered from 1 (pt1_cam1_X)", field=col)
    _check_numbering(path, parsed)
    df = read_csv_checked(path, required=header, numeric=header)
    n_pt = max(p for p, _, _ in parsed)
    n_cam = max(c for _, c, _ in parsed)
    if marker_names is not None:
        marker_names = [str(m) for m in marker_names]
        if len(marker_names) < n_pt:
            raise InputFileError(path, f"{n_pt} points in the file but only {len(marker_names)} marker names given")
    names = marker_names[:n_pt] if marker_names is not None else [f"pt{i}" for i in range(1, n_pt + 1)]
    T = len(df)
    uv = np.full((n_cam, T, n_pt, 2), np.nan)
    for col, (p, c, axis) in zip(header, parsed):
        uv[c - 1, :, p - 1, 0 if axis == "X" else 1] = df[col].to_numpy()
    for c in range(n_cam):
        for p in range(n_pt):
            has = np.isfinite(uv[c, :, p]).any()
            cols = [f"pt{p + 1}_cam{c + 1}_{a}" for a in "XY"]
            if not has and not all(col in header for col in cols):
                raise InputFileError(path, "missing column (every point needs X and Y for every camera)",
                                     field=[col for col in cols if col not in header][0])
    if image_height_px is not None:
        uv[..., 1] = float(image_height_px) - uv[..., 1]
    return Observations2D(tuple(f"cam{c}" for c in range(1, n_cam + 1)), tuple(names), np.arange(T), uv)


def _check_numbering(path, parsed) -> None:
    """Every point of every camera up to the highest numbers must have a column: a number
    far beyond the columns (``pt99999999_cam1_X``, a typo) is refused here, naming the first
    column missing, before an array of that many points is allocated."""
    have = {(p, c) for p, c, _ in parsed}
    n_pt, n_cam = max(p for p, _ in have), max(c for _, c in have)
    if n_pt * n_cam <= len(have):
        return
    for c in range(1, n_cam + 1):                  # at most len(have) + 1 steps to the first gap
        for p in range(1, n_pt + 1):
            if (p, c) not in have:
                raise InputFileError(path, "missing column (every point needs X and Y for every camera)",
                                     field=f"pt{p}_cam{c}_X")


def write_points2d(obs: Observations2D, path) -> None:
    """Write the long format (one row per seen observation), atomically.

    Parameters
    ----------
    obs : Observations2D
        uv (C, T, M, 2) pixels; NaN samples are not written.
    path : path-like
        Destination ``points2d.csv`` (``frame,camera,marker,u_px,v_px``).
    """
    import pandas as pd

    C, T, M, _ = obs.uv.shape
    c, t, m = np.nonzero(obs.seen)
    order = np.lexsort((m, c, t))
    c, t, m = c[order], t[order], m[order]
    df = pd.DataFrame({
        "frame": obs.frames[t],
        "camera": np.asarray(obs.cameras, dtype=object)[c],
        "marker": np.asarray(obs.markers, dtype=object)[m],
        "u_px": obs.uv[c, t, m, 0],
        "v_px": obs.uv[c, t, m, 1],
    })
    with atomic_write(path) as fh:
        df.to_csv(fh, index=False, float_format="%.4f")
