"""CSV dialects of the files users bring: column separator, decimal mark, encoding.

Excel writes CSV the way the computer's region says. In most of Europe the columns are
separated by ``;`` and numbers have decimal commas (``0;cam1;T1;649,696484;100,5``);
"Text (Tab delimited)" separates them by tabs; "Unicode Text" is UTF-16 with tabs; "CSV
UTF-8" starts with a byte-order mark; lines end with CRLF; a sheet whose used range is
wider than the table pads every row with empty cells (``;;;``); LibreOffice and Google
Sheets in a decimal-comma region keep ``,`` between the columns and quote the numbers
(``0,cam1,T1,"649,696484","100,5"``).

:func:`sniff` finds the dialect from the first lines of a file; pandas parses the file
with it (``sep``, ``decimal``): :func:`read_csv_frame`. Every CSV reader of
:mod:`mocap.io` goes through this module (docs/formats.md, "CSV dialects").
"""

from __future__ import annotations

import codecs
import csv
import io
import re
from dataclasses import dataclass

from ..core.errors import InputFileError

#: Column separators, in the order they win when several split every sampled line alike
#: (``1,5;2,5`` is two columns of decimal commas, not three).
SEPARATORS = (";", "\t", ",")
_SEP_NAMES = {",": "','", ";": "';'", "\t": "tabs"}

#: Bytes sampled to decide the dialect (whole lines of it), and lines at most.
_SAMPLE_BYTES = 1 << 16
_SAMPLE_LINES = 64

_QUOTED = re.compile(r'"(?:[^"]|"")*"')
COMMA_NUMBER = re.compile(r"[-+]?(?:\d+,\d*|,\d+)(?:[eE][-+]?\d+)?")
POINT_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+)(?:[eE][-+]?\d+)?")
_GROUPED_NUMBER = re.compile(r"[-+]?\d{1,3}(?:([.,' \u00a0])\d{3})+(?:[.,]\d+)?")


@dataclass(frozen=True)
class CsvDialect:
    """How a CSV file is written.

    Attributes
    ----------
    sep : str
        Column separator: ``","``, ``";"`` or ``"\\t"``.
    decimal : str
        Decimal mark of its numbers: ``"."`` or ``","``.
    encoding : str
        ``"utf-8"``, ``"utf-8-sig"`` (UTF-8 after a byte-order mark) or ``"utf-16"``.
    """

    sep: str = ","
    decimal: str = "."
    encoding: str = "utf-8"

    @property
    def standard(self) -> bool:
        """Whether this is the dialect mocap writes (commas, decimal points, UTF-8)."""
        return self.sep == "," and self.decimal == "." and self.encoding == "utf-8"

    def describe(self) -> str:
        """``"separated by ';' with decimal commas"``, ``"separated by ','"`` ..."""
        text = f"separated by {_SEP_NAMES[self.sep]}"
        if self.decimal == ",":
            text += " with decimal commas"
        return text


def as_utf8(path, data: bytes) -> tuple[bytes, str]:
    """The file's bytes as UTF-8 without a byte-order mark, and the encoding they had.

    A UTF-8 byte-order mark (Excel's "CSV UTF-8") is dropped; UTF-16 with a byte-order mark
    (Excel's "Unicode Text") is converted. Other bytes are left for pandas to decode
    (:func:`not_text_error` says where they stop being UTF-8).
    """
    if data.startswith(codecs.BOM_UTF8):
        return data[len(codecs.BOM_UTF8):], "utf-8-sig"
    if data.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        try:
            return data.decode("utf-16").encode("utf-8"), "utf-16"
        except UnicodeDecodeError:
            raise InputFileError(path, "not a text CSV file (a UTF-16 byte-order mark, then bytes that are not "
                                       "UTF-16 text)") from None
    return data, "utf-8"


def _sample_lines(data: bytes) -> list[str]:
    """The first non-blank lines of ``data`` (whole lines only, at most ``_SAMPLE_LINES``)."""
    first = data.find(b"\n")
    limit = max(_SAMPLE_BYTES, first + 1)            # the header whole, however long
    sample = data[:limit]
    if len(data) > limit:
        cut = max(sample.rfind(b"\n"), sample.rfind(b"\r"))
        sample = sample[:cut] if cut > 0 else sample
    lines = [ln for ln in sample.decode("utf-8", errors="replace").splitlines() if ln.strip()]
    return lines[:_SAMPLE_LINES]


def _rows(lines, sep: str) -> list[list[str]]:
    """The cells of text lines as the csv module splits them (quotes removed); a line it
    cannot split (a NUL byte, a cell beyond its size limit: not a table) is split at
    ``sep`` as it stands, for the sniffing and the messages only."""
    rows = []
    for line in lines:
        try:
            rows.append(next(csv.reader([line], delimiter=sep), []))
        except csv.Error:
            rows.append(line.split(sep))
    return rows


