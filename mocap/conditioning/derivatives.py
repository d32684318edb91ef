"""Central-difference velocity, acceleration and jerk, and the status of each derivative (docs/equations.md §i)."""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.vocabulary import FILLED, MEASURED, MISSING, RECONSTRUCTED, STATUS_RANK

from ._common import _as_signal, check_rate


# --------------------------------------------------------------------------------------
# derivatives and status
# --------------------------------------------------------------------------------------
def central_differences(x, *, rate_hz):
    """Velocity, acceleration and jerk by central differences (docs/equations.md §i).

    ::

        v_k = (x_{k+1} - x_{k-1}) / (2 dt)
        a_k = (x_{k+1} - 2 x_k + x_{k-1}) / dt^2
        j_k = (x_{k+2} - 2 x_{k+1} + 2 x_{k-1} - x_{k-2}) / (2 dt^3)

    with ``dt = 1 / rate_hz``. Truncation errors are ``x''' dt^2/6``, ``x'''' dt^2/12`` and
    ``x^(5) dt^2/4``; white position noise sigma gives ``sigma/(sqrt(2) dt)``,
    ``sqrt(6) sigma/dt^2`` and ``sqrt(10) sigma/(2 dt^3)``: low-pass before differentiating.

    Parameters
    ----------
    x : array_like, shape (T, M, 3), (T, K) or (T,)
        Positions (m, or any unit u), time along axis 0; NaN = missing.
    rate_hz : float
        Sampling rate (Hz).

    Returns
    -------
    v, a, j : ndarray, shape of ``x``
        Velocity (m/s), acceleration (m/s^2) and jerk (m/s^3) (u/s^k in general).
        Sample ``k`` is NaN when any sample of its stencil (``k-1..k+1`` for v and a,
        ``k-2..k+2`` for j, *including* ``x_k``) is NaN or outside the array: v and a lose
        one sample at each edge of every segment, j loses two.

    Examples
    --------
    >>> t = np.arange(6) / 10.0                   # 10 Hz
    >>> v, a, j = central_differences(t**2, rate_hz=10.0)
    >>> v                                         # d(t²)/dt = 2t; NaN where the stencil leaves the data
    array([nan, 0.2, 0.4, 0.6, 0.8, nan])
    >>> a[1:-1]
    array([2., 2., 2., 2.])
    """
    arr = _as_signal(x)
    rate = check_rate(rate_hz)
    T = arr.shape[0]
    v = np.empty(arr.shape)
    a = np.empty(arr.shape)
    j = np.empty(arr.shape)
    v[:1] = v[-1:] = a[:1] = a[-1:] = np.nan
    j[:2] = j[-2:] = np.nan
    if T < 3:
        return v, a, j
    # d[i] = x[i+2] - x[i] (centred on i+1) serves v and j; in-place ops, few temporaries
    d = np.subtract(arr[2:], arr[:-2])
    vi, ai = v[1:-1], a[1:-1]
    np.add(arr[2:], arr[:-2], out=ai)
    ai -= arr[1:-1]
    ai -= arr[1:-1]
    ai *= rate * rate
    # a's stencil (k-1..k+1) is v's, and a is NaN exactly when one of its samples is;
    # v's formula skips x_k, so take the NaNs from a
    np.multiply(d, 0.5 * rate, out=vi)
    np.copyto(vi, np.nan, where=np.isnan(ai))
    if T >= 5:
        # j_k = (d[k+1] + d[k-1] - 2 d[k]) / (2 dt^3) with d centred on k: it contains
        # x_k (through d[k-1] and d[k+1]), so its NaN propagates
        ji = j[2:-2]
        np.add(d[2:], d[:-2], out=ji)
        ji -= d[1:-1]
        ji -= d[1:-1]
        ji *= 0.5 * rate**3
    else:
        j[:] = np.nan
    return v, a, j


def derivative_status(status, *, half_width):
    """Status of a derivative computed with a centred stencil of half-width ``half_width``.

    Sample ``k`` of the output is :data:`MISSING` if any of ``status[k-h..k+h]`` is
    MISSING or the stencil leaves the array, else :data:`FILLED` if any of them is FILLED,
    else :data:`RECONSTRUCTED` if any is RECONSTRUCTED, else :data:`MEASURED` (a sliding
    maximum of :data:`~mocap.core.vocabulary.STATUS_RANK`).

    Parameters
    ----------
    status : array_like of int, shape (T, ...)
        Status codes, time along axis 0 (e.g. ``(T, M)`` from :func:`fill_gaps_lagrange`).
    half_width : int
        Stencil half-width ``h >= 0``: 1 for v and a, 2 for jerk of
        :func:`central_differences`.

    Returns
    -------
    ndarray of int8, shape of ``status``
    """
    s = np.asarray(status)
    if s.ndim < 1 or s.shape[0] == 0:
        raise MocapValueError(f"status must have shape (T, ...) with T >= 1, got shape {s.shape}")
    if not np.issubdtype(s.dtype, np.integer) and not np.array_equal(s, np.round(s)):
        raise MocapValueError("status must contain integer status codes 0, 1, 2, 3")
    s = s.astype(np.int8)
    if s.size and (s.min() < MEASURED or s.max() > RECONSTRUCTED):
        raise MocapValueError(
            f"status codes must be {MEASURED} (measured), {FILLED} (filled), {MISSING} (missing) or "
            f"{RECONSTRUCTED} (reconstructed), found values in [{s.min()}, {s.max()}]"
        )
    h = int(half_width)
    if h != half_width or h < 0:
        raise MocapValueError(f"half_width must be a non-negative integer, got {half_width!r}")
    if h == 0:
        return s.copy()
    rank = np.asarray(STATUS_RANK, dtype=np.int8)
    r = rank[s]
    # the worst status within +-h samples, outside the trial counting as missing
    padded = np.concatenate([np.full((h,) + s.shape[1:], rank[MISSING], np.int8), r,
                             np.full((h,) + s.shape[1:], rank[MISSING], np.int8)])
    out = padded[: s.shape[0]].copy()
    for k in range(1, 2 * h + 1):       # 2h shifted maxima: h is a few samples
        np.maximum(out, padded[k : k + s.shape[0]], out=out)
    return np.argsort(rank).astype(np.int8)[out]
