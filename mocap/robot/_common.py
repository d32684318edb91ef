"""Array checks and small vector helpers shared by the tool, trocar and RCM modules."""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError
from mocap.core.timegrid import time_grid

#: Lines whose LS normal matrix has lambda_min / lambda_max below this are "all parallel".
PARALLEL_TOL = 1e-10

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


def principal_axis(S: np.ndarray):
    """Largest eigenvalue and its unit eigenvector of symmetric PSD 3 x 3 matrices, vectorised.

    Closed form instead of a LAPACK call per matrix (``numpy.linalg.eigh`` costs about a
    microsecond per 3 x 3, which dominates the trocar fit on long trials): the largest root of
    the characteristic cubic by the trigonometric formula, the eigenvector as the longest
    cross product of two rows of ``S - λ I``. Matrices whose largest eigenvalue is not well
    separated (near-isotropic scatter, where that construction loses accuracy) go to eigh.

    Parameters
    ----------
    S : ndarray, shape (T, 3, 3)

    Returns
    -------
    lam : ndarray, shape (T,)
    u : ndarray, shape (T, 3)
        Sign arbitrary.
    """
    S = np.asarray(S, dtype=float)
    lam, u, slow = _principal_axis_closed_form(S[:, 0, 0], S[:, 1, 1], S[:, 2, 2], S[:, 0, 1], S[:, 0, 2],
                                               S[:, 1, 2])
    if slow.any():
        ev, vec = np.linalg.eigh(S[slow])
        lam[slow], u[slow] = ev[:, 2], vec[:, :, 2]
    return lam, u


def principal_axis_components(sxx, syy, szz, sxy, sxz, syz):
    """:func:`principal_axis` of the symmetric matrices given by their six entries, each (T,).

    The same numbers as ``principal_axis`` of the assembled (T, 3, 3) stack, without
    assembling it: callers that build the scatter matrices entry by entry (contiguous
    arrays, a few times faster than a (T, 3, 3) einsum) pass them here.

    Returns
    -------
    lam : ndarray, shape (T,)
    u : ndarray, shape (T, 3)
        Sign arbitrary.
    """
    T = len(sxx)
    lam, u, slow = np.empty(T), np.empty((T, 3)), np.empty(T, bool)
    for sl in _chunks(T):
        lam[sl], u[sl], slow[sl] = _principal_axis_closed_form(sxx[sl], syy[sl], szz[sl], sxy[sl], sxz[sl], syz[sl])
    if slow.any():
        rows = [[sxx, sxy, sxz], [sxy, syy, syz], [sxz, syz, szz]]
        S = np.stack([np.stack([x[slow] for x in row], axis=-1) for row in rows], axis=-2)
        ev, vec = np.linalg.eigh(S)
        lam[slow], u[slow] = ev[:, 2], vec[:, :, 2]
    return lam, u


def scatter_principal_axis(D):
    """Principal axis of each frame's scatter matrix ``S = sum_j D_j D_jᵀ``, from the offsets.

    Parameters
    ----------
    D : ndarray, shape (3, K, T)
        Offsets of K markers from a point (m), coordinate-major (contiguous planes).

    Returns
    -------
    lam : ndarray, shape (T,)
        Largest eigenvalue of S (m²).
    u : ndarray, shape (T, 3)
        Its unit eigenvector, sign arbitrary.
    trace : ndarray, shape (T,)
        ``trace(S)`` (m²).

    For two markers these are the same numbers as :func:`principal_axis` and ``trace`` of
    ``einsum("tki,tkj->tij", D, D)`` (for more, the sums over the markers may round differently).
    """
    T = D.shape[-1]
    lam, u, trace, slow = np.empty(T), np.empty((T, 3)), np.empty(T), np.empty(T, bool)
    for sl in _chunks(T):
        Dc = D[..., sl]
        sxx, syy, szz, sxy, sxz, syz = ((Dc[i] * Dc[j]).sum(axis=0) for i, j in _ENTRIES)
        lam[sl], u[sl], slow[sl] = _principal_axis_closed_form(sxx, syy, szz, sxy, sxz, syz)
        trace[sl] = sxx + syy + szz
    if slow.any():
        S = np.einsum("ikt,jkt->tij", D[..., slow], D[..., slow])
        ev, vec = np.linalg.eigh(S)
        lam[slow], u[slow] = ev[:, 2], vec[:, :, 2]
    return lam, u, trace


#: Elements per chunk of the closed forms' elementwise work: its dozens of temporaries
#: stay in the L2 cache (2.5 x faster than whole 60,000-frame arrays, measured).
CHUNK = 16384


_ENTRIES = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _chunks(n: int):
    return [slice(s, min(s + CHUNK, n)) for s in range(0, n, CHUNK)]


#: Rows per BLAS call of :func:`rows_times`: 16,384 x 3 x 3 stays below OpenBLAS's threading
#: threshold for a matrix product (m·n·k < 65,536 x 4), 3,000 x 3 below the one for a
#: matrix-vector product (m·n < 2,304 x 4), so every call runs on the calling thread.
BLAS_ROWS, BLAS_ROWS_VECTOR = 16384, 3000


