"""First-order uncertainty of the joint loads, the drives' currents and voltages and their
peak / RMS figures (docs/uncertainty.md, "Dynamics").

The inputs are the joint trajectories' errors ``δx_t = (δq_t, δq'_t, δq''_t)`` (3n per sample)
with their covariance ``Σ_x,t`` (3n x 3n). The loads are differentiable in x, and linear in
the accelerations:

    δτ_t = ∂τ/∂q δq + ∂τ/∂q' δq' + M(q) δq''          (pinocchio.computeRNEADerivatives)
    δg_t = ∂g/∂q δq                                    (computeGeneralizedGravityDerivatives)

so ``Var τ_t = G_t Σ_x,t G_tᵀ`` with ``G_t = [∂τ/∂q, ∂τ/∂q', M]``. The drive currents and
voltages follow the quasi-static inverse of the drive (the motor tracking its reference):
``i = (τ_L + b ω + J_m ω')/k`` with ``ω = N q'``, ``τ_L = τ f / N`` (f the gear's efficiency
factor in the power's direction, as the simulation blends it) and ``U = R i + k ω``.

Pure numerics: arrays in, arrays out.
"""

from __future__ import annotations

import functools

import numpy as np

from mocap.core.errors import MocapValueError


def load_jacobians(robot, q, v, a):
    """Jacobians of the full and the gravity-only joint loads along a trajectory.

    Parameters
    ----------
    robot : mocap.robot.dynamics.RobotModel
    q, v, a : array_like, shape (T, n)

    Returns
    -------
    G : ndarray, shape (T, n, 3n)
        ``[∂τ/∂q, ∂τ/∂q', ∂τ/∂q'' = M(q)]`` (N·m or N per rad, m, rad/s ...).
    G_gravity : ndarray, shape (T, n, 3n)
        ``[∂g/∂q, 0, 0]``.
    """
    import pinocchio as pin

    q, v, a = (np.ascontiguousarray(np.atleast_2d(np.asarray(x, dtype=float))) for x in (q, v, a))
    T, n = q.shape
    if n != robot.nv:
        raise MocapValueError(f"expected {robot.nv} joints, got {n}")
    m, d = robot.model, robot.data
    rnea_d, grav_d = pin.computeRNEADerivatives, pin.computeGeneralizedGravityDerivatives
    G = np.empty((T, n, 3 * n))
    Gq, Gv, Ga = G[:, :, :n], G[:, :, n:2 * n], G[:, :, 2 * n:]
    for k in range(T):                         # (views into G: one copy per block and frame)
        Gq[k], Gv[k], Ga[k] = rnea_d(m, d, q[k], v[k], a[k])
    M = Ga
    lower = np.tril_indices(n, -1)
    M[:, lower[0], lower[1]] = M[:, lower[1], lower[0]]              # pinocchio fills M's upper triangle
    Gg = np.zeros((T, n, 3 * n))
    Gg_q = Gg[:, :, :n]
    for k in range(T):
        Gg_q[k] = grav_d(m, d, q[k])
    return G, Gg


def quadratic_variance(G, cov) -> np.ndarray:
    """``diag(G Σ Gᵀ)`` per sample: (T, m) from G (T, m, p) and Σ (T, p, p)."""
    G = np.asarray(G, dtype=float)
    return np.einsum("tij,tij->ti", G @ np.asarray(cov, dtype=float), G)


def drive_gradients(G, v, tau, drives, actuated):
    """Gradients of the actuated drives' current and voltage w.r.t. ``x = (q, q', q'')``.

    Quasi-static inverse of the drive (the motor follows its reference):
    ``i = (f τ/N + b N q' + J_m N q'')/k`` and ``U = R i + k N q'``, with
    ``f = η^(-tanh(P/P0))`` the gear's efficiency factor for the reference power
    ``P = τ q'`` as in the simulation (held fixed: its own derivative is a step at velocity
    reversals, where it has no first-order meaning). The armature inductance's ``L di/dt``
    is left out (``L/R`` is far below the period of what the 5 Hz band leaves).

    Parameters
    ----------
    G : ndarray, shape (T, n, 3n)
        :func:`load_jacobians` (full loads).
    v, tau : ndarray, shape (T, n)
        Joint velocities and loads along the reference.
    drives : sequence of mocap.core.robots.Drive
        One per actuated joint.
    actuated : sequence of int
        Their joint indices.

    Returns
    -------
    current, voltage : ndarray, shape (T, n_act, 3n)
        A / (unit of x) and V / (unit of x).
    """
    from mocap.robot.drives import EFFICIENCY_BLEND_W

    T, n, p = G.shape
    cur = np.zeros((T, len(actuated), p))
    volt = np.zeros_like(cur)
    for c, (j, d) in enumerate(zip(actuated, drives)):
        mo, N = d.motor, float(d.gear_ratio)
        k = mo.torque_constant_nm_a
        f = np.exp(-np.log(d.efficiency) * np.tanh(tau[:, j] * v[:, j] / EFFICIENCY_BLEND_W))
        cur[:, c] = (f / (N * k))[:, None] * G[:, j]
        cur[:, c, n + j] += mo.viscous_friction_nms_rad * N / k
        cur[:, c, 2 * n + j] += mo.rotor_inertia_kgm2 * N / k
        volt[:, c] = mo.resistance_ohm * cur[:, c]
        volt[:, c, n + j] += k * N
    return cur, volt


