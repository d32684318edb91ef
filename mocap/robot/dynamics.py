"""Robot dynamics along a trial's joint trajectories (docs/equations.md §h.3): models, inverse dynamics, drives.

The robots (the RCM mechanism of §f.1 and the SAR of §b) are described by a **URDF**, which
supplies the kinematic structure, and a **TOML configuration** (``mocap/data/*_robot.toml``,
read by :mod:`mocap.io.robot`), the one file a user edits: link masses, centres of mass,
inertias, joint limits, gravity in the base frame, gear ratios, motor constants, ratings and
PID gains. :func:`build_robot` parses the URDF with Pinocchio and **replaces** every link's
inertial parameters, the joint limits and the gravity vector with the configuration's values.

Conventions
-----------
* RCM: the base frame is the RCM frame {C} (z_C down into the patient), so gravity is
  ``+g e_z`` in it by default; joints ``phi1`` (about x_C), ``phi2`` (about ``Rx(φ1) e_y``),
  ``s3`` (along the tool axis). SAR: frame 0 with Y0 up, gravity ``(0, -g, 0)``; joints
  q1..q3 prismatic, q4, q5 the passive universal joint (no drive).
* Joint columns follow docs/formats.md's joints.csv: ``<joint>_<unit>``, ``<joint>_<unit>_s``,
  ``<joint>_<unit>_s2`` with unit ``rad`` (revolute) or ``m`` (prismatic).
* Torque columns (torques.csv): ``tau_<joint>_nm`` / ``f_<joint>_n`` (full inverse dynamics)
  and ``tau_<joint>_gravity_nm`` / ``f_<joint>_gravity_n`` (gravity only, ``rnea(q, 0, 0)``).
  They are the rigid-body generalized forces at the joints, without the motors' rotor
  inertia (that enters the drive simulation).
* Motor columns (motors.csv), per actuated joint: ``<joint>_voltage_v``, ``<joint>_current_a``,
  ``<joint>_torque_nm`` (``k i`` at the motor shaft), ``<joint>_speed_rad_s`` (motor shaft),
  ``<joint>_error_rad`` / ``<joint>_error_m`` (joint-side ``q_ref - q``) and
  ``<joint>_saturated`` (1 when the voltage clamp is active at the sample).

The entry point for the pipeline is :func:`run_dynamics`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning, OptionError
from mocap.core.hints import misspelt_hint
from mocap.core.robots import (  # noqa: F401  (re-exported)
    KINDS,
    MODES,
    JointParams,
    LinkParams,
    RobotConfig,
    SimulationSettings,
    SupportParams,
    inertia_matrix,
)
from mocap.core.vocabulary import STATUS_NAMES, SUPPORT_COLUMNS, SUPPORT_GRAVITY_COLUMNS
from mocap.robot._common import uniform_step
from mocap.robot.drives import (
    METHODS,
    DriveResult,
    JointReference,
    check_servo_mode,
    simulate_drives,
    sizing_summary,
)

REFERENCES = ("samples", "smoothed")
#: Window of the smoothed drive reference (s): a local cubic over 0.11 s (11 samples at
#: 100 Hz) passes the 5 Hz motion band and removes the finite-difference noise of q''.
REFERENCE_WINDOW_S = 0.11


# --------------------------------------------------------------------------------------
# Configuration objects (built by mocap.io.robot from the TOML; can be built in code too)
# --------------------------------------------------------------------------------------










# --------------------------------------------------------------------------------------
# Pinocchio model
# --------------------------------------------------------------------------------------
class RobotModel:
    """Pinocchio model of a :class:`RobotConfig` and vectorised rigid-body quantities.

    Built by :func:`build_robot`. ``model.armature`` is zero (torques are rigid-body only);
    the coupled drive simulation uses its own copy with the rotor inertias as armature.

    Attributes
    ----------
    config : RobotConfig
    model : pinocchio.Model
        nq = nv = number of joints, one DOF each, in ``config.joints`` order.
    data : pinocchio.Data
    """

    def __init__(self, config: RobotConfig, model):
        self.config = config
        self.model = model
        self.data = model.createData()
        self.nv = model.nv

    # ---- per configuration -----------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        """Joint-space inertia ``M(q)`` (crba, symmetrised), shape (n, n)."""
        import pinocchio as pin

        M = pin.crba(self.model, self.data, self._q(q))
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self, q, v) -> np.ndarray:
        """``h(q, v) = C(q, v) v + g(q)`` (pinocchio.nonLinearEffects), shape (n,)."""
        import pinocchio as pin

        return pin.nonLinearEffects(self.model, self.data, self._q(q), self._q(v)).copy()

    def potential_energy(self, q) -> float:
        """Gravitational potential energy ``V(q) = -Σ m_i g·c_i`` (J)."""
        import pinocchio as pin

        return float(pin.computePotentialEnergy(self.model, self.data, self._q(q)))

    def forward_dynamics(self, q, v, tau) -> np.ndarray:
        """Joint accelerations from torques (pinocchio.aba), shape (n,)."""
        import pinocchio as pin

        return pin.aba(self.model, self.data, self._q(q), self._q(v), self._q(tau)).copy()

    # ---- along a trajectory ----------------------------------------------------------
    def inverse_dynamics(self, q, v, a) -> np.ndarray:
        """Joint torques/forces ``τ = M(q) a + h(q, v)`` (pinocchio.rnea) for every frame.

        Parameters
        ----------
        q, v, a : array_like, shape (T, n) or (n,)
            Positions (rad, m), velocities, accelerations.

        Returns
        -------
        ndarray, shape (T, n) (or (n,))
            N·m for revolute joints, N for prismatic ones.
        """
        import pinocchio as pin

        q, v, a, single = self._rows(q, v, a)
        out = np.empty_like(q)
        m, d, rnea = self.model, self.data, pin.rnea
        for k in range(q.shape[0]):
            out[k] = rnea(m, d, q[k], v[k], a[k])
        return out[0] if single else out

    def gravity_torques(self, q) -> np.ndarray:
        """Gravity-only torques/forces ``g(q) = rnea(q, 0, 0)`` for every frame, shape (T, n) (or (n,))."""
        import pinocchio as pin

        (q,), single = self._rows_one(q)
        out = np.empty_like(q)
        m, d, grav = self.model, self.data, pin.computeGeneralizedGravity
        for k in range(q.shape[0]):
            out[k] = grav(m, d, q[k])
        return out[0] if single else out

    def support_basis(self, q, distance_m):
        """What a unit support reaction does to the joints, for every frame.

        The reaction at B is ``F_B = W φ`` with ``W`` (3, 2) an orthonormal basis of the plane
        perpendicular to the shaft (frictionless) and φ its two components. Applied at the
        shaft point ``B = O + d u`` of the support link (O its frame origin, u the shaft axis),
        it adds ``H φ`` to the joints' generalized forces, ``H = J_Oᵀ [W; [d u]x W]`` with
        ``J_O`` the link frame's Jacobian in world-aligned axes (pinocchio.computeFrameJacobian).

        Parameters
        ----------
        q : array_like, shape (T, n)
        distance_m : array_like, shape (T,)
            ``|OB|`` along the shaft (m).

        Returns
        -------
        H : ndarray, shape (T, n, 2)
            Generalized force per unit reaction component (N/N for prismatic, N·m/N for revolute joints).
        W : ndarray, shape (T, 3, 2)
            The reaction directions in the base frame.
        """
        import pinocchio as pin

        sup = self.config.support
        (q,), _ = self._rows_one(q)
        d = np.asarray(distance_m, dtype=float).reshape(-1)
        if d.size != q.shape[0]:
            raise MocapValueError(f"support distance needs {q.shape[0]} values (one per frame), got {d.size}")
        if not self.model.existFrame(sup.link, pin.FrameType.BODY):
            raise MocapValueError(f"robot {self.config.name}: support link {sup.link!r} is not in the URDF")
        fid = self.model.getFrameId(sup.link, pin.FrameType.BODY)
        T, n = q.shape
        J = np.empty((T, 6, n))
        R = np.empty((T, 3, 3))
        m, data, jac, lwa = self.model, self.data, pin.computeFrameJacobian, pin.LOCAL_WORLD_ALIGNED
        for k in range(T):
            J[k] = jac(m, data, q[k], fid, lwa)  # also places data.oMf[fid]
            R[k] = data.oMf[fid].rotation
        u = R @ sup.axis_link
        W = _perpendicular_basis(u)
        r = (d[:, None] * u)[:, :, None]
        moment = np.cross(r, W, axis=1)  # (T, 3, 2): r x each column of W
        H = np.einsum("tkn,tkj->tnj", J[:, :3], W) + np.einsum("tkn,tkj->tnj", J[:, 3:], moment)
        return H, W

    def supported_inverse_dynamics(self, q, v, a, distance_m, *, tau=None):
        """Joint loads with the support reaction that leaves the passive joints unloaded.

        Solves ``H_p φ = τ_p`` (the passive rows of :meth:`support_basis`, two equations for
        the two reaction components), so that ``τ - H φ`` is zero at the passive joints:
        the support carries what the U-joint cannot.

        Parameters
        ----------
        q, v, a : array_like, shape (T, n)
        distance_m : array_like, shape (T,)
            ``|AB|`` (m) per frame.
        tau : array_like, shape (T, n), optional, keyword-only
            ``rnea(q, v, a)`` when already computed.

        Returns
        -------
        tau : ndarray, shape (T, n)
            Generalized forces the joints carry (zero at the passive joints, to rounding).
        support_force_n : ndarray, shape (T, 3)
            ``F_B``, the force on the link by the support, in the base frame (N).

        Raises
        ------
        MocapValueError
            Without a configured support, or where the passive rows are singular (the shaft
            along the first passive axis: gimbal lock, §b.3).
        """
        if self.config.support is None:
            raise MocapValueError(f"robot {self.config.name} has no [support] in its configuration")
        q = np.atleast_2d(np.asarray(q, dtype=float))
        tau = self.inverse_dynamics(q, v, a) if tau is None else np.atleast_2d(np.asarray(tau, dtype=float))
        H, W = self.support_basis(q, distance_m)
        return self.remove_support(tau, H, W)

    def remove_support(self, tau, H, W):
        """``τ - H φ`` and ``F_B = W φ`` with φ solving the passive rows ``H_p φ = τ_p``.

        See :meth:`supported_inverse_dynamics`; ``H, W`` from :meth:`support_basis`.
        """
        pas = [c for c, j in enumerate(self.config.joints) if not j.actuated]
        Hp = H[:, pas, :]
        cond = np.linalg.cond(Hp)
        if not np.all(cond < 1e10):
            k = int(np.argmax(~(cond < 1e10)))
            raise MocapValueError(
                f"support reaction undetermined at sample {k}: the passive joints' rows are singular "
                "(shaft along the first passive axis, gimbal lock)"
            )
        phi = np.linalg.solve(Hp, np.asarray(tau, dtype=float)[:, pas, None])[..., 0]
        out = tau - np.einsum("tnj,tj->tn", H, phi)  # zero at the passive joints, to rounding
        return out, np.einsum("tkj,tj->tk", W, phi)

    # ---- helpers ---------------------------------------------------------------------
    def _q(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size != self.nv:
            raise MocapValueError(f"expected {self.nv} joint values ({', '.join(self.config.joint_names)}), got {x.size}")
        return x

    def _rows(self, *arrays):
        single = np.ndim(arrays[0]) == 1
        out = []
        for x in arrays:
            x = np.atleast_2d(np.asarray(x, dtype=float))
            if x.ndim != 2 or x.shape[1] != self.nv:
                raise MocapValueError(
                    f"joint arrays must have shape (T, {self.nv}) for joints {', '.join(self.config.joint_names)}, got {x.shape}"
                )
            out.append(np.ascontiguousarray(x))
        if len({x.shape for x in out}) != 1:
            raise MocapValueError(f"q, v, a must have the same shape, got {[x.shape for x in out]}")
        return (*out, single)

    def _rows_one(self, q):
        *arrays, single = self._rows(q)
        return arrays, single


def build_robot(config: RobotConfig) -> RobotModel:
    """Pinocchio model from the configuration's URDF, with its inertias, limits and gravity.

    Every link listed in ``config.links`` gets its mass, COM and inertia (about the COM, link
    axes) moved to the frame of the joint that carries it; the URDF's own ``<inertial>``
    values are discarded. Joint limits and ``model.gravity`` come from the configuration.

    Parameters
    ----------
    config : RobotConfig
        From :func:`mocap.io.robot.load_robot_config` (URDF path, links, joints, drives, gravity).

    Returns
    -------
    RobotModel
        The Pinocchio model and data, one DOF per joint in ``config.joints`` order.

    Raises
    ------
    MocapValueError
        The URDF does not parse, a joint is not a 1-DOF revolute/prismatic joint, the joint
        names differ from the configuration's, or a moving link has no inertial parameters.
    """
    import pinocchio as pin

    if not isinstance(config, RobotConfig):
        raise MocapValueError(f"config must be a mocap.RobotConfig, got {type(config).__name__}")
    try:
        model = pin.buildModelFromXML(config.urdf_xml)
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError with the parser's text
        raise MocapValueError(f"robot {config.name}: the URDF could not be parsed by Pinocchio: {exc}") from None
    names = list(model.names)[1:]
    if names != config.joint_names:
        raise MocapValueError(
            f"robot {config.name}: the URDF's joints {names} differ from the configuration's {config.joint_names}"
        )
    if model.nq != len(names) or model.nv != len(names):
        raise MocapValueError(
            f"robot {config.name}: every joint must have one degree of freedom (revolute with limits or prismatic); "
            f"nq = {model.nq}, nv = {model.nv} for {len(names)} joints"
        )
    for jid in range(1, model.njoints):
        short = model.joints[jid].shortname()
        kind = config.joints[jid - 1].kind
        ok = (kind == "revolute" and short.startswith(("JointModelR", "JointModelRevolute"))) or (
            kind == "prismatic" and short.startswith(("JointModelP", "JointModelPrismatic")))
        if not ok:
            raise MocapValueError(f"robot {config.name}: joint {names[jid - 1]} is {short} in the URDF but {kind} in the configuration")
    # Inertias: sum of the configured links on each joint, in the joint frame.
    inertias = [pin.Inertia.Zero() for _ in range(model.njoints)]
    covered = set()
    for link in config.links:
        if not model.existFrame(link.name, pin.FrameType.BODY):
            raise MocapValueError(f"robot {config.name}: link {link.name!r} is not in the URDF")
        fr = model.frames[model.getFrameId(link.name, pin.FrameType.BODY)]
        jid = fr.parentJoint
        if jid == 0:
            continue  # fixed to the base: does not enter the dynamics
        inertias[jid] = inertias[jid] + fr.placement.act(pin.Inertia(link.mass_kg, link.com_m, link.inertia_kgm2))
        covered.add(link.name)
    moving = [f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint != 0]
    missing = [n for n in moving if n not in covered]
    if missing:
        raise MocapValueError(
            f"robot {config.name}: no inertial parameters (mass_kg, com_m, inertia_kgm2) for moving link(s) {missing}"
        )
    for jid in range(1, model.njoints):
        model.inertias[jid] = inertias[jid]
    lo = np.array([j.limits[0] for j in config.joints])
    hi = np.array([j.limits[1] for j in config.joints])
    model.lowerPositionLimit = lo
    model.upperPositionLimit = hi
    model.armature = np.zeros(model.nv)
    model.gravity.linear = config.gravity_m_s2.copy()
    return RobotModel(config, model)


# --------------------------------------------------------------------------------------
# Trajectory input and checks
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JointSamples:
    """Joint trajectory as arrays, in ``config.joints`` order.

    Attributes
    ----------
    frame : ndarray of int, shape (T,)
    time_s : ndarray, shape (T,)
    q, v, a : ndarray, shape (T, n)
    support_distance_m : ndarray, shape (T,), or None
        ``|AB|`` per frame when the robot has a support.
    """

    frame: np.ndarray
    time_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    support_distance_m: np.ndarray | None = None


def joint_samples(joints, config: RobotConfig) -> JointSamples:
    """Pick the configuration's joint columns out of a joints table.

    Parameters
    ----------
    joints : pandas.DataFrame or mapping of str -> array_like
        Columns ``time_s``, optional ``frame``, and for every joint ``<joint>_<unit>``,
        ``<joint>_<unit>_s`` and ``<joint>_<unit>_s2`` (docs/formats.md joints.csv; other columns
        are ignored).
    config : RobotConfig

    Raises
    ------
    MocapValueError
        A missing column, non-finite values (naming joint, frame and time), or times that do
        not increase.
    """
    cols = list(joints.columns) if hasattr(joints, "columns") else list(joints.keys())

    def get(name):
        if name not in cols:
            needed = ["time_s"] + [c for j in config.joints
                                   for c in (j.position_column, j.velocity_column, j.acceleration_column)]
            hint = misspelt_hint(name, cols, needed)
            raise MocapValueError(
                f"the joints table has no column '{name}'{hint}; robot {config.name} needs time_s and, per joint, "
                + ", ".join(f"{j.position_column}, {j.velocity_column}, {j.acceleration_column}" for j in config.joints)
            )
        return np.asarray(joints[name], dtype=float).reshape(-1)

    t = get("time_s")
    T = t.size
    if T < 2:
        raise MocapValueError(f"the joints table needs at least 2 frames, got {T}")
    frame = np.asarray(joints["frame"]).reshape(-1).astype(np.int64) if "frame" in cols else np.arange(T)
    if not np.all(np.isfinite(t)):
        k = int(np.argmin(np.isfinite(t)))
        raise MocapValueError(f"time_s is NaN or inf at frame {frame[k]}")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise MocapValueError(f"time_s must increase strictly: frame {frame[k]} has t = {t[k]:.6g} s after t = {t[k - 1]:.6g} s")
    arrays = []
    for kind in ("position_column", "velocity_column", "acceleration_column"):
        block = np.empty((T, len(config.joints)))
        for c, j in enumerate(config.joints):
            name = getattr(j, kind)
            x = get(name)
            bad = ~np.isfinite(x)
            if np.any(bad):
                k = int(np.argmax(bad))
                raise MocapValueError(
                    f"{name} (joint {j.name}) is NaN or inf in {int(bad.sum())} frame(s), first at frame {frame[k]} "
                    f"(t = {t[k]:.4f} s): the dynamics need a gap-free trajectory; fill the gaps or trim the trial"
                )
            block[:, c] = x
        arrays.append(block)
    dist = None
    if config.support is not None:
        name = config.support.distance_column
        dist = get(name)
        bad = ~(np.isfinite(dist) & (dist > 0))
        if np.any(bad):
            k = int(np.argmax(bad))
            raise MocapValueError(f"{name} (support distance |AB|) must be a finite length > 0 m; frame {frame[k]} "
                                  f"(t = {t[k]:.4f} s) has {dist[k]!r}")
    return JointSamples(frame=frame, time_s=t, q=arrays[0], v=arrays[1], a=arrays[2], support_distance_m=dist)


def check_joint_limits(config: RobotConfig, q, *, time_s=None, frame=None) -> None:
    """Raise :class:`MocapValueError` if any joint leaves its configured limits.

    Parameters
    ----------
    config : RobotConfig
    q : array_like, shape (T, n)
        Joint positions in ``config.joints`` order.
    time_s, frame : array_like, shape (T,), optional, keyword-only
        For the message (default: sample indices).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    T = q.shape[0]
    frame = np.arange(T) if frame is None else np.asarray(frame)
    problems = []
    for c, j in enumerate(config.joints):
        lo, hi = j.limits
        x = q[:, c]
        bad = (x < lo) | (x > hi)
        if np.any(bad):
            k = int(np.argmax(bad))
            which, lim = ("lower", lo) if x[k] < lo else ("upper", hi)
            when = f"frame {frame[k]}" + (f" (t = {float(time_s[k]):.4f} s)" if time_s is not None else "")
            key = "limits_rad" if j.kind == "revolute" else "limits_m"
            problems.append(
                f"joint {j.name} leaves its limits [{lo:.6g}, {hi:.6g}] {j.unit} in {int(bad.sum())} frame(s), first at "
                f"{when}: {j.name} = {x[k]:.6g} {j.unit} beyond the {which} limit {lim:.6g} {j.unit} "
                f"(range in the trial [{x.min():.6g}, {x.max():.6g}]); widen joints.{j.name}.{key} in the robot "
                "configuration or check the trial"
            )
    if problems:
        raise MocapValueError("; ".join(problems))


