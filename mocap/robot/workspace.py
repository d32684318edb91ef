"""Workspace of the RCM mechanism: its volume (eq 5), the joint ranges a trial uses, and joint limits."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.vocabulary import JOINT_COLUMNS

from ._common import _broadcast_1d


def _joint_range(value, name: str) -> tuple[float, float]:
    v = np.asarray(value, dtype=float)
    if v.ndim == 0:
        if not (np.isfinite(v) and v >= 0):
            raise MocapValueError(f"{name}: a full range width must be finite and >= 0, got {float(v)}")
        return -float(v) / 2, float(v) / 2
    if v.shape != (2,) or not np.all(np.isfinite(v)) or v[1] < v[0]:
        raise MocapValueError(
            f"{name} must be a full width (symmetric range) or a pair (low, high) with low <= high, "
            f"got {v.tolist()!r}"
        )
    return float(v[0]), float(v[1])


def workspace_volume(phi1_range_rad, phi2_range_rad, s3_min_m, s3_max_m) -> float:
    """Volume swept by the tip over a box of joint values (§f.5, corrected eq 5).

    The volume element is ``dV = s^2 cos(phi2) ds dphi1 dphi2``, so for
    ``phi1 in [a1, b1]``, ``phi2 in [a2, b2]``, ``s3 in [s_min, s_max]``::

        V = (b1 - a1) (sin b2 - sin a2) (s_max^3 - s_min^3) / 3

    which for symmetric ranges of full widths Phi1, Phi2 is
    ``Phi1 * 2 sin(Phi2/2) * (s_max^3 - s_min^3) / 3``. phi1 in [-pi, pi] and
    phi2 in [-pi/2, pi/2] cover the whole sphere (4/3 pi s_max^3).

    Parameters
    ----------
    phi1_range_rad, phi2_range_rad : float or (float, float)
        Full width of a symmetric range about 0, or (low, high) (rad). The phi1 width must
        be <= 2 pi and phi2 must stay within [-pi/2, pi/2] (beyond, the coordinates cover
        the sphere twice).
    s3_min_m, s3_max_m : float
        Insertion range (m), 0 <= s3_min_m <= s3_max_m.

    Returns
    -------
    volume : float
        m^3.
    """
    a1, b1 = _joint_range(phi1_range_rad, "phi1_range_rad")
    a2, b2 = _joint_range(phi2_range_rad, "phi2_range_rad")
    eps = 1e-12
    if b1 - a1 > 2 * math.pi + eps:
        raise MocapValueError(f"the phi1 range is wider than 2 pi ({b1 - a1:.6g} rad): it would count the "
                              f"same points twice")
    if a2 < -math.pi / 2 - eps or b2 > math.pi / 2 + eps:
        raise MocapValueError(f"the phi2 range [{a2:.6g}, {b2:.6g}] rad leaves [-pi/2, pi/2], where the RCM "
                              f"coordinates are single-valued")
    s0, s1 = float(s3_min_m), float(s3_max_m)
    if not (np.isfinite(s0) and np.isfinite(s1) and 0 <= s0 <= s1):
        raise MocapValueError(f"need 0 <= s3_min_m <= s3_max_m (m), got {s0}, {s1}")
    a2, b2 = max(a2, -math.pi / 2), min(b2, math.pi / 2)
    return (b1 - a1) * (math.sin(b2) - math.sin(a2)) * (s1**3 - s0**3) / 3.0


def joint_ranges(phi1_rad, phi2_rad, s3_m) -> dict[str, tuple[float, float]]:
    """Observed (min, max) of each joint, ignoring NaN.

    Parameters
    ----------
    phi1_rad, phi2_rad : array_like, shape (T,)
    s3_m : array_like, shape (T,)

    Returns
    -------
    dict
        ``{"phi1_rad": (lo, hi), "phi2_rad": (lo, hi), "s3_m": (lo, hi)}``; feed it to
        :func:`workspace_volume` as ``(r["phi1_rad"], r["phi2_rad"], *r["s3_m"])`` (clip
        s3 at 0 first if the tip left the trocar) or use it as ``limits`` of
        :func:`check_joint_limits`.
    """
    out = {}
    for name, v in zip(JOINT_COLUMNS, _broadcast_1d({"phi1_rad": phi1_rad, "phi2_rad": phi2_rad, "s3_m": s3_m})):
        v = v[np.isfinite(v)]
        if v.size == 0:
            raise MocapValueError(f"{name} has no finite values")
        out[name] = (float(v.min()), float(v.max()))
    return out


@dataclass(frozen=True, eq=False)
class JointLimitReport:
    """One joint checked against its limits.

    Attributes
    ----------
    min, max : float
        Observed extremes over the finite samples (NaN if none).
    lower, upper : float
        The limits.
    within_limits : bool
        No finite sample outside ``[lower, upper]``.
    n_outside : int
    frames_outside : ndarray of int
        Frame indices outside the limits.
    n_valid : int
        Finite samples checked.
    """

    min: float
    max: float
    lower: float
    upper: float
    within_limits: bool
    n_outside: int
    frames_outside: np.ndarray
    n_valid: int


def check_joint_limits(phi1, phi2, s3, limits: Mapping) -> dict[str, JointLimitReport]:
    """Check joint trajectories against limits.

    Parameters
    ----------
    phi1, phi2 : array_like, shape (T,)
        rad.
    s3 : array_like, shape (T,)
        m.
    limits : mapping
        ``{"phi1_rad": (lo, hi), "phi2_rad": (lo, hi), "s3_m": (lo, hi)}``; joints left
        out are not checked. Use +/-inf for a one-sided limit.

    Returns
    -------
    dict of JointLimitReport
        Keyed like ``limits``. NaN samples are neither inside nor outside.
    """
    if not isinstance(limits, Mapping):
        raise MocapValueError("limits must be a mapping like {'phi2_rad': (lo, hi)}")
    unknown = set(limits) - set(JOINT_COLUMNS)
    if unknown:
        raise MocapValueError(f"unknown joint(s) in limits: {sorted(unknown)}; use {list(JOINT_COLUMNS)}")
    values = dict(zip(JOINT_COLUMNS, _broadcast_1d({"phi1": phi1, "phi2": phi2, "s3": s3})))
    report = {}
    for name, lim in limits.items():
        lim = np.asarray(lim, dtype=float)
        if lim.shape != (2,) or np.isnan(lim).any() or lim[1] < lim[0]:
            raise MocapValueError(f"limits[{name!r}] must be (low, high) with low <= high, got {lim.tolist()!r}")
        v = np.atleast_1d(values[name])
        fin = np.isfinite(v)
        with np.errstate(invalid="ignore"):
            out = fin & ((v < lim[0]) | (v > lim[1]))
        idx = np.flatnonzero(out)
        report[name] = JointLimitReport(
            min=float(v[fin].min()) if fin.any() else math.nan,
            max=float(v[fin].max()) if fin.any() else math.nan,
            lower=float(lim[0]), upper=float(lim[1]), within_limits=idx.size == 0,
            n_outside=int(idx.size), frames_outside=idx, n_valid=int(fin.sum()),
        )
    return report
