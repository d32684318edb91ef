"""Model-based reconstruction of occluded tool markers (docs/equations.md §g.5).

The tool is a rigid shaft with its markers at known distances along it, pivoting about a
trocar. Its pose in one frame is a line: a point ``X₁`` (the first marker) and a unit
direction ``u``; marker k sits at ``X_k = X₁ + d_k u``. Where triangulation failed for some
of the markers of a frame but the cameras still saw at least two 2D points of the tool,
the pose is the least-squares fit of the reprojection error of every 2D observation of the
frame, with the trocar as a soft constraint: the line's miss distance from the trocar
(2 components across the line) is a pseudo-observation of zero with the covariance of
the trocar estimate plus the scatter of the miss distance over the fully measured frames,
so that a trocar that moves with the tissue is not forced on the line.

Everything is batched over frames: one Levenberg-Marquardt iteration is a few array
operations on ``(F, C, K)`` arrays, whatever the number of frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.types import short_repr

#: A reconstruction is implausible when one of its 2D observations is further than this
#: many pixel SDs from the fitted pose's projection (|r| / σ, 2D norm).
MAX_RESIDUAL_SD = 5.0
#: ... or when the fitted line misses the trocar by more than this many SDs of the prior.
MAX_TROCAR_SD = 5.0
#: ... or when a placed marker's first-order SD exceeds this (m, largest axis): the pose is
#: then so weakly determined (a shaft along the ray of the only camera seeing it) that it is
#: far from linear in the noise and the first-order SD understates the error several times.
MAX_MARKER_SD_M = 0.01


@dataclass(frozen=True, eq=False, repr=False)
class ToolPoses:
    """Tool poses fitted to the 2D observations of partly seen frames.

    Attributes
    ----------
    point_m : ndarray, shape (F, 3)
        ``X₁``, the first marker's position on the fitted line (m).
    direction : ndarray, shape (F, 3)
        Unit direction of the shaft, first marker -> last.
    markers_m : ndarray, shape (F, K, 3)
        Every marker placed on the fitted line (``X₁ + d_k u``).
    covariance_m2 : ndarray, shape (F, K, 3, 3)
        First-order covariance of ``markers_m`` from the pixel noise and the trocar prior.
    pixel_cross_m2 : ndarray, shape (F, K, K, 3, 3)
        The pixel noise's part of the covariance between the frame's markers,
        ``G_k H⁻¹ JᵀWJ H⁻¹ G_lᵀ``: the markers of one fitted pose move together, which the
        joints (functions of several markers) need.
    trocar_sensitivity : ndarray, shape (F, K, 3, 2)
        ``∂X_k/∂ε``: the markers' response to the trocar prior's whitened error ε (2 per
        frame: the trocar estimate's error and the true line's miss). ``S Sᵀ`` is the
        prior's part of ``covariance_m2`` (the rest is the pixel noise's); unlike the pixel
        noise, that part does not change from one frame to the next (a fixed trocar's
        estimate, a trocar moving slowly with the tissue), so a low-pass does not reduce it.
    residual_px : ndarray, shape (F,)
        RMS reprojection error of the frame's observations at the solution (px).
    max_residual_sd : ndarray, shape (F,)
        Largest ``|r| / σ`` of an observation (2D norm).
    trocar_sd : ndarray, shape (F,)
        Mahalanobis length of the line's miss of the trocar under its prior.
    miss_m : ndarray, shape (F,)
        Distance from the trocar to the fitted line (m).
    n_observations : ndarray of int, shape (F,)
        2D observations used.
    calibration_covariance_m2 : ndarray, shape (F, K, 3, 3), optional
        Covariance of ``markers_m`` from the cameras' DLT parameter errors (when given).
    calibration_sensitivity : ndarray, shape (F, K, 3, 11 C), optional
        ``∂X_k/∂ξ``: the markers' response to the whitened DLT errors ``δL_c = chol(Σ_Lc) ξ_c``
        (the basis of :func:`mocap.camera.uncertainty.calibration_sensitivity`), so that
        ``calibration_covariance_m2 = S Sᵀ`` and the joints can carry the error with its
        correlation between markers.
    converged : ndarray of bool, shape (F,)
        The last step changed the cost by less than 1e-9 relative and the normal matrix is
        well conditioned.
    """

    __repr__ = short_repr

    point_m: np.ndarray
    direction: np.ndarray
    markers_m: np.ndarray
    covariance_m2: np.ndarray
    residual_px: np.ndarray
    max_residual_sd: np.ndarray
    trocar_sd: np.ndarray
    miss_m: np.ndarray
    n_observations: np.ndarray
    converged: np.ndarray
    trocar_sensitivity: np.ndarray | None = None
    pixel_cross_m2: np.ndarray | None = None
    calibration_covariance_m2: np.ndarray | None = None
    calibration_sensitivity: np.ndarray | None = None

    def plausible(self, *, max_residual_sd: float = MAX_RESIDUAL_SD, max_trocar_sd: float = MAX_TROCAR_SD,
                  max_marker_sd_m: float = MAX_MARKER_SD_M):
        """(F,) bool: converged, every observation and the trocar miss within their limits,
        every marker's first-order SD (largest axis) at most ``max_marker_sd_m``."""
        finite = np.isfinite(self.covariance_m2).all(axis=(1, 2, 3))
        var = np.linalg.eigvalsh(np.where(finite[:, None, None, None], self.covariance_m2, 0.0))[..., -1]
        return (self.converged & (self.max_residual_sd <= max_residual_sd) & (self.trocar_sd <= max_trocar_sd)
                & finite & (var.max(axis=1) <= max_marker_sd_m**2))


