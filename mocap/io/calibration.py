"""Calibration files: ``object.csv``, ``calibration.json`` and DLTdv coefficient CSVs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from .atomic import atomic_write, write_json_atomic, write_text_atomic
from .tables import _csv_field, check_input_file, csv_header, first_duplicate, read_csv_checked

OBJECT_HEADER = "marker,x_m,y_m,z_m"


def default_object_path() -> Path:
    """The shipped 1 m cube (8 corners P1..P8), ``mocap/data/cube_1m.csv``."""
    return Path(__file__).resolve().parents[1] / "data" / "cube_1m.csv"


#: Units an object file may declare in its column names (``x_mm``), to metres.
OBJECT_UNITS = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}


def _declared_unit(path) -> str:
    """The unit named by the object file's columns (``x_mm,y_mm,z_mm``), default metres."""
    try:
        cols = csv_header(path)
    except (InputFileError, UnicodeDecodeError):
        return "m"                                  # read_csv_checked says what is wrong
    for unit in OBJECT_UNITS:
        if all(f"{a}_{unit}" in cols for a in "xyz"):
            return unit
    return "m"


def read_object(path):
    """Read control points ``marker,x_m,y_m,z_m``.

    Columns ``x_mm,y_mm,z_mm`` (or ``_cm``) declare another unit and are converted to metres;
    numbers in another unit under ``x_m`` are caught by the calibration's scale check.

    Returns
    -------
    names : tuple of str, length M
    points : ndarray, shape (M, 3), metres
    """
    path = Path(path)
    unit = _declared_unit(path)
    xyz = [f"{a}_{unit}" for a in "xyz"]
    df = read_csv_checked(path, required=["marker", *xyz], numeric=xyz, text=["marker"], allow_empty_numeric=False,
                          header=OBJECT_HEADER)
    dup = first_duplicate(df, ["marker"])
    if dup is not None:
        raise InputFileError(path, f"marker listed twice (first at row {dup[1]})", row=dup[0], field="marker")
    return tuple(df["marker"]), df[xyz].to_numpy(float) * OBJECT_UNITS[unit]


def write_object(path, names, points) -> None:
    # a name holding a comma or a quote is quoted, as the csv module does
    lines = [OBJECT_HEADER] + [f"{_csv_field(str(n))},{p[0]:.9g},{p[1]:.9g},{p[2]:.9g}"
                               for n, p in zip(names, np.asarray(points))]
    write_text_atomic(path, "\n".join(lines) + "\n")


def write_calibration_json(path, data: dict) -> None:
    """Write a ``calibration.json`` body atomically."""
    write_json_atomic(path, data)


def read_calibration_data(path, *, camera_names=None) -> dict:
    """Read the cameras of ``calibration.json`` or of a DLTdv/Argus coefficient CSV as a dict.

    Parameters
    ----------
    path : path-like
        ``*.json`` (mocap's format) or ``*.csv`` (11 rows x C columns of L1..L11).
    camera_names : sequence of str, optional
        DLTdv files only: names of the C columns (default ``cam1`` ...).

    Returns
    -------
    dict
        The ``calibration.json`` body: ``{"cameras": [{"name": ..., "dlt": [11 floats], ...}], ...}``.
        A DLTdv file gives ``format`` ``"dltdv"`` and no quality figures. Build the cameras with
        :meth:`mocap.camera.CameraSet.load`, which also converts DLTdv's lower-left origin.
    """
    path = check_input_file(path)
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise InputFileError(path, "not a text (UTF-8) JSON file") from None
        except json.JSONDecodeError as exc:
            raise InputFileError(path, f"not valid JSON ({exc.msg})", row=exc.lineno) from None
        if not isinstance(data, dict):
            raise InputFileError(path, "expected a JSON object")
        return data
    dlt = read_dltdv_coefficients(path)
    names = list(camera_names) if camera_names is not None else [f"cam{i}" for i in range(1, len(dlt) + 1)]
    if len(names) != len(dlt):
        raise InputFileError(path, f"{len(dlt)} cameras in the file but {len(names)} camera names given")
    return {"format": "dltdv", "cameras": [{"name": n, "dlt": [float(x) for x in L]} for n, L in zip(names, dlt)]}


def read_dltdv_coefficients(path) -> np.ndarray:
    """DLTdv/Argus coefficients: 11 rows, one column per camera, no header.

    Read in the file's CSV dialect (``;`` or tabs between the columns, decimal commas:
    :mod:`mocap.io.csvdialect`).

    Returns
    -------
    ndarray, shape (C, 11)
    """
    import pandas as pd

    from .csvdialect import read_csv_frame

    path = check_input_file(path)
    df, dialect = read_csv_frame(path, path.read_bytes(), header=False, dtype=str, keep_default_na=False,
                                 skip_blank_lines=False)
    rows, width = [], None
    for i, values in enumerate(df.itertuples(index=False, name=None), start=1):
        cells = ["" if pd.isna(v) else str(v).strip() for v in values]
        while cells and cells[-1] == "":            # a short row, or Excel's trailing ;;;
            cells.pop()
        if not cells:                               # a blank line
            continue
        width = len(cells) if width is None else width
        if len(cells) != width:
            raise InputFileError(path, f"{len(cells)} values, expected {width} like row 1", row=i)
        numbers = [_float_cell(c, dialect.decimal) for c in cells]
        if None in numbers:
            bad = cells[numbers.index(None)]
            raise InputFileError(path, f"'{bad}' is not a number (expected 11 rows of DLT coefficients, "
                                       "one column per camera)", row=i)
        rows.append(numbers)
    if len(rows) != 11:
        raise InputFileError(path, f"{len(rows)} rows, expected 11 (L1..L11, one column per camera)")
    arr = np.array(rows).T
    if not np.all(np.isfinite(arr)):
        raise InputFileError(path, "non-finite coefficient")
    return arr


def write_dltdv_coefficients(path, dlt) -> None:
    """Write DLT parameters ``dlt`` of shape (C, 11) as 11 rows x C columns (DLTdv/Argus layout)."""
    dlt = np.asarray(dlt, dtype=float)
    with atomic_write(path) as fh:
        for row in dlt.T:
            fh.write(",".join(f"{x:.12g}" for x in row) + "\n")


def _float_cell(cell: str, decimal: str = ".") -> float | None:
    """The number in a cell (a decimal comma read in a decimal-comma file), None if none."""
    if decimal == ",":
        if "." in cell:                 # a decimal point among decimal commas: ambiguous
            return None
        cell = cell.replace(",", ".")
    try:
        return float(cell)
    except ValueError:
        return None
