"""The calibration's own contribution to 3D uncertainty (docs/uncertainty.md).

A camera's DLT parameters were fitted to a few control points with noisy pixels, so they
are wrong by some δL with covariance ``Σ_L = σ² (J_Lᵀ J_L)⁻¹`` (Gauss-Newton, J_L the
2n x 11 Jacobian of the control points' projections w.r.t. L). That error is the same for
every sample of every trial: it does not average out over time, and it moves nearby points
almost together (a smooth error field). It is carried as *sensitivities* ``∂X/∂ξ`` of each
point to whitened parameter errors ``ξ ~ N(0, I)`` (``δL_c = chol(Σ_L,c) ξ_c``), so
quantities built from several points (a shaft direction, an insertion depth against the
fitted trocar) get the correlation right: ``Cov = S Sᵀ`` with S their sensitivity.
"""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError


def inv3(A) -> np.ndarray:
    """Inverse of a stack of 3 x 3 matrices (..., 3, 3) by the adjugate: several times
    faster than ``np.linalg.inv`` on many small matrices. For the well-conditioned normal
    matrices here (condition below ~1e6) the rounding error stays far below 1e-9 relative.
    As ``np.linalg.inv``: a singular matrix raises ``numpy.linalg.LinAlgError``, a matrix
    holding NaN gives NaN.
    """
    a = np.asarray(A, dtype=float)
    c00 = a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1]
    c01 = a[..., 1, 2] * a[..., 2, 0] - a[..., 1, 0] * a[..., 2, 2]
    c02 = a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]
    out = np.empty_like(a)
    out[..., 0, 0], out[..., 1, 0], out[..., 2, 0] = c00, c01, c02
    out[..., 0, 1] = a[..., 0, 2] * a[..., 2, 1] - a[..., 0, 1] * a[..., 2, 2]
    out[..., 1, 1] = a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
    out[..., 2, 1] = a[..., 0, 1] * a[..., 2, 0] - a[..., 0, 0] * a[..., 2, 1]
    out[..., 0, 2] = a[..., 0, 1] * a[..., 1, 2] - a[..., 0, 2] * a[..., 1, 1]
    out[..., 1, 2] = a[..., 0, 2] * a[..., 1, 0] - a[..., 0, 0] * a[..., 1, 2]
    out[..., 2, 2] = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    det = a[..., 0, 0] * c00 + a[..., 0, 1] * c01 + a[..., 0, 2] * c02
    if np.any(det == 0):                 # as numpy.linalg.inv: a singular matrix is an error, not NaN
        raise np.linalg.LinAlgError("Singular matrix")
    with np.errstate(invalid="ignore", divide="ignore"):
        return out / det[..., None, None]


def _projection_jacobians(L, X):
    """(u, v) of X (N, 3) in one DLT camera L (11,), with ∂(u,v)/∂X (N, 2, 3) and ∂(u,v)/∂L (N, 2, 11)."""
    D = X @ L[8:11] + 1.0
    u = (X @ L[0:3] + L[3]) / D
    v = (X @ L[4:7] + L[7]) / D
    jx = np.empty((len(X), 2, 3))
    jx[:, 0] = (L[0:3][None] - u[:, None] * L[8:11][None]) / D[:, None]
    jx[:, 1] = (L[4:7][None] - v[:, None] * L[8:11][None]) / D[:, None]
    jl = np.zeros((len(X), 2, 11))
    jl[:, 0, 0:3] = X / D[:, None]
    jl[:, 0, 3] = 1.0 / D
    jl[:, 1, 4:7] = X / D[:, None]
    jl[:, 1, 7] = 1.0 / D
    jl[:, 0, 8:11] = -u[:, None] * X / D[:, None]
    jl[:, 1, 8:11] = -v[:, None] * X / D[:, None]
    return jx, jl


