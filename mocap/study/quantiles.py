"""Exact percentiles of a stream of numbers in bounded memory (radix selection).

The samples of a study (every measured sample of every trial) are too many to hold at
once, yet the percentiles must be exact (numpy's default, ``method="linear"``). A float64
maps to a 64-bit key whose unsigned order is the numbers' order (the sign bit flipped for
positive numbers, every bit for negative ones), so the order statistic of rank ``r`` is
found digit by digit, 16 bits at a time:

1. while the values stream in, a histogram of the top 16 bits of the keys (65 536 counts);
   its cumulative sum names the bucket holding rank ``r``;
2. each further pass over the same values (the caller streams them again) either collects
   the values of that bucket, when it holds at most ``cap`` of them, and selects rank ``r``
   among them, or histograms the next 16 bits inside the bucket and goes on.

Memory is the histograms plus at most ``cap`` values per rank, whatever the number of
values; a pass costs one read of the values. Typical data need one collecting pass.
"""

from __future__ import annotations

import math

import numpy as np

#: Percentiles reported by the study (numpy's default method over the measured samples).
PERCENTILES = (50.0, 95.0, 99.0)

_BITS = 16
_BUCKETS = 1 << _BITS
_TOP = 64 - _BITS
_SIGN = np.uint64(1 << 63)
_ALL = np.uint64(0xFFFFFFFFFFFFFFFF)


def order_keys(values) -> np.ndarray:
    """Unsigned 64-bit keys in the order of the float64 ``values`` (NaN not allowed).

    Parameters
    ----------
    values : array_like of float, shape (n,)

    Returns
    -------
    keys : ndarray of uint64, shape (n,)
        ``a < b`` exactly when ``key(a) < key(b)`` (``-0.0`` sorts just below ``0.0``).
    """
    b = np.ascontiguousarray(values, dtype=np.float64).view(np.uint64)
    return b ^ np.where(b & _SIGN, _ALL, _SIGN)


def key_value(key: int) -> float:
    """The float64 whose :func:`order_keys` key is ``key`` (an int in [0, 2**64)); NaN beyond ±inf."""
    bits = key ^ (1 << 63) if key >> 63 else key ^ 0xFFFFFFFFFFFFFFFF
    return float(np.array(bits, dtype=np.uint64).view(np.float64))


def top_digits(values) -> np.ndarray:
    """The top 16 bits of :func:`order_keys` of float64 ``values``, from their high half-words only.

    Parameters
    ----------
    values : array_like of float, shape (n,)

    Returns
    -------
    ndarray of uint16, shape (n,)
        ``order_keys(values) >> 48``, computed on a quarter of the bytes (the first pass's
        histogram, and the prefilter of the later passes).
    """
    v = np.ascontiguousarray(values, dtype=np.float64)
    hi = v.view(np.uint16)[3::4] if np.little_endian else v.view(np.uint16)[0::4]
    # a set sign bit flips every bit, a clear one only the sign bit (as order_keys)
    return hi ^ (np.uint16(0x8000) | ((hi >> np.uint16(15)) * np.uint16(0x7FFF)))


class _Rank:
    """The search for one order statistic: its rank among the keys of ``prefix`` (the
    digits found so far, ``shift`` bits below them unknown), or its value once found."""

    __slots__ = ("rank", "prefix", "shift", "count", "value", "hist", "collected")

    def __init__(self, rank: int):
        self.rank, self.prefix, self.shift, self.count = rank, 0, 64, 0
        self.value, self.hist, self.collected = None, None, None


