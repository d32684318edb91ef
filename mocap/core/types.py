"""The types that pass between stages and files.

* :class:`Observations2D`: pixel observations ``(C, T, M, 2)`` of M markers by C cameras;
* :class:`Markers3D`: triangulated or imported 3D markers ``(T, M, 3)`` with residuals;
* :class:`Kinematics`: conditioned trajectories (filled, filtered, v, a, jerk) with status;
* :class:`JointTrajectory`: RCM joints ``phi1, phi2, s3`` with the tip and shaft direction.

Status arrays hold the codes of :mod:`mocap.core.vocabulary` (``MEASURED``, ``FILLED``,
``MISSING``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError


@dataclass(frozen=True)
class Observations2D:
    """Pixel observations of M markers by C cameras over T frames.

    Attributes
    ----------
    cameras : tuple of str, length C
        In order of first appearance in the source file.
    markers : tuple of str, length M
        In order of first appearance.
    frames : ndarray of int, shape (T,)
        Consecutive sample indices ``first .. last``.
    uv : ndarray, shape (C, T, M, 2)
        Pixels (origin upper-left, v down); NaN where not seen.
    """

    cameras: tuple
    markers: tuple
    frames: np.ndarray
    uv: np.ndarray

    @property
    def seen(self) -> np.ndarray:
        """(C, T, M) bool."""
        return np.isfinite(self.uv).all(axis=-1)

    def camera_subset(self, names) -> "Observations2D":
        idx = [self.cameras.index(n) for n in names]
        return Observations2D(tuple(names), self.markers, self.frames, self.uv[idx])


def observations_from_long(frame, camera, marker, u, v) -> Observations2D:
    """Build the dense array from long-format columns (one row per observation).

    Parameters
    ----------
    frame : array_like of int, shape (R,)
    camera, marker : array_like of str, shape (R,)
    u, v : array_like of float, shape (R,)
        NaN rows are "not seen".

    Raises
    ------
    MocapValueError
        On a negative frame. Duplicates must be checked by the caller (who knows rows).
    """
    import pandas as pd

    cam_codes, cams = pd.factorize(np.asarray(camera, dtype=object), sort=False)
    mk_codes, mks = pd.factorize(np.asarray(marker, dtype=object), sort=False)
    return observations_from_codes(frame, cam_codes, cams, mk_codes, mks, u, v)


def observations_from_codes(frame, camera_codes, cameras, marker_codes, markers, u, v) -> Observations2D:
    """:func:`observations_from_long` with the names given as integer codes into name lists.

    Parameters
    ----------
    frame : array_like of int, shape (R,)
    camera_codes, marker_codes : array_like of int, shape (R,)
        Indices into ``cameras`` and ``markers``.
    cameras, markers : sequence of str
        The names, in the order the dense array takes them.
    u, v : array_like of float, shape (R,)
    """
    frame = np.asarray(frame, dtype=np.int64)
    cam_codes, cams = np.asarray(camera_codes), list(cameras)
    mk_codes, mks = np.asarray(marker_codes), list(markers)
    if frame.size == 0:
        raise MocapValueError("no observations")
    if frame.min() < 0:
        raise MocapValueError("frame numbers must be non-negative")
    f0 = int(frame.min())
    T = int(frame.max()) - f0 + 1
    uv = np.full((len(cams), T, len(mks), 2), np.nan)
    uv[cam_codes, frame - f0, mk_codes, 0] = u
    uv[cam_codes, frame - f0, mk_codes, 1] = v
    return Observations2D(tuple(map(str, cams)), tuple(map(str, mks)), np.arange(f0, f0 + T), uv)


@dataclass(frozen=True)
class Markers3D:
    """3D marker data of one trial.

    Attributes
    ----------
    frames : ndarray of int, shape (T,)
    time_s : ndarray, shape (T,)
    markers : tuple of str, length M
    points_m : ndarray, shape (T, M, 3)
    residual_px : ndarray, shape (T, M) (NaN when unknown)
    n_cameras : ndarray of int, shape (T, M) (-1 when unknown)
    cameras_used : ndarray of bool, shape (T, M, C), optional
        Which of the calibration's cameras each position was triangulated from (kept in
        memory for C3D camera masks; not a column of markers3d.csv).
    covariance_m2 : ndarray, shape (T, M, 3, 3), optional
        Per-sample covariance of the independent (pixel-noise) error (m²); None when the
        uncertainty is off or unknown. From a file with ``x_sd_m ...`` columns: diagonal.
    calibration_var_m2 : float
        Per-axis variance of the calibration's error when only an isotropic figure is
        known (m²): it then enters absolute positions, not velocities, angles or depth.
    calibration_cov_m2 : ndarray, shape (T, M, 3, 3), optional
        Covariance of the calibration's error at each sample (from the DLT parameter
        covariances); the same δL for every sample, so it does not average out.
    calibration_model : dict, optional
        ``dlt``, ``parameter_covariances`` (C, 11, 11), ``pixel_sd_px`` (C,): what the
        RCM stage needs to carry the calibration's error into the joints with its correlation.
    """

    frames: np.ndarray
    time_s: np.ndarray
    markers: tuple
    points_m: np.ndarray
    residual_px: np.ndarray
    n_cameras: np.ndarray
    cameras_used: np.ndarray | None = None
    covariance_m2: np.ndarray | None = None
    calibration_var_m2: float = 0.0
    calibration_cov_m2: np.ndarray | None = None
    calibration_model: dict | None = None

    def calibration_covariance(self) -> np.ndarray | float:
        """The calibration's per-sample covariance (T, M, 3, 3), or ``var · I`` broadcastable."""
        if self.calibration_cov_m2 is not None:
            return self.calibration_cov_m2
        return self.calibration_var_m2 * np.eye(3)

    @property
    def sd_m(self) -> np.ndarray | None:
        """Per-axis standard deviation (T, M, 3) of each position (m), or None."""
        if self.covariance_m2 is None:
            return None
        d = np.diagonal(self.covariance_m2 + self.calibration_covariance(), axis1=-2, axis2=-1)
        return np.sqrt(np.maximum(d, 0.0))