def _basis(u):
    """Two unit vectors (F, 3) across each direction u (F, 3), right-handed with u."""
    a = np.where(np.abs(u[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(u, e1)


def tool_offsets(markers_m) -> np.ndarray:
    """Distances (K,) of the markers along the shaft from the first, from fully seen frames.

    The median over frames of each marker's projection on the frame's line (first -> last
    marker); 0 for the first marker.

    Parameters
    ----------
    markers_m : array_like, shape (T, K, 3)
        NaN where not measured; frames with every marker are used.
    """
    X = np.asarray(markers_m, dtype=float)
    full = np.isfinite(X).all(axis=(1, 2))
    if full.sum() < 1:
        raise MocapValueError("the tool's marker distances need a frame where every tool marker is measured")
    X = X[full]
    u = X[:, -1] - X[:, 0]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    d = np.einsum("tki,ti->tk", X - X[:, :1], u)
    return np.median(d, axis=0)


def _residuals(L, uv, w, X1, u, off, C, S_inv):
    """Weighted residuals and Jacobians of every frame.

    Returns r (F, C, K, 2), J (F, C, K, 2, 5), the prior's r_p (F, 2), J_p (F, 2, 5) (both
    already whitened), and the cost (F,).
    """
    X = X1[:, None, :] + off[None, :, None] * u[:, None, :]                       # (F, K, 3)
    A = L[:, [0, 1, 2, 4, 5, 6]].reshape(-1, 2, 3)                                # (C, 2, 3)
    b = L[:, [3, 7]]                                                              # (C, 2)
    den = np.einsum("cj,fkj->fck", L[:, 8:11], X) + 1.0                           # (F, C, K)
    num = np.einsum("cij,fkj->fcki", A, X) + b[None, :, None, :]                  # (F, C, K, 2)
    proj = num / den[..., None]
    r = np.where(w[..., None] > 0, (uv - proj), 0.0) * w[..., None]              # (F, C, K, 2)
    dproj = (A[None, :, None] - proj[..., None] * L[None, :, None, None, 8:11]) / den[..., None, None]
    e1, e2 = _basis(u)
    G = np.zeros(X.shape[:2] + (3, 5))                                            # dX_k / dp (F, K, 3, 5)
    G[..., :3] = np.eye(3)
    G[..., 3] = off[None, :, None] * e1[:, None, :]
    G[..., 4] = off[None, :, None] * e2[:, None, :]
    J = np.einsum("fckij,fkjp->fckip", dproj, G) * w[..., None, None]
    wv = C[None, :] - X1                                                          # (F, 3)
    lam = np.einsum("fi,fi->f", wv, u)
    m = np.stack([np.einsum("fi,fi->f", wv, e1), np.einsum("fi,fi->f", wv, e2)], axis=1)  # miss (F, 2)
    Jp = np.zeros((len(u), 2, 5))
    Jp[:, 0, :3], Jp[:, 1, :3] = -e1, -e2
    Jp[:, 0, 3] = Jp[:, 1, 4] = -lam
    # whiten the prior with S⁻¹ in the (e1, e2) basis
    Sw = S_inv(e1, e2)                                                            # (F, 2, 2)
    Wc = np.linalg.cholesky(Sw)                                                   # Sw = Wc Wcᵀ
    rp = np.einsum("fji,fj->fi", Wc, -m)                                          # Wcᵀ (0 - m)
    Jpw = np.einsum("fji,fjp->fip", Wc, Jp)
    cost = np.einsum("fcki,fcki->f", r, r) + np.einsum("fi,fi->f", rp, rp)
    return r, J, rp, Jpw, cost, m, G, proj


def fit_tool_poses(dlt, uv_px, pixel_sd_px, offsets_m, trocar_m, *, trocar_cov_m2=None, miss_sd_m=0.0,
                   point_init_m, direction_init, n_iter: int = 30, dlt_covariances=None) -> ToolPoses:
    """Fit the tool's line pose of F frames to their 2D observations and the trocar.

    Minimises, per frame, ``Σ_(c,k seen) |uv_ck - π_c(X₁ + d_k u)|² / σ_c² + mᵀ S⁻¹ m`` over
    ``X₁`` (3) and ``u`` (2 angles), with ``m`` the line's miss of the trocar across the line
    and ``S = σ_miss² I + Bᵀ Σ_C B`` (``B`` the basis across the line), by batched
    Levenberg-Marquardt (equations.md §g.5).

    Parameters
    ----------
    dlt : array_like, shape (C, 11)
        The cameras' ideal-pinhole DLT parameters.
    uv_px : array_like, shape (C, F, K, 2)
        Observations in those ideal pixels; NaN where not seen (or not to be used).
    pixel_sd_px : array_like, shape (C,)
        Per-axis pixel noise SD of each camera.
    offsets_m : array_like, shape (K,)
        Marker distances along the shaft from the first marker (m), increasing.
    trocar_m : array_like, shape (3,)
    trocar_cov_m2 : array_like, shape (3, 3), optional
        Covariance of the trocar estimate.
    miss_sd_m : float
        Per-axis SD of the true line's miss of the trocar (tissue motion, shaft bending).
    point_init_m, direction_init : array_like, shape (F, 3)
        Starting pose.
    n_iter : int
        Iterations.
    dlt_covariances : array_like, shape (C, 11, 11), optional
        Covariances of the DLT parameters: their error is carried to the markers too
        (``calibration_covariance_m2``; one error for the whole trial, independent between
        cameras), through the fit's sensitivity ``δp = -H⁻¹ Jᵀ W (∂π/∂L) δL``.

    Returns
    -------
    ToolPoses
    """
    L = np.asarray(dlt, dtype=float)
    uv = np.moveaxis(np.asarray(uv_px, dtype=float), 0, 1)                        # (F, C, K, 2)
    sd = np.asarray(pixel_sd_px, dtype=float)
    off = np.asarray(offsets_m, dtype=float)
    C = np.asarray(trocar_m, dtype=float)
    SigC = np.zeros((3, 3)) if trocar_cov_m2 is None else np.asarray(trocar_cov_m2, dtype=float)
    seen = np.isfinite(uv).all(axis=-1)
    w = np.where(seen, 1.0 / sd[None, :, None], 0.0)
    uv = np.where(seen[..., None], uv, 0.0)
    X1 = np.array(point_init_m, dtype=float)
    u = np.array(direction_init, dtype=float)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    F = len(u)
    var0 = max(float(miss_sd_m) ** 2, 1e-12)

    def S_inv(e1, e2):
        B = np.stack([e1, e2], axis=2)                                            # (F, 3, 2)
        S = var0 * np.eye(2) + np.einsum("fia,ij,fjb->fab", B, SigC, B)
        return np.linalg.inv(S)

    mu = np.full(F, 1e-3)
    r, J, rp, Jp, cost, m, G, proj = _residuals(L, uv, w, X1, u, off, C, S_inv)
    converged = np.zeros(F, bool)
    for _ in range(int(n_iter)):
        H = np.einsum("fckip,fckiq->fpq", J, J) + np.einsum("fip,fiq->fpq", Jp, Jp)
        g = np.einsum("fckip,fcki->fp", J, r) + np.einsum("fip,fi->fp", Jp, rp)
        Hd = H + mu[:, None, None] * (np.diagonal(H, axis1=1, axis2=2)[:, :, None] * np.eye(5) + 1e-12 * np.eye(5))
        try:
            step = np.linalg.solve(Hd, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            step = np.stack([np.linalg.lstsq(h, v, rcond=None)[0] for h, v in zip(Hd, g)])
        e1, e2 = _basis(u)
        X1n = X1 + step[:, :3]
        un = u + step[:, 3:4] * e1 + step[:, 4:5] * e2
        un /= np.linalg.norm(un, axis=1, keepdims=True)
        rn, Jn, rpn, Jpn, costn, mn, Gn, projn = _residuals(L, uv, w, X1n, un, off, C, S_inv)
        better = costn <= cost
        tiny = (np.linalg.norm(step[:, :3], axis=1) < 1e-10) & (np.linalg.norm(step[:, 3:], axis=1) < 1e-9)
        small = (better & (cost - costn <= 1e-10 * np.maximum(cost, 1e-30) + 1e-14)) | tiny
        converged |= small
        mu = np.where(better, np.maximum(mu / 3.0, 1e-9), np.minimum(mu * 4.0, 1e9))
        sel = better
        X1 = np.where(sel[:, None], X1n, X1)
        u = np.where(sel[:, None], un, u)
        r = np.where(sel[:, None, None, None], rn, r)
        J = np.where(sel[:, None, None, None, None], Jn, J)
        rp = np.where(sel[:, None], rpn, rp)
        Jp = np.where(sel[:, None, None], Jpn, Jp)
        m = np.where(sel[:, None], mn, m)
        G = np.where(sel[:, None, None, None], Gn, G)
        proj = np.where(sel[:, None, None, None], projn, proj)
        cost = np.where(sel, costn, cost)
        if converged.all():
            break
    H = np.einsum("fckip,fckiq->fpq", J, J) + np.einsum("fip,fiq->fpq", Jp, Jp)
    cond = np.linalg.cond(H)
    ok = np.isfinite(cond) & (cond < 1e12)
    Hs = np.where(ok[:, None, None], H, np.eye(5))
    P = np.linalg.inv(Hs)
    P = np.where(ok[:, None, None], P, np.nan)
    cov = np.einsum("fkip,fpq,fkjq->fkij", G, P, G)
    # δp = -P (Jᵀ r + J_pᵀ r_p): the prior's whitened residual r_p moves the markers by G P J_pᵀ
    trocar_sens = np.einsum("fkip,fpq,fjq->fkij", G, P, Jp)                       # (F, K, 3, 2)
    Pp = P - np.einsum("fpa,fqa->fpq", P @ np.swapaxes(Jp, 1, 2), P @ np.swapaxes(Jp, 1, 2))  # P JᵀWJ P
    cross = np.einsum("fkip,fpq,fljq->fklij", G, Pp, G)                           # (F, K, K, 3, 3)
    n_obs = seen.sum(axis=(1, 2))
    resid2 = np.where(seen, np.sum((uv - proj) ** 2, axis=-1), 0.0)
    rms = np.sqrt(resid2.sum(axis=(1, 2)) / np.maximum(n_obs, 1))
    norm_sd = np.sqrt(np.where(seen, resid2 / sd[None, :, None] ** 2, 0.0)).max(axis=(1, 2))
    X = X1[:, None, :] + off[None, :, None] * u[:, None, :]
    cal = sens = None
    if dlt_covariances is not None:
        sens = _calibration_sensitivity(L, np.asarray(dlt_covariances, dtype=float), X, proj, w, J, P, G)
        cal = np.einsum("fkip,fkjp->fkij", sens, sens)
    return ToolPoses(point_m=X1, direction=u, markers_m=X, covariance_m2=cov, trocar_sensitivity=trocar_sens,
                     pixel_cross_m2=cross,
                     residual_px=rms,
                     max_residual_sd=norm_sd, trocar_sd=np.sqrt(np.einsum("fi,fi->f", rp, rp)),
                     miss_m=np.linalg.norm(m, axis=1), n_observations=n_obs, converged=converged & ok,
                     calibration_covariance_m2=cal, calibration_sensitivity=sens)


def _calibration_sensitivity(L, SL, X, proj, w, J, P, G):
    """(F, K, 3, 11 C) sensitivity of the markers to the whitened DLT errors (SL: (C, 11, 11))."""
    F, K = X.shape[:2]
    Cn = L.shape[0]
    den = np.einsum("cj,fkj->fck", L[:, 8:11], X) + 1.0                           # (F, C, K)
    B = np.zeros((F, Cn, K, 2, 11))
    Xw = X[:, None, :, :] / den[..., None]                                        # (F, C, K, 3)
    B[..., 0, 0:3] = Xw
    B[..., 0, 3] = 1.0 / den
    B[..., 1, 4:7] = Xw
    B[..., 1, 7] = 1.0 / den
    B[..., 0, 8:11] = -proj[..., 0:1] * Xw
    B[..., 1, 8:11] = -proj[..., 1:2] * Xw
    B *= w[..., None, None]
    A = -np.einsum("fpq,fckiq,fckil->fcpl", P, J, B)                              # δp = Σ_c A_c δL_c
    # whitened: δL_c = chol(Σ_Lc) ξ_c, the basis the joints' calibration term uses
    Aw = np.einsum("fcpl,clm->fpcm", A, np.linalg.cholesky(SL)).reshape(F, 5, Cn * 11)
    return np.einsum("fkip,fpn->fkin", G, Aw)


@dataclass(frozen=True, eq=False, repr=False)
class Reconstruction:
    """What :func:`reconstruct_tool_markers` placed.

    Attributes
    ----------
    points_m : ndarray, shape (T, K, 3)
        Reconstructed positions where ``placed``, NaN elsewhere.
    covariance_m2 : ndarray, shape (T, K, 3, 3)
        Their covariance (NaN elsewhere).
    placed : ndarray of bool, shape (T, K)
        Samples reconstructed (not measured, frame's pose plausible).
    attempted : ndarray of bool, shape (T,)
        Frames fitted: not fully measured, at least two 2D observations of the tool.
    dropped : ndarray of bool, shape (T,)
        Attempted frames whose pose was implausible (residual or trocar distance).
    residual_px, trocar_sd, miss_m : ndarray, shape (T,)
        Per attempted frame (NaN elsewhere): RMS reprojection error, trocar miss in prior
        SDs and in metres.
    n_observations : ndarray of int, shape (T,)
        2D observations used per attempted frame (0 elsewhere).
    calibration_covariance_m2 : ndarray, shape (T, K, 3, 3), optional
        The calibration's part of the placed samples' covariance (with ``dlt_covariances``).
    calibration_sensitivity : ndarray of float32, shape (N, 3, 11 C), optional
        Their ``∂X/∂ξ`` (:class:`ToolPoses`), one row per placed sample in the order of
        ``np.nonzero(placed)`` (with ``dlt_covariances``).
    trocar_sensitivity : ndarray, shape (N, 3, 2), optional
        Their ``∂X/∂ε`` (:class:`ToolPoses`), in the same order (None when nothing was placed).
    pixel_cross_m2 : ndarray, shape (T, K, K, 3, 3), optional
        :class:`ToolPoses` ``pixel_cross_m2`` of the frames with a placed sample (zero
        elsewhere); a measured marker of such a frame stands for its fitted place.
    """

    __repr__ = short_repr

    points_m: np.ndarray
    covariance_m2: np.ndarray
    placed: np.ndarray
    attempted: np.ndarray
    dropped: np.ndarray
    residual_px: np.ndarray
    trocar_sd: np.ndarray
    miss_m: np.ndarray
    n_observations: np.ndarray
    calibration_covariance_m2: np.ndarray | None = None
    calibration_sensitivity: np.ndarray | None = None
    trocar_sensitivity: np.ndarray | None = None
    pixel_cross_m2: np.ndarray | None = None


def _interpolate_poses(known, X1, u, frames):
    """Starting poses at ``frames`` by linear interpolation in time of the known ones."""
    t = np.flatnonzero(known)
    Xi = np.stack([np.interp(frames, t, X1[t, i]) for i in range(3)], axis=1)
    ui = np.stack([np.interp(frames, t, u[t, i]) for i in range(3)], axis=1)
    n = np.linalg.norm(ui, axis=1, keepdims=True)
    ui = np.where(n > 1e-6, ui / np.maximum(n, 1e-12), u[t[np.clip(np.searchsorted(t, frames), 0, len(t) - 1)]])
    return Xi, ui


def reconstruct_tool_markers(dlt, uv_px, points_m, pixel_sd_px, offsets_m, trocar_m, *, trocar_cov_m2=None,
                             miss_sd_m=0.0, max_residual_sd: float = MAX_RESIDUAL_SD,
                             max_trocar_sd: float = MAX_TROCAR_SD, n_passes: int = 3,
                             dlt_covariances=None) -> Reconstruction:
    """Place the tool markers that triangulation missed, from the frame's 2D points and the trocar.

    Frames that are not fully measured but have at least two 2D observations of the tool's
    markers are fitted (:func:`fit_tool_poses`); the markers the frame lacks are put on the
    fitted line. The fit starts from the poses of the measured frames interpolated in time;
    frames whose fit is implausible are tried again, up to ``n_passes`` times, from the
    poses of the frames accepted so far (a long occlusion is taken in from its ends).

    Parameters
    ----------
    dlt : array_like, shape (C, 11)
    uv_px : array_like, shape (C, T, K, 2)
        Ideal-pinhole pixels of the tool markers to fit to (NaN: not seen, or not used).
    points_m : array_like, shape (T, K, 3)
        Triangulated markers (NaN where not measured).
    pixel_sd_px : array_like, shape (C,)
    offsets_m : array_like, shape (K,)
    trocar_m, trocar_cov_m2, miss_sd_m
        As in :func:`fit_tool_poses`.
    max_residual_sd, max_trocar_sd : float
        Plausibility limits (:meth:`ToolPoses.plausible`).
    dlt_covariances : array_like, shape (C, 11, 11), optional
        As in :func:`fit_tool_poses`: the reconstruction then has ``calibration_covariance_m2``.

    Returns
    -------
    Reconstruction
    """
    uv = np.asarray(uv_px, dtype=float)
    X = np.asarray(points_m, dtype=float)
    T, K = X.shape[:2]
    off = np.asarray(offsets_m, dtype=float)
    C = np.asarray(trocar_m, dtype=float)
    measured = np.isfinite(X).all(axis=-1)                                        # (T, K)
    full = measured.all(axis=1)
    n_obs = np.isfinite(uv).all(axis=-1).sum(axis=(0, 2))                         # (T,)
    attempted = ~full & (n_obs >= 2)
    out_X = np.full((T, K, 3), np.nan)
    out_cov = np.full((T, K, 3, 3), np.nan)
    out_cal = np.full((T, K, 3, 3), np.nan)
    res = np.full(T, np.nan)
    tsd = np.full(T, np.nan)
    miss = np.full(T, np.nan)
    nob = np.zeros(T, dtype=int)
    ok_frames = np.zeros(T, bool)
    slot = np.cumsum(attempted) - 1                                               # row of each attempted frame
    sens = None
    tsens = np.full((int(attempted.sum()), K, 3, 2), np.nan)
    cross = np.zeros((T, K, K, 3, 3))
    if not attempted.any() or not full.any():      # nothing to do, or no measured pose to start from
        return Reconstruction(out_X, out_cov, np.zeros((T, K), bool), attempted, attempted.copy(), res, tsd, miss,
                              nob)
    # poses of the measured frames
    X1 = np.full((T, 3), np.nan)
    u = np.full((T, 3), np.nan)
    d = X[full, -1] - X[full, 0]
    u[full] = d / np.linalg.norm(d, axis=1, keepdims=True)
    X1[full] = X[full, 0]
    known = full.copy()
    todo = attempted.copy()
    # which way the trocar lies from the first marker along u (first -> last marker): with one
    # marker seen the cost cannot tell u from -u, so the start must take it from the measured frames
    side = 1.0 if np.median(np.einsum("fi,fi->f", C[None] - X1[full], u[full])) >= 0 else -1.0
    for _ in range(max(int(n_passes), 1)):
        f = np.flatnonzero(todo)
        if not f.size:
            break
        Xi, ui = _interpolate_poses(known, X1, u, f)
        # one measured marker: the line from it through the trocar, on the measured frames' side
        one = measured[f]
        k_first = np.argmax(one, axis=1)
        has = one.any(axis=1)
        if has.any():
            Xk = X[f, k_first]
            towards = side * (C[None, :] - Xk)
            towards /= np.linalg.norm(towards, axis=1, keepdims=True)
            ui = np.where(has[:, None], towards, ui)
            Xi = np.where(has[:, None], Xk - off[k_first][:, None] * ui, Xi)
        poses = fit_tool_poses(dlt, uv[:, f], pixel_sd_px, off, C, trocar_cov_m2=trocar_cov_m2,
                               miss_sd_m=miss_sd_m, point_init_m=Xi, direction_init=ui, dlt_covariances=dlt_covariances)
        good = poses.plausible(max_residual_sd=max_residual_sd, max_trocar_sd=max_trocar_sd)
        g = f[good]
        X1[g], u[g] = poses.point_m[good], poses.direction[good]
        known[g] = True
        ok_frames[g] = True
        # the figures of the last try of each frame
        out_X[f], out_cov[f] = poses.markers_m, poses.covariance_m2
        tsens[slot[f]] = poses.trocar_sensitivity
        cross[f] = poses.pixel_cross_m2
        if poses.calibration_covariance_m2 is not None:
            out_cal[f] = poses.calibration_covariance_m2
            if sens is None:
                sens = np.full((int(attempted.sum()),) + poses.calibration_sensitivity.shape[1:], np.nan, np.float32)
            sens[slot[f]] = poses.calibration_sensitivity
        res[f], tsd[f], miss[f], nob[f] = poses.residual_px, poses.trocar_sd, poses.miss_m, poses.n_observations
        todo[g] = False
        if not good.any():
            break
    placed = ok_frames[:, None] & ~measured
    out_X = np.where(placed[..., None], out_X, np.nan)
    out_cov = np.where(placed[..., None, None], out_cov, np.nan)
    out_cal = np.where(placed[..., None, None], out_cal, np.nan) if dlt_covariances is not None else None
    t, k = np.nonzero(placed)
    if sens is not None:
        sens = sens[slot[t], k]
    cross = np.where(placed.any(axis=1)[:, None, None, None, None], np.nan_to_num(cross), 0.0)
    return Reconstruction(out_X, out_cov, placed, attempted, attempted & ~ok_frames, res, tsd, miss, nob, out_cal,
                          sens, tsens[slot[t], k], cross)


#: Smallest SD (m, per axis) given to the true line's miss of the trocar: what a rigid
#: shaft through a fixed port still shows (port play, calibration misfit).
MISS_SD_FLOOR_M = 2.5e-4


def trocar_miss_scatter(markers_m, covariance_m2, trocar_m, *, floor_m: float = MISS_SD_FLOOR_M) -> dict:
    """How far the true shaft lines pass from the trocar, from the fully measured frames.

    The measured lines' miss distances scatter by the markers' noise carried to the trocar,
    ``(1 - α) δX₁⊥ + α δX_K⊥`` with ``α`` the trocar's place along the line (in units of the
    first-to-last marker distance), plus the true miss (a trocar moving with the tissue, a
    bending shaft). The latter's per-axis variance is the observed mean square miss (per axis
    across the line) less the predicted noise part, at least ``floor_m²``.

    Parameters
    ----------
    markers_m : array_like, shape (T, K, 3)
        Frames with every marker measured are used (NaN elsewhere).
    covariance_m2 : array_like, shape (T, K, 3, 3) or None
        Their covariances (None: no noise part subtracted).
    trocar_m : array_like, shape (3,)

    Returns
    -------
    dict
        ``observed_rms_m`` (per axis across the line), ``noise_rms_m`` (predicted),
        ``sd_m`` (the true miss's SD used as the prior), ``n_frames``.
    """
    X = np.asarray(markers_m, dtype=float)
    full = np.isfinite(X).all(axis=(1, 2))
    if covariance_m2 is not None:
        S = np.asarray(covariance_m2, dtype=float)
        full &= np.isfinite(S).all(axis=(1, 2, 3))
    X = X[full]
    C = np.asarray(trocar_m, dtype=float)
    if not len(X):
        return {"observed_rms_m": None, "noise_rms_m": None, "sd_m": float(floor_m), "n_frames": 0}
    d = X[:, -1] - X[:, 0]
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    w = C[None] - X[:, 0]
    lam = np.einsum("fi,fi->f", w, u)
    m = w - lam[:, None] * u
    observed = float(np.mean(np.sum(m**2, axis=1)) / 2)
    noise = 0.0
    if covariance_m2 is not None:
        S = S[full]
        a = lam / length
        P = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
        tr1 = np.einsum("fij,fji->f", P, S[:, 0])
        trK = np.einsum("fij,fji->f", P, S[:, -1])
        noise = float(np.mean((1 - a) ** 2 * tr1 + a**2 * trK) / 2)
    sd = float(np.sqrt(max(observed - noise, floor_m**2)))
    return {"observed_rms_m": float(np.sqrt(observed)), "noise_rms_m": float(np.sqrt(noise)), "sd_m": sd,
            "n_frames": int(full.sum())}