def rows_times(X: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``X @ A`` for many rows X (N, 3) and a small A (3, m) or (3,), in row blocks.

    One call on 60,000 rows wakes OpenBLAS's threads, which on a busy machine cost ten times
    the product itself (90 vs 9 ms for tool_velocities' six rotations, measured). Every
    row's result comes from the same kernel either way: the same numbers as ``X @ A``.
    """
    X = np.asarray(X)
    n = BLAS_ROWS if np.ndim(A) == 2 else BLAS_ROWS_VECTOR
    if len(X) <= n:
        return X @ A
    out = np.empty((len(X),) + np.shape(A)[1:])
    for s in range(0, len(X), n):
        out[s:s + n] = X[s:s + n] @ A
    return out


def _principal_axis_closed_form(a, b, c, d, e, f):
    """Largest root and eigenvector of ``[[a, d, e], [d, b, f], [e, f, c]]`` (each (T,)) in
    closed form, and a mask of the matrices that need eigh instead."""
    q = (a + b + c) / 3.0
    A, B, C = a - q, b - q, c - q
    p = np.sqrt((A * A + B * B + C * C + 2.0 * (d * d + e * e + f * f)) / 6.0)
    ok = p > 1e-12 * np.maximum(np.abs(q), 1e-300)
    ps = np.where(ok, p, 1.0)
    det = A * (B * C - f * f) - d * (d * C - f * e) + e * (d * f - B * e)
    phi = np.arccos(np.clip(det / (2.0 * ps**3), -1.0, 1.0)) / 3.0
    lam = q + 2.0 * p * np.cos(phi)
    lam_mid = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    al, bl, cl = a - lam, b - lam, c - lam
    cands = (  # r0 x r1, r0 x r2, r1 x r2 with the rows of S - lam I
        (d * f - e * bl, e * d - al * f, al * bl - d * d),
        (d * cl - e * f, e * e - al * cl, al * f - d * e),
        (bl * cl - f * f, f * e - d * cl, d * f - bl * e),
    )
    ux, uy, uz = cands[0]
    best = ux * ux + uy * uy + uz * uz
    for cx, cy, cz in cands[1:]:          # the longest of the three (ties keep the earlier)
        m = cx * cx + cy * cy + cz * cz
        take = m > best
        ux, uy, uz = np.where(take, cx, ux), np.where(take, cy, uy), np.where(take, cz, uz)
        best = np.where(take, m, best)
    norm = np.sqrt(best)
    div = np.where(norm > 0, norm, 1.0)
    u = np.stack([ux / div, uy / div, uz / div], axis=1)
    # well separated: the gap to the middle eigenvalue is a fair share of the largest
    slow = ~ok | ~(lam - lam_mid > 1e-6 * np.maximum(lam, 1e-300)) | ~(norm > 0)
    return lam, u, slow


def orthonormal_complement(u: np.ndarray) -> np.ndarray:
    """An orthonormal basis of the plane across each unit vector, in closed form.

    Duff et al. (2017), "Building an orthonormal basis, revisited" (JCGT 6(1)): branch-free
    and exact for every direction, the sign of ``u_z`` choosing the stable formula.

    Parameters
    ----------
    u : ndarray, shape (T, 3)
        Unit vectors.

    Returns
    -------
    ndarray, shape (T, 3, 2)
        Columns ``b1, b2`` with ``b1 · b2 = b_i · u = 0`` and ``|b_i| = 1``; ``(b1, b2, u)``
        is right-handed.
    """
    x, y, z = u[:, 0], u[:, 1], u[:, 2]
    sign = np.where(z >= 0.0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    B = np.empty(u.shape + (2,))
    B[:, 0, 0], B[:, 1, 0], B[:, 2, 0] = 1.0 + sign * x * x * a, sign * b, -sign * x
    B[:, 0, 1], B[:, 1, 1], B[:, 2, 1] = b, sign + y * y * a, -y
    return B


def _projectors(u: np.ndarray) -> np.ndarray:
    """``I - u u^T`` for unit rows u: (..., 3) -> (..., 3, 3)."""
    return _EYE3 - u[..., :, None] * u[..., None, :]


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


def _weights(weights, T: int) -> np.ndarray:
    if weights is None:
        return np.ones(T)
    w = np.asarray(weights, dtype=float)
    if w.shape != (T,):
        raise MocapValueError(f"weights must have shape (T,) = ({T},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise MocapValueError("weights must be finite and >= 0 (0 drops a frame)")
    return w


def uniform_step(time_s) -> float | None:
    """The step h (s) of sample times that lie on one grid ``t0 + k h``, else None.

    The grid test is :func:`mocap.core.timegrid.time_grid` (every stamp within its written
    rounding plus 0.5 % of a step of the grid), the same that the readers and the C3D writer
    apply, so times a reader accepted as even are even here too.

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Increasing sample times (s), T >= 2.
    """
    grid = time_grid(time_s)
    return grid.step_s if grid.ok else None
