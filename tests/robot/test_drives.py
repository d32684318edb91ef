"""Tests of mocap.drives (DC motor eqs 8-9, PID eq 10, coupling §h.3, integration §h.4).

Expected values come from the motor's closed-form steady state and step response, a
matrix-exponential solution of the linear motor, finite-difference Jacobians, the
rigid-body identity ``k i = J_m N q'' + b N q' + τ_rnea/N`` along the coupled run, and the
comparison of two independent couplings (decoupled load vs forward dynamics).
"""

from __future__ import annotations

import dataclasses as dc
import warnings

import numpy as np
import pytest

from mocap.robot import drives as dr
from mocap.robot import dynamics as dyn
from mocap.core.errors import MocapValueError, MocapWarning

ARCSEC = np.pi / 180 / 3600
MOTOR = dr.MotorParams()  # §h.3 defaults: k 0.06, R 0.8, L_a 1.2 mH, J_m 4e-5, b 1e-5


def with_drives(cfg, **changes):
    """Copy of cfg with every drive changed: efficiency=, kp_v_rad=, voltage_v=, peak_torque_nm=."""
    joints = []
    for j in cfg.joints:
        d = j.drive
        if d is not None:
            if "efficiency" in changes:
                d = dc.replace(d, efficiency=changes["efficiency"])
            if "kp_v_rad" in changes:
                d = dc.replace(d, pid=dc.replace(d.pid, kp_v_rad=changes["kp_v_rad"]))
            rk = {k: changes[k] for k in ("voltage_v", "peak_torque_nm") if k in changes}
            if rk:
                d = dc.replace(d, ratings=dc.replace(d.ratings, **rk))
        joints.append(dc.replace(j, drive=d))
    return dc.replace(cfg, joints=tuple(joints))


def cosine_ramp(duration=4.0, rate=100.0):
    """§h.3: joint 1 follows a 20° cosine ramp at 0.25 Hz (peak 15.7°/s); φ2 = 0, s3 = 0.1 m."""
    t = np.arange(0, duration + 1e-9, 1 / rate)
    A, w = np.radians(20) / 2, 2 * np.pi * 0.25
    z = np.zeros_like(t)
    q = np.c_[A * (1 - np.cos(w * t)), z, z + 0.1]
    v = np.c_[A * w * np.sin(w * t), z, z]
    a = np.c_[A * w * w * np.cos(w * t), z, z]
    return t, q, v, a


# --------------------------------------------------------------------------------------
# open-loop motor
# --------------------------------------------------------------------------------------
@pytest.mark.slow
def test_motor_steady_state_matches_the_analytic_value():
    """ω = (kU - Rτ)/(k² + Rb), i = (bU + kτ)/(k² + Rb), from setting eqs 8-9 to zero."""
    U, tau = 12.0, 0.15
    w_ss, i_ss = dr.motor_steady_state(MOTOR, U, tau)
    k, R, b = 0.06, 0.8, 1e-5
    assert w_ss == pytest.approx((k * U - R * tau) / (k * k + R * b), rel=1e-15)
    # independent route: solve A x + B U + E τ = 0
    A = dr.motor_state_matrix(MOTOR)
    x = np.linalg.solve(A, -np.array([0.0, U / 1.2e-3]) - np.array([-tau / 4e-5, 0.0]))
    np.testing.assert_allclose([w_ss, i_ss], x, rtol=1e-12)
    # by hand: (0.72 - 0.12)/0.003608 rad/s and (1.2e-4 + 9e-3)/0.003608 A
    assert w_ss == pytest.approx(166.297, rel=1e-5) and i_ss == pytest.approx(2.52772, rel=1e-5)
    run = dr.simulate_motor(MOTOR, np.linspace(0, 0.2, 201), voltage_v=U, load_torque_nm=tau)
    # 0.2 s = 29 slow time constants: the transient has decayed to e^-29
    assert run.omega_rad_s[-1] == pytest.approx(w_ss, rel=1e-7)
    assert run.current_a[-1] == pytest.approx(i_ss, rel=1e-7)
    # a load that the stall torque cannot hold turns the motor backwards
    assert dr.motor_steady_state(MOTOR, 1.0, 0.2)[0] < 0


