"""Direct linear transformation (DLT): 11-parameter camera model and its calibration.

The model (docs/equations.md §a.1) maps a point ``X = (X, Y, Z)`` in the calibration frame
to pixels ``(u, v)``::

    u = (L1 X + L2 Y + L3 Z + L4) / (L9 X + L10 Y + L11 Z + 1)
    v = (L5 X + L6 Y + L7 Z + L8) / (L9 X + L10 Y + L11 Z + 1)

i.e. a 3 x 4 projection matrix ``P`` with ``P[2, 3] = 1``. Pixel coordinates have
their origin at the upper-left corner, u to the right, v down.

Calibration (§a.2-a.3) solves for ``L1..L11`` from at least 6 non-coplanar control
points, by default with Hartley normalisation and the homogeneous SVD solution;
``method="lstsq"`` gives the plain unnormalised least squares of the 2n x 11 system
(what most DLT tools, e.g. vailá and DLTdv, compute). An optional nonlinear refinement
minimises the reprojection error with :func:`scipy.optimize.least_squares`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

#: Coplanarity test: smallest / largest singular value of the centred control points.
COPLANAR_TOL = 1e-6
#: Below this ratio the control points are "nearly coplanar": calibrated but warned.
NEAR_COPLANAR_WARN = 0.02
#: Warn when the world origin is closer to a camera than this share of the control
#: points' median depth (the L12 = 1 gauge degrades near the principal plane).
ORIGIN_DEPTH_WARN = 0.1
#: ... and, for ``method="lstsq"``, when its fit is worse than the normalised solution's by
#: more than this factor. The two minimise different algebraic errors, so they differ by a
#: per cent or so on sound geometry (vailá 8 cameras: lstsq at most 1.1 % worse); near the
#: principal plane lstsq is 16 % to 54 x worse (VGG Model House views 3, 2, 0, 1).
LSTSQ_EXCESS_WARN = 1.1
#: Warn when the normalised design matrix is worse conditioned than this
#: (largest over second-smallest singular value: the gap that pins the solution down).
CONDITION_WARN = 1e4


# --------------------------------------------------------------------------- model

def projection_from_dlt(dlt) -> np.ndarray:
    """3 x 4 projection matrices from DLT parameters.

    Parameters
    ----------
    dlt : array_like, shape (..., 11)
        ``L1..L11``.

    Returns
    -------
    P : ndarray, shape (..., 3, 4)
        With ``P[..., 2, 3] = 1``.
    """
    dlt = np.asarray(dlt, dtype=float)
    if dlt.shape[-1] != 11:
        raise MocapValueError(f"DLT parameters must have 11 values per camera, got {dlt.shape[-1]}")
    ones = np.ones(dlt.shape[:-1] + (1,))
    return np.concatenate([dlt, ones], axis=-1).reshape(dlt.shape[:-1] + (3, 4))


def dlt_from_projection(P) -> np.ndarray:
    """DLT parameters ``L1..L11`` from projection matrices, fixing the gauge ``P[2,3] = 1``.

    Parameters
    ----------
    P : array_like, shape (..., 3, 4)

    Returns
    -------
    dlt : ndarray, shape (..., 11)
    """
    P = np.asarray(P, dtype=float)
    p34 = P[..., 2, 3]
    if np.any(np.abs(p34) < 1e-12 * np.abs(P).max(axis=(-2, -1))):
        raise MocapValueError(
            "the world origin lies on a camera's principal plane (P[2,3] = 0): the 11-parameter "
            "DLT cannot represent this camera; move the calibration origin inside the volume"
        )
    P = P / p34[..., None, None]
    return P.reshape(P.shape[:-2] + (12,))[..., :11].copy()


def project(dlt, points) -> np.ndarray:
    """Project 3D points with one or several DLT cameras.

    Parameters
    ----------
    dlt : array_like, shape (11,) or (C, 11)
    points : array_like, shape (..., 3)
        Metres, calibration frame.

    Returns
    -------
    uv : ndarray, shape (..., 2) for one camera or (C, ..., 2) for C cameras
        Pixels; NaN where the point is NaN.
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(points, dtype=float)
    single = L.ndim == 1
    L = np.atleast_2d(L)
    expand = (slice(None),) + (None,) * (X.ndim - 1)
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    den = L[:, 8][expand] * x + L[:, 9][expand] * y + L[:, 10][expand] * z + 1.0
    u = (L[:, 0][expand] * x + L[:, 1][expand] * y + L[:, 2][expand] * z + L[:, 3][expand]) / den
    v = (L[:, 4][expand] * x + L[:, 5][expand] * y + L[:, 6][expand] * z + L[:, 7][expand]) / den
    uv = np.stack([u, v], axis=-1)
    return uv[0] if single else uv


