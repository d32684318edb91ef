"""Pinhole camera with Brown–Conrady lens distortion (OpenCV's convention).

A point ``X`` in the calibration frame goes to camera coordinates ``Xc = R X + t``, to
normalised coordinates ``x = Xc_x / Xc_z, y = Xc_y / Xc_z`` and, with ``r² = x² + y²``, to the
distorted normalised coordinates::

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y

then to pixels ``u = fx x_d + cx, v = fy y_d + cy`` (zero skew). These are the formulas of
:func:`cv2.projectPoints` with ``distCoeffs = (k1, k2, p1, p2, k3)``, so OpenCV's functions
apply to the parameters unchanged. Without distortion the camera is the DLT camera
``P = K [R | t]``; :meth:`BrownCamera.pinhole_dlt` gives its 11 parameters, and
triangulation works on that DLT after :meth:`BrownCamera.undistort_pixels` has mapped the
observations to the ideal pinhole's pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.camera.dlt import decompose_dlt, dlt_from_projection
from mocap.core.errors import MocapValueError

#: Order of the distortion coefficients (OpenCV's ``distCoeffs``).
DISTORTION_NAMES = ("k1", "k2", "p1", "p2", "k3")


def distort_normalized(xy, dist) -> np.ndarray:
    """Apply Brown–Conrady distortion to normalised image coordinates.

    Parameters
    ----------
    xy : array_like, shape (..., 2)
        Ideal normalised coordinates ``(x, y) = Xc_xy / Xc_z``.
    dist : array_like, shape (5,) or broadcastable (..., 5)
        ``k1, k2, p1, p2, k3`` (e.g. (C, 1, 5) for points (C, N, 2) of C cameras).

    Returns
    -------
    ndarray, shape (..., 2)
    """
    xy = np.asarray(xy, dtype=float)
    d = np.asarray(dist, dtype=float)
    k1, k2, p1, p2, k3 = (d[..., i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def distortion_jacobian(xy, dist) -> np.ndarray:
    """Jacobian ``∂(x_d, y_d)/∂(x, y)`` of :func:`distort_normalized`, shape (..., 2, 2).

    With ``ρ = 1 + k1 r² + k2 r⁴ + k3 r⁶`` and ``ρ' = dρ/d(r²) = k1 + 2 k2 r² + 3 k3 r⁴``::

        ∂x_d/∂x = ρ + 2x² ρ' + 2 p1 y + 6 p2 x      ∂x_d/∂y = 2xy ρ' + 2 p1 x + 2 p2 y
        ∂y_d/∂x = 2xy ρ' + 2 p1 x + 2 p2 y          ∂y_d/∂y = ρ + 2y² ρ' + 6 p1 y + 2 p2 x
    """
    xy = np.asarray(xy, dtype=float)
    d = np.asarray(dist, dtype=float)
    k1, k2, p1, p2, k3 = (d[..., i] for i in range(5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    rho = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drho = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    off = 2.0 * x * y * drho + 2.0 * p1 * x + 2.0 * p2 * y
    J = np.empty(xy.shape[:-1] + (2, 2))
    J[..., 0, 0] = rho + 2.0 * x * x * drho + 2.0 * p1 * y + 6.0 * p2 * x
    J[..., 0, 1] = off
    J[..., 1, 0] = off
    J[..., 1, 1] = rho + 2.0 * y * y * drho + 6.0 * p1 * y + 2.0 * p2 * x
    return J


def ideal_pixel_covariance(uv_ideal, K, dist, pixel_sd_px) -> np.ndarray:
    """Covariance (..., 2, 2) in the ideal pinhole's pixels of observed pixels with noise σ.

    The observed pixel is ``u_obs = K_2 D(K_2⁻¹ (u_ideal − c))`` + c (``K_2 = diag(fx, fy)``,
    D the distortion), so to first order ``δu_ideal = A⁻¹ δu_obs`` with
    ``A = K_2 (∂D/∂x) K_2⁻¹`` at the ideal point, and ``Cov = σ² A⁻¹ A⁻ᵀ``.

    Parameters
    ----------
    uv_ideal : array_like, shape (..., 2)
        Pixels of the ideal pinhole (e.g. a triangulated point's reprojection).
    K : array_like, shape (3, 3)
    dist : array_like, shape (5,)
    pixel_sd_px : float or array_like broadcastable to (...)
        Per-axis SD of the observed pixels.
    """
    K = np.asarray(K, dtype=float)
    uv = np.asarray(uv_ideal, dtype=float)
    f = np.array([K[0, 0], K[1, 1]])
    xy = (uv - K[:2, 2]) / f
    A = distortion_jacobian(xy, dist) * f[:, None] / f[None, :]
    Ainv = np.linalg.inv(A)
    sd = np.asarray(pixel_sd_px, dtype=float)[..., None, None]
    return sd**2 * (Ainv @ np.swapaxes(Ainv, -1, -2))


def undistort_normalized(xy_d, dist, *, camera_matrix=None, iterations: int = 50,
                         tolerance: float = 1e-10) -> np.ndarray:
    """Invert :func:`distort_normalized` with :func:`cv2.undistortPoints` (iterated to convergence).

    Parameters
    ----------
    xy_d : array_like, shape (..., 2)
        Distorted normalised coordinates, or pixels when ``camera_matrix`` is given;
        NaN rows stay NaN.
    dist : array_like, shape (5,)
    camera_matrix : array_like, shape (3, 3), optional
        ``K``: then ``xy_d`` are observed pixels and the result is the ideal pinhole's
        pixels (``undistortPoints`` with ``P = K``).
    iterations, tolerance
        OpenCV's termination criteria (its default stops after 5 iterations, too few
        for strong distortion); the tolerance is in the units of ``xy_d``.

    Returns
    -------
    ndarray, shape (..., 2)
    """
    import cv2

    xy_d = np.asarray(xy_d, dtype=float)
    out = np.full(xy_d.shape, np.nan)
    flat, res = xy_d.reshape(-1, 2), out.reshape(-1, 2)
    ok = np.isfinite(flat).all(axis=1)
    d = np.asarray(dist, dtype=float)
    if not ok.any():
        return out
    if not np.any(d):
        res[ok] = flat[ok]
        return out
    K = np.eye(3) if camera_matrix is None else np.asarray(camera_matrix, dtype=float)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), float(tolerance))
    pts = np.ascontiguousarray(flat[ok].reshape(-1, 1, 2))
    res[ok] = cv2.undistortPoints(pts, K, d, None, None, K, criteria).reshape(-1, 2)
    return out


@dataclass(frozen=True)
class BrownCamera:
    """One pinhole camera with Brown–Conrady distortion.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels (zero skew, as OpenCV's model).
    dist : ndarray, shape (5,)
        ``k1, k2, p1, p2, k3`` (normalised coordinates).
    R : ndarray, shape (3, 3)
        Rotation calibration frame -> camera frame.
    t_m : ndarray, shape (3,)
        Translation, metres (``Xc = R X + t``).
    """

    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t_m: np.ndarray

    def __post_init__(self):
        K = np.array(self.K, dtype=float)
        dist = np.zeros(5)
        d = np.asarray(self.dist, dtype=float).ravel()
        if K.shape != (3, 3) or d.size not in (4, 5) or np.shape(self.R) != (3, 3) or np.size(self.t_m) != 3:
            raise MocapValueError("a Brown camera needs K (3 x 3), 4 or 5 distortion coefficients, R (3 x 3), t (3)")
        dist[: d.size] = d
        R = np.array(self.R, dtype=float)
        t = np.array(self.t_m, dtype=float).ravel()
        if not (np.isfinite(K).all() and np.isfinite(dist).all() and np.isfinite(R).all() and np.isfinite(t).all()):
            raise MocapValueError("a Brown camera's K, distortion, R and t must be finite numbers")
        if abs(K[0, 1]) > 1e-9 * abs(K[0, 0]) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise MocapValueError("a Brown camera's K must have positive focal lengths and zero skew")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise MocapValueError("a Brown camera's R must be a rotation matrix")
        for name, value in (("K", K), ("dist", dist), ("R", R), ("t_m", t)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @classmethod
    def from_dlt(cls, dlt, dist=None) -> "BrownCamera":
        """The DLT camera's decomposition (``decompose_dlt``) with the skew dropped.

        Parameters
        ----------
        dlt : array_like, shape (11,)
        dist : array_like, shape (5,), optional
            Initial distortion (default none).
        """
        geo = decompose_dlt(dlt)
        K = geo.K.copy()
        K[0, 1] = 0.0
        return cls(K, np.zeros(5) if dist is None else dist, geo.R, geo.t_m)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def pinhole_dlt(self) -> np.ndarray:
        """The 11 DLT parameters of the undistorted camera ``K [R | t]``, shape (11,)."""
        return dlt_from_projection(self.K @ np.column_stack([self.R, self.t_m]))

    def project(self, points) -> np.ndarray:
        """Pixels (..., 2) of points (..., 3) in metres; NaN where the point is NaN."""
        X = np.asarray(points, dtype=float)
        Xc = X @ self.R.T + self.t_m
        xy = Xc[..., :2] / Xc[..., 2:3]
        return self.normalized_to_pixels(distort_normalized(xy, self.dist))

    def normalized_to_pixels(self, xy) -> np.ndarray:
        K = self.K
        xy = np.asarray(xy, dtype=float)
        return np.stack([K[0, 0] * xy[..., 0] + K[0, 2], K[1, 1] * xy[..., 1] + K[1, 2]], axis=-1)

    def pixels_to_normalized(self, uv) -> np.ndarray:
        K = self.K
        uv = np.asarray(uv, dtype=float)
        return np.stack([(uv[..., 0] - K[0, 2]) / K[0, 0], (uv[..., 1] - K[1, 2]) / K[1, 1]], axis=-1)

    def undistort_pixels(self, uv) -> np.ndarray:
        """Observed pixels (..., 2) -> pixels of the ideal pinhole ``K [R | t]`` (``undistortPoints`` with P = K)."""
        if not self.has_distortion:
            return np.array(uv, dtype=float)
        return undistort_normalized(uv, self.dist, camera_matrix=self.K, tolerance=1e-9)

    def distort_pixels(self, uv_ideal) -> np.ndarray:
        """Inverse of :meth:`undistort_pixels`: ideal pinhole pixels (..., 2) -> observed pixels."""
        if not self.has_distortion:
            return np.array(uv_ideal, dtype=float)
        return self.normalized_to_pixels(distort_normalized(self.pixels_to_normalized(uv_ideal), self.dist))

    def to_dict(self) -> dict:
        """``model``, ``K``, ``distortion`` (named coefficients), ``R`` and ``t_m`` for calibration.json."""
        return {
            "model": "brown",
            "K": self.K.tolist(),
            "distortion": {n: float(v) for n, v in zip(DISTORTION_NAMES, self.dist)},
            "R": self.R.tolist(),
            "t_m": self.t_m.tolist(),
        }

    @classmethod
    def from_dict(cls, cam: dict, *, where: str = "camera") -> "BrownCamera":
        """Inverse of :meth:`to_dict`; MocapValueError naming the missing or bad field."""
        for key in ("K", "distortion", "R", "t_m"):
            if key not in cam:
                raise MocapValueError(f"{where}: a 'brown' camera needs field '{key}'")
        dist = cam["distortion"]
        if isinstance(dist, dict):
            unknown = [k for k in dist if k not in DISTORTION_NAMES]
            if unknown:
                raise MocapValueError(f"{where}.distortion: unknown coefficient {unknown[0]!r}, expected "
                                      f"{', '.join(DISTORTION_NAMES)}")
            dist = [dist.get(n, 0.0) for n in DISTORTION_NAMES]
        try:
            return cls(np.array(cam["K"], dtype=float), np.array(dist, dtype=float),
                       np.array(cam["R"], dtype=float), np.array(cam["t_m"], dtype=float))
        except (TypeError, ValueError) as exc:
            raise MocapValueError(f"{where}: K, distortion, R and t_m must be numbers ({exc})") from None
        except MocapValueError as exc:
            raise MocapValueError(f"{where}: {exc}") from None
