"""Numbers to text for long tables, vectorised, with the bytes of Python's ``%`` operator.

Writing a 10-minute trial means tens of millions of numbers; CPython formats about a
million a second, pandas fewer. Here a whole column becomes text at once. Each value is
scaled to an integer of the format's significant digits and its digits are taken with
integer arithmetic; every cell is then laid out in the same sequence of byte *slots*
(sign, the "0.000" of small numbers, each digit with a possible decimal point after it,
the exponent), a slot holding its character where the cell uses it and 0 where not.
Slots are stored slot-major, ``(slots, n)``, so every step is a long vectorised loop;
:func:`join_cells` stacks the columns and delimiters, transposes once to rows and drops
the zero bytes.

The rounding is C ``printf``'s (round half to even on the exact binary value): numpy rounds
a scaled value only where it lies clearly away from a tie; the rare values near a tie
(about one in a million), too large for an exact 53-bit integer, or not finite are
formatted by Python itself. So every cell is the text of ``fmt % value``;
``tests/io/test_numtext.py`` checks that on values of every magnitude.

A column of cells is a uint8 array of shape (slots, n); text must not contain NUL bytes.
"""

from __future__ import annotations

import functools
import re

import numpy as np

_FORMAT = re.compile(r"%\.(\d+)([efg])")
_POW10 = 10.0 ** np.arange(23)                     # exact in binary64 up to 10**22
_POW10_SIGNED = np.array([float(f"1e{k}") for k in range(-22, 23)])  # nearest binary64 to 10**k
_LIMIT = 2.0 ** 52                                 # scaled values must be exact integers below this
_ZERO, _DOT, _MINUS, _PLUS, _E = (np.uint8(ord(c)) for c in "0.-+e")
#: Largest precision per kind that the vectorised path can round exactly (17 significant
#: digits, 22 decimals); beyond, every value would be formatted by Python anyway.
_FAST_PRECISION = {"e": 16, "g": 17, "f": 22}
#: Significant digits up to which one binary64 product a * 10**k is precise enough (its
#: error leaves few values near a tie to Python); 13 to 17 digits (``%.17g`` round-trips
#: every double) scale in double-double arithmetic.
_SINGLE_SIG = 12
_DD_MAX_K = 280                                    # |k| of 10**k in the double-double table
_SPLIT = 134217729.0                               # 2**27 + 1, Dekker's splitter


def parse_format(fmt: str) -> tuple[int, str] | None:
    """``(precision, kind)`` of a ``"%.<p>{e,f,g}"`` format, or None for any other format."""
    m = _FORMAT.fullmatch(fmt)
    return (int(m.group(1)), m.group(2)) if m else None


def format_cells(x, fmt: str, *, missing=None, missing_text: str = "") -> np.ndarray:
    """Cells of ``fmt % v`` for every value of a float column.

    Parameters
    ----------
    x : array_like, shape (n,)
    fmt : str
        ``"%.<p>e"``, ``"%.<p>f"`` or ``"%.<p>g"`` (others: ValueError).
    missing : array_like of bool, shape (n,), optional
        Cells written as ``missing_text`` instead (default: none).
    missing_text : str

    Returns
    -------
    ndarray of uint8, shape (slots, n)
        Cell i is the non-zero bytes of column i.
    """
    spec = parse_format(fmt)
    if spec is None:
        raise ValueError(f"format {fmt!r}: expected '%.<digits>e', '%.<digits>f' or '%.<digits>g'")
    p, kind = spec
    x = np.asarray(x, dtype=float).reshape(-1)
    missing = np.zeros(x.size, bool) if missing is None else np.asarray(missing, bool).reshape(-1)
    if p > _FAST_PRECISION[kind]:       # beyond exact 53-bit integers: Python formats every cell
        texts = [missing_text if m else fmt % v for v, m in zip(x.tolist(), missing.tolist())]
        return _with_texts(np.zeros((0, x.size), np.uint8), np.ones(x.size, bool), texts)
    a = np.abs(x)
    finite = np.isfinite(a)
    if not finite.all():
        a[~finite] = 0.0
    slots, exact = _fixed_slots(a, p) if kind == "f" else _scientific_slots(a, p, kind)
    slow = ~(exact & finite) & ~missing
    regular = ~(slow | missing)
    cells = _materialise([(_MINUS, np.signbit(x)), *slots], regular)
    cells = _with_texts(cells, slow, [fmt % v for v in x[slow].tolist()])
    return _with_texts(cells, missing, [missing_text] * int(missing.sum()))