def projective_denominator(dlt, points) -> np.ndarray:
    """``D(X) = L9 X + L10 Y + L11 Z + 1``, proportional to the depth of X (§a.1).

    Parameters
    ----------
    dlt : array_like, shape (11,)
    points : array_like, shape (..., 3)

    Returns
    -------
    D : ndarray, shape (...)
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(points, dtype=float)
    return X @ L[8:11] + 1.0


def flip_image_origin(dlt, image_height_px: float) -> np.ndarray:
    """Convert DLT parameters between upper-left and lower-left pixel origins.

    ``v' = H - v`` is again a DLT camera: ``L5..L8`` become ``H·L9 - L5, H·L10 - L6,
    H·L11 - L7, H - L8``. The map is its own inverse. Use it for DLTdv7/Argus files,
    whose v axis points up.

    Parameters
    ----------
    dlt : array_like, shape (..., 11)
    image_height_px : float
    """
    L = np.array(dlt, dtype=float, copy=True)
    H = float(image_height_px)
    L[..., 4:7] = H * L[..., 8:11] - L[..., 4:7]
    L[..., 7] = H - L[..., 7]
    return L


# --------------------------------------------------------------------- geometry

@dataclass(frozen=True)
class CameraGeometry:
    """A DLT camera decomposed as ``P ~ K R [I | -C]`` (OpenCV's decomposition).

    Attributes
    ----------
    center_m : ndarray, shape (3,)
        Optical centre in the calibration frame.
    K : ndarray, shape (3, 3)
        Intrinsics, ``K[2, 2] = 1`` (fx, skew, cx / fy, cy in pixels).
    R : ndarray, shape (3, 3)
        Rotation calibration frame -> camera frame (camera looks along +z).
    t_m : ndarray, shape (3,)
        ``-R C``.
    """

    center_m: np.ndarray
    K: np.ndarray
    R: np.ndarray
    t_m: np.ndarray

    @property
    def focal_px(self) -> tuple[float, float]:
        return float(self.K[0, 0]), float(self.K[1, 1])

    @property
    def principal_point_px(self) -> tuple[float, float]:
        return float(self.K[0, 2]), float(self.K[1, 2])

    @property
    def skew_px(self) -> float:
        return float(self.K[0, 1])

    def to_dict(self) -> dict:
        fx, fy = self.focal_px
        cx, cy = self.principal_point_px
        return {
            "center_m": self.center_m.tolist(),
            "focal_px": [fx, fy],
            "principal_point_px": [cx, cy],
            "skew_px": self.skew_px,
            "rotation": self.R.tolist(),
        }


def decompose_dlt(dlt) -> CameraGeometry:
    """Camera centre, intrinsics and rotation of a DLT camera (docs/equations.md §a.4).

    Uses :func:`cv2.decomposeProjectionMatrix`, with the overall sign of ``P`` chosen so
    that points in front of the camera have positive depth and ``K`` has a positive
    diagonal.

    Parameters
    ----------
    dlt : array_like, shape (11,)

    Returns
    -------
    CameraGeometry
    """
    import cv2

    P = projection_from_dlt(dlt)
    M = P[:, :3]
    center = -np.linalg.solve(M, P[:, 3])
    # P is defined up to sign; fix it so that det(M) > 0 (then R is a proper rotation
    # and depth = sign * D(X) is positive in front of the camera).
    if np.linalg.det(M) < 0:
        P = -P
    K, R, _Ch, *_ = cv2.decomposeProjectionMatrix(P)
    # OpenCV's RQ may leave negative diagonal entries in K; move the signs into R.
    S = np.diag(np.sign(np.diag(K)))
    K = K @ S
    R = S @ R
    if np.linalg.det(R) < 0:  # cannot happen after the det(M) fix, kept as a guard
        R = -R
    K = K / K[2, 2]
    return CameraGeometry(center_m=center, K=K, R=R, t_m=-R @ center)


def camera_center(dlt) -> np.ndarray:
    """Optical centre ``C = -M^-1 p4`` of each camera (§a.4).

    Parameters
    ----------
    dlt : array_like, shape (..., 11)

    Returns
    -------
    ndarray, shape (..., 3)
    """
    P = projection_from_dlt(dlt)
    return -np.linalg.solve(P[..., :, :3], P[..., :, 3:4])[..., 0]


# ------------------------------------------------------------------ calibration

def check_control_points(points, *, who: str = "control points") -> float:
    """Refuse control points a DLT cannot be calibrated from; warn when nearly coplanar.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    who : str
        Named in the messages (e.g. ``"camera 'cam2'"``).

    Returns
    -------
    planarity : float
        Smallest over largest singular value of the centred points (0 for coplanar).

    Raises
    ------
    MocapValueError
        Fewer than 6 points, or all points on one line or one plane.
    """
    X = np.asarray(points, dtype=float)
    n = len(X)
    if n < 6:
        raise MocapValueError(
            f"{who}: {n} control points, at least 6 non-coplanar points are needed for the 11 DLT parameters"
        )
    s = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < COPLANAR_TOL:
        raise MocapValueError(f"{who}: all {n} control points lie on one line; the DLT needs non-coplanar points")
    ratio = float(s[2] / s[0])
    if ratio < COPLANAR_TOL:
        raise MocapValueError(
            f"{who}: all {n} control points lie on one plane; the DLT needs points off that plane "
            "(only a homography is identifiable from a plane)"
        )
    if ratio < NEAR_COPLANAR_WARN:
        warnings.warn(
            f"{who}: control points are nearly coplanar (thickness ratio {ratio:.3g}); "
            "depth will be poorly determined",
            MocapWarning,
            stacklevel=2,
        )
    return ratio


def dlt_design_matrix(points, uv) -> np.ndarray:
    """The homogeneous DLT system of §a.3 step 3, for one or many sets of correspondences.

    Rows ``[X~, 0, -u X~]`` and ``[0, X~, -v X~]`` per point, ``X~ = (X, Y, Z, 1)``; the 3 x 4
    projection matrix (row-major) is the null vector of the system.

    Parameters
    ----------
    points : ndarray, shape (..., N, 3)
        Object points (usually Hartley-normalised); leading axes batch candidate sets.
    uv : ndarray, shape (N, 2) or (..., N, 2)
        Their image points, broadcast against ``points``.

    Returns
    -------
    ndarray, shape (..., 2N, 12)

    Examples
    --------
    >>> dlt_design_matrix(np.zeros((6, 3)), np.zeros((6, 2))).shape
    (12, 12)
    """
    X = np.asarray(points, dtype=float)
    uv = np.asarray(uv, dtype=float)
    n = X.shape[-2]
    Xh = np.concatenate([X, np.ones(X.shape[:-1] + (1,))], axis=-1)
    A = np.zeros(X.shape[:-2] + (2 * n, 12))
    A[..., 0::2, 0:4] = Xh
    A[..., 0::2, 8:12] = -uv[..., :1] * Xh
    A[..., 1::2, 4:8] = Xh
    A[..., 1::2, 8:12] = -uv[..., 1:2] * Xh
    return A


def hartley_normalisation(points, target: float | None = None) -> np.ndarray:
    """Similarity that centres points and scales their mean distance from the centre to ``target``.

    Hartley's normalisation conditions the DLT system (Hartley & Zisserman, §4.4.4).

    Parameters
    ----------
    points : array_like, shape (N, k)
        Image (k = 2, pixels) or object (k = 3, metres) points.
    target : float, optional
        Mean distance after scaling; default ``sqrt(k)``.

    Returns
    -------
    T : ndarray, shape (k + 1, k + 1)
        Homogeneous transform: ``x_n = T[:k, :k] @ x + T[:k, k]``. Identity scale when all
        points coincide.

    Examples
    --------
    >>> T = hartley_normalisation(np.array([[0.0, 0.0], [2.0, 0.0]]))
    >>> T @ [2.0, 0.0, 1.0]
    array([1.41421356, 0.        , 1.        ])
    """
    points = np.asarray(points, dtype=float)
    k = points.shape[1]
    if target is None:
        target = np.sqrt(k)
    c = points.mean(axis=0)
    d = np.linalg.norm(points - c, axis=1).mean()
    s = target / d if d > 0 else 1.0
    T = np.eye(k + 1)
    T[:k, :k] *= s
    T[:k, k] = -s * c
    return T


@dataclass(frozen=True)
class DLTSolution:
    """Result of calibrating one camera.

    Attributes
    ----------
    dlt : ndarray, shape (11,)
    residuals_px : ndarray, shape (N, 2)
        Reprojection residual (observed - projected) per control point.
    rms_px : float
        ``sqrt(mean(du² + dv²))``.
    condition_number : float
        Largest over second-smallest singular value of the (normalised) design matrix.
    method : str
    """

    dlt: np.ndarray
    residuals_px: np.ndarray
    rms_px: float
    condition_number: float
    method: str
    refined_from_rms_px: float | None = None
    extra: dict = field(default_factory=dict)


def solve_dlt(points, uv, *, method: str = "hartley", refine: bool = False, who: str = "camera") -> DLTSolution:
    """Calibrate one camera's 11 DLT parameters from control points.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Control points, metres, calibration frame, N >= 6 and not coplanar.
    uv : array_like, shape (N, 2)
        Their pixel coordinates in this camera.
    method : {"hartley", "lstsq"}
        ``"hartley"``: Hartley-normalised homogeneous solution (SVD), independent of
        the L12 = 1 gauge and of units (default). ``"lstsq"``: the plain 2n x 11 least
        squares of docs/equations.md §a.2 (reproduces vailá/DLTdv coefficients).
    refine : bool
        Then minimise the reprojection error over the 11 parameters
        (:func:`scipy.optimize.least_squares`, Levenberg-Marquardt).
    who : str
        Camera name for messages.

    Returns
    -------
    DLTSolution

    Examples
    --------
    >>> L = dlt_from_projection(np.array([[800.0, 0, 320, 100], [0, 800, 240, 50], [0, 0, 1, 2]]))
    >>> X = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1],
    ...               [1, 1, 1]]) * 0.2                          # a 20 cm cube, m
    >>> sol = solve_dlt(X, project(L, X))
    >>> bool(np.allclose(sol.dlt, L)), sol.rms_px < 1e-9         # exact pixels give the camera back
    (True, True)
    """
    X = np.asarray(points, dtype=float)
    x = np.asarray(uv, dtype=float)
    if X.shape != (len(X), 3) or x.shape != (len(X), 2):
        raise MocapValueError(f"{who}: expected points (N, 3) and pixels (N, 2), got {X.shape} and {x.shape}")
    check_control_points(X, who=who)

    # The Hartley-normalised system measures the geometry's conditioning whatever the
    # method (the raw system's condition number mostly reflects units).
    Tw = hartley_normalisation(X)
    Ti = hartley_normalisation(x)
    Xn = X @ Tw[:3, :3].T + Tw[:3, 3]
    xn = x @ Ti[:2, :2].T + Ti[:2, 2]
    _, s, Vt = np.linalg.svd(dlt_design_matrix(Xn, xn))
    cond = float(s[0] / s[-2]) if s[-2] > 0 else np.inf
    # The normalised homogeneous solution does not depend on the L12 = 1 gauge: it measures
    # the geometry (how near the world origin is to the principal plane) whatever the method.
    P = np.linalg.solve(Ti, Vt[-1].reshape(3, 4)) @ Tw
    if method == "hartley":
        L = dlt_from_projection(P)
    elif method == "lstsq":
        A = dlt_design_matrix(X, x)
        # L12 = 1: move the last column to the right-hand side.
        L, *_ = np.linalg.lstsq(A[:, :11], -A[:, 11], rcond=None)
    else:
        raise MocapValueError(f"unknown DLT method {method!r}; expected 'hartley' or 'lstsq'")

    res = x - project(L, X)
    rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    before = None
    if refine:
        before = rms
        L = refine_dlt(L, X, x)
        res = x - project(L, X)
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1))))
    _warn_geometry(L, X, cond, who=who)
    if method == "lstsq":
        _warn_gauge(P, X, x, rms, who=who)
    return DLTSolution(dlt=L, residuals_px=res, rms_px=rms, condition_number=cond, method=method,
                       refined_from_rms_px=before)


def refine_dlt(dlt, points, uv) -> np.ndarray:
    """Minimise the reprojection error over the 11 DLT parameters.

    Starts from the linear solution ``dlt``; the linear DLT minimises an algebraic
    error weighted by each point's projective depth, this minimises pixels.

    Parameters
    ----------
    dlt : array_like, shape (11,)
    points : array_like, shape (N, 3)
    uv : array_like, shape (N, 2)

    Returns
    -------
    ndarray, shape (11,)
    """
    from scipy.optimize import least_squares

    X = np.asarray(points, dtype=float)
    x = np.asarray(uv, dtype=float)
    L0 = np.asarray(dlt, dtype=float)
    # Scale parameters to comparable magnitudes for the solver.
    scale = np.where(np.abs(L0) > 0, np.abs(L0), 1.0)

    def fun(p):
        return (project(p * scale, X) - x).ravel()

    sol = least_squares(fun, L0 / scale, method="lm" if 2 * len(X) >= 11 else "trf", x_scale="jac")
    return sol.x * scale


def origin_depth_ratio(P, points) -> float:
    """Depth of the world origin over the control points' median depth, for a 3 x 4 ``P``.

    Gauge-free (any scale of ``P``): ``|P[2, 3]| / median |P[2] · (X, 1)|``. Near 0 the
    world origin is near the camera's principal plane, where fixing ``L12 = P[2, 3] = 1``
    is ill-posed (docs/equations.md §a.1).

    Parameters
    ----------
    P : array_like, shape (3, 4)
    points : array_like, shape (N, 3)
    """
    P = np.asarray(P, dtype=float)
    X = np.asarray(points, dtype=float)
    w = X @ P[2, :3] + P[2, 3]
    return float(abs(P[2, 3]) / np.median(np.abs(w)))


def _warn_gauge(P, X, x, rms_px, *, who):
    """The plain L12 = 1 least squares near the principal plane: warn, with what it cost.

    The normalised solution ``P`` (gauge-free) measures the geometry; its own fit is the
    reference: no warning when the least squares (refined or not) fits about as well.
    """
    ratio = origin_depth_ratio(P, X)
    if ratio >= ORIGIN_DEPTH_WARN:
        return
    Xh = np.concatenate([X, np.ones((len(X), 1))], axis=1)
    proj = Xh @ P.T
    rms_h = float(np.sqrt(np.mean(np.sum((x - proj[:, :2] / proj[:, 2:]) ** 2, axis=1))))
    if rms_px <= LSTSQ_EXCESS_WARN * rms_h + 1e-3:
        return                                      # it fits anyway (exact data, or --refine)
    warnings.warn(
        f"{who}: the world origin is near the camera's principal plane (its depth is {ratio:.2g} of "
        f"the control points' median depth): the L12 = 1 least squares (method 'lstsq') is poorly "
        f"conditioned there and fits {rms_px:.3g} px RMS where the normalised DLT (method 'hartley') "
        f"fits {rms_h:.3g} px: use --method hartley, or put the origin inside the observed volume",
        MocapWarning,
        stacklevel=3,
    )


def _warn_geometry(L, X, cond, *, who):
    D = projective_denominator(L, X)
    if np.any(D <= 0) and np.any(D > 0):
        warnings.warn(
            f"{who}: the projective denominator D(X) changes sign over the control points: the "
            "world origin and some points lie on opposite sides of the camera's principal plane; "
            "put the calibration origin inside the observed volume",
            MocapWarning,
            stacklevel=3,
        )
    # An origin near the principal plane (D(X) large) is not warned here: the normalised
    # solution is gauge-free and fits as well there (VGG Model House views 0-3: 0.39-0.66 px
    # at depth ratios 0.0005-0.08); only the plain L12 = 1 least squares fails (_warn_gauge).
    if cond > CONDITION_WARN:
        warnings.warn(
            f"{who}: ill-conditioned DLT system (condition number {cond:.3g}); the control points "
            "do not pin the camera down well (spread them through the volume)",
            MocapWarning,
            stacklevel=3,
        )
