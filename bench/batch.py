"""Batch processing: 20 synthetic trials through joint-inputs with --jobs 1 and --jobs 2.

Run from the repository root: ``.venv/bin/python bench/batch.py [--trials 20] [--duration 10]``.
Prints the wall time of each run and their ratio (target >= 1.7 on two cores).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]  # bench/signal.py shadows stdlib
sys.path.insert(0, str(ROOT))

from mocap.synth.session import write_session  # noqa: E402
from mocap.pipeline.runner import load_pipeline, run_pipeline  # noqa: E402
from mocap.pipeline.steps_camera import calibrate_folder  # noqa: E402
from mocap.synth.lab import make_session  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    spec = load_pipeline(ROOT / "pipelines" / "joint-inputs.toml")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "session"
        t0 = time.perf_counter()
        write_session(make_session(seed=5, duration_s=args.duration, n_trials=args.trials), root)
        calibrate_folder(root / "calib")
        print(f"{args.trials} synthetic trials of {args.duration:g} s written and calibrated in "
              f"{time.perf_counter() - t0:.1f} s; pipeline: {spec.name} ({len(spec.stages)} stages)")
        trials = sorted(root.glob("trial_*"))
        times = {}
        for jobs in (1, 2):
            for t in trials:
                shutil.rmtree(t / "out", ignore_errors=True)
            t0 = time.perf_counter()
            results = run_pipeline(spec, trials, jobs=jobs, force=True)
            times[jobs] = time.perf_counter() - t0
            ok = sum(r.status == "ok" for r in results)
            print(f"  --jobs {jobs}: {times[jobs]:6.1f} s  ({ok}/{len(trials)} ok, "
                  f"{times[jobs] / len(trials):.2f} s per trial)")
        print(f"  speed-up --jobs 2 / --jobs 1: {times[1] / times[2]:.2f} x (target >= 1.7 on two cores)")


if __name__ == "__main__":
    main()
