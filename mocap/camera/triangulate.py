"""Least-squares triangulation from any subset of DLT cameras (docs/equations.md §a.5).

Every frame and marker is solved at once: the 3 x 3 normal equations of each point's
stacked 2k x 3 system (k = cameras that see it) come from one matrix product of
per-camera features (see :func:`_normal_coefficients`) and are solved in closed form,
so 10⁶ points cost a handful of array operations, not 10⁶ ``lstsq`` calls. Internally
points are laid out ``(3, N)`` and observations ``(C, N)`` so every operation streams
through contiguous memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.types import short_repr

#: Rayleigh median / sigma: median of |e| for a 2D isotropic Gaussian residual e.
_RAYLEIGH_MEDIAN = np.sqrt(2.0 * np.log(2.0))

#: Gross-error rule (docs/errors.md): an observation whose reprojection error exceeds
#: GROSS_ERROR_FACTOR x the calibration's RMS, and at least GROSS_ERROR_FLOOR_PX, is not
#: noise: it is dropped. At 20 x, Gaussian noise never reaches it (P ~ e^-200).
GROSS_ERROR_FACTOR = 20.0
GROSS_ERROR_FLOOR_PX = 10.0


#: A camera whose median reprojection residual exceeds this is not noisy but wrong: its
#: calibration does not describe these pixels (a flipped pixel origin, another camera's
#: coefficients, another session's calibration). Chosen from real data: honest digitised
#: markers give per-camera medians of 0.2-0.4 px (VGG Model House, Harris corners) and
#: up to 5 px (vaila 8-camera set, hand-clicked 1080p, a 42 mm RMS calibration); the same
#: vaila data through coefficients with the wrong (lower-left vs upper-left) origin give
#: 181-349 px. 20 px is 4 x the worst honest camera and 9 x below the smallest wrong one.
#: The gross-error rule cannot catch this: its "auto" threshold scales with the median.
IMPLAUSIBLE_MEDIAN_RESIDUAL_PX = 20.0


def implausible_cameras(camera_residual_px, *, limit_px: float = IMPLAUSIBLE_MEDIAN_RESIDUAL_PX):
    """Cameras whose median reprojection residual is implausibly large (a wrong calibration).

    Parameters
    ----------
    camera_residual_px : array_like, shape (C, ...)
        Reprojection error per camera (:attr:`Triangulation.camera_residual_px`), NaN where
        the camera has no observation or the point was not reconstructed. Observations the
        gross-error rule dropped count too: a wrong camera is what they would hide.
    limit_px : float

    Returns
    -------
    overall_px : float
        Median over every camera's finite residuals (NaN when there are none).
    flagged : list of (int, float)
        ``(camera index, its median px)`` for each camera whose median exceeds ``limit_px``.
    """
    e = np.asarray(camera_residual_px, dtype=float)
    e = e.reshape(e.shape[0], -1)
    finite = np.isfinite(e)
    overall = float(np.median(e[finite])) if finite.any() else float("nan")
    flagged = []
    for c in range(e.shape[0]):
        if finite[c].any():
            med = float(np.median(e[c][finite[c]]))
            if med > limit_px:
                flagged.append((c, med))
    return overall, flagged


def gross_error_threshold(rms_px: float) -> float:
    """The gross-error threshold (px) for cameras whose reprojection RMS is ``rms_px``."""
    return max(GROSS_ERROR_FLOOR_PX, GROSS_ERROR_FACTOR * float(rms_px))


@dataclass(frozen=True, repr=False)
class Triangulation:
    """Triangulated points and their quality figures.

    Shapes use ``...`` for the point layout of the input, e.g. ``(T, M)``.

    Attributes
    ----------
    points_m : ndarray, shape (..., 3)
        Positions in the calibration frame; NaN where fewer than two cameras were used.
    residual_px : ndarray, shape (...)
        RMS reprojection error over the cameras used, ``sqrt(mean(du² + dv²))``.
    n_cameras : ndarray of int, shape (...)
        Cameras used (after outlier rejection).
    used : ndarray of bool, shape (C, ...)
        Which cameras were used for each point.
    camera_residual_px : ndarray, shape (C, ...)
        Reprojection error per camera (NaN where the camera did not see the point);
        computed for rejected cameras too, so a user can see why they were dropped.
    outlier_threshold_px : float or None
        Threshold applied by outlier rejection.
    gross_rejected : ndarray of bool, shape (C, ...) or None
        Observations dropped as gross errors (``gross_error_px``).
    gross_error_px : float or None
        The gross-error threshold applied.
    """

    __repr__ = short_repr          # class, shapes, names: not the data

    points_m: np.ndarray
    residual_px: np.ndarray
    n_cameras: np.ndarray
    used: np.ndarray
    camera_residual_px: np.ndarray
    outlier_threshold_px: float | None = None
    gross_rejected: np.ndarray | None = None
    gross_error_px: float | None = None

    @property
    def reconstructed(self) -> np.ndarray:
        """Boolean mask, shape (...): True where a position was computed."""
        return self.n_cameras >= 2


def _normal_coefficients(dlt):
    """Constant (4C, 9) matrix turning per-camera features into the normal equations.

    With p1 = L1..3, p2 = L5..7, q = L9..11, the rows of eq (3) are a_u = p1 - u q,
    b_u = u - L4 (and likewise for v), so each camera's contribution to AᵀA and Aᵀb is
    linear in the features (1, u, v, u² + v²):

        a_u a_uᵀ + a_v a_vᵀ = (p1p1ᵀ + p2p2ᵀ) - u (p1qᵀ + qp1ᵀ) - v (p2qᵀ + qp2ᵀ) + (u² + v²) qqᵀ
        a_u b_u + a_v b_v   = -(L4 p1 + L8 p2) + u (p1 + L4 q) + v (p2 + L8 q) - (u² + v²) q

    The 6 unique entries of AᵀA and the 3 of Aᵀb for every point then come from one
    matrix product (N, 4C) @ (4C, 9).
    """
    iu = np.triu_indices(3)
    blocks = []
    for L in dlt:
        p1, p2, q, L4, L8 = L[0:3], L[4:7], L[8:11], L[3], L[7]
        G = np.outer(p1, p1) + np.outer(p2, p2)
        H1 = -(np.outer(p1, q) + np.outer(q, p1))
        H2 = -(np.outer(p2, q) + np.outer(q, p2))
        Q = np.outer(q, q)
        rows = [
            np.concatenate([G[iu], -(L4 * p1 + L8 * p2)]),
            np.concatenate([H1[iu], p1 + L4 * q]),
            np.concatenate([H2[iu], p2 + L8 * q]),
            np.concatenate([Q[iu], -q]),
        ]
        blocks.append(np.array(rows))
    return np.concatenate(blocks, axis=0)                      # (4C, 9)


class _Rays:
    """Observations of n points by C cameras, prepared once for repeated solves."""

    def __init__(self, dlt, coef, P, obs):
        self.L, self.coef, self.P = dlt, coef, P
        u = obs[..., 0].copy()
        v = obs[..., 1].copy()
        self.seen = np.isfinite(u) & np.isfinite(v)                        # (C, n)
        unseen = ~self.seen
        np.copyto(u, 0.0, where=unseen)
        np.copyto(v, 0.0, where=unseen)
        self.u, self.v = u, v
        self.r2 = u * u
        self.r2 += v * v

    def solve(self, w2):
        """Weighted LS for squared row weights w2 (C, n); returns X (3, n)."""
        C, n = w2.shape
        feats = np.empty((C, 4, n))
        feats[:, 0] = w2
        np.multiply(w2, self.u, out=feats[:, 1])
        np.multiply(w2, self.v, out=feats[:, 2])
        np.multiply(w2, self.r2, out=feats[:, 3])
        return _solve3(self.coef.T @ feats.reshape(4 * C, n))             # (9, n) -> (3, n)

    def homogeneous(self, X):
        """(C, 3, n): projective coordinates (ũ, ṽ, D) of X (3, n) in every camera."""
        return (self.P[:, :3] @ X + self.P[:, 3:]).reshape(len(self.L), 3, -1)

    def errors(self, X):
        """Reprojection error per camera and point, (C, n); NaN where not seen."""
        h = self.homogeneous(X)
        inv = 1.0 / h[:, 2]
        du = h[:, 0] * inv
        du -= self.u
        dv = h[:, 1] * inv
        dv -= self.v
        du *= du
        dv *= dv
        du += dv
        np.sqrt(du, out=du)
        np.copyto(du, np.nan, where=~self.seen)
        return du


def _solve_points(rays, mask, weighting, depth_iterations):
    """X (3, n) from the cameras in ``mask`` (C, n); NaN where fewer than two."""
    w2 = mask.astype(float)
    X = rays.solve(w2)
    if weighting == "depth":
        for _ in range(depth_iterations):
            D = rays.homogeneous(X)[:, 2]                                      # (C, n)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                w2 = 1.0 / (D * D)
            np.copyto(w2, 0.0, where=~mask | ~np.isfinite(w2))
            X_new = rays.solve(w2)
            X = np.where(np.isfinite(X_new), X_new, X)
    X[:, mask.sum(axis=0) < 2] = np.nan
    return X


def _rms_used(cam_err, used):
    """sqrt(mean(e²)) over the cameras used, (n,); NaN with fewer than two cameras."""
    n_cam = used.sum(axis=0)
    sq = np.where(used, cam_err, 0.0)
    sq *= sq
    with np.errstate(divide="ignore", invalid="ignore"):
        resid = np.sqrt(sq.sum(axis=0) / n_cam)
    resid[n_cam < 2] = np.nan
    return resid


#: Points per block: the ~30 temporaries of a block stay in cache.
_BLOCK = 16384


def _solve3(s):
    """Solve symmetric 3 x 3 systems by the adjugate, all points at once.

    ``s`` is (9, N): the upper triangle (a, b, c, d, e, f) of [[a, b, c], [b, d, e],
    [c, e, f]] and the right-hand side. Singular systems (fewer than two cameras, or
    parallel rays) give NaN.
    """
    a, bb, c, d, e, f, r0, r1, r2 = s
    c00 = d * f
    c00 -= e * e
    c01 = c * e
    c01 -= bb * f
    c02 = bb * e
    c02 -= c * d
    c11 = a * f
    c11 -= c * c
    c12 = bb * c
    c12 -= a * e
    c22 = a * d
    c22 -= bb * bb
    det = a * c00
    det += bb * c01
    det += c * c02
    scale = a * d
    scale *= f
    np.abs(scale, out=scale)
    scale *= 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.divide(1.0, det)
    np.copyto(inv, np.nan, where=np.abs(det) <= scale)
    out = np.empty((3, len(a)))
    for row, (k0, k1, k2) in enumerate(((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))):
        o = out[row]
        np.multiply(k0, r0, out=o)
        o += k1 * r1
        o += k2 * r2
        o *= inv
    return out


def _drop_worst_cameras(L, coef, P, obs, X, cam_err, used, threshold, weighting, depth_iterations):
    """Drop, per point, the camera whose removal best explains a residual over ``threshold``
    while three or more cameras remain; updates X (3, N), cam_err and used (C, N) in place."""
    C = L.shape[0]
    for _ in range(C - 2):
        worst = np.where(used, np.nan_to_num(cam_err, nan=0.0), 0.0).max(axis=0)
        idx = np.nonzero((worst > threshold) & (used.sum(axis=0) >= 3))[0]
        if idx.size == 0:
            break
        # An outlier drags the solution towards itself, so the camera with the largest
        # residual need not be the bad one: solve without each camera in turn and drop
        # the one whose removal leaves the smallest residual on the others.
        sub, u_sub = _Rays(L, coef, P, obs[:, idx]), used[:, idx]
        best_rms = np.full(idx.size, np.inf)
        best_cam = np.full(idx.size, -1)
        best_X = np.full((3, idx.size), np.nan)
        for c in range(C):
            if not u_sub[c].any():
                continue
            m = u_sub.copy()
            m[c] = False
            Xc = _solve_points(sub, m, weighting, depth_iterations)
            ec = sub.errors(Xc)
            rms = _rms_used(ec, m)
            better = u_sub[c] & (m.sum(axis=0) >= 2) & (rms < best_rms) & (ec[c] > threshold)
            best_rms = np.where(better, rms, best_rms)
            best_cam = np.where(better, c, best_cam)
            best_X = np.where(better, Xc, best_X)
        ok = best_cam >= 0
        if not ok.any():
            break
        idx, best_cam, best_X = idx[ok], best_cam[ok], best_X[:, ok]
        used[best_cam, idx] = False
        X[:, idx] = best_X
        cam_err[:, idx] = _Rays(L, coef, P, obs[:, idx]).errors(best_X)


def _drop_gross_errors(L, coef, P, obs, X, cam_err, used, threshold, weighting, depth_iterations):
    """Remove observations whose reprojection error exceeds ``threshold`` (a typo, a swapped
    marker): re-triangulate from the other cameras while two or more remain, else leave the
    point unreconstructed. Updates X, cam_err and used in place.

    Returns
    -------
    ndarray of bool, shape (C, N)
        The observations dropped.
    """
    before = used.copy()
    _drop_worst_cameras(L, coef, P, obs, X, cam_err, used, threshold, weighting, depth_iterations)
    worst = np.where(used, np.nan_to_num(cam_err, nan=0.0), 0.0).max(axis=0)
    lost = worst > threshold                      # two cameras that disagree: which is wrong is unknown
    used[:, lost] = False
    X[:, lost] = np.nan
    return before & ~used


def triangulate_dlt(
    dlt,
    uv,
    *,
    weighting: str = "depth",
    depth_iterations: int = 2,
    reject_outliers: bool = False,
    outlier_threshold_px: float | None = None,
    outlier_sigmas: float = 4.0,
    gross_error_px: float | str | None = None,
) -> Triangulation:
    """Triangulate points seen by two or more DLT cameras.

    Parameters
    ----------
    dlt : array_like, shape (C, 11)
        DLT parameters of the C cameras.
    uv : array_like, shape (C, ..., 2)
        Pixel observations; NaN where a camera does not see the point.
    weighting : {"depth", "none"}
        ``"depth"``: re-weight each camera's rows by ``1 / D_c(X̂)`` and re-solve
        ``depth_iterations`` times, which turns the algebraic residual of eq (3) into
        pixels (approximate reprojection least squares). ``"none"``: eq (4) as printed.
    depth_iterations : int
        Re-weighting passes for ``weighting="depth"``.
    reject_outliers : bool
        Drop, per point, the worst camera while its reprojection error exceeds the
        threshold and at least three cameras remain (so two are left), re-solving each
        time.
    outlier_threshold_px : float, optional
        Threshold for rejection. Default: ``outlier_sigmas`` times the per-axis noise
        estimated robustly from the median residual of all observations.
    outlier_sigmas : float
        See above.
    gross_error_px : float, optional
        Observations whose reprojection error exceeds this are dropped whatever
        ``reject_outliers`` says (a pixel typo would move the point by metres): the point
        is re-solved from the other cameras while two remain, else left unreconstructed.
        They are marked in ``gross_rejected``. ``"auto"``: :func:`gross_error_threshold`
        of the RMS estimated robustly from the residuals. None (default) or inf: none dropped.

    Returns
    -------
    Triangulation
    """
    L = np.asarray(dlt, dtype=float)
    obs = np.asarray(uv, dtype=float)
    if L.ndim != 2 or L.shape[1] != 11:
        raise MocapValueError(f"DLT parameters must be (C, 11), got {L.shape}")
    if obs.ndim < 2 or obs.shape[0] != L.shape[0] or obs.shape[-1] != 2:
        raise MocapValueError(f"observations must be (C, ..., 2) with C = {L.shape[0]} cameras, got {obs.shape}")
    if weighting not in ("depth", "none"):
        raise MocapValueError(f"unknown weighting {weighting!r}; expected 'depth' or 'none'")
    C = L.shape[0]
    layout = obs.shape[1:-1]
    obs = obs.reshape(C, -1, 2)
    N = obs.shape[1]
    coef = _normal_coefficients(L)
    P = np.concatenate([L, np.ones((C, 1))], axis=1).reshape(-1, 4)    # (3C, 4)
    X = np.empty((3, N))
    cam_err = np.empty((C, N))
    used = np.empty((C, N), dtype=bool)
    for s in range(0, N, _BLOCK):
        blk = slice(s, min(s + _BLOCK, N))
        rays = _Rays(L, coef, P, obs[:, blk])
        X[:, blk] = _solve_points(rays, rays.seen, weighting, depth_iterations)
        cam_err[:, blk] = rays.errors(X[:, blk])
        used[:, blk] = rays.seen
    gross = np.zeros((C, N), dtype=bool)
    if isinstance(gross_error_px, str):
        if gross_error_px != "auto":
            raise MocapValueError(f"gross_error_px: expected a number of pixels or 'auto', got {gross_error_px!r}")
        e = cam_err[used & np.isfinite(cam_err)]
        # RMS of a 2D Gaussian residual from its median, which a few typos cannot move.
        gross_error_px = gross_error_threshold(np.sqrt(2.0) * np.median(e) / _RAYLEIGH_MEDIAN if e.size else 0.0)
    if gross_error_px is not None and np.isfinite(gross_error_px):
        gross = _drop_gross_errors(L, coef, P, obs, X, cam_err, used, float(gross_error_px), weighting,
                                   depth_iterations)
    threshold = None
    if reject_outliers and C >= 3:
        if outlier_threshold_px is None:
            e = cam_err[used]
            e = e[np.isfinite(e)]
            sigma = np.median(e) / _RAYLEIGH_MEDIAN if e.size else 0.0
            threshold = float(outlier_sigmas * sigma)
        else:
            threshold = float(outlier_threshold_px)
        _drop_worst_cameras(L, coef, P, obs, X, cam_err, used, threshold, weighting, depth_iterations)
    n_cam = used.sum(axis=0)
    resid = np.empty(N)
    for s in range(0, N, _BLOCK):
        blk = slice(s, min(s + _BLOCK, N))
        resid[blk] = _rms_used(cam_err[:, blk], used[:, blk])
    X = np.ascontiguousarray(X.T)
    return Triangulation(
        points_m=X.reshape(layout + (3,)),
        residual_px=resid.reshape(layout),
        n_cameras=n_cam.reshape(layout),
        used=used.reshape((C,) + layout),
        camera_residual_px=cam_err.reshape((C,) + layout),
        outlier_threshold_px=threshold,
        gross_rejected=gross.reshape((C,) + layout),
        gross_error_px=None if gross_error_px is None else float(gross_error_px),
    )


def triangulation_covariance(dlt, points_m, used, *, pixel_sd_px, lenses=None) -> np.ndarray:
    """First-order covariance of triangulated points from the pixel noise of each camera.

    :func:`triangulate_dlt` weights every camera alike (its depth re-weighting only turns
    algebraic into pixel residuals), so with per-camera noise σ_c the first-order
    covariance is the sandwich ``(JᵀJ)⁻¹ (JᵀΣJ) (JᵀJ)⁻¹`` (``Σ = diag(σ_c²)``; it is
    ``σ² (JᵀJ)⁻¹`` when all σ_c are equal), ``J`` the 2k x 3 Jacobian of the reprojections
    of the k cameras used. For a DLT camera ``∂u/∂X = (p1 - u q)/D`` and
    ``∂v/∂X = (p2 - v q)/D`` (``D = q·X + 1``, p1, p2, q as in
    :func:`_normal_coefficients`), so JᵀJ and JᵀΣJ are normal matrices of eq (3) at the
    reprojected pixels with row weights ``1/D_c²`` and ``σ_c²/D_c²``: they come from the
    same matrix product as the solve, for every point at once.

    Parameters
    ----------
    dlt : array_like, shape (C, 11)
    points_m : array_like, shape (..., 3)
        Triangulated points (NaN where none).
    used : array_like of bool, shape (C, ...)
        Cameras each point was triangulated from (:attr:`Triangulation.used`).
    pixel_sd_px : float or array_like, shape (C,)
        Per-axis pixel noise SD of each camera (px), in the observed pixels.
    lenses : sequence of (K, dist) or None, length C, optional
        Brown cameras (:class:`~mocap.camera.distortion.BrownCamera`'s ``K`` and ``dist``):
        the triangulation works on the undistorted pixels, whose noise is the observed
        noise through the undistortion's Jacobian,
        ``Σ_c = σ_c² A⁻¹A⁻ᵀ`` at the reprojected pixel
        (:func:`~mocap.camera.distortion.ideal_pixel_covariance`; it stretches the noise where
        the lens compresses the image, towards the corners for k1 > 0). The meat is then
        ``Σ_c w_c² [a_u a_v] Σ_c [a_u a_v]ᵀ``. None (or None for a camera): no distortion.

    Returns
    -------
    ndarray, shape (..., 3, 3)
        Covariance (m²); NaN where the point is missing or fewer than two cameras were used.
    """
    L = np.asarray(dlt, dtype=float)
    X = np.asarray(points_m, dtype=float)
    C = L.shape[0]
    layout = X.shape[:-1]
    Xf = X.reshape(-1, 3).T                                               # (3, N)
    mask = np.asarray(used, dtype=bool).reshape(C, -1) & np.isfinite(Xf).all(axis=0)
    sd = np.broadcast_to(np.asarray(pixel_sd_px, dtype=float), (C,))
    if not (np.isfinite(sd).all() and (sd > 0).all()):
        raise MocapValueError(f"pixel_sd_px must be positive and finite for every camera, got {sd.tolist()}")
    lenses = [None] * C if lenses is None else list(lenses)
    if len(lenses) != C:
        raise MocapValueError(f"lenses needs one entry per camera ({C}), got {len(lenses)}")
    bent = any(x is not None and np.any(np.asarray(x[1]) != 0) for x in lenses)
    coef = _normal_coefficients(L)[:, :6]                                  # (4C, 6): the normal matrix only
    P = np.concatenate([L, np.ones((C, 1))], axis=1).reshape(-1, 4)
    N = Xf.shape[1]
    cov = np.full((N, 3, 3), np.nan)
    iu = np.triu_indices(3)
    for s in range(0, N, _BLOCK):
        blk = slice(s, min(s + _BLOCK, N))
        Xb = np.nan_to_num(Xf[:, blk])
        h = (P[:, :3] @ Xb + P[:, 3:]).reshape(C, 3, -1)                   # (C, 3, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
            w2 = np.where(mask[:, blk], 1.0 / h[:, 2] ** 2, 0.0)
        u, v = np.where(mask[:, blk], u, 0.0), np.where(mask[:, blk], v, 0.0)
        if bent:
            normal = _normal_matrices(coef, w2, u, v, iu)
            meat = _distorted_meat(L, lenses, sd, w2, u, v)
        else:
            normal, meat = (_normal_matrices(coef, w, u, v, iu) for w in (w2, w2 * sd[:, None] ** 2))
        ok = mask[:, blk].sum(axis=0) >= 2
        out = np.full_like(normal, np.nan)
        if ok.any():
            from .uncertainty import inv3

            inv = inv3(normal[ok])
            out[ok] = inv @ meat[ok] @ inv
        cov[blk] = out
    return cov.reshape(layout + (3, 3))


def _distorted_meat(L, lenses, sd, w2, u, v):
    """(n, 3, 3) ``Σ_c w2_c [a_u a_v] Σ_c [a_u a_v]ᵀ`` with per-observation 2 x 2 pixel covariances."""
    from .distortion import ideal_pixel_covariance

    C, n = u.shape
    meat = np.zeros((n, 3, 3))
    for c in range(C):
        p1, p2, q = L[c, 0:3], L[c, 4:7], L[c, 8:11]
        au = p1[None, :] - u[c][:, None] * q[None, :]                      # (n, 3)
        av = p2[None, :] - v[c][:, None] * q[None, :]
        B = np.stack([au, av], axis=-1)                                    # (n, 3, 2)
        lens = lenses[c]
        if lens is None or not np.any(np.asarray(lens[1]) != 0):
            S = np.broadcast_to(sd[c] ** 2 * np.eye(2), (n, 2, 2))
        else:
            S = ideal_pixel_covariance(np.stack([u[c], v[c]], axis=-1), lens[0], lens[1], sd[c])
        meat += w2[c][:, None, None] * (B @ S @ np.swapaxes(B, 1, 2))
    return meat


def _normal_matrices(coef, w2, u, v, iu):
    """(n, 3, 3) Σ_c w2_c (a_u a_uᵀ + a_v a_vᵀ) from the (4C, 6) coefficients."""
    C = w2.shape[0]
    feats = np.stack([w2, w2 * u, w2 * v, w2 * (u * u + v * v)], axis=1)      # (C, 4, n)
    entries = coef.T @ feats.reshape(4 * C, -1)                              # (6, n) upper triangle
    out = np.empty((entries.shape[1], 3, 3))
    for (i, j), val in zip(zip(*iu), entries):
        out[:, i, j] = out[:, j, i] = val
    return out


def pixel_sd_from_residuals(camera_residual_px, used) -> np.ndarray:
    """Per-axis pixel noise SD of each camera from a trial's own reprojection residuals.

    A point seen by k cameras leaves ``2k - 3`` degrees of freedom in its residuals, so
    ``σ² = Σ e² / Σ (2k - 3)`` pooled over points estimates the common per-axis variance;
    each camera's share is scaled by its own mean squared residual relative to the pool.

    Parameters
    ----------
    camera_residual_px : array_like, shape (C, ...)
        Reprojection error per camera (:attr:`Triangulation.camera_residual_px`).
    used : array_like of bool, shape (C, ...)

    Returns
    -------
    ndarray, shape (C,)
        NaN for a camera that was never used.
    """
    e = np.asarray(camera_residual_px, dtype=float)
    C = e.shape[0]
    e = e.reshape(C, -1)
    m = np.asarray(used, dtype=bool).reshape(C, -1) & np.isfinite(e)
    k = m.sum(axis=0)
    pts = k >= 2
    e2 = np.where(m & pts, e, 0.0) ** 2
    dof = float(np.sum(2 * k[pts] - 3))
    if dof <= 0:
        return np.full(C, np.nan)
    pooled = e2.sum() / dof                                 # per-axis variance, all cameras
    per_cam = e2.sum(axis=1) / np.maximum((m & pts).sum(axis=1), 1)    # mean |e|² per camera
    mean_all = e2.sum() / max(int((m & pts).sum()), 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.sqrt(pooled * per_cam / mean_all)
    sd[(m & pts).sum(axis=1) == 0] = np.nan
    return sd


#: Σ of the squared coefficients of the 4th difference (1, -4, 6, -4, 1).
_D4_GAIN = 70.0
#: Median of a chi-square variable with one degree of freedom.
_CHI2_1_MEDIAN = 0.45493642


def pixel_sd_from_tracks(uv) -> np.ndarray:
    """Per-axis pixel noise SD of each camera from the frame-to-frame jitter of its tracks.

    The 4th difference ``x_{t+2} - 4x_{t+1} + 6x_t - 4x_{t-1} + x_{t-2}`` of independent
    noise has variance ``70 σ²``, while it suppresses smooth motion (gain
    ``(2 sin(π f / f_s))⁴``: 0.15 at 10 Hz of 100 Hz, 6e-4 at 2 Hz). So
    ``σ² = median(Δ⁴²) / (70 · 0.455)`` over every marker and both axes estimates the
    per-frame noise alone, robust to occasional jumps and blind to calibration errors
    (which are constant in time, unlike the reprojection residuals that include them).

    Parameters
    ----------
    uv : array_like, shape (C, T, M, 2)
        Pixel observations, time along axis 1; NaN where not seen.

    Returns
    -------
    ndarray, shape (C,)
        NaN for a camera with no five consecutive observations of a marker.
    """
    x = np.asarray(uv, dtype=float)
    if x.ndim != 4 or x.shape[-1] != 2:
        raise MocapValueError(f"uv must have shape (C, T, M, 2), got {x.shape}")
    d4 = x[:, 4:] - 4 * x[:, 3:-1] + 6 * x[:, 2:-2] - 4 * x[:, 1:-3] + x[:, :-4]
    d4 = d4.reshape(x.shape[0], -1)
    out = np.full(x.shape[0], np.nan)
    for c in range(x.shape[0]):             # one median per camera
        e = d4[c][np.isfinite(d4[c])]
        if e.size:
            out[c] = np.sqrt(np.median(e * e) / (_D4_GAIN * _CHI2_1_MEDIAN))
    return out
