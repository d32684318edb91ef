"""Validated CSV reading: every problem becomes an error naming file, row and field.

Rows are numbered as lines of the file: the header is row 1, the first data row is 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from ..core.hints import column_hint
from ..core.timegrid import GRID_JITTER, time_grid


def write_table(path, df, *, float_format: str = "%.9g") -> None:
    """Write a DataFrame as CSV atomically (NaN as empty cells, 9 significant digits).

    The bytes are those of ``df.to_csv(index=False, float_format=float_format, na_rep="")``
    (:func:`csv_bytes`, vectorised, tens of times faster than pandas on long tables), except
    that standard-deviation columns (``_sd_`` in the name) are written with 3 significant
    digits (``4.20e-04``, :func:`format_sd`): an error bar has no more.
    """
    from .atomic import atomic_write

    data = csv_bytes(df, float_format=float_format)
    if data is None:  # a column kind the fast writer does not know: pandas writes it
        sd = [c for c in df.columns if "_sd_" in str(c)]
        if sd:
            df = df.assign(**{c: format_sd(df[c].to_numpy(dtype=float)) for c in sd})
        with atomic_write(path) as fh:
            df.to_csv(fh, index=False, float_format=float_format, na_rep="")
        return
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def tiled_names(names, times: int):
    """``names`` repeated ``times`` times (frame-major tables: one row per frame and name), as
    a categorical when the names are distinct text, so :func:`write_table` takes its codes
    without hashing every row; else an object array."""
    import pandas as pd

    names = list(names)
    if len(set(names)) == len(names) and all(isinstance(n, str) for n in names):
        return pd.Categorical.from_codes(np.tile(np.arange(len(names)), times), names)
    return np.tile(np.asarray(names, dtype=object), times)


def format_csv(df, *, float_format: str = "%.9g") -> str | None:
    """CSV text of a DataFrame as pandas writes it (``index=False``, ``na_rep=""``, minimal
    quoting), or None for a column kind :func:`csv_bytes` does not write."""
    data = csv_bytes(df, float_format=float_format, sd_digits=False)
    return None if data is None else data.decode("utf-8")


def csv_bytes(df, *, float_format: str = "%.9g", sd_digits: bool = True) -> bytes | None:
    """CSV bytes of a DataFrame as pandas writes it, a whole column at a time.

    Float columns as ``float_format`` (NaN as an empty cell; :mod:`mocap.io.numtext`),
    integer columns as integers, bool columns as ``True``/``False``, text columns as they
    are (quoted when they hold a comma, a quote or a line break); with ``sd_digits``,
    ``_sd_`` columns as :func:`format_sd`. Returns None for a column of any other kind
    (dates, categories, mixed objects) or a ``float_format`` other than ``%.<p>{e,f,g}``,
    for the caller to fall back on pandas.
    """
    from .numtext import join_cells, parse_format

    if parse_format(float_format) is None:
        return None
    n = len(df)
    cells = [_csv_field(str(c)) for c in df.columns]
    header = (",".join(cells) if cells != [""] else '""') + "\n"   # a lone empty name is quoted
    def cells_of(i):
        col = df.iloc[:, i]
        if sd_digits and "_sd_" in str(df.columns[i]) and col.dtype.kind == "f":
            return _sd_cells(col.to_numpy())
        return _column_cells(col, float_format)

    columns = _map_columns(cells_of, df.shape[1], n)
    if any(c is None for c in columns):
        return None
    if not columns:
        return (header + "\n" * n).encode()
    if len(columns) == 1:  # the csv module quotes a lone empty field, so the row is not blank
        columns[0] = _with_empty_as(columns[0], '""')
    return header.encode("utf-8") + (join_cells(columns) if n else b"")


def _map_columns(fn, n_columns, n_rows):
    """[fn(0), ..., fn(n_columns - 1)]; long tables in two threads (numpy releases the GIL
    in its loops, so the columns of a long table format on both cores of this machine)."""
    if n_rows * n_columns < 200_000 or n_columns < 2:
        return [fn(i) for i in range(n_columns)]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=2) as pool:
        return list(pool.map(fn, range(n_columns)))


def _column_cells(series, float_format):
    """The column's cells (mocap.io.numtext), or None for an unsupported kind."""
    from .numtext import coded_text_cells, format_cells, integer_cells, text_cells

    kind = series.dtype.kind
    if kind == "f":
        x = series.to_numpy().astype(float, copy=False)
        return format_cells(x, float_format, missing=np.isnan(x))
    if kind in "iu":
        if not isinstance(series.dtype, np.dtype):        # nullable Int64 & co.: pandas writes <NA>
            return None
        values = series.to_numpy()
        if values.dtype == np.uint64 and values.size and values.max() > np.iinfo(np.int64).max:
            return text_cells([str(v) for v in values.tolist()])
        return integer_cells(values)
    if kind == "b":
        return text_cells(np.where(series.to_numpy(), "True", "False").astype(object))
    if kind == "O" or kind == "U" or kind == "T":
        import pandas as pd

        # text columns repeat a few values (status, marker names): quote each once; a
        # categorical column (text categories) gives its codes without hashing
        if isinstance(series.dtype, pd.CategoricalDtype):
            codes, uniques = series.cat.codes.to_numpy(), series.cat.categories
        else:
            codes, uniques = pd.factorize(series, use_na_sentinel=True)
        if not all(isinstance(u, str) and "\0" not in u for u in uniques):
            return None
        return coded_text_cells(codes, [_csv_field(u) for u in uniques] + [""])  # code -1 (None, NaN): ""
    return None


