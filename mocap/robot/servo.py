"""Drives simulated the way a digital servo runs them: a discrete PID at a fixed servo rate.

A real drive samples the motor angle once per servo period ``T_s``, computes the PID output
and holds that voltage until the next update; between two updates the motor (equations.md
§h.1) is a linear system with a constant voltage and a load that is linear in time (the
joint load is linear between the 100 Hz samples). So the motor is discretised **exactly**
by the matrix exponential of the augmented system (zero-order hold on U, first-order hold
on the load)::

    d/dt [q, v, i, U, τ_L, τ_L'] = M [q, v, i, U, τ_L, τ_L'],   [Φ Γ_U Γ_τ Γ_τ'] = top rows of expm(M T_s)

(q, v joint side; ``θ_m = N q``), and the controller runs once per tick k (§h.2)::

    e_k  = N (q_ref,k - q_k),        e'_k = N (v_ref,k - v_k)         (rates, as the continuous model)
    y_k  = α y_(k-1) + (1 - α) T_d e'_k,  α = exp(-T_s/T_f)          (filtered derivative, exact for a held e')
    u_k  = k_p (e_k + z_k/T_i + y_k),     U_k = clip(u_k, ±U_max)
    z_(k+1) = z_k + T_s e_k   unless frozen (|u_k| > U_max and e_k u_k > 0: clamping anti-windup)

Between saturation events the whole loop is linear and time-invariant, ``x_(k+1) = F x_k +
G r_k`` with ``x = [q, v, i, z, y_(k-1)]`` and ``r = [q_ref, v_ref, τ_L, τ_L']``; it is run in
modal coordinates (``F = V Λ V⁻¹``) as first-order recursions with
:func:`scipy.signal.lfilter`, chunk by chunk. Where the clamp is active a compact per-tick loop
of float arithmetic takes over until the demand has been back inside the supply for a few
ticks. Both paths implement the same equations (tested against each other).
"""

from __future__ import annotations

import math

import numpy as np

from mocap.core.errors import MocapValueError, OptionError

from ._common import uniform_step

#: Default servo rate (Hz): 1 kHz, raised to ``SERVO_TICKS_PER_TAU / (L_a/R)`` for a motor
#: whose electrical time constant is short (docs/dynamics.md: why).
DEFAULT_SERVO_RATE_HZ = 1000.0
SERVO_TICKS_PER_TAU = 1.5

#: Ticks the demand must stay inside the supply before the linear fast path resumes.
_SETTLE_TICKS = 16
_FIRST_CHUNK = 512     # sample intervals per chunk of the lifted loop, doubled while unclamped
_MAX_CHUNK = 1 << 16

#: Periods per frame within this fraction of a whole number are that number: a step read from
#: rounded times sits a hair off (100 Hz from an offset clock at 9 digits: 10.0000001 periods
#: at 1 kHz, which is 10, not 11).
_WHOLE_PERIODS_RTOL = 1e-3


def default_servo_rate(drives) -> float:
    """Servo rate (Hz) for a set of drives: 1 kHz, or faster when ``L_a/R`` is short.

    A servo period of at most ``(L_a/R) / 1.5`` keeps the current's response to one voltage
    step resolved by the loop (the shipped motors: L_a/R = 1.5 ms, so 1 kHz).
    """
    tau_e = min(d.motor.electrical_time_constant_s for d in drives)
    return float(max(DEFAULT_SERVO_RATE_HZ, math.ceil(SERVO_TICKS_PER_TAU / tau_e - 1e-6)))  # whole Hz


