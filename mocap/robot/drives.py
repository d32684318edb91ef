"""DC-motor drives with PID position control (docs/equations.md §h).

One drive per actuated joint: a gear (ratio N, efficiency η), a brushed DC motor and a PID
position loop on the motor angle. Pure numerics: arrays in, dataclasses out.

Motor (§h.1, eqs 8-9), state ``[ω, i]`` at the motor shaft::

    J_m ω' = k i - b ω - τ_L            (τ_L: load torque at the motor shaft, N·m)
    L_a i' = U - R i - k ω              (k: torque = back-EMF constant, SI)

Gear (§h.3): ``θ_m = N q``; N is motor rad per joint rad (revolute) or per joint metre (lead
screw, ``N = 2π / lead``). The gear loses power in the direction it flows: the joint load
seen at the motor is ``τ_L = τ_joint / (N η)`` when the motor drives the joint and
``τ_joint η / N`` when the joint back-drives the motor. To keep the right-hand side
continuous the switch is blended, ``τ_L = τ_joint η^(-tanh(P/P0)) / N`` with P the power
flowing from motor to joint and ``P0 =`` :data:`EFFICIENCY_BLEND_W`.

PID (§h.2, eq 10) on the motor angle, ``e = θ_ref - θ_m = N (q_ref - q)``::

    U = clip(k_p (e + z / T_i + D), ±U_max),   z' = e  (frozen by anti-windup)
    D = T_d e'                                  ideal derivative, e' = θ_ref' - ω (known rates)
    D' = (T_d e' - D) / T_f                     filtered derivative, T_d s / (1 + T_f s) on e

Anti-windup is *clamping* (conditional integration, as Simulink's PID block): the integrator
is frozen while the output is saturated and the error has the sign of the demand, so that
integrating would drive it deeper into saturation.

Two couplings to the robot (§h.3):

* **decoupled** (the paper): ``τ_joint(t)`` is the inverse dynamics along the *reference*,
  fed to each motor as an external load; joints are independent (one state vector, vectorised
  over joints).
* **coupled**: the motors drive the rigid-body model, ``(M + η N² J_m) q'' + h = η N (k i - b ω)``
  (η → 1/η when back-driven, blended as above, the direction taken from the power through
  the gear ``(k i - b ω - J_m ω') ω``), i.e. the rotor inertia enters as Pinocchio armature;
  the caller supplies the forward dynamics (:func:`simulate_drives` ``plant=``). Decoupled
  takes the direction from the reference power ``τ_joint v_ref``, so with η < 1 the two
  differ briefly at each velocity reversal (the switch happens a few ms apart).

Reference between samples: ``q_ref(t)`` and ``q_ref'(t)`` from a **cubic Hermite** interpolant
of the sampled ``(q, q')`` (C¹, exact at samples, consistent derivative); ``a_ref`` and the
decoupled load ``τ_joint`` are interpolated **linearly**.

Simulation: by default (``method="servo"``) as a digital drive runs, a discrete PID at a
fixed servo rate with the motor discretised exactly between updates (:mod:`mocap.robot.servo`,
docs/dynamics.md). Continuous references (§h.4): :func:`scipy.integrate.solve_ivp`, ``RK45``
(Dormand-Prince 5(4), as MATLAB/Simulink ode45), ``Radau``/``BDF``/``LSODA`` for the mildly
stiff case (``L_a/R`` ≪ ``R J_m/k²``); ``max_step`` defaults to the sample period. Start: holding
current ``i0 = (τ_L(0) + b ω0 + J_m N a_ref(0))/k`` and preloaded integrator
``z0 = T_i (R i0 + k ω0)/k_p`` (zero initial error), so the run starts in equilibrium.
"""

from __future__ import annotations

import time as _time
import warnings
from dataclasses import dataclass

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning, OptionError
from mocap.core.robots import (  # noqa: F401  (re-exported)
    CONTINUOUS_METHODS,
    METHODS,
    STIFF_METHODS,
    Drive,
    MotorParams,
    PidGains,
    Ratings,
)

#: Power (W) over which the gear efficiency switches from "motor drives" (η) to
#: "joint back-drives" (1/η); a tanh blend keeps the ODE right-hand side continuous.
EFFICIENCY_BLEND_W = 1e-3



# --------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------










# --------------------------------------------------------------------------------------
# Open-loop motor: analytic figures and the shared right-hand side
# --------------------------------------------------------------------------------------
def motor_derivatives(motor: MotorParams, omega, current, voltage, load_torque):
    """Right-hand side of eqs 8-9: ``(ω', i')`` for state ``[ω, i]``, voltage U and load τ_L.

    All arguments broadcast (rad/s, A, V, N·m); the closed-loop simulation uses the same
    expressions (:class:`_DriveBank`).
    """
    k, R, L, J, b = _motor_arrays(motor)
    domega = (k * current - b * omega - load_torque) / J
    dcurrent = (voltage - R * current - k * omega) / L
    return domega, dcurrent