def test_motor_time_constants_and_step_response():
    """Overdamped 2nd order: ω(t) = ω_ss [1 - (τ1 e^(-t/τ1) - τ2 e^(-t/τ2)) / (τ1 - τ2)]."""
    fast, slow = dr.motor_time_constants(MOTOR)
    k, R, L, J, b = 0.06, 0.8, 1.2e-3, 4e-5, 1e-5
    # Vieta on s² + (b/J + R/L) s + (k² + R b)/(J L): product and sum of the time constants
    assert fast * slow == pytest.approx(J * L / (k * k + R * b), rel=1e-12)
    assert fast + slow == pytest.approx((b * L + R * J) / (k * k + R * b), rel=1e-12)
    assert 1.85e-3 < fast < 1.95e-3 and 6.9e-3 < slow < 7.0e-3  # vs L/R = 1.5 ms, RJ/k² = 8.9 ms
    t = np.linspace(0, 0.05, 501)
    U = 24.0
    run = dr.simulate_motor(MOTOR, t, voltage_v=U)
    w_ss = dr.motor_steady_state(MOTOR, U, 0.0)[0]
    expect = w_ss * (1 - (slow * np.exp(-t / slow) - fast * np.exp(-t / fast)) / (slow - fast))
    np.testing.assert_allclose(run.omega_rad_s, expect, rtol=1e-6, atol=1e-6 * w_ss)
    # and the matrix exponential of the state-space model (current included)
    from scipy.linalg import expm

    A = dr.motor_state_matrix(MOTOR)
    x_ss = np.array(dr.motor_steady_state(MOTOR, U, 0.0))
    for tk in (0.002, 0.007, 0.02):
        xk = x_ss - expm(A * tk) @ x_ss
        j = int(round(tk / 1e-4))
        np.testing.assert_allclose([run.omega_rad_s[j], run.current_a[j]], xk, rtol=1e-6, atol=1e-6)
    # with a tiny inductance the slow constant is the mechanical R J/(k² + R b)
    tiny = dc.replace(MOTOR, inductance_h=1e-7)
    assert dr.motor_time_constants(tiny)[1] == pytest.approx(R * J / (k * k + R * b), rel=1e-3)


def test_motor_parameters_are_validated():
    with pytest.raises(MocapValueError, match="resistance_ohm must be > 0"):
        dr.MotorParams(resistance_ohm=0.0)
    with pytest.raises(MocapValueError, match="inductance_h must be > 0"):
        dr.MotorParams(inductance_h=-1e-3)
    with pytest.raises(MocapValueError, match="viscous_friction_nms_rad must be >= 0"):
        dr.MotorParams(viscous_friction_nms_rad=-1.0)
    with pytest.raises(MocapValueError, match=r"efficiency must be in \(0, 1\]"):
        dr.Drive(efficiency=1.2)
    with pytest.raises(MocapValueError, match="kp_v_rad must be > 0"):
        dr.PidGains(kp_v_rad=0)


# --------------------------------------------------------------------------------------
# reference and right-hand side
# --------------------------------------------------------------------------------------
def test_reference_interpolation_is_hermite():
    t = np.array([0.0, 0.1, 0.25, 0.3, 0.5])  # non-uniform
    f = lambda x: 2 - x + 3 * x**2 - 4 * x**3  # noqa: E731  a cubic is reproduced exactly
    df = lambda x: -1 + 6 * x - 12 * x**2  # noqa: E731
    ref = dr.JointReference(t, f(t)[:, None], df(t)[:, None], np.c_[t], extra=np.c_[10 * t])
    for tt in np.linspace(0, 0.5, 37):
        q, v, a, ex = ref(tt)
        assert q[0] == pytest.approx(f(tt), abs=1e-13)
        assert v[0] == pytest.approx(df(tt), abs=1e-12)
        assert a[0] == pytest.approx(tt, abs=1e-14) and ex[0] == pytest.approx(10 * tt, abs=1e-13)
    # uniform fast path, a non-polynomial signal: exact at samples, derivative consistent
    t = np.arange(0, 1.0001, 0.01)
    ref = dr.JointReference(t, np.sin(7 * t)[:, None], (7 * np.cos(7 * t))[:, None], np.zeros((t.size, 1)))
    assert ref._uniform
    for tt in (0.0, 0.37, 0.5, 1.0):
        assert ref(tt)[0][0] == pytest.approx(np.sin(7 * tt), abs=1e-15)
    tt, h = 0.4567, 1e-6
    fd = (ref(tt + h)[0][0] - ref(tt - h)[0][0]) / (2 * h)
    assert ref(tt)[1][0] == pytest.approx(fd, abs=1e-7)


@pytest.mark.parametrize("voltage", [24.0, 0.05])
def test_decoupled_jacobian_matches_finite_differences(voltage):
    """The analytic Jacobian given to the stiff solvers, inside and beyond the voltage clamp."""
    drives = [dr.Drive(gear_ratio=100, ratings=dr.Ratings(voltage_v=voltage)),
              dr.Drive(gear_ratio=1500, efficiency=0.8, pid=dr.PidGains(derivative_filter_s=0.0))]
    bank = dr._DriveBank(drives, anti_windup=True, coupled=False)
    rng = np.random.default_rng(3)
    xr = rng.normal(0, 1e-3, 18)
    J = bank.jacobian(xr)
    n5 = 10
    fd = np.empty((n5, n5))
    for c in range(n5):
        h = 1e-7
        xp, xm = xr.copy(), xr.copy()
        xp[c] += h
        xm[c] -= h
        fd[:, c] = (bank.rhs(xp) - bank.rhs(xm)) / (2 * h)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    demand = bank.control(xr)[0]
    assert (np.abs(demand[0]) > voltage) == (voltage < 1)  # the clamp case is really clamped