def peak_rms_sd(values, sd, *, gradients=None, noise=None, systematic=None, trocar=None, rms=True):
    """First-order SDs of ``peak = max_t |y_t|`` and ``rms = √(mean y_t²)`` of one signal.

    **Peak**: the SD of y at the sample of the peak. For a unique maximum of a smooth signal
    the maximum moves to first order as the value at its argument does (the envelope
    theorem: the shift of the argument changes the value only to second order), so this is
    the first-order SD of the peak itself. Where other samples come close to the peak value
    (within about 2 SD) the maximum over them has a smaller SD and a bias upwards, so the
    figure is then an upper bound.

    **RMS**: ``∂rms/∂y_t = w_t = y_t / (T rms)`` and ``δy_t = Σ_b g_b,t · δx_b,t`` over the
    blocks b = q, q', q''. The noise of the joints is that of the markers through the
    composite kernels: ``δx_b = h_b * ε`` with ε white of covariance ``Σ_ε,t`` (per sample,
    across the joints), so ``δrms = Σ_s ε_sᵀ c_s`` with ``c_s = Σ_b Σ_j h_b,j w_{s+j} g_b,s+j``
    and ``Var_noise = Σ_s c_sᵀ Σ_ε,s c_s``: the correlations in time within and between
    q, q' and q'' come with it. Errors constant in time add ``(Σ_t w_t ∂y_t/∂e)² Var(e)``:
    the calibration's error of q (per joint, taken independent across joints) and the
    trocar's error (one 3-vector, entering s3, s3', s3'' as ``−u·δC, −u'·δC, −u''·δC``).
    Without ``noise`` the RMS SD is None (independent samples would understate it).

    Parameters
    ----------
    values : ndarray, shape (T,)
    sd : ndarray, shape (T,)
        Per-sample SDs (NaN where unknown).
    gradients : ndarray, shape (T, 3n), optional
        ``∂y_t/∂x_t``, x = (q, q', q'').
    noise : tuple (kernels, white_cov), optional
        The three composite kernels (position, velocity, acceleration; centred, odd length)
        and ``Σ_ε`` (T, n, n).
    systematic : ndarray, shape (T, n), optional
        SDs of the constant-in-time error of q per joint.
    trocar : tuple (gradients, cov), optional
        ``∂x_b,s3/∂C`` (3, T, 3) for b = q, q', q'' and the trocar's covariance (3, 3).
    rms : bool
        False: the peak's SD only (the RMS SD is returned as None).

    Returns
    -------
    peak_sd, rms_sd : float or None
    """
    y = np.asarray(values, dtype=float)
    sd = np.asarray(sd, dtype=float)
    k = int(np.argmax(np.abs(y)))
    peak_sd = float(sd[k]) if np.isfinite(sd[k]) else None
    if not rms or gradients is None or noise is None:
        return peak_sd, None
    T = y.size
    rms = float(np.sqrt(np.mean(y * y)))
    if not rms > 0:
        return peak_sd, None
    w = y / (T * rms)
    n = gradients.shape[1] // 3
    kernels, white = noise
    wg = np.nan_to_num(w[:, None] * gradients)                                  # (T, 3n)
    c = kernel_correlation(wg.reshape(T, 3, n), kernels)
    white = _finite(white)
    var = float(np.einsum("ti,ti->", c, np.einsum("tij,tj->ti", white, c)))     # two operands: no BLAS threads
    if systematic is not None:
        var += float(np.sum(np.einsum("ti,ti->i", wg[:, :n], _finite(systematic)) ** 2))
    if trocar is not None:
        tg, tcov = trocar
        tg = _finite(tg)
        s3 = n - 1
        d = sum(np.einsum("t,tk->k", wg[:, b * n + s3], tg[b]) for b in range(3))
        var += float(d @ np.asarray(tcov, dtype=float) @ d)
    return peak_sd, float(np.sqrt(max(var, 0.0)))


