"""Uncertainty through the conditioning chain: low-pass and central differences are linear.

A zero-phase Butterworth (``sosfiltfilt``) followed by a central difference is one linear,
time-invariant operator ``y = h * x`` away from segment edges. With independent errors of
covariance ``Σ_t`` per sample (what triangulation and gap filling give), the output
covariance is

    Cov(y_t) = Σ_j h_j² Σ_{t-j}

a convolution of the per-sample covariances with the *squared* composite impulse response.
The composite kernel (filter then difference) carries the correlation the filter puts
between neighbouring samples into the derivatives: differencing the filtered signal is
not differencing independent samples. The kernels are computed once, by filtering and
differencing a unit impulse (docs/uncertainty.md).

Edge approximation: near a segment edge ``sosfiltfilt`` pads the segment with its odd
extension ``2 x_0 - x_k``, so the true operator differs from the interior kernel within
about one kernel half-width of the edge; there the interior kernel is used with the
covariance of the nearest valid sample carried outward (it underestimates the edge
variance, which odd padding inflates).
"""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

from ._common import check_rate
from .derivatives import central_differences

#: Kernels are cut where every |h_j| is below this fraction of the peak (h_j² below 1e-12).
KERNEL_TOL = 1e-6

#: Names of the composite kernels, in derivative order.
KERNEL_NAMES = ("position", "velocity", "acceleration", "jerk")


def composite_kernels(*, rate_hz, sos=None, max_half_width: int = 2000) -> dict:
    """Impulse responses of ``difference ∘ filtfilt`` for position, velocity, acceleration, jerk.

    Parameters
    ----------
    rate_hz : float
        Sampling rate (Hz).
    sos : array_like, shape (n_sections, 6), optional
        The low-pass (:func:`~mocap.conditioning.butterworth_sos`); None = no filter.
    max_half_width : int
        Length of the impulse experiment on each side (samples); the kernels are then
        trimmed to where they are non-negligible (:data:`KERNEL_TOL`).

    Returns
    -------
    dict of str -> ndarray, shape (2H + 1,)
        Centred kernels (units 1, 1/s, 1/s², 1/s³), all of the same odd length.
    """
    from scipy import signal

    rate = check_rate(rate_hz)
    H = int(max_half_width)
    if H < 3:
        raise MocapValueError(f"max_half_width must be >= 3 samples, got {max_half_width!r}")
    impulse = np.zeros(2 * H + 1)
    impulse[H] = 1.0
    h = impulse if sos is None else signal.sosfiltfilt(np.atleast_2d(sos), impulse, padtype=None)
    v, a, j = central_differences(h, rate_hz=rate)
    kernels = dict(zip(KERNEL_NAMES, (h, v, a, j)))
    kernels = {k: np.nan_to_num(x) for k, x in kernels.items()}
    keep = np.zeros(2 * H + 1, dtype=bool)
    for x in kernels.values():
        keep |= np.abs(x) > KERNEL_TOL * np.abs(x).max()
    half = int(np.max(np.abs(np.flatnonzero(keep) - H)))
    return {k: x[H - half:H + half + 1] for k, x in kernels.items()}


def _carry_nearest(cov, valid):
    """Replace the covariance of invalid samples by the nearest valid one's (per marker)."""
    T = valid.shape[0]
    t = np.arange(T)[:, None]
    fwd = np.maximum.accumulate(np.where(valid, t, -1), axis=0)
    bwd = np.minimum.accumulate(np.where(valid, t, T)[::-1], axis=0)[::-1]
    nearest = np.where((fwd >= 0) & ((bwd >= T) | (t - fwd <= bwd - t)), fwd, bwd)
    nearest = np.clip(nearest, 0, T - 1)
    return cov[nearest, np.arange(valid.shape[1])[None, :]]


def carry_nearest(covariance) -> np.ndarray:
    """Covariance (T, M, 3, 3) with every non-finite sample replaced by its marker's nearest finite one.

    For errors that vary slowly along the trajectory (the calibration's), so that filled
    samples get the value of their neighbours. All-NaN markers stay NaN.
    """
    cov = np.asarray(covariance, dtype=float)
    valid = np.isfinite(cov).all(axis=(-1, -2))
    return _carry_nearest(cov, valid) if valid.any() else cov.copy()


