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


def radial_fold(dist) -> tuple:
    """Where the radial distortion stops growing: the lens's range.

    ``r_d(r) = r (1 + k1 r² + k2 r⁴ + k3 r⁶)`` increases from 0 until its derivative
    ``1 + 3 k1 r² + 5 k2 r⁴ + 7 k3 r⁶`` first vanishes, at the fold radius ``r_fold``; no ideal
    point on the lens's own side of the fold is distorted beyond ``r_d(r_fold)``.

    Parameters
    ----------
    dist : array_like, shape (5,)
        ``k1, k2, p1, p2, k3``.

    Returns
    -------
    r_fold, rd_max : float
        Ideal and distorted radius of the fold (normalised coordinates); ``inf, inf`` when
        the radius grows without bound.
    """
    d = np.zeros(5)
    given = np.asarray(dist, dtype=float).ravel()
    d[: given.size] = given
    k1, k2, k3 = d[0], d[1], d[4]
    coeffs = np.trim_zeros(np.array([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0]), "f")
    roots = np.roots(coeffs) if coeffs.size > 1 else np.array([])
    real = roots[(np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)].real
    if real.size == 0:
        return np.inf, np.inf
    s = float(real.min())
    return float(np.sqrt(s)), float(np.sqrt(s) * (1.0 + s * (k1 + s * (k2 + s * k3))))


def _radial_inverse(rd, d, r_hi, tol, iterations):
    """Solve ``r (1 + k1 r² + k2 r⁴ + k3 r⁶) = rd`` for r in [0, r_hi] (safeguarded Newton, vectorised)."""
    k1, k2, k3 = d[0], d[1], d[4]

    def h(r):
        s = r * r
        return r * (1.0 + s * (k1 + s * (k2 + s * k3))) - rd, 1.0 + s * (3.0 * k1 + s * (5.0 * k2 + s * 7.0 * k3))

    lo = np.zeros_like(rd)
    hi = np.full_like(rd, r_hi)
    if not np.isfinite(r_hi):                       # no fold: grow the bracket until it holds the root
        hi = np.maximum(rd, 1.0)
        for _ in range(200):
            short = h(hi)[0] < 0
            if not short.any():
                break
            hi = np.where(short, 2.0 * hi, hi)
    r = np.clip(rd, lo, hi)
    for _ in range(max(int(iterations), 1) * 4):
        val, der = h(r)
        lo = np.where(val < 0, r, lo)
        hi = np.where(val > 0, r, hi)
        if np.all(np.abs(val) <= tol):
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            step = r - val / der
        bad = ~np.isfinite(step) | (step <= lo) | (step >= hi)
        r = np.where(bad, 0.5 * (lo + hi), step)
    return r


def undistort_normalized(xy_d, dist, *, camera_matrix=None, iterations: int = 50,
                         tolerance: float = 1e-10, warn: bool = True) -> np.ndarray:
    """Invert :func:`distort_normalized` to a stated tolerance, or say why not.

    The radial part is inverted first on the lens's own branch (below the fold radius of
    :func:`radial_fold`, safeguarded Newton), then the full map, tangential terms included,
    by Newton's method until ``|distort(x) - x_d| <= tolerance`` in both coordinates.

    Parameters
    ----------
    xy_d : array_like, shape (..., 2)
        Distorted normalised coordinates, or pixels when ``camera_matrix`` is given;
        NaN rows stay NaN.
    dist : array_like, shape (5,)
        ``k1, k2, p1, p2, k3``.
    camera_matrix : array_like, shape (3, 3), optional
        ``K``: then ``xy_d`` are observed pixels and the result is the ideal pinhole's
        pixels (as ``cv2.undistortPoints`` with ``P = K``).
    iterations : int
        Most Newton steps of the full map (it converges in a few from the radial start).
    tolerance : float
        Largest residual ``|distort(x) - x_d|`` accepted, in the units of ``xy_d``
        (pixels when ``camera_matrix`` is given).
    warn : bool
        Warn (:class:`~mocap.core.errors.MocapWarning`) with the count of the points made NaN.

    Returns
    -------
    ndarray, shape (..., 2)
        NaN where the input is NaN, where the point lies beyond the range the lens can
        produce (its distorted radius above the fold's, :func:`radial_fold`: no ideal point
        on the lens's side of the fold goes there), and where Newton's method did not reach
        the tolerance.
    """
    xy_d = np.asarray(xy_d, dtype=float)
    out = np.full(xy_d.shape, np.nan)
    flat, res = xy_d.reshape(-1, 2), out.reshape(-1, 2)
    ok = np.isfinite(flat).all(axis=1)
    d = np.zeros(5)
    given = np.asarray(dist, dtype=float).ravel()
    d[: given.size] = given
    if not ok.any():
        return out
    if not np.any(d):
        res[ok] = flat[ok]
        return out
    pts = flat[ok]
    tol = float(tolerance)
    if camera_matrix is not None:
        K = np.asarray(camera_matrix, dtype=float)
        Kinv = np.linalg.inv(K)
        pts = pts @ Kinv[:2, :2].T + Kinv[:2, 2]
        tol = tol / max(abs(K[0, 0]), abs(K[1, 1]))
    k1, k2, p1, p2, k3 = d
    r_fold, rd_max = radial_fold(d)
    rd = np.hypot(pts[:, 0], pts[:, 1])
    outside = rd > rd_max
    r = _radial_inverse(np.where(outside, 0.0, rd), d, r_fold, 0.1 * tol, iterations)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rd > 0, r / rd, 1.0)
    xy = pts * scale[:, None]
    converged = np.zeros(len(pts), dtype=bool)
    active = ~outside
    for _ in range(max(int(iterations), 1) + 1):
        x, y = xy[active, 0], xy[active, 1]
        r2 = x * x + y * y
        rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        fx = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - pts[active, 0]
        fy = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - pts[active, 1]
        done = (np.abs(fx) <= tol) & (np.abs(fy) <= tol)
        idx = np.flatnonzero(active)
        converged[idx[done]] = True
        active[idx[done]] = False
        keep = ~done
        if not keep.any():
            break
        x, y, rad, drad, fx, fy = x[keep], y[keep], rad[keep], drad[keep], fx[keep], fy[keep]
        a = rad + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
        b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
        c = rad + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
        det = a * c - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            dx = (c * fx - b * fy) / det
            dy = (a * fy - b * fx) / det
        xy[idx[keep], 0] = x - dx
        xy[idx[keep], 1] = y - dy
        lost = ~np.isfinite(xy[idx[keep]]).all(axis=1)
        active[idx[keep][lost]] = False
    # a solution beyond the fold is on the other branch: not the lens's point
    beyond = converged & (np.hypot(xy[:, 0], xy[:, 1]) > r_fold)
    outside |= beyond
    converged &= ~beyond
    failed = ~converged & ~outside
    xy[~converged] = np.nan
    if camera_matrix is not None:
        xy = xy @ K[:2, :2].T + K[:2, 2]
    res[ok] = xy
    if warn and (outside.any() or failed.any()):
        import warnings

        from mocap.core.errors import MocapWarning

        n = len(pts)
        parts = []
        if outside.any():
            parts.append(f"{int(outside.sum())} of {n} points lie beyond the range the lens can produce "
                         f"(distorted radius above {rd_max:.4g}, where r (1 + k1 r² + k2 r⁴ + k3 r⁶) stops growing)")
        if failed.any():
            parts.append(f"{int(failed.sum())} of {n} points did not converge to {tolerance:g} in {iterations} "
                         "Newton steps")
        warnings.warn("undistortion: " + "; ".join(parts) + ": returned as NaN (check the distortion coefficients "
                      "and the image size they were estimated on)", MocapWarning, stacklevel=2)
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


