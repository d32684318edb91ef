"""Robot dynamics along a trial's joint trajectories (equations.md §h.3): models, inverse dynamics, drives.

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
* Joint columns follow formats.md's joints.csv: ``<joint>_<unit>``, ``<joint>_<unit>_s``,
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
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning
from mocap.core.hints import closest
from mocap.core.robots import (  # noqa: F401  (re-exported)
    KINDS,
    MODES,
    JointParams,
    LinkParams,
    RobotConfig,
    SimulationSettings,
    inertia_matrix,
)

from mocap.robot.drives import (
    METHODS,
    DriveResult,
    JointReference,
    simulate_drives,
    sizing_summary,
)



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

    Raises
    ------
    MocapValueError
        The URDF does not parse, a joint is not a 1-DOF revolute/prismatic joint, the joint
        names differ from the configuration's, or a moving link has no inertial parameters.
    """
    import pinocchio as pin

    if not isinstance(config, RobotConfig):
        raise MocapValueError(f"config must be a mocap.dynamics.RobotConfig, got {type(config).__name__}")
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
    """

    frame: np.ndarray
    time_s: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray


def joint_samples(joints, config: RobotConfig) -> JointSamples:
    """Pick the configuration's joint columns out of a joints table.

    Parameters
    ----------
    joints : pandas.DataFrame or mapping of str -> array_like
        Columns ``time_s``, optional ``frame``, and for every joint ``<joint>_<unit>``,
        ``<joint>_<unit>_s`` and ``<joint>_<unit>_s2`` (formats.md joints.csv; other columns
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
            near = closest(name, cols)
            hint = f" (found '{near}': misspelt?)" if near else ""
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
    return JointSamples(frame=frame, time_s=t, q=arrays[0], v=arrays[1], a=arrays[2])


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
                          method: str = "RK45", rtol: float = 1e-6, atol_scale: float = 1.0,
                          max_step_s: float | None = None, anti_windup: bool = True) -> DriveResult:
    """Simulate the drives of the robot's actuated joints tracking a joint trajectory.

    Parameters
    ----------
    robot : RobotModel
    time_s : array_like, shape (T,)
    q, v, a : array_like, shape (T, n)
        Reference trajectory of **all** joints (``robot.config.joints`` order).
    tau : array_like, shape (T, n), optional, keyword-only
        Inverse dynamics along the reference (computed when omitted).
    mode : {"decoupled", "coupled"}, keyword-only
        Decoupled: each motor sees ``τ_rnea(q_ref, v_ref, a_ref)`` as its load (the paper's
        way). Coupled: the motors drive Pinocchio's forward dynamics of the robot, with the
        reflected rotor inertia ``η N² J_m`` as armature; passive joints follow their
        reference (their motion is imposed by the support) and the actuated accelerations
        solve ``(M_aa + armature) q_a'' = τ_a - h_a - M_ap a_p``.
    method, rtol, atol_scale, max_step_s, anti_windup : keyword-only
        See :func:`mocap.drives.simulate_drives`.

    Returns
    -------
    DriveResult
        One column per actuated joint, in configuration order.
    """
    import pinocchio as pin

    cfg = robot.config
    act = [c for c, j in enumerate(cfg.joints) if j.actuated]
    if not act:
        raise MocapValueError(f"robot {cfg.name} has no actuated joint to simulate")
    pas = [c for c, j in enumerate(cfg.joints) if not j.actuated]
    drives = [cfg.joints[c].drive for c in act]
    q, v, a = (np.asarray(x, dtype=float) for x in (q, v, a))
    if tau is None:
        tau = robot.inverse_dynamics(q, v, a)
    tau = np.asarray(tau, dtype=float)
    if mode not in MODES:
        raise MocapValueError(f"mode must be one of {MODES}, got {mode!r}")
    plant = None
    if mode == "coupled":
        model = robot.model.copy()
        data = model.createData()
        nv = model.nv
        if not pas:
            def plant(_t, qa, va, ta, arm):
                model.armature = arm
                return pin.aba(model, data, qa, va, ta)
        else:
            ref_p = JointReference(time_s, q[:, pas], v[:, pas], a[:, pas])
            act_i, pas_i = np.array(act), np.array(pas)
            qf, vf = np.zeros(nv), np.zeros(nv)
            model.armature = np.zeros(nv)
            aa, ap_ = np.ix_(act_i, act_i), np.ix_(act_i, pas_i)
            cache = {"key": None}

            def plant(tt, qa, va, ta, arm):
                key = (tt, qa.tobytes(), va.tobytes())
                if cache["key"] != key:  # the drive calls twice per evaluation with the same state
                    qp, vp, ap, _ = ref_p(tt)
                    qf[act_i], qf[pas_i] = qa, qp
                    vf[act_i], vf[pas_i] = va, vp
                    M = pin.crba(model, data, qf)
                    M = np.triu(M) + np.triu(M, 1).T
                    h = pin.nonLinearEffects(model, data, qf, vf)
                    cache.update(key=key, Maa=M[aa], bias=h[act_i] + M[ap_] @ ap)
                return np.linalg.solve(cache["Maa"] + np.diag(arm), ta - cache["bias"])
    return simulate_drives(
        time_s, q[:, act], v[:, act], a[:, act], drives, mode=mode, joint_load=tau[:, act], plant=plant,
        method=method, rtol=rtol, atol_scale=atol_scale, max_step_s=max_step_s, anti_windup=anti_windup,
    )