def _sd_cells(values):
    """Cells of a standard-deviation column as :func:`format_sd` writes it."""
    from .numtext import format_cells, with_text

    x = np.asarray(values, dtype=float)
    ok = np.isfinite(x) & (x > 0)
    return with_text(format_cells(np.where(ok, x, 1.0), "%.2e", missing=~ok), x == 0, "0")


def _with_empty_as(cells, text):
    from .numtext import with_text

    return with_text(cells, ~cells.any(axis=0), text)


def format_floats(x, fmt: str, *, na: str = "", missing=None) -> list[str]:
    """``fmt % v`` for every value of a 1-D float array, with one C-level ``%`` for the column.

    Parameters
    ----------
    x : array_like, shape (n,)
    fmt : str
        A single ``%`` conversion such as ``"%.6f"``.
    na : str, keyword-only
        Text for the values flagged by ``missing``.
    missing : array_like of bool, shape (n,), optional, keyword-only
        Default ``isnan(x)``.

    Returns
    -------
    list of str
        The same text as ``numpy.char.mod(fmt, x)`` element by element.
    """
    x = np.asarray(x, dtype=float).reshape(-1)
    n = x.size
    cells = ((fmt + "\n") * n % tuple(x.tolist())).split("\n")[:-1] if n else []
    if len(cells) != n:
        raise ValueError(f"format {fmt!r} must print one line per value")
    flag = np.isnan(x) if missing is None else np.asarray(missing, dtype=bool)
    for k in np.flatnonzero(flag).tolist():
        cells[k] = na
    return cells


def join_rows(columns, *, sep: str = ",", end: str = "") -> str:
    """Rows of cells joined: ``sep`` between the columns' cells, ``end`` after each row, a
    line break after every row (none for no rows)."""
    if not columns or not len(columns[0]):
        return ""
    rows = map(sep.join, zip(*columns)) if len(columns) > 1 else iter(columns[0])
    return "".join(r + end + "\n" for r in rows)


def _csv_field(v: str) -> str:
    """A text cell with the csv module's minimal quoting (pandas' default)."""
    if any(c in v for c in ',"\n\r'):
        return '"' + v.replace('"', '""') + '"'
    return v


def format_sd(values) -> np.ndarray:
    """Non-negative floats as text with 3 significant digits (``"%.2e"``: ``4.20e-04``).

    NaN (and negative values, which no SD has) give empty cells, zero gives ``0``.
    Returns an object array of str, shaped like ``values``.
    """
    from .numtext import cell_texts

    x = np.asarray(values, dtype=float)
    return np.array(cell_texts(_sd_cells(x.reshape(-1))), dtype=object).reshape(x.shape)


