"""Whether sample times lie on one grid ``t0 + (frame - f0) h``: the one test of even sampling.

Readers (a time column as written), writers (C3D stores a rate, not times) and the robot
stages (a servo grid, a Savitzky-Golay step) all ask it; they differ only in what they do
with a "no".

The rule (docs/formats.md, "Sample times"): the times increase with the frame number and
there is one grid ``t0 + (f - f0) h`` from which every stamp ``t_k`` is at most

``tol_k = min(q_k, h / 4) + GRID_JITTER * h + 64 eps max(1 s, max |t|)``

away, where ``q_k`` is the rounding of the written value (half its last digit: 0.5 ms for a
column written to 1 ms, 5e-8 s for 37.1234567 written to 9 significant digits) and
``GRID_JITTER`` is 0.5 % of a step (a clock whose stamps wobble by that much steps within
1 % of ``h``, and a drift of one step in 200 is refused). The rounding counts for at most a
quarter of a step, so that values that are short decimals by chance (0.01, 0.02, ...) cannot
hide a skipped or doubled step. With ``rate_hz`` given the step is ``1 / rate_hz`` and only
``t0`` is free; otherwise the step is the mean one, ``(t_last - t_first) / (f_last - f_first)``,
or when that does not fit, the one that leaves the most room (a minimax fit).

>>> import numpy as np
>>> t = np.round(np.arange(600) / 120.0, 3)                  # 120 Hz written to 1 ms: steps of 8 and 9 ms
>>> g = time_grid(t, rate_hz=120.0)
>>> g.ok, g.resolution_s
(True, 0.0005)
>>> round(time_grid(t).rate_hz, 2)                            # the mean step, 4.992 s / 599
119.99
>>> time_grid([0.0, 0.01, 0.025, 0.03]).problem
'off the grid'
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Stamps may sit this fraction of a step off the grid besides their written rounding.
GRID_JITTER = 0.005

#: The written rounding counts for at most this fraction of a step.
MAX_ROUNDING_STEPS = 0.25

_EPS = np.finfo(float).eps
_MAX_DIGITS = 13            # beyond 13 significant digits a parsed float is "written in full"
_POW10 = 10.0 ** np.arange(40)


@dataclass(frozen=True)
class TimeGrid:
    """The verdict of :func:`time_grid`.

    Attributes
    ----------
    ok : bool
        The times lie on one grid (True for fewer than two times).
    step_s : float or None
        The grid's step per frame, s (``1 / rate_hz`` when a rate was given); None for fewer
        than two finite increasing times.
    t0_s : float
        The grid's time at the first frame, s (NaN without a step).
    problem : str
        ``""`` when ok, else ``"not finite"``, ``"not increasing"`` or ``"off the grid"``.
    index : int or None
        Position (0-based, in the arrays given) of the first non-finite or non-increasing
        time, or of the stamp furthest outside its tolerance; None when ok.
    deviation_s : float
        Signed distance of the stamp at ``index`` (or of the furthest stamp when ok) from
        the grid, s.
    tolerance_s : float
        That stamp's tolerance ``tol_k``, s.
    resolution_s : float
        That stamp's written rounding ``q_k`` as counted (capped at a quarter step), s.
    """

    ok: bool
    step_s: float | None
    t0_s: float = float("nan")
    problem: str = ""
    index: int | None = None
    deviation_s: float = 0.0
    tolerance_s: float = 0.0
    resolution_s: float = 0.0

    @property
    def rate_hz(self) -> float | None:
        """``1 / step_s``, Hz (None without a step)."""
        return None if self.step_s is None else 1.0 / self.step_s


def written_resolution_s(time_s) -> np.ndarray:
    """Half the last written digit of each time, shape (T,) s: the most rounding it can carry.

    A column is written either to a fixed number of decimals (``%.3f``: 0.5 ms everywhere)
    or of significant digits (``%.9g``: 5e-8 s at 37.1234567 s, 5e-12 s at 0.00833333333 s).
    Both readings are taken and the larger kept, per value; values that need more than 13
    significant digits (floats never written as text) carry none (0).

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Seconds; NaN allowed (its resolution is 0).
    """
    t = np.asarray(time_s, dtype=float).ravel()
    q = np.zeros(t.size)
    nz = np.isfinite(t) & (t != 0)
    if not nz.any():
        return q
    tz = t[nz]
    expo = np.floor(np.log10(np.abs(tz))).astype(int)
    # fewest decimals that write each value: whole at d implies whole at d + 1, so bisect
    # per value between -1 (not written with 0) and the decimals of _MAX_DIGITS digits
    hi = np.maximum(_MAX_DIGITS - 1 - expo, 0)
    if not _whole(tz, hi).all():                        # some time is written in full: no rounding
        return q
    lo = np.full(tz.size, -1)
    while True:
        open_ = hi - lo > 1
        if not open_.any():
            break
        mid = (lo + hi) // 2
        w = _whole(tz, np.maximum(mid, 0))
        hi = np.where(open_ & w, mid, hi)
        lo = np.where(open_ & ~w, mid, lo)
    q_fixed = 0.5 * 10.0 ** -float(hi.max())
    digits = int((hi + expo + 1).max())
    q[np.isfinite(t)] = q_fixed
    q[nz] = np.maximum(q_fixed, 0.5 * 10.0 ** (expo - digits + 1).astype(float))
    return q


def _whole(t, decimals) -> np.ndarray:
    """Whether each ``t * 10**decimals`` is a whole number, up to a parsed float's error."""
    x = t * _POW10[decimals]
    return np.abs(x - np.round(x)) <= 4 * _EPS * np.abs(x) + 1e-9