# --------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("method", ["RK45", "servo"])
def test_closed_loop_holds_a_constant_load_with_zero_error(method):
    """Integral action: error → 0 and k i → τ/N + (nothing else at rest)."""
    t = np.arange(0, 2.0001, 0.01)
    q = np.full((t.size, 1), 0.3)
    z = np.zeros_like(q)
    tau = np.full((t.size, 1), 1.7)  # N·m at the joint
    d = dr.Drive(gear_ratio=100, efficiency=0.9)
    # tight tolerances: the default atol on the current (1e-5 A) would let it wander by ~1e-5 A
    r = dr.simulate_drives(t, q, z, z, [d], joint_load=tau, rtol=1e-10, atol_scale=1e-3, method=method)
    assert r.current_a[-1, 0] == pytest.approx(1.7 / 100 / 0.06, rel=1e-7)  # P = 0: no gear loss at rest
    assert abs(r.error[-1, 0]) < 1e-9
    assert r.voltage_v[-1, 0] == pytest.approx(0.8 * 1.7 / 100 / 0.06, rel=1e-7)  # U = R i at rest
    # the start is in equilibrium (holding current, preloaded integrator): no transient at all
    assert np.abs(r.error).max() < 1e-9


@pytest.mark.slow
def test_ode_methods_agree_and_stiff_ones_are_cheaper(rcm_cfg):
    robot = dyn.build_robot(rcm_cfg)
    t, q, v, a = cosine_ramp(2.0)
    runs = {m: dyn.simulate_robot_drives(robot, t, q, v, a, method=m) for m in ("RK45", "Radau", "LSODA")}
    ref = runs["RK45"]
    for m in ("Radau", "LSODA"):
        np.testing.assert_allclose(runs[m].position, ref.position, atol=0.02 * ARCSEC)
        np.testing.assert_allclose(runs[m].current_a, ref.current_a, atol=5e-5)
    # Radau is held to max_step = 10 ms (one sample); LSODA switches to BDF steps of its own
    assert runs["Radau"].nfev < runs["RK45"].nfev / 2 and runs["LSODA"].nfev < runs["RK45"].nfev / 3


@pytest.mark.slow
def test_decoupled_and_coupled_agree_when_tracking_is_good(rcm_cfg):
    """§h.3 check: 20° cosine ramp at 0.25 Hz, 2/1/0.3 kg links, k_p 8 V/rad, T_i 80 ms, T_d 4 ms.

    Both runs track with a peak lag of ~53 arcsec. Decoupled evaluates the load along the
    reference, coupled along the actual motion; their loads differ by M (q'' - a_ref) +
    (∂g/∂q) e. With e ~ 50 arcsec, (∂g/∂q) e/(N k) is ~0.03 mA; the larger part is the
    start-up, where q'' departs from a_ref for ~50 ms while the loop builds up its lag (the
    robot's inertia reflected to the motor, M/N² ≈ 9e-6 kg·m², is a fifth of J_m). Hence the
    tolerances: 1 arcsec and 5 mA over the whole run (measured 0.45 arcsec, 3.5 mA), 0.05
    arcsec and 0.5 mA once the start-up has passed (0.005 arcsec, 0.2 mA), against a peak
    current of 0.27 A. The gear is lossless here (η = 1) to isolate the coupling.
    """
    cfg = with_drives(rcm_cfg, efficiency=1.0)
    robot = dyn.build_robot(cfg)
    t, q, v, a = cosine_ramp(4.0)
    dec = dyn.simulate_robot_drives(robot, t, q, v, a, mode="decoupled", method="RK45")
    cou = dyn.simulate_robot_drives(robot, t, q, v, a, mode="coupled", method="RK45")
    peak_lag = np.abs(dec.error[:, 0]).max() / ARCSEC
    assert 40 < peak_lag < 70, peak_lag  # tracking is good: 53 arcsec against a 20° move
    dq = np.abs(dec.position[:, 0] - cou.position[:, 0]) / ARCSEC
    di = np.abs(dec.current_a[:, 0] - cou.current_a[:, 0])
    assert dq.max() < 1.0 and di.max() < 5e-3, (dq.max(), di.max())
    late = t > 0.5
    assert dq[late].max() < 0.05 and di[late].max() < 5e-4, (dq[late].max(), di[late].max())
    assert np.abs(dec.current_a[:, 0]).max() > 0.2  # the comparison is between real currents
    # the coupled run integrates the rigid body with the rotor as armature:
    # k i = J_m N q'' + b N q' + τ_rnea(q, q', q'')/N along its own motion (§h.3: 3e-6 N·m)
    N = np.array([j.drive.gear_ratio for j in cfg.joints])
    qd = cou.motor_speed_rad_s / N
    qdd = np.gradient(qd, t, axis=0, edge_order=2)
    tau = robot.inverse_dynamics(cou.position, qd, qdd)
    resid = cou.motor_torque_nm - (4e-5 * N * qdd + 1e-5 * N * qd + tau / N)
    assert np.abs(resid[5:-5, 0]).max() < 2e-5  # finite-difference q'' limits this (measured 7e-6)


