"""Surgical skill metrics of an instrument-tip trajectory: pure functions on numpy arrays.

Definitions, units and references are in ``docs/metrics.md``; the docstrings repeat the
formula. Inputs are sampled at a constant ``rate_hz``, time along axis 0, positions in
metres. NaN marks a missing sample (for ``(T, 3)`` input a frame is missing when any
coordinate is NaN).

How missing samples are handled (the same rule everywhere):

* *valid segments* are the runs of consecutive valid frames;
* derivatives (speed, jerk) are taken inside each segment only, never across a gap;
* sums and counts (path length within segments, idle time, velocity peaks, jerk integral)
  add up over segments;
* spectral metrics (SPARC, 95 % frequency) need an unbroken signal: the pure functions
  refuse NaN, and :func:`skill_metrics` takes the duration-weighted mean over the segments
  of at least ``min_segment_s``.

Pass low-pass filtered positions (the kinematics stage's ``x_m``): every metric built on
derivatives amplifies measurement noise.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from mocap.conditioning._common import check_rate, find_segments
from mocap.core.errors import MocapValueError

__all__ = [
    "valid_segments",
    "path_length",
    "speed",
    "count_velocity_peaks",
    "idle_time",
    "economy_of_volume",
    "log_dimensionless_jerk",
    "sparc",
    "motion_frequency_95",
    "skill_metrics",
]

from mocap.core.vocabulary import MISSING  # noqa: E402
"""Status code of a missing sample (mocap.conditioning)."""


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _as_2d(x, name: str) -> np.ndarray:
    """(T,) -> (T, 1); (T, D) kept; anything else is an error. Inf is an error."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise MocapValueError(f"{name} must have shape (T,) or (T, D), got {np.shape(x)}")
    if np.isinf(a).any():
        raise MocapValueError(f"{name} contains infinite values; use NaN for missing samples")
    return a


def _valid_rows(a: np.ndarray) -> np.ndarray:
    return np.isfinite(a).all(axis=1)


def valid_segments(valid) -> list:
    """``[(start, stop), ...]`` of the runs of True in a 1-D boolean array (stop exclusive)."""
    starts, stops = find_segments(np.asarray(valid, dtype=bool).ravel())
    return list(zip(starts.tolist(), stops.tolist()))


def _segment_gradient(a: np.ndarray, rate: float) -> np.ndarray:
    """d/dt along axis 0 inside each valid segment (central differences, one-sided at the
    ends); NaN on missing frames and on segments of a single frame."""
    out = np.full_like(a, np.nan)
    for s, e in valid_segments(_valid_rows(a)):
        if e - s >= 2:
            out[s:e] = np.gradient(a[s:e], 1.0 / rate, axis=0)
    return out


def _finite_1d(x, name: str, min_len: int = 2) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise MocapValueError(f"{name} must be one-dimensional (T,), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise MocapValueError(f"{name} has {int((~np.isfinite(a)).sum())} NaN/Inf samples; spectral metrics need "
                              "an unbroken signal (pass one valid segment)")
    if a.size < min_len:
        raise MocapValueError(f"{name} needs at least {min_len} samples, got {a.size}")
    return a


# --------------------------------------------------------------------------------------
# metrics
# --------------------------------------------------------------------------------------
def path_length(positions) -> float:
    """Length of the path, metres: ``Σ ‖p[k+1] − p[k]‖`` over consecutive valid frames.

    Parameters
    ----------
    positions : array_like, shape (T, 3) (or (T, D))
        Metres; NaN rows are missing.

    Returns
    -------
    float
        Sum within valid segments; a gap is not bridged (the unseen motion is not counted,
        so the value is a lower bound when there are gaps). 0 for fewer than 2 valid frames.

    Examples
    --------
    >>> square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]], dtype=float)
    >>> path_length(square)
    4.0
    >>> square[2] = np.nan                        # the two steps touching the gap are not counted
    >>> path_length(square)
    2.0
    """
    p = _as_2d(positions, "positions")
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return float(np.nansum(step))  # a step touching a missing frame is NaN and skipped


def speed(positions, *, rate_hz) -> np.ndarray:
    """Speed ``‖dp/dt‖``, m/s, shape (T,), from central differences inside valid segments.

    NaN on missing frames and on isolated single valid frames.

    Parameters
    ----------
    positions : array_like, shape (T, 3) (or (T, D))
        Metres; NaN rows are missing.
    rate_hz : float
        Sampling rate, Hz.

    Returns
    -------
    ndarray, shape (T,)
        m/s.
    """
    rate = check_rate(rate_hz)
    v = _segment_gradient(_as_2d(positions, "positions"), rate)
    return np.linalg.norm(v, axis=1)


def count_velocity_peaks(speed_m_s, *, rate_hz, min_prominence, min_interval_s: float = 0.0) -> int:
    """Number of local maxima of the speed with a prominence of at least ``min_prominence``.

    A smoothness/efficiency count (fewer sub-movements = smoother), see docs/metrics.md.

    Parameters
    ----------
    speed_m_s : array_like, shape (T,)
        Speed (m/s); NaN = missing. Peaks are searched in each valid segment separately.
    rate_hz : float
    min_prominence : float
        m/s; how far a peak must rise above the higher of its two neighbouring troughs
        (scipy.signal.find_peaks' prominence).
    min_interval_s : float
        Minimum time between two counted peaks.
    """
    from scipy.signal import find_peaks

    rate = check_rate(rate_hz)
    s = np.asarray(speed_m_s, dtype=float)
    if s.ndim != 1:
        raise MocapValueError(f"speed must be one-dimensional (T,), got shape {s.shape}")
    if not (min_prominence >= 0):
        raise MocapValueError(f"min_prominence must be >= 0 (m/s), got {min_prominence!r}")
    distance = max(1, int(round(min_interval_s * rate)))
    n = 0
    for a, b in valid_segments(np.isfinite(s)):
        if b - a >= 3:
            peaks, _ = find_peaks(s[a:b], prominence=min_prominence, distance=distance)
            n += peaks.size
    return int(n)


