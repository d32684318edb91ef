"""SAR kinematics (equations.md §b): DH chain, forward kinematics, passive joints.

Frame 0 (§0): X0 lateral, **Y0 up**, Z0 horizontal; with all joints at zero the manipulator
lies along +Z0. The cartesian robot places the U-joint centre ``A = O3 = O4`` at
``p_home + (q3, q2, q1)``; the passive joints q4 (about X0) and q5 (about
``z4 = (0, cos q4, sin q4)``) orient the stick, whose axis is
``x5 = (sin q5, -sin q4 cos q5, cos q4 cos q5)``. The tip is ``D = O5 = A + d z4 + L x5``.

Table 1 of the paper is read as standard DH rows ``(θ, d, a, α)`` (§b.1):

====  ======  ====  ===  =====  ==========
 i     θ       d     a    α      joint
====  ======  ====  ===  =====  ==========
 1     0       q1    0    -π/2   prismatic
 2     -π/2    q2    0    -π/2   prismatic
 3     0       q3    0    0      prismatic
 4     q4      0     0    +π/2   revolute
 5     q5      d     L    0      revolute
====  ======  ====  ===  =====  ==========
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from ._util import dot, finite_scalar, norm, poses, positive_scalar, vectors

#: Joint types of the chain, in order q1..q5 ("P" prismatic along z_{i-1}, "R" revolute about it).
JOINT_TYPES = ("P", "P", "P", "R", "R")

#: Default rotation from a Z-up lab frame to SAR frame 0: lab X -> Z0 (the manipulator's
#: zero direction), lab Y -> X0 (lateral), lab Z (up) -> Y0 (up). Rows are frame-0 axes
#: written in lab coordinates, so ``x_0 = R_SAR_LAB_DEFAULT @ x_lab``; det = +1.
R_SAR_LAB_DEFAULT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


# --------------------------------------------------------------------------------------
# DH chain
# --------------------------------------------------------------------------------------
def _dh_matrix(theta, d, a, alpha):
    """Standard DH ``Rz(θ) Tz(d) Tx(a) Rx(α)``, broadcast over the inputs -> ``(..., 4, 4)``."""
    theta, d, a, alpha = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (theta, d, a, alpha)))
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    zero, one = np.zeros_like(ct), np.ones_like(ct)
    rows = [
        [ct, -st * ca, st * sa, a * ct],
        [st, ct * ca, -ct * sa, a * st],
        [zero, sa, ca, d],
        [zero, zero, zero, one],
    ]
    return np.stack([np.stack(r, -1) for r in rows], -2)


def dh_parameters(q, *, d: float = 0.0, L: float):
    """DH rows ``(θ, d, a, α)`` of Table 1 for joint values ``q``.

    Parameters
    ----------
    q : array_like, shape (..., 5)
        ``(q1, q2, q3, q4, q5)`` in (m, m, m, rad, rad).
    d : float, keyword-only
        DH offset of row 5 along z4 (m). The statics of the paper need ``d = 0`` (§b.3).
    L : float, keyword-only
        Manipulator length |O4 O5| along x5 (m).

    Returns
    -------
    theta, d, a, alpha : ndarray, shape (..., 5)
        One entry per DH row i = 1..5 (rad, m, m, rad).
    """
    q = _joint_array(q)
    d = finite_scalar(d, "d")
    L = positive_scalar(L, "L")
    z = np.zeros(q.shape[:-1])
    h = np.pi / 2
    theta = np.stack([z, z - h, z, q[..., 3], q[..., 4]], -1)
    dd = np.stack([q[..., 0], q[..., 1], q[..., 2], z, z + d], -1)
    a = np.stack([z, z, z, z, z + L], -1)
    alpha = np.stack([z - h, z - h, z, z + h, z], -1)
    return theta, dd, a, alpha


def dh_transforms(q, *, d: float = 0.0, L: float) -> np.ndarray:
    """Link transforms ``T_{i-1,i}`` of Table 1 in standard DH (§b.1).

    Parameters
    ----------
    q : array_like, shape (..., 5)
        Joint values ``(q1, q2, q3, q4, q5)`` in (m, m, m, rad, rad).
    d : float, keyword-only
        Offset of row 5 along z4 (m); default 0.
    L : float, keyword-only
        Manipulator length (m).

    Returns
    -------
    ndarray, shape (..., 5, 4, 4)
        ``T[..., i]`` is the homogeneous transform from frame i to frame i-1,
        ``Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)``. Their product (times ``Tr(p_home)``) is the pose
        of frame 5 (origin O5 = D, x5 = tool axis) in frame 0.
    """
    return _dh_matrix(*dh_parameters(q, d=d, L=L))


def _joint_array(q) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.ndim == 0 or q.shape[-1] != 5:
        raise MocapValueError(
            f"q must have shape (5,) or (n, 5) holding (q1, q2, q3, q4, q5) in (m, m, m, rad, rad), "
            f"got shape {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise MocapValueError("q contains NaN or inf; drop or fill those samples first")
    return q


# --------------------------------------------------------------------------------------
# Forward kinematics
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ForwardKinematics:
    """Points and axes of the SAR in frame 0 (m), shapes ``(..., 3)`` as the input ``q``.

    Attributes
    ----------
    point_a_m : ndarray
        U-joint centre A = O3 = O4 (where the sensor force F_A acts).
    point_d_m : ndarray
        Tip D = O5 = A + d z4 + L x5.
    tool_axis : ndarray
        Unit stick axis x5 (from the U-joint towards the tip).
    q5_axis : ndarray
        Unit axis z4 = z5 of the second passive joint.
    point_c_m : ndarray or None
        Centre of mass C = A + d z4 + |AC| x5, when ``com_m`` was given.
    """

    point_a_m: np.ndarray
    point_d_m: np.ndarray
    tool_axis: np.ndarray
    q5_axis: np.ndarray
    point_c_m: np.ndarray | None = None


def tool_axes(q4, q5):
    """Unit axes ``x5`` (stick) and ``z4`` (q5 axis) in frame 0 for passive joints q4, q5 (rad).

    Returns two arrays of shape ``broadcast(q4, q5).shape + (3,)`` (§b.2).
    """
    q4, q5 = np.broadcast_arrays(np.asarray(q4, dtype=float), np.asarray(q5, dtype=float))
    c4, s4, c5, s5 = np.cos(q4), np.sin(q4), np.cos(q5), np.sin(q5)
    x5 = np.stack([s5, -s4 * c5, c4 * c5], -1)
    z4 = np.stack([np.zeros_like(c4), c4, s4], -1)
    return x5, z4


def forward_kinematics(q, *, L: float, d: float = 0.0, p_home=0.0, com_m: float | None = None):
    """Closed-form forward kinematics of Table 1 (§b.2).

    Parameters
    ----------
    q : array_like, shape (5,) or (n, 5)
        ``(q1, q2, q3, q4, q5)`` in (m, m, m, rad, rad).
    L : float, keyword-only
        Manipulator length |O4 O5| along x5 (m).
    d : float, keyword-only
        DH offset along z4 (m); the force models assume 0.
    p_home : float or array_like, shape (3,), keyword-only
        Position of the robot zero in frame 0 (m); A = p_home + (q3, q2, q1).
    com_m : float, optional, keyword-only
        Distance |AC| of the centre of mass along the stick (m); adds ``point_c_m``.

    Returns
    -------
    ForwardKinematics
    """
    q = _joint_array(q)
    L = positive_scalar(L, "L")
    d = finite_scalar(d, "d")
    p_home = np.broadcast_to(np.asarray(p_home, dtype=float), (3,))
    a = p_home + np.stack([q[..., 2], q[..., 1], q[..., 0]], -1)
    x5, z4 = tool_axes(q[..., 3], q[..., 4])
    base = a + d * z4
    c = None
    if com_m is not None:
        c = base + finite_scalar(com_m, "com_m") * x5
    return ForwardKinematics(point_a_m=a, point_d_m=base + L * x5, tool_axis=x5, q5_axis=z4, point_c_m=c)


# --------------------------------------------------------------------------------------
# Passive joints from the support point
# --------------------------------------------------------------------------------------
def passive_joints(A, B, *, d: float = 0.0, min_cos_q5: float = 0.1):
    """Passive joints q4, q5 that make the stick pass through the support B (§b.3).

    Geometric solution, branch ``|q5| < π/2``: with ``r = B - A``, ``m2 = r_y² + r_z²`` and
    ``T = sqrt(m2 - d²)``,  ``q5 = atan2(r_x, T)`` (= asin(r_x / sqrt(|r|² - d²))) and
    ``q4 = atan2(d r_z - T r_y, T r_z + d r_y)``. For d = 0 this is ``u = r/|r|``,
    ``q5 = asin(u_x)``, ``q4 = atan2(-u_y, u_z)``. For d ≠ 0 the shaft is the line through
    ``A + d z4`` along x5, and B lies on it at distance ``sqrt(|r|² - d²)``.
    The printed eq (3) of the paper is not used (it is wrong in floating point and for d ≠ 0).

    Parameters
    ----------
    A : array_like, shape (3,) or (n, 3)
        U-joint centre in frame 0 (m).
    B : array_like, shape (3,) or (n, 3)
        Support point in frame 0 (m).
    d : float, keyword-only
        DH offset of row 5 (m).
    min_cos_q5 : float, keyword-only
        A :class:`MocapWarning` is issued for poses with ``cos q5`` below this (the stick
        close to X0, the q4 axis: gimbal lock, q4 ill-defined).

    Returns
    -------
    q4, q5 : ndarray, shape (n,) (0-d for single vectors)
        Passive joint angles (rad).

    Raises
    ------
    MocapValueError
        If ``|B - A| <= |d|`` or ``r_y² + r_z² < d²`` (no stick orientation reaches B).
    """
    single = np.ndim(A) == 1 and np.ndim(B) == 1
    A, B = poses((A, "A"), (B, "B"))
    d = finite_scalar(d, "d")
    r = B - A
    rn = norm(r)
    m2 = r[:, 1] ** 2 + r[:, 2] ** 2
    bad = rn <= abs(d) if d != 0 else rn == 0
    if np.any(bad):
        i = int(np.argmax(bad))
        raise MocapValueError(
            f"support B is too close to the U-joint centre A at pose {i}: |B - A| = {rn[i]:.6g} m, "
            f"which must exceed |d| = {abs(d):.6g} m; check A, B and the units (metres)"
        )
    bad = m2 < d * d
    if np.any(bad):
        i = int(np.argmax(bad))
        raise MocapValueError(
            f"no stick orientation reaches B at pose {i}: r_y² + r_z² = {m2[i]:.6g} m² < d² = {d * d:.6g} m² "
            "(B lies almost along X0 from A); move A or check d"
        )
    T = np.sqrt(np.maximum(m2 - d * d, 0.0))
    q5 = np.arctan2(r[:, 0], T)
    q4 = np.arctan2(d * r[:, 2] - T * r[:, 1], T * r[:, 2] + d * r[:, 1])
    cos5 = np.cos(q5)
    near = cos5 < min_cos_q5
    if np.any(near):
        i = int(np.argmin(cos5))
        warnings.warn(
            f"{int(near.sum())} pose(s) have the stick close to X0 (cos q5 < {min_cos_q5}; worst pose {i}, "
            f"q5 = {np.degrees(q5[i]):.2f}°): q4 is ill-defined there (gimbal lock); keep |q5| well below 90°",
            MocapWarning,
            stacklevel=2,
        )
    if single:
        return q4[0], q5[0]
    return q4, q5


# --------------------------------------------------------------------------------------
# Driving the SAR from a measured tool trajectory
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SarJoints:
    """Joint trajectory of the SAR that reproduces a tool trajectory (frame 0, SI units).

    Attributes
    ----------
    q : ndarray, shape (T, 5)
        ``(q1, q2, q3, q4, q5)`` in (m, m, m, rad, rad).
    point_a_m : ndarray, shape (T, 3)
        U-joint centre A = D_measured - L u.
    point_d_m : ndarray, shape (T, 3)
        Tip of the SAR model, ``A + L (B - A)/|B - A|`` (equals the measured tip when the
        measured line passes exactly through the support).
    support_m : ndarray, shape (3,)
        Support point B in frame 0.
    ab_m : ndarray, shape (T,)
        |AB| (m), the lever arm entering the force models.
    miss_m : ndarray, shape (T,)
        Distance of the support from the measured tool line (m): a trocar-slip check.
    near_gimbal_lock : ndarray of bool, shape (T,)
        Frames with ``cos q5 < min_cos_q5``.
    """

    q: np.ndarray
    point_a_m: np.ndarray
    point_d_m: np.ndarray
    support_m: np.ndarray
    ab_m: np.ndarray
    miss_m: np.ndarray
    near_gimbal_lock: np.ndarray


def sar_joints_from_tool(
    tip_m,
    direction,
    *,
    support_m,
    L: float,
    R_sar_lab=None,
    t_sar_lab=None,
    p_home=0.0,
    max_miss_m: float = 0.005,
    min_cos_q5: float = 0.1,
) -> SarJoints:
    """SAR joints that hold a manipulator of length L along a measured tool line (d = 0).

    The tool line (tip D, unit direction u from the handle towards the tip) is assumed to
    pass through the support (trocar) B. The U-joint centre is placed at ``A = D - L u``;
    ``(q3, q2, q1) = A - p_home`` (§b.2) and q4, q5 follow from A and B (§b.3).

    Parameters
    ----------
    tip_m : array_like, shape (T, 3) or (3,)
        Tool tip positions in the lab frame (m).
    direction : array_like, shape (T, 3) or (3,)
        Tool axis, pointing from the handle towards the tip, lab frame (any length > 0).
    support_m : array_like, shape (3,), keyword-only
        Support / trocar point in the lab frame (m).
    L : float, keyword-only
        Manipulator length |AD| (m).
    R_sar_lab : array_like, shape (3, 3), optional, keyword-only
        Rotation taking lab coordinates to frame 0, ``x_0 = R_sar_lab @ x_lab + t_sar_lab``.
        Default :data:`R_SAR_LAB_DEFAULT`: lab X -> Z0, lab Y -> X0, lab Z (up) -> Y0 (up).
    t_sar_lab : array_like, shape (3,), optional, keyword-only
        Position of the lab origin in frame 0 (m); default 0.
    p_home : float or array_like, shape (3,), keyword-only
        Robot zero in frame 0 (m).
    max_miss_m : float, keyword-only
        A :class:`MocapWarning` is issued when the support lies farther than this from the
        measured tool line in any frame.
    min_cos_q5 : float, keyword-only
        Gimbal-lock threshold passed to :func:`passive_joints`.

    Returns
    -------
    SarJoints

    Raises
    ------
    MocapValueError
        Wrong shapes, a zero direction, an improper rotation, or frames where the support
        does not lie between A and the tip (``0 < (B - A)·u < L`` violated).
    """
    L = positive_scalar(L, "L")
    R = R_SAR_LAB_DEFAULT if R_sar_lab is None else np.asarray(R_sar_lab, dtype=float)
    if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise MocapValueError(
            f"R_sar_lab must be a proper 3x3 rotation (orthonormal, det +1), got {np.array2string(R)}"
        )
    t = np.zeros(3) if t_sar_lab is None else vectors(t_sar_lab, "t_sar_lab").reshape(3)
    tip, u = poses((tip_m, "tip_m"), (direction, "direction"))
    B = vectors(support_m, "support_m")
    if B.shape != (3,):
        raise MocapValueError(f"support_m must be one point of shape (3,), got shape {B.shape}")
    un = norm(u)
    if np.any(un == 0):
        raise MocapValueError(f"direction has zero length at frame {int(np.argmin(un))}; a unit tool axis is needed")
    D = tip @ R.T + t
    u = (u / un[:, None]) @ R.T
    B0 = R @ B + t
    A = D - L * u
    s = dot(B0 - A, u)
    bad = (s <= 0) | (s >= L)
    if np.any(bad):
        idx = np.flatnonzero(bad)
        raise MocapValueError(
            f"the support is not between the U-joint and the tip in {idx.size} frame(s) (first {idx[0]}: "
            f"distance along the stick {s[idx[0]]:.4g} m, expected 0 < s < L = {L:.4g} m); "
            "check L, support_m, the direction sign (handle -> tip) and R_sar_lab"
        )
    miss = norm(B0 - D - dot(B0 - D, u)[:, None] * u)
    if np.max(miss) > max_miss_m:
        i = int(np.argmax(miss))
        warnings.warn(
            f"the support lies up to {miss[i] * 1000:.1f} mm from the measured tool line (frame {i}; "
            f"threshold {max_miss_m * 1000:.1f} mm): the trocar slipped or support_m is wrong; "
            "the SAR model tip will differ from the measured tip",
            MocapWarning,
            stacklevel=2,
        )
    q4, q5 = passive_joints(A, B0, min_cos_q5=min_cos_q5)
    p_home = np.broadcast_to(np.asarray(p_home, dtype=float), (3,))
    rel = A - p_home
    q = np.column_stack([rel[:, 2], rel[:, 1], rel[:, 0], q4, q5])
    rab = B0 - A
    ab = norm(rab)
    return SarJoints(
        q=q,
        point_a_m=A,
        point_d_m=A + L * rab / ab[:, None],
        support_m=B0,
        ab_m=ab,
        miss_m=miss,
        near_gimbal_lock=np.cos(q5) < min_cos_q5,
    )


# --------------------------------------------------------------------------------------
# Pinocchio model of the same chain
# --------------------------------------------------------------------------------------
def build_pinocchio_model(
    *,
    L: float,
    d: float = 0.0,
    p_home=0.0,
    mass_kg: float = 0.0,
    com_m: float = 0.0,
    inertia_com_kgm2=None,
    g: float = 9.81,
):
    """Pinocchio model of the Table-1 chain (P, P, P, R, R), built from the DH rows.

    With a standard DH row ``Rz(θ) Tz(d) Tx(a) Rx(α)``, a prismatic joint moves along and a
    revolute joint turns about z_{i-1}, which commutes with the constant Rz/Tz parts, so
    row i = ``J_z(q_i) K_i`` with a constant ``K_i``; joint i is placed at ``K_{i-1}`` on
    its parent (``K_0 = Tr(p_home)``) and the tip frame at ``K_5`` on joint 5.

    Parameters
    ----------
    L, d : float, keyword-only
        Manipulator length and DH offset (m).
    p_home : float or array_like, shape (3,), keyword-only
        Robot zero in frame 0 (m).
    mass_kg, com_m : float, keyword-only
        Manipulator mass (kg) and COM distance along x5 from O4 (m), attached to joint 5.
        The cartesian links are massless.
    inertia_com_kgm2 : array_like, shape (3, 3), optional, keyword-only
        Rotational inertia about the COM in frame-5 axes; default zero (point mass).
    g : float, keyword-only
        Gravity (m/s²); ``model.gravity`` is set to ``(0, -g, 0)`` because Y0 is up.

    Returns
    -------
    pinocchio.Model
        ``nq = nv = 5``, configuration ``(q1, ..., q5)``. Operational frames ``"A"`` (O4,
        frame-4 axes), ``"C"`` (COM) and ``"D"`` (O5 = tip, frame-5 axes, x along the stick).
    """
    import pinocchio as pin

    L = positive_scalar(L, "L")
    d = finite_scalar(d, "d")
    mass = positive_scalar(mass_kg, "mass_kg", allow_zero=True)
    com = finite_scalar(com_m, "com_m")
    p_home = np.broadcast_to(np.asarray(p_home, dtype=float), (3,)).copy()
    theta, dd, a, alpha = dh_parameters(np.zeros(5), d=d, L=L)
    # Constant part K_i of each row (joint variable set to zero).
    K = [pin.SE3(np.eye(3), p_home)]
    for i in range(5):
        K.append(pin.SE3(_dh_matrix(theta[i], dd[i], a[i], alpha[i])))
    model = pin.Model()
    model.name = "sar"
    parent = 0
    for i, kind in enumerate(JOINT_TYPES):
        joint = pin.JointModelPZ() if kind == "P" else pin.JointModelRZ()
        parent = model.addJoint(parent, joint, K[i], f"q{i + 1}")
        model.appendBodyToJoint(parent, pin.Inertia.Zero(), pin.SE3.Identity())
    # Joint-5 frame: origin O4 = A, x = x5 (stick), z = z4. COM at (|AC|, 0, d).
    Ic = np.zeros((3, 3)) if inertia_com_kgm2 is None else np.asarray(inertia_com_kgm2, dtype=float)
    model.appendBodyToJoint(parent, pin.Inertia(mass, np.array([com, 0.0, d]), Ic), pin.SE3.Identity())
    j4 = model.getJointId("q4")
    model.addFrame(pin.Frame("A", j4, K[4], pin.FrameType.OP_FRAME))
    model.addFrame(pin.Frame("C", parent, pin.SE3(np.eye(3), np.array([com, 0.0, d])), pin.FrameType.OP_FRAME))
    model.addFrame(pin.Frame("D", parent, K[5], pin.FrameType.OP_FRAME))
    model.gravity.linear = np.array([0.0, -positive_scalar(g, "g"), 0.0])
    return model