def check_input_file(path) -> Path:
    """The path, or an InputFileError if it is missing, a folder or empty."""
    path = Path(path)
    if not path.exists():
        raise InputFileError(path, "file not found")
    if path.is_dir():
        raise InputFileError(path, "expected a file, found a folder")
    if path.stat().st_size == 0:
        raise InputFileError(path, "empty file")
    return path


def csv_header(path) -> list[str]:
    """The column names of a CSV input, from its first lines, in the file's own dialect
    (separator, byte-order mark: :mod:`mocap.io.csvdialect`); stripped, without the empty
    names of Excel's trailing ``;;;``."""
    from .csvdialect import header_names

    return header_names(check_input_file(path))[0]


#: Cells pandas reads as missing by default (its documented list), and ours.
_NA_CELLS = ["", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND", "1.#QNAN", "<NA>", "N/A",
             "NA", "NULL", "NaN", "None", "n/a", "nan", "null"]


def read_csv_checked(path, *, required, numeric=(), integer=(), text=(), optional=(), allow_empty_numeric=True,
                     header=None, categorical=False):
    """Read a CSV with a header and check its columns and values.

    Parameters
    ----------
    path : path-like
    required : sequence of str
        Columns that must be present (a misspelling gets a "did you mean" hint).
    numeric : sequence of str
        Columns that must parse as floats (empty cells are NaN when
        ``allow_empty_numeric``).
    integer : sequence of str
        Columns that must be whole numbers, no empty cells.
    text : sequence of str
        Columns read as non-empty strings.
    optional : sequence of str
        Columns that may be absent; checked like the others when present.
    categorical : bool
        Text columns as pandas categoricals (the same values; parsed straight to integer
        codes, for long tables that repeat a few names).

    Returns
    -------
    pandas.DataFrame
    """
    from .csvdialect import read_csv_frame

    path = check_input_file(path)
    dtypes = {c: "category" if categorical else str for c in text}
    data = path.read_bytes()
    # the dialect (separator, decimal mark, byte-order mark) is the file's own: csvdialect;
    # skipinitialspace only acts on spaces: a file without any parses the same without it,
    # a third faster
    df, dialect = read_csv_frame(path, data, dtype=dtypes, skipinitialspace=b" " in data, keep_default_na=True,
                                 na_values=["", "NaN", "nan", "NA"])
    if not all(_as_written(df[c]) for c in df.columns if c in text):
        # names pandas did not keep as written ("NA", "None", "null" read as missing, "01" as
        # the category 1): the text columns read again as plain text (an empty cell is then
        # "", refused below)
        others = {c: _NA_CELLS for c in df.columns if c not in text}
        df, dialect = read_csv_frame(path, data, dtype={c: str for c in text}, skipinitialspace=b" " in data,
                                     keep_default_na=False, na_values=others)
        if categorical:
            df = df.astype({c: "category" for c in df.columns if c in text})
    expected_names = [*required, *numeric, *integer, *text, *optional]
    missing = [c for c in required if c not in df.columns]
    if missing:
        col = missing[0]
        hint = column_hint(col, df.columns, expected_names, missing=missing)
        expected = header or ",".join(required)
        raise InputFileError(path, f"missing column; expected header '{expected}'{hint}", field=col)
    if df.empty:
        raise InputFileError(path, f"no data rows after the header '{','.join(df.columns)}'")
    present = set(df.columns)
    for col in [c for c in numeric if c in present]:
        df[col] = _to_float(df[col], path, col, allow_empty=allow_empty_numeric, decimal=dialect.decimal)
    for col in [c for c in integer if c in present]:
        df[col] = _to_int(df[col], path, col, decimal=dialect.decimal)
    for col in [c for c in text if c in present]:
        df[col] = _stripped_names(df[col], path, col)
    return df


def _as_written(s) -> bool:
    """Whether a text column holds its cells as written: no cell read as missing, and the
    categories (when categorical) text, not numbers that pandas inferred."""
    import pandas as pd

    if s.isna().any():
        return False
    return not isinstance(s.dtype, pd.CategoricalDtype) or pd.api.types.is_string_dtype(s.cat.categories)