def sniff(data: bytes, *, header: bool = True) -> CsvDialect:
    """The separator and decimal mark of CSV bytes (UTF-8, no byte-order mark).

    The separator is the one of ``; <tab> ,`` in the first line that splits the most sampled
    lines (outside quotes) into as many cells as the first line, ``;`` before tab before
    ``,`` between equals (``1,5;2,5`` is two cells of decimal commas); ``,`` when the first
    line has none (one column). The
    decimal mark is ``,`` when more sampled cells are numbers with a decimal comma
    (``649,696484``; quoted in a comma-separated file) than with a decimal point, and, in a
    comma-separated file, when no cell has a decimal point.

    Parameters
    ----------
    data : bytes
    header : bool
        Whether the first line is a header (its cells are not counted as numbers).

    Returns
    -------
    CsvDialect
    """
    lines = _sample_lines(data)
    if not lines:
        return CsvDialect()
    bare = [_QUOTED.sub('""', ln) for ln in lines]
    # the separator the first line has that splits the most lines like it (SEPARATORS'
    # order between equals); none in the first line: one column, ","
    score = {s: sum(ln.count(s) == bare[0].count(s) for ln in bare) for s in SEPARATORS if bare[0].count(s)}
    sep = max(score, key=lambda s: (score[s], -SEPARATORS.index(s))) if score else ","
    n_comma = n_point = 0
    for row in _rows(lines[1:] if header else lines, sep):
        for cell in row:
            cell = cell.strip()
            if COMMA_NUMBER.fullmatch(cell):
                n_comma += 1
            elif POINT_NUMBER.fullmatch(cell):
                n_point += 1
    # Between commas a decimal comma can only be quoted; beside unquoted decimal points a
    # quoted "1,024" is a thousands separator (refused by number_hint), not 1.024.
    decimal = "," if n_comma > n_point and not (sep == "," and n_point) else "."
    return CsvDialect(sep=sep, decimal=decimal)


def number_hint(value, decimal: str) -> str:
    """A note for a cell that is not a number, when it is one in another notation:
    ``" (a decimal comma, in a file read with decimal points ...)"``; ``""``
    otherwise."""
    v = str(value).strip().strip('"').strip()
    if decimal == "." and COMMA_NUMBER.fullmatch(v) and not _GROUPED_NUMBER.fullmatch(v):
        return (" (a decimal comma, in a file read with decimal points: write "
                f"{v.replace(',', '.')}, one decimal mark throughout)")
    if decimal == "," and POINT_NUMBER.fullmatch(v) and not _GROUPED_NUMBER.fullmatch(v):
        return (" (a decimal point, in a file read with decimal commas: one decimal mark "
                "throughout, or it is ambiguous: 1.234 could be 1234)")
    if _GROUPED_NUMBER.fullmatch(v):
        return " (thousands separators are not read: write the number without them)"
    return ""


def _line(data: bytes, row: int) -> str:
    """Line ``row`` (1-based) of the file, for a message; ``""`` when there is none."""
    lines = data.decode("utf-8", errors="replace").splitlines()
    return lines[row - 1] if 0 < row <= len(lines) else ""


def field_count_error(path, data: bytes, dialect: CsvDialect, row: int, saw: int, expected: int,
                      header=None) -> InputFileError:
    """The one-line error for a row with more cells than the header names (or, without a
    header, than the first row has).

    Says what was found, what was expected, the dialect the file was read in, and, when the
    row has two whole numbers side by side in a comma-separated file, that decimal commas
    split numbers in two; a row that ends with separators is said to.
    """
    if header is not None:
        names = dialect.sep.join(str(h) for h in header) if dialect.sep != "\t" else ", ".join(map(str, header))
        if len(names) > 80:
            names = names[:77] + "..."
        text = f"{saw} values, expected {expected} as in the header '{names}'"
    else:
        text = f"{saw} values, expected {expected} like the first row"
    text += f" (the file is {dialect.describe()})"
    line = _line(data, row)
    if dialect.sep == ",":
        cells = [c.strip() for c in _rows([line], ",")[0]]
        pair = next((f"{a},{b}" for a, b in zip(cells, cells[1:]) if a.lstrip("+-").isdigit() and b.isdigit()), None)
        if pair is not None:
            return InputFileError(path, text + f": decimal commas in a comma-separated file? ('{pair}' reads as two "
                                               "values) Quote such numbers, separate the columns by ';' or write "
                                               "decimal points", row=row)
    if line.rstrip("\r\n").endswith(dialect.sep):
        return InputFileError(path, text + ": the row ends with empty cells the header does not have", row=row)
    return InputFileError(path, text, row=row)


_EXPECTED_FIELDS = re.compile(r"Expected (\d+) fields in line (\d+), saw (\d+)")