# --------------------------------------------------------------------------------------
# Drives on the robot
# --------------------------------------------------------------------------------------
def simulate_robot_drives(robot: RobotModel, time_s, q, v, a, *, tau=None, mode: str = "decoupled",
                          method: str = "servo", rtol: float = 1e-6, atol_scale: float = 1.0,
                          max_step_s: float | None = None, anti_windup: bool = True,
                          support_distance_m=None, servo_rate_hz: float | None = None) -> DriveResult:
    """Simulate the drives of the robot's actuated joints tracking a joint trajectory.

    Parameters
    ----------
    robot : RobotModel
    time_s : array_like, shape (T,)
    q, v, a : array_like, shape (T, n)
        Reference trajectory of **all** joints (``robot.config.joints`` order).
    tau : array_like, shape (T, n), optional, keyword-only
        Joint loads along the reference (computed when omitted: inverse dynamics, with the
        support reaction taken out when the robot has a support).
    mode : {"decoupled", "coupled"}, keyword-only
        Decoupled: each motor sees ``tau`` along the reference as its load (the paper's
        way). Coupled: the motors drive Pinocchio's forward dynamics of the robot, with the
        reflected rotor inertia ``η N² J_m`` as armature; passive joints follow their
        reference (their motion is imposed by the support) and the actuated accelerations
        solve ``(M_aa + armature) q_a'' = τ_a - h_a - M_ap a_p`` (plus the support reaction,
        solved together with them so that the passive joints stay unloaded).
    method, rtol, atol_scale, max_step_s, anti_windup, servo_rate_hz : keyword-only
        See :func:`mocap.robot.drives.simulate_drives`.
    support_distance_m : array_like, shape (T,), optional, keyword-only
        ``|AB|`` per sample; required when the robot has a support.

    Returns
    -------
    DriveResult
        One column per actuated joint, in configuration order.
    """
    cfg = robot.config
    act = [c for c, j in enumerate(cfg.joints) if j.actuated]
    if not act:
        raise MocapValueError(f"robot {cfg.name} has no actuated joint to simulate")
    if cfg.support is not None and support_distance_m is None:
        raise MocapValueError(f"robot {cfg.name} has a support: give support_distance_m (|AB| per sample)")
    drives = [cfg.joints[c].drive for c in act]
    q, v, a = (np.asarray(x, dtype=float) for x in (q, v, a))
    if tau is None:
        tau = robot.inverse_dynamics(q, v, a)
        if cfg.support is not None:
            tau, _ = robot.supported_inverse_dynamics(q, v, a, support_distance_m, tau=tau)
    tau = np.asarray(tau, dtype=float)
    if mode not in MODES:
        raise MocapValueError(f"mode must be one of {MODES}, got {mode!r}")
    plant = _coupled_plant(robot, time_s, q, v, a, support_distance_m) if mode == "coupled" else None
    return simulate_drives(
        time_s, q[:, act], v[:, act], a[:, act], drives, mode=mode, joint_load=tau[:, act], plant=plant,
        method=method, rtol=rtol, atol_scale=atol_scale, max_step_s=max_step_s, anti_windup=anti_windup,
        servo_rate_hz=servo_rate_hz,
    )


