"""Remote-centre-of-motion (RCM) kinematics of a shaft tool (docs/equations.md §f, §g).

A laparoscopic tool passes through a fixed point C, the trocar (fulcrum). Its pose is
described by three joints of an RCM mechanism (§f.1):

* ``phi1`` (rad): rotation about the first axis ``x_C``;
* ``phi2`` (rad): elevation of the shaft out of the plane perpendicular to ``x_C``;
* ``s3`` (m): signed insertion, the distance from C to the tip along the shaft
  (> 0 inside the patient).

In the RCM frame {C} the shaft direction (proximal -> distal, into the patient) is::

    R_tool = Rx(phi1) Ry(phi2),   u = R_tool e_z = (sin phi2, -sin phi1 cos phi2, cos phi1 cos phi2)
    tip    = C + s3 u

Frames
------
The RCM frame {C} is given in the calibration (lab) frame by the trocar point
``trocar_m`` (3,) and a rotation ``R_lab_rcm`` (3, 3) whose **columns** are the axes
``x_C, y_C, z_C`` expressed in the lab frame; points convert as
``p_rcm = R_lab_rcm.T @ (p_lab - trocar_m)``. Every vector this module returns is in the
**lab frame** unless its name says otherwise.

Markers
-------
``markers`` has shape ``(T, K, 3)``: T frames, K >= 2 markers on the shaft ordered
proximal -> distal (the last one is nearest the tip), xyz in metres in the lab frame.
A marker with any non-finite coordinate is missing in that frame.

Contents
--------
* tool model: :func:`shaft_axis`, :func:`tool_tip`;
* trocar: :func:`estimate_trocar` (closest-point LS, then the constrained-line maximum
  likelihood of §g), :func:`estimate_trocar_windows` (drift);
* RCM frame: :func:`default_rcm_frame` (the set-up's, independent of the motion),
  :func:`rcm_frame_from_data` and :func:`rcm_frame_spread` (how well the data fix it),
  :func:`validate_rotation`;
* kinematics: :func:`inverse_kinematics`, :func:`ik_from_tip`, :func:`forward_kinematics`;
* rates: :func:`tool_velocities` (eqs 6-7 with sliding insertion),
  :func:`joint_rates_from_velocity`, :func:`joint_accelerations_from_acceleration`;
* workspace: :func:`workspace_volume`, :func:`joint_ranges`, :func:`check_joint_limits`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from mocap.core.types import JointTrajectory

from ._common import (
    _EYE3,
    _angles_from_rcm_direction,
    _as_markers,
    _as_point,
    _as_vectors,
    _broadcast_1d,
    _chunks,
    _unit_rows,
    _unwrap_finite,
    rows_times,
)
from .tool import shaft_lines, tips_on_shaft

#: Default |phi2| above which a frame is flagged near-singular (§f.3: keep below ~70 deg).
DEFAULT_MAX_PHI2_RAD = math.radians(70.0)


#: Default insertion at or below which a frame is flagged near-singular (tip at C, §f.3).
DEFAULT_MIN_S3_M = 0.005


#: If the mean shaft direction is within this angle of +/-up, "horizontal and
#: perpendicular to the shaft" is ill defined and a lab axis is used instead.
VERTICAL_FALLBACK_DEG = 1.0


def validate_rotation(R, *, atol: float = 1e-6) -> np.ndarray:
    """Check that ``R`` is a rotation matrix (orthonormal, det +1) and return it as floats.

    Parameters
    ----------
    R : array_like, shape (3, 3)
        Columns = RCM axes x_C, y_C, z_C in the lab frame.
    atol : float
        Tolerance on ``|R^T R - I|`` entries and on ``det R - 1``.

    Returns
    -------
    R : ndarray, shape (3, 3)

    Raises
    ------
    MocapValueError
        Wrong shape, non-finite entries, non-orthonormal columns, or a reflection.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise MocapValueError(f"R_lab_rcm must be a 3x3 rotation matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise MocapValueError("R_lab_rcm contains non-finite entries")
    err = float(np.abs(R.T @ R - _EYE3).max())
    if err > atol:
        raise MocapValueError(
            f"R_lab_rcm is not orthonormal (max |R^T R - I| = {err:.2e} > {atol:g}); its columns "
            f"must be unit, mutually perpendicular axes x_C, y_C, z_C in the lab frame"
        )
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > atol:
        raise MocapValueError(
            f"R_lab_rcm has det = {det:.6f}: a reflection, not a rotation; the axes must be "
            f"right-handed (y_C = z_C x x_C); flip the sign of one axis"
        )
    return R


def default_rcm_frame(up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """The RCM frame of a session that states none: fixed by the lab frame and ``up`` only.

    * ``z_C = -up`` (vertical, down into the patient): at phi1 = phi2 = 0 (the zero pose)
      the tool points straight down;
    * ``x_C`` (first joint axis) = the lab axis most perpendicular to ``up`` (the first
      of them on a tie: lab x for ``up = z``), made horizontal (its component along
      ``up`` removed) -- the first joint axis parallel to the ground;
    * ``y_C = z_C x x_C``.

    It does not depend on the motion, so every trial of a session gets the same axes.
    With the lab's ``up = +z`` it is ``x_C = +x``, ``y_C = -y``, ``z_C = -z``; phi1 then
    turns the tool about the lab x axis (its tip towards +y for phi1 > 0) and phi2 tilts
    it towards +x.

    Parameters
    ----------
    up : array_like, shape (3,)
        Lab vertical (pointing up), need not be unit.

    Returns
    -------
    R_lab_rcm : ndarray, shape (3, 3)
        Columns x_C, y_C, z_C in the lab frame.

    Examples
    --------
    >>> default_rcm_frame()
    array([[ 1.,  0.,  0.],
           [ 0., -1.,  0.],
           [ 0.,  0., -1.]])
    """
    up = _as_point(up, "up")
    n = np.linalg.norm(up)
    if not n > 0:
        raise MocapValueError("up must be a non-zero vector")
    up = up / n
    lab = _EYE3[int(np.argmin(np.abs(_EYE3 @ up)))]
    x = lab - (lab @ up) * up
    x = x / np.linalg.norm(x)
    z = -up
    return np.column_stack([x, np.cross(z, x), z]) + 0.0


#: Blocks of a trial over which :func:`rcm_frame_spread` refits the data-driven frame.
FRAME_SPREAD_BLOCKS = 8

#: Standard error (deg) of the data-driven frame above which it is called poorly
#: determined. A turn alpha of x_C about z_C moves about alpha * |phi| between phi1 and
#: phi2: 1 deg at the 25 deg (0.44 rad) excursions of the synthetic surgeon gives
#: 0.008 rad, 2.3 times the joint noise of a trial whose frame is given (0.0033 rad RMS
#: in ``make demo``), inside the 3x that makes trials comparable at the noise level.
FRAME_SPREAD_MAX_DEG = 1.0


def rotation_angle_deg(R_a, R_b) -> float:
    """The angle (deg) of the rotation taking the axes ``R_a`` (3, 3) to ``R_b`` (3, 3).

    ``atan2(sin, cos)`` of ``M = R_a^T R_b``: ``cos = (tr M - 1) / 2`` and ``sin`` the norm
    of M's axial vector, accurate at small angles too (``acos`` alone is not).
    """
    M = np.asarray(R_a, float).T @ np.asarray(R_b, float)
    axial = np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]]) / 2.0
    return math.degrees(math.atan2(float(np.linalg.norm(axial)), (np.trace(M) - 1.0) / 2.0))


