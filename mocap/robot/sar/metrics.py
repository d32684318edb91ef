"""Error figures for identified / estimated forces (§e, S0 eq 21)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning


def _pair(estimated, measured):
    e = np.asarray(estimated, dtype=float)
    m = np.asarray(measured, dtype=float)
    if e.shape != m.shape:
        raise MocapValueError(f"estimated and measured must have the same shape, got {e.shape} and {m.shape}")
    if e.ndim == 0 or e.shape[0] < 2:
        raise MocapValueError(f"need at least 2 samples along axis 0, got shape {e.shape}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(m))):
        raise MocapValueError("estimated/measured contain NaN or inf; select the valid samples first")
    return e, m


def absolute_relative_error(estimated, measured, *, rtol: float = 1e-12):
    """Relative absolute error ``Σ|τ_idn - τ| / Σ|τ - τ̄|`` (eq 21), per column.

    Mean absolute error divided by the mean absolute deviation of the measurement: 1 means
    no better than predicting the mean. It depends on how much the test signal varies, so
    report it with max |error| and RMSE (:func:`error_summary`).

    Parameters
    ----------
    estimated, measured : array_like, shape (n,) or (n, k)
        Samples along axis 0 (any unit, the same for both).
    rtol : float, keyword-only
        The measured signal counts as constant when its mean absolute deviation is below
        ``rtol * max(|τ̄|, tiny)``.

    Returns
    -------
    float or ndarray, shape (k,)
        ``eps_ra`` (dimensionless; multiply by 100 for %).

    Raises
    ------
    MocapValueError
        If the measured signal is constant (eps_ra undefined), on shape mismatch or NaN.
    """
    e, m = _pair(estimated, measured)
    mean = m.mean(axis=0)
    den = np.abs(m - mean).sum(axis=0)
    scale = np.maximum(np.abs(mean), np.finfo(float).tiny) * m.shape[0]
    if np.any(den <= rtol * scale):
        raise MocapValueError(
            "the measured signal is constant, so the absolute relative error (eq 21) is undefined "
            "(its denominator Σ|τ - τ̄| is 0); use max |error| and RMSE, or a test signal that varies"
        )
    out = np.abs(e - m).sum(axis=0) / den
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class ErrorSummary:
    """Error figures of an estimate against a measurement (per column for 2-D input).

    Attributes
    ----------
    eps_ra : float or ndarray
        Absolute relative error (eq 21), NaN for a constant measured signal.
    max_abs_error : float or ndarray
        ``max |τ_idn - τ|`` (unit of the input).
    rmse : float or ndarray
        ``sqrt(mean((τ_idn - τ)²))``.
    bias : float or ndarray
        ``mean(τ_idn - τ)``.
    n : int
        Samples.
    """

    eps_ra: float | np.ndarray
    max_abs_error: float | np.ndarray
    rmse: float | np.ndarray
    bias: float | np.ndarray
    n: int


def error_summary(estimated, measured) -> ErrorSummary:
    """eps_ra together with max |error|, RMSE and bias (§e).

    Parameters
    ----------
    estimated, measured : array_like, shape (n,) or (n, k)

    Returns
    -------
    ErrorSummary
        For a constant measured signal ``eps_ra`` is NaN and a :class:`MocapWarning` is issued.
    """
    e, m = _pair(estimated, measured)
    err = e - m
    try:
        eps = absolute_relative_error(e, m)
    except MocapValueError as exc:
        warnings.warn(f"{exc}; eps_ra set to NaN", MocapWarning, stacklevel=2)
        eps = np.nan if err.ndim == 1 else np.full(err.shape[1:], np.nan)

    def red(x):
        return float(x) if np.ndim(x) == 0 else x

    return ErrorSummary(
        eps_ra=eps,
        max_abs_error=red(np.abs(err).max(axis=0)),
        rmse=red(np.sqrt(np.mean(err**2, axis=0))),
        bias=red(err.mean(axis=0)),
        n=int(e.shape[0]),
    )