def propagate_covariance(covariance, kernels, *, defined=None) -> dict:
    """Per-sample covariance after the linear operators whose impulse responses are ``kernels``.

    Parameters
    ----------
    covariance : array_like, shape (T, M, 3, 3)
        Covariance of each input sample (m²), independent between samples; NaN = missing.
    kernels : dict of str -> ndarray, shape (L,)
        Centred impulse responses (e.g. :func:`composite_kernels`).
    defined : dict of str -> ndarray of bool, shape (T, M), optional
        Where each output exists (e.g. finite derivative); NaN elsewhere. Default: where
        the input covariance is finite.

    Returns
    -------
    dict of str -> ndarray, shape (T, M, 3, 3)
        ``Cov(y_t) = Σ_j h_j² Cov(x_{t-j})``, per kernel (units of the kernel squared × m²).
    """
    cov = np.asarray(covariance, dtype=float)
    if cov.ndim != 4 or cov.shape[2:] != (3, 3):
        raise MocapValueError(f"covariance must have shape (T, M, 3, 3), got {cov.shape}")
    T, M = cov.shape[:2]
    valid = np.isfinite(cov).all(axis=(-1, -2))
    if not valid.any():
        return {k: np.full(cov.shape, np.nan) for k in kernels}
    iu, ju = np.triu_indices(3)
    upper = _carry_nearest(cov, valid)[:, :, iu, ju].reshape(T, M * 6)     # symmetric: 6 of 9 entries
    squared = {name: np.asarray(h, dtype=float) ** 2 for name, h in kernels.items()}
    out = {}
    diagonal = iu == ju
    for name, res in _convolve_columns(upper, squared).items():
        res = res.reshape(T, M, 6)
        # the exact sums of non-negative terms are >= 0; the FFT's rounding (~1e-16 of the
        # largest) can dip below 0 where the variance is zero or tiny next to it
        res[..., diagonal] = np.maximum(res[..., diagonal], 0.0)
        full = np.empty((T, M, 3, 3))
        full[:, :, iu, ju] = res
        full[:, :, ju, iu] = res
        ok = np.asarray(defined[name], dtype=bool) if defined and name in defined else valid
        full[~ok] = np.nan
        out[name] = full
    return out


def _convolve_columns(x, kernels) -> dict:
    """``y_t = Σ_j g_j x_{t-j}`` along axis 0 for each centred odd-length kernel g, by FFT.

    The ends are extended with their first / last row (as ``mode="nearest"``), then one
    forward transform of x serves every kernel. Exact up to rounding: the error is about
    1e-16 of the largest |x| · Σ|g| (a direct sum of 250-sample kernels over 60,000 frames
    costs 30 times more).
    """
    from scipy import fft

    x = np.asarray(x, dtype=float)
    if not kernels:
        return {}
    T = x.shape[0]
    H = max((len(g) - 1) // 2 for g in kernels.values())
    padded = np.concatenate([np.repeat(x[:1], H, axis=0), x, np.repeat(x[-1:], H, axis=0)])
    n = fft.next_fast_len(T + 4 * H, real=True)
    spectrum = fft.rfft(padded, n, axis=0)
    out = {}
    for name, g in kernels.items():
        h = (len(g) - 1) // 2
        if 2 * h + 1 != len(g):
            raise MocapValueError(f"kernel {name!r} must have an odd length (centred), got {len(g)}")
        full = fft.irfft(spectrum * fft.rfft(g, n)[:, None], n, axis=0)
        out[name] = full[H + h:H + h + T]        # y_t sits at t + H (padding) + h (kernel centre)
    return out


def sd_from_covariance(covariance) -> np.ndarray:
    """Per-axis standard deviations ``sqrt(diag)``: (..., 3, 3) -> (..., 3)."""
    c = np.asarray(covariance, dtype=float)
    d = np.diagonal(c, axis1=-2, axis2=-1)
    with np.errstate(invalid="ignore"):
        return np.sqrt(np.where(d >= 0, d, np.nan))