def _coupled_plant(robot: RobotModel, time_s, q, v, a, support_distance_m):
    """``plant(t, q_a, v_a, τ_a, armature) -> q_a''`` for the coupled drive simulation.

    Passive joints follow their reference. With a support, the actuated accelerations and the
    two reaction components φ solve together::

        [M_aa + arm   -H_a] [q_a'']   [τ_a - h_a - M_ap a_p]
        [M_pa         -H_p] [φ    ] = [   -h_p - M_pp a_p  ]

    (the passive rows say the U-joint carries no moment), H from :meth:`RobotModel.support_basis`.
    """
    import pinocchio as pin

    cfg = robot.config
    act = [c for c, j in enumerate(cfg.joints) if j.actuated]
    pas = [c for c, j in enumerate(cfg.joints) if not j.actuated]
    model = robot.model.copy()
    data = model.createData()
    nv = model.nv
    if not pas:
        def plant(_t, qa, va, ta, arm):
            model.armature = arm
            return pin.aba(model, data, qa, va, ta)
        return plant
    support = cfg.support is not None
    extra = np.asarray(support_distance_m, dtype=float)[:, None] if support else None
    ref_p = JointReference(time_s, q[:, pas], v[:, pas], a[:, pas], extra=extra)
    helper = RobotModel(cfg, model) if support else None
    act_i, pas_i = np.array(act), np.array(pas)
    na = len(act)
    qf, vf = np.zeros(nv), np.zeros(nv)
    model.armature = np.zeros(nv)
    cache = {"key": None}

    def plant(tt, qa, va, ta, arm):
        key = (tt, qa.tobytes(), va.tobytes())
        if cache["key"] != key:  # the drive calls twice per evaluation with the same state
            qp, vp, ap, dist = ref_p(tt)
            qf[act_i], qf[pas_i] = qa, qp
            vf[act_i], vf[pas_i] = va, vp
            M = pin.crba(model, data, qf)
            M = np.triu(M) + np.triu(M, 1).T
            h = pin.nonLinearEffects(model, data, qf, vf)
            order = np.concatenate([act_i, pas_i])
            K = M[np.ix_(order, order)].copy()
            rhs = -(h[order] + M[np.ix_(order, pas_i)] @ ap)
            if support:
                H, _ = helper.support_basis(qf[None], dist)
                K = np.concatenate([K[:, :na], -H[0][order]], axis=1)
            else:
                K, rhs = K[:na, :na], rhs[:na]
            cache.update(key=key, K=K, rhs=rhs)
        K = cache["K"].copy()
        K[np.arange(na), np.arange(na)] += arm
        rhs = cache["rhs"].copy()
        rhs[:na] += ta
        return np.linalg.solve(K, rhs)[:na]

    return plant