def dlt_parameter_covariance(dlt, object_points_m, *, pixel_sd_px) -> np.ndarray:
    """First-order covariance (11, 11) of one camera's DLT from its control points.

    Parameters
    ----------
    dlt : array_like, shape (11,)
    object_points_m : array_like, shape (n, 3)
        The control points this camera saw (n >= 6).
    pixel_sd_px : float
        Per-axis pixel noise of the digitised control points.
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(object_points_m, dtype=float)
    if L.shape != (11,) or X.ndim != 2 or X.shape[1] != 3 or len(X) < 6:
        raise MocapValueError(f"need 11 DLT parameters and >= 6 control points (n, 3), got {L.shape}, {X.shape}")
    _, jl = _projection_jacobians(L, X)
    J = jl.reshape(-1, 11)
    return float(pixel_sd_px) ** 2 * np.linalg.inv(J.T @ J)


def calibration_sensitivity(dlt, parameter_covariances, points_m, used) -> np.ndarray:
    """Sensitivity ``∂X/∂ξ`` of triangulated points to the whitened calibration errors.

    Triangulation minimises ``Σ_c |uv_c - π_c(X; L_c)|²`` (every camera alike, as
    :func:`~mocap.camera.triangulate.triangulate_dlt`); at its minimum a change δL moves X
    by ``δX = -A⁻¹ Σ_c J_X,cᵀ J_L,c δL_c`` (implicit function theorem,
    ``A = Σ_c J_X,cᵀ J_X,c``).

    Parameters
    ----------
    dlt : array_like, shape (C, 11)
    parameter_covariances : array_like, shape (C, 11, 11)
        :func:`dlt_parameter_covariance` of each camera.
    points_m : array_like, shape (N, 3)
    used : array_like of bool, shape (C, N)
        Cameras each point was triangulated from.

    Returns
    -------
    ndarray, shape (N, 3, 11 C)
        NaN where a point is missing or seen by fewer than two cameras.
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(points_m, dtype=float)
    C, N = L.shape[0], X.shape[0]
    chol = np.linalg.cholesky(np.asarray(parameter_covariances, dtype=float))       # (C, 11, 11)
    w = (np.asarray(used, dtype=bool) & np.isfinite(X).all(axis=1)[None]).astype(float)   # (C, N)
    Xz = np.nan_to_num(X)
    A = np.zeros((N, 3, 3))
    B = np.empty((C, N, 3, 11))
    for c in range(C):                                   # one pass per camera, all points at once
        jx, jl = _projection_jacobians(L[c], Xz)
        jxt = np.swapaxes(jx, 1, 2)
        A += w[c][:, None, None] * (jxt @ jx)
        B[c] = w[c][:, None, None] * (jxt @ (jl @ chol[c]))
    ok = (np.asarray(used, dtype=bool).sum(axis=0) >= 2) & np.isfinite(X).all(axis=1)
    A[~ok] = np.eye(3)
    S = -(inv3(A) @ np.concatenate(list(B), axis=2))                          # (N, 3, 11C)
    S[~ok] = np.nan
    return S


