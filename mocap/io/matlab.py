"""MATLAB ``.mat`` export (scipy.io.savemat, MAT 5 format), including a Simulink-ready file.

:func:`write_mat` — tables for MATLAB users. Each DataFrame becomes a struct with a time
vector ``t`` (N×1, seconds, from the ``time_s`` column) and one N×1 field per other column
(text columns such as ``status`` become cell arrays of char), plus a top-level ``units``
struct with the same layout (``units.joints.phi1_rad = 'rad'``)::

    S = load('trial.mat');
    plot(S.joints.t, S.joints.phi1_rad); ylabel(S.units.joints.phi1_rad)

Column names that are not MATLAB identifiers (``Daphnee:C7_x_m``) are made valid (``_``
for bad characters, an ``x`` prefix before a digit, at most 63 characters); each struct
keeps the original names, in field order, in the cell array ``columns``. A plain array
becomes a variable as it is, its unit under ``units.<name>``.

:func:`write_simulink_mat` — joint inputs for Simulink From Workspace blocks, written as:

* ``time``: N×1 double, seconds;
* ``joints``: a *structure with time* — ``joints.time`` (N×1) and ``joints.signals`` with
  ``values`` (N×k, one column per joint, in ``columns`` order), ``dimensions`` (k) and
  ``label`` (the name of the bundle); a From Workspace block with Data = ``joints`` outputs
  one k-wide signal (use a Demux to split it);
* one ``[t, x]`` N×2 matrix per joint, named after the column (``phi1_rad``, ``phi2_rad``,
  ``s3_m``): Data = ``phi1_rad`` outputs that joint alone;
* ``joints_labels`` and ``joints_units``: 1×k cell arrays of char.

In MATLAB: ``load('joint_inputs.mat')`` (puts the variables in the base workspace), then set
the From Workspace block's Data to ``joints`` or ``phi1_rad``; the simulation stop time is
``time(end)``. From Workspace refuses NaN or Inf and needs increasing time, so missing
samples are an error by default (``nan_policy="drop"`` removes those rows instead; the block
then interpolates across them).
"""

from __future__ import annotations

import re

import numpy as np

from ..core.errors import MocapValueError
from .atomic import atomic_write

UNIT_SUFFIXES = (
    ("_rad_s2", "rad/s^2"), ("_rad_s", "rad/s"), ("_rad", "rad"),
    ("_m_s3", "m/s^3"), ("_m_s2", "m/s^2"), ("_m_s", "m/s"), ("_m", "m"),
    ("_nm", "N*m"), ("_n", "N"), ("_kg", "kg"), ("_v", "V"), ("_a", "A"),
    ("_hz", "Hz"), ("_px", "px"), ("_s", "s"),
)
"""Column-name suffix -> unit string, first match wins (``time_s`` -> ``s``)."""

_IDENT = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")


def unit_from_name(name: str) -> str:
    """Unit of a column from its name suffix (docs/formats.md), "" if the name carries none."""
    low = str(name).lower()
    for suffix, unit in UNIT_SUFFIXES:
        if low.endswith(suffix) and len(low) > len(suffix):
            return unit
    return ""


def matlab_name(name: str) -> str:
    """A valid MATLAB identifier close to ``name`` (see the module notes)."""
    s = re.sub(r"[^A-Za-z0-9_]", "_", str(name))
    if not s or not s[0].isalpha():
        s = "x" + s
    return s[:63]


def _unique_fields(names) -> list:
    out, used = [], set()
    for n in names:
        base = matlab_name(n)
        cand, k = base, 2
        while cand in used:
            suffix = f"_{k}"
            cand, k = base[: 63 - len(suffix)] + suffix, k + 1
        used.add(cand)
        out.append(cand)
    return out


def _check_variable(name: str) -> None:
    if not _IDENT.match(str(name)):
        raise MocapValueError(f"{name!r} is not a valid MATLAB variable name (a letter, then letters, digits "
                              "or '_', at most 63 characters)")


