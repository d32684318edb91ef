"""The trocar (pivot) point from tool-shaft lines (docs/equations.md §g).

The closest-point least-squares estimate is biased toward the markers when the shaft's
angular excursion is small; :func:`estimate_trocar` refines it by the constrained-line
maximum likelihood. :func:`~mocap.robot.trocar_windows.estimate_trocar_windows` follows a drifting trocar.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from mocap.core.types import short_repr

from ._common import (
    _EYE3,
    PARALLEL_TOL,
    _as_markers,
    _projectors,
    _weights,
    orthonormal_complement,
    rows_times,
    scatter_principal_axis,
)
from .tool import shaft_lines
from .trocar_windows import TrocarDrift, estimate_trocar_windows  # noqa: F401  (re-exported)



@dataclass(frozen=True, eq=False, repr=False)
class TrocarEstimate:
    """Trocar (pivot) point fitted to shaft lines (§g).

    Attributes
    ----------
    point_m : ndarray, shape (3,)
        Constrained-line maximum-likelihood estimate (m, lab frame).
    closest_point_m : ndarray, shape (3,)
        Closest point to all measured shaft lines (plain LS, the starting value). It is
        biased toward the markers when the excursion is small (§g).
    lambda_min : float
        Smallest eigenvalue of ``A = sum_k w_k (I - u_k u_k^T)`` at the solution, weights
        scaled to mean 1 over the usable frames, so that ``lambda_min ~ sum_k sin^2`` of
        the angle between shaft k and the mean shaft. Its eigenvector is (about) the
        mean shaft axis, the weakly determined direction.
    condition_number : float
        ``lambda_max / lambda_min`` of the same matrix.
    along_axis_sd_factor : float
        ``1/sqrt(lambda_min)``: SD of the point along the mean shaft axis per unit SD of
        a line's miss distance (per axis). Multiply by ``rms_miss_m/sqrt(2)`` for a
        rough along-axis SD in metres.
    excursion_deg : float
        Angular spread of the shaft: ``sqrt(3/2)`` times the (weighted) RMS angle between
        the shaft directions and their mean direction. For shaft tilts uniform in
        ``[-a, a]`` on both tilt axes this equals ``a``, the "+/-a" of §g's table.
    mean_direction : ndarray, shape (3,)
        Unit mean shaft direction (proximal -> distal).
    n_frames : int
        Frames used (>= 2 valid markers, positive weight).
    n_iter : int
        Alternating ML iterations done.
    converged : bool
        Whether the last ML step moved the point by less than ``tol_m``.
    rms_miss_m : float
        RMS over the used frames of the distance from ``point_m`` to each frame's
        measured shaft line (what :func:`inverse_kinematics` reports as ``miss_m``).
    """

    __repr__ = short_repr          # class, shapes, names: not the data

    point_m: np.ndarray
    closest_point_m: np.ndarray
    lambda_min: float
    condition_number: float
    along_axis_sd_factor: float
    excursion_deg: float
    mean_direction: np.ndarray
    n_frames: int
    n_iter: int
    converged: bool
    rms_miss_m: float


def _ml_fit(Mu, vu, w, c_start, *, tol_m, max_iter):
    """Constrained-line ML of §g: minimise ``F(c) = sum_k w_k sum_j |P_k (M_jk - c)|^2``.

    The §g alternation (best line through c per frame, then c by linear LS) is a
    majorise-minimise map G that decreases F monotonically but converges only linearly
    when the excursion is small. Cycles of two G steps are extrapolated with SQUAREM
    (Varadhan & Roland 2008, scheme S3); an extrapolated point is kept only if F there
    is not above F after the first plain step, otherwise the plain two-step result is
    used. Every evaluation of G counts as one iteration.

    Returns (c, u (T,3) best lines through the previous iterate, n_iter, converged, last step).
    """
    n = vu.sum(axis=1).astype(float)
    Msum = np.where(vu[..., None], Mu, 0.0).sum(axis=1)
    wn = w * n
    # coordinates as contiguous (3, K, T) planes: the scatter matrices entry by entry
    Mt, vt = np.ascontiguousarray(np.transpose(Mu, (2, 1, 0))), np.ascontiguousarray(vu.T)

    def G(c):
        D = np.where(vt, Mt - c[:, None, None], 0.0)
        lam, u, trace = scatter_principal_axis(D)
        F = float(w @ (trace - lam))   # = sum_j |P (M_j - c)|^2 at the best u
        # sum_t wn_t (I - u u^T) c = sum_t w_t (I - u u^T) Msum_t, without forming the projectors
        A = wn.sum() * np.eye(3) - np.einsum("t,ti,tj->ij", wn, u, u)
        rhs = w @ Msum - np.einsum("t,ti->i", w * np.einsum("ti,ti->t", u, Msum), u)
        return np.linalg.solve(A, rhs), u, F

    c0 = c_start
    n_iter = 0
    safe = None        # plain two-step point to fall back to after an extrapolation
    F_check = math.inf  # F that an extrapolated point must not exceed
    step = math.inf
    u = None
    while n_iter < max_iter:
        c1, u, F0 = G(c0)
        n_iter += 1
        if safe is not None and F0 > F_check + 1e-12 * abs(F_check):
            c0, safe = safe, None          # extrapolation overshot: take the plain steps
            continue
        safe = None
        step = float(np.linalg.norm(c1 - c0))
        if step < tol_m:
            return c1, u, n_iter, True, step
        if n_iter >= max_iter:
            c0 = c1
            break
        c2, u, F1 = G(c1)
        n_iter += 1
        step = float(np.linalg.norm(c2 - c1))
        if step < tol_m:
            return c2, u, n_iter, True, step
        r = c1 - c0
        v = (c2 - c1) - r
        nv = float(np.linalg.norm(v))
        alpha = -float(np.linalg.norm(r)) / nv if nv > 0 else -1.0
        if alpha >= -1.0:
            c0 = c2
        else:
            c0 = c0 - 2.0 * alpha * r + alpha**2 * v
            safe, F_check = c2, F1
    return c0, u, n_iter, False, step


def _estimate_trocar(M, *, weights, tol_m, max_iter, min_excursion_deg):
    """Worker for estimate_trocar; returns (TrocarEstimate, list of warning messages)."""
    if not (tol_m > 0) or int(max_iter) < 0:
        raise MocapValueError("tol_m must be > 0 and max_iter >= 0")
    T = M.shape[0]
    valid = np.all(np.isfinite(M), axis=-1)
    point, u_free = shaft_lines(M, valid)
    w = _weights(weights, T)
    use = np.all(np.isfinite(u_free), axis=1) & (w > 0)
    n_use = int(use.sum())
    if n_use < 2:
        raise MocapValueError(
            f"the trocar needs shaft lines from at least 2 frames (with >= 2 valid, distinct markers "
            f"and positive weight); got {n_use} of {T}"
        )
    w = w[use] / w[use].mean()
    Mu = M[use]
    vu = valid[use]
    a = point[use]
    uf = u_free[use]

    # Closest point to all lines (linear LS).
    P = _projectors(uf)
    A = np.einsum("t,tij->ij", w, P)
    b = np.einsum("t,tij,tj->i", w, P, a)
    ev = np.linalg.eigvalsh(A)
    if not ev[0] > PARALLEL_TOL * ev[-1]:
        raise MocapValueError(
            "all shaft lines are parallel (rank-deficient normal matrix): the trocar is not "
            "determined along the shaft. Pivot the tool about the trocar (at least +/-10 deg) "
            "during the trial or calibration"
        )
    c_ls = np.linalg.solve(A, b)

    # Constrained-line ML (alternating, SQUAREM-accelerated).
    if int(max_iter) > 0:
        c, u, n_iter, converged, step = _ml_fit(Mu, vu, w, c_ls, tol_m=tol_m, max_iter=int(max_iter))
    else:
        c, u, n_iter, converged, step = c_ls, uf, 0, False, math.nan
    u = u * np.where(np.einsum("ti,ti->t", u, uf) < 0, -1.0, 1.0)[:, None]

    # Quality figures at the solution.
    A = w.sum() * _EYE3 - np.einsum("t,ti,tj->ij", w, u, u)     # Σ w (I - u uᵀ), without the (T, 3, 3) projectors
    ev = np.linalg.eigvalsh(A)
    lam_min = float(ev[0])
    mean_dir = np.einsum("t,ti->i", w, u)
    mean_dir = mean_dir / np.linalg.norm(mean_dir)
    theta = np.arctan2(np.linalg.norm(np.cross(u, mean_dir), axis=1), rows_times(u, mean_dir))
    excursion = math.degrees(math.sqrt(1.5 * float(np.sum(w * theta**2) / np.sum(w))))
    miss = np.linalg.norm(np.cross(c - a, uf), axis=1)
    est = TrocarEstimate(
        point_m=c,
        closest_point_m=c_ls,
        lambda_min=lam_min,
        condition_number=float(ev[-1] / lam_min) if lam_min > 0 else math.inf,
        along_axis_sd_factor=1.0 / math.sqrt(lam_min) if lam_min > 0 else math.inf,
        excursion_deg=excursion,
        mean_direction=mean_dir,
        n_frames=n_use,
        n_iter=n_iter,
        converged=converged,
        rms_miss_m=float(np.sqrt(np.mean(miss**2))),
    )
    msgs = []
    if excursion < min_excursion_deg:
        msgs.append(
            f"shaft excursion is only +/-{excursion:.1f} deg (< +/-{min_excursion_deg:g} deg): the "
            f"trocar is poorly determined along the shaft axis (along-axis SD factor "
            f"{est.along_axis_sd_factor:.1f}); pivot the tool further about the trocar"
        )
    if not converged and max_iter > 0:
        msgs.append(
            f"trocar ML fit did not converge in {max_iter} iterations (last step {step:.2e} m > "
            f"tol_m = {tol_m:g} m); raise max_iter or tol_m"
        )
    return est, msgs


def estimate_trocar(markers, *, weights=None, tol_m: float = 1e-9, max_iter: int = 200,
                    min_excursion_deg: float = 10.0) -> TrocarEstimate:
    """Trocar (pivot) point C from shaft markers over many frames (§g).

    Starts from the closest point to all measured shaft lines,
    ``(sum w_k P_k) c = sum w_k P_k a_k`` with ``P_k = I - u_k u_k^T``, then iterates the
    constrained-line maximum likelihood: for fixed c, each frame's line is the best line
    through c (principal eigenvector of ``sum_j (M_jk - c)(M_jk - c)^T``); for fixed lines,
    ``c = solve(sum_k w_k n_k P_k, sum_k w_k P_k sum_j M_jk)`` (n_k valid markers).
    The alternation is accelerated with SQUAREM (monotone, see ``_ml_fit``): 5-10
    iterations instead of ~100-200 for the plain alternation to reach ``tol_m = 1e-9``.
    The plain LS is biased toward the markers by about ``-kappa d_c`` when the directions
    are noisy (§g); the ML removes that bias.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame, ordered proximal -> distal; NaN = missing.
    weights : array_like, shape (T,), optional
        Non-negative per-frame weights (e.g. inverse noise variance); 0 drops a frame.
    tol_m : float
        Stop when an ML step moves the point by less than this (m).
    max_iter : int
        Maximum ML iterations (0 returns the closest-point LS).
    min_excursion_deg : float
        Warn (:class:`MocapWarning`) when ``excursion_deg`` is below this.

    Returns
    -------
    TrocarEstimate

    Raises
    ------
    MocapValueError
        Fewer than 2 usable frames, or all shaft lines parallel.

    Warns
    -----
    MocapWarning
        Excursion below ``min_excursion_deg``, or no convergence within ``max_iter``.

    Examples
    --------
    >>> from mocap.robot.rcm import forward_kinematics
    >>> phi = np.linspace(-0.3, 0.3, 7)                          # pivoting by +-17 degrees
    >>> tip, u = forward_kinematics(phi, phi[::-1] / 2, np.full(7, 0.1), trocar_m=[0.1, 0.2, 0.3],
    ...                             R_lab_rcm=np.eye(3))
    >>> markers = np.stack([tip - 0.3 * u, tip - 0.2 * u], axis=1)
    >>> np.round(estimate_trocar(markers).point_m, 9)
    array([0.1, 0.2, 0.3])
    """
    M = _as_markers(markers)
    est, msgs = _estimate_trocar(M, weights=weights, tol_m=tol_m, max_iter=max_iter,
                                 min_excursion_deg=min_excursion_deg)
    for m in msgs:
        warnings.warn(m, MocapWarning, stacklevel=2)
    return est


@dataclass(frozen=True, eq=False)
class TrocarCovariance:
    """First-order covariance of the constrained-line ML trocar.

    Attributes
    ----------
    covariance_m2 : ndarray, shape (3, 3)
        Covariance of ``point_m`` (m²), already multiplied by ``scale``.
    chi2_per_dof : float
        Weighted residual sum of squares per degree of freedom at the solution; about 1
        when the marker covariances are right and the shaft passes through one point.
    dof : int
        ``2 n_obs - 2 n_frames - 3``.
    scale : float
        ``max(1, chi2_per_dof)``: a fit worse than its noise (a drifting trocar, a bent
        shaft) widens the covariance rather than trusting the model.
    """

    covariance_m2: np.ndarray
    chi2_per_dof: float
    dof: int
    scale: float


def trocar_covariance(markers, marker_covariance, point_m) -> TrocarCovariance:
    """Covariance of the trocar of :func:`estimate_trocar` from the markers' covariances.

    Linearised at the solution c, each frame k's line through c has direction u_k (best
    line, as in the fit) and a basis B_k (3 x 2) of the plane across it. A marker's
    offset across the line, ``z_jk = B_kᵀ (M_jk - c) = -B_kᵀ δc + d_jk φ_k + e_jk``
    (``d_jk`` its distance along the line, ``φ_k`` the line's tilt), has noise covariance
    ``S_jk = B_kᵀ Σ_jk B_k``. The Fisher information of c, with every tilt profiled out
    (Schur complement), is

        F = Σ_k [B W B_kᵀ - (B w_d)(W_dd)⁻¹(B w_d)ᵀ],  W = Σ_j S_jk⁻¹,
        w_d = Σ_j d_jk S_jk⁻¹,  W_dd = Σ_j d_jk² S_jk⁻¹

    and ``Cov(c) = F⁻¹`` (the Gauss-Newton covariance of the ML).

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        The markers the trocar was fitted to (NaN = not used).
    marker_covariance : array_like, shape (T, K, 3, 3)
        Their covariances (m²), independent between samples.
    point_m : array_like, shape (3,)
        The fitted trocar.

    Returns
    -------
    TrocarCovariance
    """
    M = _as_markers(markers)
    S = np.asarray(marker_covariance, dtype=float)
    if S.shape != M.shape + (3,):
        raise MocapValueError(f"marker_covariance must have shape {M.shape + (3,)}, got {S.shape}")
    geom = _line_geometry(M, point_m, np.isfinite(M).all(axis=-1) & np.isfinite(S).all(axis=(-1, -2)))
    return _model_covariance(geom, S)


@dataclass(frozen=True)
class _Lines:
    """Each used frame's best line through the trocar c: what the covariances share."""

    frames: np.ndarray     # (n,) frames with >= 2 valid markers
    valid: np.ndarray      # (n, K)
    D: np.ndarray          # (n, K, 3) M - c, zero where invalid
    u: np.ndarray          # (n, 3) direction
    B: np.ndarray          # (n, 3, 2) basis across it
    d: np.ndarray          # (n, K) distance along it
    z: np.ndarray          # (n, K, 2) offset across it
    n_total: int           # T


def _line_geometry(M, point_m, valid) -> _Lines:
    c = np.asarray(point_m, dtype=float)
    frames = np.flatnonzero(valid.sum(axis=1) >= 2)
    v = valid[frames]
    D = np.where(v[..., None], M[frames] - c, 0.0)
    # the best line's direction in closed form, and any orthonormal basis across it: every
    # use of B (B W Bᵀ, B Bᵀ, residuals' norms) is invariant under a rotation within the plane
    _, u, _ = scatter_principal_axis(np.ascontiguousarray(np.transpose(D, (2, 1, 0))))
    B = orthonormal_complement(u)
    return _Lines(frames=frames, valid=v, D=D, u=u, B=B, d=(D @ u[..., None])[..., 0], z=D @ B, n_total=M.shape[0])


def _model_covariance(g: _Lines, S) -> TrocarCovariance:
    """:func:`trocar_covariance` from the shared line geometry.

    Every 2 x 2 (across the line, basis ``b1, b2``) is carried by its entries on (n, K)
    arrays: numpy's stacked matmuls cost a call per tiny matrix (900,000 of them on a
    10-minute trial, 5 x slower).
    """
    if len(g.frames) < 2:
        raise MocapValueError("the trocar covariance needs at least 2 frames with 2 valid markers")
    d, valid = g.d, g.valid
    b1, b2 = g.B[:, :, 0], g.B[:, :, 1]                                 # (n, 3)
    z1, z2 = g.z[..., 0], g.z[..., 1]                                   # (n, K)
    S = S if len(g.frames) == len(S) else S[g.frames]                 # every frame used: no copy
    s11, s12, s22 = _marker_noise_across(S, b1, b2, valid)
    w11, w12, w22 = _inv2_entries(s11, s12, s22)
    w11, w12, w22 = w11 * valid, w12 * valid, w22 * valid              # W = (Bᵀ Σ B)⁻¹, 0 where unused
    dd = d * d
    l11, l12, l22 = _over_markers(dd * w11), _over_markers(dd * w12), _over_markers(dd * w22)   # Σ d² W
    i11, i12, i22 = _inv2_entries(l11, l12, l22)
    r1, r2 = _over_markers(d * (w11 * z1 + w12 * z2)), _over_markers(d * (w12 * z1 + w22 * z2))
    t1, t2 = i11 * r1 + i12 * r2, i12 * r1 + i22 * r2                   # each frame's LS tilt
    e1, e2 = z1 - d * t1[:, None], z2 - d * t2[:, None]
    chi2 = float(np.sum(w11 * e1 * e1 + 2.0 * w12 * e1 * e2 + w22 * e2 * e2))
    ws11, ws12, ws22 = _over_markers(w11), _over_markers(w12), _over_markers(w22)
    wd11, wd12, wd22 = _over_markers(d * w11), _over_markers(d * w12), _over_markers(d * w22)
    h1 = b1 * wd11[:, None] + b2 * wd12[:, None]                        # B W_d, column by column
    h2 = b1 * wd12[:, None] + b2 * wd22[:, None]
    # Σ_t B W Bᵀ - (B W_d) W_dd⁻¹ (B W_d)ᵀ, each 2 x 2 expanded into outer products of 3-vectors
    left = [ws11[:, None] * b1, ws12[:, None] * b1, ws12[:, None] * b2, ws22[:, None] * b2,
            -i11[:, None] * h1, -i12[:, None] * h1, -i12[:, None] * h2, -i22[:, None] * h2]
    right = [b1, b2, b1, b2, h1, h2, h1, h2]
    Fred = sum(_xt_y(x, y) for x, y in zip(left, right))
    dof = int(2 * valid.sum() - 2 * len(g.frames) - 3)
    chi2_dof = chi2 / dof if dof > 0 else math.nan
    scale = max(1.0, chi2_dof) if np.isfinite(chi2_dof) else 1.0
    return TrocarCovariance(covariance_m2=np.linalg.inv(Fred) * scale, chi2_per_dof=chi2_dof, dof=dof, scale=scale)


def _over_markers(x) -> np.ndarray:
    """``x.sum(axis=1)`` of an (n, K) array. For two markers, the one addition numpy's sum
    makes, as a column add: a sum along the short contiguous axis costs 24 x more (0.8 ms
    against 35 µs for 60,000 frames), and these sums were a third of the trocar's covariances."""
    return x[:, 0] + x[:, 1] if x.ndim == 2 and x.shape[1] == 2 else x.sum(axis=1)


#: Rows per BLAS call of :func:`_xt_y`: 3 x 3 x 20,000 stays below OpenBLAS's threading
#: threshold (m·n·k < 65,536 x 4), so no call wakes the BLAS threads.
_XTY_ROWS = 20000


def _xt_y(x, y):
    """``xᵀ y`` for x, y of shape (n, 3), ``Σ_t x_t y_tᵀ``: single-threaded BLAS over row blocks."""
    return sum(x[s:s + _XTY_ROWS].T @ y[s:s + _XTY_ROWS] for s in range(0, len(x), _XTY_ROWS))


def _marker_noise_across(S, b1, b2, valid):
    """Entries ``(b1ᵀΣb1, b1ᵀΣb2, b2ᵀΣb2)`` (n, K) of each marker's noise across its line;
    the identity where the marker is not used."""
    S = np.ascontiguousarray(np.moveaxis(S, (-2, -1), (0, 1)))         # (3, 3, n, K): contiguous entries

    def times(y):                        # Σ y, as its 3 components (n, K)
        return [S[i, 0] * y[:, None, 0] + S[i, 1] * y[:, None, 1] + S[i, 2] * y[:, None, 2] for i in range(3)]

    def dot(x, v):
        return x[:, None, 0] * v[0] + x[:, None, 1] * v[1] + x[:, None, 2] * v[2]

    Sb1, Sb2 = times(b1), times(b2)
    return (np.where(valid, dot(b1, Sb1), 1.0), np.where(valid, dot(b1, Sb2), 0.0),
            np.where(valid, dot(b2, Sb2), 1.0))


def _inv2_entries(a, b, d):
    """Entries of the inverse of symmetric 2 x 2 matrices ``[[a, b], [b, d]]``; as
    numpy.linalg.inv, a singular one is an error."""
    det = a * d - b * b
    if np.any(det == 0):
        raise np.linalg.LinAlgError("Singular matrix")
    return d / det, -b / det, a / det


def _inv2(A):
    """Inverse of a stack of 2 x 2 matrices (..., 2, 2), in closed form."""
    a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
    out = np.empty_like(A)
    det = a * d - b * c
    if np.any(det == 0):                 # as numpy.linalg.inv: a singular matrix is an error, not NaN
        raise np.linalg.LinAlgError("Singular matrix")
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = d / det, -b / det, -c / det, a / det
    return out


def trocar_covariance_sandwich(markers, point_m, *, block_frames: int = 1) -> np.ndarray:
    """Empirical (block-sandwich) covariance of the trocar of :func:`estimate_trocar`.

    The estimator minimises the unweighted ``Σ_k Σ_j |P_k (M_jk - c)|²``; with each frame's
    tilt profiled out its score is ``s_k = -B_k Σ_j r_jk`` (r the offsets across the best
    line through c) and its information ``F = Σ_k f_k B_k B_kᵀ`` with
    ``f_k = n_k - (Σ_j d_jk)² / Σ_j d_jk²``. Then

        Cov(c) = F⁻¹ (Σ_b S_b S_bᵀ) F⁻¹ · n_b / (n_b - 1),   S_b = Σ_{k in block b} s_k

    which needs no noise model: it measures the scatter the data actually have, including
    the correlation a low-pass puts between neighbouring frames (hence blocks of
    ``block_frames`` consecutive frames, longer than that correlation) and model errors
    (a shaft line that misses the trocar because of filtering lag or calibration distortion).

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        The markers the trocar was fitted to (NaN = not used), in time order.
    point_m : array_like, shape (3,)
    block_frames : int
        Frames per block (1 for independent frames).

    Returns
    -------
    ndarray, shape (3, 3)
        Covariance (m²).
    """
    M = _as_markers(markers)
    return _sandwich(_line_geometry(M, point_m, np.isfinite(M).all(axis=-1)), block_frames)


def _sandwich(g: _Lines, block_frames) -> np.ndarray:
    """:func:`trocar_covariance_sandwich` from the shared line geometry."""
    B, d, z, valid = g.B, g.d, g.z, g.valid
    sdd = _over_markers(d * d)
    tilt = (d[..., None] * z).sum(axis=1) / sdd[:, None]
    r = np.where(valid[..., None], z - d[..., None] * tilt[:, None, :], 0.0)
    score = -(B @ r.sum(axis=1)[..., None])[..., 0]                       # (T, 3)
    f = valid.sum(axis=1) - _over_markers(d) ** 2 / sdd
    F = _xt_y(f[:, None] * B[:, :, 0], B[:, :, 0]) + _xt_y(f[:, None] * B[:, :, 1], B[:, :, 1])   # Σ f B Bᵀ
    block = g.frames // max(int(block_frames), 1)
    _, inverse = np.unique(block, return_inverse=True)
    S = np.zeros((inverse.max() + 1, 3))
    for i in range(3):                                                     # per-block sums of the scores
        S[:, i] = np.bincount(inverse, weights=score[:, i], minlength=S.shape[0])
    n_b = S.shape[0]
    if n_b < 4:
        raise MocapValueError(f"the sandwich covariance needs at least 4 blocks of frames, got {n_b}")
    Finv = np.linalg.inv(F)
    return Finv @ (S.T @ S) @ Finv * (n_b / (n_b - 1.0))


def trocar_point_sensitivity(markers, point_m) -> np.ndarray:
    """``∂c/∂M_jk`` of the trocar of :func:`estimate_trocar` w.r.t. every marker sample.

    Linearising the unweighted constrained-line fit at its solution (see
    :func:`trocar_covariance_sandwich` for ``B_k, d_jk, f_k, F``):
    ``δc = F⁻¹ Σ_k B_k Σ_j a_jk B_kᵀ δM_jk`` with ``a_jk = 1 - d_jk Σ_i d_ik / Σ_i d_ik²``
    (each frame's tilt re-fitted), so ``∂c/∂M_jk = a_jk F⁻¹ B_k B_kᵀ``. Used to carry an
    error common to all markers (the calibration's) into the trocar with its correlation.

    Returns
    -------
    ndarray, shape (T, K, 3, 3)
        Zero for samples not used by the fit.
    """
    a, BB, Finv = trocar_point_weights(markers, point_m)
    return np.einsum("tk,ij,tjl->tkil", a, Finv, BB, optimize=True)


def trocar_point_weights(markers, point_m):
    """The factors of :func:`trocar_point_sensitivity`, ``∂c/∂M_jk = a_jk F⁻¹ B_k B_kᵀ``.

    Returns
    -------
    a : ndarray, shape (T, K)
        Zero for samples not used by the fit.
    BB : ndarray, shape (T, 3, 3)
        ``B_k B_kᵀ = I - u_k u_kᵀ``, the projection across frame k's line.
    Finv : ndarray, shape (3, 3)
    """
    M = _as_markers(markers)
    valid = np.isfinite(M).all(axis=-1)
    return _point_weights(_line_geometry(M, point_m, valid))


def _point_weights(g: _Lines):
    """:func:`trocar_point_weights` from the shared line geometry."""
    d, valid = g.d, g.valid
    sdd = _over_markers(d * d)
    sdd[sdd == 0] = 1.0
    a = np.zeros((g.n_total, valid.shape[1]))
    sd = _over_markers(d)
    a[g.frames] = np.where(valid, 1.0 - d * sd[:, None] / sdd[:, None], 0.0)
    f = valid.sum(axis=1) - sd ** 2 / sdd
    BB = np.broadcast_to(np.eye(3), (g.n_total, 3, 3)).copy()
    BB[g.frames] -= g.u[:, :, None] * g.u[:, None, :]
    Finv = np.linalg.inv(np.einsum("t,tij->ij", f, BB[g.frames]))
    return a, BB, Finv


def trocar_uncertainty(markers, marker_covariance, point_m, *, block_frames: int = 1):
    """:func:`trocar_covariance`, :func:`trocar_covariance_sandwich` and :func:`trocar_point_weights` at once.

    The three share each frame's line through the trocar (one closed-form principal axis per
    frame instead of three). Samples count where the marker and its covariance are finite.

    Returns
    -------
    model : TrocarCovariance
    sandwich : ndarray, shape (3, 3), or None
        None when the frames make fewer than 4 blocks.
    weights : tuple
        ``(a, BB, Finv)`` as :func:`trocar_point_weights`.
    """
    M = _as_markers(markers)
    S = np.asarray(marker_covariance, dtype=float)
    if S.shape != M.shape + (3,):
        raise MocapValueError(f"marker_covariance must have shape {M.shape + (3,)}, got {S.shape}")
    g = _line_geometry(M, point_m, np.isfinite(M).all(axis=-1) & np.isfinite(S).all(axis=(-1, -2)))
    try:
        sandwich = _sandwich(g, block_frames)
    except MocapValueError:             # fewer than 4 blocks
        sandwich = None
    return _model_covariance(g, S), sandwich, _point_weights(g)