def _motor_arrays(motor):
    return (motor.torque_constant_nm_a, motor.resistance_ohm, motor.inductance_h,
            motor.rotor_inertia_kgm2, motor.viscous_friction_nms_rad)


def motor_state_matrix(motor: MotorParams) -> np.ndarray:
    """``A`` of ``d/dt [ω, i] = A [ω, i] + [0, 1/L_a] U + [-1/J, 0] τ_L`` (§h.1), shape (2, 2)."""
    k, R, L, J, b = _motor_arrays(motor)
    return np.array([[-b / J, k / J], [-k / L, -R / L]])


def motor_steady_state(motor: MotorParams, voltage_v, load_torque_nm):
    """Steady speed and current under constant voltage U and load τ_L (open loop).

    Setting eqs 8-9 to zero: ``i = (U - k ω)/R`` and ``k i = b ω + τ_L`` give::

        ω = (k U - R τ_L) / (k² + R b),     i = (b U + k τ_L) / (k² + R b)

    Returns
    -------
    omega_rad_s, current_a : ndarray or float
    """
    k, R, _, _, b = _motor_arrays(motor)
    U = np.asarray(voltage_v, dtype=float)
    tau = np.asarray(load_torque_nm, dtype=float)
    den = k * k + R * b
    return (k * U - R * tau) / den, (b * U + k * tau) / den


def motor_time_constants(motor: MotorParams) -> tuple[float, float]:
    """Time constants ``(fast, slow)`` (s) of the open-loop motor: ``-1/Re(λ)`` of :func:`motor_state_matrix`.

    For ``L_a/R ≪ R J_m/k²`` they approach the electrical ``L_a/R`` and the mechanical
    ``R J_m/k²`` (exactly: roots of ``s² + (b/J + R/L_a) s + (k² + R b)/(J L_a)``). When
    the roots are complex (large L_a) both equal ``-1/Re(λ)``.
    """
    lam = np.linalg.eigvals(motor_state_matrix(motor))
    tc = np.sort(-1.0 / lam.real)
    return float(tc[0]), float(tc[1])


@dataclass(frozen=True)
class MotorRun:
    """Open-loop motor simulation at the requested times.

    Attributes
    ----------
    time_s : ndarray, shape (T,)
    omega_rad_s, current_a : ndarray, shape (T,)
    nfev : int
    """

    time_s: np.ndarray
    omega_rad_s: np.ndarray
    current_a: np.ndarray
    nfev: int


def simulate_motor(motor: MotorParams, time_s, *, voltage_v, load_torque_nm=0.0, omega0_rad_s=0.0,
                   current0_a=0.0, method: str = "RK45", rtol: float = 1e-8, atol: float = 1e-10) -> MotorRun:
    """Integrate one open-loop motor (eqs 8-9) under voltage and load given as constants or callables of t.

    Parameters
    ----------
    motor : MotorParams
    time_s : array_like, shape (T,)
        Increasing output times (s); the run starts at ``time_s[0]``.
    voltage_v, load_torque_nm : float or callable ``f(t) -> float``, keyword-only
    omega0_rad_s, current0_a : float, keyword-only
        Initial state.
    method, rtol, atol : keyword-only
        Passed to :func:`scipy.integrate.solve_ivp`.
    """
    from scipy.integrate import solve_ivp

    t = _times(time_s)
    U = voltage_v if callable(voltage_v) else (lambda _t, c=float(voltage_v): c)
    TL = load_torque_nm if callable(load_torque_nm) else (lambda _t, c=float(load_torque_nm): c)

    def rhs(tt, x):
        dw, di = motor_derivatives(motor, x[0], x[1], U(tt), TL(tt))
        return [dw, di]

    sol = solve_ivp(rhs, (t[0], t[-1]), [float(omega0_rad_s), float(current0_a)], method=method,
                    t_eval=t, rtol=rtol, atol=atol)
    if not sol.success:
        raise MocapValueError(f"motor simulation failed: {sol.message}")
    return MotorRun(time_s=t, omega_rad_s=sol.y[0], current_a=sol.y[1], nfev=int(sol.nfev))