# --------------------------------------------------------------------------------------
# Entry point for the pipeline / CLI
# --------------------------------------------------------------------------------------
def smoothed_reference(time_s, q, *, window_s: float = REFERENCE_WINDOW_S):
    """A smooth drive reference: q, q', q'' of a local cubic least-squares fit (Savitzky-Golay).

    The three come from the same local polynomial, so ``q'`` and ``q''`` are its exact
    derivatives rather than finite differences of a noisy signal (equations.md §h.4: the
    noisy FDM acceleration of the reference makes the load, and through it the PID, spike).

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Uniform sample times (s).
    q : array_like, shape (T, n)
    window_s : float, keyword-only
        Fit window (s), rounded to an odd number of samples (at least 5).

    Returns
    -------
    q, v, a : ndarray, shape (T, n)
    """
    from scipy.signal import savgol_filter

    t = np.asarray(time_s, dtype=float)
    q = np.asarray(q, dtype=float)
    h = uniform_step(t)
    if h is None:
        raise MocapValueError("reference = \"smoothed\" needs uniformly sampled joints (time_s steps differ)")
    w = max(5, int(round(float(window_s) / h)) | 1)
    if w > t.size:
        raise MocapValueError(f"the smoothed reference needs at least {w} frames ({window_s:g} s), got {t.size}")
    return tuple(savgol_filter(q, w, 3, deriv=d, delta=h, axis=0, mode="interp") for d in (0, 1, 2))