def _stripped_names(s, path, col):
    """A text column with its values stripped; names repeat (cameras, markers), so each
    distinct value is stripped once and the column rebuilt from the codes (a categorical
    column stays categorical, its codes as parsed)."""
    import pandas as pd

    if isinstance(s.dtype, pd.CategoricalDtype):
        codes, uniques = s.cat.codes.to_numpy(), s.cat.categories
    else:
        codes, uniques = pd.factorize(s, use_na_sentinel=True)
    stripped = pd.Index(uniques).astype(str).str.strip()
    bad = (codes < 0) | (np.asarray(stripped == "")[np.maximum(codes, 0)] if len(stripped) else True)
    if np.any(bad):
        row = int(np.flatnonzero(bad)[0]) + 2
        raise InputFileError(path, "empty value, expected a name", row=row, field=col)
    if isinstance(s.dtype, pd.CategoricalDtype):
        merged, names = pd.factorize(stripped)              # " T1" and "T1" are one name
        return pd.Series(pd.Categorical.from_codes(merged[codes], names), index=s.index, name=s.name)
    return pd.Series(pd.array(np.asarray(stripped, dtype=object), dtype=s.dtype).take(codes), index=s.index,
                     name=s.name)


def _to_float(s, path, col, *, allow_empty, decimal="."):
    import pandas as pd

    from .csvdialect import POINT_NUMBER, number_hint

    if s.dtype.kind in "fiu":
        out = s.astype(float)
    else:
        if decimal == ",":
            # a decimal-comma file whose column pandas could not read as numbers: a cell with
            # a decimal point among decimal commas is ambiguous (1.234 or 1234?), refused
            # (pandas may have parsed some chunks of a long column as numbers: only text is
            # a cell as written)
            is_text = np.fromiter((isinstance(v, str) for v in s.to_numpy(object)), bool, len(s))
            cells = s.astype(str).str.strip()
            dotted = is_text & cells.str.fullmatch(POINT_NUMBER.pattern).to_numpy(bool, na_value=False)
            if dotted.any():
                i = int(np.flatnonzero(dotted)[0])
                raise InputFileError(path, f"'{s.iloc[i]}' is not a number{number_hint(s.iloc[i], decimal)}",
                                     row=i + 2, field=col)
            out = pd.to_numeric(s.where(~is_text, cells.str.replace(",", ".", regex=False)), errors="coerce")
        else:
            out = pd.to_numeric(s, errors="coerce")
        bad = out.isna() & s.notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputFileError(path, f"'{s.iloc[i]}' is not a number{number_hint(s.iloc[i], decimal)}",
                                 row=i + 2, field=col)
    if not allow_empty and out.isna().any():
        i = int(np.flatnonzero(out.isna().to_numpy())[0])
        raise InputFileError(path, "empty value, expected a number", row=i + 2, field=col)
    if np.isinf(out.to_numpy()).any():
        i = int(np.flatnonzero(np.isinf(out.to_numpy()))[0])
        raise InputFileError(path, "infinite value, expected a finite number", row=i + 2, field=col)
    return out


def _to_int(s, path, col, *, decimal="."):
    f = _to_float(s, path, col, allow_empty=False, decimal=decimal)
    arr = f.to_numpy()
    frac = arr != np.round(arr)
    if frac.any():
        i = int(np.flatnonzero(frac)[0])
        raise InputFileError(path, f"'{s.iloc[i]}' is not a whole number", row=i + 2, field=col)
    return f.astype(np.int64)


#: Largest jump between consecutive frame numbers accepted (1000 s at 100 Hz): beyond, a
#: frame number is taken for a typo rather than allocating a huge mostly-empty array.
MAX_FRAME_JUMP = 100_000


def check_frame_jumps(path, frames) -> None:
    """Refuse frame numbers with an implausible jump (e.g. ``99999999`` typed for ``999``)."""
    frames = np.asarray(frames)
    steps = np.diff(frames)
    if steps.size and np.all(steps >= 0):     # frames in order (the usual file): no sort needed
        k = int(np.argmax(steps))
        if steps[k] > MAX_FRAME_JUMP:
            raise _frame_jump(path, frames[k], frames[k + 1], k + 3)
        return
    u = np.unique(frames)
    if u.size < 2:
        return
    jumps = np.diff(u)
    k = int(np.argmax(jumps))
    if jumps[k] > MAX_FRAME_JUMP:
        raise _frame_jump(path, u[k], u[k + 1], int(np.flatnonzero(frames == u[k + 1])[0]) + 2)


