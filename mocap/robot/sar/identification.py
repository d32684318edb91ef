"""Inertial identification of the SAR manipulator: mass and COM distance (§c).

Moments about the support B of the forces on the manipulator (eq 14, F_B drops out):
``r_BA x F_A + r_BC x F_C = 0`` with ``r_BC = r_BA (|r_AB| - |r_AC|)/|r_AB|`` (eq 15) and
``F_C = (0, -m g, 0)``. With the unknowns ``m`` and ``M = m |r_AC|`` the X and Z components
give, per pose (eq 17, ``r := r_BA = A - B``),

    [ g r_z , -g r_z/|r| ] [m]   [ r_z F_Ay - r_y F_Az ]
    [ g r_x , -g r_x/|r| ] [M] = [ r_x F_Ay - r_y F_Ax ]

Both rows are one scalar equation ``g (m - M/|r|) = ỹ`` weighted by ``r_z`` and ``r_x``,
so one pose has rank 1 and poses at **different** |AB| are needed; ``m`` is the
extrapolation of that line to ``1/|AB| = 0``. The Y component ``r_z F_Ax - r_x F_Az = 0``
carries no unknowns and is reported as a lateral-force consistency check.

Two estimators:

* ``method="lstsq"``: the stacked 2n x 2 system of eqs 18-19 (rows scaled by 1/|r| so the
  residuals are in newtons), any pose orientation except vertical;
* ``method="regression"``: the horizontal protocol (``r_BA,y = 0``, eqs 25-28),
  ``F_Ay = b0 + b1 / |r_AB|`` with ``b0 = m g`` and ``b1 = -m g |r_AC|``.

Sign test: ``b0 = m g`` must come out positive; a negative value means F_A was given as the
load on the sensor rather than the force on the manipulator (flip its sign, §0).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from ._util import norm, poses, positive_scalar


@dataclass(frozen=True)
class InertialEstimate:
    """Identified mass and COM distance of the manipulator, with their uncertainty.

    Attributes
    ----------
    mass_kg : float
        Mass m (kg).
    com_m : float
        |AC|, distance of the COM from the U-joint centre A along the stick (m).
    mass_se_kg, com_se_m : float
        Standard errors (1σ) of ``mass_kg`` and ``com_m`` (first-order propagation for the
        COM, which is the ratio ``M/m``). NaN when there are no residual degrees of freedom.
    correlation : float
        Correlation coefficient of the errors of ``mass_kg`` and ``com_m``.
    covariance : ndarray, shape (2, 2)
        Covariance of ``(mass_kg, com_m)`` in (kg², kg m; kg m, m²).
    residual_rms_n : float
        RMS of ``residuals_n``.
    residuals_n : ndarray, shape (n_used,)
        Per-pose residual of the scalar moment equation, as a force at A perpendicular to
        the stick (N).
    lateral_rms_n : float
        RMS horizontal force of F_A perpendicular to the stick (N); the model predicts 0.
        Large values indicate misalignment or lateral friction.
    condition_number : float
        2-norm condition number of the design matrix with its two columns scaled to unit
        norm (unit-free; large when the |AB| values are too close together).
    b0_n, b1_nm : float
        Line coefficients of eq 28, ``b0 = m g`` (N) and ``b1 = -m g |AC|`` (N m).
    sign_ok : bool
        ``b0 > 0`` (the sign test of §0).
    method : str
        ``"lstsq"`` or ``"regression"``.
    n_poses : int
        Poses used.
    used : ndarray of bool, shape (n,)
        Which input poses were used (False for excluded vertical poses).
    se_source : str
        ``"residuals"`` (standard errors from the residual scatter) or ``"force_cov"``
        (propagated from the given sensor-noise covariance).
    se_dof : float
        Degrees of freedom of residual-based standard errors (n − 2 for n poses); a 95 %
        interval is ± t(0.975, se_dof) SE. ``inf`` for propagated ones.
    """

    mass_kg: float
    com_m: float
    mass_se_kg: float
    com_se_m: float
    correlation: float
    covariance: np.ndarray
    residual_rms_n: float
    residuals_n: np.ndarray
    lateral_rms_n: float
    condition_number: float
    b0_n: float
    b1_nm: float
    sign_ok: bool
    method: str
    n_poses: int
    used: np.ndarray
    se_source: str
    se_dof: float = float("inf")


def identify_inertial(
    A,
    B,
    F_A,
    *,
    method: str = "lstsq",
    g: float = 9.81,
    force_cov_n2=None,
    sign_check: str = "raise",
    on_vertical: str = "raise",
    vertical_tol_rad: float = np.deg2rad(5.0),
    horizontal_tol_rad: float = np.deg2rad(1.0),
    min_range_m: float = 1e-3,
    max_condition: float = 50.0,
) -> InertialEstimate:
    """Identify the mass m and COM distance |AC| from quasi-static poses (§c).

    Parameters
    ----------
    A : array_like, shape (n, 3)
        U-joint centre per pose, frame 0 (m).
    B : array_like, shape (3,) or (n, 3)
        Support point, frame 0 (m).
    F_A : array_like, shape (n, 3)
        Force on the manipulator by the robot at A, frame 0 (N), tared; **not** the raw
        sensor reading (see :func:`mocap.sar.sensor_to_frame0`). No tip contact.
    method : {"lstsq", "regression"}, keyword-only
        Stacked 2n x 2 least squares (eqs 17-19) or the 1-D regression of the horizontal
        protocol (eqs 25-28; requires ``|r_BA,y| / |r_BA| <= sin(horizontal_tol_rad)``).
        Both give identical estimates on horizontal poses.
    g : float, keyword-only
        Gravity (m/s²).
    force_cov_n2 : array_like, shape (3, 3), optional, keyword-only
        Covariance of the F_A noise in frame 0 (N²), e.g. :func:`mocap.sar.sensor_noise_cov`.
        When given, standard errors are propagated from it exactly (linear in F_A);
        otherwise they are estimated from the residual scatter (n - 2 degrees of freedom).
    sign_check : {"raise", "warn"}, keyword-only
        What to do when ``b0 = m g <= 0`` (F_A in the wrong sign convention).
    on_vertical : {"raise", "exclude"}, keyword-only
        What to do with poses whose stick is within ``vertical_tol_rad`` of vertical: their
        rows of eq 17 vanish (the weight has no moment about B).
    vertical_tol_rad, horizontal_tol_rad : float, keyword-only
        Angle tolerances (rad).
    min_range_m : float, keyword-only
        Smallest accepted ``max |AB| - min |AB|`` (m); below it m and |AC| are not separable.
    max_condition : float, keyword-only
        A :class:`MocapWarning` is issued above this condition number (6 for the paper-like
        sweep |AB| = 0.12-0.35 m, 82 for 0.24-0.26 m where the SEs are 15x larger).

    Returns
    -------
    InertialEstimate

    Raises
    ------
    MocapValueError
        Fewer than 2 usable poses; all poses at one distance |AB|; vertical poses (with
        ``on_vertical="raise"``); non-horizontal poses with ``method="regression"``; a
        negative ``b0`` with ``sign_check="raise"``; bad shapes or values.

    Examples
    --------
    >>> from mocap.robot.sar.statics import static_forces
    >>> AB = np.linspace(0.12, 0.35, 8)                          # |AB| sweep, horizontal stick
    >>> A = np.column_stack([np.zeros(8), np.zeros(8), AB])
    >>> F_A = static_forces(A, [0.0, 0.0, 0.0], mass_kg=0.5, com_m=0.2, L=0.5).sensor_force_n
    >>> est = identify_inertial(A, [0.0, 0.0, 0.0], F_A)
    >>> round(est.mass_kg, 9), round(est.com_m, 9)               # m (kg), |AC| (m) recovered
    (0.5, 0.2)
    """
    if method not in ("lstsq", "regression"):
        raise MocapValueError(f"method must be 'lstsq' or 'regression', got {method!r}")
    if sign_check not in ("raise", "warn"):
        raise MocapValueError(f"sign_check must be 'raise' or 'warn', got {sign_check!r}")
    if on_vertical not in ("raise", "exclude"):
        raise MocapValueError(f"on_vertical must be 'raise' or 'exclude', got {on_vertical!r}")
    g = positive_scalar(g, "g")
    A, B, F = poses((A, "A"), (B, "B"), (F_A, "F_A"))
    used, F, rn, u, h = _usable_poses(A, B, F, on_vertical, vertical_tol_rad, min_range_m)
    n = F.shape[0]
    X = 1.0 / rn
    if method == "regression":
        theta, b0, b1, rows, Jf, resid = _fit_regression(X, F, u, g, horizontal_tol_rad)
    else:
        theta, b0, b1, rows, Jf, resid = _fit_stacked(X, F, u, h, g)
    m, M = float(theta[0]), float(theta[1])
    sign_ok = b0 > 0
    if not sign_ok:
        msg = (
            f"sign test failed: b0 = m g = {b0:.4g} N is not positive (expected about +m g): F_A looks like the "
            "load on the sensor rather than the force on the manipulator; flip the sensor sign "
            "(F_A = -R_0S F_S, see mocap.sar.sensor_to_frame0) and check the axis mapping"
        )
        if sign_check == "raise":
            raise MocapValueError(msg)
        warnings.warn(msg, MocapWarning, stacklevel=2)
    cov_theta, se_source, se_dof = _theta_covariance(rows, Jf, resid, force_cov_n2)
    com = M / m if m != 0 else np.nan
    G = np.array([[1.0, 0.0], [-M / m**2, 1.0 / m]]) if m != 0 else np.full((2, 2), np.nan)
    cov = G @ cov_theta @ G.T
    se_m, se_c = float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))
    corr = float(cov[0, 1] / (se_m * se_c)) if se_m > 0 and se_c > 0 else np.nan

    cond = _condition_number(rows, rn, max_condition)
    lateral = (u[:, 2] * F[:, 0] - u[:, 0] * F[:, 2]) / h
    return InertialEstimate(
        mass_kg=m,
        com_m=float(com),
        mass_se_kg=se_m,
        com_se_m=se_c,
        correlation=corr,
        covariance=cov,
        residual_rms_n=float(np.sqrt(np.mean(resid**2))),
        residuals_n=resid,
        lateral_rms_n=float(np.sqrt(np.mean(lateral**2))),
        condition_number=cond,
        b0_n=b0,
        b1_nm=b1,
        sign_ok=bool(sign_ok),
        method=method,
        n_poses=n,
        used=used,
        se_source=se_source,
        se_dof=se_dof,
    )


def _usable_poses(A, B, F, on_vertical, vertical_tol_rad, min_range_m):
    """Poses whose stick is not vertical, checked for count and |AB| range.

    Returns the (n_in,) mask of used poses and, for those, F (n, 3), |AB| (n,), the unit
    vector B -> A (n, 3) and its horizontal length h (n,) (cos elevation).
    """
    n_in = A.shape[0]
    r = A - B
    rn = norm(r)
    if np.any(rn == 0):
        raise MocapValueError(f"A coincides with the support B at pose {int(np.argmin(rn))}; |AB| must be > 0")
    u = r / rn[:, None]
    h = np.hypot(u[:, 0], u[:, 2])  # cos(elevation): weight of the pose's rows
    used = np.ones(n_in, dtype=bool)
    vertical = h < np.sin(vertical_tol_rad)
    if np.any(vertical):
        idx = np.flatnonzero(vertical)
        what = (
            f"{idx.size} pose(s) have the manipulator vertical (within {np.degrees(vertical_tol_rad):.3g}°; "
            f"first: pose {idx[0]}): the weight has no moment about the support there, so their rows of "
            "eq 17 are zero and carry no information on m or |AC|"
        )
        if on_vertical == "raise":
            raise MocapValueError(what + "; remove them or pass on_vertical='exclude'")
        warnings.warn(what + "; they were excluded", MocapWarning, stacklevel=3)
        used = ~vertical
    F, rn, u, h = F[used], rn[used], u[used], h[used]
    n = F.shape[0]
    if n < 2:
        raise MocapValueError(
            f"fewer poses than unknowns: {n} usable pose(s) for 2 unknowns (m, m|AC|); "
            "record at least 2 poses at different |AB| (at least 3 for standard errors; the paper uses a sweep)"
        )
    spread = float(rn.max() - rn.min())
    if spread < min_range_m:
        raise MocapValueError(
            f"all {n} poses are at (nearly) the same distance |AB| = {rn.mean():.4f} m "
            f"(range {spread * 1000:.3g} mm < {min_range_m * 1000:.3g} mm): only m - m|AC|/|AB| is observable, "
            "so m and |AC| cannot be separated (rank-deficient system); move A along the stick so that |AB| "
            "spans a wide range, from as close to B as possible to about L - 5 cm"
        )
    return used, F, rn, u, h


def _fit_regression(X, F, u, g, horizontal_tol_rad):
    """Eqs 25-28: F_A,y = b0 + b1 / |AB| on horizontal poses.

    Returns theta (m, m|AC|), b0 (N), b1 (N m), the rows (n, 1, 2) of the design, their
    derivative (n, 1, 3) with respect to F_A, and the residuals (n,) in N.
    """
    n = len(X)
    elev = np.abs(u[:, 1])
    if np.max(elev) > np.sin(horizontal_tol_rad):
        i = int(np.argmax(elev))
        raise MocapValueError(
            f"method='regression' needs the horizontal protocol (r_BA,y = 0), but pose {i} is inclined "
            f"{np.degrees(np.arcsin(elev[i])):.3g}° (tolerance {np.degrees(horizontal_tol_rad):.3g}°); "
            "level A with B or use method='lstsq'"
        )
    Y = F[:, 1]
    Xm, Ym = X.mean(), Y.mean()
    Sxx = np.sum((X - Xm) ** 2)
    b1 = float(np.sum((X - Xm) * (Y - Ym)) / Sxx)
    b0 = float(Ym - b1 * Xm)
    theta = np.array([b0 / g, -b1 / g])
    rows = g * np.column_stack([np.ones(n), -X])[:, None, :]  # (n, 1, 2)
    Jf = np.broadcast_to(np.array([0.0, 1.0, 0.0]), (n, 1, 3))
    resid = Y - (b0 + b1 * X)
    return theta, b0, b1, rows, Jf, resid


def _fit_stacked(X, F, u, h, g):
    """Eqs 17-19: the stacked 2n x 2 least squares; returns as :func:`_fit_regression` (rows (n, 2, 2))."""
    n = len(X)
    # Eq 17, each pose's two rows divided by |r| (so the right-hand side is in newtons).
    rows = g * np.stack(
        [np.column_stack([u[:, 2], -u[:, 2] * X]), np.column_stack([u[:, 0], -u[:, 0] * X])], axis=1
    )  # (n, 2, 2)
    rhs = np.column_stack([u[:, 2] * F[:, 1] - u[:, 1] * F[:, 2], u[:, 0] * F[:, 1] - u[:, 1] * F[:, 0]])
    theta = np.linalg.lstsq(rows.reshape(2 * n, 2), rhs.reshape(2 * n), rcond=None)[0]
    b0, b1 = float(g * theta[0]), float(-g * theta[1])
    zeros = np.zeros(n)
    Jf = np.stack(
        [np.column_stack([zeros, u[:, 2], -u[:, 1]]), np.column_stack([-u[:, 1], u[:, 0], zeros])], axis=1
    )  # d(rhs)/d(F_A), (n, 2, 3)
    # Scalar residual of each pose: projection of its 2-row residual on its row direction.
    c = np.column_stack([u[:, 2], u[:, 0]])
    res2 = rhs - np.einsum("nkj,j->nk", rows, theta)
    resid = np.einsum("nk,nk->n", c, res2) / h
    return theta, b0, b1, rows, Jf, resid


def _theta_covariance(rows, Jf, resid, force_cov_n2):
    """(2, 2) covariance of (m, m|AC|), its source and degrees of freedom: propagated from
    the F_A covariance (N²) when given (sandwich, exact: the fit is linear in F_A), else
    from the scatter of the per-pose residuals ``(n,)`` (n − 2 degrees of freedom)."""
    n = len(resid)
    XtX = np.einsum("nki,nkj->ij", rows, rows)
    XtX_inv = np.linalg.inv(XtX)
    if force_cov_n2 is not None:
        S = np.asarray(force_cov_n2, dtype=float)
        if S.shape != (3, 3) or not np.all(np.isfinite(S)):
            raise MocapValueError(f"force_cov_n2 must be a finite (3, 3) covariance in N², got shape {S.shape}")
        Om = np.einsum("nki,ij,nlj->nkl", Jf, S, Jf)
        meat = np.einsum("nki,nkl,nlj->ij", rows, Om, rows)
        return XtX_inv @ meat @ XtX_inv, "force_cov", float("inf")
    dof = n - 2
    if dof > 0:
        s2 = float(np.sum(resid**2) / dof)
    else:
        s2 = np.nan
        warnings.warn(
            "only 2 poses: the fit is exact and no standard errors can be estimated; "
            "record more poses or pass force_cov_n2",
            MocapWarning,
            stacklevel=3,
        )
    # One scalar residual per pose, along the direction its moment equation measures: this
    # follows an anisotropic sensor noise (the HEX-6's 0.2/0.2/0.8 N) where an isotropic
    # model of all residual rows does not (tried: SEs 13-15 % too large on inclined poses).
    return s2 * XtX_inv, "residuals", float(max(dof, 0))


def _condition_number(rows, rn, max_condition) -> float:
    """Condition number of the column-scaled design; warns above ``max_condition``."""
    Z = rows.reshape(-1, 2)
    Zs = Z / norm(Z.T)[None, :]
    cond = float(np.linalg.cond(Zs))
    if cond > max_condition:
        warnings.warn(
            f"poorly conditioned identification (condition number {cond:.3g} > {max_condition:.3g}): "
            f"|AB| spans only {rn.min():.3f}-{rn.max():.3f} m; widen the range of |AB| for reliable m and |AC|",
            MocapWarning,
            stacklevel=3,
        )
    return cond