def integer_cells(values) -> np.ndarray:
    """Cells of ``"%d" % v`` for an integer column, shape (n,) -> (slots, n)."""
    v = np.asarray(values).reshape(-1).astype(np.int64)
    if v.size and v.min() == np.iinfo(np.int64).min:
        return text_cells([str(k) for k in v.tolist()])
    a = np.abs(v).astype(np.uint64)
    width = int(_digit_count(a).max()) if v.size else 1
    digits = _digits(a, width)
    shown = _significant(digits)
    slots = [(_MINUS, v < 0)] + [(digits[j], shown[j]) for j in range(width)]
    return _materialise(slots, np.ones(v.size, bool))


def text_cells(values) -> np.ndarray:
    """Cells of text values (UTF-8, no NUL), shape (n,) -> (slots, n); repeats cost little."""
    import pandas as pd

    codes, uniques = pd.factorize(np.asarray(values, dtype=object), use_na_sentinel=False)
    return coded_text_cells(codes, [str(u) for u in uniques])


def coded_text_cells(codes, texts) -> np.ndarray:
    """Cells of ``texts[code]`` for every code (ints, negative from the end), shape (n,) -> (slots, n)."""
    encoded = [t.encode("utf-8") for t in texts]
    width = max((len(b) for b in encoded), default=0) or 1
    table = np.zeros((width, len(encoded)), np.uint8)
    for i, b in enumerate(encoded):
        table[:len(b), i] = np.frombuffer(b, np.uint8)
    return table[:, np.asarray(codes, np.intp)]


def join_cells(columns, *, sep: str = ",", row_end: str = "") -> bytes:
    """Rows of delimited text: ``sep`` between cells, ``row_end`` and a line break after each row.

    Parameters
    ----------
    columns : list of ndarray, each (slots, n) uint8
        From :func:`format_cells`, :func:`integer_cells` or :func:`text_cells`.

    Returns
    -------
    bytes
        n lines of text.
    """
    if not columns:
        return b""
    n = columns[0].shape[1]
    tails = [sep.encode()] * (len(columns) - 1) + [row_end.encode() + b"\n"]
    blocks = []
    for cells, tail in zip(columns, tails):
        blocks.append(cells)
        blocks.append(np.broadcast_to(np.frombuffer(tail, np.uint8)[:, None], (len(tail), n)))
    rows = np.ascontiguousarray(np.concatenate(blocks, axis=0).T)   # (n, slots): text order
    # bytes.translate deletes the NUL slots 3-4x faster than a boolean compress.
    return rows.tobytes().translate(None, b"\0")


def cell_texts(cells) -> list[str]:
    """The cells of one column as Python strings (for checks and small tables)."""
    return join_cells([cells], sep="").decode("utf-8").split("\n")[:-1]


def _fixed_slots(a, p):
    """Slots of ``%.<p>f`` for finite a >= 0 (no sign), and where they are exact."""
    with np.errstate(over="ignore"):
        y = a * _POW10[p] if p <= 22 else np.full_like(a, np.inf)
    m, exact = _round_scaled(y)
    width = max(int(_digit_count(m).max()) if m.size else 1, p + 1)
    digits = _digits(m, width)
    shown = _significant(digits[:width - p])
    slots = [(digits[j], shown[j]) for j in range(width - p)]
    if p:
        slots.append((_DOT, True))
    return slots + [(digits[j], True) for j in range(width - p, width)], exact


def _scientific_slots(a, p, kind):
    """Slots of ``%.<p>e`` or ``%.<p>g`` for finite a >= 0 (no sign), and where they are exact."""
    sig = p + 1 if kind == "e" else max(p, 1)        # significant digits
    m, X, exact = _significand(a, sig)
    digits = _digits(m, sig)
    # small integer codes (int8: sig <= 17) keep the per-slot comparisons below cheap
    x8 = np.clip(X, -5, sig).astype(np.int8)
    if kind == "e":
        as_exp, kept = np.ones(m.size, bool), np.full(m.size, sig, np.int8)
    else:                                             # %g: no trailing zeros; exponent outside [-4, sig)
        as_exp = (x8 < -4) | (x8 >= sig)
        kept = sig - _trailing_zeros(digits)
    fixed = ~as_exp
    small = fixed & (x8 < 0)                          # 0.000ddd
    slots = [(_ZERO, small), (_DOT, small), (_ZERO, small & (x8 <= -2)), (_ZERO, small & (x8 <= -3)),
             (_ZERO, small & (x8 <= -4))]
    # digit j prints when significant or before the point of a fixed number; the point
    # follows digit X of a fixed number with digits after it, digit 0 of an exponent one
    shown = np.maximum(kept, np.where(fixed, np.maximum(x8 + 1, 0), 0).astype(np.int8))
    point_at = np.where(fixed & (kept > x8 + 1), x8, np.where(as_exp & (kept > 1), 0, -1)).astype(np.int8)
    for j in range(sig):
        slots.append((digits[j], shown > j))
        if j < sig - 1:
            slots.append((_DOT, point_at == j))
    if as_exp.any():
        ax = np.abs(X).astype(np.uint16)            # <= 324; 16-bit arithmetic is several times faster
        hundreds = ax // np.uint16(100)
        rest = ax - hundreds * np.uint16(100)
        tens = rest // np.uint16(10)
        sign = _PLUS + (x8 < 0).view(np.uint8) * (_MINUS - _PLUS)
        slots += [(_E, as_exp), (sign, as_exp),
                  (_ZERO + hundreds.astype(np.uint8), as_exp & (hundreds > 0)),
                  (_ZERO + tens.astype(np.uint8), as_exp),
                  (_ZERO + (rest - tens * np.uint16(10)).astype(np.uint8), as_exp)]
    return slots, exact