@pytest.mark.slow
def test_coupled_and_decoupled_part_when_tracking_is_poor(rcm_cfg):
    """With k_p 16x lower the lag reaches ~1000 arcsec and the two couplings differ by >10 arcsec."""
    cfg = with_drives(rcm_cfg, efficiency=1.0, kp_v_rad=0.5)
    robot = dyn.build_robot(cfg)
    t, q, v, a = cosine_ramp(4.0)
    dec = dyn.simulate_robot_drives(robot, t, q, v, a, mode="decoupled", method="LSODA")
    cou = dyn.simulate_robot_drives(robot, t, q, v, a, mode="coupled", method="LSODA")
    assert np.abs(dec.error[:, 0]).max() / ARCSEC > 500
    assert np.abs(dec.position[:, 0] - cou.position[:, 0]).max() / ARCSEC > 5.0


@pytest.mark.slow
def test_shipped_gear_losses_keep_the_couplings_close(rcm_cfg):
    """With η = 0.9 the loss switches with the power direction at each reversal; the switch
    happens along the reference (decoupled) or the lagging motion (coupled), a few ms apart,
    which costs up to ~12 mA briefly; angles still agree within 2 arcsec."""
    robot = dyn.build_robot(rcm_cfg)
    t, q, v, a = cosine_ramp(4.0)
    dec = dyn.simulate_robot_drives(robot, t, q, v, a, mode="decoupled", method="LSODA")
    cou = dyn.simulate_robot_drives(robot, t, q, v, a, mode="coupled", method="LSODA")
    assert np.abs(dec.position[:, 0] - cou.position[:, 0]).max() / ARCSEC < 2.0
    di = dec.current_a[:, 0] - cou.current_a[:, 0]
    assert np.sqrt(np.mean(di**2)) < 1.5e-3 and np.abs(di).max() < 20e-3


def min_jerk(t, t0, t1, q0, q1):
    s = np.clip((t - t0) / (t1 - t0), 0, 1)
    d, T = q1 - q0, t1 - t0
    q = q0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5)
    v = d / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
    a = d / T**2 * (60 * s - 180 * s**2 + 120 * s**3)
    return q, v, a


def fast_move(duration=1.5):
    """φ1: 0 → 0.7 rad in 0.4 s (peak 3.3 rad/s, 330 rad/s at the motor); φ2 = 0, s3 = 0.1 m."""
    t = np.arange(0, duration + 1e-9, 0.01)
    q1, v1, a1 = min_jerk(t, 0.1, 0.5, 0.0, 0.7)
    z = np.zeros_like(t)
    return {"time_s": t, "phi1_rad": q1, "phi1_rad_s": v1, "phi1_rad_s2": a1, "phi2_rad": z, "phi2_rad_s": z,
            "phi2_rad_s2": z, "s3_m": z + 0.1, "s3_m_s": z, "s3_m_s2": z}


@pytest.mark.slow
def test_saturated_drive_is_reported(rcm_cfg):
    cfg = with_drives(rcm_cfg, voltage_v=12.0)
    J = fast_move()
    with pytest.warns(MocapWarning, match=r"phi1: voltage clamp ±12 V hit") as rec:
        torques, motors, summary = dyn.run_dynamics(J, cfg, method="LSODA")
    assert len(rec) == 1
    d = summary["drives"]["phi1"]
    assert summary["saturated"] == ["phi1"] and not summary["ok"]
    assert d["saturated_fraction"] > 0.05 and d["antiwindup_fraction"] > 0.02
    assert d["peak_voltage_v"] == pytest.approx(12.0) and d["peak_voltage_demand_v"] > 12.0
    assert "voltage_v" in d["exceeded"]
    assert np.abs(motors.phi1_voltage_v).max() <= 12.0 + 1e-12
    assert motors.phi1_saturated.max() == 1 and motors.phi2_saturated.max() == 0
    assert summary["drives"]["phi2"]["exceeded"] == [] and summary["drives"]["s3"]["exceeded"] == []
    assert any(m.startswith("phi1: voltage clamp") and "anti-windup engaged" in m for m in summary["exceeded"])
    # the clamp limits the speed to about the no-load U/k = 200 rad/s (gravity helps a little),
    # far below the 330 rad/s the move asks for
    assert d["peak_speed_rad_s"] < 1.1 * 12.0 / 0.06
    assert d["max_abs_error_rad"] > 0.05


@pytest.mark.slow
def test_exceeded_ratings_are_named(rcm_cfg):
    """At 24 V the move needs 330 rad/s (> 3000 rpm) and more than a 0.05 N·m peak torque."""
    cfg = with_drives(rcm_cfg, peak_torque_nm=0.05)
    with pytest.warns(MocapWarning) as rec:
        _, _, summary = dyn.run_dynamics(fast_move(), cfg, method="LSODA")
    d = summary["drives"]["phi1"]
    assert "max_speed_rad_s" in d["exceeded"] and "peak_torque_nm" in d["exceeded"]
    assert d["peak_speed_rad_s"] > 314.16
    msgs = " | ".join(summary["exceeded"])
    assert "phi1: peak motor speed" in msgs and "exceeds the rating max_speed_rad_s = 314.2 rad/s" in msgs
    assert "phi1: peak motor torque" in msgs and "peak_torque_nm = 0.05 N·m" in msgs
    assert "phi1" in str(rec[0].message)