@dataclass(frozen=True)
class Kinematics:
    """Conditioned marker trajectories of one trial.

    Attributes
    ----------
    frames : ndarray of int, shape (T,)
    time_s : ndarray, shape (T,)
    markers : tuple of str, length M
    filled_m, position_m : ndarray, shape (T, M, 3)
        Gap-filled raw and filtered positions (m).
    velocity_m_s, acceleration_m_s2, jerk_m_s3 : ndarray, shape (T, M, 3)
    status, v_status, a_status, j_status : ndarray of int8, shape (T, M)
        ``mocap.core.vocabulary.MEASURED / FILLED / MISSING``.
    position_sd_m, velocity_sd_m_s, acceleration_sd_m_s2, jerk_sd_m_s3 : ndarray, shape (T, M, 3), optional
        Per-axis standard deviations (docs/uncertainty.md); None when not computed.
    """

    frames: np.ndarray
    time_s: np.ndarray
    markers: tuple
    filled_m: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    acceleration_m_s2: np.ndarray
    jerk_m_s3: np.ndarray
    status: np.ndarray
    v_status: np.ndarray
    a_status: np.ndarray
    j_status: np.ndarray
    position_sd_m: np.ndarray | None = None
    velocity_sd_m_s: np.ndarray | None = None
    acceleration_sd_m_s2: np.ndarray | None = None
    jerk_sd_m_s3: np.ndarray | None = None

    def marker(self, name) -> int:
        return self.markers.index(name)


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """RCM joint trajectory (§f.2).

    Attributes
    ----------
    phi1_rad, phi2_rad : ndarray, shape (T,)
        Joint angles (rad); phi1 unwrapped over time unless asked otherwise.
    s3_m : ndarray, shape (T,)
        Signed insertion (m), > 0 with the tip inside (past the trocar).
    tip_m : ndarray, shape (T, 3)
        Tip position (m, lab frame).
    miss_m : ndarray, shape (T,)
        Distance (m) of the trocar from the measured shaft line (trocar-slip / quality
        check); NaN when not observable (IK from a tip point).
    direction : ndarray, shape (T, 3)
        Unit shaft direction proximal -> distal (lab frame).
    near_singular : ndarray of bool, shape (T,)
        ``|phi2| > max_phi2_rad`` or ``s3 <= min_s3_m`` (§f.3); False for missing frames.
    """

    phi1_rad: np.ndarray
    phi2_rad: np.ndarray
    s3_m: np.ndarray
    tip_m: np.ndarray
    miss_m: np.ndarray
    direction: np.ndarray
    near_singular: np.ndarray

    def as_dict(self) -> dict:
        """Fields as a plain dict of arrays."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}
