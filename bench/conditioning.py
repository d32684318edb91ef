"""Benchmark of mocap.conditioning: fill + low-pass + derivatives against scipy/numpy.

Run from the repository root::

    .venv/bin/python bench/conditioning.py            # 60,000 and 600,000 frames x 2 markers
    .venv/bin/python bench/conditioning.py 100000     # other sizes

Each stage is timed (best of a few runs, time.perf_counter) beside the scipy/numpy
building block that does the nearest job on the same data, and the ratio is printed
(ours / baseline: > 1 means slower than the bare building block, which does less: no
segment handling, no status, no NaN rules). The accuracy of the fills on the simulated
truth is printed too.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, Python puts bench/ first on sys.path: use the repository's package instead.
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
sys.path.insert(0, str(HERE.parent))

import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.interpolate  # noqa: E402
import scipy.signal  # noqa: E402

from mocap import conditioning as cond  # noqa: E402

RATE = 100.0


def simulate(T, M, seed=0, noise_m=1e-3):
    """Smooth surgeon-like tracks (T, M, 3) in m, noisy copy with 0.03-0.2 s gaps."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / RATE
    truth = np.empty((T, M, 3))
    for m in range(M):
        f = rng.uniform(0.1, 2.0, (12, 3))
        ph = rng.uniform(0, 2 * np.pi, (12, 3))
        x = np.zeros((T, 3))
        v2 = np.zeros((T, 3))
        for k in range(12):  # loop over 12 components, not over samples
            x += np.sin(2 * np.pi * f[k] * t[:, None] + ph[k]) / f[k]
            v2 += np.cos(2 * np.pi * f[k] * t[:, None] + ph[k]) * 2 * np.pi
        truth[:, m] = x * 0.1 / np.sqrt((v2**2).sum(axis=1).mean())
    noisy = truth + noise_m * rng.standard_normal(truth.shape)
    # gaps: separations 20-59 frames, lengths 3-20 frames (0.03-0.2 s), vectorised
    mask = np.zeros((T, M), dtype=bool)
    for m in range(M):
        n = T // 30 + 10
        sep = rng.integers(20, 60, n)
        length = rng.integers(3, 21, n)
        start = 30 + np.cumsum(sep + length) - length
        keep = start + length < T - 30
        start, length = start[keep], length[keep]
        idx = np.repeat(start, length) + (np.arange(length.sum()) - np.repeat(np.cumsum(length) - length, length))
        mask[idx, m] = True
    noisy[mask] = np.nan
    return truth, noisy, mask


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def scipy_interp_fill(noisy, kind):
    """Baseline: scipy.interpolate per channel on the valid samples, evaluated at the gaps."""
    out = noisy.copy()
    T, M, _ = noisy.shape
    t = np.arange(T, dtype=float)
    for m in range(M):
        ok = np.isfinite(noisy[:, m]).all(axis=1)
        if kind == "linear":
            f = scipy.interpolate.make_interp_spline(t[ok], noisy[ok, m], k=1, axis=0)
        else:
            f = scipy.interpolate.CubicSpline(t[ok], noisy[ok, m], axis=0)
        out[~ok, m] = f(t[~ok])
    return out


def rms3_mm(e):
    return 1000 * float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))