@pytest.mark.slow
def test_anti_windup_limits_the_overshoot():
    """Clamping anti-windup: after a saturated move the overshoot is smaller than without it."""
    J = fast_move(2.0)
    t = J["time_s"]
    d = dr.Drive(gear_ratio=100, ratings=dr.Ratings(voltage_v=12.0))
    args = (t, J["phi1_rad"][:, None], J["phi1_rad_s"][:, None], J["phi1_rad_s2"][:, None], [d])
    load = np.zeros((t.size, 1))
    on = dr.simulate_drives(*args, joint_load=load, method="LSODA")
    off = dr.simulate_drives(*args, joint_load=load, method="LSODA", anti_windup=False)
    over_on = (on.position[:, 0] - 0.7).max()
    over_off = (off.position[:, 0] - 0.7).max()
    assert on.windup_frozen.any() and not off.windup_frozen.any()
    assert over_off > 0.01 and over_on < 0.5 * over_off, (over_on, over_off)


def test_bad_drive_inputs():
    t = np.arange(0, 1, 0.01)
    z = np.zeros((t.size, 1))
    with pytest.raises(MocapValueError, match="unknown ODE method 'rk4'"):
        dr.simulate_drives(t, z, z, z, [dr.Drive()], joint_load=z, method="rk4")
    with pytest.raises(MocapValueError, match="decoupled mode needs joint_load"):
        dr.simulate_drives(t, z, z, z, [dr.Drive()])
    bad = z.copy()
    bad[7] = np.nan
    with pytest.raises(MocapValueError, match="q_ref is NaN or inf at sample 7"):
        dr.simulate_drives(t, bad, z, z, [dr.Drive()], joint_load=z)
    with pytest.raises(MocapValueError, match="time must increase strictly"):
        dr.simulate_drives(t[::-1], z, z, z, [dr.Drive()], joint_load=z)


# --------------------------------------------------------------------------------------
# servo rate (mocap.servo): discrete PID, motor exact between updates
# --------------------------------------------------------------------------------------
from mocap.robot import servo  # noqa: E402


def servo_joint(drive, period_s, *, anti_windup=True):
    m, p = drive.motor, drive.pid
    return servo.ServoJoint(k=m.torque_constant_nm_a, R=m.resistance_ohm, La=m.inductance_h, Jm=m.rotor_inertia_kgm2,
                            b=m.viscous_friction_nms_rad, N=drive.gear_ratio, kp=p.kp_v_rad, inv_ti=1 / p.ti_s,
                            td=p.td_s, tf=p.derivative_filter_s, umax=drive.ratings.voltage_v,
                            anti_windup=anti_windup, period_s=period_s)


def test_servo_motor_step_is_the_exact_solution():
    """Φ, Γ of one period equal an accurate integration of eqs 8-9 under a held voltage and a
    load ramp (independent route: solve_ivp at rtol 1e-11)."""
    from scipy.integrate import solve_ivp

    N, Ts, U, tau0, slope = 100.0, 1e-3, 7.0, 0.05, 30.0
    k, R, L, J, b = 0.06, 0.8, 1.2e-3, 4e-5, 1e-5
    Phi, Gu, Gt, Gd = servo.discretise_motor(k=k, R=R, La=L, Jm=J, b=b, N=N, period_s=Ts)
    x0 = np.array([0.01, 0.2, 0.3])

    def rhs(tt, x):
        w, i = N * x[1], x[2]
        dw, di = dr.motor_derivatives(MOTOR, w, i, U, tau0 + slope * tt)
        return [x[1], dw / N, di]

    sol = solve_ivp(rhs, (0, Ts), x0, rtol=1e-11, atol=1e-14, method="DOP853")
    np.testing.assert_allclose(Phi @ x0 + Gu * U + Gt * tau0 + Gd * slope, sol.y[:, -1], rtol=1e-8, atol=1e-12)


def reference_rows(t, q, v, load, ticks):
    qt, vt = servo.hermite_at(t, q[:, None], v[:, None], ticks)
    lt, st = servo.linear_at(t, load[:, None], ticks)
    return np.column_stack([qt, vt, lt, st])


