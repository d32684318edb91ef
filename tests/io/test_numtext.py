"""mocap.io.numtext writes every number as Python's ``%`` operator does (C printf rounding)."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.io.numtext import cell_texts, format_cells, integer_cells, join_cells, parse_format, text_cells

FORMATS = ["%.9g", "%.6g", "%.1g", "%.0g", "%.12g", "%.13g", "%.15g", "%.16g", "%.17g", "%.20g", "%.2e", "%.0e",
           "%.14e", "%.15e", "%.16e", "%.22e", "%.6f", "%.9f", "%.4f", "%.0f", "%.25f"]


def values(seed=0, n=40_000):
    """Every magnitude, both signs, exact decimal ties, powers of ten and their neighbours."""
    rng = np.random.default_rng(seed)
    wide = rng.standard_normal(n) * 10.0 ** rng.integers(-40, 40, n)
    ties = np.concatenate([rng.integers(-10**6, 10**6, n // 4) / 1024.0,      # binary fractions: exact ties
                           rng.integers(-1000, 1000, n // 4) / 8.0,
                           np.round(rng.random(n // 4), 4)])
    tens = 10.0 ** np.arange(-30, 30)
    edges = np.concatenate([tens, np.nextafter(tens, 0), np.nextafter(tens, np.inf), 9.9999999995 * tens,
                            0.5 * tens, 999999999.5 * np.ones(1)])
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 2.2250738585072014e-308,
                        1.7976931348623157e308, 2.0 ** 52, 2.0 ** 53 + 2, 4503599627370495.5])
    return np.concatenate([wide, -wide[: n // 4], ties, edges, -edges, special])


@pytest.mark.parametrize("fmt", FORMATS)
def test_every_cell_is_python_percent_format(fmt):
    x = values()
    assert cell_texts(format_cells(x, fmt)) == [fmt % v for v in x.tolist()]


def test_missing_cells_take_their_text():
    x = np.array([1.25, np.nan, -3.0, 7.0])
    cells = format_cells(x, "%.9g", missing=np.isnan(x) | (x > 5), missing_text="NaN")
    assert cell_texts(cells) == ["1.25", "NaN", "-3", "NaN"]
    assert cell_texts(format_cells(x, "%.3f", missing=np.isnan(x))) == ["1.250", "", "-3.000", "7.000"]


def test_integers_and_text():
    rng = np.random.default_rng(1)
    ints = np.concatenate([rng.integers(-10**15, 10**15, 5000), [0, -1, 9, 10, 99, 100, np.iinfo(np.int64).max]])
    assert cell_texts(integer_cells(ints)) == ["%d" % v for v in ints.tolist()]
    words = np.array(["T1", "tip", "", "Ünïcode", "T1"], dtype=object)
    assert cell_texts(text_cells(words)) == list(words)


def test_rows_are_joined_with_delimiters():
    a, b = np.array([1.5, -2.0]), np.array(["x", "yz"], dtype=object)
    text = join_cells([format_cells(a, "%.3f"), text_cells(b), integer_cells([7, 10])], sep="\t", row_end="\t")
    assert text == b"1.500\tx\t7\t\n-2.000\tyz\t10\t\n"
    assert join_cells([]) == b""


def test_unsupported_formats_are_refused():
    assert parse_format("%.9g") == (9, "g") and parse_format("%10.3f") is None
    with pytest.raises(ValueError, match="expected"):
        format_cells([1.0], "%d")


@pytest.mark.parametrize("fmt", ["%.17g", "%.16e", "%.13g"])
def test_round_trip_digits_near_ties_and_powers_of_ten(fmt):
    """16-17 significant digits (double-double scaling): values a few ulps from a decimal
    tie of the last digit, every decade of the double range, and the shortest-repr
    neighbours of powers of ten, against Python."""
    rng = np.random.default_rng(7)
    sig = int(fmt[2:-1]) + (fmt[-1] == "e")
    X = rng.integers(-300, 300, 20_000)
    digits = rng.integers(10 ** (sig - 1), 10 ** sig, 20_000)
    ties = (digits + 0.5) * 10.0 ** (X - sig + 1)                 # nearest double to a tie
    near = np.concatenate([ties, np.nextafter(ties, 0), np.nextafter(ties, np.inf)])
    decades = 10.0 ** np.arange(-307, 308, dtype=float)
    x = np.concatenate([near, decades, np.nextafter(decades, 0), np.nextafter(decades, np.inf),
                        rng.standard_normal(5000) * 10.0 ** rng.integers(-320, 308, 5000)])
    assert cell_texts(format_cells(x, fmt)) == [fmt % v for v in x.tolist()]
    assert np.array_equal(np.array(cell_texts(format_cells(x, "%.17g")), dtype=float), x)   # lossless