@dataclass(frozen=True)
class ProfileLens:
    """A lens stated apart from its camera: a camera profile (easyWand, DLTdv8, Argus).

    DLTdv8 undistorts the observed pixels with the profile's ``K`` and distortion, then
    triangulates them with DLT coefficients computed for undistorted pixels. Here the
    camera's DLT stays as given (it need not be ``K [R | t]`` of this ``K``); the lens
    only maps observed pixels to the undistorted ones and back.

    Attributes
    ----------
    K : ndarray, shape (3, 3)
        The profile's camera matrix, pixels.
    dist : ndarray, shape (5,)
        ``k1, k2, p1, p2, k3``.
    """

    K: np.ndarray
    dist: np.ndarray

    def __post_init__(self):
        K = np.array(self.K, dtype=float)
        dist = np.zeros(5)
        d = np.asarray(self.dist, dtype=float).ravel()
        if K.shape != (3, 3) or d.size not in (4, 5):
            raise MocapValueError("a lens profile needs K (3 x 3) and 4 or 5 distortion coefficients")
        dist[: d.size] = d
        if not (np.isfinite(K).all() and np.isfinite(dist).all()) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise MocapValueError("a lens profile's K and distortion must be finite, with positive focal lengths")
        for name, value in (("K", K), ("dist", dist)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0.0))

    def undistort_pixels(self, uv) -> np.ndarray:
        """Observed pixels (..., 2) -> undistorted pixels (the ones the DLT was made for)."""
        if not self.has_distortion:
            return np.array(uv, dtype=float)
        return undistort_normalized(uv, self.dist, camera_matrix=self.K, tolerance=1e-9)

    def distort_pixels(self, uv_ideal) -> np.ndarray:
        """Inverse of :meth:`undistort_pixels`."""
        if not self.has_distortion:
            return np.array(uv_ideal, dtype=float)
        K = self.K
        uv = np.asarray(uv_ideal, dtype=float)
        x = (uv[..., 0] - K[0, 2] - K[0, 1] * (uv[..., 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
        y = (uv[..., 1] - K[1, 2]) / K[1, 1]
        xd = distort_normalized(np.stack([x, y], axis=-1), self.dist)
        return np.stack([K[0, 0] * xd[..., 0] + K[0, 1] * xd[..., 1] + K[0, 2], K[1, 1] * xd[..., 1] + K[1, 2]],
                        axis=-1)

    def to_dict(self) -> dict:
        """``K`` and named ``distortion``, for calibration.json's ``lens_profile``."""
        return {"K": self.K.tolist(), "distortion": {n: float(v) for n, v in zip(DISTORTION_NAMES, self.dist)}}

    @classmethod
    def from_dict(cls, lens: dict, *, where: str = "lens_profile") -> "ProfileLens":
        """Inverse of :meth:`to_dict`; MocapValueError naming the bad field."""
        if not isinstance(lens, dict) or "K" not in lens or "distortion" not in lens:
            raise MocapValueError(f"{where}: needs fields 'K' and 'distortion'")
        dist = lens["distortion"]
        if isinstance(dist, dict):
            unknown = [k for k in dist if k not in DISTORTION_NAMES]
            if unknown:
                raise MocapValueError(f"{where}.distortion: unknown coefficient {unknown[0]!r}, expected "
                                      f"{', '.join(DISTORTION_NAMES)}")
            dist = [dist.get(n, 0.0) for n in DISTORTION_NAMES]
        try:
            return cls(np.array(lens["K"], dtype=float), np.array(dist, dtype=float))
        except MocapValueError as exc:
            raise MocapValueError(f"{where}: {exc}") from None
        except (TypeError, ValueError) as exc:
            raise MocapValueError(f"{where}: K and distortion must be numbers ({exc})") from None