def finite_figure_inputs(noise, systematic, trocar):
    """:func:`peak_rms_sd`'s ``noise``, ``systematic`` and ``trocar`` with NaN (unknown)
    replaced by 0, as it takes them: made once per trial, so that its dozen calls on the
    same (T, n, n) arrays do not each copy them again. None stays None."""
    if noise is not None:
        noise = (noise[0], np.nan_to_num(np.asarray(noise[1], dtype=float)))
    if systematic is not None:
        systematic = np.nan_to_num(np.asarray(systematic, dtype=float))
    if trocar is not None:
        trocar = (np.nan_to_num(np.asarray(trocar[0], dtype=float)), trocar[1])
    return noise, systematic, trocar


def _finite(x) -> np.ndarray:
    """``np.nan_to_num(x)`` as float (NaN -> 0), without the copy when x is already finite."""
    x = np.asarray(x, dtype=float)
    return x if np.isfinite(x).all() else np.nan_to_num(x)


def kernel_correlation(x, kernels) -> np.ndarray:
    """``c_s = Σ_b Σ_j h_b,j x_b,s+j``: each block correlated with its kernel, summed (T, n).

    The sum over the blocks is taken in the frequency domain, so one inverse FFT serves them
    all (direct correlation with kernels of a few hundred taps is ten times slower on a long
    trial).

    Parameters
    ----------
    x : ndarray, shape (T, B, n)
        B blocks of n signals.
    kernels : sequence of B ndarrays, odd lengths
        Centred kernels (index len // 2 is lag 0); zero beyond the trial's ends.
    """
    from scipy import fft

    T, B, n = x.shape
    hs = [np.asarray(h, dtype=float) for h in kernels]
    half = max(len(h) // 2 for h in hs)
    size = fft.next_fast_len(T + 2 * half, real=True)
    acc = 0.0
    for b, h in enumerate(hs):
        acc = acc + fft.rfft(x[:, b], size, axis=0) * _reversed_kernel_spectrum(h.tobytes(), half, size)[:, None]
    return fft.irfft(acc, size, axis=0)[half:half + T]


@functools.lru_cache(maxsize=16)
def _reversed_kernel_spectrum(kernel: bytes, half: int, size: int) -> np.ndarray:
    """rfft (size) of a centred kernel (float64 bytes) padded to ``2 half + 1`` taps and
    reversed (correlation = convolution with the reversed kernel; shift by half for lag 0).
    The same few kernels serve every figure of a trial: made once (read-only)."""
    from scipy import fft

    h = np.frombuffer(kernel, dtype=float)
    hb = np.zeros(2 * half + 1)
    hb[half - len(h) // 2:half + len(h) // 2 + 1] = h
    spec = fft.rfft(hb[::-1], size)
    spec.setflags(write=False)
    return spec


def diagonal_covariance(sd_q, sd_v, sd_a) -> np.ndarray:
    """Σ_x (T, 3n, 3n) from per-sample SDs alone (every error independent of the others)."""
    s = np.concatenate([np.asarray(x, dtype=float) for x in (sd_q, sd_v, sd_a)], axis=1)
    T, p = s.shape
    cov = np.zeros((T, p, p))
    cov[:, np.arange(p), np.arange(p)] = s * s
    return cov


def load_standard_deviations(robot, q, v, a, cov):
    """Per-sample SDs of the full and gravity-only loads and their Jacobians.

    Parameters
    ----------
    robot : mocap.robot.dynamics.RobotModel
    q, v, a : ndarray, shape (T, n)
    cov : ndarray, shape (T, 3n, 3n)
        Covariance of ``(q, q', q'')`` per sample (NaN where unknown).

    Returns
    -------
    sd, sd_gravity : ndarray, shape (T, n)
        N·m or N; NaN where the covariance is.
    G, G_gravity : ndarray, shape (T, n, 3n)
        :func:`load_jacobians`.
    """
    G, Gg = load_jacobians(robot, q, v, a)
    n = G.shape[1]
    out = []
    # the gravity-only loads depend on q alone: only the q block of Σ enters
    for J, S in ((G, cov), (Gg[:, :, :n], cov[:, :n, :n])):
        var = quadratic_variance(J, S)
        with np.errstate(invalid="ignore"):
            out.append(np.sqrt(np.where(var >= 0, var, np.nan)))
    return out[0], out[1], G, Gg
