"""The trocar over sliding windows, every window fitted at once (docs/equations.md §g).

:func:`estimate_trocar_windows` follows a drifting fulcrum. Each window is the same
constrained-line maximum likelihood as :func:`~mocap.robot.trocar.estimate_trocar`
(closest-point start, SQUAREM-accelerated alternation), but the windows of a trial are
iterated together as one batch: the shaft lines are found once for the whole trial, the
closest-point starts come from one batched solve, and each iteration evaluates every
window still running in one vectorised step. A 10-minute trial has about 240 windows of
5 s; fitted one by one they took seconds.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

from ._common import (
    _EYE3,
    PARALLEL_TOL,
    _as_markers,
    _projectors,
    _weights,
    scatter_principal_axis,
)
from .tool import shaft_lines


@dataclass(frozen=True, eq=False)
class TrocarDrift:
    """Summary of trocar estimates over sliding windows.

    Attributes
    ----------
    reference_m : ndarray, shape (3,)
        Component-wise median of the window estimates (m, lab frame).
    max_deviation_m, rms_deviation_m : float
        Largest and RMS distance of the window estimates from ``reference_m``.
    drift_rate_m_s : ndarray, shape (3,)
        Slope of a straight-line LS fit of the window estimates against time (m/s).
    n_windows, n_failed : int
        Windows, and windows where no estimate could be made (NaN rows in ``points``).
    excursion_deg, along_axis_sd_factor, rms_miss_m : ndarray, shape (W,)
        Per-window quality figures (see :class:`~mocap.robot.trocar.TrocarEstimate`); NaN
        for failed windows.
    converged : ndarray of bool, shape (W,)
    """

    reference_m: np.ndarray
    max_deviation_m: float
    rms_deviation_m: float
    drift_rate_m_s: np.ndarray
    n_windows: int
    n_failed: int
    excursion_deg: np.ndarray
    along_axis_sd_factor: np.ndarray
    rms_miss_m: np.ndarray
    converged: np.ndarray


def estimate_trocar_windows(markers, *, rate_hz: float, window_s: float, step_s: float,
                            weights=None, tol_m: float = 1e-9, max_iter: int = 200,
                            min_excursion_deg: float = 10.0):
    """Trocar estimates over sliding windows, to see whether the fulcrum drifts.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame; frame i is at time ``i / rate_hz``.
    rate_hz : float
        Sampling rate (Hz).
    window_s, step_s : float
        Window length and step (s); rounded to whole frames (window >= 2 frames).
    weights, tol_m, max_iter, min_excursion_deg
        As in :func:`~mocap.robot.trocar.estimate_trocar`, applied to every window.

    Returns
    -------
    times_s : ndarray, shape (W,)
        Centre time of each window (s).
    points : ndarray, shape (W, 3)
        ML trocar estimate per window (m, lab frame); NaN where a window failed (too few
        usable frames or parallel lines).
    drift : TrocarDrift

    Warns
    -----
    MocapWarning
        Once, summarising windows that failed, had a small excursion or did not converge.
    """
    M = _as_markers(markers)
    T = M.shape[0]
    if not (rate_hz > 0 and window_s > 0 and step_s > 0):
        raise MocapValueError("rate_hz, window_s and step_s must be > 0")
    if not (tol_m > 0) or int(max_iter) < 0:
        raise MocapValueError("tol_m must be > 0 and max_iter >= 0")
    w_all = _weights(weights, T)
    n_win = max(2, int(round(window_s * rate_hz)))
    n_step = max(1, int(round(step_s * rate_hz)))
    if n_win > T:
        raise MocapValueError(
            f"window of {window_s:g} s ({n_win} frames at {rate_hz:g} Hz) is longer than the trial "
            f"({T} frames); shorten window_s"
        )
    starts = np.arange(0, T - n_win + 1, n_step)
    times = (starts + (n_win - 1) / 2.0) / rate_hz
    fit = _fit_windows(M, w_all, starts[:, None] + np.arange(n_win), tol_m=tol_m, max_iter=int(max_iter))
    drift = _summary(times, fit)
    _warn(fit, len(starts), window_s, min_excursion_deg, int(max_iter))
    return times, fit["points"], drift


def _fit_windows(M, w_all, frames, *, tol_m, max_iter):
    """Every window's closest-point start, ML fit and quality figures (dict of (W, ...) arrays)."""
    valid = np.all(np.isfinite(M), axis=-1)
    point, u_free = shaft_lines(M, valid)
    usable = np.all(np.isfinite(u_free), axis=1) & (w_all > 0)
    w = np.where(usable, w_all, 0.0)[frames]                     # (W, n); 0 drops a frame
    n_use = (w > 0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = w * (n_use / w.sum(axis=1))[:, None]                # mean 1 over the used frames
    w = np.nan_to_num(w)
    uf = np.nan_to_num(u_free)[frames]
    a = np.nan_to_num(point)[frames]
    P = _projectors(uf)
    A = np.einsum("wt,wtij->wij", w, P)
    b = np.einsum("wt,wtij,wtj->wi", w, P, a)
    ev = np.linalg.eigvalsh(A)
    ok = (n_use >= 2) & (ev[:, 0] > PARALLEL_TOL * ev[:, 2])
    W = len(frames)
    out = {k: np.full(W, np.nan) for k in ("excursion_deg", "along_axis_sd_factor", "rms_miss_m")}
    out.update(points=np.full((W, 3), np.nan), converged=np.zeros(W, bool), ok=ok)
    if not ok.any():
        return out
    c_ls = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    Mw, vw = np.nan_to_num(M)[frames[ok]], valid[frames[ok]]
    if max_iter > 0:
        c, u, converged = _ml_fit_windows(Mw, vw, w[ok], c_ls, tol_m=tol_m, max_iter=max_iter)
    else:
        c, u, converged = c_ls, uf[ok], np.zeros(int(ok.sum()), bool)
    u = u * np.where(np.einsum("wti,wti->wt", u, uf[ok]) < 0, -1.0, 1.0)[..., None]
    out["points"][ok], out["converged"][ok] = c, converged
    for key, value in _quality(c, u, w[ok], uf[ok], a[ok]).items():
        out[key][ok] = value
    return out


def _ml_fit_windows(Mw, vw, w, c_start, *, tol_m, max_iter):
    """The SQUAREM-accelerated constrained-line ML of ``trocar._ml_fit``, for B windows at once.

    Each window follows exactly the sequence of the single-window fit (two G steps, an
    S3 extrapolation kept only if F does not rise, a fallback to the plain steps
    otherwise); windows leave the batch as they converge.

    Parameters
    ----------
    Mw : ndarray, shape (B, n, K, 3)
    vw : ndarray of bool, shape (B, n, K)
    w : ndarray, shape (B, n)
        Frame weights (0: not used).
    c_start : ndarray, shape (B, 3)

    Returns
    -------
    c : (B, 3), u : (B, n, 3) best lines through the last iterate, converged : (B,) bool
    """
    B = len(c_start)
    Msum = np.where(vw[..., None], Mw, 0.0).sum(axis=2)
    wn = w * vw.sum(axis=2)
    # coordinates as contiguous (3, K, B, n) planes: the scatter matrices entry by entry
    Mt, vt = np.ascontiguousarray(np.transpose(Mw, (3, 2, 0, 1))), np.ascontiguousarray(np.moveaxis(vw, 2, 0))
    c0 = c_start.copy()
    result = c_start.copy()
    u_last = np.zeros(Mw.shape[:2] + (3,))
    n_iter = np.zeros(B, np.int64)
    converged = np.zeros(B, bool)
    running = np.ones(B, bool)
    safe, has_safe, F_check = np.zeros((B, 3)), np.zeros(B, bool), np.full(B, np.inf)

    def G(sel, c):
        # explicit products: einsum is slow on these many small (3 x 3, K markers) blocks
        D = np.where(vt[:, sel], Mt[:, :, sel] - c.T[:, None, :, None], 0.0)      # (3, K, b, n)
        shape = D.shape[2:]
        lam, u, trace = scatter_principal_axis(D.reshape(3, D.shape[1], -1))
        lam, u, trace = lam.reshape(shape), u.reshape(shape + (3,)), trace.reshape(shape)
        ws, Ms = w[sel], Msum[sel]
        F = (ws * (trace - lam)).sum(axis=1)
        A = wn[sel].sum(axis=1)[:, None, None] * _EYE3 - np.matmul((u * wn[sel][..., None]).transpose(0, 2, 1), u)
        along = (u * Ms).sum(axis=2)
        rhs = np.matmul(ws[:, None, :], Ms)[:, 0] - np.matmul((ws * along)[:, None, :], u)[:, 0]
        u_last[sel] = u
        n_iter[sel] += 1
        return np.linalg.solve(A, rhs[..., None])[..., 0], F

    def finish(sel, c, done):
        result[sel], converged[sel], running[sel] = c, done, False

    while running.any():
        sel = np.flatnonzero(running)
        capped = n_iter[sel] >= max_iter
        finish(sel[capped], c0[sel[capped]], False)
        sel = sel[~capped]
        if not sel.size:
            break
        c1, F0 = G(sel, c0[sel])
        back = has_safe[sel] & (F0 > F_check[sel] + 1e-12 * np.abs(F_check[sel]))
        c0[sel[back]], has_safe[sel] = safe[sel[back]], False   # extrapolation overshot
        sel, c1 = sel[~back], c1[~back]
        done = np.linalg.norm(c1 - c0[sel], axis=1) < tol_m
        finish(sel[done], c1[done], True)
        sel, c1 = sel[~done], c1[~done]
        capped = n_iter[sel] >= max_iter
        finish(sel[capped], c1[capped], False)
        sel, c1 = sel[~capped], c1[~capped]
        if not sel.size:
            continue
        c2, F1 = G(sel, c1)
        done = np.linalg.norm(c2 - c1, axis=1) < tol_m
        finish(sel[done], c2[done], True)
        keep = ~done
        sel, c1, c2, F1 = sel[keep], c1[keep], c2[keep], F1[keep]
        _extrapolate(sel, c0, c1, c2, F1, safe, has_safe, F_check)
    return result, u_last, converged


def _extrapolate(sel, c0, c1, c2, F1, safe, has_safe, F_check):
    """SQUAREM S3 step of each window in ``sel`` (in place on c0, safe, has_safe, F_check)."""
    r = c1 - c0[sel]
    v = (c2 - c1) - r
    nv = np.linalg.norm(v, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        alpha = np.where(nv > 0, -np.linalg.norm(r, axis=1) / nv, -1.0)
    plain = alpha >= -1.0
    c0[sel[plain]] = c2[plain]
    ex, al = sel[~plain], alpha[~plain][:, None]
    c0[ex] = c0[ex] - 2.0 * al * r[~plain] + al**2 * v[~plain]
    safe[ex], F_check[ex], has_safe[ex] = c2[~plain], F1[~plain], True


def _quality(c, u, w, uf, a):
    """Per-window excursion, along-axis SD factor and RMS miss distance (as TrocarEstimate)."""
    used = w > 0
    A = w.sum(axis=1)[:, None, None] * _EYE3 - np.matmul((u * w[..., None]).transpose(0, 2, 1), u)   # Σ w (I - u uᵀ)
    lam_min = np.linalg.eigvalsh(A)[:, 0]
    mean_dir = np.einsum("wt,wti->wi", w, u)
    mean_dir /= np.linalg.norm(mean_dir, axis=1, keepdims=True)
    theta = np.arctan2(np.linalg.norm(np.cross(u, mean_dir[:, None, :]), axis=2),
                       np.einsum("wti,wi->wt", u, mean_dir))
    excursion = np.degrees(np.sqrt(1.5 * (w * theta**2).sum(axis=1) / w.sum(axis=1)))
    miss2 = np.where(used, np.sum(np.cross(c[:, None, :] - a, uf) ** 2, axis=2), 0.0)
    with np.errstate(divide="ignore"):
        sd_factor = np.where(lam_min > 0, 1.0 / np.sqrt(np.maximum(lam_min, 0.0)), np.inf)
    return {"excursion_deg": excursion, "along_axis_sd_factor": sd_factor,
            "rms_miss_m": np.sqrt(miss2.sum(axis=1) / used.sum(axis=1))}


def _summary(times, fit) -> TrocarDrift:
    points = fit["points"]
    ok = np.all(np.isfinite(points), axis=1)
    if ok.any():
        ref = np.median(points[ok], axis=0)
        dev = np.linalg.norm(points[ok] - ref, axis=1)
        max_dev, rms_dev = float(dev.max()), float(np.sqrt(np.mean(dev**2)))
    else:
        ref, max_dev, rms_dev = np.full(3, np.nan), math.nan, math.nan
    if ok.sum() >= 2:
        tc = times[ok] - times[ok].mean()
        rate = (tc @ (points[ok] - points[ok].mean(axis=0))) / (tc @ tc)
    else:
        rate = np.full(3, np.nan)
    return TrocarDrift(reference_m=ref, max_deviation_m=max_dev, rms_deviation_m=rms_dev,
                       drift_rate_m_s=rate, n_windows=len(times), n_failed=int((~fit["ok"]).sum()),
                       excursion_deg=fit["excursion_deg"], along_axis_sd_factor=fit["along_axis_sd_factor"],
                       rms_miss_m=fit["rms_miss_m"], converged=fit["converged"])


def _warn(fit, W, window_s, min_excursion_deg, max_iter):
    ok = fit["ok"]
    problems = []
    if (~ok).any():
        problems.append(f"{int((~ok).sum())} failed (too few frames or parallel lines)")
    n_small = int((fit["excursion_deg"][ok] < min_excursion_deg).sum())
    if n_small:
        problems.append(f"{n_small} with excursion below +/-{min_excursion_deg:g} deg")
    n_nonconv = int((~fit["converged"][ok]).sum()) if max_iter > 0 else 0
    if n_nonconv:
        problems.append(f"{n_nonconv} not converged")
    if problems:
        warnings.warn(
            f"trocar windows ({W} of {window_s:g} s): " + "; ".join(problems)
            + "; their estimates are unreliable (lengthen window_s or pivot more)",
            MocapWarning, stacklevel=3,
        )
