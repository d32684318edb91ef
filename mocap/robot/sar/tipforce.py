"""Force at the manipulator tip from the sensor force at A (§d).

Unknowns per pose: ``F_D`` (3) and the support reaction ``F_B = F_B1 u1 + F_B2 u2`` (2),
with ``u1 = unit(g_vec x r_AB)`` (horizontal, normal to the vertical plane of the stick) and
``u2 = unit(u1 x r_AB)`` (in that plane, perpendicular to the stick, up). Moments about A and
the force balance give the 6 x 5 system (d.1)

    [ [r_AD]x   r_AB x u1   r_AB x u2 ] [F_D ]   [ -r_AC x F_C ]
    [   I3         u1          u2     ] [F_B1] = [ -F_A - F_C  ]
                                        [F_B2]

of rank 5 (the moment along the stick is identically zero), solved per pose by least
squares (batched SVD). The closed form (d.2, d = 0) is

    F_D = -(S·u) u + (|AB| P S - |AC| P F_C) / (L - |AB|),   F_B = -P S - P F_D,

with ``S = F_A + F_C`` and ``P = I - u uᵀ``. The paper's 5 x 5 (moment-Y row dropped) is
singular for a horizontal stick and is not used.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from ._util import dot, finite_scalar, gravity_vector, norm, poses, positive_scalar, skew

#: Reason codes of :class:`TipForceEstimate` (``reason`` array values).
REASON_OK = "ok"
REASON_NONFINITE = "nonfinite_input"
REASON_SUPPORT_AT_A = "support_at_A"
REASON_TIP_NEAR_SUPPORT = "tip_near_support"

REASONS = {
    REASON_OK: "solved",
    REASON_NONFINITE: "A, B or F_A is NaN/inf in this pose",
    REASON_SUPPORT_AT_A: "|AB| is (nearly) zero: the stick direction is undefined (d.3.3)",
    REASON_TIP_NEAR_SUPPORT: (
        "L - |AB| is below the margin: the tip is at the support, so F_D (perpendicular) and F_B "
        "cannot be separated (d.3.1)"
    ),
}


@dataclass(frozen=True)
class TipForceEstimate:
    """Tip and support forces estimated from the sensor force (frame 0, N).

    Attributes
    ----------
    force_n : ndarray, shape (n, 3)
        ``F_D``, force on the tip by the environment (the tool pushes on the tissue with
        ``-F_D``). NaN where ``valid`` is False.
    support_force_n : ndarray, shape (n, 3)
        ``F_B``, support reaction (perpendicular to the stick). NaN where invalid.
    support_components_n : ndarray, shape (n, 2)
        ``(F_B1, F_B2)`` along ``u1`` (horizontal) and ``u2`` (vertical plane, up).
    valid : ndarray of bool, shape (n,)
        False for singular configurations (not solved), see ``reason``.
    reason : ndarray of str, shape (n,)
        One of :data:`REASONS` (``"ok"`` where valid).
    noise_gain : ndarray, shape (n,)
        Gain ``|AB| / (L - |AB|)`` from sensor noise perpendicular to the stick to the
        perpendicular tip force (the axial gain is 1). NaN where invalid.
    vertical_stick : ndarray of bool, shape (n,)
        Stick (nearly) vertical: F_D is unaffected, but ``u1``/``u2`` were replaced by an
        arbitrary perpendicular pair, so the labels of ``support_components_n`` carry no
        "lateral/vertical" meaning there (d.3.2).
    method : str
        ``"lstsq"`` or ``"closed_form"``.
    """

    force_n: np.ndarray
    support_force_n: np.ndarray
    support_components_n: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    noise_gain: np.ndarray
    vertical_stick: np.ndarray
    method: str


def support_basis(r_AB, *, vertical_tol: float = 1e-6):
    """Directions ``u1``, ``u2`` of the support reaction for stick vectors ``r_AB`` (n, 3).

    Returns ``u1, u2`` (n, 3) and the boolean mask (n,) of (nearly) vertical sticks, where
    ``|e_y x r_AB| < vertical_tol |r_AB|`` and the pair is built from ``e_x x r_AB`` instead.
    """
    r = np.asarray(r_AB, dtype=float)
    rn = norm(r)
    a = np.cross(np.array([0.0, -1.0, 0.0]), r)  # unit-g version of g_vec x r_AB
    an = norm(a)
    vert = an < vertical_tol * rn
    if np.any(vert):
        alt = np.cross(np.array([1.0, 0.0, 0.0]), r)
        a = np.where(vert[:, None], alt, a)
        an = norm(a)
    u1 = a / an[:, None]
    b = np.cross(u1, r)
    u2 = b / norm(b)[:, None]
    return u1, u2, vert


def estimate_tip_force(
    A,
    B,
    F_A,
    *,
    mass_kg: float,
    com_m: float,
    L: float,
    method: str = "lstsq",
    margin_m: float = 0.05,
    min_ab_m: float = 1e-3,
    vertical_tol: float = 1e-6,
    g: float = 9.81,
) -> TipForceEstimate:
    """Estimate the tip force F_D (and the support reaction) from the sensor force F_A (§d).

    Parameters
    ----------
    A : array_like, shape (n, 3) or (3,)
        U-joint centre per pose, frame 0 (m).
    B : array_like, shape (n, 3) or (3,)
        Support point, frame 0 (m).
    F_A : array_like, shape (n, 3) or (3,)
        Force on the manipulator by the robot at A, frame 0 (N). NaN rows are flagged.
    mass_kg, com_m : float, keyword-only
        Manipulator mass (kg) and |AC| (m), e.g. from :func:`identify_inertial`.
    L : float, keyword-only
        Manipulator length |AD| (m); the tip is ``D = A + L u`` (d = 0).
    method : {"lstsq", "closed_form"}, keyword-only
        6 x 5 least squares per pose (d.1) or the closed form (d.2); they agree to rounding.
    margin_m : float, keyword-only
        Poses with ``L - |AB| < margin_m`` are flagged invalid (tip at the support, d.3.1).
    min_ab_m : float, keyword-only
        Poses with ``|AB| < min_ab_m`` are flagged invalid (d.3.3).
    vertical_tol : float, keyword-only
        Sine of the angle to vertical below which the support directions are rebuilt (d.3.2).
    g : float, keyword-only
        Gravity (m/s²).

    Returns
    -------
    TipForceEstimate
    """
    if method not in ("lstsq", "closed_form"):
        raise MocapValueError(f"method must be 'lstsq' or 'closed_form', got {method!r}")
    A, B, F = poses((A, "A"), (B, "B"), (F_A, "F_A"), allow_nan=True)
    m = positive_scalar(mass_kg, "mass_kg", allow_zero=True)
    c = finite_scalar(com_m, "com_m")
    L = positive_scalar(L, "L")
    margin = positive_scalar(margin_m, "margin_m", allow_zero=True)
    gv = gravity_vector(g)
    n = A.shape[0]
    finite = np.isfinite(A).all(1) & np.isfinite(B).all(1) & np.isfinite(F).all(1)
    r = np.where(finite[:, None], B - A, np.nan)
    ab = norm(r)
    reason = np.full(n, REASON_OK, dtype=object)
    reason[~finite] = REASON_NONFINITE
    reason[finite & ~(ab >= min_ab_m)] = REASON_SUPPORT_AT_A
    reason[finite & (ab >= min_ab_m) & (L - ab < margin)] = REASON_TIP_NEAR_SUPPORT
    valid = reason == REASON_OK
    reason = reason.astype(str)

    FD = np.full((n, 3), np.nan)
    FB = np.full((n, 3), np.nan)
    comp = np.full((n, 2), np.nan)
    gain = np.full(n, np.nan)
    vert_all = np.zeros(n, dtype=bool)
    if np.any(valid):
        rv, abv, Fv = r[valid], ab[valid], F[valid]
        u = rv / abv[:, None]
        FC = m * gv
        u1, u2, vert = support_basis(rv, vertical_tol=vertical_tol)
        if method == "lstsq":
            k = rv.shape[0]
            Mx = np.zeros((k, 6, 5))
            Mx[:, :3, :3] = skew(L * u)
            Mx[:, :3, 3] = np.cross(rv, u1)
            Mx[:, :3, 4] = np.cross(rv, u2)
            Mx[:, 3:, :3] = np.eye(3)
            Mx[:, 3:, 3] = u1
            Mx[:, 3:, 4] = u2
            rhs = np.concatenate([-np.cross(c * u, FC), -Fv - FC], axis=1)
            U, s, Vt = np.linalg.svd(Mx, full_matrices=False)
            x = np.einsum("kji,kj->ki", Vt, np.einsum("kji,kj->ki", U, rhs) / s)
            fd = x[:, :3]
            fb = x[:, 3:4] * u1 + x[:, 4:5] * u2
            cmp = x[:, 3:]
        else:
            S = Fv + FC
            Su = dot(S, u)

            def perp(v):
                return v - dot(v, u)[:, None] * u

            PFC = perp(np.broadcast_to(FC, S.shape))
            fd = -Su[:, None] * u + (abv[:, None] * perp(S) - c * PFC) / (L - abv)[:, None]
            fb = -perp(S) - perp(fd)
            cmp = np.column_stack([dot(fb, u1), dot(fb, u2)])
        FD[valid], FB[valid], comp[valid] = fd, fb, cmp
        gain[valid] = abv / (L - abv)
        vert_all[valid] = vert
    if not np.all(valid):
        bad = ~valid
        kinds = ", ".join(f"{np.sum(reason == k)} {k}" for k in np.unique(reason[bad]))
        warnings.warn(
            f"{int(bad.sum())} of {n} pose(s) not solved ({kinds}); their forces are NaN, see .reason",
            MocapWarning,
            stacklevel=2,
        )
    return TipForceEstimate(
        force_n=FD,
        support_force_n=FB,
        support_components_n=comp,
        valid=valid,
        reason=reason,
        noise_gain=gain,
        vertical_stick=vert_all,
        method=method,
    )