# --------------------------------------------------------------------------------------
# Reference interpolation
# --------------------------------------------------------------------------------------
class JointReference:
    """Reference ``q_ref(t), q_ref'(t), a_ref(t)`` (and optional extra channels) between samples.

    Position and velocity come from the cubic Hermite interpolant of ``(q, v)`` at the samples
    (so ``q_ref'`` is the exact derivative of ``q_ref`` and both are continuous); the
    acceleration and the ``extra`` channels (e.g. a joint load) are linear between samples.
    Times outside ``[t_0, t_{T-1}]`` are clamped to the end intervals (extrapolated).

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Strictly increasing sample times (s), T >= 2.
    q, v, a : array_like, shape (T, n)
        Joint positions, velocities, accelerations (joint units).
    extra : array_like, shape (T, m), optional
        Further channels interpolated linearly.

    Notes
    -----
    All channels are stored as cubic polynomials in the local coordinate
    ``s = (t - t_k)/h_k`` of each interval, packed as ``[q (n), v (n), a (n), extra (m)]``, so
    one evaluation is a single Horner step on a vector (:meth:`packed`).
    """

    def __init__(self, time_s, q, v, a, extra=None):
        t = _times(time_s)
        T = t.size
        q, v, a = (np.asarray(x, dtype=float).reshape(T, -1) for x in (q, v, a))
        ex = np.zeros((T, 0)) if extra is None else np.asarray(extra, dtype=float).reshape(T, -1)
        self.t = t
        self.n = q.shape[1]
        self.m = ex.shape[1]
        h = np.diff(t)[:, None]
        self.h = h[:, 0]
        dq = q[1:] - q[:-1]
        hv0, hv1 = h * v[:-1], h * v[1:]
        # q(s) = c0 + c1 s + c2 s² + c3 s³ (Hermite basis expanded); v = q'(t) = dq/ds / h.
        c0, c1 = q[:-1], hv0
        c2 = 3 * dq - 2 * hv0 - hv1
        c3 = -2 * dq + hv0 + hv1
        zero = np.zeros_like(c0)
        lin = np.concatenate([a, ex], axis=1)
        L0, dL = lin[:-1], lin[1:] - lin[:-1]
        zl = np.zeros_like(L0)
        C = np.stack([
            np.concatenate([c0, c1 / h, L0], axis=1),
            np.concatenate([c1, 2 * c2 / h, dL], axis=1),
            np.concatenate([c2, 3 * c3 / h, zl], axis=1),
            np.concatenate([c3, zero, zl], axis=1),
        ], axis=1)  # (T-1, 4, 3n + m)
        self._C = np.ascontiguousarray(C)
        self._t0 = float(t[0])
        span = float(t[-1] - t[0])
        self._hu = span / (T - 1)
        self._uniform = bool(np.all(np.abs(self.h - self._hu) <= 1e-9 * max(span, 1.0)))
        self._tlist = t.tolist()
        self._hlist = self.h.tolist()
        self._last = T - 2

    def _index(self, tt: float) -> int:
        if self._uniform:
            k = int((tt - self._t0) / self._hu)
        else:
            import bisect

            k = bisect.bisect_right(self._tlist, tt) - 1
        return 0 if k < 0 else (self._last if k > self._last else k)

    def packed(self, tt: float) -> np.ndarray:
        """``[q, v, a, extra]`` at time tt (s), shape (3n + m,)."""
        k = self._index(tt)
        s = (tt - self._tlist[k]) / self._hlist[k]
        return np.dot((1.0, s, s * s, s * s * s), self._C[k])

    def __call__(self, tt: float):
        """``(q, v, a, extra)`` at time tt (s): arrays of shape (n,), (n,), (n,), (m,)."""
        r = self.packed(tt)
        n = self.n
        return r[:n], r[n:2 * n], r[2 * n:3 * n], r[3 * n:]


# --------------------------------------------------------------------------------------
# Closed loop
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DriveResult:
    """Drive simulation sampled at the reference times (one column per actuated joint).

    Attributes
    ----------
    time_s : ndarray, shape (T,)
    voltage_v : ndarray, shape (T, n)
        Applied (clamped) voltage U.
    voltage_demand_v : ndarray, shape (T, n)
        PID output before the clamp.
    current_a : ndarray, shape (T, n)
    motor_torque_nm : ndarray, shape (T, n)
        Electromagnetic torque ``k i`` at the motor shaft.
    motor_speed_rad_s : ndarray, shape (T, n)
        ``ω = N q'``.
    position : ndarray, shape (T, n)
        Joint position ``q = θ_m / N`` (rad or m).
    error : ndarray, shape (T, n)
        Joint-side tracking error ``q_ref - q`` (rad or m).
    saturated : ndarray of bool, shape (T, n)
        Voltage clamp active (``|demand| > voltage_v``) at the sample.
    windup_frozen : ndarray of bool, shape (T, n)
        Anti-windup engaged (integrator frozen) at the sample.
    mode, method : str
    nfev, njev, nlu : int
        Solver statistics (``nfev`` = servo ticks simulated for ``method="servo"``).
    wall_time_s : float
        Wall-clock time of the integration.
    servo_rate_hz : float or None
        The servo rate actually used (``method="servo"``; ticks are aligned with the samples).
    """

    time_s: np.ndarray
    voltage_v: np.ndarray
    voltage_demand_v: np.ndarray
    current_a: np.ndarray
    motor_torque_nm: np.ndarray
    motor_speed_rad_s: np.ndarray
    position: np.ndarray
    error: np.ndarray
    saturated: np.ndarray
    windup_frozen: np.ndarray
    mode: str
    method: str
    nfev: int
    njev: int
    nlu: int
    wall_time_s: float
    servo_rate_hz: float | None = None