def rcm_frame_spread(directions, *, up=(0.0, 0.0, 1.0), n_blocks: int = FRAME_SPREAD_BLOCKS,
                     **frame_options) -> dict:
    """How well the shaft directions fix the data-driven RCM frame (:func:`rcm_frame_from_data`).

    The valid directions are cut into ``n_blocks`` consecutive blocks, the frame is fitted
    on each, and ``theta_k`` is the rotation angle from the whole trial's frame to block
    k's. Treating the blocks as independent repeats of the motion, the standard error of
    the whole-trial frame is ``sd_deg = sqrt(sum theta_k^2 / (K (K - 1)))``: about how
    far another trial of the same set-up, with other movements, would put its axes. A
    mean shaft a few degrees off vertical leaves the first axis (horizontal, normal to
    the mean shaft) set by which way the tool happened to lean, and ``sd_deg`` is tens
    of degrees.

    Parameters
    ----------
    directions : array_like, shape (T, 3)
        Shaft directions (lab frame); NaN rows are ignored.
    up : array_like, shape (3,)
        Lab vertical.
    n_blocks : int
        K >= 2 blocks (fewer when there are fewer than 10 directions per block).
    **frame_options
        Passed to :func:`rcm_frame_from_data`.

    Returns
    -------
    dict
        ``sd_deg`` (None with fewer than 2 blocks), ``block_angles_deg`` (K,),
        ``n_blocks``, ``tilt_deg`` (angle of the mean shaft direction from straight down,
        -up) and ``threshold_deg`` (:data:`FRAME_SPREAD_MAX_DEG`).
    """
    U = _as_vectors(directions, "directions")
    U = U[np.all(np.isfinite(U), axis=1)]
    R = rcm_frame_from_data(U, up=up, **frame_options)
    upv = _as_point(up, "up")
    tilt = math.degrees(math.acos(min(1.0, max(-1.0, float(-R[:, 2] @ upv) / np.linalg.norm(upv)))))
    K = int(min(n_blocks, len(U) // 10))
    angles = []
    if K >= 2:
        for block in np.array_split(U, K):
            angles.append(rotation_angle_deg(R, rcm_frame_from_data(block, up=up, **frame_options)))
    a = np.asarray(angles)
    sd = float(np.sqrt(np.sum(a**2) / (K * (K - 1)))) if K >= 2 else None
    return {"sd_deg": sd, "block_angles_deg": a, "n_blocks": K if K >= 2 else 0, "tilt_deg": tilt,
            "threshold_deg": FRAME_SPREAD_MAX_DEG}


def rcm_frame_from_data(directions, *, up=(0.0, 0.0, 1.0), horizontal_tolerance: float = 1.25) -> np.ndarray:
    """RCM frame orientation chosen from the observed shaft directions.

    * ``z_C`` = normalised mean of the shaft directions (proximal -> distal, into the
      patient), so phi1 = phi2 = 0 at the mean pose.
    * ``x_C`` (first joint axis) lies in the plane perpendicular to z_C. Since
      ``phi2 = asin(u . x_C)``, the trial stays farthest from the singularity
      |phi2| -> pi/2 when x_C is the direction of that plane along which the directions
      spread least (minor principal axis of their 2x2 second-moment matrix). The
      horizontal direction ``h = up x z_C`` (the paper's convention: first axis
      parallel to the ground) is kept unless the minor axis is clearly better: h is used
      when RMS(u . h) <= ``horizontal_tolerance`` * RMS(u . x_minor), in particular when
      the spread is isotropic or zero. If z_C is within 1 deg of +/-up, h is replaced by
      the lab axis most perpendicular to ``up``, projected on the plane.
      The sign of x_C makes ``x_C . h >= 0``.
    * ``y_C = z_C x x_C`` (right-handed).

    Parameters
    ----------
    directions : array_like, shape (T, 3)
        Shaft directions (lab frame), e.g. from :func:`shaft_axis`; NaN rows are ignored,
        rows need not be unit.
    up : array_like, shape (3,)
        Lab vertical (pointing up).
    horizontal_tolerance : float
        >= 1; see above. Use ``math.inf`` to always keep the horizontal axis, 1 to always
        take the minor principal axis.

    Returns
    -------
    R_lab_rcm : ndarray, shape (3, 3)
        Columns x_C, y_C, z_C in the lab frame.
    """
    U = _as_vectors(directions, "directions")
    U = U[np.all(np.isfinite(U), axis=1)]
    U = _unit_rows(U)
    U = U[np.all(np.isfinite(U), axis=1)]
    if len(U) == 0:
        raise MocapValueError("no finite, non-zero shaft directions to build the RCM frame from")
    if not horizontal_tolerance >= 1:
        raise MocapValueError("horizontal_tolerance must be >= 1")
    z = U.mean(axis=0)
    if np.linalg.norm(z) < 1e-9:
        raise MocapValueError(
            "the shaft directions average to zero; orient them all proximal -> distal"
        )
    z = z / np.linalg.norm(z)
    up = _as_point(up, "up")
    if np.linalg.norm(up) == 0:
        raise MocapValueError("up must be a non-zero vector")
    up = up / np.linalg.norm(up)
    h = np.cross(up, z)
    if np.linalg.norm(h) < math.sin(math.radians(VERTICAL_FALLBACK_DEG)):
        lab = _EYE3[int(np.argmin(np.abs(_EYE3 @ up)))]
        h = lab - (lab @ z) * z
    h = h / np.linalg.norm(h)
    e2 = np.cross(z, h)
    Q = np.stack([rows_times(U, h), rows_times(U, e2)], axis=1)
    C2 = Q.T @ Q / len(Q)
    evals, evecs = np.linalg.eigh(C2)
    x_minor = evecs[0, 0] * h + evecs[1, 0] * e2
    rms_h = math.sqrt(max(C2[0, 0], 0.0))
    rms_minor = math.sqrt(max(evals[0], 0.0))
    if rms_h <= horizontal_tolerance * rms_minor + 1e-12:
        x = h
    else:
        x = x_minor
        if x @ h < 0 or (abs(x @ h) < 1e-12 and x @ e2 < 0):
            x = -x
    x = x - (x @ z) * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _flag_singular(phi2, s3, max_phi2_rad, min_s3_m) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        flag = (np.isfinite(phi2) & (np.abs(phi2) > max_phi2_rad)) | (np.isfinite(s3) & (s3 <= min_s3_m))
    n = int(flag.sum())
    if n:
        warnings.warn(
            f"{n} of {flag.size} frames are near an RCM singularity (|phi2| > "
            f"{math.degrees(max_phi2_rad):.0f} deg or s3 <= {min_s3_m:g} m); see near_singular. "
            f"If |phi2| is large, choose x_C along the direction of least shaft motion "
            f"(rcm_frame_from_data)",
            MocapWarning, stacklevel=3,
        )
    return flag


def inverse_kinematics(markers, *, trocar_m, R_lab_rcm, tip_offset_m,
                       max_phi2_rad: float = DEFAULT_MAX_PHI2_RAD, min_s3_m: float = DEFAULT_MIN_S3_M,
                       unwrap: bool = True) -> JointTrajectory:
    """RCM joints from shaft markers (§f.2, "from two shaft markers").

    ``u`` = shaft direction (see :func:`shaft_axis`) expressed in {C};
    ``phi2 = asin(u_x)``, ``phi1 = atan2(-u_y, u_z)``, tip ``P`` from :func:`tool_tip`,
    ``s3 = (P - C) . u``, ``miss = |(I - u u^T)(C - M)|``.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame, ordered proximal -> distal; NaN = missing.
    trocar_m : array_like, shape (3,)
        Trocar point C (m, lab frame).
    R_lab_rcm : array_like, shape (3, 3)
        RCM axes in the lab frame (columns), see :func:`validate_rotation`.
    tip_offset_m : float or array_like, shape (K,)
        See :func:`tool_tip`.
    max_phi2_rad, min_s3_m : float
        Thresholds of ``near_singular``.
    unwrap : bool
        Unwrap phi1 over the valid frames (no 2 pi jumps).

    Returns
    -------
    JointTrajectory
        NaN in frames without a shaft line or tip.

    Warns
    -----
    MocapWarning
        When some frames are near-singular.

    Examples
    --------
    >>> C, R = np.array([0.0, 0.0, 0.1]), np.eye(3)              # trocar (m), RCM axes = lab axes
    >>> tip, u = forward_kinematics([0.1, -0.2], [0.05, 0.3], [0.08, 0.12], trocar_m=C, R_lab_rcm=R)
    >>> markers = np.stack([tip - 0.25 * u, tip - 0.15 * u], axis=1)   # (T, 2, 3) on the shaft
    >>> j = inverse_kinematics(markers, trocar_m=C, R_lab_rcm=R, tip_offset_m=0.15)
    >>> np.round(j.phi1_rad, 9), np.round(j.phi2_rad, 9), np.round(j.s3_m, 9)
    (array([ 0.1, -0.2]), array([0.05, 0.3 ]), array([0.08, 0.12]))
    """
    M = _as_markers(markers)
    C = _as_point(trocar_m, "trocar_m")
    R = validate_rotation(R_lab_rcm)
    valid = np.all(np.isfinite(M), axis=-1)
    point, u = shaft_lines(M, valid)
    tip = tips_on_shaft(M, valid, point, u, tip_offset_m)
    phi1, phi2 = _angles_from_rcm_direction(rows_times(u, R))
    if unwrap:
        phi1 = _unwrap_finite(phi1)
    s3 = np.einsum("ti,ti->t", tip - C, u)
    miss = np.linalg.norm(np.cross(C - point, u), axis=1)
    flag = _flag_singular(phi2, s3, max_phi2_rad, min_s3_m)
    return JointTrajectory(phi1_rad=phi1, phi2_rad=phi2, s3_m=s3, tip_m=tip, miss_m=miss,
                           direction=u, near_singular=flag)


def ik_from_tip(tip_m, *, trocar_m, R_lab_rcm, max_phi2_rad: float = DEFAULT_MAX_PHI2_RAD,
                min_s3_m: float = DEFAULT_MIN_S3_M, unwrap: bool = True) -> JointTrajectory:
    """RCM joints from tip positions (§f.2, "from a tip point").

    With ``r = R^T (P - C)``: ``s3 = |r|``, ``phi2 = asin(r_x / s3)``,
    ``phi1 = atan2(-r_y, r_z)`` (branch |phi2| < pi/2, s3 >= 0).

    Parameters
    ----------
    tip_m : array_like, shape (T, 3)
        Tip positions (m, lab frame); NaN = missing.
    trocar_m, R_lab_rcm, max_phi2_rad, min_s3_m, unwrap
        As in :func:`inverse_kinematics`.

    Returns
    -------
    JointTrajectory
        ``miss_m`` is NaN (not observable from a point); angles are NaN where s3 = 0.
    """
    P = _as_vectors(tip_m, "tip_m")
    C = _as_point(trocar_m, "trocar_m")
    R = validate_rotation(R_lab_rcm)
    r = P - C
    s3 = np.linalg.norm(r, axis=1)
    u = _unit_rows(r)
    phi1, phi2 = _angles_from_rcm_direction(rows_times(u, R))
    if unwrap:
        phi1 = _unwrap_finite(phi1)
    flag = _flag_singular(phi2, s3, max_phi2_rad, min_s3_m)
    return JointTrajectory(phi1_rad=phi1, phi2_rad=phi2, s3_m=s3, tip_m=P.copy(),
                           miss_m=np.full(len(P), np.nan), direction=u, near_singular=flag)


def forward_kinematics(phi1, phi2, s3, *, trocar_m, R_lab_rcm) -> tuple[np.ndarray, np.ndarray]:
    """Tip and shaft direction from RCM joints (§f.1).

    Parameters
    ----------
    phi1, phi2 : array_like, shape (T,) (or broadcastable)
        Joint angles (rad).
    s3 : array_like, shape (T,) (or broadcastable)
        Insertion (m).
    trocar_m : array_like, shape (3,)
        Trocar point C (m, lab frame).
    R_lab_rcm : array_like, shape (3, 3)
        RCM axes in the lab frame (columns).

    Returns
    -------
    tip : ndarray, shape (T, 3)
        ``C + s3 R u_C`` (m, lab frame).
    u : ndarray, shape (T, 3)
        Unit shaft direction (lab frame), ``R (sin phi2, -sin phi1 cos phi2, cos phi1 cos phi2)``.

    Examples
    --------
    >>> tip, u = forward_kinematics([0.0], [0.0], [0.05], trocar_m=[0.0, 0.0, 0.1], R_lab_rcm=np.eye(3))
    >>> tip, u                                    # zero angles: along z_C, 5 cm past the trocar
    (array([[0.  , 0.  , 0.15]]), array([[0., 0., 1.]]))
    """
    phi1, phi2, s3 = _broadcast_1d({"phi1": phi1, "phi2": phi2, "s3": s3})
    C = _as_point(trocar_m, "trocar_m")
    R = validate_rotation(R_lab_rcm)
    c2 = np.cos(phi2)
    uc = np.stack([np.sin(phi2), -np.sin(phi1) * c2, np.cos(phi1) * c2], axis=-1)
    u = uc @ R.T
    return C + s3[..., None] * u, u


def _rcm_basis(phi1, phi2):
    c1, s1, c2, s2 = np.cos(phi1), np.sin(phi1), np.cos(phi2), np.sin(phi2)
    zero, one = np.zeros_like(phi1), np.ones_like(phi1)
    x = np.stack([one, zero, zero], axis=-1)
    y1 = np.stack([zero, c1, s1], axis=-1)          # second joint axis Rx(phi1) e_y
    xy1 = np.stack([zero, -s1, c1], axis=-1)        # x_C x y1
    u = np.stack([s2, -s1 * c2, c1 * c2], axis=-1)
    return x, y1, xy1, u


def tool_velocities(phi1, phi2, s3, dphi1, dphi2, ds3, ddphi1, ddphi2, dds3, *, R_lab_rcm) -> dict:
    """Shaft angular velocity/acceleration and tip velocity/acceleration (§f.4, eqs 6-7).

    ::

        omega = phi1' x_C + phi2' y1,               y1 = Rx(phi1) e_y
        eps   = phi1'' x_C + phi2'' y1 + phi1' phi2' (x_C x y1)
        V     = omega x r + s3' u                   r = tip - C = s3 u
        a     = eps x r + omega x (omega x r) + 2 s3' (omega x u) + s3'' u

    i.e. eqs (6)-(7) plus the sliding-insertion terms.

    Parameters
    ----------
    phi1, phi2, dphi1, dphi2, ddphi1, ddphi2 : array_like, shape (T,)
        Joint angles (rad) and their first and second time derivatives (rad/s, rad/s^2).
    s3, ds3, dds3 : array_like, shape (T,)
        Insertion (m) and its derivatives (m/s, m/s^2).
    R_lab_rcm : array_like, shape (3, 3)
        RCM axes in the lab frame; all outputs are rotated into the lab frame (they do
        not depend on the trocar position).

    Returns
    -------
    dict of ndarray, shape (T, 3), lab frame
        ``omega_rad_s``, ``epsilon_rad_s2`` (shaft), ``tip_velocity_m_s``,
        ``tip_acceleration_m_s2``, ``tip_rel_m`` (r = tip - trocar) and ``direction`` (u).
    """
    R = validate_rotation(R_lab_rcm)
    (phi1, phi2, s3, d1, d2, ds, dd1, dd2, dds) = _broadcast_1d({
        "phi1": phi1, "phi2": phi2, "s3": s3, "dphi1": dphi1, "dphi2": dphi2, "ds3": ds3,
        "ddphi1": ddphi1, "ddphi2": ddphi2, "dds3": dds3})
    names = ("omega_rad_s", "epsilon_rad_s2", "tip_velocity_m_s", "tip_acceleration_m_s2", "tip_rel_m", "direction")
    rows = np.empty((6,) + phi1.shape + (3,))
    joints = (phi1, phi2, s3, d1, d2, ds, dd1, dd2, dds)
    for sl in _chunks(len(phi1)) if phi1.ndim == 1 else [...]:
        rows[:, sl] = _tool_velocity_rows(*(v[sl] for v in joints))
    return dict(zip(names, rows_times(rows.reshape(-1, 3), R.T).reshape(rows.shape)))


def _tool_velocity_rows(phi1, phi2, s3, d1, d2, ds, dd1, dd2, dds):
    """omega, eps, V, a, r, u of :func:`tool_velocities` in the RCM frame, (6, ..., 3).

    Component by component: the very operations of the vector form (x_C = e_x,
    y1 = (0, c1, s1), x_C x y1 = (0, -s1, c1), numpy's cross), several times faster than
    (T, 3) temporaries, and in chunks whose temporaries stay in the cache.
    """
    c1, s1, c2, s2 = np.cos(phi1), np.sin(phi1), np.cos(phi2), np.sin(phi2)
    zero, one, ms1 = np.zeros_like(phi1), np.ones_like(phi1), -s1
    omega = (d1 * one + d2 * zero, d1 * zero + d2 * c1, d1 * zero + d2 * s1)
    d12 = d1 * d2
    eps = (dd1 * one + dd2 * zero + d12 * zero, dd1 * zero + dd2 * c1 + d12 * ms1, dd1 * zero + dd2 * s1 + d12 * c1)
    u = (s2, ms1 * c2, c1 * c2)
    r = tuple(s3 * ui for ui in u)
    w_r = _cross(omega, r)
    V = tuple(a + ds * b for a, b in zip(w_r, u))
    ds2 = 2.0 * ds
    a = tuple(p + q + ds2 * w + dds * ui for p, q, w, ui in zip(_cross(eps, r), _cross(omega, w_r), _cross(omega, u), u))
    return np.stack([np.stack(v, axis=-1) for v in (omega, eps, V, a, r, u)])


def _cross(a, b):
    """``numpy.cross`` of vectors given as (x, y, z) tuples of arrays, the same operations."""
    return a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]


def _rates_core(rc, Vc):
    s = np.linalg.norm(rc, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = rc / s[..., None]
        phi1, phi2 = _angles_from_rcm_direction(u)
        x, y1, xy1, _ = _rcm_basis(phi1, phi2)
        w_perp = np.cross(rc, Vc) / (s**2)[..., None]
        ds3 = np.einsum("...i,...i->...", u, Vc)
        d2 = np.einsum("...i,...i->...", w_perp, y1)
        c2 = np.cos(phi2)
        d1 = w_perp[..., 0] / c2**2
    return s, u, phi1, phi2, x, y1, xy1, ds3, d1, d2


def joint_rates_from_velocity(tip_rel, V, *, R_lab_rcm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint rates from the tip velocity (§f.4, inverse).

    ``omega_perp = r x V / |r|^2``, ``s3' = u . V``, ``phi2' = omega_perp . y1``,
    ``phi1' = (omega_perp . x_C) / cos^2 phi2`` -- ill conditioned as cos phi2 -> 0.

    Parameters
    ----------
    tip_rel : array_like, shape (T, 3)
        ``r = tip - trocar`` (m, lab frame).
    V : array_like, shape (T, 3)
        Tip velocity (m/s, lab frame).
    R_lab_rcm : array_like, shape (3, 3)

    Returns
    -------
    dphi1, dphi2 : ndarray, shape (T,)
        rad/s.
    ds3 : ndarray, shape (T,)
        m/s. All NaN where r = 0.
    """
    R = validate_rotation(R_lab_rcm)
    r = _as_vectors(tip_rel, "tip_rel")
    V = _as_vectors(V, "V")
    if r.shape != V.shape:
        raise MocapValueError(f"tip_rel {r.shape} and V {V.shape} must have the same shape")
    *_, ds3, d1, d2 = _rates_core(r @ R, V @ R)
    return d1, d2, ds3


def joint_accelerations_from_acceleration(tip_rel, V, a, *, R_lab_rcm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint accelerations from tip position, velocity and acceleration (inverse of eq 7).

    With the rates of :func:`joint_rates_from_velocity` and ``omega``,
    ``q = a - omega x (omega x r) - 2 s3' (omega x u) = eps x r + s3'' u``, so
    ``s3'' = u . q``, ``eps_perp = r x q / |r|^2``, ``phi2'' = eps_perp . y1`` and
    ``phi1'' = (eps_perp . x_C + phi1' phi2' sin phi2 cos phi2) / cos^2 phi2``.

    Parameters
    ----------
    tip_rel : array_like, shape (T, 3)
        ``r = tip - trocar`` (m, lab frame).
    V, a : array_like, shape (T, 3)
        Tip velocity (m/s) and acceleration (m/s^2), lab frame.
    R_lab_rcm : array_like, shape (3, 3)

    Returns
    -------
    ddphi1, ddphi2 : ndarray, shape (T,)
        rad/s^2.
    dds3 : ndarray, shape (T,)
        m/s^2.
    """
    R = validate_rotation(R_lab_rcm)
    r = _as_vectors(tip_rel, "tip_rel")
    V = _as_vectors(V, "V")
    a = _as_vectors(a, "a")
    if not (r.shape == V.shape == a.shape):
        raise MocapValueError(f"tip_rel {r.shape}, V {V.shape} and a {a.shape} must have the same shape")
    rc, ac = r @ R, a @ R
    s, u, phi1, phi2, x, y1, xy1, ds3, d1, d2 = _rates_core(rc, V @ R)
    with np.errstate(invalid="ignore", divide="ignore"):
        omega = d1[..., None] * x + d2[..., None] * y1
        q = ac - np.cross(omega, np.cross(omega, rc)) - 2.0 * ds3[..., None] * np.cross(omega, u)
        dds3 = np.einsum("...i,...i->...", u, q)
        e_perp = np.cross(rc, q) / (s**2)[..., None]
        dd2 = np.einsum("...i,...i->...", e_perp, y1)
        c2, s2 = np.cos(phi2), np.sin(phi2)
        dd1 = (e_perp[..., 0] + d1 * d2 * s2 * c2) / c2**2
    return dd1, dd2, dds3


def _ik_outputs(M, C, R, tip_offset_m):
    """(T, 6): phi1, phi2, s3, tip xyz of the two-marker IK, without unwrapping or warnings."""
    valid = np.all(np.isfinite(M), axis=-1)
    point, u = shaft_lines(M, valid)
    tip = tips_on_shaft(M, valid, point, u, tip_offset_m)
    phi1, phi2 = _angles_from_rcm_direction(u @ R)
    s3 = np.einsum("ti,ti->t", tip - C, u)
    return np.column_stack([phi1, phi2, s3, tip])


def ik_jacobian(markers, *, trocar_m, R_lab_rcm, tip_offset_m, step_m: float = 1e-6) -> np.ndarray:
    """Jacobian of ``(phi1, phi2, s3, tip_x, tip_y, tip_z)`` w.r.t. the shaft-marker coordinates.

    Central differences of :func:`inverse_kinematics` with step ``step_m`` on each of the
    3K marker coordinates, every frame at once (the IK is smooth away from the §f.3
    singularities; the relative truncation error is ~ (step / marker spacing)², 1e-10
    here). The derivative of s3 w.r.t. the trocar is ``-u``, not included.

    Parameters
    ----------
    markers : array_like, shape (T, K, 3)
        Metres, lab frame, proximal -> distal.
    trocar_m, R_lab_rcm, tip_offset_m
        As for :func:`inverse_kinematics`.
    step_m : float
        Finite-difference step (m).

    Returns
    -------
    ndarray, shape (T, 6, 3K)
        Rows phi1 (rad/m), phi2 (rad/m), s3 (m/m), tip xyz (m/m); columns marker k's
        x, y, z in order. NaN in frames without a shaft line.
    """
    M = _as_markers(markers)
    C = _as_point(trocar_m, "trocar_m")
    R = validate_rotation(R_lab_rcm)
    if M.shape[1] == 2 and np.ndim(tip_offset_m) == 0:
        return _ik_jacobian_two_markers(M, C, R, float(tip_offset_m))
    return _ik_jacobian_fd(M, C, R, tip_offset_m, step_m)


def _ik_jacobian_fd(M, C, R, tip_offset_m, step_m):
    """:func:`ik_jacobian` by central differences (any K, any tip offsets)."""
    T, K, _ = M.shape
    jac = np.empty((T, 6, 3 * K))
    for col in range(3 * K):            # 3K columns, each vectorised over all frames
        k, axis = divmod(col, 3)
        plus, minus = M.copy(), M.copy()
        plus[:, k, axis] += step_m
        minus[:, k, axis] -= step_m
        diff = _ik_outputs(plus, C, R, tip_offset_m) - _ik_outputs(minus, C, R, tip_offset_m)
        diff[:, 0] = np.angle(np.exp(1j * diff[:, 0]))     # phi1 may wrap at ±pi
        jac[:, :, col] = diff / (2.0 * step_m)
    return jac


def _ik_jacobian_two_markers(M, C, R, L):
    """:func:`ik_jacobian` in closed form for two markers and a scalar tip offset L.

    ``u = d/r`` (d = M2 - M1, r = |d|), ``∂u/∂M2 = -∂u/∂M1 = P/r`` with ``P = I - uuᵀ``;
    ``tip = M2 + L u``; ``s3 = (tip - C)·u``; the angles through ``u_c = Rᵀu``:
    ``∂φ1/∂u_c = (0, -u_c,z, u_c,y)/b²``, ``∂φ2/∂u_c = (b, -u_c,x u_c,y/b, -u_c,x u_c,z/b)``
    (``b² = u_c,y² + u_c,z²``, ``|u_c| = 1``).
    """
    T = M.shape[0]
    d = M[:, 1] - M[:, 0]
    r = np.linalg.norm(d, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / r[:, None]
        P_r = (np.eye(3) - u[:, :, None] * u[:, None, :]) / r[:, None, None]     # ∂u/∂M2
        uc = rows_times(u, R)
        b2 = uc[:, 1] ** 2 + uc[:, 2] ** 2
        b = np.sqrt(b2)
        g1 = np.stack([np.zeros(T), -uc[:, 2], uc[:, 1]], axis=1) / b2[:, None]
        g2 = np.stack([b, -uc[:, 0] * uc[:, 1] / b, -uc[:, 0] * uc[:, 2] / b], axis=1)
    tip = M[:, 1] + L * u
    du = P_r                                                            # w.r.t. M2; -du w.r.t. M1
    rows = np.empty((T, 6, 3))                                          # ∂(φ1, φ2, s3, tip)/∂M2 through u
    gR = np.einsum("ti,ji->tj", np.stack([g1, g2], axis=1).reshape(-1, 3), R).reshape(T, 2, 3)   # ∂u_c = Rᵀ ∂u
    rows[:, :3] = np.concatenate([gR, (tip - C)[:, None]], axis=1) @ du
    rows[:, 3:] = L * du
    jac = np.empty((T, 6, 6))
    jac[:, :, :3] = -rows
    jac[:, :, 3:] = rows
    jac[:, 2, 3:] += u                                                  # s3: uᵀ ∂tip/∂M2 = uᵀ
    jac[:, 3:, 3:] += np.eye(3)                                         # tip = M2 + ...
    return jac


def joint_covariance(jacobian, marker_covariance, *, trocar_covariance=None, s3_trocar_gradient=None) -> np.ndarray:
    """First-order covariance of ``(phi1, phi2, s3, tip xyz)`` (or of their rates).

    ``Cov = J blockdiag(Σ_1 .. Σ_K) Jᵀ`` (markers independent of each other), plus
    ``gᵀ Σ_C g`` on s3 for the trocar, with ``g = ∂s3/∂C = -u`` for s3 itself and
    ``-u̇`` (``-ü``) for its rate (acceleration), the trocar being constant.

    Parameters
    ----------
    jacobian : array_like, shape (T, 6, 3K)
        :func:`ik_jacobian`.
    marker_covariance : array_like, shape (T, K, 3, 3)
        Covariance of the markers (or of their velocities / accelerations) used by the IK.
    trocar_covariance : array_like, shape (3, 3), optional
        Covariance of the trocar estimate (m²).
    s3_trocar_gradient : array_like, shape (T, 3), optional
        ``∂s3/∂C`` (or its time derivative) per frame.

    Returns
    -------
    ndarray, shape (T, 6, 6)
    """
    J = np.asarray(jacobian, dtype=float)
    S = np.asarray(marker_covariance, dtype=float)
    K = S.shape[1]
    JB = np.empty_like(J)                 # J blockdiag(Σ_k), without the zero blocks' products
    for k in range(K):
        np.matmul(J[:, :, 3 * k:3 * k + 3], S[:, k], out=JB[:, :, 3 * k:3 * k + 3])
    cov = JB @ np.swapaxes(J, 1, 2)
    if trocar_covariance is not None and s3_trocar_gradient is not None:
        g = np.asarray(s3_trocar_gradient, dtype=float)
        # g Σ_C gᵀ per frame; the product in row blocks (no BLAS threads, see rows_times)
        cov[:, 2, 2] += np.einsum("ti,ti->t", rows_times(g, np.asarray(trocar_covariance, dtype=float)), g)
    return cov