def idle_time(speed_m_s, *, rate_hz, threshold_m_s) -> float:
    """Time spent below a speed threshold, seconds: ``#{k valid : v[k] < threshold} / rate``.

    Missing samples count neither as idle nor as moving.

    Parameters
    ----------
    speed_m_s : array_like, shape (T,)
        Speed, m/s (e.g. :func:`speed`); NaN = missing.
    rate_hz : float
        Sampling rate, Hz.
    threshold_m_s : float
        Speed below which the tool counts as idle, m/s.

    Returns
    -------
    float
        Seconds.
    """
    rate = check_rate(rate_hz)
    s = np.asarray(speed_m_s, dtype=float)
    if s.ndim != 1:
        raise MocapValueError(f"speed must be one-dimensional (T,), got shape {s.shape}")
    if not (threshold_m_s > 0):
        raise MocapValueError(f"threshold_m_s must be positive, got {threshold_m_s!r}")
    return float(np.count_nonzero(np.isfinite(s) & (s < threshold_m_s)) / rate)


def economy_of_volume(positions, path_length_m=None) -> float:
    """Economy of volume, dimensionless: ``∛(Lx·Ly·Lz) / PL``.

    ``Lx, Ly, Lz`` are the ranges (max − min) of the valid positions along each axis (the
    bounding box of the tip path, in the frame the positions are given in) and ``PL`` the
    path length. Oropesa et al., "EVA: laparoscopic instrument tracking based on Endoscopic
    Video Analysis for psychomotor skills assessment", Surg Endosc 27:1029-1039 (2013),
    define EOV this way: the volume the instrument occupies relative to how far it travels
    (higher = more economical use of space per metre travelled; a straight line has a flat
    box and EOV 0). The bounding box depends on the axes (not rotation invariant).

    Parameters
    ----------
    positions : array_like, shape (T, 3)
    path_length_m : float, optional
        Default :func:`path_length` of ``positions``.

    Returns
    -------
    float
        NaN when the path length is 0 or fewer than 2 valid frames.
    """
    p = _as_2d(positions, "positions")
    if p.shape[1] != 3:
        raise MocapValueError(f"positions must have shape (T, 3), got {p.shape}")
    ok = _valid_rows(p)
    if ok.sum() < 2:
        return float("nan")
    pl = path_length(p) if path_length_m is None else float(path_length_m)
    if not pl > 0:
        return float("nan")
    ranges = np.ptp(p[ok], axis=0)
    return float(np.cbrt(np.prod(ranges)) / pl)


def log_dimensionless_jerk(velocity, *, rate_hz) -> float:
    """Log dimensionless jerk (LDLJ), dimensionless, of a velocity signal.

    ``LDLJ = −ln( T³ / v_peak² · ∫ ‖d²v/dt²‖² dt )`` (Balasubramanian, Melendez-Calderon,
    Roby-Brami & Burdet, "On the analysis of movement smoothness", J NeuroEng Rehabil 12:112
    (2015), the velocity-normalised form of Hogan & Sternad's dimensionless jerk, J Mot Behav
    41:529 (2009)). Closer to 0 is smoother; a minimum-jerk point-to-point movement gives
    −ln(204.8) = −5.32.

    Parameters
    ----------
    velocity : array_like, shape (T, D) or (T,)
        The **velocity vector** (m/s), e.g. (T, 3); the jerk is its second derivative and
        ``v_peak`` the peak of ``‖v‖``. A (T,) input is treated as a one-dimensional
        velocity (pass the speed to get the speed-profile variant).
    rate_hz : float

    Notes
    -----
    The jerk is the second central difference of the velocity inside each valid segment;
    the integral sums over segments and ``T`` is the total duration of the segments
    (``n_valid / rate``), so gaps are skipped, not bridged. NaN with fewer than 3
    consecutive valid samples or a zero peak speed.
    """
    rate = check_rate(rate_hz)
    v = _as_2d(velocity, "velocity")
    ok = _valid_rows(v)
    dt = 1.0 / rate
    integral, n_valid, used = 0.0, 0, False
    for a, b in valid_segments(ok):
        n_valid += b - a
        if b - a >= 3:
            j = np.diff(v[a:b], n=2, axis=0) / dt**2
            integral += float(np.sum(j * j)) * dt
            used = True
    if not used:
        return float("nan")
    v_peak = float(np.max(np.linalg.norm(v[ok], axis=1)))
    if not v_peak > 0:
        return float("nan")
    duration = n_valid * dt
    dlj = integral * duration**3 / v_peak**2
    return float(-np.log(dlj)) if dlj > 0 else float("inf")