def not_text_error(path, data: bytes) -> InputFileError:
    """The one-line error for bytes that are not UTF-8: the row of the first bad byte, and
    what to save instead (Excel's plain "CSV" is the computer's 8-bit code page)."""
    if b"\0" in data[:4096]:
        return InputFileError(path, "not a text CSV file (binary data)")
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        row = data.count(b"\n", 0, exc.start) + 1
        return InputFileError(path, f"not UTF-8 text (byte 0x{data[exc.start]:02x}): save it as UTF-8 "
                                    "(Excel: 'CSV UTF-8')", row=row)
    return InputFileError(path, "not a text CSV file")


def read_csv_frame(path, data: bytes, *, header=True, **kwargs):
    """Parse CSV bytes with pandas in their own dialect.

    The byte-order mark is dropped (UTF-16 converted), the dialect sniffed
    (:func:`sniff`), and pandas reads the table with that ``sep`` and ``decimal``. Columns
    without a name that are empty in every row (Excel's ``;;;``) and empty rows at the end
    are dropped; a row with more cells than the header names is refused
    (:func:`field_count_error`) rather than read with its first cells as an index.

    Parameters
    ----------
    path : path-like
        The file, for the messages.
    data : bytes
        Its contents.
    header : bool
        Whether the first line names the columns.
    **kwargs
        More arguments for :func:`pandas.read_csv` (``dtype``, ``na_values`` ...).

    Returns
    -------
    df : pandas.DataFrame
        Column names stripped of spaces.
    dialect : CsvDialect
    """
    import pandas as pd

    data, encoding = as_utf8(path, data)
    found = sniff(data, header=header)
    dialect = CsvDialect(found.sep, found.decimal, encoding)
    try:
        # pandas takes no decimal mark equal to the separator: quoted decimal commas between
        # commas stay text, converted by the caller (tables._to_float)
        decimal = "." if dialect.decimal == dialect.sep else dialect.decimal
        df = pd.read_csv(io.BytesIO(data), sep=dialect.sep, decimal=decimal,
                         header=0 if header else None, **kwargs)
    except pd.errors.EmptyDataError:
        raise InputFileError(path, "empty file") from None
    except pd.errors.ParserError as exc:
        m = _EXPECTED_FIELDS.search(str(exc))
        if m:
            expected, row, saw = (int(g) for g in m.groups())
            names = _header_cells(data, dialect) if header else None
            raise field_count_error(path, data, dialect, row, saw, expected, names) from None
        raise InputFileError(path, f"not a valid CSV table ({str(exc).strip().splitlines()[-1]})") from None
    except UnicodeDecodeError:
        raise not_text_error(path, data) from None
    if not isinstance(df.index, pd.RangeIndex):
        # pandas takes the first cells of rows longer than the header for an index
        names = _header_cells(data, dialect)
        raise field_count_error(path, data, dialect, 2, len(names) + df.index.nlevels, len(names), names) from None
    if header:
        df.columns = [str(c).strip() for c in df.columns]
        if any(c.startswith("Unnamed: ") for c in df.columns):
            cells = _header_cells(data, dialect)
            unnamed = [c for c, h in zip(df.columns, cells + [""] * len(df.columns)) if h == ""]
            empty = [c for c in unnamed if df[c].isna().all()]
            if empty:
                df = df.drop(columns=empty)
    if len(df) and df.shape[1] and not df.iloc[-1].notna().any():     # Excel's ;;;; rows at the end
        filled = df.notna().any(axis=1).to_numpy()
        df = df.iloc[:int(filled.nonzero()[0][-1]) + 1 if filled.any() else 0]
    return df, dialect


def _header_cells(data: bytes, dialect: CsvDialect) -> list[str]:
    """The cells of the first non-blank line, stripped (``""`` for an empty one)."""
    lines = _sample_lines(data)
    if not lines:
        return []
    return [c.strip() for c in _rows(lines[:1], dialect.sep)[0]]


def read_head(path, limit: int = _SAMPLE_BYTES) -> bytes:
    """The first ``limit`` bytes of a file, extended to the end of its first line."""
    with open(path, "rb") as fh:
        head = fh.read(limit)
        while head and b"\n" not in head and b"\r" not in head:
            more = fh.read(limit)
            if not more:
                break
            head += more
    return head


def header_names(path) -> tuple[list[str], CsvDialect]:
    """The column names of a CSV file (stripped; empty trailing ones, Excel's ``;;;``,
    left out) and its dialect, read from its first lines only.

    Returns
    -------
    names : list of str
    dialect : CsvDialect
    """
    head = read_head(path)
    if head.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        with open(path, "rb") as fh:                    # UTF-16 (rare): decode the whole file
            head = fh.read()
    data, encoding = as_utf8(path, head)
    found = sniff(data)
    dialect = CsvDialect(found.sep, found.decimal, encoding)
    names = _header_cells(data, dialect)
    while names and names[-1] == "":
        names.pop()
    return names, dialect