def _column_array(values) -> np.ndarray:
    """N×1 numeric column, or a cell array (object array) for text."""
    arr = np.asarray(values)
    if arr.dtype.kind in "biuf":
        return arr.reshape(-1, 1)
    if arr.dtype.kind == "M":
        raise MocapValueError("datetime columns are not supported; convert them to seconds")
    cells = np.empty((arr.size, 1), dtype=object)
    cells[:, 0] = ["" if v is None or (isinstance(v, float) and np.isnan(v)) else str(v) for v in arr.ravel()]
    return cells


def write_mat(path, tables: dict, *, units: dict | None = None, time_column: str = "time_s",
              compress: bool = False) -> None:
    """Write tables and arrays to a MATLAB .mat file, atomically.

    Parameters
    ----------
    path : path-like
    tables : dict of str -> pandas.DataFrame, typed table (``.to_dataframe()``) or array_like
        Variable name -> data. A DataFrame becomes a struct (``t`` from ``time_column`` if
        present, one field per other column, ``columns`` with the original names); an array
        is stored as it is.
    units : dict, optional
        Units to record: either ``{table: {column: unit}}`` or ``{table: unit}`` for an array,
        or a flat ``{column: unit}`` applied to every table. Columns not given get the unit of
        their name suffix (:func:`unit_from_name`); ``t`` is ``'s'``.
    time_column : str
        Column that becomes ``t``.
    compress : bool
        zlib-compress the variables (MAT 5 allows it; about a third smaller for joint
        trajectories, but 30x slower to write: off by default).

    Raises
    ------
    MocapValueError
        Invalid variable names, ``units`` as a variable name, ragged data.
    """
    import pandas as pd
    from scipy.io import savemat

    if not tables:
        raise MocapValueError("nothing to write: no tables")
    units = dict(units or {})
    out, unit_out = {}, {}
    for name, data in tables.items():
        _check_variable(name)
        if name == "units":
            raise MocapValueError("'units' is reserved for the units struct; rename the table")
        given = units.get(name, {})
        if hasattr(data, "to_dataframe"):       # a typed table (read_joints ...): its DataFrame
            data = data.to_dataframe()
        if isinstance(data, pd.DataFrame):
            per_table = given if isinstance(given, dict) else {}
            flat = {k: v for k, v in units.items() if isinstance(v, str) and k not in tables}
            struct, ustruct, originals = {}, {}, []
            if time_column in data.columns:
                struct["t"] = data[time_column].to_numpy(float).reshape(-1, 1)
                ustruct["t"] = "s"
            cols = [c for c in data.columns if c != time_column]
            fields = _unique_fields(["x" + str(c) if str(c) in ("t", "columns") else str(c) for c in cols])
            for col, fld in zip(cols, fields):
                struct[fld] = _column_array(data[col].to_numpy())
                ustruct[fld] = str(per_table.get(col, flat.get(col, unit_from_name(col))))
                originals.append(str(col))
            cells = np.empty((1, len(originals)), dtype=object)
            cells[0, :] = originals
            struct["columns"] = cells
            out[name] = struct
            unit_out[name] = ustruct
        else:
            arr = np.asarray(data)
            if arr.dtype == object:
                raise MocapValueError(f"table {name!r}: arrays must be numeric (got object dtype)")
            out[name] = arr
            unit_out[name] = str(given) if isinstance(given, str) else ""
    out["units"] = unit_out
    with atomic_write(path, "wb") as fh:
        savemat(fh, out, oned_as="column", long_field_names=True, do_compression=compress)