def _frame_status(joints):
    """The joints table's per-frame ``status`` (measured/filled/missing), or None without one."""
    cols = list(joints.columns) if hasattr(joints, "columns") else list(joints.keys())
    if "status" not in cols:
        return None
    st = np.asarray(joints["status"]).astype(str)
    bad = ~np.isin(st, STATUS_NAMES)
    if bad.any():
        k = int(np.argmax(bad))
        raise MocapValueError(f"status must be one of {', '.join(STATUS_NAMES)}; row {k} has {st[k]!r}")
    return st


def joint_loads(robot: RobotModel, s: JointSamples):
    """Full and gravity-only joint loads along a trajectory, with the support reaction taken out.

    Returns
    -------
    tau, tau_gravity : ndarray, shape (T, n)
        ``rnea(q, v, a)`` and ``rnea(q, 0, 0)``, minus what the support carries when the robot
        has one (then zero at the passive joints).
    support : tuple of two ndarrays (T, 3), or None
        ``F_B`` for the full and the gravity-only loads (base frame, N).
    """
    tau = robot.inverse_dynamics(s.q, s.v, s.a)
    tau_g = robot.gravity_torques(s.q)
    if robot.config.support is None:
        return tau, tau_g, None
    H, W = robot.support_basis(s.q, s.support_distance_m)
    tau, fb = robot.remove_support(tau, H, W)
    tau_g, fb_g = robot.remove_support(tau_g, H, W)
    return tau, tau_g, (fb, fb_g)


