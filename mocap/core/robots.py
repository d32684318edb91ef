"""Robot configuration types: drives (gear, motor, PID, ratings), links, joints, simulation settings.

They are what :mod:`mocap.io.robot` builds from a robot's TOML + URDF and what
:mod:`mocap.robot.dynamics` and :mod:`mocap.robot.drives` compute with; plain frozen
dataclasses that check their values (SI units) on construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .errors import MocapValueError
from .types import short_repr

#: Methods accepted by :func:`mocap.robot.drives.simulate_drives`: the discrete servo
#: (default) and the continuous references (scipy ``solve_ivp`` names).
METHODS = ("servo", "RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")
CONTINUOUS_METHODS = METHODS[1:]


STIFF_METHODS = ("Radau", "BDF", "LSODA")


@dataclass(frozen=True)
class MotorParams:
    """Brushed DC motor constants (SI, at the motor shaft).

    Attributes
    ----------
    torque_constant_nm_a : float
        k, torque constant (N·m/A) = back-EMF constant (V·s/rad); > 0.
    resistance_ohm : float
        Armature resistance R (Ω); > 0.
    inductance_h : float
        Armature inductance L_a (H); > 0.
    rotor_inertia_kgm2 : float
        Rotor (plus gear input) inertia J_m (kg·m²); > 0.
    viscous_friction_nms_rad : float
        Viscous friction b (N·m·s/rad); >= 0.
    """

    torque_constant_nm_a: float = 0.06
    resistance_ohm: float = 0.8
    inductance_h: float = 1.2e-3
    rotor_inertia_kgm2: float = 4e-5
    viscous_friction_nms_rad: float = 1e-5

    def __post_init__(self):
        for name in ("torque_constant_nm_a", "resistance_ohm", "inductance_h", "rotor_inertia_kgm2"):
            _require(getattr(self, name), name, positive=True)
        _require(self.viscous_friction_nms_rad, "viscous_friction_nms_rad", positive=False)

    @property
    def electrical_time_constant_s(self) -> float:
        """``L_a / R`` (s)."""
        return self.inductance_h / self.resistance_ohm

    @property
    def mechanical_time_constant_s(self) -> float:
        """``R J_m / k²`` (s), the no-load speed time constant when ``L_a → 0`` and b = 0."""
        return self.resistance_ohm * self.rotor_inertia_kgm2 / self.torque_constant_nm_a**2


@dataclass(frozen=True)
class PidGains:
    """PID position gains on the **motor angle** (eq 10).

    Attributes
    ----------
    kp_v_rad : float
        Proportional gain k_p (V per motor rad); > 0.
    ti_s : float
        Integral time T_i (s); > 0 (``math.inf`` disables the integral action).
    td_s : float
        Derivative time T_d (s); >= 0.
    derivative_filter_s : float
        Time constant T_f of the derivative filter ``T_d s / (1 + T_f s)`` (s); 0 takes the
        ideal derivative from the known rates, ``e' = θ_ref' - ω`` (§h.2). The textbook
        choice is ``T_f = T_d / N_f`` with N_f = 5-20.
    """

    kp_v_rad: float = 8.0
    ti_s: float = 0.08
    td_s: float = 0.004
    derivative_filter_s: float = 0.0

    def __post_init__(self):
        _require(self.kp_v_rad, "kp_v_rad", positive=True)
        _require(self.ti_s, "ti_s", positive=True, allow_inf=True)
        _require(self.td_s, "td_s", positive=False)
        _require(self.derivative_filter_s, "derivative_filter_s", positive=False)


@dataclass(frozen=True)
class Ratings:
    """Motor ratings the sizing summary checks (motor side, SI).

    Attributes
    ----------
    voltage_v : float
        Supply voltage; the PID output is clamped to ±voltage_v.
    continuous_torque_nm, peak_torque_nm : float
        Continuous (compared with the RMS motor torque over the run) and peak torque (N·m).
    max_speed_rad_s : float
        Maximum motor speed (rad/s; 3000 rpm = 314.16 rad/s).
    continuous_current_a, peak_current_a : float or None
        Optional current ratings (A), compared with the RMS and peak current.
    """

    voltage_v: float = 24.0
    continuous_torque_nm: float = 0.4
    peak_torque_nm: float = 1.2
    max_speed_rad_s: float = 314.159
    continuous_current_a: float | None = None
    peak_current_a: float | None = None

    def __post_init__(self):
        for name in ("voltage_v", "continuous_torque_nm", "peak_torque_nm", "max_speed_rad_s"):
            _require(getattr(self, name), name, positive=True, allow_inf=True)
        for name in ("continuous_current_a", "peak_current_a"):
            if getattr(self, name) is not None:
                _require(getattr(self, name), name, positive=True, allow_inf=True)


@dataclass(frozen=True)
class Drive:
    """Gear + motor + PID + ratings of one actuated joint.

    Attributes
    ----------
    gear_ratio : float
        N: motor rad per joint rad (revolute) or per joint metre (prismatic; a lead screw of
        lead p metres per motor turn has ``N = 2π/p``); > 0.
    efficiency : float
        Gear efficiency η in (0, 1].
    motor, pid, ratings
        See :class:`MotorParams`, :class:`PidGains`, :class:`Ratings`.
    """

    gear_ratio: float = 100.0
    efficiency: float = 1.0
    motor: MotorParams = field(default_factory=MotorParams)
    pid: PidGains = field(default_factory=PidGains)
    ratings: Ratings = field(default_factory=Ratings)

    def __post_init__(self):
        _require(self.gear_ratio, "gear_ratio", positive=True)
        if not (0.0 < float(self.efficiency) <= 1.0):
            raise MocapValueError(f"efficiency must be in (0, 1], got {self.efficiency!r}")


def _require(value, name, *, positive: bool, allow_inf: bool = False):
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise MocapValueError(f"{name} must be a number, got {value!r}") from None
    if math.isnan(x) or (math.isinf(x) and not allow_inf):
        raise MocapValueError(f"{name} must be finite, got {value!r}")
    if positive and not x > 0:
        raise MocapValueError(f"{name} must be > 0, got {value!r}")
    if not positive and x < 0:
        raise MocapValueError(f"{name} must be >= 0, got {value!r}")


KINDS = ("revolute", "prismatic")


MODES = ("decoupled", "coupled")


@dataclass(frozen=True, eq=False)
class LinkParams:
    """Inertial parameters of one URDF link.

    Attributes
    ----------
    name : str
        Link name in the URDF.
    mass_kg : float
        >= 0.
    com_m : ndarray, shape (3,)
        Centre of mass in the link frame (m).
    inertia_kgm2 : ndarray, shape (3, 3)
        Rotational inertia about the COM in link axes (kg·m²), symmetric positive
        semi-definite and satisfying the triangle inequalities.
    """

    name: str
    mass_kg: float
    com_m: np.ndarray
    inertia_kgm2: np.ndarray

    def __post_init__(self):
        m = float(self.mass_kg)
        if not np.isfinite(m) or m < 0:
            raise MocapValueError(f"link {self.name}: mass_kg must be a finite number >= 0, got {self.mass_kg!r}")
        c = np.asarray(self.com_m, dtype=float).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise MocapValueError(f"link {self.name}: com_m must be 3 finite numbers (m), got {self.com_m!r}")
        inertia = inertia_matrix(self.inertia_kgm2, what=f"link {self.name}: inertia_kgm2")
        object.__setattr__(self, "mass_kg", m)
        object.__setattr__(self, "com_m", c)
        object.__setattr__(self, "inertia_kgm2", inertia)


def inertia_matrix(value, *, what: str = "inertia_kgm2") -> np.ndarray:
    """A 3×3 inertia from ``[ixx, iyy, izz]``, ``[ixx, iyy, izz, ixy, ixz, iyz]`` (URDF order) or 3×3.

    Raises :class:`MocapValueError` unless it is finite, symmetric, positive semi-definite
    and its principal moments satisfy the triangle inequality ``I1 + I2 >= I3``.
    """
    a = np.asarray(value, dtype=float)
    if a.shape == (3,):
        inertia = np.diag(a)
    elif a.shape == (6,):
        ixx, iyy, izz, ixy, ixz, iyz = a
        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    elif a.shape == (3, 3):
        inertia = a.copy()
    else:
        raise MocapValueError(
            f"{what} must be [ixx, iyy, izz], [ixx, iyy, izz, ixy, ixz, iyz] or a 3x3 matrix (kg·m²), got shape {a.shape}"
        )
    if not np.all(np.isfinite(inertia)):
        raise MocapValueError(f"{what} contains NaN or inf")
    scale = max(float(np.max(np.abs(inertia))), 1e-300)
    if not np.allclose(inertia, inertia.T, atol=1e-12 * scale):
        raise MocapValueError(f"{what} must be symmetric")
    ev = np.linalg.eigvalsh(inertia)
    tol = 1e-9 * scale
    if ev[0] < -tol:
        raise MocapValueError(f"{what} is not positive semi-definite (principal moments {ev.tolist()} kg·m²)")
    if ev[0] + ev[1] < ev[2] - tol:
        raise MocapValueError(
            f"{what} violates the triangle inequality I1 + I2 >= I3 (principal moments {ev.tolist()} kg·m²): "
            "no rigid body has these moments"
        )
    return inertia


@dataclass(frozen=True, eq=False)
class JointParams:
    """One joint of the robot.

    Attributes
    ----------
    name : str
        Joint name in the URDF (and the joints.csv column stem).
    kind : {"revolute", "prismatic"}
    limits : tuple of float
        ``(lower, upper)`` position limits (rad or m).
    actuated : bool
        Whether a drive moves it (False for the SAR's passive U-joint).
    drive : Drive or None
        Gear, motor, PID and ratings when actuated.
    """

    name: str
    kind: str
    limits: tuple
    actuated: bool = True
    drive: Drive | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise MocapValueError(f"joint {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        lo, hi = (float(x) for x in self.limits)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise MocapValueError(f"joint {self.name}: limits must be finite with lower < upper, got {self.limits!r}")
        object.__setattr__(self, "limits", (lo, hi))
        if self.actuated and self.drive is None:
            raise MocapValueError(f"joint {self.name} is actuated but has no drive (gear, motor, PID, ratings)")

    @property
    def unit(self) -> str:
        """``"rad"`` or ``"m"``."""
        return "rad" if self.kind == "revolute" else "m"

    @property
    def position_column(self) -> str:
        return f"{self.name}_{self.unit}"

    @property
    def velocity_column(self) -> str:
        return f"{self.name}_{self.unit}_s"

    @property
    def acceleration_column(self) -> str:
        return f"{self.name}_{self.unit}_s2"

    @property
    def torque_column(self) -> str:
        return f"tau_{self.name}_nm" if self.kind == "revolute" else f"f_{self.name}_n"

    @property
    def gravity_column(self) -> str:
        return f"tau_{self.name}_gravity_nm" if self.kind == "revolute" else f"f_{self.name}_gravity_n"

    @property
    def force_unit(self) -> str:
        """``"nm"`` (torque) or ``"n"`` (force), as in the column names."""
        return "nm" if self.kind == "revolute" else "n"


@dataclass(frozen=True, eq=False)
class SupportParams:
    """A frictionless support that holds a passive link (the SAR's support B, equations.md §0, §c-§d).

    The support touches the shaft of ``link`` at the distance ``d`` (per frame, from the joints
    table's ``distance_column``) from the link frame's origin along ``axis_link``; its reaction
    has no component along the shaft (frictionless) and no moment. Its two components are
    the ones that make the generalized forces of the passive joints zero (those joints carry
    no moment), so there must be exactly two passive joints.

    Attributes
    ----------
    link : str
        The URDF link the support touches (the SAR's ``manipulator``; its origin is A).
    axis_link : ndarray, shape (3,)
        Unit shaft direction in the link frame.
    distance_column : str
        Joints-table column with ``|AB|`` (m) per frame (``ab_m`` in sar_joints.csv).
    """

    link: str
    axis_link: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    distance_column: str = "ab_m"

    def __post_init__(self):
        axis = np.asarray(self.axis_link, dtype=float).reshape(-1)
        norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
        if not np.isfinite(norm) or norm < 1e-12:
            raise MocapValueError(f"support axis_link must be 3 finite numbers, not all zero, got {self.axis_link!r}")
        object.__setattr__(self, "axis_link", axis / norm)


@dataclass(frozen=True)
class SimulationSettings:
    """Defaults of the drive simulation (overridable per call).

    Attributes
    ----------
    mode : {"decoupled", "coupled"}
    method : str
        ``"servo"`` (default: discrete PID at ``servo_rate_hz``, :mod:`mocap.robot.servo`) or a
        scipy ``solve_ivp`` method for the continuous reference: ``"RK45"``, ``"Radau"``,
        ``"BDF"``, ``"LSODA"``.
    rtol : float
    atol_scale : float
        Multiplies :func:`mocap.robot.drives.simulate_drives`' default absolute tolerances.
    max_step_s : float or None
        Largest solver step; None = the sample period.
    servo_rate_hz : float or None
        Servo rate of ``method="servo"``; None = :func:`mocap.robot.servo.default_servo_rate`.
    """

    mode: str = "decoupled"
    method: str = "servo"
    rtol: float = 1e-6
    atol_scale: float = 1.0
    max_step_s: float | None = None
    servo_rate_hz: float | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise MocapValueError(f"simulation mode must be one of {MODES}, got {self.mode!r}")
        if self.method not in METHODS:
            raise MocapValueError(f"simulation method must be one of {METHODS}, got {self.method!r}")
        if not (0 < float(self.rtol) < 1):
            raise MocapValueError(f"rtol must be in (0, 1), got {self.rtol!r}")
        if not float(self.atol_scale) > 0:
            raise MocapValueError(f"atol_scale must be > 0, got {self.atol_scale!r}")
        if self.max_step_s is not None and not float(self.max_step_s) > 0:
            raise MocapValueError(f"max_step_s must be > 0, got {self.max_step_s!r}")
        if self.servo_rate_hz is not None and not (0 < float(self.servo_rate_hz) < float("inf")):
            raise MocapValueError(f"servo_rate_hz must be a finite number > 0, got {self.servo_rate_hz!r}")


@dataclass(frozen=True, eq=False, repr=False)
class RobotConfig:
    """A robot: URDF text plus the configuration values that override it.

    Attributes
    ----------
    name : str
    urdf_xml : str
        The URDF document (kinematic structure).
    links : tuple of LinkParams
        Every moving link of the URDF.
    joints : tuple of JointParams
        Every non-fixed joint of the URDF, in the URDF's tree order.
    gravity_m_s2 : ndarray, shape (3,)
        Gravity in the base frame (m/s²).
    base_frame : str
        Name of the base frame ("rcm" for {C}, "frame0" for the SAR).
    simulation : SimulationSettings
    support : SupportParams or None
        A frictionless support on a passive link (the SAR); None for a robot whose every
        passive joint is free.
    source : path or None
        The TOML file it came from (for messages).
    urdf_path : path or None
    """

    __repr__ = short_repr          # class, names, shapes: not the URDF's text

    name: str
    urdf_xml: str
    links: tuple
    joints: tuple
    gravity_m_s2: np.ndarray
    base_frame: str = "base"
    simulation: SimulationSettings = field(default_factory=SimulationSettings)
    source: object = None
    urdf_path: object = None
    support: SupportParams | None = None

    def __post_init__(self):
        g = np.asarray(self.gravity_m_s2, dtype=float).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise MocapValueError(f"gravity must be 3 finite numbers (m/s²) in the base frame, got {self.gravity_m_s2!r}")
        object.__setattr__(self, "gravity_m_s2", g)
        object.__setattr__(self, "links", tuple(self.links))
        object.__setattr__(self, "joints", tuple(self.joints))
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise MocapValueError(f"duplicate joint names in {names}")
        if self.support is not None:
            n_passive = sum(not j.actuated for j in self.joints)
            if n_passive != 2:
                raise MocapValueError(
                    f"robot {self.name}: a frictionless support has two reaction components, so it needs exactly two "
                    f"passive joints; the configuration has {n_passive}"
                )

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def actuated(self) -> list[JointParams]:
        return [j for j in self.joints if j.actuated]

    def joint(self, name: str) -> JointParams:
        for j in self.joints:
            if j.name == name:
                return j
        raise MocapValueError(f"robot {self.name} has no joint {name!r}; joints: {', '.join(self.joint_names)}")

    def with_gravity(self, gravity_m_s2) -> "RobotConfig":
        """A copy with another gravity vector in the base frame (e.g. ``R_lab_rcm.T @ (0, 0, -9.81)``)."""
        return replace(self, gravity_m_s2=np.asarray(gravity_m_s2, dtype=float))




@dataclass(frozen=True)
class DriveCandidate:
    """One drive of a motor catalogue (MOTORS.toml, docs/study.md): a gear and a motor
    with their ratings, offered for one joint.

    Attributes
    ----------
    name : str
        As the catalogue names it.
    mass_kg : float
        Mass of motor and gear (kg), > 0: the study names the lightest that passes.
    drive : Drive
        Gear ratio and efficiency, motor constants and ratings (motor side); its PID is unused.
    """

    name: str
    mass_kg: float
    drive: Drive

    def __post_init__(self):
        _require(self.mass_kg, "mass_kg", positive=True)
