"""Input checks and segment finding shared by the conditioning stages."""

from __future__ import annotations

import math
import warnings

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from mocap.core.vocabulary import FILLED, MEASURED, MISSING, STATUS_NAMES  # noqa: F401  (re-exported)


# --------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------
def _check_rate(rate_hz) -> float:
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise MocapValueError(f"rate_hz must be a number (sampling rate in Hz), got {rate_hz!r}") from None
    if not (math.isfinite(rate) and rate > 0):
        raise MocapValueError(f"rate_hz must be a positive, finite sampling rate in Hz, got {rate_hz!r}")
    return rate


def _as_signal(x, name: str = "x") -> np.ndarray:
    """Float copy-free view of a (T,), (T, K) or (T, M, D) array; infinities rejected."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise MocapValueError(f"{name} must be a numeric array, time along axis 0") from None
    if arr.ndim not in (1, 2, 3):
        raise MocapValueError(
            f"{name} must have shape (T,), (T, K) or (T, M, 3) with time along axis 0, "
            f"got an array of shape {arr.shape}"
        )
    if arr.shape[0] == 0:
        raise MocapValueError(f"{name} has no frames (shape {arr.shape}); expected at least one frame")
    if np.isinf(arr).any():
        raise MocapValueError(
            f"{name} contains infinite values; use NaN to mark missing samples"
        )
    return arr


def _channels(arr: np.ndarray) -> np.ndarray:
    """View as (T, C, D): channels C carry one status each, D coordinates each."""
    if arr.ndim == 1:
        return arr[:, None, None]
    if arr.ndim == 2:
        return arr[:, :, None]
    return arr


def _channel_valid(arr3: np.ndarray) -> np.ndarray:
    """(T, C) validity: all D coordinates finite. Warns when coordinates are partly NaN."""
    finite = np.isfinite(arr3)
    D = arr3.shape[2]
    # explicit and/or over the (short) last axis: much faster than .all(axis=2)
    valid = finite[:, :, 0].copy()
    for d in range(1, D):
        valid &= finite[:, :, d]
    if D > 1 and int(np.count_nonzero(finite)) != D * int(np.count_nonzero(valid)):
        seen = finite[:, :, 0].copy()
        for d in range(1, D):
            seen |= finite[:, :, d]
        n = int(np.count_nonzero(seen & ~valid))
        warnings.warn(
            f"{n} marker-frame(s) have some but not all coordinates missing; "
            "they are treated as missing (all coordinates)",
            MocapWarning,
            stacklevel=3,
        )
    return valid


def _status_shape(arr: np.ndarray) -> tuple:
    return arr.shape if arr.ndim < 3 else arr.shape[:2]


# --------------------------------------------------------------------------------------
# segments
# --------------------------------------------------------------------------------------
def find_segments(valid) -> tuple[np.ndarray, np.ndarray]:
    """Contiguous runs of True in a 1-D boolean array.

    Parameters
    ----------
    valid : array_like of bool, shape (T,)
        Per-frame validity (e.g. ``~np.isnan(x)``).

    Returns
    -------
    starts, stops : ndarray of int, shape (S,)
        ``valid[starts[i]:stops[i]]`` is the i-th run of True (stops exclusive), in
        increasing order. Both are empty when ``valid`` has no True.

    Raises
    ------
    MocapValueError
        If ``valid`` is not one-dimensional.
    """
    v = np.asarray(valid, dtype=bool)
    if v.ndim != 1:
        raise MocapValueError(
            f"find_segments expects a 1-D boolean array (one channel), got shape {v.shape}"
        )
    d = np.diff(np.concatenate(([0], v.view(np.int8), [0])))
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _segments_2d(valid: np.ndarray):
    """All runs of True of a (T, C) array: (channel, start, stop) arrays, row-major order."""
    T, C = valid.shape
    padded = np.zeros((C, T + 2), dtype=np.int8)
    padded[:, 1:-1] = valid.T
    d = np.diff(padded, axis=1)
    ch, starts = np.nonzero(d == 1)
    _, stops = np.nonzero(d == -1)  # same row order, one stop per start
    return ch, starts, stops


# --------------------------------------------------------------------------------------
# gap filling
# --------------------------------------------------------------------------------------
def _strict_int(value, name: str, minimum: int) -> int:
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = None
    if n is None or n != value or isinstance(value, bool) or n < minimum:
        raise MocapValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return n


def _column_name(c: int, shape: tuple) -> str:
    if len(shape) == 3:
        m, d = divmod(c, shape[2])
        return f"marker {m}, coordinate {d}"
    if len(shape) == 2:
        return f"column {c}"
    return "the signal"
