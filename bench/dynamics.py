"""Time inverse dynamics and the drive simulation of a long trial against its duration.

Run from the repository root:  .venv/bin/python bench/dynamics.py [--minutes 10] [--rate 100]
                                    [--methods servo,RK45,LSODA] [--modes decoupled,coupled] [--robot rcm]

The trial is synthetic and smooth: for the RCM, φ1, φ2 and s3 are sums of three slow sines
(0.05-0.6 Hz, ±25°, ±20°, 0.06-0.16 m; the surgeon-like range of mocap.synth) with exact
derivatives; for the SAR, q1..q3 move ±5 cm and q4, q5 ±15°. The shipped robot
configuration is used as is. For each (mode, ODE method) the script prints the wall time,
the trajectory's duration and their ratio (real-time factor: > 1 is faster than real time),
the solver's function evaluations, and the peak tracking error and current as a sanity
check that the runs agree.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

# Run as a script, Python puts bench/ first on sys.path, where a sibling script named like a
# module would shadow it: drop bench/, add the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402

from mocap.robot import dynamics as dyn  # noqa: E402
from mocap.core.errors import MocapWarning  # noqa: E402
from mocap.io.robot import load_robot_config  # noqa: E402


def sines(t, offset, amps, freqs, phases):
    """Sum of sines and its first two exact derivatives."""
    q = np.full_like(t, offset)
    v = np.zeros_like(t)
    a = np.zeros_like(t)
    for A, f, p in zip(amps, freqs, phases):
        w = 2 * np.pi * f
        q += A * np.sin(w * t + p)
        v += A * w * np.cos(w * t + p)
        a -= A * w * w * np.sin(w * t + p)
    return q, v, a


def synthetic_joints(cfg, minutes: float, rate: float, seed: int = 1) -> dict:
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(minutes * 60 * rate)) + 1) / rate
    cols = {"frame": np.arange(t.size), "time_s": t}
    for j in cfg.joints:
        if cfg.name == "rcm":
            offset, span = {"phi1": (0.0, np.radians(25)), "phi2": (0.0, np.radians(20)), "s3": (0.11, 0.05)}[j.name]
        else:
            offset, span = (0.0, 0.05) if j.kind == "prismatic" else (0.0, np.radians(15))
        amps = span * np.array([0.55, 0.3, 0.15])
        freqs = rng.uniform([0.05, 0.15, 0.35], [0.1, 0.3, 0.6])
        q, v, a = sines(t, offset, amps, freqs, rng.uniform(0, 2 * np.pi, 3))
        cols[j.position_column], cols[j.velocity_column], cols[j.acceleration_column] = q, v, a
    return cols


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--robot", default="rcm", help="rcm, sar or a robot TOML")
    ap.add_argument("--methods", default="servo,RK45,LSODA",
                    help="comma-separated: servo (discrete PID at the servo rate) and solve_ivp methods")
    ap.add_argument("--modes", default="decoupled,coupled")
    args = ap.parse_args(argv)

    cfg = load_robot_config(args.robot)
    J = synthetic_joints(cfg, args.minutes, args.rate)
    if cfg.support is not None:  # the SAR's support B at a fixed |AB| (the loads only need the distance)
        J[cfg.support.distance_column] = np.full_like(J["time_s"], 0.25)
    duration = J["time_s"][-1]
    n = J["time_s"].size
    print(f"robot {cfg.name}: {len(cfg.joints)} joints ({len(cfg.actuated)} driven), trial {duration:.0f} s at "
          f"{args.rate:g} Hz ({n} frames)")

    import scipy.signal  # noqa: F401  (loaded before timing, as in the pipeline, where the low-pass stage loads it)

    robot = dyn.build_robot(cfg)
    s = dyn.joint_samples(J, cfg)
    t0 = time.perf_counter()
    tau, _, _ = dyn.joint_loads(robot, s)   # rnea and gravity (minus the support reaction, SAR)
    t_id = time.perf_counter() - t0
    print(f"{'stage':<34}{'wall s':>9}{'trial s':>9}{'RT factor':>11}{'nfev':>10}"
          f"{'peak err':>12}{'peak |i| A':>12}")
    print(f"{'inverse dynamics (rnea + gravity)':<34}{t_id:>9.3f}{duration:>9.0f}{duration / t_id:>11.0f}"
          f"{'':>10}{'':>12}{'':>12}")
    first = cfg.actuated[0]
    unit = "arcsec" if first.kind == "revolute" else "um"
    scale = 206264.8 if first.kind == "revolute" else 1e6
    for mode in args.modes.split(","):
        for method in args.methods.split(","):
            if method == "servo" and mode == "coupled":
                continue  # the servo-rate simulation is decoupled only
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MocapWarning)
                res = dyn.simulate_robot_drives(robot, s.time_s, s.q, s.v, s.a, tau=tau, mode=mode, method=method,
                                                rtol=cfg.simulation.rtol, support_distance_m=s.support_distance_m)
            wall = time.perf_counter() - t0
            err = np.abs(res.error[:, 0]).max() * scale
            label = f"drives {mode} {method}"
            print(f"{label:<34}{wall:>9.2f}{duration:>9.0f}{duration / wall:>11.1f}{res.nfev:>10d}"
                  f"{err:>8.2f} {unit:<3}{np.abs(res.current_a).max():>12.4f}")
    print(f"(peak err: tracking error of joint {first.name}; RT factor = trial duration / wall time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
