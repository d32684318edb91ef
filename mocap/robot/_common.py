"""Array checks and small vector helpers shared by the tool, trocar and RCM modules."""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

_EYE3 = np.eye(3)


def _as_markers(markers) -> np.ndarray:
    M = np.asarray(markers, dtype=float)
    if M.ndim != 3 or M.shape[-1] != 3:
        raise MocapValueError(
            f"markers must have shape (T, K, 3) (frames, shaft markers proximal->distal, xyz in m), "
            f"got {M.shape}; for a single frame use markers[None]"
        )
    if M.shape[1] < 2:
        raise MocapValueError(
            f"a shaft line needs at least 2 markers per frame, got K = {M.shape[1]}"
        )
    if np.isinf(M).any():
        raise MocapValueError("markers contain infinite values; use NaN for missing markers")
    return M


def _as_point(p, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise MocapValueError(f"{name} must be a finite 3-vector (m, lab frame), got {np.asarray(p).tolist()!r}")
    return p


def _as_vectors(v, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.ndim != 2 or v.shape[-1] != 3:
        raise MocapValueError(f"{name} must have shape (T, 3), got {v.shape}")
    return v


def _broadcast_1d(name_values: dict) -> list[np.ndarray]:
    arrays = {k: np.asarray(v, dtype=float) for k, v in name_values.items()}
    try:
        out = np.broadcast_arrays(*arrays.values())
    except ValueError as exc:
        shapes = ", ".join(f"{k}{a.shape}" for k, a in arrays.items())
        raise MocapValueError(f"joint arrays must have the same shape (T,) or be scalars; got {shapes}") from exc
    return [np.array(a, dtype=float) for a in out]


def _unit_rows(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, v / n, np.nan)


def _projectors(u: np.ndarray) -> np.ndarray:
    """``I - u u^T`` for unit rows u, shape (T, 3, 3)."""
    return _EYE3 - u[:, :, None] * u[:, None, :]


def _unwrap_finite(phi: np.ndarray) -> np.ndarray:
    ok = np.isfinite(phi)
    if ok.sum() > 1:
        phi = phi.copy()
        phi[ok] = np.unwrap(phi[ok])
    return phi


def _angles_from_rcm_direction(uc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # phi2 = asin(u_x), written with atan2 so it keeps full precision near |phi2| -> pi/2.
    phi2 = np.arctan2(uc[..., 0], np.hypot(uc[..., 1], uc[..., 2]))
    phi1 = np.arctan2(-uc[..., 1], uc[..., 2])
    return phi1, phi2