def calibration_covariance(dlt, parameter_covariances, points_m, used) -> np.ndarray:
    """Covariance (N, 3, 3) of the calibration's error at each point, without the sensitivities.

    ``A⁻¹ (Σ_c J_X,cᵀ (J_L,c Σ_L,c J_L,cᵀ) J_X,c) A⁻¹``: the same as ``S Sᵀ`` from
    :func:`calibration_sensitivity` (cameras' parameter errors independent), through 2 x 2
    projected covariances per camera instead of 3 x 11C sensitivities (cheaper for every
    sample of a trial; use the sensitivities where correlations between points matter).
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(points_m, dtype=float)
    pcov = np.asarray(parameter_covariances, dtype=float)
    C, N = L.shape[0], X.shape[0]
    w = (np.asarray(used, dtype=bool) & np.isfinite(X).all(axis=1)[None]).astype(float)
    Xz = np.nan_to_num(X)
    A = np.zeros((N, 3, 3))
    meat = np.zeros((N, 3, 3))
    for c in range(C):
        jx, jl = _projection_jacobians(L[c], Xz)
        proj = jl @ pcov[c] @ np.swapaxes(jl, 1, 2)                        # (N, 2, 2) pixels²
        A += w[c][:, None, None] * (np.swapaxes(jx, 1, 2) @ jx)
        meat += w[c][:, None, None] * (np.swapaxes(jx, 1, 2) @ (proj @ jx))
    ok = (np.asarray(used, dtype=bool).sum(axis=0) >= 2) & np.isfinite(X).all(axis=1)
    A[~ok] = np.eye(3)
    Ainv = inv3(A)
    out = Ainv @ meat @ Ainv
    out[~ok] = np.nan
    return out


#: Frames between exact evaluations of the calibration's error field (0.1 s at 100 Hz); see
#: :func:`decimated_field`.
CALIBRATION_STEP_FRAMES = 10


def decimated_field(fn, points_m, used, *, step: int | None = None):
    """Evaluate a smooth per-point field on every ``step``-th frame and interpolate in time.

    The calibration's error at a point depends only on where the point is and which
    cameras saw it; it varies over the measurement volume (metres), while a marker moves
    millimetres per frame. So, per marker, ``fn`` is evaluated exactly at knots (every
    ``step``-th frame, and the first and last frame of each run of frames seen by the same
    cameras) and linearly interpolated in time between the two knots around each sample,
    which are always in the same run. On the 10-minute synthetic trial (raw triangulated
    points, 0.5 px noise) the interpolated SDs are within 0.7 % of the full computation at
    step 10; the test bounds it by 1 %.

    Parameters
    ----------
    fn : callable
        ``fn(points (N, 3), used (C, N)) -> (N, ...)``, NaN where undefined.
    points_m : array_like, shape (T, M, 3)
    used : array_like of bool, shape (C, T, M)
    step : int, optional
        Frames between knots (1 = every sample exactly); default :data:`CALIBRATION_STEP_FRAMES`.

    Returns
    -------
    values : ndarray, shape (E + 1, ...)
        ``fn`` at the E knots, then a row of NaN.
    i0, i1 : ndarray of int, shape (T·M,)
        Rows of ``values`` each sample (flat in (t, m) order) interpolates between.
    w1 : ndarray, shape (T·M,)
        Weight of row ``i1`` (``1 - w1`` of ``i0``).
    """
    X = np.asarray(points_m, dtype=float)
    U = np.asarray(used, dtype=bool)
    T, M = X.shape[:2]
    step = max(int(CALIBRATION_STEP_FRAMES if step is None else step), 1)
    finite = np.isfinite(X).all(axis=-1)
    code = np.where(finite, np.tensordot(1 << np.arange(U.shape[0]), U, axes=1), -1)   # (T, M) camera set
    t = np.arange(T)[:, None]
    start, end = np.ones((T, M), bool), np.ones((T, M), bool)
    start[1:] = code[1:] != code[:-1]
    end[:-1] = start[1:]
    knot = finite & ((t % step == 0) | start | end)
    rows = np.flatnonzero(knot.ravel())
    values = fn(X.reshape(T * M, 3)[rows], U.reshape(U.shape[0], T * M)[:, rows])
    values = np.concatenate([values, np.full((1,) + values.shape[1:], np.nan)])
    row_of = np.full((T, M), len(values) - 1)
    row_of.ravel()[rows] = np.arange(len(rows))
    left = np.maximum.accumulate(np.where(knot, t, 0), axis=0)                # runs start and end on knots
    right = np.minimum.accumulate(np.where(knot, t, T - 1)[::-1], axis=0)[::-1]
    m = np.arange(M)[None, :]
    i0 = np.where(finite, row_of[left, m], len(values) - 1).ravel()
    i1 = np.where(finite, row_of[right, m], len(values) - 1).ravel()
    w1 = np.where(finite & (right > left), (t - left) / np.maximum(right - left, 1), 0.0).ravel()
    return values, i0, i1, w1


def expand_field(values, i0, i1, w1, rows=slice(None)) -> np.ndarray:
    """The samples ``rows`` of a :func:`decimated_field`: ``(1 - w1) values[i0] + w1 values[i1]``."""
    a, b, w = i0[rows], i1[rows], w1[rows]
    w = w.reshape(w.shape + (1,) * (values.ndim - 1))
    out = values[a] * (1.0 - w)
    out += values[b] * w
    return out
