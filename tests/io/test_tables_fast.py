"""The fast CSV writer (mocap.io.tables.write_table) writes the same bytes as pandas' to_csv."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mocap.io.tables import format_csv, write_table


def mixed_table(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(0, 1, n) * 10.0 ** rng.integers(-15, 15, n)
    x[::7] = np.nan
    x[1:6] = [np.inf, -np.inf, -0.0, 1e16, 123456789012.0]
    s = rng.choice(["measured", "filled", "missing", "a,b", 'q"x', "line\nbreak", "nan", " pad "], n).astype(object)
    s[3] = None
    return pd.DataFrame({"frame": np.arange(n) + 10, "x_m": x, "f32": rng.random(n).astype(np.float32),
                         "flag": rng.integers(0, 2, n).astype(np.int8), "u16": rng.integers(0, 9, n).astype(np.uint16),
                         "ok": rng.random(n) > 0.5, "status": s, "all_nan": np.full(n, np.nan),
                         "comma,name": np.round(rng.normal(0, 1e3, n), 4)})


@pytest.mark.parametrize("fmt", ["%.9g", "%.6g", "%.4f", "%.6f"])
def test_fast_writer_matches_pandas_bytes(fmt):
    df = mixed_table()
    assert format_csv(df, float_format=fmt) == df.to_csv(index=False, float_format=fmt, na_rep="")
    empty = df.iloc[:0]
    assert format_csv(empty, float_format=fmt) == empty.to_csv(index=False, float_format=fmt, na_rep="")
    one = df[["status"]]
    assert format_csv(one, float_format=fmt) == one.to_csv(index=False, float_format=fmt, na_rep="")


def test_write_table_file_bytes_and_fallback(tmp_path):
    df = mixed_table(300, seed=1)
    write_table(tmp_path / "a.csv", df)
    df.to_csv(tmp_path / "b.csv", index=False, float_format="%.9g", na_rep="")
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    # a kind the fast path does not handle (dates, mixed objects) goes through pandas
    odd = pd.DataFrame({"when": pd.date_range("2024-01-01", periods=3), "mixed": [1, "a", 2.5]})
    assert format_csv(odd) is None
    write_table(tmp_path / "c.csv", odd)
    assert (tmp_path / "c.csv").read_text() == odd.to_csv(index=False, float_format="%.9g", na_rep="")


@pytest.mark.parametrize("fmt", ["%.17g", "%.6f", "%.9f", "%d"])
def test_format_floats_is_numpy_char_mod(fmt):
    from mocap.io.tables import format_floats, join_rows

    rng = np.random.default_rng(3)
    x = rng.normal(0, 1, 500) * 10.0 ** rng.integers(-8, 8, 500)
    if fmt == "%d":
        x = np.round(x)
    expect = np.char.mod(fmt, x).tolist()
    assert format_floats(x, fmt) == expect
    y = x.copy()
    y[[4, 9]] = np.nan
    got = format_floats(np.nan_to_num(y), fmt, na="NaN", missing=np.isnan(y))
    assert got[4] == got[9] == "NaN" and got[:4] == expect[:4]
    body = join_rows([got, expect], sep="\t", end="\t")
    assert body == "".join(f"{a}\t{b}\t\n" for a, b in zip(got, expect))
    assert join_rows([[], []]) == ""


def test_kinds_and_formats_beyond_the_fast_path_keep_pandas_bytes():
    """uint64 above int64's range, nullable integers, no columns, 20-digit formats."""
    big = pd.DataFrame({"a": np.array([2**63 + 5, 1], np.uint64)})
    assert format_csv(big) == big.to_csv(index=False, na_rep="")
    nullable = pd.DataFrame({"a": pd.array([1, None], dtype="Int64")})
    assert format_csv(nullable) is None                      # pandas writes <NA> as ""
    empty = pd.DataFrame(index=range(3))
    assert format_csv(empty) == empty.to_csv(index=False)
    x = pd.DataFrame({"x": [0.1, np.nan, -1e300]})
    assert format_csv(x, float_format="%.20g") == x.to_csv(index=False, float_format="%.20g", na_rep="")


def test_categorical_text_columns_match_pandas_bytes():
    df = mixed_table()
    cat = df.assign(status=df["status"].astype("category"),
                    code=pd.Categorical.from_codes(np.arange(len(df)) % 3 - (np.arange(len(df)) % 11 == 0),
                                                   ["measured", "filled, then", 'q"x']))
    assert format_csv(cat) == cat.to_csv(index=False, float_format="%.9g", na_rep="")
    numbers = df[["frame"]].assign(c=pd.Categorical([1, 2] * (len(df) // 2)))   # non-text categories: pandas
    assert format_csv(numbers) is None