def _frame_jump(path, before, after, row):
    return InputFileError(path, f"frame {after} follows frame {before}: a jump of {after - before} frames "
                                "(frames are consecutive sample indices; a typo?)", row=row, field="frame")


def first_duplicate(df, keys):
    """(row, first_row) of the first duplicated key combination, file row numbers; or None.

    The key columns become integer codes combined into one int64 per row, so the check is a
    comparison of neighbours when the rows are in key order (the usual file) and one sort
    otherwise."""
    key = _combined_codes(df, keys)
    if key is None:
        return _first_duplicate_pandas(df, keys)
    if key.size < 2 or np.all(key[1:] > key[:-1]):
        return None
    order = np.argsort(key, kind="stable")       # equal keys keep file order: the first is the earliest
    ordered = key[order]
    again = ordered[1:] == ordered[:-1]
    if not again.any():
        return None
    i = int(order[1:][again].min())              # the earliest row that repeats an earlier one
    first = int(np.flatnonzero(key == key[i])[0])
    return int(df.index[i]) + 2, int(df.index[first]) + 2


def _combined_codes(df, keys):
    """One int64 per row, equal exactly where every key column is equal (NaN equal to NaN,
    as in pandas' duplicated); None when the codes' ranges would overflow int64."""
    import pandas as pd

    key = np.zeros(len(df), np.int64)
    size = 1
    for col in keys:
        s = df[col]
        if isinstance(s.dtype, pd.CategoricalDtype):
            codes, n = s.cat.codes.to_numpy().astype(np.int64) + 1, len(s.cat.categories) + 1
        elif s.dtype.kind in "iu" and len(s) and int(s.max()) - int(s.min()) < 4 * len(s) + 1024:
            codes = s.to_numpy().astype(np.int64) - int(s.min())
            n = int(codes.max()) + 1
        else:
            codes, uniques = pd.factorize(s, use_na_sentinel=False)
            codes, n = codes.astype(np.int64), len(uniques)
        if size * max(n, 1) >= 2 ** 62:
            return None
        key = key * n + codes
        size *= max(n, 1)
    return key


def _first_duplicate_pandas(df, keys):
    dup = df.duplicated(subset=list(keys), keep=False).to_numpy()
    if not dup.any():
        return None
    sub = df.loc[dup, list(keys)]
    later = sub.duplicated(keep="first").to_numpy()
    i = int(sub.index[np.flatnonzero(later)[0]])
    first = df.index[(df[list(keys)] == df.loc[i, list(keys)]).all(axis=1)][0]
    return i + 2, int(first) + 2


def _time_resolution_s(t: np.ndarray) -> float:
    """Half the last written digit of a time column: 5e-7 s for 6 decimals, 0 when the
    values are not all whole multiples of a power of ten down to 1e-12 s."""
    scaled_max = np.max(np.abs(t), initial=0.0)
    for decimals in range(13):
        x = t * 10.0 ** decimals
        # a value parsed from text is within a few float ulps of a whole number of digits
        if np.all(np.abs(x - np.round(x)) <= 1e-6 + 8 * np.finfo(float).eps * scaled_max * 10.0 ** decimals):
            return 0.5 * 10.0 ** -decimals
    return 0.0