class _DriveBank:
    """Per-joint constants, and the PID + motor equations as matrices over the packed vector.

    The state is ``x = [q, v, i, z, y]`` (5n: joint position and velocity, motor current,
    integrator of the motor-side error, derivative-filter output) and the reference at t is
    ``r = [q_ref, v_ref, a_ref, τ_L]`` (4n, τ_L the decoupled load at the motor shaft). With
    ``xr = [x, r]`` everything but the clamp, the anti-windup switch and the coupled
    mechanics is linear: ``[demand; e_m] = W xr``, ``x' = A xr + B U`` (z' rows zeroed
    while frozen; v' rows replaced by the forward dynamics in coupled mode).
    """

    def __init__(self, drives, *, anti_windup: bool, coupled: bool):
        if not drives:
            raise MocapValueError("no drives to simulate: at least one actuated joint is needed")
        for j, d in enumerate(drives):
            if not isinstance(d, Drive):
                raise MocapValueError(f"drives[{j}] must be a mocap.core.robots.Drive, got {type(d).__name__}")
        f = lambda get: np.array([float(get(d)) for d in drives])  # noqa: E731
        self.drives = tuple(drives)
        n = self.n = len(drives)
        self.k = f(lambda d: d.motor.torque_constant_nm_a)
        self.R = f(lambda d: d.motor.resistance_ohm)
        self.La = f(lambda d: d.motor.inductance_h)
        self.Jm = f(lambda d: d.motor.rotor_inertia_kgm2)
        self.b = f(lambda d: d.motor.viscous_friction_nms_rad)
        self.N = f(lambda d: d.gear_ratio)
        self.log_eta = np.log(f(lambda d: d.efficiency))
        self.kp = f(lambda d: d.pid.kp_v_rad)
        self.inv_ti = 1.0 / f(lambda d: d.pid.ti_s)
        self.td = f(lambda d: d.pid.td_s)
        tf = f(lambda d: d.pid.derivative_filter_s)
        self.filtered = tf > 0
        self.inv_tf = np.where(self.filtered, 1.0 / np.where(self.filtered, tf, 1.0), 0.0)
        self.umax = f(lambda d: d.ratings.voltage_v)
        self.anti_windup = bool(anti_windup)

        I = np.eye(n)
        Z = np.zeros((n, n))
        dg = np.diag
        N, k, R, La, Jm, b = self.N, self.k, self.R, self.La, self.Jm, self.b
        filt = self.filtered.astype(float)
        # blocks of xr: q v i z y | qr vr ar lm
        e_row = [dg(-N), Z, Z, Z, Z, dg(N), Z, Z, Z]
        de = [Z, dg(-N), Z, Z, Z, Z, dg(N), Z, Z]
        D_row = [dg(1 - filt) @ dg(self.td) @ blk for blk in de]
        D_row[4] = D_row[4] + dg(filt)
        dem = [dg(self.kp) @ (e + dg(self.inv_ti) @ zz + D)
               for e, zz, D in zip(e_row, [Z, Z, Z, I, Z, Z, Z, Z, Z], D_row)]
        self.W = np.block([dem, e_row])  # (2n, 9n)
        rows = [
            [Z, I, Z, Z, Z, Z, Z, Z, Z],                                          # q' = v
            [Z, dg(-b / Jm), dg(k / (Jm * N)), Z, Z, Z, Z, Z, dg(-1 / (Jm * N))],  # v' (decoupled)
            [Z, dg(-k * N / La), dg(-R / La), Z, Z, Z, Z, Z, Z],                  # i' (+ U/La)
            e_row,                                                                # z' = e_m
            [dg(self.inv_tf * self.td) @ blk for blk in de],                      # y' (filtered)
        ]
        rows[4][4] = dg(-self.inv_tf)
        if coupled:
            rows[1] = [Z] * 9
        self.A = np.block(rows)  # (5n, 9n)
        self.Bu = np.zeros((5 * n, n))
        self.Bu[2 * n:3 * n] = dg(1.0 / La)
        self.inv_La = 1.0 / La
        self.z_rows = np.arange(3 * n, 4 * n)

    def eta_factor(self, power_w):
        """``η^(tanh(P/P0))``: η when the motor drives (P > 0), 1/η when back-driven."""
        return np.exp(self.log_eta * np.tanh(power_w / EFFICIENCY_BLEND_W))

    def control(self, xr):
        """``demand, e_m, U, frozen`` for one packed vector (or rows of packed vectors, shape (T, 9n))."""
        n = self.n
        de = xr @ self.W.T
        demand, e = de[..., :n], de[..., n:]
        U = np.clip(demand, -self.umax, self.umax)
        if self.anti_windup:
            frozen = (np.abs(demand) > self.umax) & (e * demand > 0)
        else:
            frozen = np.zeros(demand.shape, dtype=bool)
        return demand, e, U, frozen

    def rhs(self, xr):
        """``x'`` for one packed vector ``xr = [x, r]`` (the hot path of the integration)."""
        n, umax = self.n, self.umax
        de = self.W @ xr
        demand = de[:n]
        dx = self.A @ xr
        sat = np.abs(demand) > umax
        if sat.any():
            dx[2 * n:3 * n] += np.minimum(np.maximum(demand, -umax), umax) * self.inv_La
            if self.anti_windup:
                frozen = sat & (de[n:] * demand > 0)
                dx[self.z_rows[frozen]] = 0.0
        else:
            dx[2 * n:3 * n] += demand * self.inv_La
        return dx

    def jacobian(self, xr):
        """``∂x'/∂x`` (5n, 5n) of the linear part (decoupled mode, exact between clamp switches)."""
        n = self.n
        demand, e, U, frozen = self.control(xr)
        lin = (np.abs(demand) <= self.umax).astype(float)
        J = self.A[:, :5 * n] + self.Bu @ (lin[:, None] * self.W[:n, :5 * n])
        if frozen.any():
            J[self.z_rows[frozen]] = 0.0
        return J