class ExactQuantiles:
    """Exact percentiles (numpy's linear method) and the extremes of values fed in chunks.

    Use: :meth:`add` every chunk once (first pass); then, while :attr:`needs_pass`, call
    :meth:`begin_pass`, :meth:`feed` every chunk again in any order, :meth:`end_pass`;
    then :meth:`percentiles`.

    Parameters
    ----------
    percentiles : sequence of float
        In [0, 100].
    cap : int
        Largest number of values collected for one rank in one pass (memory: 8 bytes each).
    """

    def __init__(self, percentiles=PERCENTILES, *, cap: int = 1 << 16):
        self.q = [float(np.true_divide(p, 100)) for p in percentiles]
        self.cap = int(cap)
        self.n = 0
        self._hist = np.zeros(_BUCKETS, dtype=np.int64)
        self._ranks: dict | None = None

    # ------------------------------------------------------------------ first pass
    def add(self, values) -> None:
        """Count a chunk of finite values (shape (n,)) in the first pass."""
        top = top_digits(values)
        if top.size:
            self._hist += np.bincount(top, minlength=_BUCKETS)
            self.n += int(top.size)

    def _virtual(self):
        """numpy's linear method: index (n − 1)·q, its floor and the weight."""
        out = []
        for q in self.q:
            vi = (self.n - 1) * q
            lo = int(math.floor(vi))
            out.append((lo, min(lo + 1, self.n - 1), vi - lo))
        return out

    def _start(self):
        self._ranks = {}
        for lo, hi, _ in self._virtual():
            for r in (lo, hi):
                self._ranks.setdefault(r, _Rank(r))
        for rk in self._ranks.values():
            self._descend(rk, self._hist, 0, _TOP)

    def _descend(self, rk: _Rank, hist, prefix: int, shift: int) -> None:
        """Pick the digit of ``hist`` holding rk's rank; rk.rank becomes its rank inside it."""
        cum = np.cumsum(hist)
        d = int(np.searchsorted(cum, rk.rank, side="right"))
        below = int(cum[d - 1]) if d else 0
        rk.rank -= below
        rk.prefix, rk.shift, rk.count = (prefix << _BITS) | d, shift, int(hist[d])
        rk.hist = rk.collected = None

    @property
    def needs_pass(self) -> bool:
        """Whether another pass over the values is needed before :meth:`percentiles`."""
        if self.n == 0:
            return False
        if self._ranks is None:
            self._start()
        return any(rk.value is None for rk in self._ranks.values())

    def begin_pass(self) -> None:
        """Start a pass: each unfound rank either collects its bucket or histograms it."""
        if self._ranks is None:
            self._start()
        for rk in self._ranks.values():
            if rk.value is None:
                if rk.count <= self.cap or rk.shift == 0:
                    rk.collected = []
                else:
                    rk.hist = np.zeros(_BUCKETS, dtype=np.int64)

    def feed(self, values) -> None:
        """One chunk of the same values again (the pass after :meth:`begin_pass`)."""
        todo = [rk for rk in self._ranks.values() if rk.value is None]
        if not todo or len(values) == 0:
            return
        values = np.ascontiguousarray(values, dtype=np.float64)
        top = top_digits(values)
        seen = {}
        for rk in todo:
            sel = seen.get((rk.prefix, rk.shift))
            if sel is None:
                # the top 16 bits first (cheap), the full prefix on those values only
                sel = np.flatnonzero(top == (rk.prefix >> (_TOP - rk.shift)))
                if rk.shift < _TOP and sel.size:
                    sel = sel[(order_keys(values[sel]) >> np.uint64(rk.shift)) == np.uint64(rk.prefix)]
                seen[(rk.prefix, rk.shift)] = sel
            if not sel.size:
                continue
            if rk.collected is not None:
                rk.collected.append(values[sel])
            else:
                digits = (order_keys(values[sel]) >> np.uint64(rk.shift - _BITS)) & np.uint64(_BUCKETS - 1)
                rk.hist += np.bincount(digits.astype(np.int64), minlength=_BUCKETS)

    def feed_sorted(self, values) -> None:
        """Like :meth:`feed`, for a chunk sorted in ascending order (``np.sort``).

        Each rank's bucket is a contiguous run of a sorted chunk: two binary searches find it
        and only that run is read (from a file mapped into memory, only its pages). The run
        is widened to the equal floats at its ends and then cut by the exact keys, so ``-0.0``
        and ``0.0`` (equal as floats, apart as keys) fall where :meth:`feed` puts them. The
        chunk must hold the first pass's values bit for bit: ``np.sort`` may turn ``-0.0``
        into ``0.0`` (its SIMD paths), ``values[np.argsort(values)]`` does not.
        """
        todo = [rk for rk in self._ranks.values() if rk.value is None]
        if not todo or len(values) == 0:
            return
        seen = {}
        for rk in todo:
            part = seen.get((rk.prefix, rk.shift))
            if part is None:
                lo = key_value(rk.prefix << rk.shift)
                hi = key_value(((rk.prefix + 1) << rk.shift) - 1)
                i0 = 0 if math.isnan(lo) else int(np.searchsorted(values, lo, side="left"))
                i1 = len(values) if math.isnan(hi) else int(np.searchsorted(values, hi, side="right"))
                part = np.asarray(values[i0:i1], dtype=np.float64)
                if part.size:
                    part = part[(order_keys(part) >> np.uint64(rk.shift)) == np.uint64(rk.prefix)]
                seen[(rk.prefix, rk.shift)] = part
            if not part.size:
                continue
            if rk.collected is not None:
                rk.collected.append(part)
            else:
                digits = (order_keys(part) >> np.uint64(rk.shift - _BITS)) & np.uint64(_BUCKETS - 1)
                rk.hist += np.bincount(digits.astype(np.int64), minlength=_BUCKETS)

    def end_pass(self) -> None:
        """Finish a pass: select the collected ranks, descend one digit in the others."""
        for rk in self._ranks.values():
            if rk.value is not None:
                continue
            if rk.collected is not None:
                vals = np.concatenate(rk.collected) if rk.collected else np.empty(0)
                if vals.size != rk.count:
                    raise RuntimeError("the values fed in a later pass are not those of the first")
                rk.value = float(np.partition(vals, rk.rank)[rk.rank])
                rk.collected = None
            elif rk.hist is not None:
                self._descend(rk, rk.hist, rk.prefix, rk.shift - _BITS)

    def percentiles(self) -> list:
        """The percentiles, as ``np.percentile`` of all the values gives them (NaN when none)."""
        if self.n == 0:
            return [math.nan] * len(self.q)
        if self.needs_pass:
            raise RuntimeError("more passes over the values are needed")
        out = []
        for lo, hi, t in self._virtual():
            a, b = self._ranks[lo].value, self._ranks[hi].value
            d = b - a
            out.append(b - d * (1 - t) if t >= 0.5 else a + d * t)
        return out


def run_passes(quantiles, chunks) -> int:
    """Drive the later passes of several :class:`ExactQuantiles` over the same stream.

    Parameters
    ----------
    quantiles : sequence of ExactQuantiles
    chunks : callable
        ``chunks()`` yields ``(index, values)`` pairs: the values of ``quantiles[index]``,
        every chunk of every one, as in the first pass.

    Returns
    -------
    int
        The number of passes made.
    """
    passes = 0
    while True:
        todo = [i for i, q in enumerate(quantiles) if q.needs_pass]
        if not todo:
            return passes
        for i in todo:
            quantiles[i].begin_pass()
        wanted = set(todo)
        for i, values in chunks():
            if i in wanted:
                quantiles[i].feed(values)
        for i in todo:
            quantiles[i].end_pass()
        passes += 1
