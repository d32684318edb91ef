"""Drive sizing from joint motions: motor operating points and the checks of a drive.

Equations (docs/study.md, docs/equations.md §s), per sample, with N the gear ratio (motor
rad per joint rad, or per joint metre), η the gear efficiency, J the rotor inertia, b the
viscous friction, k the torque constant and R the armature resistance::

    ω   = N q̇                          motor speed (rad/s)
    τ_m = load / (N η) + J N q̈         motor torque (N·m)
    i   = (τ_m + b ω) / k              armature current (A)
    U   = R i + k ω                    armature voltage (V); the inductance is neglected

The inductance term ``L di/dt`` is left out: at the joint motions of surgery (a few Hz)
it is below a percent of ``R i`` for servo motors (``L/R`` of about a millisecond). The
load is divided by η whatever the direction of the power: a conservative choice (a
back-driven gear would need ``load · η / N``).
"""

from __future__ import annotations

import math

import numpy as np

from mocap.core.errors import MocapValueError

#: The checks of a drive, in study.json's order: name -> (the figure, the rating compared).
CHECKS = {
    "peak_torque": ("peak |τ_m| (N·m)", "peak_torque_nm"),
    "rms_torque": ("largest RMS τ_m over a trial (N·m)", "continuous_torque_nm"),
    "window_rms_torque": ("largest RMS τ_m over a sliding window (N·m)", "continuous_torque_nm"),
    "speed": ("peak |ω| (rad/s)", "max_speed_rad_s"),
    "voltage": ("peak |U| (V)", "voltage_v"),
}

#: Default length of the sliding window of the thermal check (s).
WINDOW_S = 30.0


def motor_operating_points(load, velocity, acceleration, drive):
    """Motor speed, torque, current and voltage of a drive following joint motions.

    Parameters
    ----------
    load : array_like, shape (n,)
        Joint torque (N·m, revolute) or force (N, prismatic) of the inverse dynamics.
    velocity, acceleration : array_like, shape (n,)
        Joint rate (rad/s or m/s) and acceleration (rad/s² or m/s²) at the same samples.
    drive : mocap.core.robots.Drive
        Gear ratio and efficiency, motor constants.

    Returns
    -------
    dict of ndarray, shape (n,)
        ``speed_rad_s`` (ω), ``torque_nm`` (τ_m), ``current_a`` (i), ``voltage_v`` (U).
    """
    n_ratio, eta, m = drive.gear_ratio, drive.efficiency, drive.motor
    omega = n_ratio * np.asarray(velocity, dtype=float)
    tau = np.asarray(load, dtype=float) / (n_ratio * eta) + m.rotor_inertia_kgm2 * n_ratio * np.asarray(acceleration, dtype=float)
    current = (tau + m.viscous_friction_nms_rad * omega) / m.torque_constant_nm_a
    voltage = m.resistance_ohm * current + m.torque_constant_nm_a * omega
    return {"speed_rad_s": omega, "torque_nm": tau, "current_a": current, "voltage_v": voltage}


def motor_torque_sd(load_sd, acceleration_sd, drive):
    """First-order SD of τ_m from the SDs of the load and of the acceleration (independent).

    Parameters
    ----------
    load_sd, acceleration_sd : array_like, shape (n,)
        1σ of the load (N·m or N) and of the joint acceleration; NaN where unknown.
    drive : mocap.core.robots.Drive

    Returns
    -------
    ndarray, shape (n,)
        ``sqrt((σ_load / (N η))² + (J N σ_q̈)²)`` (N·m).
    """
    n_ratio = drive.gear_ratio
    a = np.asarray(load_sd, dtype=float) * (1.0 / (n_ratio * drive.efficiency))
    b = np.asarray(acceleration_sd, dtype=float) * (drive.motor.rotor_inertia_kgm2 * n_ratio)
    # sqrt(a² + b²) in place: np.hypot's overflow guard cost 8 ns a sample (a study's millions)
    np.multiply(a, a, out=a)
    np.multiply(b, b, out=b)
    np.add(a, b, out=a)
    return np.sqrt(a, out=a)


def trial_rms(values) -> float:
    """Root mean square of ``values`` (shape (n,)); NaN when empty."""
    v = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(v * v))) if v.size else math.nan