def simulate_drives(
    time_s,
    q_ref,
    v_ref,
    a_ref,
    drives,
    *,
    mode: str = "decoupled",
    joint_load=None,
    plant=None,
    method: str = "servo",
    rtol: float = 1e-6,
    atol_scale: float = 1.0,
    max_step_s: float | None = None,
    anti_windup: bool = True,
    servo_rate_hz: float | None = None,
) -> DriveResult:
    """Simulate the PID-controlled DC drives of n joints tracking a sampled reference.

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Strictly increasing sample times (s).
    q_ref, v_ref, a_ref : array_like, shape (T, n)
        Reference joint positions, velocities, accelerations of the actuated joints (rad or m
        and their rates).
    drives : sequence of Drive, length n
    mode : {"decoupled", "coupled"}, keyword-only
    joint_load : array_like, shape (T, n), keyword-only
        Decoupled: the joint torque/force (N·m or N) from inverse dynamics along the reference.
        Passed through the gear as ``τ_L = τ η^(-tanh(P/P0)) / N`` with ``P = τ v_ref``.
        Coupled: only its first row is used, for the initial holding current.
    plant : callable, keyword-only
        Coupled mode: ``plant(t, q, v, tau, armature) -> q''`` of the actuated joints (arrays of
        shape (n,)), where tau is the joint torque the drives apply and ``armature`` the
        reflected rotor inertia ``η N² J_m`` to add to the mass matrix's diagonal. It is
        called twice per evaluation: the gear efficiency depends on the direction of the
        power through the gear, ``(k i - b ω - J_m ω') ω``, which needs the acceleration.
    method : str, keyword-only
        ``"servo"`` (default): a discrete PID at ``servo_rate_hz`` with the motor discretised
        exactly between updates (:mod:`mocap.robot.servo`; decoupled mode). Continuous references:
        ``"RK45"`` (Dormand-Prince) or a stiff method ``"Radau"``, ``"BDF"``, ``"LSODA"``
        (also ``"RK23"``, ``"DOP853"``).
    rtol : float, keyword-only
        Relative tolerance (continuous methods).
    atol_scale : float, keyword-only
        Multiplies the default absolute tolerances: 1e-9 (joint rad or m) on q, 1e-7 on q',
        1e-5 A on i, 1e-9 rad·s on z (motor side), 1e-6 V on the derivative filter state.
    max_step_s : float, optional, keyword-only
        Largest solver step (s); default the smallest sample interval (§h.4).
    anti_windup : bool, keyword-only
        Clamping anti-windup on (default) or off (for comparison only).
    servo_rate_hz : float, optional, keyword-only
        Servo rate for ``method="servo"``; default :func:`mocap.robot.servo.default_servo_rate`
        (1 kHz for the shipped motors). Rounded up so that every sample time is a tick.

    Returns
    -------
    DriveResult

    Raises
    ------
    MocapValueError
        Bad shapes, non-finite inputs, an unknown method, or a solver failure (with its message).
    """
    if method not in METHODS:
        raise MocapValueError(f"unknown ODE method {method!r}; choose one of {', '.join(METHODS)}")
    setup = _setup(time_s, q_ref, v_ref, a_ref, drives, mode=mode, joint_load=joint_load, plant=plant,
                   anti_windup=anti_windup)
    check_servo_mode(mode, method)
    if method == "servo":
        return _simulate_servo(setup, servo_rate_hz)
    return _simulate_continuous(setup, plant, method=method, rtol=rtol, atol_scale=atol_scale,
                                max_step_s=max_step_s)


@dataclass(frozen=True)
class _Setup:
    """Checked inputs of a drive simulation: times, reference, load at the motor, start state."""

    t: np.ndarray
    qr: np.ndarray
    vr: np.ndarray
    ar: np.ndarray
    load_m: np.ndarray
    x0: np.ndarray
    bank: _DriveBank
    mode: str

    @property
    def coupled(self) -> bool:
        return self.mode == "coupled"


