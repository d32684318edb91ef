"""Validated CSV reading: every problem becomes an error naming file, row and field.

Rows are numbered as lines of the file: the header is row 1, the first data row is 2.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from ..core.hints import closest


def write_table(path, df, *, float_format: str = "%.9g") -> None:
    """Write a DataFrame as CSV atomically (NaN as empty cells, 9 significant digits)."""
    from .atomic import atomic_write

    with atomic_write(path) as fh:
        df.to_csv(fh, index=False, float_format=float_format, na_rep="")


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


def read_csv_checked(path, *, required, numeric=(), integer=(), text=(), optional=(), allow_empty_numeric=True,
                     header=None):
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

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    path = check_input_file(path)
    dtypes = {c: str for c in text}
    try:
        df = pd.read_csv(path, dtype=dtypes, skipinitialspace=True, keep_default_na=True,
                         na_values=["", "NaN", "nan", "NA"])
    except pd.errors.EmptyDataError:
        raise InputFileError(path, "empty file") from None
    except pd.errors.ParserError as exc:
        raise InputFileError(path, f"not a valid CSV table ({str(exc).strip().splitlines()[-1]})") from None
    except UnicodeDecodeError:
        raise InputFileError(path, "not a text CSV file") from None
    df.columns = [str(c).strip() for c in df.columns]
    for col in required:
        if col not in df.columns:
            same_case = [c for c in df.columns if c.lower() == col.lower()]
            near = same_case[0] if same_case else closest(col, df.columns)
            hint = f" (found '{near}': misspelt?)" if near else ""
            expected = header or ",".join(required)
            raise InputFileError(path, f"missing column; expected header '{expected}'{hint}", field=col)
    if df.empty:
        raise InputFileError(path, f"no data rows after the header '{','.join(df.columns)}'")
    present = set(df.columns)
    for col in [c for c in numeric if c in present]:
        df[col] = _to_float(df[col], path, col, allow_empty=allow_empty_numeric)
    for col in [c for c in integer if c in present]:
        df[col] = _to_int(df[col], path, col)
    for col in [c for c in text if c in present]:
        s = df[col]
        bad = s.isna() | (s.str.strip() == "")
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0]) + 2
            raise InputFileError(path, "empty value, expected a name", row=row, field=col)
        df[col] = s.str.strip()
    return df


def _to_float(s, path, col, *, allow_empty):
    import pandas as pd

    if s.dtype.kind in "fiu":
        out = s.astype(float)
    else:
        out = pd.to_numeric(s, errors="coerce")
        bad = out.isna() & s.notna()
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise InputFileError(path, f"'{s.iloc[i]}' is not a number", row=i + 2, field=col)
    if not allow_empty and out.isna().any():
        i = int(np.flatnonzero(out.isna().to_numpy())[0])
        raise InputFileError(path, "empty value, expected a number", row=i + 2, field=col)
    if np.isinf(out.to_numpy()).any():
        i = int(np.flatnonzero(np.isinf(out.to_numpy()))[0])
        raise InputFileError(path, "infinite value, expected a finite number", row=i + 2, field=col)
    return out


def _to_int(s, path, col):
    f = _to_float(s, path, col, allow_empty=False)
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
    u = np.unique(np.asarray(frames))
    if u.size < 2:
        return
    jumps = np.diff(u)
    k = int(np.argmax(jumps))
    if jumps[k] > MAX_FRAME_JUMP:
        row = int(np.flatnonzero(np.asarray(frames) == u[k + 1])[0]) + 2
        raise InputFileError(path, f"frame {u[k + 1]} follows frame {u[k]}: a jump of {jumps[k]} frames "
                                   "(frames are consecutive sample indices; a typo?)", row=row, field="frame")


def first_duplicate(df, keys):
    """(row, first_row) of the first duplicated key combination, file row numbers; or None."""
    dup = df.duplicated(subset=list(keys), keep=False).to_numpy()
    if not dup.any():
        return None
    sub = df.loc[dup, list(keys)]
    later = sub.duplicated(keep="first").to_numpy()
    i = int(sub.index[np.flatnonzero(later)[0]])
    first = df.index[(df[list(keys)] == df.loc[i, list(keys)]).all(axis=1)][0]
    return i + 2, int(first) + 2
