"""Coverage of the torque SDs (torques.csv ``*_sd_*``) on synthetic sessions, per class of sample.

Run from the repository root::

    .venv/bin/python bench/uncertainty_torques.py [--seeds 32] [--duration 20]

Each session (``mocap.synth`` defaults: 4 cameras, 0.5 px, random occlusions, three short
blind windows the fill bridges and one longer than ``max_gap_s``, which leaves segment ends;
tremor off) runs triangulate -> fill -> low-pass -> derivatives -> kinematics -> RCM ->
joints.csv -> dynamics (the shipped RCM robot). The truth of a torque is the true markers
through the same filter (same segments) and differences, the true trocar, the run's RCM
frame and robot, then the same inverse dynamics (tests/torque_harness.py). Printed: the share
of samples within 1.96 SD of the truth, pooled over the sessions, per torque column and
class (mocap.conditioning.uncertainty.sample_classes: filled; within 20 samples of a filled
one; within 3 x rate / cutoff of a segment end; interior), and the RMS of (error / SD) per
class.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers import make_calibrated_session, run_ok  # noqa: E402
from torque_harness import CLASSES, TORQUE_QUANTITIES, torque_coverage, write_torque_pipeline  # noqa: E402


def coverage(seeds, duration_s, work: Path) -> dict:
    totals = {q: {c: [0, 0] for c in CLASSES} for q in TORQUE_QUANTITIES}
    z2 = {q: {c: [] for c in CLASSES} for q in TORQUE_QUANTITIES}
    for seed in seeds:
        root = work / f"t{seed}"
        session = make_calibrated_session(root, seed=seed, duration_s=duration_s, tremor_scale=0.0)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            run_ok(write_torque_pipeline(root / "p.toml"), root / "trial_01", force=True)
        res = torque_coverage(root / "trial_01", session.trials[0])
        line = []
        for q in TORQUE_QUANTITIES:
            for c in CLASSES:
                h, n = res[q][c]
                totals[q][c][0] += h
                totals[q][c][1] += n
                if res[q]["rms_z"][c] is not None:
                    z2[q][c].append((res[q]["rms_z"][c] ** 2, n))
            h, n = res[q]["interior"]
            line.append(f"{100 * h / max(n, 1):6.1f}")
        print(f"seed {seed:3d} interior  " + " ".join(line), flush=True)
    return totals, z2


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=32)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        print("per seed, interior share within 1.96 SD (%): " + " ".join(TORQUE_QUANTITIES))
        totals, z2 = coverage(range(args.first_seed, args.first_seed + args.seeds), args.duration, Path(tmp))
    print(f"\nPooled over {args.seeds} sessions of {args.duration:g} s: share within 1.96 SD (samples)")
    print(f"{'torque':22s}" + "".join(f"{c:>20s}" for c in CLASSES))
    for q in TORQUE_QUANTITIES:
        cells = []
        for c in CLASSES:
            h, n = totals[q][c]
            cells.append(f"{100 * h / n:.1f}% ({n})" if n else "-")
        print(f"{q:22s}" + "".join(f"{x:>20s}" for x in cells))
    print("\nRMS of error / SD (pooled, sample-weighted)")
    print(f"{'torque':22s}" + "".join(f"{c:>20s}" for c in CLASSES))
    for q in TORQUE_QUANTITIES:
        cells = []
        for c in CLASSES:
            v = z2[q][c]
            cells.append(f"{np.sqrt(sum(a * n for a, n in v) / sum(n for _, n in v)):20.2f}" if v else f"{'-':>20s}")
        print(f"{q:22s}" + "".join(cells))


if __name__ == "__main__":
    main()