def _significand(a, sig):
    """Integer significand m (``sig`` digits) and decimal exponent X of a >= 0 as printf
    rounds them, and where that is exact; zero gives m = 0, X = 0."""
    if sig > _SINGLE_SIG:
        return _significand_wide(a, sig)
    pos = a > 0
    X = np.floor(np.log10(np.where(pos, a, 1.0))).astype(np.int64)
    y = _scale(a, sig - 1 - X)
    above = y >= _POW10[sig]     # zero (y = 0) is below without being off
    below = y < _POW10[sig - 1]
    below &= pos
    if above.any() or below.any():   # log10 is one off next to powers of ten
        X = X + above - below.astype(np.int64)
        y = _scale(a, sig - 1 - X)
    m, exact = _round_scaled(y)
    carry = m >= np.uint64(10 ** sig)  # 9.999...95 rounds up to 10.00...
    if carry.any():
        m = np.where(carry, m // np.uint64(10), m)
        X = X + carry
    if X.size and (X.min() < sig - 23 or X.max() > sig + 21):   # 10**k beyond the exact table
        exact &= np.abs(sig - 1 - X) <= 22
    return m, X, exact


def _significand_wide(a, sig):
    """:func:`_significand` for 13 to 17 digits, where a * 10**k nears or exceeds 2**53: the
    product is taken in double-double arithmetic (error below 1e-13 of a unit of the last digit), so
    only values within 1e-9 of a rounding tie, or beyond the 10**k table, are left to
    Python."""
    with np.errstate(over="ignore", invalid="ignore"):   # beyond the table: flagged inexact below
        return _significand_wide_unchecked(a, sig)


def _significand_wide_unchecked(a, sig):
    pos = a > 0
    X = np.floor(np.log10(np.where(pos, a, 1.0))).astype(np.int64)
    hi, lo = _scale_wide(a, sig - 1 - X)
    top, bottom = _POW10[sig], _POW10[sig - 1]       # exact binary64 for sig <= 22
    above = pos & ((hi > top) | ((hi == top) & (lo >= 0)))
    below = pos & ((hi < bottom) | ((hi == bottom) & (lo < 0)))
    shift = above.astype(np.int64) - below
    if shift.any():              # log10 is one off next to powers of ten
        X = X + shift
        hi, lo = _scale_wide(a, sig - 1 - X)
    whole = np.floor(hi)
    rest = (hi - whole) + lo                         # hi - whole is exact; |lo| <= ulp(hi) / 2
    more = np.floor(rest)
    frac = rest - more
    m = (whole.astype(np.int64) + more.astype(np.int64) + (frac > 0.5)).astype(np.uint64)
    exact = (np.abs(frac - 0.5) > 1e-9) & (np.abs(sig - 1 - X) <= _DD_MAX_K)
    carry = m >= np.uint64(10 ** sig)  # 9.999...95 rounds up to 10.00...
    if carry.any():
        m = np.where(carry, m // np.uint64(10), m)
        X = X + carry
    return m, X, exact


def _scale_wide(a, k):
    """a * 10**k as an unevaluated sum hi + lo (|lo| <= ulp(hi) / 2), relative error below
    2**-100 for |k| <= _DD_MAX_K (Dekker's exact product of a and the high part of 10**k,
    plus a times its low part); beyond, the caller flags the result inexact."""
    ph, pl = _pow10_double_double()
    i = np.clip(k, -_DD_MAX_K, _DD_MAX_K) + _DD_MAX_K
    b, b_lo = ph[i], pl[i]
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    err = ((ah * bh - p) + ah * bl + al * bh) + al * bl   # a * b - p, exactly
    t = err + a * b_lo
    hi = p + t
    return hi, t - (hi - p)                          # Fast2Sum: |p| >= |t|


def _split(x):
    """x = hi + lo with hi holding the top 26 bits (Dekker), so hi * hi' is exact."""
    t = x * _SPLIT
    hi = t - (t - x)
    return hi, x - hi


@functools.lru_cache(maxsize=1)
def _pow10_double_double():
    """10**k for |k| <= _DD_MAX_K as (hi, lo) arrays: hi the nearest binary64, lo the
    nearest binary64 to the remainder (exact rational arithmetic, once per process)."""
    from fractions import Fraction

    hi, lo = [], []
    for k in range(-_DD_MAX_K, _DD_MAX_K + 1):
        exact = Fraction(10) ** k
        h = float(exact)
        hi.append(h)
        lo.append(float(exact - Fraction(h)))
    return np.array(hi), np.array(lo)


def _scale(a, k):
    """a * 10**k within 1.5 ulp (the nearest binary64 to 10**k, |k| <= 22; beyond, the
    caller flags the result inexact)."""
    return a * _POW10_SIGNED[np.clip(k, -22, 22) + 22]


def _round_scaled(y):
    """Nearest integer to y (uint64), and where that is certainly printf's rounding: y far
    enough from a tie for its own error (< 1.5 ulp) not to matter, and an exact integer."""
    ok = y < _LIMIT                                  # y >= 0: False for inf and NaN
    if not ok.all():
        y = np.where(ok, y, 0.0)
    base = np.floor(y)
    frac = y - base
    up = frac > 0.5
    frac -= 0.5
    np.abs(frac, out=frac)
    tol = y * 1e-15
    tol += 1e-12
    exact = frac > tol                               # > 4 ulp of y from a tie
    exact &= ok
    base += up
    return base.astype(np.uint64), exact


def _digit_count(m):
    """Decimal digits of integers m >= 0 (1 for 0)."""
    count = np.ones(m.shape, np.int64)
    top = int(m.max()) if m.size else 0
    k = 1
    while k < 20 and 10 ** k <= top:
        count += m >= np.uint64(10 ** k)
        k += 1
    return count


def _digits(m, width):
    """ASCII digits of integers 0 <= m < 10**width, leading zeros included: (width, n) uint8."""
    out = np.empty((width, m.size), np.uint8)
    q = np.asarray(m, np.uint64)
    if width > 9:                # one 64-bit division leaves two parts for 32-bit digit loops
        high = q // np.uint64(10 ** 9)
        out[:width - 9] = _digits(high, width - 9)
        out[width - 9:] = _digits(q - high * np.uint64(10 ** 9), 9)
        return out
    q = q.astype(np.uint32)      # 32-bit division is several times faster
    ten = q.dtype.type(10)
    for j in range(width - 1, -1, -1):
        q10 = q // ten
        out[j] = q - q10 * ten
        q = q10
    return out + _ZERO


def _significant(digits):
    """Digit slots a number prints: all but its leading zeros (the last digit always)."""
    shown = np.logical_or.accumulate(digits != _ZERO, axis=0)
    shown[-1] = True
    return shown


def _trailing_zeros(digits):
    """Trailing zero digits of each significand (all but one for zero, which prints "0")."""
    count = np.zeros(digits.shape[1], np.int8)
    run = np.ones(digits.shape[1], bool)
    for j in range(digits.shape[0] - 1, 0, -1):
        run &= digits[j] == _ZERO
        count += run
    return count


def _materialise(slots, regular):
    """(slots, n) cells from ``[(char, used), ...]`` (scalars or (n,) arrays), for the
    ``regular`` rows only; slots that no row uses are left out."""
    n = regular.size
    every = bool(regular.all())
    out = np.empty((len(slots), n), np.uint8)
    k = 0
    for char, used in slots:
        used = np.broadcast_to(used, (n,)) if every else np.broadcast_to(used, (n,)) & regular
        if used.any():
            np.multiply(used.view(np.uint8), char, out=out[k])   # char where used, else 0
            k += 1
    return out[:k]


def with_text(cells, where, text: str) -> np.ndarray:
    """The cells ``where`` (bool, (n,)) replaced by ``text``."""
    where = np.asarray(where, bool)
    return _with_texts(cells, where, [text] * int(where.sum()))


def _with_texts(cells, where, texts):
    """The cells ``where`` (bool, (n,)) replaced by ``texts`` (a block of extra slots)."""
    rows = np.flatnonzero(where)
    encoded = [t.encode("utf-8") for t in texts]
    lens = np.fromiter(map(len, encoded), np.int64, count=len(encoded))
    if not lens.size or not lens.max():
        return cells
    extra = np.zeros((int(lens.max()), cells.shape[1]), np.uint8)
    first = np.repeat(np.cumsum(lens) - lens, lens)        # each byte's text starts here
    extra[np.arange(first.size) - first, np.repeat(rows, lens)] = np.frombuffer(b"".join(encoded), np.uint8)
    cells = cells.copy()
    cells[:, rows] = 0
    return np.concatenate([cells, extra])
