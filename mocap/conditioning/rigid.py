"""The rigid-body check: spread of the distance between two markers on one body."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

from ._common import _as_signal


# --------------------------------------------------------------------------------------
# rigid-body check
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigidDistance:
    """Distance between two markers of one rigid body, per frame and summarised.

    Attributes
    ----------
    distance_m : ndarray, shape (T,)
        Distance per frame (m); NaN where either marker is missing.
    mean_m : float
        Mean distance over the frames where both are valid (m).
    sd_m : float
        Sample standard deviation (ddof = 1) of the distance (m); NaN with < 2 frames.
    max_abs_dev_m : float
        Largest ``|distance - mean|`` (m).
    n_frames : int
        Number of frames where both markers are valid.
    """

    distance_m: np.ndarray
    mean_m: float
    sd_m: float
    max_abs_dev_m: float
    n_frames: int


def rigid_distance(xa, xb) -> RigidDistance:
    """Distance between two markers per frame, NaN-aware (accuracy check of a trial).

    Two markers on one rigid body keep their distance; its spread over the trial measures
    the reconstruction accuracy (the source papers validate to about +/- 2 mm).

    Parameters
    ----------
    xa, xb : array_like, shape (T, 3)
        Positions of the two markers (m), NaN = missing.

    Returns
    -------
    RigidDistance
        With NaN statistics and ``n_frames = 0`` (and a :class:`~mocap.core.errors.MocapWarning`)
        when the markers are never valid together.
    """
    a = _as_signal(xa, "xa")
    b = _as_signal(xb, "xb")
    if a.ndim != 2 or a.shape != b.shape:
        raise MocapValueError(
            f"xa and xb must both have shape (T, D) (e.g. (T, 3)), got {a.shape} and {b.shape}"
        )
    d = np.linalg.norm(a - b, axis=1)  # NaN if any coordinate is NaN
    ok = np.isfinite(d)
    n = int(ok.sum())
    if n == 0:
        warnings.warn("the two markers are never valid in the same frame", MocapWarning, stacklevel=2)
        return RigidDistance(d, math.nan, math.nan, math.nan, 0)
    dv = d[ok]
    mean = float(dv.mean())
    sd = float(dv.std(ddof=1)) if n > 1 else math.nan
    return RigidDistance(d, mean, sd, float(np.abs(dv - mean).max()), n)