def torque_summary(config: RobotConfig, tau, tau_gravity, time_s) -> dict:
    """Peak (|max|) and RMS of the full and gravity-only joint torques/forces, per joint.

    Keys carry the unit: ``peak_nm``, ``rms_nm``, ``peak_gravity_nm``, ``rms_gravity_nm``,
    ``time_of_peak_s`` (``_n`` instead of ``_nm`` for prismatic joints).
    """
    out = {}
    t = np.asarray(time_s, dtype=float)
    for c, j in enumerate(config.joints):
        u = j.force_unit
        x, g = tau[:, c], tau_gravity[:, c]
        k = int(np.argmax(np.abs(x)))
        out[j.name] = {
            f"peak_{u}": float(np.abs(x[k])),
            f"rms_{u}": float(np.sqrt(np.mean(x * x))),
            f"peak_gravity_{u}": float(np.max(np.abs(g))),
            f"rms_gravity_{u}": float(np.sqrt(np.mean(g * g))),
            "time_of_peak_s": float(t[k]),
        }
    return out


def run_dynamics(joints, config: RobotConfig, *, mode: str | None = None, method: str | None = None,
                 gravity_m_s2=None, rtol: float | None = None, max_step_s: float | None = None,
                 simulate: bool = True, check_limits: bool = True, servo_rate_hz: float | None = None,
                 reference: str = "samples", reference_window_s: float = REFERENCE_WINDOW_S,
                 joint_covariance=None):
    """Inverse dynamics and drive simulation of a trial's joint trajectories.

    Parameters
    ----------
    joints : pandas.DataFrame or mapping of str -> array_like
        The trial's joints (docs/formats.md joints.csv columns; see :func:`joint_samples`).
    config : RobotConfig
        From :func:`mocap.io.robot.load_robot_config` (e.g. ``load_robot_config("rcm")``).
    mode : {"decoupled", "coupled"}, optional, keyword-only
        Default ``config.simulation.mode``.
    method : {"servo", "RK45", "Radau", "LSODA", "BDF", ...}, optional, keyword-only
        Default ``config.simulation.method`` ("servo" in the shipped robots).
    gravity_m_s2 : array_like, shape (3,), optional, keyword-only
        Gravity in the base frame, overriding the configuration (for the RCM: in {C}, i.e.
        ``R_lab_rcm.T @ g_lab`` with the trial's RCM frame).
    rtol, max_step_s : float, optional, keyword-only
        Solver settings, default from ``config.simulation``.
    simulate : bool, keyword-only
        False: inverse dynamics only (motors table empty).
    check_limits : bool, keyword-only
        Raise when the trajectory leaves the joint limits (default True).
    servo_rate_hz : float, optional, keyword-only
        Servo rate of ``method="servo"`` (default ``config.simulation.servo_rate_hz``, else
        :func:`mocap.robot.servo.default_servo_rate`).
    reference : {"samples", "smoothed"}, keyword-only
        "samples" uses the table's q, q', q'' as they are; "smoothed" refits them with
        :func:`smoothed_reference` (local cubic, ``reference_window_s``) so that the load and
        the PID's rate term see consistent, noise-free derivatives (equations.md §h.4).
    reference_window_s : float, keyword-only
        Window of the smoothed reference (s).
    joint_covariance : dict, optional, keyword-only
        The joints' uncertainty, one row per row of ``joints`` (docs/uncertainty.md,
        "Dynamics"): ``cov`` (T, 3n, 3n), the covariance of ``(q, q', q'')``; optional
        ``systematic_q_sd`` (T, n), the part of q's SD constant in time (calibration);
        ``noise = (kernels, white_cov)``, the composite kernels through which white errors of
        covariance ``white_cov`` (T, n, n) became those of q, q', q'', and ``trocar =
        (gradients (3, T, 3), cov (3, 3))`` (:func:`mocap.robot.load_uncertainty.peak_rms_sd`;
        both needed for the RMS
        SDs). When omitted, the SD columns of ``joints`` (``<joint>_sd_<unit>``, ``_s``,
        ``_s2``) are used when every joint has them, as independent errors. With either,
        ``torques`` gets ``_sd`` columns, ``motors`` current and voltage SDs and ``summary``
        the peak / RMS SDs (robots without a support and ``reference = "samples"`` only).

    Returns
    -------
    torques : pandas.DataFrame
        ``frame, time_s``, then per joint ``tau_<joint>_nm`` / ``f_<joint>_n``, then the
        ``_gravity`` variants (torques.csv).
    motors : pandas.DataFrame
        ``frame, time_s``, then per actuated joint ``<joint>_voltage_v, <joint>_current_a,
        <joint>_torque_nm, <joint>_speed_rad_s, <joint>_error_<unit>, <joint>_saturated``
        (motors.csv).
    summary : dict
        JSON-serialisable: robot, mode, method, duration, gravity, ``torques`` (peak / RMS per
        joint), ``drives`` (per actuated joint: peak/RMS voltage, current, torque, speed,
        tracking error, saturated and anti-windup fractions, ``exceeded`` ratings),
        ``saturated`` (joint names), ``exceeded`` (one-line messages), ``ok``, ``solver``.

    Raises
    ------
    MocapValueError
        Missing columns, gaps, a trajectory outside the joint limits (naming joint, frame,
        time and limit), or a solver failure.

    Warns
    -----
    MocapWarning
        When a drive saturates or exceeds a rating (the messages of ``summary["exceeded"]``).
    """
    import pandas as pd

    sim = config.simulation
    mode = sim.mode if mode is None else mode
    method = sim.method if method is None else method
    rtol = sim.rtol if rtol is None else rtol
    max_step_s = sim.max_step_s if max_step_s is None else max_step_s
    servo_rate_hz = sim.servo_rate_hz if servo_rate_hz is None else servo_rate_hz
    if mode not in MODES:
        raise OptionError(f"mode must be one of {MODES}, got {mode!r}")
    if method not in METHODS:
        raise OptionError(f"method must be one of {METHODS}, got {method!r}")
    check_servo_mode(mode, method)
    if gravity_m_s2 is not None:
        config = config.with_gravity(gravity_m_s2)
    if reference not in REFERENCES:
        raise OptionError(f"reference must be one of {REFERENCES}, got {reference!r}")
    s = joint_samples(joints, config)
    if reference == "smoothed":
        s = replace(s, **dict(zip(("q", "v", "a"), smoothed_reference(s.time_s, s.q, window_s=reference_window_s))))
    if check_limits:
        check_joint_limits(config, s.q, time_s=s.time_s, frame=s.frame)
    robot = build_robot(config)
    tau, tau_g, support = joint_loads(robot, s)
    status = _frame_status(joints)
    unc = None
    if support is None and reference == "samples":
        unc = _joint_uncertainty_input(joints, config, joint_covariance)
    cols = {"frame": s.frame, "time_s": s.time_s}
    for c, j in enumerate(config.joints):
        cols[j.torque_column] = tau[:, c]
    for c, j in enumerate(config.joints):
        cols[j.gravity_column] = tau_g[:, c]
    if support is not None:
        for names, f in zip((SUPPORT_COLUMNS, SUPPORT_GRAVITY_COLUMNS), support):
            cols.update({name: f[:, i] for i, name in enumerate(names)})
    if unc is not None:
        from mocap.core.vocabulary import sd_column
        from mocap.robot.load_uncertainty import load_standard_deviations

        unc["sd"], unc["sd_gravity"], unc["G"], unc["G_gravity"] = load_standard_deviations(
            robot, s.q, s.v, s.a, unc["cov"])
        for c, j in enumerate(config.joints):
            cols[sd_column(j.torque_column)] = unc["sd"][:, c]
        for c, j in enumerate(config.joints):
            cols[sd_column(j.gravity_column)] = unc["sd_gravity"][:, c]
    if status is not None:
        cols["status"] = status
    torques = pd.DataFrame(cols)
    summary = {
        "robot": config.name,
        "base_frame": config.base_frame,
        "gravity_m_s2": config.gravity_m_s2.tolist(),
        "n_frames": int(s.time_s.size),
        "duration_s": float(s.time_s[-1] - s.time_s[0]),
        "torques": torque_summary(config, tau, tau_g, s.time_s),
        "mode": mode,
        "method": method,
        "reference": reference,
        "drives": {},
        "saturated": [],
        "exceeded": [],
        "ok": True,
    }
    motors = pd.DataFrame({"frame": s.frame, "time_s": s.time_s})
    act = config.actuated
    if simulate and act:
        res = simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a, tau=tau, mode=mode, method=method, rtol=rtol,
                                    atol_scale=sim.atol_scale, max_step_s=max_step_s,
                                    support_distance_m=s.support_distance_m, servo_rate_hz=servo_rate_hz)
        mcols = {"frame": s.frame, "time_s": s.time_s}
        for c, j in enumerate(act):
            mcols[f"{j.name}_voltage_v"] = res.voltage_v[:, c]
            mcols[f"{j.name}_current_a"] = res.current_a[:, c]
            mcols[f"{j.name}_torque_nm"] = res.motor_torque_nm[:, c]
            mcols[f"{j.name}_speed_rad_s"] = res.motor_speed_rad_s[:, c]
            mcols[f"{j.name}_error"] = res.error[:, c]   # docs/formats.md's name, kept for existing scripts
            mcols[f"{j.name}_error_{j.unit}"] = res.error[:, c]
            mcols[f"{j.name}_saturated"] = res.saturated[:, c].astype(np.int8)
        if unc is not None:
            unc.update(_drive_sds(config, s, tau, unc, res))
            for c, j in enumerate(act):
                mcols[f"{j.name}_voltage_sd_v"] = unc["voltage_sd"][:, c]
                mcols[f"{j.name}_current_sd_a"] = unc["current_sd"][:, c]
                mcols[f"{j.name}_torque_sd_nm"] = unc["current_sd"][:, c] * j.drive.motor.torque_constant_nm_a
        if status is not None:
            mcols["status"] = status
        motors = pd.DataFrame(mcols)
        sizing = sizing_summary(res, [j.drive for j in act], [j.name for j in act], units=[j.unit for j in act])
        if unc is not None:
            _sizing_sds(sizing, config, res, unc)
        summary.update(sizing)
        summary["solver"] = {"nfev": res.nfev, "njev": res.njev, "nlu": res.nlu,
                             "wall_time_s": res.wall_time_s, "servo_rate_hz": res.servo_rate_hz}
        if sizing["exceeded"]:
            warnings.warn("drive sizing: " + "; ".join(sizing["exceeded"]), MocapWarning, stacklevel=2)
    if unc is not None:
        _torque_summary_sds(summary["torques"], config, tau, tau_g, unc)
    return torques, motors, summary