def sparc(speed_m_s, *, rate_hz, fc: float = 10.0, amp_th: float = 0.05, pad_level: int = 4) -> float:
    """Spectral arc length (SPARC), dimensionless, of an unbroken speed profile.

    Balasubramanian et al., J NeuroEng Rehabil 12:112 (2015): with ``V̂(ω) = |V(ω)|/|V(0)|``
    the magnitude spectrum of the speed normalised to its DC value (their code normalises
    by the maximum, the same for a non-negative speed profile), and the cut-off ``ωc`` =
    the highest frequency ≤ ``fc`` where ``V̂ ≥ amp_th``,

    ``SPARC = −∫₀^ωc sqrt( (1/ωc)² + (dV̂/dω)² ) dω``

    computed on the zero-padded FFT (``2**(ceil(log2 T) + pad_level)`` points), as in the
    authors' reference implementation. −1.416 for a Gaussian speed profile (any width whose
    5 % point is below ``fc``); closer to 0 is smoother, more negative means more
    sub-movements.

    Parameters
    ----------
    speed_m_s : array_like, shape (T,)
        Speed (m/s), no NaN (pass one valid segment).
    rate_hz : float
    fc : float
        Upper bound of the cut-off (Hz); 10 Hz covers voluntary human movement.
    amp_th : float
        Amplitude threshold of the adaptive cut-off.
    pad_level : int
        Zero padding (powers of two beyond the signal length).
    """
    rate = check_rate(rate_hz)
    s = _finite_1d(speed_m_s, "speed", min_len=3)
    if not (0 < amp_th < 1):
        raise MocapValueError(f"amp_th must be in (0, 1), got {amp_th!r}")
    if not fc > 0:
        raise MocapValueError(f"fc must be positive (Hz), got {fc!r}")
    nfft = int(2 ** (math.ceil(math.log2(s.size)) + int(pad_level)))
    mag = np.abs(np.fft.rfft(s, nfft))
    peak = mag.max()
    if not peak > 0:
        return float("nan")
    mag = mag / peak
    f = np.fft.rfftfreq(nfft, 1.0 / rate)
    sel = f <= fc
    f, mag = f[sel], mag[sel]
    above = np.flatnonzero(mag >= amp_th)
    f, mag = f[above[0]: above[-1] + 1], mag[above[0]: above[-1] + 1]
    if f.size < 2:
        return float("nan")
    df = np.diff(f) / (f[-1] - f[0])
    return float(-np.sum(np.sqrt(df**2 + np.diff(mag) ** 2)))


def motion_frequency_95(signal, *, rate_hz, detrend: str = "linear") -> float:
    """Frequency below which 95 % of the signal's power lies, Hz.

    One-sided periodogram (Hann window) of the detrended signal, summed over the columns
    of a (T, D) signal; the result is the lowest frequency ``f`` with
    ``Σ_{f' ≤ f} P(f') ≥ 0.95 Σ P``. A "95 % power bandwidth" (the spectral-edge frequency
    of signal processing), used to summarise how fast the instrument moves back and forth.

    Parameters
    ----------
    signal : array_like, shape (T,) or (T, D)
        No NaN (pass one valid segment).
    rate_hz : float
    detrend : {"linear", "constant"}
        Trend removed before the spectrum (the slow drift of a position would otherwise
        hold most of the power).

    Returns
    -------
    float
        Hz; NaN for a constant (after detrending) signal.
    """
    from scipy.signal import periodogram

    rate = check_rate(rate_hz)
    x = _as_2d(signal, "signal")
    if not np.isfinite(x).all():
        raise MocapValueError("signal has NaN samples; spectral metrics need an unbroken signal")
    if x.shape[0] < 4:
        raise MocapValueError(f"signal needs at least 4 samples, got {x.shape[0]}")
    if detrend not in ("linear", "constant"):
        raise MocapValueError(f"detrend must be 'linear' or 'constant', got {detrend!r}")
    f, p = periodogram(x, fs=rate, window="hann", detrend=detrend, axis=0, scaling="spectrum")
    p = p.sum(axis=1)
    total = p.sum()
    if not total > 0:
        return float("nan")
    k = int(np.searchsorted(np.cumsum(p), 0.95 * total))
    return float(f[min(k, f.size - 1)])


# --------------------------------------------------------------------------------------
# all together
# --------------------------------------------------------------------------------------
def _check_time_matches_rate(t, rate):
    """Durations come from time_s and rates from rate_hz: refuse a pair that disagree (by more
    than 1 % of a step on average), which would make mean speed differ from path / duration."""
    if t.size < 2 or not np.isfinite(t[[0, -1]]).all():
        return
    step = (t[-1] - t[0]) / (t.size - 1)
    if abs(step * rate - 1.0) > 0.01:
        raise MocapValueError(f"time_s advances {step:.6g} s per sample on average, but rate_hz = {rate:g} means "
                              f"{1.0 / rate:.6g} s: pass the rate of these samples")