def _setup(time_s, q_ref, v_ref, a_ref, drives, *, mode, joint_load, plant, anti_windup) -> _Setup:
    t = _times(time_s)
    T = t.size
    if mode not in ("decoupled", "coupled"):
        raise MocapValueError(f"mode must be 'decoupled' or 'coupled', got {mode!r}")
    coupled = mode == "coupled"
    bank = _DriveBank(list(drives), anti_windup=anti_windup, coupled=coupled)
    n = bank.n
    qr, vr, ar = (_matrix(x, name, T, n) for x, name in ((q_ref, "q_ref"), (v_ref, "v_ref"), (a_ref, "a_ref")))
    if not coupled and joint_load is None:
        raise MocapValueError("decoupled mode needs joint_load (the inverse-dynamics torques along the reference)")
    if coupled and plant is None:
        raise MocapValueError("coupled mode needs plant(t, q, v, tau, armature) -> q'' (the forward dynamics)")
    tau_joint = np.zeros((T, n)) if joint_load is None else _matrix(joint_load, "joint_load", T, n)
    # Load at the motor shaft along the reference (decoupled); efficiency by the reference power.
    load_m = tau_joint * bank.eta_factor(-(tau_joint * vr)) / bank.N
    return _Setup(t=t, qr=qr, vr=vr, ar=ar, load_m=load_m, x0=_initial_state(bank, qr, vr, ar, load_m),
                  bank=bank, mode=mode)


def _initial_state(bank, qr, vr, ar, load_m) -> np.ndarray:
    """Equilibrium on the reference (§h.4): holding current and a preloaded integrator."""
    N, k, R, b, Jm = bank.N, bank.k, bank.R, bank.b, bank.Jm
    q0, v0, a0 = qr[0], vr[0], ar[0]
    w0 = N * v0
    i0 = (load_m[0] + b * w0 + Jm * N * a0) / k
    # the demand is kept within the supply so it does not start wound up
    u0 = np.clip(R * i0 + k * w0, -bank.umax, bank.umax)
    z0 = np.where(bank.inv_ti > 0, u0 / (bank.kp * np.where(bank.inv_ti > 0, bank.inv_ti, 1.0)), 0.0)
    return np.concatenate([q0, v0, i0, z0, np.zeros(bank.n)])


def _simulate_continuous(setup: _Setup, plant, *, method, rtol, atol_scale, max_step_s) -> DriveResult:
    """The continuous-time reference: :func:`scipy.integrate.solve_ivp` on the packed state."""
    from scipy.integrate import solve_ivp

    t, bank = setup.t, setup.bank
    n, T = bank.n, t.size
    rhs, jac = _continuous_rhs(setup, plant)
    atol = np.concatenate([np.full(n, 1e-9), np.full(n, 1e-7), np.full(n, 1e-5), np.full(n, 1e-9), np.full(n, 1e-6)])
    atol = atol * float(atol_scale)
    hmax = float(np.min(np.diff(t))) if max_step_s is None else float(max_step_s)
    if not hmax > 0:
        raise MocapValueError(f"max_step_s must be > 0, got {max_step_s!r}")
    kwargs = dict(method=method, t_eval=t, rtol=float(rtol), atol=atol, max_step=hmax)
    if jac is not None and method in STIFF_METHODS:
        kwargs["jac"] = jac
    t_start = _time.perf_counter()
    sol = solve_ivp(rhs, (t[0], t[-1]), setup.x0, **kwargs)
    wall = _time.perf_counter() - t_start
    if not sol.success or sol.y.shape[1] != T:
        reached = sol.t[-1] if sol.t.size else t[0]
        raise MocapValueError(
            f"drive simulation ({setup.mode}, {method}) failed at t = {reached:.6g} s: {sol.message}; "
            "try method='Radau', a smaller max_step_s, or check the gains and the motor constants"
        )
    X = sol.y.T  # (T, 5n)
    XR = np.concatenate([X, setup.qr, setup.vr, setup.ar, setup.load_m], axis=1)
    demand, _, U, frozen = bank.control(XR)
    return _result(setup, X[:, :n], X[:, n:2 * n], X[:, 2 * n:3 * n], U, demand, frozen, method=method,
                   stats=(int(sol.nfev), int(sol.njev), int(sol.nlu)), wall=wall)