def servo_grid(time_s, rate_hz: float):
    """Servo period and tick times for a sampled run.

    Uniformly sampled runs get ``m = ceil(rate · h)`` ticks per sample interval h, so every
    sample time is a tick (outputs are exact); otherwise ``T_s = 1/rate`` and outputs are
    interpolated linearly between ticks.

    Returns
    -------
    period_s : float
    ticks_per_sample : int or None
        None for non-uniform sampling.
    tick_times_s : ndarray, shape (K,)
    """
    t = np.asarray(time_s, dtype=float)
    rate = float(rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise OptionError(f"servo_rate_hz must be a finite number > 0, got {rate_hz!r}")
    span = float(t[-1] - t[0])
    hu = uniform_step(t)
    if hu is not None:          # times as written to a CSV (rounded) still lie on the grid
        # Periods per frame, rounded up; a step taken from rounded times can sit a hair above
        # a whole number (10.0000001), which is that number, not the next.
        x = rate * hu
        m = max(1, round(x) if abs(x - round(x)) <= _WHOLE_PERIODS_RTOL * x else math.ceil(x))
        K = (t.size - 1) * m + 1
        return hu / m, m, t[0] + (hu / m) * np.arange(K)
    Ts = 1.0 / rate
    K = int(math.floor(span / Ts + 1e-9)) + 1
    ticks = t[0] + Ts * np.arange(K)
    if ticks[-1] < t[-1]:
        ticks = np.append(ticks, ticks[-1] + Ts)
    return Ts, None, ticks


def discretise_motor(*, k, R, La, Jm, b, N, period_s):
    """Exact discretisation of one geared motor over a servo period (joint-side q, v; current i).

    ``d/dt [q, v, i] = A [q, v, i] + B_U U + B_τ τ_L`` with the voltage held and the load at
    the motor shaft linear in time. Returns ``Φ (3, 3), Γ_U (3,), Γ_τ (3,), Γ_τ' (3,)``:
    ``x_(k+1) = Φ x_k + Γ_U U_k + Γ_τ τ_k + Γ_τ' τ'_k``.
    """
    from scipy.linalg import expm

    M = np.zeros((6, 6))
    M[0, 1] = 1.0
    M[1, 1], M[1, 2], M[1, 4] = -b / Jm, k / (Jm * N), -1.0 / (Jm * N)
    M[2, 1], M[2, 2], M[2, 3] = -k * N / La, -R / La, 1.0 / La
    M[4, 5] = 1.0  # τ_L' = slope, constant over the period
    E = expm(M * period_s)
    return E[:3, :3], E[:3, 3], E[:3, 4], E[:3, 5]


class ServoJoint:
    """Discrete closed loop of one drive: constants, linear-mode matrices and both simulators.

    Parameters are the joint's drive constants (SI) as in :class:`mocap.robot.drives._DriveBank`.
    """

    def __init__(self, *, k, R, La, Jm, b, N, kp, inv_ti, td, tf, umax, anti_windup, period_s):
        self.N, self.kp, self.inv_ti, self.umax = N, kp, inv_ti, umax
        self.anti_windup = bool(anti_windup)
        self.Ts = period_s
        self.alpha = math.exp(-period_s / tf) if tf > 0 else 0.0
        self.beta = (1.0 - self.alpha) * td
        self.Phi, self.Gu, self.Gt, self.Gtd = discretise_motor(k=k, R=R, La=La, Jm=Jm, b=b, N=N, period_s=period_s)
        a, be = self.alpha, self.beta
        self.Kx = kp * np.array([-N, -be * N, 0.0, inv_ti, a])
        self.Kr = kp * np.array([N, be * N, 0.0, 0.0])
        F = np.zeros((5, 5))
        G = np.zeros((5, 4))
        F[:3, :3] = self.Phi + np.outer(self.Gu, self.Kx[:3])
        F[:3, 3:] = np.outer(self.Gu, self.Kx[3:])
        G[:3] = np.outer(self.Gu, self.Kr)
        G[:3, 2] += self.Gt
        G[:3, 3] += self.Gtd
        F[3, 0], F[3, 3], G[3, 0] = -period_s * N, 1.0, period_s * N
        F[4, 1], F[4, 4], G[4, 1] = -be * N, a, be * N
        self.F, self.G = F, G
        self.lifted = False

    # ---- the loop lifted to the sample rate (uniform sampling, m ticks per sample) ----------
    def lift(self, ticks_per_sample: int, sample_period_s: float) -> bool:
        """Precompute the loop over one sample interval of m ticks.

        On each interval the reference is the cubic ``q_ref = c0 + c1 s + c2 s² + c3 s³``
        (s = l/m at tick l, ``v_ref = dq_ref/ds / h``) and the load ``τ = L0 + dL s``, so the
        inputs at tick l are ``r_l = E_l p`` with ``p = [c0, c1, c2, c3, L0, dL]``. Then
        ``x_l = A_l x_0 + B_l p``, the demand at tick l is ``D_x[l] x_0 + D_p[l] p`` and one
        interval is ``x_m = A_m x_0 + B_m p``: a recursion at the sample rate, run in modal
        coordinates with :func:`scipy.signal.lfilter`. Returns False (use the per-tick loop)
        when ``A_m`` is not safely diagonalisable.
        """
        m, h = int(ticks_per_sample), float(sample_period_s)
        sl = np.arange(m) / m
        E = np.zeros((m, 4, 6))
        E[:, 0, 0], E[:, 0, 1], E[:, 0, 2], E[:, 0, 3] = 1.0, sl, sl**2, sl**3
        E[:, 1, 1], E[:, 1, 2], E[:, 1, 3] = 1.0 / h, 2 * sl / h, 3 * sl**2 / h
        E[:, 2, 4], E[:, 2, 5], E[:, 3, 5] = 1.0, sl, 1.0 / h
        A, B = np.eye(5), np.zeros((5, 6))
        self.Al, self.Bl = np.empty((m, 5, 5)), np.empty((m, 5, 6))
        self.Dx, self.Dp = np.empty((m, 5)), np.empty((m, 6))
        for ll in range(m):
            self.Al[ll], self.Bl[ll] = A, B
            self.Dx[ll], self.Dp[ll] = self.Kx @ A, self.Kx @ B + self.Kr @ E[ll]
            A, B = self.F @ A, self.F @ B + self.G @ E[ll]
        self.E, self.m = E, m
        lam, V = np.linalg.eig(A)
        if not (np.all(np.abs(lam) < 1.0 + 1e-12) and np.linalg.cond(V) < 1e8):
            return False
        self.mu, self.V, self.Vinv = lam, V, np.linalg.inv(V)
        self.Bmod = self.Vinv @ B
        self.modes = _conjugate_representatives(lam)
        self.lifted = True
        return True

    def interval_chunk(self, x, P):
        """Unclamped loop over S intervals from state x: states at the interval starts (S, 5),
        the demand at every tick (S, m) and the state after the last interval."""
        from scipy.signal import lfilter

        S = P.shape[0]
        xi0 = self.Vinv @ x
        X = np.zeros((S, 5))
        last = np.zeros(5, dtype=complex)
        for j, partner in self.modes:
            mu, b = self.mu[j], self.Bmod[j]
            if partner is None:
                mu, u, z0 = mu.real, _tall(P, b.real), xi0[j].real
            else:
                u, z0 = _tall(P, b.real) + 1j * _tall(P, b.imag), xi0[j]
            nxt = lfilter([1.0], [1.0, -mu], u, zi=[mu * z0])[0]
            xi = np.empty(S, dtype=nxt.dtype)
            xi[0], xi[1:] = z0, nxt[:-1]
            w = 1.0 if partner is None else 2.0  # a pair contributes 2 Re(v ξ)
            X += np.multiply.outer(w * xi.real, self.V[:, j].real) - np.multiply.outer(w * xi.imag, self.V[:, j].imag) \
                if partner is not None else np.multiply.outer(xi, self.V[:, j].real)
            last[j] = nxt[-1]
            if partner is not None:
                last[partner] = np.conj(nxt[-1])
        demand = _tall(X, self.Dx.T) + _tall(P, self.Dp.T)
        return X, demand, (self.V @ last).real

    def run_lifted(self, x0, P):
        """Every tick of T - 1 sample intervals and the last sample (P: (T, 6), the last row an
        interval of which only tick 0 is used). Returns states (T, 5), U, demand and the
        anti-windup flag (T,) at the sample times."""
        T, m = P.shape[0], self.m
        K = (T - 1) * m + 1
        out = (np.empty((T, 5)), np.empty(T), np.empty(T), np.zeros(T, dtype=bool))
        X, U, dem, _ = out
        x = np.asarray(x0, dtype=float)
        s, chunk = 0, _FIRST_CHUNK
        while s < T:
            S = min(chunk, T - s)
            Xs, demand, last = self.interval_chunk(x, P[s:s + S])
            if s + S == T:
                demand[-1, 1:] = 0.0  # ticks beyond the last sample do not exist
            over = np.abs(demand) > self.umax
            if not over.any():
                X[s:s + S], U[s:s + S], dem[s:s + S] = Xs, demand[:, 0], demand[:, 0]
                s, x, chunk = s + S, last, min(2 * chunk, _MAX_CHUNK)
                continue
            js, jl = divmod(int(np.argmax(over.reshape(-1))), m)
            n_out = js + (jl > 0)  # interval starts before the first clamped tick
            X[s:s + n_out], U[s:s + n_out], dem[s:s + n_out] = Xs[:n_out], demand[:n_out, 0], demand[:n_out, 0]
            xt = self.Al[jl] @ Xs[js] + self.Bl[jl] @ P[s + js]
            k, x = self._step_lifted(xt, P, (s + js) * m + jl, K, out)
            if k >= K:
                break
            s, chunk = k // m, _FIRST_CHUNK
        return out

    def _step_lifted(self, x, P, k, K, out):
        """Per-tick loop from tick k until the demand has stayed inside the supply for a few
        ticks and a sample boundary is reached (or the run ends)."""
        m = self.m
        while k < K:
            ks = np.arange(k, min(k + 4096, K))
            si, li = np.divmod(ks, m)
            rows = np.einsum("kij,kj->ki", self.E[li], P[si])
            k, x, settled = self.step_ticks(x, rows, k, out, every=m, settle=_SETTLE_TICKS)
            if settled:
                break
        return k, x

    # ---- per tick (used where the clamp is active, and as the reference) -----------------
    def step_ticks(self, x, rows, start, out, *, every=1, settle=None):
        """Advance tick by tick from tick ``start`` (state x) over the input rows (L, 4).

        Writes the state, U, demand and anti-windup flag of ticks ``k`` with ``k % every == 0``
        into ``out[...][k // every]``. With ``settle``, stops once the demand has been inside
        the supply for ``settle`` ticks and the next tick is a multiple of ``every``.
        Returns ``(next_tick, state, settled)``.
        """
        (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = self.Phi.tolist()
        gu0, gu1, gu2 = self.Gu.tolist()
        gt0, gt1, gt2 = self.Gt.tolist()
        gd0, gd1, gd2 = self.Gtd.tolist()
        N, kp, iti, um, Ts, al, be = self.N, self.kp, self.inv_ti, self.umax, self.Ts, self.alpha, self.beta
        aw = self.anti_windup
        X, Uo, Do, Fo = out
        q, v, i, z, yp = (float(c) for c in x)
        inside, k = 0, start
        for qr, vr, tau, taud in rows.tolist():
            e = N * (qr - q)
            y = al * yp + be * N * (vr - v)
            dem = kp * (e + iti * z + y)
            U = um if dem > um else (-um if dem < -um else dem)
            frozen = aw and U != dem and e * dem > 0
            if k % every == 0:
                o = k // every
                X[o] = (q, v, i, z, yp)
                Uo[o], Do[o], Fo[o] = U, dem, frozen
            q, v, i = (p00 * q + p01 * v + p02 * i + gu0 * U + gt0 * tau + gd0 * taud,
                       p10 * q + p11 * v + p12 * i + gu1 * U + gt1 * tau + gd1 * taud,
                       p20 * q + p21 * v + p22 * i + gu2 * U + gt2 * tau + gd2 * taud)
            if not frozen:
                z += Ts * e
            yp = y
            k += 1
            inside = inside + 1 if U == dem else 0
            if settle is not None and inside >= settle and k % every == 0:
                return k, np.array([q, v, i, z, yp]), True
        return k, np.array([q, v, i, z, yp]), False

    def run_ticks(self, x0, rows):
        """Every tick stepped (the reference implementation): states, U, demand, frozen per tick."""
        K = rows.shape[0]
        out = (np.empty((K, 5)), np.empty(K), np.empty(K), np.zeros(K, dtype=bool))
        self.step_ticks(np.asarray(x0, dtype=float), rows, 0, out)
        return out


def _tall(a, b):
    """``a @ b`` for a tall, narrow ``a`` (S, k) without BLAS: multithreaded BLAS is slower
    than a plain loop for these shapes on a busy machine (measured 10x)."""
    return np.einsum("sk,k...->s...", a, b)


def _conjugate_representatives(lam):
    """``[(j, partner or None)]``: one index per real eigenvalue or complex-conjugate pair."""
    out, used = [], np.zeros(lam.size, dtype=bool)
    for j in range(lam.size):
        if used[j]:
            continue
        used[j] = True
        if abs(lam[j].imag) <= 1e-14 * max(1.0, abs(lam[j])):
            out.append((j, None))
            continue
        dist = np.where(used, np.inf, np.abs(lam - np.conj(lam[j])))
        partner = int(np.argmin(dist))
        used[partner] = True
        out.append((j, partner))
    return out


def interval_inputs(time_s, q, v, load):
    """Per sample interval, ``p = [c0, c1, c2, c3, L0, dL]`` of the Hermite reference and the
    linear load (see :meth:`ServoJoint.lift`), plus a last row holding the final sample.

    Parameters
    ----------
    time_s : ndarray, shape (T,)
        Uniform sample times.
    q, v, load : ndarray, shape (T,)

    Returns
    -------
    ndarray, shape (T, 6)
    """
    h = (time_s[-1] - time_s[0]) / (time_s.size - 1)
    P = np.zeros((time_s.size, 6))
    dq = q[1:] - q[:-1]
    hv0, hv1 = h * v[:-1], h * v[1:]
    P[:-1, 0], P[:-1, 1] = q[:-1], hv0
    P[:-1, 2] = 3 * dq - 2 * hv0 - hv1
    P[:-1, 3] = -2 * dq + hv0 + hv1
    P[:-1, 4], P[:-1, 5] = load[:-1], load[1:] - load[:-1]
    P[-1, 0], P[-1, 1], P[-1, 4] = q[-1], h * v[-1], load[-1]
    return P


def hermite_at(time_s, q, v, ticks):
    """Cubic Hermite interpolant of samples ``(q, v)`` (T, n) at tick times (K,): ``(q, q')`` (K, n).

    The same interpolant as :class:`mocap.robot.drives.JointReference`, evaluated for many times at once.
    """
    t = np.asarray(time_s, dtype=float)
    seg = np.clip(np.searchsorted(t, ticks, side="right") - 1, 0, t.size - 2)
    h = (t[1:] - t[:-1])[seg][:, None]
    s = (ticks - t[seg])[:, None] / h
    q0, q1, v0, v1 = q[seg], q[seg + 1], v[seg] * h, v[seg + 1] * h
    dq = q1 - q0
    c2 = 3 * dq - 2 * v0 - v1
    c3 = -2 * dq + v0 + v1
    qs = q0 + s * (v0 + s * (c2 + s * c3))
    vs = (v0 + s * (2 * c2 + s * 3 * c3)) / h
    return qs, vs


def linear_at(time_s, x, ticks):
    """Piecewise-linear samples x (T, n) at tick times: values and slopes per unit time, (K, n) each."""
    t = np.asarray(time_s, dtype=float)
    seg = np.clip(np.searchsorted(t, ticks, side="right") - 1, 0, t.size - 2)
    h = (t[1:] - t[:-1])[seg][:, None]
    slope = (x[seg + 1] - x[seg]) / h
    return x[seg] + slope * (ticks - t[seg])[:, None], slope


def sample_ticks(values, ticks, time_s, ticks_per_sample):
    """Values at the ticks (K, ...) taken at the sample times: exact picks on an aligned grid,
    else linear interpolation between the neighbouring ticks."""
    if ticks_per_sample is not None:
        return values[::ticks_per_sample]
    t = np.asarray(time_s, dtype=float)
    Ts = ticks[1] - ticks[0]
    j = np.clip(((t - ticks[0]) / Ts).astype(np.int64), 0, ticks.size - 2)
    w = ((t - ticks[j]) / Ts).reshape((-1,) + (1,) * (values.ndim - 1))
    if values.dtype == bool:
        return values[j]
    return values[j] * (1 - w) + values[j + 1] * w