def skill_metrics(time_s, tip_m, *, rate_hz, status=None, idle_threshold_m_s: float = 0.005,
                  peak_prominence_m_s: float = 0.01, min_segment_s: float = 1.0) -> dict:
    """All skill metrics of one instrument-tip trajectory.

    Parameters
    ----------
    time_s : array_like, shape (T,)
        Seconds.
    tip_m : array_like, shape (T, 3)
        Tip position, metres (filtered); NaN = missing.
    rate_hz : float
    status : array_like of int, shape (T,), optional
        Per-frame status (0 measured, 1 filled, 2 missing); missing frames are ignored even
        if they hold numbers. Filled frames count as valid.
    idle_threshold_m_s : float
        Speed below which the tip counts as idle (default 5 mm/s).
    peak_prominence_m_s : float
        Minimum prominence of a counted velocity peak (default 1 cm/s).
    min_segment_s : float
        Shortest valid segment used by the spectral metrics (SPARC, 95 % frequency).

    Returns
    -------
    dict
        ``duration_s`` (last − first time, gaps included), ``valid_duration_s`` (valid
        frames / rate), ``path_length_m``, ``mean_speed_m_s``, ``peak_speed_m_s``,
        ``n_velocity_peaks``, ``idle_time_s``, ``economy_of_volume``,
        ``log_dimensionless_jerk`` (on the tip velocity vector), ``sparc`` (on the tip
        speed), ``motion_frequency_95_hz`` (on the tip position, linear trend removed per
        segment). Metrics that cannot be computed are NaN.
    """
    rate = check_rate(rate_hz)
    t = np.asarray(time_s, dtype=float).ravel()
    p = _as_2d(tip_m, "tip_m").copy()
    if p.shape[1] != 3 or p.shape[0] != t.size:
        raise MocapValueError(f"tip_m must have shape ({t.size}, 3) to match time_s, got {np.shape(tip_m)}")
    _check_time_matches_rate(t, rate)
    if status is not None:
        st = np.asarray(status).ravel()
        if st.shape != t.shape:
            raise MocapValueError(f"status must have shape {t.shape}, got {np.shape(status)}")
        p[st == MISSING] = np.nan
    ok = _valid_rows(p)
    p[~ok] = np.nan

    vel = _segment_gradient(p, rate)
    spd = np.linalg.norm(vel, axis=1)
    pl = path_length(p)
    finite_t = t[np.isfinite(t)]
    out = {
        "duration_s": float(finite_t[-1] - finite_t[0]) if finite_t.size else float("nan"),
        "valid_duration_s": float(ok.sum() / rate),
        "path_length_m": pl,
        "mean_speed_m_s": float(np.nanmean(spd)) if np.isfinite(spd).any() else float("nan"),
        "peak_speed_m_s": float(np.nanmax(spd)) if np.isfinite(spd).any() else float("nan"),
        "n_velocity_peaks": count_velocity_peaks(spd, rate_hz=rate, min_prominence=peak_prominence_m_s),
        "idle_time_s": idle_time(spd, rate_hz=rate, threshold_m_s=idle_threshold_m_s),
        "economy_of_volume": economy_of_volume(p, pl),
        "log_dimensionless_jerk": log_dimensionless_jerk(vel, rate_hz=rate),
    }
    min_len = max(8, int(math.ceil(min_segment_s * rate)))
    sp, f95, w = [], [], []
    for a, b in valid_segments(np.isfinite(spd)):
        if b - a >= min_len:
            sp.append(sparc(spd[a:b], rate_hz=rate))
            f95.append(motion_frequency_95(p[a:b], rate_hz=rate))
            w.append(b - a)
    out["sparc"] = _weighted_mean(sp, w)
    out["motion_frequency_95_hz"] = _weighted_mean(f95, w)
    return out


def _weighted_mean(values, weights) -> float:
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    keep = np.isfinite(v)
    if not keep.any():
        return float("nan")
    return float(np.sum(v[keep] * w[keep]) / np.sum(w[keep]))


def _gradient_transpose(w, valid, rate) -> np.ndarray:
    """``Dᵀ w`` for D the operator of :func:`_segment_gradient` (per valid segment): (T, 3)."""
    g = np.zeros_like(w)
    for s, e in valid_segments(valid):
        n = e - s
        if n < 2:
            continue
        ws = w[s:e] * rate
        if n == 2:                                   # both rows (p1 - p0) rate
            tot = ws.sum(axis=0)
            g[s], g[s + 1] = -tot, tot
            continue
        gs = g[s:e]
        gs[0] -= ws[0]
        gs[1] += ws[0]
        gs[-1] += ws[-1]
        gs[-2] -= ws[-1]
        gs[2:] += 0.5 * ws[1:-1]                     # v_t = (p_{t+1} - p_{t-1}) rate / 2
        gs[:-2] -= 0.5 * ws[1:-1]
    return g