def _joint_uncertainty_input(joints, config: RobotConfig, joint_covariance):
    """The joints' covariance for the loads' SDs: as given, else diagonal from the table's
    SD columns when every joint has them; None without either."""
    from mocap.core.vocabulary import sd_column
    from mocap.robot.load_uncertainty import diagonal_covariance

    n = len(config.joints)
    if joint_covariance is not None:
        cov = np.asarray(joint_covariance["cov"], dtype=float)
        T = len(joints["time_s"])
        if cov.shape != (T, 3 * n, 3 * n):
            raise MocapValueError(f"joint_covariance['cov'] must have shape ({T}, {3 * n}, {3 * n}), got {cov.shape}")
        from mocap.robot.load_uncertainty import finite_figure_inputs

        # NaNs replaced by zeros once here, not again in each of the trial's dozen RMS SDs
        noise, systematic, trocar = finite_figure_inputs(joint_covariance.get("noise"),
                                                         joint_covariance.get("systematic_q_sd"),
                                                         joint_covariance.get("trocar"))
        return {"cov": cov, "systematic_q_sd": systematic, "noise": noise, "trocar": trocar, "source": "covariance"}
    cols = set(joints.columns) if hasattr(joints, "columns") else set(joints.keys())
    names = [[sd_column(getattr(j, kind)) for j in config.joints]
             for kind in ("position_column", "velocity_column", "acceleration_column")]
    if not all(c in cols for block in names for c in block):
        return None
    sds = [np.column_stack([np.asarray(joints[c], dtype=float) for c in block]) for block in names]
    return {"cov": diagonal_covariance(*sds), "systematic_q_sd": None, "noise": None, "trocar": None,
            "source": "sd columns"}