def run(T, M=2):
    repeat = 5 if T <= 100_000 else 2
    truth, noisy, mask = simulate(T, M)
    n_gaps = int(sum(cond.find_segments(mask[:, m])[0].size for m in range(M)))
    print(f"\n== {T:,} frames x {M} markers at {RATE:g} Hz: {n_gaps:,} gaps, "
          f"{mask.sum():,} missing marker-frames ({100 * mask.mean():.1f} %), 1 mm noise")
    rows = []

    def row(name, ours, base_name, base):
        rows.append((name, ours, base_name, base))

    t_fill, (filled, status) = best(lambda: cond.fill_gaps_lagrange(noisy, rate_hz=RATE), repeat)
    t_lin, (flin, _) = best(lambda: cond.fill_gaps_linear(noisy, rate_hz=RATE), repeat)
    t_c22, (fc22, _) = best(lambda: cond.fill_gaps_lagrange(noisy, rate_hz=RATE, order=3, neighbours=2), repeat)
    t_si_lin, f_si_lin = best(lambda: scipy_interp_fill(noisy, "linear"), repeat)
    t_si_cub, f_si_cub = best(lambda: scipy_interp_fill(noisy, "cubic"), repeat)
    row("fill_gaps_lagrange (cubic LSQ 8+8)", t_fill, "interpolate.make_interp_spline k=1", t_si_lin)
    row("fill_gaps_linear", t_lin, "interpolate.make_interp_spline k=1", t_si_lin)
    row("fill_gaps_lagrange (cubic LSQ 8+8)", t_fill, "interpolate.CubicSpline", t_si_cub)

    t_lp, y = best(lambda: cond.lowpass_butterworth(filled, rate_hz=RATE, cutoff_hz=6.0), repeat)
    sos = scipy.signal.butter(4, 6.0, fs=RATE, output="sos")
    flat = filled.reshape(T, -1)
    t_sos, _ = best(lambda: scipy.signal.sosfiltfilt(sos, flat, axis=0), repeat)
    row("lowpass_butterworth (1 segment)", t_lp, "signal.sosfiltfilt whole array", t_sos)
    # with long gaps left (max_gap_s = 0.1): many segments, a loop over them
    part, _ = cond.fill_gaps_lagrange(noisy, rate_hz=RATE, max_gap_s=0.1)
    n_seg = int(sum(cond.find_segments(np.isfinite(part[:, m, 0]))[0].size for m in range(M)))
    t_lp_seg, _ = best(
        lambda: cond.lowpass_butterworth(part, rate_hz=RATE, cutoff_hz=6.0, short_segments="keep"), repeat
    )
    row(f"lowpass_butterworth ({n_seg:,} segments)", t_lp_seg, "signal.sosfiltfilt whole array", t_sos)

    t_cd, _ = best(lambda: cond.central_differences(y, rate_hz=RATE), repeat)

    def np_grad():
        v = np.gradient(y, 1 / RATE, axis=0)
        a = np.gradient(v, 1 / RATE, axis=0)
        return v, a, np.gradient(a, 1 / RATE, axis=0)

    t_grad, _ = best(np_grad, repeat)
    row("central_differences (v, a, j)", t_cd, "np.gradient x3", t_grad)
    t_ds, _ = best(lambda: cond.derivative_status(status, half_width=2), repeat)

    def chain():
        f, s = cond.fill_gaps_lagrange(noisy, rate_hz=RATE)
        yy = cond.lowpass_butterworth(f, rate_hz=RATE, cutoff_hz=6.0)
        out = cond.central_differences(yy, rate_hz=RATE)
        return out, cond.derivative_status(s, half_width=1), cond.derivative_status(s, half_width=2)

    def chain_base():
        f = scipy_interp_fill(noisy, "linear")
        yy = scipy.signal.sosfiltfilt(sos, f.reshape(T, -1), axis=0).reshape(f.shape)
        v = np.gradient(yy, 1 / RATE, axis=0)
        a = np.gradient(v, 1 / RATE, axis=0)
        return np.gradient(a, 1 / RATE, axis=0)

    t_chain, _ = best(chain, repeat)
    t_chain_base, _ = best(chain_base, repeat)
    row("whole chain: fill+lowpass+diff+status", t_chain, "interp k=1 + sosfiltfilt + gradient", t_chain_base)

    w = max(len(r[0]) for r in rows)
    wb = max(len(r[2]) for r in rows)
    print(f"{'ours':<{w}} {'ms':>9}   {'baseline':<{wb}} {'ms':>9}  ratio")
    for name, ours, bname, base in rows:
        print(f"{name:<{w}} {1e3 * ours:9.2f}   {bname:<{wb}} {1e3 * base:9.2f}  {ours / base:5.2f}")
    print(f"{'derivative_status (h=2)':<{w}} {1e3 * t_ds:9.2f}")
    print(f"per frame (whole chain): {1e9 * t_chain / T:.0f} ns")

    print("filled-sample 3-D RMS error against the noise-free truth:")
    for name, f in [
        ("default (cubic LSQ 8+8)", filled),
        ("linear (ours)", flin),
        ("cubic through 2+2", fc22),
        ("scipy make_interp_spline k=1", f_si_lin),
        ("scipy CubicSpline (all samples)", f_si_cub),
    ]:
        print(f"  {name:<32} {rms3_mm((f - truth)[mask]):6.3f} mm")
    print(f"  (linear fill ours vs scipy, max |diff|: {np.abs(flin - f_si_lin)[mask].max():.1e} m)")


def main(argv):
    sizes = [int(a) for a in argv] or [60_000, 600_000]
    print(f"numpy {np.__version__}, scipy {scipy.__version__}")
    for T in sizes:
        run(T)


if __name__ == "__main__":
    main(sys.argv[1:])