@pytest.mark.parametrize("voltage", [24.0, 12.0])
def test_servo_lifted_recursion_equals_the_per_tick_loop(voltage):
    """The fast path (loop lifted to the sample rate, lfilter in modal coordinates, per-tick
    loop only where clamped) against stepping every tick: the same equations to rounding."""
    J = fast_move(1.5)
    t = J["time_s"]
    q, v = J["phi1_rad"], J["phi1_rad_s"]
    load = 0.01 * np.sin(3 * t)  # N·m at the motor shaft, exercises the first-order hold
    d = dr.Drive(gear_ratio=100, ratings=dr.Ratings(voltage_v=voltage), pid=dr.PidGains(derivative_filter_s=1e-3))
    Ts, m, ticks = servo.servo_grid(t, 1000.0)
    assert m == 10 and Ts == pytest.approx(1e-3)
    sj = servo_joint(d, Ts)
    assert sj.lift(m, 0.01)
    x0 = np.array([q[0], v[0], 0.0, 0.0, 0.0])
    Xf, Uf, Df, Ff = sj.run_lifted(x0, servo.interval_inputs(t, q, v, load))
    Xs, Us, Ds, Fs = (a[::m] for a in sj.run_ticks(x0, reference_rows(t, q, v, load, ticks)))
    scale = np.abs(Xs).max(axis=0) + 1e-30
    assert np.abs(Xf - Xs).max(axis=0) @ (1 / scale) < 1e-9
    np.testing.assert_allclose(Uf, Us, atol=1e-9 * voltage)
    np.testing.assert_array_equal(Ff, Fs)
    assert (np.abs(Ds) > voltage).any() == (voltage == 12.0)  # the 12 V case really saturates


def rk45_reference(robot, t, q, v, a):
    return dyn.simulate_robot_drives(robot, t, q, v, a, method="RK45", rtol=1e-9, atol_scale=1e-3)


def test_servo_agrees_with_rk45_on_a_smooth_reference(rcm_cfg):
    """§h.3 cosine ramp (peak lag 63 arcsec, peak current 0.31 A, peak voltage 1.8 V). At 1 kHz
    the servo run differs from the continuous RK45 one by 0.43 arcsec, 0.63 mA and 2.1 mV
    (measured); the differences are first order in the servo period (ZOH delay, forward-Euler
    integrator), so 4 kHz brings them down about fourfold."""
    robot = dyn.build_robot(rcm_cfg)
    t, q, v, a = cosine_ramp(4.0)
    ref = rk45_reference(robot, t, q, v, a)
    diffs = {}
    for rate in (1000.0, 4000.0):
        s = dyn.simulate_robot_drives(robot, t, q, v, a, method="servo", servo_rate_hz=rate)
        assert s.servo_rate_hz == rate and s.method == "servo"
        diffs[rate] = (np.abs(s.position - ref.position)[:, 0].max() / ARCSEC,
                       np.abs(s.current_a - ref.current_a).max(), np.abs(s.voltage_v - ref.voltage_v).max())
    dq, di, du = diffs[1000.0]
    assert dq < 1.0 and di < 1e-3 and du < 5e-3, diffs
    assert np.abs(ref.error[:, 0]).max() / ARCSEC > 50  # against a 63 arcsec lag, a 0.31 A current
    for one, four in zip(diffs[1000.0], diffs[4000.0]):
        assert four < 0.35 * one, diffs


def test_servo_agrees_with_rk45_when_the_drive_saturates(rcm_cfg):
    """12 V supply, φ1 0 → 0.7 rad in 0.4 s: the clamp is active in 21 % of the samples and
    the lag reaches 0.16 rad. At 1 kHz (measured): the same saturated samples, tracking error
    within 0.31 % of its peak, current within 0.069 A RMS (0.62 A at the clamp's switching
    instants, of 7.5 A), voltage within 0.040 V RMS (0.36 V peak, of 12 V)."""
    cfg = with_drives(rcm_cfg, voltage_v=12.0)
    robot = dyn.build_robot(cfg)
    J = fast_move(1.5)
    t = J["time_s"]
    cols = lambda sfx: np.c_[J["phi1_rad" + sfx], J["phi2_rad" + sfx], J["s3_m" + sfx]]  # noqa: E731
    q, v, a = cols(""), cols("_s"), cols("_s2")
    ref = rk45_reference(robot, t, q, v, a)
    s = dyn.simulate_robot_drives(robot, t, q, v, a, method="servo", servo_rate_hz=1000.0)
    assert ref.saturated[:, 0].mean() > 0.15
    np.testing.assert_array_equal(s.saturated, ref.saturated)
    rms = lambda x: np.sqrt(np.mean(x**2))  # noqa: E731
    assert np.abs(s.error - ref.error)[:, 0].max() < 0.01 * np.abs(ref.error[:, 0]).max()
    assert rms(s.current_a[:, 0] - ref.current_a[:, 0]) < 0.1
    assert rms(s.voltage_v[:, 0] - ref.voltage_v[:, 0]) < 0.06
    assert np.abs(s.voltage_v - ref.voltage_v).max() < 0.5
    assert s.windup_frozen[:, 0].any() and np.abs(s.voltage_v).max() <= 12.0


