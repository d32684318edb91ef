"""Simulate the paper's SAR experiments (S0 Tables 2 and 3, Figure 9) and print our errors
beside the published ones.

Run from the repository root:  .venv/bin/python bench/sar_tables.py [--trials N] [--seed S]

Assumptions (equations.md §c, §d.4, §j): tool length L = 0.40 m; stick horizontal along
Z0 (the paper's identification pose, r_BA,y = 0); n = 20 static poses with |AB| uniform in
0.12-0.35 m (A "as close as possible" to B, then back to L - 5 cm); HEX-6 noise
(0.2, 0.2, 0.8) N read as 1σ in sensor axes, with the sensor Z horizontal ("Zhoriz") or
vertical ("Zvert"); no friction, no tare or B-location error (so only sensor noise).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

# Run as a script, Python puts bench/ first on sys.path, where a sibling script named like a
# module would shadow it: drop bench/, add the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402

from scipy import stats  # noqa: E402

from mocap.robot import sar  # noqa: E402

G = 9.81
L = 0.40
B = np.array([0.0, 0.0, 0.0])
EZ = np.array([0.0, 0.0, 1.0])
MOUNTS = ("Zhoriz", "Zvert")

# S0 Table 2: real (mass kg, COM m), calculated (mass, COM), errors (%).
PAPER_T2 = [
    ("Manipulator 1", 1.611, 0.115, 1.538, 0.1129, -4.53, -1.83),
    ("Manipulator 2", 2.593, 0.103, 2.5602, 0.1055, -1.26, 2.43),
    ("Manipulator 3", 3.198, 0.125, 3.2208, 0.1303, 0.71, 4.24),
    ("Manipulator 4", 4.159, 0.1456, 4.206, 0.1398, 1.13, -3.98),
]
PAPER_T2_MEAN = (-0.99, 0.21)
PAPER_T2_SD = (2.58, 3.78)
# S0 Table 3: applied mass (kg), calculated (kg), printed error (%).
PAPER_T3 = [(0.51, 0.5061, -0.765), (1.03, 1.013, -1.650), (2.04, 2.030, +0.490)]
PAPER_EPS_RA = 19.79  # %, Figure 9, "max difference does not exceed 2 N"


def identification_poses(n=20, lo=0.12, hi=0.35):
    ab = np.linspace(lo, hi, n)
    return B - ab[:, None] * EZ


def identify_once(A, F0, mount, rng):
    F = sar.add_sensor_noise(F0, rng=rng, R_0S=mount)
    return sar.identify_inertial(A, B, F, method="regression")


def table2(trials, rng):
    A = identification_poses()
    print("\nTable 2 - inertial identification (relative error %, Monte Carlo over sensor noise)")
    print(f"  {trials} trials per cell, n = 20 poses, |AB| 0.12-0.35 m, 1-D regression (eq 28)")
    hdr = (
        f"  {'':14s} {'paper err':>15s} | "
        + " | ".join(f"{m + ' mean/SD (SE)':>34s}" for m in MOUNTS)
    )
    print(hdr)
    print(f"  {'':14s} {'mass    COM':>15s} | " + " | ".join(f"{'mass':>16s} {'COM':>17s}" for _ in MOUNTS))
    pooled = {m: [] for m in MOUNTS}
    for name, m_true, c_true, _, _, pe_m, pe_c in PAPER_T2:
        F0 = sar.static_forces(A, B, mass_kg=m_true, com_m=c_true, L=L).sensor_force_n
        cells = []
        for mount in MOUNTS:
            out = np.empty((trials, 4))
            for k in range(trials):
                e = identify_once(A, F0, mount, rng)
                out[k] = e.mass_kg, e.com_m, e.mass_se_kg, e.com_se_m
            rel = 100 * (out[:, :2] - [m_true, c_true]) / [m_true, c_true]
            se = 100 * out[:, 2:].mean(0) / [m_true, c_true]
            pooled[mount].append(rel)
            cells.append(
                f"{rel[:, 0].mean():+5.2f}/{rel[:, 0].std(ddof=1):4.2f} ({se[0]:4.2f}) "
                f"{rel[:, 1].mean():+5.2f}/{rel[:, 1].std(ddof=1):4.2f} ({se[1]:4.2f})"
            )
        print(f"  {name:14s} {pe_m:+6.2f}  {pe_c:+6.2f} | " + " | ".join(cells))
    lo, hi = np.sqrt(3 / stats.chi2.ppf([0.975, 0.025], 3))
    print(
        f"  paper over 4 manipulators: mean {PAPER_T2_MEAN[0]:+.2f} / {PAPER_T2_MEAN[1]:+.2f} %, "
        f"SD {PAPER_T2_SD[0]:.2f} / {PAPER_T2_SD[1]:.2f} % "
        f"(95% CI of the true SD: mass {lo * PAPER_T2_SD[0]:.1f}-{hi * PAPER_T2_SD[0]:.1f} %, "
        f"COM {lo * PAPER_T2_SD[1]:.1f}-{hi * PAPER_T2_SD[1]:.1f} %)"
    )
    print("  (SE) = mean standard error reported by identify_inertial")
    for mount in MOUNTS:
        rel = np.stack(pooled[mount])  # (4 manipulators, trials, 2)
        p = rel.reshape(-1, 2)
        # Trial k of each manipulator = one 4-manipulator "paper experiment".
        sd4 = rel.std(axis=0, ddof=1)  # (trials, 2)
        frac = (sd4 >= PAPER_T2_SD).mean(axis=0)
        print(
            f"  ours {mount:6s}: pooled SD mass {p[:, 0].std(ddof=1):.2f} %, COM {p[:, 1].std(ddof=1):.2f} %; "
            f"SD over 4 manipulators >= paper's in {100 * frac[0]:.1f} % (mass) / {100 * frac[1]:.1f} % (COM) "
            "of simulated experiments"
        )


def table3(trials, rng, manip):
    name, m_true, c_true = PAPER_T2[manip][:3]
    A_id = identification_poses()
    F0_id = sar.static_forces(A_id, B, mass_kg=m_true, com_m=c_true, L=L).sensor_force_n
    A = np.tile(B - 0.25 * EZ, (20, 1))  # stick horizontal, |AB| = 0.25 m, 20 samples
    print(f"\nTable 3 - mass hung at the tip (relative error %, {trials} trials; {name}: {m_true} kg, COM {c_true} m)")
    print("  |AB| = 0.25 m, stick horizontal, 20 samples averaged, own identification per trial")
    print(f"  {'mass kg':>8s} {'paper calc':>10s} {'printed':>8s} {'recomputed':>10s} | "
          + " | ".join(f"{m + ' bias/SD':>18s}" for m in MOUNTS))
    for m_hung, m_calc, printed in PAPER_T3:
        FD = np.array([0.0, -m_hung * G, 0.0])
        F0 = sar.static_forces(A, B, mass_kg=m_true, com_m=c_true, L=L, tip_force_n=FD).sensor_force_n
        cells = []
        for mount in MOUNTS:
            rel = np.empty(trials)
            for k in range(trials):
                ide = identify_once(A_id, F0_id, mount, rng)
                F = sar.add_sensor_noise(F0, rng=rng, R_0S=mount)
                est = sar.estimate_tip_force(A, B, F, mass_kg=ide.mass_kg, com_m=ide.com_m, L=L)
                rel[k] = 100 * (-est.force_n[:, 1].mean() / G - m_hung) / m_hung
            cells.append(f"{rel.mean():+6.2f} / {rel.std(ddof=1):5.2f}")
        recomputed = 100 * (m_calc - m_hung) / m_hung
        row = f"  {m_hung:8.2f} {m_calc:10.4f} {printed:+8.3f} {recomputed:+10.3f} | "
        print(row + " | ".join(f"{c:>18s}" for c in cells))


def figure9(rng, manip):
    """Varying vertical tip force 4-8 N, single samples, horizontal stick at |AB| = 0.25 m."""
    name, m_true, c_true = PAPER_T2[manip][:3]
    T = 2000
    t = np.arange(T) / 100.0
    f = 6.0 + 2.0 * np.sin(2 * np.pi * 0.2 * t)  # N, pushed up on the tip
    FD = np.column_stack([np.zeros(T), f, np.zeros(T)])
    A = np.tile(B - 0.25 * EZ, (T, 1))
    F0 = sar.static_forces(A, B, mass_kg=m_true, com_m=c_true, L=L, tip_force_n=FD).sensor_force_n
    A_id = identification_poses()
    F0_id = sar.static_forces(A_id, B, mass_kg=m_true, com_m=c_true, L=L).sensor_force_n
    print(f"\nFigure 9 - varying tip force 4-8 N (sinusoid, vertical), single samples, {name}")
    print(f"  paper: eps_ra = {PAPER_EPS_RA:.2f} %, max |error| < 2 N")
    for mount in MOUNTS:
        F = sar.add_sensor_noise(F0, rng=rng, R_0S=mount)
        for label, (m, c) in (
            ("exact params", (m_true, c_true)),
            ("identified  ", (lambda e: (e.mass_kg, e.com_m))(identify_once(A_id, F0_id, mount, rng))),
        ):
            est = sar.estimate_tip_force(A, B, F, mass_kg=m, com_m=c, L=L)
            s = sar.error_summary(est.force_n[:, 1], f)
            print(
                f"  ours {mount:6s} {label}: eps_ra = {100 * s.eps_ra:5.1f} %, max |error| = {s.max_abs_error:.2f} N, "
                f"RMSE = {s.rmse:.2f} N, bias = {s.bias:+.2f} N"
            )


def random_poses_check(rng):
    """§d.4: 3000 random poses (cone ±15°, |AB| 0.12-0.33 m), one noisy identification."""
    n = 3000
    th = np.radians(15) * np.sqrt(rng.uniform(0, 1, n))
    ph = rng.uniform(0, 2 * np.pi, n)
    u = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    A = B - rng.uniform(0.12, 0.33, n)[:, None] * u
    FD = rng.normal(scale=3.0, size=(n, 3))
    m_true, c_true = PAPER_T2[0][1:3]
    F0 = sar.static_forces(A, B, mass_kg=m_true, com_m=c_true, L=L, tip_force_n=FD).sensor_force_n
    A_id = identification_poses()
    F0_id = sar.static_forces(A_id, B, mass_kg=m_true, com_m=c_true, L=L).sensor_force_n
    print("\nequations.md §d.4 - random poses, single samples (RMS F_D error, N)")
    print(f"  {'':8s} {'axial ours':>10s} {'doc':>5s} {'perp ours':>10s} {'doc':>5s}")
    doc = {"Zhoriz": (0.80, 0.67), "Zvert": (0.26, 1.77)}
    for mount in MOUNTS:
        ide = identify_once(A_id, F0_id, mount, rng)
        F = sar.add_sensor_noise(F0, rng=rng, R_0S=mount)
        est = sar.estimate_tip_force(A, B, F, mass_kg=ide.mass_kg, com_m=ide.com_m, L=L)
        err = est.force_n - FD
        ax = np.sum(err * u, 1)
        perp = np.linalg.norm(err - ax[:, None] * u, axis=1)
        print(
            f"  {mount:8s} {np.sqrt(np.mean(ax**2)):10.2f} {doc[mount][0]:5.2f} "
            f"{np.sqrt(np.mean(perp**2)):10.2f} {doc[mount][1]:5.2f}"
        )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=1500, help="Monte Carlo trials per cell")
    p.add_argument("--seed", type=int, default=20210330)
    p.add_argument("--manipulator", type=int, default=1, choices=range(1, 5),
                   help="manipulator of Table 2 used for Table 3 and Figure 9 (the paper does not say)")
    a = p.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    print(__doc__.split("\n\n")[2].strip())
    table2(a.trials, rng)
    table3(a.trials, rng, a.manipulator - 1)
    figure9(rng, a.manipulator - 1)
    random_poses_check(rng)
    print(f"\nruntime {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
