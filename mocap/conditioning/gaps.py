"""Gap filling of marker trajectories (docs/equations.md §i, "Gap filling").

Short gaps are bridged by a least-squares polynomial through the valid samples on each
side; longer gaps stay missing and split the trajectory into segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre

from mocap.core.errors import MocapValueError
from mocap.core.vocabulary import FILLED, MEASURED, MISSING

from ._common import (
    _as_signal,
    _channel_valid,
    _channels,
    check_rate,
    _status_shape,
    _strict_int,
)

DEFAULT_FILL_ORDER = 3
"""Default polynomial degree of :func:`fill_gaps_lagrange` (least-squares cubic)."""


DEFAULT_FILL_WINDOW_S = 0.08
"""Default span of valid samples used on each side of a gap by :func:`fill_gaps_lagrange`:
the polynomial must follow the motion over that span, so it is a time, not a count."""


def default_fill_neighbours(rate_hz) -> int:
    """Samples on each side of a gap spanning :data:`DEFAULT_FILL_WINDOW_S` (8 at 100 Hz)."""
    return max(2, int(round(DEFAULT_FILL_WINDOW_S * float(rate_hz))))


def _resolve_fill_options(order, neighbours, rate_hz) -> tuple[int, int]:
    if neighbours is not None:
        neighbours = _strict_int(neighbours, "neighbours (valid samples on each side of a gap)", 1)
    if order is not None:
        order = _strict_int(order, "order (polynomial degree, 1 = linear)", 1)
    if order is None and neighbours is None:
        order, neighbours = DEFAULT_FILL_ORDER, default_fill_neighbours(rate_hz)
    elif neighbours is None:
        neighbours = max(default_fill_neighbours(rate_hz), (order + 2) // 2)
    elif order is None:
        order = min(DEFAULT_FILL_ORDER, 2 * neighbours - 1)
    if order > 2 * neighbours - 1:
        raise MocapValueError(
            f"order={order} needs at least {order + 1} samples, but neighbours={neighbours} gives "
            f"{2 * neighbours}; use neighbours >= {(order + 2) // 2} or a lower order"
        )
    return order, neighbours


def fill_gaps_lagrange(x, *, rate_hz, max_gap_s=0.2, order=None, neighbours=None):
    """Fill short interior gaps with a polynomial through the valid samples around each gap.

    For each gap (a run of missing frames of one marker) the ``neighbours`` nearest valid
    samples before it and the ``neighbours`` nearest valid samples after it are fitted by a
    polynomial of degree ``order`` in the least-squares sense, and the polynomial is
    evaluated at the missing frames. With ``order == 2*neighbours - 1`` this is the
    interpolating Lagrange polynomial (docs/equations.md §i: cubic through 2 + 2 samples); with a
    lower order it is a least-squares polynomial, which averages measurement noise instead
    of amplifying it. Time is centred on the gap and scaled to [-1, 1] over the fitted
    samples, and the fit uses a Legendre basis, so the problem stays well conditioned.

    Parameters
    ----------
    x : array_like, shape (T, M, 3), (T, K) or (T,)
        Positions (metres, or any unit: the fill is linear in ``x``), time along axis 0;
        NaN = missing. For ``(T, M, 3)`` a marker-frame with any NaN coordinate is
        treated as missing (with a :class:`~mocap.core.errors.MocapWarning`).
    rate_hz : float
        Sampling rate (Hz).
    max_gap_s : float, default 0.2
        Longest gap filled, in seconds: a gap of ``L`` missing frames is filled when
        ``L / rate_hz <= max_gap_s``. Longer gaps stay missing and split the channel into
        independent segments: no fit uses samples across them.
    order : int, optional
        Polynomial degree, ``1 <= order <= 2*neighbours - 1``. Default
        :data:`DEFAULT_FILL_ORDER` (3).
    neighbours : int, optional
        Valid samples used on each side of a gap. Default
        :func:`default_fill_neighbours`: the samples in
        :data:`DEFAULT_FILL_WINDOW_S` (0.08 s: 8 at 100 Hz, 4 at 50 Hz); when only ``order`` is given, at least
        enough to determine it.

    Returns
    -------
    filled : ndarray, shape of ``x``
        A new array: measured samples unchanged, filled samples replaced by the
        polynomial, everything else NaN.
    status : ndarray of int8, shape (T, M) (or (T, K), (T,))
        :data:`MEASURED` where the input was valid, :data:`FILLED` where filled,
        :data:`MISSING` elsewhere.

    Notes
    -----
    * **Choice of default** (least-squares cubic over 0.08 s on each side: 8 + 8 samples
      at 100 Hz). On the synthetic
      session (``bench/accuracy.py``; 8 seeds of 60 s, triangulated from 0.5 px noise,
      gaps of 0.03-0.15 s), 3-D RMS error on the filled samples: linear 1.96 mm, cubic
      through 2 + 2 4.40 mm, cubic over 6 + 6 1.47 mm (worse than linear on one seed of
      eight), cubic over 8 + 8 1.28 mm (better than linear on every seed). On the fast
      ktk tennis serve (50 Hz, 4 + 4 samples by this rule) 19.6 mm against linear 38 mm
      (8 + 8 samples there, 0.16 s, would give 34 mm: the span is what matters). Measured on
      simulated smooth 3-D tracks at 100 Hz (sums of 0.1-2 Hz sinusoids and
      minimum-jerk reaches, peak speed 0.3-0.6 m/s) with 1 mm white noise per coordinate
      and gaps of 0.03-0.2 s, 3-D RMS error on the filled samples against the noise-free
      truth: linear 1.8-2.2 mm, interpolating cubic through 2 + 2 samples 6 mm (it
      amplifies the noise of its four samples), least-squares quadratic over 4 + 4
      2.2 mm, cubic over 6 + 6 1.5 mm. Without noise the 6 + 6 cubic
      (0.3 mm) still beats linear (1.2-1.8 mm), though the cubic through 2 + 2 is best
      (0.14 mm); on the fast, noise-free ktk tennis serve (50 Hz) the default gives 24 mm
      against 38 mm for linear and 11 mm for the 2 + 2 cubic. For noise-free data pass
      ``order=3, neighbours=2``. bench/conditioning.py prints the comparison.
    * **Neighbours.** The neighbours on one side are the nearest valid samples of the
      same segment; they may lie beyond another *short* gap, never beyond a gap longer
      than ``max_gap_s`` or beyond the first/last valid sample. When a side has fewer
      than ``neighbours`` samples (close to a long gap or to the ends), the ones there
      are used and the degree drops to ``min(order, n_samples - 1)``. An interior gap
      always has at least one valid sample on each side, so it is always filled with at
      least a straight line.
    * **No extrapolation.** Leading and trailing gaps (before the first or after the last
      valid sample of a channel) stay missing; a channel that is never valid stays all
      missing; all-NaN input returns all-NaN output with status MISSING, without error.
    * Vectorised: all gaps of all channels are solved in one batched least-squares solve.

    Examples
    --------
    >>> x = np.array([0.0, 1.0, 2.0, np.nan, 4.0, 5.0, 6.0])
    >>> filled, status = fill_gaps_lagrange(x, rate_hz=10.0, max_gap_s=0.2)
    >>> filled                                    # a cubic through a line is the line
    array([0., 1., 2., 3., 4., 5., 6.])
    >>> status                                    # 0 = MEASURED, 1 = FILLED
    array([0, 0, 0, 1, 0, 0, 0], dtype=int8)
    """
    filled, status, _, _ = _fill_gaps(x, None, rate_hz=rate_hz, max_gap_s=max_gap_s, order=order,
                                      neighbours=neighbours)
    return filled, status


def fill_gaps_with_covariance(x, covariance, *, rate_hz, max_gap_s=0.2, order=None, neighbours=None):
    """:func:`fill_gaps_lagrange`, plus the prediction covariance of every sample.

    A filled sample is a fixed linear combination ``x̂ = Σ_i w_i x_i`` of the neighbours
    used for its gap (``w = v(τ)ᵀ (VᵀV)⁻¹ Vᵀ``, the least-squares polynomial's hat row),
    so with independent neighbour errors its covariance is ``Σ_i w_i² Cov_i``: the
    prediction variance of the fit, which grows towards the middle of a long gap.

    Parameters
    ----------
    x : array_like, shape (T, M, 3)
        As for :func:`fill_gaps_lagrange`.
    covariance : array_like, shape (T, M, 3, 3)
        Covariance of each measured sample (m²); ignored where ``x`` is missing.
    rate_hz, max_gap_s, order, neighbours
        As for :func:`fill_gaps_lagrange`.

    Returns
    -------
    filled, status
        As for :func:`fill_gaps_lagrange`.
    covariance : ndarray, shape (T, M, 3, 3)
        The input's where measured, the prediction covariance where filled, NaN elsewhere.
    """
    return fill_gaps_with_weights(x, covariance, rate_hz=rate_hz, max_gap_s=max_gap_s, order=order,
                                  neighbours=neighbours)[:3]


@dataclass(frozen=True)
class FillWeights:
    """The fill as a linear map: filled sample ``f`` is ``Σ_n weights[f, n] x[neighbour_frames[f, n]]``.

    Attributes
    ----------
    frame : ndarray of int, shape (F,)
        Frame of each filled sample.
    channel : ndarray of int, shape (F,)
        Its marker (channel) index.
    neighbour_frames : ndarray of int, shape (F, 2n)
        Frames (same channel) of the measured samples its polynomial used.
    weights : ndarray, shape (F, 2n)
        The hat row ``w = v(τ)ᵀ (VᵀV)⁻¹ Vᵀ`` of the fit (0 for unused slots); they sum to 1.
    """

    frame: np.ndarray
    channel: np.ndarray
    neighbour_frames: np.ndarray
    weights: np.ndarray


def fill_gaps_with_weights(x, covariance, *, rate_hz, max_gap_s=0.2, order=None, neighbours=None):
    """:func:`fill_gaps_with_covariance`, plus the fill's weights (:class:`FillWeights`).

    The weights let the covariance of filled samples with each other and with their
    measured neighbours be carried on through the low-pass and the differences
    (:func:`~mocap.conditioning.uncertainty.propagate_covariance_exact`).

    Returns
    -------
    filled, status, covariance
        As for :func:`fill_gaps_with_covariance`.
    weights : FillWeights
    """
    cov = np.asarray(covariance, dtype=float)
    arr = np.asarray(x, dtype=float)
    if arr.ndim != 3 or cov.shape != arr.shape + (3,):
        raise MocapValueError(f"covariance must have shape (T, M, 3, 3) = {arr.shape + (3,)}, got {cov.shape}")
    return _fill_gaps(arr, cov, rate_hz=rate_hz, max_gap_s=max_gap_s, order=order, neighbours=neighbours)


def _fill_gaps(x, cov, *, rate_hz, max_gap_s, order, neighbours):
    """Worker of the two public fillers; ``cov`` (T, M, 3, 3) or None."""
    arr = _as_signal(x)
    rate = check_rate(rate_hz)
    try:
        max_gap_s = float(max_gap_s)
    except (TypeError, ValueError):
        raise MocapValueError(f"max_gap_s must be a number of seconds, got {max_gap_s!r}") from None
    if not max_gap_s >= 0:
        raise MocapValueError(f"max_gap_s must be >= 0 seconds, got {max_gap_s!r}")
    order, neighbours = _resolve_fill_options(order, neighbours, rate)
    max_gap = int(math.floor(max_gap_s * rate + 1e-9))  # frames

    x3 = _channels(arr)
    T, C, D = x3.shape
    valid = _channel_valid(x3)  # (T, C)
    out3 = x3.copy()
    out3[~valid] = np.nan  # partly-NaN marker-frames become all-NaN
    status = np.where(valid, MEASURED, MISSING).astype(np.int8)
    cov_out = None
    weights = FillWeights(np.empty(0, int), np.empty(0, int), np.empty((0, 2 * neighbours), int),
                          np.empty((0, 2 * neighbours)))
    if cov is not None:
        cov_out = np.where(valid[:, :, None, None], cov, np.nan)

    # Valid samples of all channels, channel-major, as one sorted list.
    ch_v, t_v = np.nonzero(valid.T)
    if t_v.size and max_gap > 0:
        step = np.diff(t_v)
        new_seg = np.ones(t_v.size, dtype=bool)
        new_seg[1:] = (ch_v[1:] != ch_v[:-1]) | (step - 1 > max_gap)
        seg = np.cumsum(new_seg)
        # gap g lies between valid samples r[g] and r[g] + 1 of the list
        r = np.flatnonzero(~new_seg[1:] & (step > 1))
    else:
        r = np.empty(0, dtype=int)

    if r.size:
        n = neighbours
        offs = np.concatenate((np.arange(-n + 1, 1), np.arange(1, n + 1)))  # (2n,)
        ranks = r[:, None] + offs  # (G, 2n)
        inside = (ranks >= 0) & (ranks < t_v.size)
        ranks = np.clip(ranks, 0, t_v.size - 1)
        used = inside & (seg[ranks] == seg[r][:, None])  # (G, 2n)
        ch_g = ch_v[r]
        t_nb = t_v[ranks]  # (G, 2n) frame of each neighbour
        y_nb = np.where(used[:, :, None], out3[t_nb, ch_g[:, None], :], 0.0)  # (G, 2n, D)

        centre = 0.5 * (t_v[r] + t_v[r + 1])
        half = np.max(np.where(used, np.abs(t_nb - centre[:, None]), 0.0), axis=1)
        tau = (t_nb - centre[:, None]) / half[:, None]
        deg = np.minimum(order, used.sum(axis=1) - 1)  # >= 1 for every interior gap
        p = order + 1
        keep = np.arange(p)[None, :] <= deg[:, None]  # (G, p) basis functions used
        V = legendre.legvander(tau, order) * used[:, :, None] * keep[:, None, :]
        Vt = V.transpose(0, 2, 1)
        A = Vt @ V  # normal equations, (G, p, p)
        A += np.eye(p)[None] * ~keep[:, None, :]  # unused coefficients solve to 0
        coef = np.linalg.solve(A, Vt @ y_nb)  # (G, p, D)

        # every missing frame of every gap, with the index of its gap
        length = t_v[r + 1] - t_v[r] - 1
        gap_of = np.repeat(np.arange(r.size), length)
        first = np.cumsum(length) - length
        t_fill = t_v[r][gap_of] + 1 + (np.arange(gap_of.size) - first[gap_of])
        tau_fill = (t_fill - centre[gap_of]) / half[gap_of]
        Vf = legendre.legvander(tau_fill, order)
        vals = Vf[:, :1] * coef[gap_of, 0, :]
        for k in range(1, order + 1):  # loop over polynomial terms, not samples
            vals += Vf[:, k : k + 1] * coef[gap_of, k, :]
        out3.reshape(T * C, D)[t_fill * C + ch_g[gap_of]] = vals
        status[t_fill, ch_g[gap_of]] = FILLED
        if cov_out is not None:
            pred, w = _prediction_covariance(A, Vt, Vf, gap_of, cov_out[t_nb, ch_g[:, None]], used)
            cov_out[t_fill, ch_g[gap_of]] = pred
            weights = FillWeights(t_fill, ch_g[gap_of], t_nb[gap_of], w)

    return out3.reshape(arr.shape), status.reshape(_status_shape(arr)), cov_out, weights


def _prediction_covariance(A, Vt, Vf, gap_of, cov_nb, used):
    """Σ_i w_i² Cov_i for every filled sample, (F, 3, 3), and the weights w, (F, 2n).

    ``w = v(τ)ᵀ A⁻¹ Vᵀ`` is the hat row of the gap's polynomial fit (A, Vt per gap, Vf the
    basis at the filled samples); unused neighbours have zero columns in V, hence w = 0.
    """
    hat = np.linalg.solve(A, Vt)                                    # (G, p, 2n)
    w = np.einsum("fp,fpn->fn", Vf, hat[gap_of])                    # (F, 2n)
    cov_nb = np.where(used[:, :, None, None], np.nan_to_num(cov_nb), 0.0)   # (G, 2n, 3, 3)
    return np.einsum("fn,fnij->fij", w * w, cov_nb[gap_of]), w


def fill_gaps_linear(x, *, rate_hz, max_gap_s=0.2):
    """Fill short interior gaps by linear interpolation between the two bracketing samples.

    The baseline of :func:`fill_gaps_lagrange` (it is ``order=1, neighbours=1``), with the
    same gap rules, shapes and status codes; see there.

    Parameters
    ----------
    x : array_like, shape (T,), (T, K) or (T, M, 3)
        Time along axis 0 (metres for positions); NaN = missing.
    rate_hz : float
        Sampling rate, Hz.
    max_gap_s : float
        Longest gap filled, seconds; longer gaps stay NaN.

    Returns
    -------
    filled : ndarray, shape of ``x``
    status : ndarray of int8, shape (T,), (T, K) or (T, M)
        MEASURED / FILLED / MISSING.
    """
    return fill_gaps_lagrange(x, rate_hz=rate_hz, max_gap_s=max_gap_s, order=1, neighbours=1)