def rate_from_time(time_s, frames=None) -> float | None:
    """Sampling rate of an evenly spaced time column, snapped to the nominal rate when the
    difference is only the rounding of the written times.

    A 120 Hz time column written with 6 decimals (0.008333, 0.016667, ...) gives
    120.0048 Hz from its median step; every time stamp is nevertheless within 0.5e-6 s of
    ``t0 + frame / 120``, so the rate is 120 Hz. The candidates, simplest first, are whole
    numbers of Hz, then one and two decimals, then the NTSC rates ``k * 1000 / 1001``; the
    first one whose time stamps, rounded as the column was, can give the column is
    returned, else the least-squares rate.

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Seconds (NaN allowed for frames that are absent).
    frames : array_like of int, shape (T,), optional
        Frame numbers of the rows (default ``0 .. T-1``); gaps in them are allowed.

    Returns
    -------
    float or None
        Hz; None when fewer than two finite times or the time does not increase.
    """
    t = np.asarray(time_s, dtype=float)
    f = np.arange(t.size, dtype=float) if frames is None else np.asarray(frames, dtype=float)
    ok = np.isfinite(t)
    t, f = t[ok], f[ok]
    if t.size < 2 or not np.all(np.diff(t) > 0) or f[-1] == f[0]:
        return None
    slope = np.polyfit(f - f[0], t - t[0], 1)[0]  # seconds per frame, least squares
    if not slope > 0:
        return None
    raw = 1.0 / slope
    # every written time is the true one rounded: t = t0 + f / r + e with |e| <= q, so the
    # spread of t - f / r is at most 2q (plus float noise) for the true rate
    allowed = 2.0 * _time_resolution_s(t) + 64 * np.finfo(float).eps * max(1.0, float(np.max(np.abs(t))))
    candidates = [round(raw), round(raw, 1), round(raw, 2), round(raw * 1.001) * 1000.0 / 1001.0]
    for r in candidates:
        if r > 0 and np.ptp(t - (f - f[0]) / r) <= allowed:
            return float(r)
    return float(raw)


def on_time_grid(time_s, frames, rate_hz) -> bool:
    """Whether the time stamps lie on the grid ``t0 + (frame - f0) / rate_hz``, shape (T,) s
    and (T,): :func:`mocap.core.timegrid.time_grid`'s rule (each stamp within its written
    rounding plus 0.5 % of a step); False for fewer than two times or a NaN."""
    t = np.asarray(time_s, float)
    return t.size >= 2 and time_grid(t, frames, rate_hz=rate_hz).ok


def even_time_rate(path, time_s, frames) -> float | None:
    """Rate of an increasing ``time_s`` column, Hz, refusing one that is not evenly spaced.

    The rate is :func:`~mocap.io.tables.rate_from_time`'s (the nominal rate when the
    differences are the rounding of the written times). The column is evenly spaced when
    the stamps lie on one grid (:func:`mocap.core.timegrid.time_grid`): every time stamp is
    within its written rounding plus 0.5 % of a step of ``t0 + (frame - f0) / rate`` (a
    120 Hz column written to 1 ms has steps of 8 and 9 ms; a clock that wobbles by a few
    thousandths of a step is even, one that drifts is not). When the grid at that rate does
    not fit but another does, its rate is returned.

    Parameters
    ----------
    path : path-like
        The file, for the error message.
    time_s : ndarray, shape (T,)
        Seconds, increasing.
    frames : ndarray of int, shape (T,)
        Frame numbers, increasing (gaps allowed).

    Returns
    -------
    float or None
        Hz; None for fewer than two frames.
    """
    t = np.asarray(time_s, float)
    f = np.asarray(frames, float)
    dt = np.diff(t) / np.diff(f)                 # per frame (frames may be absent from the file)
    if not (dt.size and np.all(np.isfinite(dt)) and np.median(dt) > 0):
        return None
    rate = rate_from_time(t, f) or 1.0 / float(np.median(dt))
    grid = time_grid(t, f, rate_hz=rate)
    if grid.ok:
        return rate
    if grid.problem == "not increasing":
        k = grid.index
        raise InputFileError(path, f"time_s is not evenly spaced: frame {int(f[k])} is at {t[k]:.9g} s, not after "
                                   f"frame {int(f[k - 1])} at {t[k - 1]:.9g} s (time must increase)", field="time_s")
    fitted = time_grid(t, f)
    if fitted.ok:
        return fitted.rate_hz
    k, dev, q = grid.index, grid.deviation_s, grid.resolution_s
    allowed = (f"the column's rounding, {q:.3g} s, plus {GRID_JITTER:.1%} of a step" if q else
               f"{GRID_JITTER:.1%} of a step (the times are written in full)")
    raise InputFileError(path, f"time_s is not evenly spaced: frame {int(f[k])} is at {t[k]:.9g} s, {dev:+.6g} s "
                               f"from the {rate:.6g} Hz grid t0 + (frame - f0) / rate, more than "
                               f"{grid.tolerance_s:.3g} s ({allowed}): "
                               "resample first", field="time_s")