# --------------------------------------------------------------------------------------
# Entry point for the pipeline / CLI
# --------------------------------------------------------------------------------------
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
                 simulate: bool = True, check_limits: bool = True):
    """Inverse dynamics and drive simulation of a trial's joint trajectories.

    Parameters
    ----------
    joints : pandas.DataFrame or mapping of str -> array_like
        The trial's joints (formats.md joints.csv columns; see :func:`joint_samples`).
    config : RobotConfig
        From :func:`mocap.io.robot.load_robot_config` (e.g. ``load_robot_config("rcm")``).
    mode : {"decoupled", "coupled"}, optional, keyword-only
        Default ``config.simulation.mode``.
    method : {"RK45", "Radau", "LSODA", "BDF", ...}, optional, keyword-only
        Default ``config.simulation.method``.
    gravity_m_s2 : array_like, shape (3,), optional, keyword-only
        Gravity in the base frame, overriding the configuration (for the RCM: in {C}, i.e.
        ``R_lab_rcm.T @ g_lab`` with the trial's RCM frame).
    rtol, max_step_s : float, optional, keyword-only
        Solver settings, default from ``config.simulation``.
    simulate : bool, keyword-only
        False: inverse dynamics only (motors table empty).
    check_limits : bool, keyword-only
        Raise when the trajectory leaves the joint limits (default True).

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
    if mode not in MODES:
        raise MocapValueError(f"mode must be one of {MODES}, got {mode!r}")
    if method not in METHODS:
        raise MocapValueError(f"method must be one of {METHODS}, got {method!r}")
    if gravity_m_s2 is not None:
        config = config.with_gravity(gravity_m_s2)
    s = joint_samples(joints, config)
    if check_limits:
        check_joint_limits(config, s.q, time_s=s.time_s, frame=s.frame)
    robot = build_robot(config)
    tau = robot.inverse_dynamics(s.q, s.v, s.a)
    tau_g = robot.gravity_torques(s.q)
    cols = {"frame": s.frame, "time_s": s.time_s}
    for c, j in enumerate(config.joints):
        cols[j.torque_column] = tau[:, c]
    for c, j in enumerate(config.joints):
        cols[j.gravity_column] = tau_g[:, c]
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
        "drives": {},
        "saturated": [],
        "exceeded": [],
        "ok": True,
    }
    motors = pd.DataFrame({"frame": s.frame, "time_s": s.time_s})
    act = config.actuated
    if simulate and act:
        res = simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a, tau=tau, mode=mode, method=method, rtol=rtol,
                                    atol_scale=sim.atol_scale, max_step_s=max_step_s)
        mcols = {"frame": s.frame, "time_s": s.time_s}
        for c, j in enumerate(act):
            mcols[f"{j.name}_voltage_v"] = res.voltage_v[:, c]
            mcols[f"{j.name}_current_a"] = res.current_a[:, c]
            mcols[f"{j.name}_torque_nm"] = res.motor_torque_nm[:, c]
            mcols[f"{j.name}_speed_rad_s"] = res.motor_speed_rad_s[:, c]
            mcols[f"{j.name}_error"] = res.error[:, c]   # formats.md's name, kept for existing scripts
            mcols[f"{j.name}_error_{j.unit}"] = res.error[:, c]
            mcols[f"{j.name}_saturated"] = res.saturated[:, c].astype(np.int8)
        motors = pd.DataFrame(mcols)
        sizing = sizing_summary(res, [j.drive for j in act], [j.name for j in act], units=[j.unit for j in act])
        summary.update(sizing)
        summary["solver"] = {"nfev": res.nfev, "njev": res.njev, "nlu": res.nlu,
                             "wall_time_s": res.wall_time_s}
        if sizing["exceeded"]:
            warnings.warn("drive sizing: " + "; ".join(sizing["exceeded"]), MocapWarning, stacklevel=2)
    return torques, motors, summary