def _continuous_rhs(setup: _Setup, plant):
    """``rhs(t, x)`` (and the Jacobian for the stiff methods, decoupled only) of the packed state."""
    bank = setup.bank
    n = bank.n
    ref = JointReference(setup.t, setup.qr, setup.vr, setup.ar, extra=setup.load_m)
    xr = np.empty(9 * n)
    s_v, s_i = slice(n, 2 * n), slice(2 * n, 3 * n)
    if not setup.coupled:
        def rhs(tt, x):
            xr[:5 * n] = x
            xr[5 * n:] = ref.packed(tt)
            return bank.rhs(xr)

        def jac(tt, x):
            xr[:5 * n] = x
            xr[5 * n:] = ref.packed(tt)
            return bank.jacobian(xr)
        return rhs, jac
    N, k, b, Jm = bank.N, bank.k, bank.b, bank.Jm
    NJm = N * Jm
    NNJm = N * NJm
    lossless = bool(np.all(bank.log_eta == 0.0))

    def rhs(tt, x):
        xr[:5 * n] = x
        xr[5 * n:] = ref.packed(tt)
        dx = bank.rhs(xr)
        q, v = x[:n], x[s_v]
        w = N * v
        drive_m = k * x[s_i] - b * w
        if lossless:
            dx[s_v] = plant(tt, q, v, N * drive_m, NNJm)
            return dx
        # pass 1: efficiency from the power without the rotor's inertial torque,
        # pass 2: from the power through the gear, (k i - b ω - J_m ω') ω.
        fac = bank.eta_factor(drive_m * w)
        qdd = plant(tt, q, v, fac * N * drive_m, fac * NNJm)
        fac = bank.eta_factor((drive_m - NJm * qdd) * w)
        dx[s_v] = plant(tt, q, v, fac * N * drive_m, fac * NNJm)
        return dx

    return rhs, None


def check_servo_mode(mode, method) -> None:
    """The servo method simulates the decoupled drives only: an OptionError for ``mode = "coupled"``."""
    if mode == "coupled" and method == "servo":
        raise OptionError("method 'servo' simulates the decoupled drives; for mode 'coupled' use a "
                          "continuous method (RK45, Radau, LSODA)")


def _simulate_servo(setup: _Setup, servo_rate_hz) -> DriveResult:
    """Decoupled drives at servo rate (:mod:`mocap.robot.servo`), joint by joint (they are independent)."""
    from mocap.robot import servo

    bank, t = setup.bank, setup.t
    n = bank.n
    rate = servo.default_servo_rate(bank.drives) if servo_rate_hz is None else float(servo_rate_hz)
    Ts, m, ticks = servo.servo_grid(t, rate)
    if servo_rate_hz is not None and abs(1.0 / Ts - rate) > 1e-6 * rate:
        warnings.warn(f"dynamics: servo_rate_hz = {rate:g} simulated at {1.0 / Ts:g} Hz, a whole number of servo "
                      f"periods ({m}) per frame", MocapWarning, stacklevel=2)
    t_start = _time.perf_counter()
    out = {name: np.empty((t.size, n)) for name in ("q", "v", "i", "U", "demand", "frozen")}
    x0 = setup.x0.reshape(5, n)
    for j in range(n):
        joint = servo.ServoJoint(k=bank.k[j], R=bank.R[j], La=bank.La[j], Jm=bank.Jm[j], b=bank.b[j], N=bank.N[j],
                                 kp=bank.kp[j], inv_ti=bank.inv_ti[j], td=bank.td[j],
                                 tf=1.0 / bank.inv_tf[j] if bank.filtered[j] else 0.0, umax=bank.umax[j],
                                 anti_windup=bank.anti_windup, period_s=Ts)
        if m is not None and joint.lift(m, (t[-1] - t[0]) / (t.size - 1)):
            P = servo.interval_inputs(t, setup.qr[:, j], setup.vr[:, j], setup.load_m[:, j])
            X, U, dem, fr = joint.run_lifted(x0[:, j], P)
        else:  # non-uniform sampling: every tick stepped, outputs interpolated between ticks
            q_t, v_t = servo.hermite_at(t, setup.qr[:, [j]], setup.vr[:, [j]], ticks)
            load_t, slope_t = servo.linear_at(t, setup.load_m[:, [j]], ticks)
            rows = np.column_stack([q_t, v_t, load_t, slope_t])
            X, U, dem, fr = (servo.sample_ticks(a, ticks, t, m) for a in joint.run_ticks(x0[:, j], rows))
        for name, col in (("q", X[:, 0]), ("v", X[:, 1]), ("i", X[:, 2]), ("U", U), ("demand", dem), ("frozen", fr)):
            out[name][:, j] = col
    wall = _time.perf_counter() - t_start
    return _result(setup, out["q"], out["v"], out["i"], out["U"], out["demand"], out["frozen"].astype(bool),
                   method="servo", stats=(int(ticks.size), 0, 0), wall=wall, servo_rate_hz=1.0 / Ts)


def _result(setup: _Setup, q, v, i, U, demand, frozen, *, method, stats, wall, servo_rate_hz=None) -> DriveResult:
    bank = setup.bank
    return DriveResult(
        time_s=setup.t,
        voltage_v=U,
        voltage_demand_v=demand,
        current_a=i,
        motor_torque_nm=bank.k * i,
        motor_speed_rad_s=bank.N * v,
        position=q,
        error=setup.qr - q,
        saturated=np.abs(demand) > bank.umax,
        windup_frozen=frozen,
        mode=setup.mode,
        method=method,
        nfev=stats[0],
        njev=stats[1],
        nlu=stats[2],
        wall_time_s=wall,
        servo_rate_hz=servo_rate_hz,
    )