def time_grid(time_s, frames=None, *, rate_hz: float | None = None, resolution_s=None) -> TimeGrid:
    """Whether the times lie on one grid ``t0 + (frame - f0) h``, and the grid (module rule).

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Sample times, s.
    frames : array_like of int, shape (T,), optional
        Frame numbers of the times, increasing (default ``0 .. T-1``); gaps are allowed (a
        frame absent from a file), the grid then counts them.
    rate_hz : float, optional
        The nominal rate, Hz: the grid's step is ``1 / rate_hz`` (only ``t0`` is fitted).
        Without it the step is the mean step, or the minimax one when the mean does not fit.
    resolution_s : float or array_like, shape (T,), optional
        The rounding of the written values, s (``q_k``; 0 for exact values). Default: inferred
        from the values (:func:`written_resolution_s`).

    Returns
    -------
    TimeGrid
        ``ok``, the step, ``t0`` and, when not ok, what and where.
    """
    t = np.asarray(time_s, dtype=float).ravel()
    f = np.arange(t.size, dtype=float) if frames is None else np.asarray(frames, dtype=float).ravel()
    if f.shape != t.shape:
        raise ValueError(f"frames must have the shape of time_s, {t.shape}, got {f.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        return TimeGrid(False, None, problem="not finite", index=int(bad[0]))
    if t.size < 2:
        return TimeGrid(True, None)
    back = np.flatnonzero((np.diff(t) <= 0) | (np.diff(f) <= 0))
    if back.size:
        return TimeGrid(False, None, problem="not increasing", index=int(back[0]) + 1)
    f = f - f[0]
    if rate_hz is not None:
        rate = float(rate_hz)
        if not (np.isfinite(rate) and rate > 0):
            raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
        h = 1.0 / rate
    else:
        h = float(t[-1] - t[0]) / float(f[-1])
    q = written_resolution_s(t) if resolution_s is None else np.broadcast_to(np.asarray(resolution_s, float), t.shape)
    q = np.minimum(q, MAX_ROUNDING_STEPS * h)
    tol = q + GRID_JITTER * h + 64 * _EPS * max(1.0, float(np.max(np.abs(t))))
    r = t - h * f
    hi, lo = np.max(r - tol), np.min(r + tol)           # every t0 in [hi, lo] fits
    if rate_hz is None and hi > lo:                     # the mean step does not fit: the best one
        h = _minimax_step(t, f, tol)
        r = t - h * f
        hi, lo = np.max(r - tol), np.min(r + tol)
    t0 = 0.5 * (hi + lo)
    dev = r - t0
    excess = np.abs(dev) - tol
    k = int(np.argmax(excess))
    ok = bool(hi <= lo)
    return TimeGrid(ok, h, float(t0), "" if ok else "off the grid", None if ok else k, float(dev[k]),
                    float(tol[k]), float(q[k]))


def _minimax_step(t, f, tol) -> float:
    """The step h that minimises ``max(t - h f - tol) - min(t - h f + tol)`` (convex in h):
    bisection on its slope, between the smallest and largest step of consecutive times."""
    steps = np.diff(t) / np.diff(f)
    lo, hi = float(steps.min()), float(steps.max())
    for _ in range(200):
        if hi - lo <= 4 * _EPS * hi:
            break
        h = 0.5 * (lo + hi)
        r = t - h * f
        slope = f[np.argmin(r + tol)] - f[np.argmax(r - tol)]
        if slope > 0:
            hi = h
        elif slope < 0:
            lo = h
        else:
            return h
    return 0.5 * (lo + hi)