def test_servo_ramp_steady_state_is_closed_form():
    """Constant joint speed v and load τ: the loop (plant integrator + PID integral, type 2)
    settles with zero error, ω = N v, i = (b ω + τ/N)/k and U = R i + k ω (eqs 8-9 at rest)."""
    t = np.arange(0, 3.0001, 0.01)
    vel, tau, N = 0.5, 2.0, 100.0
    q = (vel * t)[:, None]
    d = dr.Drive(gear_ratio=N, efficiency=1.0)
    r = dr.simulate_drives(t, q, np.full_like(q, vel), np.zeros_like(q), [d], joint_load=np.full_like(q, tau),
                           method="servo")
    k, R, b = 0.06, 0.8, 1e-5
    w = N * vel
    i = (b * w + tau / N) / k
    assert r.current_a[-1, 0] == pytest.approx(i, rel=1e-9)
    assert r.voltage_v[-1, 0] == pytest.approx(R * i + k * w, rel=1e-9)
    assert abs(r.error[-1, 0]) < 1e-12
    assert r.motor_speed_rad_s[-1, 0] == pytest.approx(w, rel=1e-12)


def test_default_servo_rate_and_grid():
    assert servo.default_servo_rate([dr.Drive()]) == 1000.0  # L_a/R = 1.5 ms
    fast = dr.Drive(motor=dc.replace(MOTOR, inductance_h=0.3e-3))  # L_a/R = 0.375 ms
    assert servo.default_servo_rate([dr.Drive(), fast]) == pytest.approx(4000.0)
    t = np.arange(0, 1.0001, 0.01)
    for rate, m in ((1000.0, 10), (1500.0, 15), (1234.0, 13)):
        Ts, mm, ticks = servo.servo_grid(t, rate)
        assert mm == m and Ts == pytest.approx(0.01 / m) and ticks.size == 100 * m + 1
        np.testing.assert_allclose(ticks[::m], t, atol=1e-12)
    jitter = t + np.r_[0, np.random.default_rng(1).uniform(-2e-3, 2e-3, t.size - 2), 0]
    assert servo.servo_grid(jitter, 1000.0)[1] is None
    with pytest.raises(MocapValueError, match="servo_rate_hz must be"):
        servo.servo_grid(t, 0.0)


def test_times_read_back_from_a_csv_keep_the_uniform_grid(rcm_cfg):
    """At 120 Hz the 9-digit time_s of joints.csv is off the grid by ~1e-8 s: `mocap dynamics`
    on the file must simulate what the pipeline simulates on the exact times (same servo
    grid, the lifted path) and accept the smoothed reference."""
    import io

    import pandas as pd

    from mocap.io.tables import csv_bytes

    t = np.arange(7201) / 120.0                                 # one minute
    A, w = np.radians(20) / 2, 2 * np.pi * 0.25
    z = np.zeros_like(t)
    exact = pd.DataFrame({"frame": np.arange(t.size), "time_s": t, "phi1_rad": A * (1 - np.cos(w * t)),
                          "phi1_rad_s": A * w * np.sin(w * t), "phi1_rad_s2": A * w * w * np.cos(w * t),
                          "phi2_rad": z, "phi2_rad_s": z, "phi2_rad_s2": z, "s3_m": z + 0.1, "s3_m_s": z, "s3_m_s2": z})
    written = pd.read_csv(io.BytesIO(csv_bytes(exact)))
    assert 0 < np.abs(written.time_s - t).max() < 1e-7          # the rounding this is about
    runs = [dyn.run_dynamics(table, rcm_cfg) for table in (exact, written)]
    assert [r[2]["solver"]["servo_rate_hz"] for r in runs] == [1080.0, 1080.0]   # 9 ticks per frame in both
    np.testing.assert_allclose(runs[1][1]["phi1_current_a"], runs[0][1]["phi1_current_a"], atol=1e-6)
    for table in (exact, written):
        dyn.run_dynamics(table, rcm_cfg, reference="smoothed", simulate=False)
    jitter = t + np.r_[0, np.random.default_rng(3).uniform(-0.05, 0.05, t.size - 2), 0] / 120   # 5 % of a step
    assert servo.servo_grid(jitter, 1000.0)[1] is None        # real jitter still takes the per-tick path


@pytest.mark.parametrize("t0", [0.0, 0.123456789, 37.1234567])
def test_rounded_times_keep_a_whole_number_of_periods_per_frame(t0):
    """100 Hz times written to 9 digits from an offset clock: 1000 Hz is 10 periods per frame,
    not 11 (the mean step read back can be a hair above 0.01 s)."""
    t = np.array([float("%.9g" % (t0 + k / 100)) for k in range(1000)])
    Ts, m, _ = servo.servo_grid(t, 1000.0)
    assert m == 10 and 1.0 / Ts == pytest.approx(1000.0, rel=1e-6)


