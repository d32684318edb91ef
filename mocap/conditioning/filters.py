"""Zero-phase Butterworth low-pass and Winter's residual analysis (docs/equations.md §i)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError

from ._common import _as_signal, check_rate, _column_name, _segments_2d


# --------------------------------------------------------------------------------------
# low-pass filtering
# --------------------------------------------------------------------------------------
def _check_filter_order(order) -> int:
    try:
        n = int(order)
    except (TypeError, ValueError):
        raise MocapValueError(f"order must be a positive integer, got {order!r}") from None
    if n != order or n < 1:
        raise MocapValueError(f"order must be a positive integer, got {order!r}")
    return n


def _check_cutoff(cutoff_hz, rate: float, what: str = "cutoff_hz") -> float:
    try:
        fc = float(cutoff_hz)
    except (TypeError, ValueError):
        raise MocapValueError(f"{what} must be a frequency in Hz, got {cutoff_hz!r}") from None
    if not (math.isfinite(fc) and fc > 0):
        raise MocapValueError(f"{what} must be a positive frequency in Hz, got {cutoff_hz!r}")
    if fc >= rate / 2:
        raise MocapValueError(
            f"{what} = {fc:g} Hz is at or above the Nyquist frequency {rate / 2:g} Hz "
            f"(rate_hz = {rate:g}); choose a cut-off below {rate / 2:g} Hz"
        )
    return fc


def dual_pass_cutoff(cutoff_hz, *, rate_hz, order=4, n_passes=2) -> float:
    """Design cut-off that puts the -3 dB point of a multi-pass Butterworth at ``cutoff_hz``.

    A digital Butterworth of order ``n`` (bilinear transform) has
    ``|H(f)|^2 = 1 / (1 + (tan(pi f/fs) / tan(pi fd/fs))^(2n))`` for design cut-off ``fd``.
    Applied ``p`` times, the gain is ``|H|^p``; setting it to ``1/sqrt(2)`` at ``f = fc``
    gives (Winter's correction, with the pre-warping of the bilinear transform)::

        tan(pi fd/fs) = tan(pi fc/fs) / (2^(1/p) - 1)^(1/(2n))

    For fc = 5 Hz at 100 Hz and p = 2 (filtfilt) this is 6.20 Hz for n = 2 and 5.57 Hz for
    n = 4 (docs/equations.md §i). Thanks to the pre-warping the result is always below Nyquist
    (without it, ``fc / C`` would exceed Nyquist for targets close to it).

    Parameters
    ----------
    cutoff_hz : float
        Wanted -3 dB frequency of the whole multi-pass filter (Hz).
    rate_hz : float
        Sampling rate (Hz).
    order : int, default 4
        Order of the designed (single-pass) Butterworth.
    n_passes : int, default 2
        Number of passes (2 for forward-backward filtering).

    Returns
    -------
    float
        Design cut-off (Hz), above ``cutoff_hz``.

    Raises
    ------
    MocapValueError
        If ``cutoff_hz`` or the corrected cut-off is not in (0, rate_hz/2).
    """
    rate = check_rate(rate_hz)
    fc = _check_cutoff(cutoff_hz, rate)
    n = _check_filter_order(order)
    p = _check_filter_order(n_passes)
    c = (2.0 ** (1.0 / p) - 1.0) ** (1.0 / (2 * n))
    fd = math.atan(math.tan(math.pi * fc / rate) / c) * rate / math.pi
    return _check_cutoff(fd, rate, what=f"the corrected design cut-off for cutoff_hz={fc:g}")


def butterworth_sos(*, rate_hz, cutoff_hz=5.0, order=4, dual_pass_correction=False) -> np.ndarray:
    """Second-order sections of the low-pass Butterworth used by :func:`lowpass_butterworth`.

    Parameters
    ----------
    rate_hz, cutoff_hz, order, dual_pass_correction
        As in :func:`lowpass_butterworth`.

    Returns
    -------
    ndarray, shape (n_sections, 6)
        ``scipy.signal.butter(order, fd, fs=rate_hz, output="sos")`` with ``fd`` the design
        cut-off (``cutoff_hz``, or :func:`dual_pass_cutoff` when corrected).
    """
    rate = check_rate(rate_hz)
    n = _check_filter_order(order)
    fd = (
        dual_pass_cutoff(cutoff_hz, rate_hz=rate, order=n)
        if dual_pass_correction
        else _check_cutoff(cutoff_hz, rate)
    )
    from scipy import signal  # about a second to import: on first use, not with mocap.conditioning

    return signal.butter(n, fd, btype="low", fs=rate, output="sos")


def filtfilt_padlen(sos) -> int:
    """Padding length ``scipy.signal.sosfiltfilt`` uses by default for ``sos``.

    ``3 * (2 * n_sections + 1 - n_trailing_zero_coefficients)``; a segment must be longer
    than this to be filtered (15 for a 4th-order Butterworth, 9 for 2nd order).
    """
    sos = np.atleast_2d(sos)
    zeros = min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * (2 * len(sos) + 1 - zeros)


def lowpass_butterworth(
    x,
    *,
    rate_hz,
    cutoff_hz=5.0,
    order=4,
    dual_pass_correction=False,
    min_segment_s=None,
    short_segments="error",
):
    """Zero-phase low-pass Butterworth filter, segment by segment (NaN stays NaN).

    The filter is designed as second-order sections (``scipy.signal.butter(...,
    output="sos")``) and applied forward and backward with ``scipy.signal.sosfiltfilt``:
    the phase is zero and the **magnitude response is squared**, so the effective order is
    ``2 * order`` and the gain at the design cut-off is 0.5 (-6 dB), not 1/sqrt(2).
    ``dual_pass_correction=True`` raises the design cut-off (:func:`dual_pass_cutoff`) so
    that the gain of the whole filter at ``cutoff_hz`` is 1/sqrt(2) (-3 dB).

    Each contiguous run of finite samples of each channel is filtered on its own, with
    sosfiltfilt's default odd extension (``2*x[0] - x[padlen:0:-1]`` at the start, likewise
    at the end) of length ``padlen = 3 * (2 * n_sections + 1)`` (see
    :func:`filtfilt_padlen`) to reduce the edge transients. Segments of equal length (in
    any channel, at any start) are filtered together in one sosfiltfilt call.

    Parameters
    ----------
    x : array_like, shape (T, M, 3), (T, K) or (T,)
        Signal (any unit), time along axis 0; NaN = missing.
    rate_hz : float
        Sampling rate (Hz).
    cutoff_hz : float, default 5.0
        Cut-off (Hz), ``0 < cutoff_hz < rate_hz/2``: the design cut-off, or the -3 dB
        frequency of the two-pass filter when ``dual_pass_correction`` is True.
    order : int, default 4
        Order of the designed Butterworth (applied twice: effective order ``2*order``).
    dual_pass_correction : bool, default False
        Apply Winter's correction for the two passes (see :func:`dual_pass_cutoff`).
    min_segment_s : float, optional
        Shortest segment to filter, in seconds. A segment is always "short" when it has
        no more than ``padlen`` samples (sosfiltfilt cannot pad it); ``min_segment_s``
        can raise that threshold.
    short_segments : {"error", "keep", "drop"}, default "error"
        What to do with short segments: raise :class:`~mocap.core.errors.MocapValueError`
        (naming the channel, the segment and its length against the length needed),
        keep them unfiltered, or set them to NaN.

    Returns
    -------
    y : ndarray, shape of ``x``
        Filtered signal; NaN wherever ``x`` is NaN (and on dropped segments).

    Notes
    -----
    The status of the samples is unchanged by filtering (the output keeps the input's
    status array), but a filtered sample mixes its neighbours within the impulse
    response (about ``rate_hz / cutoff_hz`` samples): samples next to filled ones are
    influenced by the filled values.

    Examples
    --------
    >>> t = np.arange(200) / 100.0                # 2 s at 100 Hz
    >>> x = 1.0 + 0.01 * np.sin(2 * np.pi * 30.0 * t)    # offset + 30 Hz ripple
    >>> y = lowpass_butterworth(x, rate_hz=100.0, cutoff_hz=5.0)
    >>> ripple = np.abs(y[50:150] - 1.0).max()    # away from the ends (start-up transients)
    >>> bool(ripple < 1e-4)                       # the ripple is 100 times smaller, the offset kept
    True
    """
    arr = _as_signal(x)
    rate = check_rate(rate_hz)
    if short_segments not in ("error", "keep", "drop"):
        raise MocapValueError(
            f"short_segments must be 'error', 'keep' or 'drop', got {short_segments!r}"
        )
    sos = butterworth_sos(
        rate_hz=rate, cutoff_hz=cutoff_hz, order=order, dual_pass_correction=dual_pass_correction
    )
    padlen = filtfilt_padlen(sos)
    min_len = padlen + 1
    if min_segment_s is not None:
        try:
            min_len = max(min_len, int(math.ceil(float(min_segment_s) * rate - 1e-9)))
        except (TypeError, ValueError):
            raise MocapValueError(f"min_segment_s must be a number of seconds, got {min_segment_s!r}") from None

    from scipy import signal

    T = arr.shape[0]
    x2 = arr.reshape(T, -1)  # (T, K) columns filtered independently
    K = x2.shape[1]
    finite = np.isfinite(x2)
    if T >= min_len and finite.all():  # common case after gap filling: one segment
        return signal.sosfiltfilt(sos, x2, axis=0, padtype="odd", padlen=padlen).reshape(arr.shape)
    y2 = np.full(x2.shape, np.nan)
    col, starts, stops = _segments_2d(finite)
    lengths = stops - starts
    short = lengths < min_len
    if short.any():
        if short_segments == "error":
            i = int(np.flatnonzero(short)[0])
            where = _column_name(int(col[i]), arr.shape)
            raise MocapValueError(
                f"{int(short.sum())} segment(s) too short to filter; first: {where}, frames "
                f"{starts[i]}-{stops[i] - 1} ({lengths[i]} samples), but at least {min_len} are "
                f"needed (padlen {padlen} for order {order}); fill the gaps first, or pass "
                "short_segments='keep' or 'drop'"
            )
        if short_segments == "keep":
            for c, s, e in zip(col[short], starts[short], stops[short]):
                y2[s:e, c] = x2[s:e, c]
        # "drop": leave NaN
    col, starts, lengths = col[~short], starts[~short], lengths[~short]
    if col.size:
        # segments of equal length (any channel, any start) are filtered in one call, as
        # the columns of a (length, n) array: a loop over distinct lengths, not samples
        by_len = np.argsort(lengths, kind="stable")
        bounds = np.flatnonzero(np.diff(lengths[by_len])) + 1
        for group in np.split(by_len, bounds):
            L = int(lengths[group[0]])
            s0 = starts[group]
            if (s0 == s0[0]).all():  # same frames in every channel: plain slicing
                s = int(s0[0])
                cols = col[group]
                if cols.size == K:
                    cols = slice(None)
                y2[s : s + L, cols] = signal.sosfiltfilt(
                    sos, x2[s : s + L, cols], axis=0, padtype="odd", padlen=padlen
                )
                continue
            rows = s0[None, :] + np.arange(L)[:, None]  # (L, n)
            cols = col[group][None, :]
            y2[rows, cols] = signal.sosfiltfilt(sos, x2[rows, cols], axis=0, padtype="odd", padlen=padlen)
    return y2.reshape(arr.shape)


# --------------------------------------------------------------------------------------
# residual analysis
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ResidualAnalysis:
    """Result of :func:`winter_residual_cutoff`.

    Attributes
    ----------
    cutoff_hz : float
        Chosen cut-off (Hz): where the residual curve falls to ``noise_rms``.
    cutoffs_hz : ndarray, shape (F,)
        Cut-offs tried (Hz), increasing.
    residuals : ndarray, shape (F,)
        RMS difference between raw and filtered signal at each cut-off (unit of ``x``).
    noise_rms : float
        Intercept at 0 Hz of the line fitted to the noise-dominated end of the residual
        curve: an estimate of the RMS noise (unit of ``x``).
    noise_slope : float
        Slope of that line (unit of ``x`` per Hz).
    fit_range_hz : tuple of float
        Cut-off range (Hz) over which the line was fitted.
    """

    cutoff_hz: float
    cutoffs_hz: np.ndarray
    residuals: np.ndarray
    noise_rms: float
    noise_slope: float
    fit_range_hz: tuple


def winter_residual_cutoff(x, *, rate_hz, cutoffs_hz=None, order=4, fit_range_hz=None):
    """Choose a low-pass cut-off by Winter's residual analysis.

    The signal is low-passed (:func:`lowpass_butterworth`, two passes of an ``order``
    Butterworth, no dual-pass correction) at each cut-off ``f``; the residual
    ``R(f) = sqrt(mean((x - y_f)^2))`` over all valid samples and channels is computed. At
    high cut-offs the filter removes only noise and ``R`` falls on a straight line; that
    line is fitted over ``fit_range_hz`` and its intercept at 0 Hz estimates the noise RMS.
    The chosen cut-off is the (linearly interpolated) lowest ``f`` where ``R(f)`` has fallen
    to that intercept: below it, the filter would remove signal as well as noise
    (Winter, *Biomechanics and Motor Control of Human Movement*, §3.4.4.3).

    Parameters
    ----------
    x : array_like, shape (T, M, 3), (T, K) or (T,)
        Raw (unfiltered) signal, time along axis 0; NaN = missing. The residuals pool all
        channels; call per channel for per-channel cut-offs. Segments too short to filter
        are left out.
    rate_hz : float
        Sampling rate (Hz).
    cutoffs_hz : array_like, shape (F,), optional
        Cut-offs to try (Hz), each in (0, rate_hz/2). Default: 0.5 % to 80 % of the Nyquist
        frequency in steps of 0.5 % (160 cut-offs).
    order : int, default 4
        Order of the designed Butterworth.
    fit_range_hz : (float, float), optional
        Cut-off range (Hz) of the noise line fit. Default: 40 % to 80 % of the Nyquist
        frequency (the signal content must lie below 40 % of Nyquist, as movement data
        sampled fast enough do).

    Returns
    -------
    ResidualAnalysis

    Raises
    ------
    MocapValueError
        If no segment is long enough to filter, fewer than two cut-offs fall in the fit
        range, or the residual never reaches the noise intercept.
    """
    arr = _as_signal(x)
    rate = check_rate(rate_hz)
    nyq = rate / 2
    if cutoffs_hz is None:
        cutoffs = np.arange(1, 161) * (0.005 * nyq)
    else:
        cutoffs = np.sort(np.asarray(cutoffs_hz, dtype=float).ravel())
        if cutoffs.size < 3:
            raise MocapValueError(f"cutoffs_hz needs at least 3 cut-offs, got {cutoffs.size}")
        for f in (cutoffs[0], cutoffs[-1]):
            _check_cutoff(f, rate, what="every value of cutoffs_hz")
    lo, hi = (0.4 * nyq, 0.8 * nyq) if fit_range_hz is None else map(float, fit_range_hz)
    fit = (cutoffs >= lo - 1e-12) & (cutoffs <= hi + 1e-12)
    if fit.sum() < 2:
        raise MocapValueError(
            f"only {int(fit.sum())} of cutoffs_hz lie in the noise fit range {lo:g}-{hi:g} Hz; "
            "at least 2 are needed: extend cutoffs_hz or change fit_range_hz"
        )
    flat = arr.reshape(arr.shape[0], -1)
    res = np.empty(cutoffs.size)
    for i, f in enumerate(cutoffs):
        y = lowpass_butterworth(flat, rate_hz=rate, cutoff_hz=f, order=order, short_segments="drop")
        d = (flat - y)[np.isfinite(y)]
        if d.size == 0:
            raise MocapValueError(
                f"no segment of x is long enough to filter (need more than "
                f"{filtfilt_padlen(butterworth_sos(rate_hz=rate, cutoff_hz=f, order=order))} samples)"
            )
        res[i] = math.sqrt(float(np.mean(d * d)))
    slope, intercept = np.polyfit(cutoffs[fit], res[fit], 1)
    below = np.flatnonzero(res <= intercept)
    if below.size == 0:
        raise MocapValueError(
            "the residual never falls to the noise-line intercept: the signal seems to have "
            f"content up to the fit range {lo:g}-{hi:g} Hz; pass a higher fit_range_hz or "
            "sample faster"
        )
    k = int(below[0])
    if k == 0:
        fc = float(cutoffs[0])
    else:
        # linear interpolation between the last cut-off above and the first below
        f0, f1, r0, r1 = cutoffs[k - 1], cutoffs[k], res[k - 1], res[k]
        fc = float(f0 + (r0 - intercept) * (f1 - f0) / (r0 - r1))
    return ResidualAnalysis(
        cutoff_hz=fc,
        cutoffs_hz=cutoffs,
        residuals=res,
        noise_rms=float(intercept),
        noise_slope=float(slope),
        fit_range_hz=(lo, hi),
    )