def _drive_sds(config: RobotConfig, s: JointSamples, tau, unc, res) -> dict:
    """Current and voltage SDs per actuated joint (T, n_act): the quasi-static drive
    (:func:`mocap.robot.load_uncertainty.drive_gradients`), NaN where the voltage is clamped."""
    from mocap.robot.load_uncertainty import drive_gradients, quadratic_variance

    act = [c for c, j in enumerate(config.joints) if j.actuated]
    gi, gu = drive_gradients(unc["G"], s.v, tau, [config.joints[c].drive for c in act], act)
    out = {"current_gradient": gi, "voltage_gradient": gu}
    for key, g in (("current_sd", gi), ("voltage_sd", gu)):
        with np.errstate(invalid="ignore"):
            var = quadratic_variance(g, unc["cov"])
            sd = np.sqrt(np.where(var >= 0, var, np.nan))
        out[key] = np.where(res.saturated, np.nan, sd)
    return out


def _figure_sds(values, sd, gradients, unc, *, rms=True):
    from mocap.robot.load_uncertainty import peak_rms_sd

    return peak_rms_sd(values, sd, gradients=gradients, noise=unc.get("noise"), systematic=unc.get("systematic_q_sd"),
                       trocar=unc.get("trocar"), rms=rms)


def _torque_summary_sds(torques: dict, config: RobotConfig, tau, tau_g, unc) -> None:
    """``peak_sd_<u>``, ``rms_sd_<u>`` and the gravity-only ones into ``summary["torques"]``."""
    for c, j in enumerate(config.joints):
        u = j.force_unit
        p, r = _figure_sds(tau[:, c], unc["sd"][:, c], unc["G"][:, c], unc)
        pg, rg = _figure_sds(tau_g[:, c], unc["sd_gravity"][:, c], unc["G_gravity"][:, c], unc)
        torques[j.name].update({f"peak_sd_{u}": p, f"rms_sd_{u}": r, f"peak_gravity_sd_{u}": pg,
                                f"rms_gravity_sd_{u}": rg})


def _sizing_sds(sizing: dict, config: RobotConfig, res, unc) -> None:
    """SDs of the drives' peak / RMS figures, and the ratings check with them
    (``sizing["ratings_check"]``: "phi1: peak motor torque 2.2 ± 0.1 N·m against 2.5 N·m rated")."""
    act = config.actuated
    lines = []
    for c, j in enumerate(act):
        rec = sizing["drives"][j.name]
        k = j.drive.motor.torque_constant_nm_a
        i = res.current_a[:, c]
        gi, gu = unc["current_gradient"][:, c], unc["voltage_gradient"][:, c]
        pi, ri = _figure_sds(i, unc["current_sd"][:, c], gi, unc)
        pu, _ = _figure_sds(res.voltage_v[:, c], unc["voltage_sd"][:, c], gu, unc, rms=False)
        # the motor torque is k times the current (DriveResult): same peak sample, RMS scaled by |k|
        pt, rt = (None if x is None else abs(k) * x for x in (pi, ri))
        n = len(config.joints)
        jj = config.joints.index(j)
        gw = np.zeros_like(gi)
        gw[:, n + jj] = j.drive.gear_ratio
        sd_w = np.abs(j.drive.gear_ratio) * np.sqrt(unc["cov"][:, n + jj, n + jj])
        pw, _ = _figure_sds(res.motor_speed_rad_s[:, c], sd_w, gw, unc, rms=False)
        sds = {"peak_voltage_sd_v": pu, "peak_current_sd_a": pi, "rms_current_sd_a": ri,
               "peak_torque_sd_nm": pt, "rms_torque_sd_nm": rt, "peak_speed_sd_rad_s": pw,
               "peak_power_sd_w": _peak_power_sd(res.voltage_v[:, c], i, gu, gi, unc, c)}
        rec.update(sds)
        r = j.drive.ratings
        checks = [("peak motor torque", rec["peak_torque_nm"], pt, r.peak_torque_nm, "N·m"),
                  ("RMS motor torque", rec["rms_torque_nm"], rt, r.continuous_torque_nm, "N·m"),
                  ("peak motor speed", rec["peak_speed_rad_s"], pw, r.max_speed_rad_s, "rad/s")]
        if r.peak_current_a is not None:
            checks.append(("peak current", rec["peak_current_a"], pi, r.peak_current_a, "A"))
        if r.continuous_current_a is not None:
            checks.append(("RMS current", rec["rms_current_a"], ri, r.continuous_current_a, "A"))
        for what, value, sd, limit, unit in checks:
            pm = f" ± {sd:.2g}" if sd is not None else " (SD unknown)"
            lines.append(f"{j.name}: {what} {value:.3g}{pm} {unit} against {limit:.3g} {unit} rated")
    sizing["ratings_check"] = lines


def _peak_power_sd(U, i, gu, gi, unc, c):
    """SD of ``max_t |U_t i_t|``: the power's SD at the peak's sample (as for the other peaks),
    its gradient ``U ∂i + i ∂U``; None where the drive is clamped there."""
    k = int(np.argmax(np.abs(U * i)))
    if not np.isfinite(unc["voltage_sd"][k, c]):
        return None
    g = U[k] * gi[k] + i[k] * gu[k]
    var = float(g @ unc["cov"][k] @ g)
    return float(np.sqrt(var)) if var >= 0 else None


def _perpendicular_basis(u) -> np.ndarray:
    """Orthonormal pairs ``[w1 w2]`` perpendicular to unit vectors u, shape (T, 3, 2).

    ``w1 = unit(u x e)`` with e the base axis least aligned with u (never parallel), ``w2 = u x w1``.
    """
    u = np.asarray(u, dtype=float)
    e = np.zeros_like(u)
    e[np.arange(u.shape[0]), np.argmin(np.abs(u), axis=1)] = 1.0
    w1 = np.cross(u, e)
    w1 /= np.linalg.norm(w1, axis=1, keepdims=True)
    w2 = np.cross(u, w1)
    return np.stack([w1, w2], axis=2)
