"""The tool model: the shaft line through its markers and the tip beyond the distal marker.

``markers`` has shape ``(T, K, 3)``: K >= 2 markers on the shaft ordered proximal -> distal,
metres, lab frame; a marker with a non-finite coordinate is missing in that frame.
"""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

from ._common import _EYE3, _as_markers


def _fit_lines(M: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame shaft line: (point (T,3), unit direction proximal->distal (T,3)); NaN if undefined."""
    T, K, _ = M.shape
    if K == 2:
        d = M[:, 1] - M[:, 0]
        norm = np.linalg.norm(d, axis=1)
        ok = valid.all(axis=1) & (norm > 0)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = d / norm[:, None]
        point = 0.5 * (M[:, 0] + M[:, 1])
    else:
        n = valid.sum(axis=1)
        ok = n >= 2
        Mz = np.where(valid[..., None], M, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            point = Mz.sum(axis=1) / n[:, None]
        D = np.where(valid[..., None], M - point[:, None, :], 0.0)
        S = np.einsum("tki,tkj->tij", D, D)
        S[~ok] = _EYE3
        evals, evecs = np.linalg.eigh(S)
        u = evecs[:, :, 2]
        ok &= evals[:, 2] > 0
        # Orient proximal -> distal: position along u must grow with the marker index.
        idx = np.arange(K, dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            jbar = (valid * idx).sum(axis=1) / n
        along = np.einsum("tki,ti->tk", D, u)
        s = np.sum(np.where(valid, (idx - jbar[:, None]) * along, 0.0), axis=1)
        u = u * np.where(s < 0, -1.0, 1.0)[:, None]
    point = np.where(ok[:, None], point, np.nan)
    u = np.where(ok[:, None], u, np.nan)
    return point, u


def _tips(M, valid, point, u, tip_offset_m) -> np.ndarray:
    K = M.shape[1]
    off = np.asarray(tip_offset_m, dtype=float)
    if off.ndim == 0:
        if not np.isfinite(off):
            raise MocapValueError("tip_offset_m must be finite (m, distal marker -> tip along the shaft)")
        distal = M[:, -1]
        if K > 2:  # project the distal marker onto the fitted line first
            distal = point + np.einsum("ti,ti->t", distal - point, u)[:, None] * u
        tip = distal + off * u
        return np.where(valid[:, -1:], tip, np.nan)
    if off.shape != (K,) or not np.all(np.isfinite(off)):
        raise MocapValueError(
            f"tip_offset_m must be a scalar (distal marker -> tip, m) or K = {K} finite distances "
            f"(each marker -> tip along the shaft, m), got shape {off.shape}"
        )
    proj = point[:, None, :] + np.einsum("tki,ti->tk", M - point[:, None, :], u)[..., None] * u[:, None, :]
    cand = proj + off[None, :, None] * u[:, None, :]
    cand = np.where(valid[..., None], cand, 0.0)
    n = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tip = cand.sum(axis=1) / n[:, None]
    return np.where((n > 0)[:, None], tip, np.nan)


def shaft_axis(markers) -> tuple[np.ndarray, np.ndarray]:
    """Shaft line of every frame from markers on the tool axis.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame, markers ordered proximal -> distal; NaN = missing.

    Returns
    -------
    point : ndarray, shape (T, 3)
        A point on the line: the centroid of the frame's valid markers (for K = 2 the
        midpoint of the two markers).
    direction : ndarray, shape (T, 3)
        Unit vector proximal -> distal. For K = 2 it is ``(M2 - M1)/|M2 - M1|``; for K > 2
        the total-least-squares line (principal eigenvector of the markers' scatter
        matrix), oriented so that the position along it grows with the marker index.

    Both are NaN in frames with fewer than 2 valid (distinct) markers.
    """
    M = _as_markers(markers)
    valid = np.all(np.isfinite(M), axis=-1)
    return _fit_lines(M, valid)


def tool_tip(markers, *, tip_offset_m) -> np.ndarray:
    """Tip position from shaft markers.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame, ordered proximal -> distal; NaN = missing.
    tip_offset_m : float or array_like, shape (K,)
        Scalar: distance (m) from the distal marker to the tip along the shaft, so
        ``tip = M_K + tip_offset_m * u`` (for K > 2 the distal marker is first projected
        onto the fitted line); the tip is NaN when the distal marker is missing.
        Array of K values: distance from each marker to the tip; the tip is the mean of
        the valid markers' (projected) estimates, so it survives a missing distal marker.

    Returns
    -------
    tip : ndarray, shape (T, 3)
        Metres, lab frame; NaN where the shaft line or the needed markers are missing.
    """
    M = _as_markers(markers)
    valid = np.all(np.isfinite(M), axis=-1)
    point, u = _fit_lines(M, valid)
    return _tips(M, valid, point, u, tip_offset_m)