def test_a_servo_rate_that_is_rounded_to_whole_periods_per_frame_is_said(rcm_cfg):
    t = np.arange(201) / 100.0
    z = np.zeros_like(t)
    joints = {"time_s": t, "phi1_rad": 0.1 * t, "phi1_rad_s": z + 0.1, "phi1_rad_s2": z, "phi2_rad": z,
              "phi2_rad_s": z, "phi2_rad_s2": z, "s3_m": z + 0.1, "s3_m_s": z, "s3_m_s2": z}
    with pytest.warns(MocapWarning, match="servo_rate_hz = 1234 simulated at 1300 Hz"):
        _, _, summary = dyn.run_dynamics(joints, rcm_cfg, servo_rate_hz=1234.0)
    assert summary["solver"]["servo_rate_hz"] == pytest.approx(1300.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # a rate that fits, and the default: no warning
        dyn.run_dynamics(joints, rcm_cfg, servo_rate_hz=2000.0)
        dyn.run_dynamics(joints, rcm_cfg)


def test_servo_on_non_uniform_samples_agrees_with_rk45(rcm_cfg):
    """Jittered sample times: every tick is stepped and outputs interpolated between ticks."""
    robot = dyn.build_robot(rcm_cfg)
    t0, *_ = cosine_ramp(2.0)
    t = t0 + np.r_[0, np.random.default_rng(2).uniform(-2e-3, 2e-3, t0.size - 2), 0]
    A, w = np.radians(20) / 2, 2 * np.pi * 0.25
    z = np.zeros_like(t)
    q = np.c_[A * (1 - np.cos(w * t)), z, z + 0.1]
    v = np.c_[A * w * np.sin(w * t), z, z]
    a = np.c_[A * w * w * np.cos(w * t), z, z]
    ref = rk45_reference(robot, t, q, v, a)
    s = dyn.simulate_robot_drives(robot, t, q, v, a, method="servo", servo_rate_hz=1000.0)
    assert np.abs(s.position - ref.position)[:, 0].max() / ARCSEC < 1.0
    assert np.abs(s.current_a - ref.current_a).max() < 2e-3


def test_servo_is_decoupled_only():
    t = np.arange(0, 1, 0.01)
    z = np.zeros((t.size, 1))
    with pytest.raises(MocapValueError, match="method 'servo' simulates the decoupled drives"):
        dr.simulate_drives(t, z, z, z, [dr.Drive()], mode="coupled", plant=lambda *a: np.zeros(1))


def test_smoothed_reference_is_a_local_cubic_and_removes_fdm_noise(rcm_cfg):
    """A cubic is reproduced exactly with its derivatives; on a noisy 0.5 Hz motion the
    reference's q'' noise drops by more than 10x while the motion itself passes (1e-3 rad),
    and with it the sample-to-sample roughness (RMS second difference) of the joint torque
    (measured 70x less) and of the drive voltage (7x) that the noise caused."""
    t = np.arange(0, 4.0001, 0.01)
    cubic = np.c_[0.1 + 0.2 * t - 0.05 * t**2 + 0.01 * t**3]
    q, v, a = dyn.smoothed_reference(t, cubic)
    np.testing.assert_allclose(q, cubic, atol=1e-12)
    np.testing.assert_allclose(v[:, 0], 0.2 - 0.1 * t + 0.03 * t**2, atol=1e-10)
    np.testing.assert_allclose(a[:, 0], -0.1 + 0.06 * t, atol=1e-8)
    J = rcm_trajectory_noisy(t)
    clean = 0.3 * np.sin(np.pi * t)
    q, v, a = dyn.smoothed_reference(t, np.c_[J["phi1_rad"]])
    assert np.abs(q[:, 0] - clean).max() < 1e-3
    raw_noise = np.std(J["phi1_rad_s2"] + 0.3 * np.pi**2 * np.sin(np.pi * t))
    smooth_noise = np.std(a[:, 0] + 0.3 * np.pi**2 * np.sin(np.pi * t))
    assert smooth_noise < raw_noise / 10, (smooth_noise, raw_noise)
    import pandas as pd

    rough = {}
    for ref in ("samples", "smoothed"):
        torques, motors, summary = dyn.run_dynamics(pd.DataFrame(J), rcm_cfg, reference=ref)
        rough[ref] = [np.std(np.diff(x.to_numpy(), 2)) for x in (torques.tau_phi1_nm, motors.phi1_voltage_v)]
        assert summary["reference"] == ref
    assert rough["smoothed"][0] < 0.05 * rough["samples"][0], rough
    assert rough["smoothed"][1] < 0.25 * rough["samples"][1], rough


def rcm_trajectory_noisy(t, sigma=2e-5):
    """φ1 = 0.3 sin(π t) plus white noise (rad), derivatives by central differences (as joints.csv)."""
    rng = np.random.default_rng(5)
    q1 = 0.3 * np.sin(np.pi * t) + rng.normal(0, sigma, t.size)
    v1 = np.gradient(q1, t)
    a1 = np.r_[0, (q1[2:] - 2 * q1[1:-1] + q1[:-2]) / 0.01**2, 0]
    a1[0], a1[-1] = a1[1], a1[-2]
    z = np.zeros_like(t)
    return {"time_s": t, "phi1_rad": q1, "phi1_rad_s": v1, "phi1_rad_s2": a1, "phi2_rad": z, "phi2_rad_s": z,
            "phi2_rad_s2": z, "s3_m": z + 0.1, "s3_m_s": z, "s3_m_s2": z}
