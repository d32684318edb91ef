"""Coverage of the uncertainty's ±1.96σ intervals, and what the uncertainty costs.

Run from the repository root::

    .venv/bin/python bench/uncertainty.py [--seeds 40] [--duration 20] [--trocar-sessions 300] [--cost-duration 600]

1. Coverage on synthetic sessions (truth known): the share of measured interior samples
   whose ±1.96σ interval holds the truth, for position, velocity, φ1, φ2 and s3, per seed
   and pooled (40 seeds by default: the calibration's error is one draw per session, so
   the per-session share of s3 scatters by ±6 % and 6 sessions leave the pooled share
   uncertain by ±2.4 %). The truth is the tremor-free motion through the same filter,
   differences and IK (tests/uncertainty_harness.py says why).
2. The trocar: the share of cheap simulated sessions (shaft markers with known noise, the
   trocar fit alone) whose true trocar lies inside the 95 % ellipsoid, for the model-based
   and the block-sandwich covariance; and the share of the pipeline sessions above.
3. The cost: the pipeline (triangulate -> fill -> low-pass -> derivatives -> kinematics.csv
   -> RCM -> joints.csv) on a 10-minute trial with and without ``uncertainty``, in the same
   run, interleaved, best of two, in CPU seconds (``time.process_time``). The dynamics and report stages, which the uncertainty does not touch,
   are left out, so the ratio is an upper bound for the shipped joint-inputs pipeline.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]  # keep bench/ scripts from shadowing modules
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from mocap.pipeline.runner import load_pipeline, run_trial  # noqa: E402
from mocap.robot import estimate_trocar, trocar_covariance, trocar_covariance_sandwich  # noqa: E402
from helpers import make_calibrated_session  # noqa: E402
from uncertainty_harness import (  # noqa: E402
    simulated_trocar_session,
    trial_coverage,
    trial_coverage_by_class,
    write_class_coverage_pipeline,
    write_coverage_pipeline,
)

CHI2_3_95 = 7.814727903251178
QUANTITIES = ("position", "velocity", "phi1", "phi2", "s3")


def _run(pipe, trial):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.process_time()
        r = run_trial(load_pipeline(pipe), trial, force=True)
        dt = time.process_time() - t0          # CPU seconds: the machine may be shared
    if r.status != "ok":
        raise SystemExit(f"pipeline failed on {trial}: {r.reason}")
    return dt


def coverage_table(seeds, duration_s, work: Path):
    totals = {q: [0, 0] for q in QUANTITIES}
    d2 = []
    print(f"Coverage of ±1.96σ on measured interior samples ({duration_s:g} s sessions)")
    print("seed  " + "  ".join(f"{q:>9}" for q in QUANTITIES) + "   trocar d²")
    for seed in seeds:
        root = work / f"cov{seed}"
        session = make_calibrated_session(root, seed=seed, duration_s=duration_s)
        _run(write_coverage_pipeline(root / "p.toml"), root / "trial_01")
        res = trial_coverage(root / "trial_01", session.trials[0])
        d2.append(res.pop("trocar_mahalanobis2"))
        for q in QUANTITIES:
            totals[q][0] += res[q][0]
            totals[q][1] += res[q][1]
        print(f"{seed:4d}  " + "  ".join(f"{100 * res[q][0] / max(res[q][1], 1):8.1f}%" for q in QUANTITIES)
              + f"   {d2[-1]:8.2f}")
    print("all   " + "  ".join(f"{100 * totals[q][0] / totals[q][1]:8.1f}%" for q in QUANTITIES)
          + f"   {100 * np.mean(np.array(d2) <= CHI2_3_95):6.0f}% inside")
    return totals


#: Synthetic sessions of the per-class table: more deliberate windows than the default session,
#: short ones (0.05-0.15 s, filled) and long ones (0.3-0.6 s, left missing: segment ends).
CLASS_SESSION = dict(n_short_windows=6, n_long_windows=3, edge_windows=True)


def class_table(seeds, duration_s, work: Path, *, torques=False):
    """Coverage per class of sample (filled, near a fill, near a segment end, interior), pooled."""
    from mocap.conditioning.uncertainty import SAMPLE_CLASSES

    totals: dict = {}
    for seed in seeds:
        root = work / f"cls{seed}"
        session = make_calibrated_session(root, seed=1000 + seed, duration_s=duration_s, **CLASS_SESSION)
        _run(write_class_coverage_pipeline(root / "p.toml", torques=torques), root / "trial_01")
        res = trial_coverage_by_class(root / "trial_01", session.trials[0])
        for q, by in res.items():
            for c, (h, n) in by.items():
                tot = totals.setdefault(q, {}).setdefault(c, [0, 0])
                tot[0] += h
                tot[1] += n
    print(f"\nCoverage of ±1.96σ per class of sample, {len(seeds)} sessions of {duration_s:g} s "
          f"({CLASS_SESSION}, fill max_gap_s 0.15 s)")
    print(f"{'':>24}" + "".join(f"{c:>18}" for c in SAMPLE_CLASSES))
    for q, by in totals.items():
        cells = "".join(f"{100 * by[c][0] / by[c][1]:8.1f}% of {by[c][1]:6d}" if by[c][1] else f"{'-':>18}"
                        for c in SAMPLE_CLASSES)
        print(f"{q:>24}{cells}")
    return totals


def trocar_table(n_sessions):
    rng = np.random.default_rng(2026)
    inside = {"model": 0, "sandwich": 0}
    for _ in range(n_sessions):
        M, cov, C = simulated_trocar_session(rng, n_frames=120)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            c = estimate_trocar(M).point_m
        e = c - C
        inside["model"] += e @ np.linalg.solve(trocar_covariance(M, cov, c).covariance_m2, e) <= CHI2_3_95
        inside["sandwich"] += e @ np.linalg.solve(trocar_covariance_sandwich(M, c), e) <= CHI2_3_95
    print(f"\nTrocar inside its 95 % ellipsoid, {n_sessions} simulated sessions (120 frames, noise 0.8/0.8/2.0 mm): "
          f"model {100 * inside['model'] / n_sessions:.1f} %, sandwich {100 * inside['sandwich'] / n_sessions:.1f} %")


def cost(duration_s, work: Path):
    root = work / "cost"
    make_calibrated_session(root, seed=3, duration_s=duration_s)
    trial = root / "trial_01"
    on, off = write_coverage_pipeline(root / "on.toml"), write_coverage_pipeline(root / "off.toml", uncertainty=False)
    runs = {"off": [], "on": []}
    for _ in range(2):                       # interleaved, so a change of machine load hits both
        runs["off"].append(_run(off, trial))
        runs["on"].append(_run(on, trial))
    t_off, t_on = min(runs["off"]), min(runs["on"])
    print(f"\nCost on a {duration_s:g} s trial ({int(duration_s * 100):,} frames x 2 markers x 4 cameras), CPU seconds: "
          f"without {t_off:.2f} s, with {t_on:.2f} s, ratio {t_on / t_off:.3f} (+{100 * (t_on / t_off - 1):.1f} %)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--class-seeds", type=int, default=32, help="sessions of the per-class coverage table")
    ap.add_argument("--torques", action="store_true", help="also run the RCM dynamics and cover the torques")
    ap.add_argument("--trocar-sessions", type=int, default=300)
    ap.add_argument("--cost-duration", type=float, default=600.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        if args.seeds:
            coverage_table(range(args.seeds), args.duration, work)
        if args.class_seeds:
            class_table(range(args.class_seeds), args.duration, work, torques=args.torques)
        if args.trocar_sessions:
            trocar_table(args.trocar_sessions)
        if args.cost_duration:
            cost(args.cost_duration, work)


if __name__ == "__main__":
    main()