def window_sums(products, frames, rate_hz: float, window_s: float):
    """Sums of sample values over windows of ``window_s`` seconds sliding frame by frame.

    The samples are those given (the measured ones of a trial), placed by their frame
    numbers on the trial's grid; a window counts only when at least half its frames hold a
    sample. A trial shorter than the window is one window, the whole trial.

    Parameters
    ----------
    products : sequence of array_like, shape (n,) each
        The values to sum (squares, or products of two signals).
    frames : array_like of int, shape (n,)
        Sample indices, increasing.
    rate_hz : float
        The trial's sample rate.
    window_s : float
        Window length (s), > 0.

    Returns
    -------
    sums : list of ndarray, shape (m,)
        Per product, its sum over each counted window.
    counts : ndarray, shape (m,)
        Samples in each counted window.
    starts : ndarray of int, shape (m,)
        First frame of each counted window.
    """
    f = np.asarray(frames, dtype=np.int64)
    if f.size == 0:
        return [np.empty(0) for _ in products], np.empty(0), np.empty(0, dtype=np.int64)
    if np.any(np.diff(f) <= 0):
        raise MocapValueError("window_sums: the frames must increase")
    f0 = int(f[0])
    span = int(f[-1]) - f0 + 1
    w = max(1, int(round(window_s * rate_hz)))
    if w >= span:
        return ([np.array([np.sum(np.asarray(p, dtype=float))]) for p in products], np.array([float(f.size)]),
                np.array([f0]))
    idx = f - f0 + 1
    cnt = np.zeros(span + 1)
    cnt[idx] = 1.0                          # one sample per frame
    cnt = np.cumsum(cnt)
    c = cnt[w:] - cnt[:-w]
    ok = c >= 0.5 * w
    sums = []
    for p in products:
        acc = np.zeros(span + 1)
        acc[idx] = p
        acc = np.cumsum(acc)
        sums.append((acc[w:] - acc[:-w])[ok])
    return sums, c[ok], f0 + np.flatnonzero(ok)


def window_rms(values, frames, rate_hz: float, window_s: float):
    """Largest RMS of ``values`` over a window of ``window_s`` seconds sliding frame by frame
    (the windows of :func:`window_sums`).

    Parameters
    ----------
    values : array_like, shape (n,)
    frames : array_like of int, shape (n,)
        Sample indices, increasing.
    rate_hz, window_s : float

    Returns
    -------
    rms : float
        NaN when no window counts.
    start_frame : int or None
        First frame of the window that gives it.
    """
    v = np.asarray(values, dtype=float)
    (s,), c, starts = window_sums([v * v], frames, rate_hz, window_s)
    return largest_window_rms(s, c, starts)


def largest_window_rms(sum_sq, counts, starts):
    """``(rms, start_frame)`` of the window with the largest mean square ``sum_sq / counts``;
    ``(nan, None)`` without windows."""
    if not len(counts):
        return math.nan, None
    ms = np.maximum(sum_sq / counts, 0.0)
    k = int(np.argmax(ms))
    return float(np.sqrt(ms[k])), int(starts[k])


def check_drive(figures: dict, ratings) -> dict:
    """Pass/fail and margins of a drive's figures against its ratings.

    Parameters
    ----------
    figures : dict
        ``peak_torque``, ``rms_torque``, ``window_rms_torque``, ``speed``, ``voltage``: the
        study's figures of the drive (:data:`CHECKS`).
    ratings : mocap.core.robots.Ratings

    Returns
    -------
    dict
        ``pass`` (bool), ``fails`` (the checks failed, in :data:`CHECKS` order) and
        ``margins``: per check ``1 − figure / rating`` (the share of the rating left; < 0
        fails; NaN figures count as passing with no margin).
    """
    margins, fails = {}, []
    for name, (_, rating_name) in CHECKS.items():
        rating = float(getattr(ratings, rating_name))
        x = figures.get(name, math.nan)
        if x is None or not math.isfinite(x):
            margins[name] = math.nan
            continue
        margins[name] = 1.0 - x / rating
        if x > rating:
            fails.append(name)
    return {"pass": not fails, "fails": fails, "margins": margins}


def joint_side_envelope(drive, joint_speed):
    """A drive's torque–speed limits seen at the joint (the rotor inertia term left out).

    Parameters
    ----------
    drive : mocap.core.robots.Drive
    joint_speed : array_like, shape (m,)
        |q̇| values (rad/s or m/s), >= 0.

    Returns
    -------
    dict of ndarray, shape (m,)
        ``peak`` and ``continuous``: N η τ_peak and N η τ_cont (constant); ``voltage``: the
        load at which ``U`` reaches the rated voltage at that speed,
        ``N η (k (V − k N q̇) / R − b N q̇)`` (may go below 0); and ``max_speed`` (a scalar
        in the dict): ω_max / N.
    """
    n_ratio, eta, m, r = drive.gear_ratio, drive.efficiency, drive.motor, drive.ratings
    qd = np.asarray(joint_speed, dtype=float)
    omega = n_ratio * qd
    volt = n_ratio * eta * (m.torque_constant_nm_a * (r.voltage_v - m.torque_constant_nm_a * omega) / m.resistance_ohm
                            - m.viscous_friction_nms_rad * omega)
    return {"peak": np.full_like(qd, n_ratio * eta * r.peak_torque_nm),
            "continuous": np.full_like(qd, n_ratio * eta * r.continuous_torque_nm),
            "voltage": volt, "max_speed": r.max_speed_rad_s / n_ratio}
