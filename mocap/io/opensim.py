"""OpenSim text formats: TRC marker trajectories and MOT/STO joint (coordinate) trajectories.

TRC (Motion Analysis "Track Row Column", as read by OpenSim's ``TRCFileAdapter``)::

    PathFileType<TAB>4<TAB>(X/Y/Z)<TAB>trial.trc
    DataRate<TAB>CameraRate<TAB>NumFrames<TAB>NumMarkers<TAB>Units<TAB>OrigDataRate<TAB>OrigDataStartFrame<TAB>OrigNumFrames
    100<TAB>100<TAB>652<TAB>51<TAB>mm<TAB>100<TAB>1<TAB>652
    Frame#<TAB>Time<TAB>M1<TAB><TAB><TAB>M2<TAB><TAB><TAB>...
    <TAB><TAB>X1<TAB>Y1<TAB>Z1<TAB>X2<TAB>Y2<TAB>Z2...
    (blank line)
    1<TAB>0.000<TAB>x<TAB>y<TAB>z<TAB>...

* :func:`write_trc` writes tabs, a blank line after the header (OpenSim skips it), a tab after
  every value (as OpenSim does, so an empty last cell still counts), ``Frame# = frame + 1``
  (TRC numbers frames from 1), and **empty cells** for missing markers, which OpenSim reads
  as NaN. Units are ``"mm"`` (default, as most OpenSim files) or ``"m"``.
* :func:`read_trc` accepts tab-, comma- (pyomeca's variant) or space-separated files, two
  tabs between the header values (OpenSim's own ``motion_capture_walk.trc``), empty
  or NaN cells for missing samples, short rows (trailing markers unseen), and returns
  :class:`~mocap.io.markers3d.Markers3D` in metres with ``frames = Frame# - 1``.

MOT/STO (OpenSim ``Storage``/``STOFileAdapter``)::

    joints
    version=1
    nRows=1000
    nColumns=4
    inDegrees=yes
    mocap_columns=phi1_rad,phi2_rad,s3_m
    endheader
    time<TAB>phi1<TAB>phi2<TAB>s3
    0<TAB>12.5<TAB>-3.1<TAB>0.08

Our tables are SI with the unit in the column name (``phi1_rad``, ``s3_m``,
``phi1_rad_s``). OpenSim names coordinates without units and, with ``inDegrees=yes``, reads
rotational coordinates in degrees and translational ones in metres. Units are converted at
this boundary only: :func:`write_mot` maps ``<q>_rad`` to column ``<q>`` (degrees when
``in_degrees``), ``<q>_m`` to ``<q>`` (metres), ``<q>_rad_s``/``<q>_rad_s2`` to
``<q>_deg_s``/``<q>_deg_s2`` (when ``in_degrees``), and keeps other columns unchanged. The
original names go in the extra header key ``mocap_columns`` (OpenSim keeps unknown
``key=value`` lines as metadata), so :func:`read_mot` restores names and radians exactly.
For files from elsewhere, pass ``rotational=`` to say which columns are angles.

Missing values: OpenSim's ``Storage`` (the reader behind its tools: IK, ID, Analyze,
CMC) stops reading at the first row holding NaN, Inf or an empty cell, silently, and
``TimeSeriesTable`` refuses empty cells. So :func:`write_mot` leaves out every row with a
missing value by default (``nan_policy="drop"``): the ``time`` column then jumps across
the gap, which OpenSim tools interpolate as they interpolate between any two rows, and the
header line ``mocap_rows_left_out=N`` says how many frames were left out. ``"keep"``
writes ``NaN`` (read by ``TimeSeriesTable`` and :func:`read_mot`, not by ``Storage``);
``"error"`` refuses missing values.

TRC files keep every frame: OpenSim's ``TRCFileAdapter`` reads an empty cell as NaN and
its inverse kinematics leaves a marker out of the frames where it is NaN.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError, MocapValueError, MocapWarning
from ..core.types import short_repr
from .atomic import atomic_write
from .markers3d import Markers3D
from .numtext import format_cells, integer_cells, join_cells
from .tables import check_input_file, rate_from_time

TRC_UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
"""Metres per unit for the TRC ``Units`` values understood by :func:`read_trc`."""

_TRC_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
             "OrigDataStartFrame", "OrigNumFrames")


# --------------------------------------------------------------------------------------
# TRC
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, repr=False)
class TRCMarkers:
    """A TRC file read back.

    Attributes
    ----------
    markers3d : Markers3D
        Positions in metres (NaN where missing), ``frames = Frame# - 1``, ``time_s`` from the
        ``Time`` column; ``residual_px`` NaN and ``n_cameras`` -1 (TRC has neither).
    rate_hz : float
        ``DataRate``.
    units : str
        ``Units`` as written.
    header : dict
        The eight header fields as strings.
    """

    __repr__ = short_repr          # class, shapes, names: not the data

    markers3d: Markers3D
    rate_hz: float
    units: str
    header: dict = field(default_factory=dict)


def write_trc(path, markers3d: Markers3D, *, rate_hz: float | None = None, units: str = "mm",
              decimals: int | None = None) -> None:
    """Write marker trajectories as an OpenSim TRC file, atomically.

    Parameters
    ----------
    path : path-like
    markers3d : Markers3D
        Positions in metres, NaN = missing. Marker names may hold spaces (OpenSim 4 splits
        data on tabs only) but no tabs or line breaks.
    rate_hz : float, optional
        ``DataRate`` and ``CameraRate``; default: inferred from ``time_s`` and ``frames``
        (:func:`mocap.io.tables.rate_from_time`: 120 Hz, not 120.0048 Hz, for a 120 Hz
        time column written with 6 decimals).
    units : {"mm", "m"}
    decimals : int, optional
        Digits after the point; default 6 in mm and 9 in m (1 nm either way).
    """
    if units not in ("mm", "m"):
        raise MocapValueError(f"TRC units must be 'mm' or 'm', got {units!r}")
    pts = np.asarray(markers3d.points_m, dtype=float)
    if pts.ndim != 3 or pts.shape[2] != 3:
        raise MocapValueError(f"points_m must have shape (T, M, 3), got {pts.shape}")
    T, M = pts.shape[:2]
    names = [str(s) for s in markers3d.markers]
    if len(names) != M:
        raise MocapValueError(f"{len(names)} marker names for {M} markers")
    _check_names(names, "marker")
    time = np.asarray(markers3d.time_s, dtype=float)
    frames = np.asarray(markers3d.frames, dtype=np.int64)
    if time.shape != (T,) or frames.shape != (T,):
        raise MocapValueError(f"time_s and frames must have shape ({T},)")
    if rate_hz is None:
        if T < 2:
            raise MocapValueError("rate_hz is needed for a single-frame trajectory")
        rate_hz = rate_from_time(time, frames) or 1.0 / float(np.median(np.diff(time)))
    rate = float(rate_hz)
    if not (np.isfinite(rate) and rate > 0):
        raise MocapValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    if decimals is None:
        decimals = 6 if units == "mm" else 9
    scale = 1.0 / TRC_UNITS[units]

    vals = pts.reshape(T, 3 * M) * scale
    fmt = f"%.{int(decimals)}f"
    # a column at a time, vectorised (mocap.io.numtext): the text of fmt % value
    cols = [integer_cells(frames + 1), format_cells(time, "%.9f")]  # 1 ns
    cols += [format_cells(np.nan_to_num(vals[:, c]), fmt, missing=~np.isfinite(vals[:, c])) for c in range(3 * M)]
    body = join_cells(cols, sep="\t", row_end="\t") if T else b""

    first = int(frames[0]) + 1 if T else 1
    rate_s = f"{rate:.10g}"
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{Path(path).name}",
        "\t".join(_TRC_KEYS),
        "\t".join([rate_s, rate_s, str(T), str(M), units, rate_s, str(first), str(T)]),
        "\t".join(["Frame#", "Time"] + [f"{n}\t\t" for n in names]),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, M + 1)),
        "",
    ]
    with atomic_write(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("utf-8"))
        fh.write(body)


def read_trc(path) -> TRCMarkers:
    """Read a TRC file (OpenSim / Motion Analysis layout; tab, comma or space separated).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    TRCMarkers
        ``markers3d`` (positions (T, M, 3) in metres, NaN where missing), the rate (Hz) and
        the file's units.

    Raises
    ------
    InputFileError
        Missing header lines or fields, unknown units, marker count not matching the names,
        duplicate names, non-numeric cells, frame numbers that are not whole numbers.

    Warns
    -----
    MocapWarning
        ``NumFrames`` differs from the number of data rows.
    """
    path = check_input_file(path)
    try:
        lines = path.read_text(encoding="utf-8-sig", errors="strict").splitlines()
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text TRC file") from None
    if len(lines) < 5 or not lines[0].lstrip().startswith("PathFileType"):
        raise InputFileError(path, "not a TRC file: expected 'PathFileType' on line 1 and 5 header lines", row=1)
    delim = "\t" if "\t" in lines[1] else ("," if "," in lines[1] else None)

    def split(line):
        return [c.strip() for c in (line.split(delim) if delim else line.split())]

    keys = [k for k in split(lines[1]) if k]
    values = split(lines[2])
    filled = [v for v in values if v]
    if len(filled) == len(keys):  # OpenSim's own examples put two tabs between the values
        values = filled
    head = dict(zip(keys, values[: len(keys)]))
    for k in ("DataRate", "NumMarkers", "Units"):
        if k not in head or not head[k]:
            raise InputFileError(path, f"header field '{k}' missing (line 2 names the fields, line 3 their values)",
                                 row=3, field=k)
    try:
        rate = float(head["DataRate"])
        n_markers = int(float(head["NumMarkers"]))
    except (ValueError, OverflowError):          # OverflowError: NumMarkers "inf"
        raise InputFileError(path, "DataRate and NumMarkers must be numbers", row=3) from None
    if not (np.isfinite(rate) and rate > 0):
        raise InputFileError(path, f"DataRate must be positive, got {head['DataRate']}", row=3, field="DataRate")
    units = head["Units"].strip()
    if units.lower() not in TRC_UNITS:
        raise InputFileError(path, f"unknown units '{units}'; expected mm, cm or m", row=3, field="Units")
    to_m = TRC_UNITS[units.lower()]

    name_cells = split(lines[3])
    if len(name_cells) < 2 or name_cells[0] != "Frame#" or name_cells[1] != "Time":
        raise InputFileError(path, "line 4 must start with 'Frame#' and 'Time'", row=4)
    names = [n for n in name_cells[2:] if n]
    if len(names) != n_markers:
        raise InputFileError(path, f"NumMarkers is {n_markers} but line 4 names {len(names)} markers", row=4)
    seen = {}
    for i, n in enumerate(names, start=1):
        if n in seen:
            raise InputFileError(path, f"duplicate marker name '{n}' (markers {seen[n]} and {i})", row=4)
        seen[n] = i

    ncol = 2 + 3 * n_markers
    data_lines, row_numbers = [], []
    for i, line in enumerate(lines[5:], start=6):
        if line.strip(" \t,"):
            data_lines.append(line)
            row_numbers.append(i)
    T = len(data_lines)
    cells = [split(line) for line in data_lines]
    for r, c in zip(row_numbers, cells):
        if len(c) > ncol and any(c[ncol:]):
            raise InputFileError(path, f"{len(c)} cells, expected {ncol} (Frame#, Time, 3 per marker)", row=r)
    grid = np.array([(c + [""] * ncol)[:ncol] for c in cells], dtype=object).reshape(T, ncol)
    num = _to_float_grid(path, grid, row_numbers, ["Frame#", "Time"] +
                         [f"{n}.{a}" for n in names for a in "XYZ"])
    frame_no = num[:, 0]
    if np.isnan(frame_no).any() or (frame_no != np.round(frame_no)).any():
        bad = int(np.flatnonzero(np.isnan(frame_no) | (frame_no != np.round(frame_no)))[0])
        raise InputFileError(path, "frame number must be a whole number", row=row_numbers[bad], field="Frame#")
    frames = frame_no.astype(np.int64) - 1
    time = num[:, 1]
    no_time = np.isnan(time)
    time[no_time] = frames[no_time] / rate
    pts = num[:, 2:].reshape(T, n_markers, 3) * to_m
    pts[~np.isfinite(pts).all(axis=2)] = np.nan

    n_frames_hdr = head.get("NumFrames", "")
    if _whole_number(n_frames_hdr) not in (None, T):
        warnings.warn(f"{path}: header NumFrames is {n_frames_hdr} but the file has {T} data rows; "
                      "the rows are used", MocapWarning, stacklevel=2)
    m3d = Markers3D(frames=frames, time_s=time, markers=tuple(names), points_m=pts,
                    residual_px=np.full((T, n_markers), np.nan), n_cameras=np.full((T, n_markers), -1, np.int64))
    return TRCMarkers(markers3d=m3d, rate_hz=rate, units=units, header=head)


def _whole_number(text: str) -> int | None:
    """A header count written as a number (``652``, ``652.0``), else None (empty, ``²``, ``inf``)."""
    try:
        value = float(text)
    except ValueError:
        return None
    return int(value) if math.isfinite(value) else None


def _to_float_grid(path, grid: np.ndarray, row_numbers, fields) -> np.ndarray:
    """Strings -> floats; empty cells and NaN spellings -> NaN; anything else is an error."""
    import pandas as pd

    T, C = grid.shape
    out = np.empty((T, C))
    for j in range(C):
        col = pd.Series(grid[:, j], dtype=object)
        vals = pd.to_numeric(col.replace("", np.nan), errors="coerce").to_numpy(float)
        bad = np.isnan(vals) & ~col.isin(["", "NaN", "nan", "NAN", "-nan", "NA"]).to_numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputFileError(path, f"not a number: {grid[i, j]!r}", row=row_numbers[i], field=fields[j])
        out[:, j] = vals
    return out


def _check_names(names, what: str) -> None:
    seen = {}
    for i, n in enumerate(names, start=1):
        if not n.strip():
            raise MocapValueError(f"{what} {i} has an empty name")
        if any(ch in n for ch in "\t\r\n"):
            raise MocapValueError(f"{what} name {n!r} holds a tab or line break")
        if n in seen:
            raise MocapValueError(f"duplicate {what} name '{n}' at positions {seen[n]} and {i} (1-based)")
        seen[n] = i


# --------------------------------------------------------------------------------------
# MOT / STO
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, repr=False)
class OpenSimTable:
    """A MOT/STO file read back.

    Attributes
    ----------
    data : pandas.DataFrame
        ``time_s`` then the columns; SI with unit suffixes when the file says which columns
        are angles (``mocap_columns`` header, or ``rotational=``), else the file's names and
        values unchanged.
    in_degrees : bool
        The file's ``inDegrees``.
    name : str
        First header line (table name), "" if none.
    metadata : dict
        Every ``key=value`` header line, values as strings.
    """

    __repr__ = short_repr          # class, shapes, names: not the data

    data: object
    in_degrees: bool
    name: str
    metadata: dict

    def to_dataframe(self):
        """:attr:`data`, copied (the typed readers' common table view, docs/api.md)."""
        return self.data.copy()


_ANGLE_SUFFIXES = (("_rad_s2", "_deg_s2"), ("_rad_s", "_deg_s"), ("_rad", ""))


def _opensim_column(name: str, in_degrees: bool):
    """(OpenSim column name, factor applied to our values) for one of our column names."""
    for ours, theirs in _ANGLE_SUFFIXES:
        if name.endswith(ours) and len(name) > len(ours):
            base = name[: -len(ours)]
            if in_degrees:
                return base + (theirs or ""), 180.0 / math.pi
            return (base if ours == "_rad" else name), 1.0
    if name.endswith("_m") and len(name) > 2:
        return name[:-2], 1.0
    return name, 1.0


NAN_POLICIES = ("drop", "keep", "error")
"""What :func:`write_mot` does with rows holding a missing value (see the module notes)."""


def write_mot(path, table, *, in_degrees: bool = True, name: str | None = None, columns=None,
              nan_policy: str = "drop") -> None:
    """Write joint trajectories as an OpenSim MOT/STO file (same layout), atomically.

    Parameters
    ----------
    path : path-like
        ``.mot`` or ``.sto``.
    table : pandas.DataFrame or typed table (``.to_dataframe()``)
        A ``time_s`` column (seconds) and SI columns named with their unit
        (``phi1_rad``, ``s3_m``, ``phi1_rad_s`` ...), e.g. ``joints.csv``.
    in_degrees : bool
        ``inDegrees=yes``: angles (``_rad``, ``_rad_s``, ``_rad_s2``) written in degrees.
    name : str, optional
        First header line; default the file stem.
    columns : sequence of str, optional
        Columns to write (besides time); default every numeric column except ``frame``
        and ``time_s`` (text columns such as ``status`` cannot go in a MOT file).
    nan_policy : {"drop", "keep", "error"}
        Rows with NaN/Inf in a written column: left out (default; counted in the header as
        ``mocap_rows_left_out``), written as ``NaN``, or refused.

    Raises
    ------
    MocapValueError
        Missing or clashing columns, a bad ``nan_policy``, missing values with
        ``nan_policy="error"``.
    """
    import pandas as pd

    if hasattr(table, "to_dataframe"):          # a typed table (read_joints ...): its DataFrame
        table = table.to_dataframe()
    df = table if isinstance(table, pd.DataFrame) else pd.DataFrame(table)
    if "time_s" not in df.columns:
        raise MocapValueError(f"the table needs a 'time_s' column, found {list(df.columns)}")
    if columns is None:
        columns = [c for c in df.columns if c not in ("time_s", "frame") and pd.api.types.is_numeric_dtype(df[c])
                   and not pd.api.types.is_bool_dtype(df[c])]
    columns = [str(c) for c in columns]
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise MocapValueError(f"columns not in the table: {missing}")
    _check_names(columns, "column")
    for c in columns:
        if "," in c or " " in c:
            raise MocapValueError(f"column name {c!r} holds a comma or space")
    out_names, factors = zip(*[_opensim_column(c, in_degrees) for c in columns]) if columns else ((), ())
    dup = {n for n in out_names if list(out_names).count(n) > 1} | ({"time"} & set(out_names))
    if dup:
        raise MocapValueError(f"columns would share the OpenSim name(s) {sorted(dup)}; rename them")
    if nan_policy not in NAN_POLICIES:
        raise MocapValueError(f"nan_policy must be one of {NAN_POLICIES}, got {nan_policy!r}")
    time = df["time_s"].to_numpy(float)
    vals = df[columns].to_numpy(float) * np.asarray(factors, float) if columns else np.empty((len(df), 0))
    mat = np.column_stack([time, vals])
    complete = np.isfinite(mat).all(axis=1)
    extra = []
    if nan_policy == "error" and not complete.all():
        i = int(np.flatnonzero(~complete)[0])
        bad = [c for c, b in zip(["time_s", *columns], ~np.isfinite(mat[i])) if b]
        raise MocapValueError(f"{int((~complete).sum())} row(s) with missing values (first: row {i}, columns {bad}); "
                              "OpenSim's Storage stops at such a row: pass nan_policy='drop'")
    if nan_policy == "drop":
        extra = [f"mocap_rows_left_out={int((~complete).sum())}"]
        mat = mat[complete]
    N, C = mat.shape
    header = [
        name if name is not None else Path(path).stem,
        "version=1",
        f"nRows={N}",
        f"nColumns={C}",
        f"inDegrees={'yes' if in_degrees else 'no'}",
        f"mocap_columns={','.join(columns)}",
        *extra,
        "endheader",
        "\t".join(("time",) + tuple(out_names)),
    ]
    # a column at a time, vectorised (mocap.io.numtext): the text of "%.17g" % value
    cols = [format_cells(mat[:, c], "%.17g", missing=np.isnan(mat[:, c]), missing_text="NaN") for c in range(C)]
    with atomic_write(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("utf-8"))
        if N:
            fh.write(join_cells(cols, sep="\t"))


write_sto = write_mot
"""Alias of :func:`write_mot` (OpenSim reads the same layout from ``.sto``)."""


def read_mot(path, *, rotational=None) -> OpenSimTable:
    """Read an OpenSim MOT/STO file.

    Parameters
    ----------
    path : path-like
    rotational : sequence of str, optional
        For files without a ``mocap_columns`` header: the columns that are angles. Each is
        converted to radians if ``inDegrees=yes`` and renamed ``<name>_rad``; the other
        columns are returned unchanged (their unit is whatever the model says).

    Raises
    ------
    InputFileError
        No ``endheader`` line, no ``time`` column, a row with the wrong number of cells, a
        non-numeric cell, ``nColumns`` not matching the column labels.
    """
    import pandas as pd

    path = check_input_file(path)
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text MOT/STO file") from None
    meta, name, end = {}, "", None
    for i, line in enumerate(lines):
        s = line.strip()
        if s.lower() == "endheader":
            end = i
            break
        if "=" in s:
            k, v = s.split("=", 1)
            meta[k.strip()] = v.strip()
        elif s and not name:
            name = s
    if end is None:
        raise InputFileError(path, "no 'endheader' line: not an OpenSim MOT/STO file")
    i = end + 1
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise InputFileError(path, "no column labels after 'endheader'", row=end + 2)
    label_row = i + 1
    delim = "\t" if "\t" in lines[i] else None
    labels = [c.strip() for c in (lines[i].split(delim) if delim else lines[i].split())]
    labels = [c for c in labels if c]
    if not labels or labels[0].lower() != "time":
        raise InputFileError(path, f"first column must be 'time', found {labels[:1]}", row=label_row)
    n_cols_hdr = meta.get("nColumns", meta.get("datacolumns"))
    if n_cols_hdr is not None and n_cols_hdr.isdigit() and int(n_cols_hdr) != len(labels):
        raise InputFileError(path, f"nColumns is {n_cols_hdr} but there are {len(labels)} column labels",
                             row=label_row, field="nColumns")
    rows, row_numbers = [], []
    for j, line in enumerate(lines[i + 1:], start=label_row + 1):
        if not line.strip():
            continue
        cells = [c.strip() for c in (line.rstrip("\t").split(delim) if delim else line.split())]
        if len(cells) != len(labels):
            raise InputFileError(path, f"{len(cells)} cells, expected {len(labels)}", row=j)
        rows.append(cells)
        row_numbers.append(j)
    grid = np.array(rows, dtype=object).reshape(len(rows), len(labels))
    mat = _to_float_grid(path, grid, row_numbers, labels)
    n_rows_hdr = meta.get("nRows", meta.get("datarows"))
    if n_rows_hdr is not None and n_rows_hdr.isdigit() and int(n_rows_hdr) != len(rows):
        warnings.warn(f"{path}: header nRows is {n_rows_hdr} but the file has {len(rows)} rows; the rows are used",
                      MocapWarning, stacklevel=2)
    in_degrees = meta.get("inDegrees", "no").strip().lower() in ("yes", "true", "1")
    to_rad = math.pi / 180.0 if in_degrees else 1.0

    data = {"time_s": mat[:, 0]}
    ours = [c for c in meta.get("mocap_columns", "").split(",") if c]
    if ours and len(ours) == len(labels) - 1:
        for k, col in enumerate(ours, start=1):
            angle = any(col.endswith(sfx) and len(col) > len(sfx) for sfx, _ in _ANGLE_SUFFIXES)
            data[col] = mat[:, k] * (to_rad if angle else 1.0)
    else:
        rot = set(rotational or ())
        unknown = rot - set(labels[1:])
        if unknown:
            raise InputFileError(path, f"rotational column(s) not in the file: {sorted(unknown)}", row=label_row)
        for k, col in enumerate(labels[1:], start=1):
            if col in rot:
                data[f"{col}_rad"] = mat[:, k] * to_rad
            else:
                data[col] = mat[:, k]
    return OpenSimTable(data=pd.DataFrame(data), in_degrees=in_degrees, name=name, metadata=meta)


read_sto = read_mot
"""Alias of :func:`read_mot`."""