def metric_gradients(tip_m, *, rate_hz, status=None) -> dict:
    """Gradients (T, 3) of :func:`path_length` and of the mean speed w.r.t. each tip sample.

    ``∂PL/∂p_k = e_{k-1} - e_k`` (e the unit step directions, steps within valid segments);
    mean speed ``(1/N) Σ_t ‖v_t‖`` with ``v = D p`` (central differences, one-sided at
    segment ends): ``∂/∂p = Dᵀ v̂ / N``. Zero on missing frames.
    """
    rate = check_rate(rate_hz)
    p = _as_2d(tip_m, "tip_m").copy()
    if status is not None:
        p[np.asarray(status).ravel() == MISSING] = np.nan
    valid = _valid_rows(p)
    p[~valid] = np.nan
    step = np.diff(p, axis=0)
    norm = np.linalg.norm(step, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where((norm > 0)[:, None], step / norm[:, None], 0.0)
    e = np.nan_to_num(e)
    g_pl = np.zeros_like(p)
    g_pl[1:] += e
    g_pl[:-1] -= e
    vel = _segment_gradient(p, rate)
    spd = np.linalg.norm(vel, axis=1)
    ok = np.isfinite(spd)
    with np.errstate(invalid="ignore", divide="ignore"):
        vhat = np.where((ok & (spd > 0))[:, None], vel / spd[:, None], 0.0)
    g_speed = _gradient_transpose(np.nan_to_num(vhat), valid, rate) / max(int(ok.sum()), 1)
    return {"path_length_m": np.where(valid[:, None], g_pl, 0.0), "mean_speed_m_s": g_speed}


def metric_standard_deviations(tip_m, *, rate_hz, noise_cov_m2, noise_kernel, status=None,
                               calibration_sensitivity=None) -> dict:
    """First-order SDs of the path length and the mean speed of the tip.

    ``Var = gᵀ Cov(p) g`` with g from :func:`metric_gradients`, under two assumptions
    about how the tip's errors are correlated in time (docs/uncertainty.md):

    * noise: the low-pass's correlation, ``Cov(p_t, p_s) = ρ(t - s) Σ_t`` with
      ``ρ(τ) = Σ_j h_j h_{j+τ} / Σ_j h_j²`` (h the filter's impulse response);
    * calibration: one error for the whole trial, ``δp_t = S_t ξ``, ξ ~ N(0, I), so
      ``Var = |Σ_t S_tᵀ g_t|²``. A common shift leaves both metrics unchanged; a scale
      error of the calibration changes the path length in proportion.

    Parameters
    ----------
    tip_m : array_like, shape (T, 3)
    rate_hz : float
    noise_cov_m2 : array_like, shape (T, 3, 3)
        Per-sample noise covariance of the (filtered) tip, m².
    noise_kernel : array_like, shape (L,)
        Impulse response of the low-pass (odd length, centred).
    status : array_like of int, shape (T,), optional
    calibration_sensitivity : array_like, shape (T, 3, P), optional
        ``∂tip/∂ξ`` (m per unit whitened calibration error).

    Returns
    -------
    dict
        ``path_length_sd_m``, ``mean_speed_sd_m_s``.
    """
    from scipy import signal

    h = np.asarray(noise_kernel, dtype=float)
    rho = np.convolve(h, h[::-1])
    rho = rho[len(h) // 2:len(h) // 2 + len(h)] / np.sum(h * h)     # centred, odd length, ρ(0) = 1
    cov = np.nan_to_num(np.asarray(noise_cov_m2, dtype=float))
    S = None if calibration_sensitivity is None else np.nan_to_num(np.asarray(calibration_sensitivity))
    out = {}
    if not _has_a_step(tip_m, status):   # no two consecutive valid samples: both metrics undefined
        return {"path_length_sd_m": math.nan, "mean_speed_sd_m_s": math.nan}
    for key, g in metric_gradients(tip_m, rate_hz=rate_hz, status=status).items():
        smooth = signal.fftconvolve(g, rho[:, None], mode="same", axes=0)  # Σ_τ ρ(τ) g_{t+τ}, zero outside
        var = float(np.einsum("ti,tij,tj->", g, cov, smooth))
        if S is not None:
            var += float(np.sum(np.einsum("ti,tip->p", g, S, dtype=float) ** 2))
        name = {"path_length_m": "path_length_sd_m", "mean_speed_m_s": "mean_speed_sd_m_s"}[key]
        out[name] = float(np.sqrt(max(var, 0.0)))
    return out


def _has_a_step(tip_m, status) -> bool:
    """Whether two consecutive samples of the tip are valid (measured or filled)."""
    p = _as_2d(tip_m, "tip_m").copy()
    if status is not None:
        p[np.asarray(status).ravel() == MISSING] = np.nan
    valid = _valid_rows(p)
    return bool(np.any(valid[1:] & valid[:-1]))


def _norm_bias(norm_measured, var_per_axis) -> np.ndarray:
    """``E‖μ + n‖ - ‖μ‖`` for n ~ N(0, σ² I₃), with ‖μ‖² estimated as ``max(‖x‖² - 3σ², 0)``.

    ``E‖μ + σZ‖ = σ [√(2/π) e^(-λ²/2) + (λ + 1/λ) erf(λ/√2)]``, λ = ‖μ‖/σ (the mean of a
    noncentral chi distribution with 3 degrees of freedom; ``2σ√(2/π)`` at λ = 0).
    """
    from scipy.special import erf

    sigma = np.sqrt(np.maximum(var_per_axis, 0.0))
    mu = np.sqrt(np.maximum(norm_measured**2 - 3 * sigma**2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.where(sigma > 0, mu / sigma, np.inf)
        big = lam > 30                                       # far from zero: (tr Σ - ...)/(2‖μ‖) ≈ σ²/‖μ‖
        mean = sigma * (np.sqrt(2 / np.pi) * np.exp(-0.5 * lam**2) + (lam + 1 / lam) * erf(lam / np.sqrt(2)))
        mean = np.where(lam == 0, 2 * sigma * np.sqrt(2 / np.pi), mean)
        bias = np.where(big, np.where(mu > 0, sigma**2 / mu, 0.0), mean - mu)
    return np.where(np.isfinite(norm_measured), bias, np.nan)


#: λ grid of the empirical-Bayes bias estimate (:func:`_norm_bias_eb`): fine where the bias
#: changes fast (λ < 6), coarser up to 40, beyond the largest normalised norm binned (30).
_EB_GRID = np.concatenate([np.linspace(0.0, 6.0, 61), np.linspace(6.5, 40.0, 68)])
_EB_BIN = 0.05          # width of the bins of z = ‖x‖/σ the mixing distribution is fitted to
_EB_ZMAX = 30.0         # above: the plug-in (its bias there is under 0.5 % of an already small excess)


def _chi3_excess(lam) -> np.ndarray:
    """``E‖μ + Z‖ − ‖μ‖`` for Z ~ N(0, I₃), λ = ‖μ‖ (dimensionless; 2√(2/π) at 0)."""
    from scipy.special import erf

    lam = np.asarray(lam, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.sqrt(2 / np.pi) * np.exp(-0.5 * lam**2) + (lam + 1 / lam) * erf(lam / np.sqrt(2))
    return np.where(lam == 0, 2 * np.sqrt(2 / np.pi), m) - lam


def _norm_bias_eb(norm_measured, var_per_axis, *, n_iter=300) -> np.ndarray:
    """``E‖μ + n‖ − ‖μ‖`` per sample by empirical Bayes over the samples' λ = ‖μ‖/σ.

    The plug-in (:func:`_norm_bias` at ``‖μ‖ ≈ √max(‖x‖² − 3σ², 0)``) is 21 % low where
    the tip stands still (λ = 0, where most of the excess is made) and up to 50 % high at
    λ = 1-3; no function of one sample's ‖x‖ can be right at λ = 0 (‖μ‖ has no unbiased
    estimator). A trial has thousands of samples from one distribution G of λ, so G is
    estimated from all of them (a mixture of noncentral χ with 3 degrees of freedom over
    the grid :data:`_EB_GRID`, z = ‖x‖/σ binned in steps of 0.05, ``n_iter`` EM steps
    from uniform weights), and each sample's excess is its posterior mean
    ``σ E[b(λ) | z]`` with ``b(λ) = E‖λe + Z‖ − λ``. Samples with z > 30 take the plug-in.

    The EM is stopped early, and that is a choice: the likelihood hardly tells λ = 0 from
    λ ≈ 0.4 (their noncentral χ are nearly the same), so how much of G sits at 0, and with it
    the excess, is barely determined by the data. On a test mixture (half at λ = 0) 300 EM
    steps give 87 % of the excess, 20 000 give 91 %, a quasi-Newton maximum of the same
    likelihood 82 % (the plug-in 86 %); on 12 synthetic sessions 100, 300 and 1000 steps give
    0.93, 0.98 and 1.02 of the measured excess on average. :data:`NOISE_BIAS_RELATIVE_SD`
    covers that spread. With the true G the posterior
    mean is exact (within 0.1 %). On synthetic sessions this estimate is 76-108 % of the
    measured excess (seeds 0-3: 87-109 %, where the plug-in gives 81-98 %), docs/uncertainty.md §6.

    Parameters
    ----------
    norm_measured : array_like, shape (N,)
        ‖x‖ of each sample (NaN = skip).
    var_per_axis : array_like, shape (N,)
        σ² of each sample's isotropic noise, per axis.

    Returns
    -------
    ndarray, shape (N,)
        The expected excess of each sample, in the unit of ``norm_measured``; NaN where it is.
    """
    x = np.asarray(norm_measured, dtype=float)
    var = np.asarray(var_per_axis, dtype=float)
    out = _norm_bias(x, var)                                   # the plug-in: for z > 30 and σ = 0
    sigma = np.sqrt(np.maximum(var, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = x / sigma
    use = np.isfinite(z) & (sigma > 0) & (z <= _EB_ZMAX)
    if use.sum() < 20:
        return out
    edges, zc, like = _eb_likelihood()
    counts = np.histogram(z[use], bins=edges)[0].astype(float)
    w = np.full(len(_EB_GRID), 1.0 / len(_EB_GRID))           # EM from uniform weights, stopped early:
    keep = counts > 0                                          # see the docstring
    L, c = like[keep], counts[keep] / counts.sum()
    Lt = np.ascontiguousarray(L.T)
    for _ in range(n_iter):
        # w_k ← Σ_b c_b L_bk w_k / Σ_j L_bj w_j: the posterior's column sums as two
        # matrix-vector products (no (bins x grid) temporaries: 4 x faster)
        w = w * (Lt @ (c / np.maximum(L @ w, 1e-300)))
    post = like * w
    post /= np.maximum(post.sum(axis=1, keepdims=True), 1e-300)
    b_bin = post @ _chi3_excess(_EB_GRID)                      # E[b(λ) | z], per bin
    b_z = np.interp(z[use], zc, b_bin)
    out = out.copy()
    out[use] = sigma[use] * b_z
    return out


@functools.lru_cache(maxsize=1)
def _eb_likelihood() -> tuple:
    """Bin edges (B + 1,) and centres (B,) of z and the likelihood (B, len(_EB_GRID)) of each
    bin centre under each λ of the grid: the density of ‖λe + Z‖ (Z ~ N(0, I₃)) at z.

    The same for every call (the grids are fixed), and its noncentral χ² densities are most
    of :func:`_norm_bias_eb`'s cost, so it is made once per process (read-only arrays).
    """
    from scipy import stats

    edges = np.arange(0.0, _EB_ZMAX + _EB_BIN, _EB_BIN)
    zc = 0.5 * (edges[1:] + edges[:-1])
    lam = _EB_GRID[None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore", under="ignore"):
        like = np.where(lam > 0, 2 * zc[:, None] * stats.ncx2.pdf(zc[:, None] ** 2, 3, lam**2),
                        2 * zc[:, None] * stats.chi2.pdf(zc[:, None] ** 2, 3))
    like = np.nan_to_num(like)
    for a in (edges, zc, like):
        a.setflags(write=False)
    return edges, zc, like

def _edge_gains(n, sos, noise_kernel, cache, *, with_position=False) -> tuple:
    """Noise-variance gains of a step and of a velocity sample near the ends of one segment.

    ``sosfiltfilt`` pads a segment with its odd extension, so within about a kernel width of
    the segment's ends the filtered noise is not the interior kernel's: its steps and its
    central differences are several times noisier. For white unit input the filter is the
    matrix ``H = sosfiltfilt(I)`` of the segment; a step's variance is ``Σ_j (H[k+1, j] −
    H[k, j])²`` and a velocity sample's ``Σ_j (DH)[k, j]²`` (D the central differences,
    one-sided at the ends). The gains are these over the interior kernel's values
    (``Σ (Δh)²`` and ``Σ (Dh)²``): 1 far from the ends, and 1 throughout a segment too short
    for ``sosfiltfilt`` (the low-pass's ``short_segments = "keep"`` leaves it unfiltered).

    Returns
    -------
    (ndarray, ndarray)
        Shapes (n − 1,) for the steps and (n,) for the velocity, dimensionless; with
        ``with_position`` a third, (n,): a filtered position's gain ``Σ_j H[k, j]² / Σ h²``.
    """
    out = _edge_gains3(n, sos, noise_kernel, cache)
    return out if with_position else out[:2]


def _edge_gains3(n, sos, noise_kernel, cache) -> tuple:
    """The three gains of :func:`_edge_gains` (steps, velocity, position)."""
    from scipy import signal

    from mocap.conditioning.filters import filtfilt_padlen

    if n in cache:
        return cache[n]
    h = np.asarray(noise_kernel, dtype=float)
    # the ends do not see each other beyond this: 2 kernel lengths (a kernel is trimmed where
    # |h| < 1e-6 of its peak) give the same gains as 4 to 1e-12, at a quarter of the m x m work
    half = max(250, 2 * len(h))
    m = min(n, 2 * half)
    if m <= filtfilt_padlen(np.atleast_2d(sos)):  # too short to filter (kept unfiltered): no edge gains
        cache[n] = (np.ones(n - 1), np.ones(n), np.ones(n))
        return cache[n]
    if ("m", m) not in cache:                  # every segment longer than 2 half shares this one
        H = signal.sosfiltfilt(np.atleast_2d(sos), np.eye(m), axis=0)
        hv = np.gradient(np.concatenate([np.zeros(2), h, np.zeros(2)]))
        cache["m", m] = (np.sum(np.diff(H, axis=0) ** 2, axis=1)
                         / np.sum(np.diff(np.concatenate([[0.0], h, [0.0]])) ** 2),
                         np.sum(np.gradient(H, axis=0) ** 2, axis=1) / np.sum(hv * hv),
                         np.sum(H * H, axis=1) / np.sum(h * h))
    step, vel, pos = cache["m", m]
    if m < n:
        step = np.concatenate([step[:half], np.ones(n - 1 - 2 * half + 1), step[-(half - 1):]])
        vel = np.concatenate([vel[:half], np.ones(n - 2 * half), vel[-half:]])
        pos = np.concatenate([pos[:half], np.ones(n - 2 * half), pos[-half:]])
    cache[n] = (step, vel, pos)
    return cache[n]


def metric_noise_bias(tip_m, *, rate_hz, noise_cov_m2, velocity_noise_cov_m2_s2, noise_kernel, status=None,
                      sos=None, exact_edges=False) -> dict:
    """Expected excess of the path length and the mean speed caused by the tip's noise.

    Noise adds length: ``E‖s + η‖ > ‖s‖`` for every step s, and the more so the slower the
    tip, so the measured path length and mean speed exceed the true ones on average. This is
    second order and is not in the first-order SDs (:func:`metric_standard_deviations`).
    Per sample, as isotropic noise of the same trace (:func:`_norm_bias_eb`): the speed's noise
    is the tip velocity's covariance; a step's noise ``η_k = n_{k+1} - n_k`` has the filtered
    position covariance times ``Σ_j (h_{j+1} - h_j)² / Σ_j h_j²``. With ``sos`` (the low-pass
    applied segment by segment with ``sosfiltfilt``), both are raised near the ends of every
    valid segment by the filter's edge gains (:func:`_edge_gains`): the interior kernel
    underestimates the noise there 3-10 fold. Per sample, the excess is the empirical-Bayes
    estimate of :func:`_norm_bias_eb` (docs/uncertainty.md §6).

    Parameters
    ----------
    tip_m : array_like, shape (T, 3)
        Filtered tip, metres; NaN = missing.
    rate_hz : float
    noise_cov_m2 : array_like, shape (T, 3, 3)
        Noise covariance of the filtered tip, m².
    velocity_noise_cov_m2_s2 : array_like, shape (T, 3, 3)
        Noise covariance of the tip velocity, m²/s².
    noise_kernel : array_like, shape (L,)
        Impulse response of the low-pass (odd length, centred).
    status : array_like of int, shape (T,), optional
    sos : array_like, shape (n_sections, 6), optional
        The low-pass's second-order sections; None = no edge gains.
    exact_edges : bool, default False
        The covariances already hold the segment ends' exact variances
        (:func:`~mocap.conditioning.uncertainty.propagate_covariance_exact`): the velocity
        then takes no edge gain, and a step the ratio of its gain to the position's.

    Returns
    -------
    dict
        ``path_length_noise_bias_m``, ``mean_speed_noise_bias_m_s`` (subtract them for a
        noise-corrected value, :func:`corrected_metrics`).
    """
    rate = check_rate(rate_hz)
    p = _as_2d(tip_m, "tip_m").copy()
    if status is not None:
        p[np.asarray(status).ravel() == MISSING] = np.nan
    valid = _valid_rows(p)
    p[~valid] = np.nan
    h = np.asarray(noise_kernel, dtype=float)
    step_gain = np.sum(np.diff(np.concatenate([[0.0], h, [0.0]])) ** 2) / np.sum(h * h)
    tr_p = np.trace(np.asarray(noise_cov_m2, dtype=float), axis1=-2, axis2=-1)
    tr_v = np.trace(np.asarray(velocity_noise_cov_m2_s2, dtype=float), axis1=-2, axis2=-1).copy()
    step_var = 0.5 * (tr_p[1:] + tr_p[:-1]) * step_gain / 3.0
    if sos is not None:
        cache = {}
        for s, e in valid_segments(valid):
            if e - s >= 2:
                g_step, g_vel, g_pos = _edge_gains(e - s, sos, h, cache, with_position=True)
                if exact_edges:             # the position's own gain is in tr_p already
                    step_var[s:e - 1] *= g_step / (0.5 * (g_pos[1:] + g_pos[:-1]))
                    # the speed's one-sided end samples have no central-difference variance:
                    # their neighbour's, times the ratio of the one-sided to the central gain
                    if e - s >= 3:
                        for end, nxt in ((s, s + 1), (e - 1, e - 2)):
                            if not np.isfinite(tr_v[end]):
                                tr_v[end] = tr_v[nxt] * g_vel[end - s] / g_vel[nxt - s]
                else:
                    step_var[s:e - 1] *= g_step
                    tr_v[s:e] *= g_vel
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    pl_bias = float(np.nansum(_norm_bias_eb(step, step_var)))
    spd = np.linalg.norm(_segment_gradient(p, rate), axis=1)
    sp_bias = _norm_bias_eb(spd, tr_v / 3.0)
    ok = np.isfinite(sp_bias)
    return {"path_length_noise_bias_m": pl_bias,
            "mean_speed_noise_bias_m_s": float(np.mean(sp_bias[ok])) if ok.any() else float("nan")}


#: Relative SD of the noise-bias estimate (:func:`metric_noise_bias`), added to the corrected
#: metrics' SDs. Measured (bench/metric_bias.py): on 24 synthetic sessions (seeds 0-7 at 0.2, 0.5
#: and 1 px, 20 s) the estimate was 76-108 % of the excess over the truth, and 85-87 % on a path of
#: 0.6 s pauses and 0.8 s moves (Monte Carlo); with 0.15, (corrected − truth)/SD has RMS 0.72
#: and maximum 1.75 over the 24 (docs/uncertainty.md §6).
NOISE_BIAS_RELATIVE_SD = 0.15

_CORRECTED = (("path_length_m", "path_length_sd_m", "path_length_noise_bias_m",
               "path_length_corrected_m", "path_length_corrected_sd_m"),
              ("mean_speed_m_s", "mean_speed_sd_m_s", "mean_speed_noise_bias_m_s",
               "mean_speed_corrected_m_s", "mean_speed_corrected_sd_m_s"))


def corrected_metrics(metrics: dict, *, relative_bias_sd: float = NOISE_BIAS_RELATIVE_SD) -> dict:
    """Path length and mean speed with the noise's expected excess subtracted, with their SDs.

    ``corrected = max(raw − bias, 0)`` and ``sd_corrected = √(sd_raw² + (r · bias)²)``: the
    raw metric's first-order SD (noise and calibration, :func:`metric_standard_deviations`)
    and the correction's own uncertainty, ``r`` times the bias (:data:`NOISE_BIAS_RELATIVE_SD`,
    measured on synthetic sessions, docs/uncertainty.md §6).
    The raw metrics keep their meaning; these are added beside them.

    Parameters
    ----------
    metrics : dict
        Holds ``path_length_m``, ``path_length_sd_m``, ``path_length_noise_bias_m`` and the
        same three of ``mean_speed`` (m/s); a metric whose three entries are not all there is
        left out.
    relative_bias_sd : float
        ``r`` above (dimensionless).

    Returns
    -------
    dict
        ``path_length_corrected_m``, ``path_length_corrected_sd_m`` (m),
        ``mean_speed_corrected_m_s``, ``mean_speed_corrected_sd_m_s`` (m/s).

    Examples
    --------
    >>> c = corrected_metrics({"path_length_m": 1.2, "path_length_sd_m": 0.02, "path_length_noise_bias_m": 0.2})
    >>> round(c["path_length_corrected_m"], 3), round(c["path_length_corrected_sd_m"], 4)
    (1.0, 0.0361)
    """
    if not relative_bias_sd >= 0:
        raise MocapValueError(f"relative_bias_sd must be >= 0, got {relative_bias_sd!r}")
    out = {}
    for raw_key, sd_key, bias_key, key, key_sd in _CORRECTED:
        if not all(k in metrics for k in (raw_key, sd_key, bias_key)):
            continue
        raw, sd, bias = (float(metrics[k]) for k in (raw_key, sd_key, bias_key))
        out[key] = max(raw - bias, 0.0) if np.isfinite(raw - bias) else math.nan
        out[key_sd] = math.hypot(sd, relative_bias_sd * bias)
    return out