# --------------------------------------------------------------------------------------
# Sizing
# --------------------------------------------------------------------------------------
def sizing_summary(result: DriveResult, drives, names, *, units=None) -> dict:
    """Peak / RMS figures of each drive against its ratings.

    RMS values are over the whole run (the thermal proxy compared with the continuous
    ratings); peaks are over the samples. A drive is *saturated* when its voltage clamp was
    hit at any sample.

    Parameters
    ----------
    result : DriveResult
    drives : sequence of Drive
    names : sequence of str
        Joint names, one per drive.
    units : sequence of str, optional
        Joint unit per drive ("rad" or "m") for the error keys; default "rad".

    Returns
    -------
    dict
        ``{"drives": {name: {...figures, "exceeded": [rating names]}}, "saturated": [names],
        "exceeded": [one-line messages], "ok": bool}`` (JSON-serialisable).
    """
    units = ["rad"] * len(names) if units is None else list(units)
    out, saturated, messages = {}, [], []
    T = result.time_s.size
    for j, (name, d, unit) in enumerate(zip(names, drives, units)):
        r = d.ratings
        i = result.current_a[:, j]
        tq = result.motor_torque_nm[:, j]
        w = result.motor_speed_rad_s[:, j]
        U = result.voltage_v[:, j]
        err = result.error[:, j]
        rec = {
            "gear_ratio": float(d.gear_ratio),
            "peak_voltage_v": float(np.max(np.abs(U))),
            "peak_voltage_demand_v": float(np.max(np.abs(result.voltage_demand_v[:, j]))),
            "voltage_rating_v": float(r.voltage_v),
            "saturated_fraction": float(np.count_nonzero(result.saturated[:, j]) / T),
            "antiwindup_fraction": float(np.count_nonzero(result.windup_frozen[:, j]) / T),
            "peak_current_a": float(np.max(np.abs(i))),
            "rms_current_a": float(np.sqrt(np.mean(i * i))),
            "peak_torque_nm": float(np.max(np.abs(tq))),
            "rms_torque_nm": float(np.sqrt(np.mean(tq * tq))),
            "peak_speed_rad_s": float(np.max(np.abs(w))),
            f"max_abs_error_{unit}": float(np.max(np.abs(err))),
            f"rms_error_{unit}": float(np.sqrt(np.mean(err * err))),
            "peak_power_w": float(np.max(np.abs(U * i))),
        }
        checks = [
            ("peak_torque_nm", rec["peak_torque_nm"], r.peak_torque_nm, "peak motor torque", "N·m"),
            ("continuous_torque_nm", rec["rms_torque_nm"], r.continuous_torque_nm, "RMS motor torque", "N·m"),
            ("max_speed_rad_s", rec["peak_speed_rad_s"], r.max_speed_rad_s, "peak motor speed", "rad/s"),
        ]
        if r.peak_current_a is not None:
            checks.append(("peak_current_a", rec["peak_current_a"], r.peak_current_a, "peak current", "A"))
        if r.continuous_current_a is not None:
            checks.append(("continuous_current_a", rec["rms_current_a"], r.continuous_current_a, "RMS current", "A"))
        exceeded = []
        if rec["saturated_fraction"] > 0:
            exceeded.append("voltage_v")
            saturated.append(name)
            first = float(result.time_s[int(np.argmax(result.saturated[:, j]))])
            messages.append(
                f"{name}: voltage clamp ±{r.voltage_v:g} V hit in {100 * rec['saturated_fraction']:.1f}% of the samples "
                f"(first at t = {first:.3f} s; demand up to {rec['peak_voltage_demand_v']:.3g} V), "
                f"anti-windup engaged in {100 * rec['antiwindup_fraction']:.1f}%"
            )
        for key, value, limit, what, u in checks:
            if value > limit:
                exceeded.append(key)
                messages.append(f"{name}: {what} {value:.4g} {u} exceeds the rating {key} = {limit:.4g} {u}")
        rec["exceeded"] = exceeded
        out[name] = rec
    return {"drives": out, "saturated": saturated, "exceeded": messages, "ok": not messages}


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _times(time_s) -> np.ndarray:
    t = np.asarray(time_s, dtype=float).reshape(-1)
    if t.size < 2:
        raise MocapValueError(f"need at least 2 samples in time, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise MocapValueError(f"time contains NaN or inf at sample {int(np.argmin(np.isfinite(t)))}")
    bad = np.diff(t) <= 0
    if np.any(bad):
        k = int(np.argmax(bad))
        raise MocapValueError(f"time must increase strictly; sample {k + 1} (t = {t[k + 1]:.6g} s) follows t = {t[k]:.6g} s")
    return t


def _matrix(x, name, T, n) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and n == 1:
        a = a[:, None]
    if a.shape != (T, n):
        raise MocapValueError(f"{name} must have shape (T, n) = ({T}, {n}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        r, c = np.argwhere(~np.isfinite(a))[0]
        raise MocapValueError(f"{name} is NaN or inf at sample {r}, joint {c}; fill or trim the trajectory")
    return a