def write_simulink_mat(path, table, *, columns=("phi1_rad", "phi2_rad", "s3_m"), time_column: str = "time_s",
                       name: str = "joints", nan_policy: str = "error", extra_columns=(),
                       extra_arrays=None, compress: bool = False) -> None:
    """Write joint inputs for Simulink From Workspace blocks (see the module notes), atomically.

    Parameters
    ----------
    path : path-like
    table : pandas.DataFrame or typed table (:func:`~mocap.io.results.read_joints`)
        E.g. ``joints.csv``: ``time_s`` and the joint columns.
    columns : sequence of str
        Joint columns, in the order of ``signals.values``.
    time_column : str
    name : str
        Name of the structure-with-time variable (default ``joints``).
    nan_policy : {"error", "drop"}
        What to do with rows where time or a joint is NaN/Inf.
    extra_columns : sequence of str
        More columns (e.g. the joints' derivatives ``phi1_rad_s``) written as ``[t, x]``
        matrices on the same rows, outside the ``name`` bundle; NaN rows of these are
        dropped from their own matrix only.
    extra_arrays : dict of str -> array_like, optional
        Variables stored as they are (e.g. ``trocar_m``).
    compress : bool
        As in :func:`write_mat`.

    Raises
    ------
    MocapValueError
        Missing columns, non-finite values (with ``nan_policy="error"``), time not
        increasing, name clashes.
    """
    from scipy.io import savemat

    _check_variable(name)
    columns = [str(c) for c in columns]
    if not columns:
        raise MocapValueError("no joint columns given")
    absent = [c for c in [time_column] + columns if c not in table.columns]
    if absent:
        raise MocapValueError(f"columns not in the table: {absent}; found {list(table.columns)}")
    if nan_policy not in ("error", "drop"):
        raise MocapValueError(f"nan_policy must be 'error' or 'drop', got {nan_policy!r}")
    t = table[time_column].to_numpy(float)
    x = table[columns].to_numpy(float)
    ok = np.isfinite(t) & np.isfinite(x).all(axis=1)
    if not ok.all():
        if nan_policy == "error":
            first = int(np.flatnonzero(~ok)[0])
            bad_cols = [c for c, b in zip(columns, (~np.isfinite(x[~ok])).any(axis=0)) if b]
            raise MocapValueError(f"{int((~ok).sum())} row(s) with NaN/Inf (first at row {first}, "
                                  f"time {t[first]:g} s; columns {bad_cols}); Simulink From Workspace "
                                  "needs finite data: fill the gaps or pass nan_policy='drop'")
        t, x = t[ok], x[ok]
    if t.size < 2:
        raise MocapValueError(f"need at least 2 finite samples, got {t.size}")
    if not (np.diff(t) > 0).all():
        raise MocapValueError("time must be strictly increasing for Simulink")
    var_names = _unique_fields(columns)
    reserved = {"time", name, f"{name}_labels", f"{name}_units"}
    clash = reserved & set(var_names)
    if clash:
        raise MocapValueError(f"joint column(s) {sorted(clash)} clash with the variables time/{name}; rename them")
    k = len(columns)
    labels = np.empty((1, k), dtype=object)
    labels[0, :] = columns
    units = np.empty((1, k), dtype=object)
    units[0, :] = [unit_from_name(c) for c in columns]
    out = {
        "time": t.reshape(-1, 1),
        name: {"time": t.reshape(-1, 1),
               "signals": {"values": x, "dimensions": float(k), "label": name}},
        f"{name}_labels": labels,
        f"{name}_units": units,
    }
    for j, v in enumerate(var_names):
        out[v] = np.column_stack([t, x[:, j]])
    extra_columns = [str(c) for c in extra_columns]
    absent = [c for c in extra_columns if c not in table.columns]
    if absent:
        raise MocapValueError(f"columns not in the table: {absent}; found {list(table.columns)}")
    t_all = table[time_column].to_numpy(float)[ok] if not ok.all() else table[time_column].to_numpy(float)
    for c, v in zip(extra_columns, _unique_fields(extra_columns)):
        xc = table[c].to_numpy(float)[ok] if not ok.all() else table[c].to_numpy(float)
        keep = np.isfinite(xc)
        if v in out:
            raise MocapValueError(f"extra column {c!r} clashes with a variable already written")
        out[v] = np.column_stack([t_all[keep], xc[keep]])
    for k2, arr in (extra_arrays or {}).items():
        _check_variable(k2)
        if k2 in out:
            raise MocapValueError(f"extra array {k2!r} clashes with a variable already written")
        out[k2] = np.asarray(arr, dtype=float)
    if extra_columns:
        u = np.empty((1, len(extra_columns)), dtype=object)
        u[0, :] = [unit_from_name(c) for c in extra_columns]
        names = np.empty((1, len(extra_columns)), dtype=object)
        names[0, :] = extra_columns
        out[f"{name}_extra_labels"], out[f"{name}_extra_units"] = names, u
    with atomic_write(path, "wb") as fh:
        savemat(fh, out, oned_as="column", long_field_names=True, do_compression=compress)
