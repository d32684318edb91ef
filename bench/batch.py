"""Batch processing: 20 synthetic trials through joint-inputs with --jobs 1, --jobs 2, and on
a Dask cluster of two worker processes on this machine (``mocap run --scheduler``).

Run from the repository root:
``.venv/bin/python bench/batch.py [--trials 20] [--duration 10] [--runs 1,2,cluster]``.
Prints the wall time of each run and the ratios: --jobs 2 against --jobs 1 (target >= 1.7
on two cores), and the cluster's throughput against --jobs 2 (target >= 0.9; the cluster
is started before its clock starts, as a running cluster would be, and its worker
processes import mocap on their first trial, which the forked pool does not need to).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]  # keep bench/ scripts from shadowing modules
sys.path.insert(0, str(ROOT))

from mocap.cli import one_blas_thread_per_process  # noqa: E402  (imports no numpy)

one_blas_thread_per_process()   # as `mocap run --jobs N` (N > 1) does, before numpy is imported

from mocap.synth.session import write_session  # noqa: E402
from mocap.pipeline.runner import load_pipeline, run_pipeline  # noqa: E402
from mocap.pipeline.steps_camera import calibrate_folder  # noqa: E402
from mocap.synth.lab import make_session  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--runs", default="1,2,cluster", help="which of 1 (--jobs 1), 2 (--jobs 2), cluster to time")
    ap.add_argument("--rounds", type=int, default=2, help="the trials in this many interleaved rounds, so that "
                    "a change in the machine's load falls on every run alike")
    args = ap.parse_args()
    runs = args.runs.split(",")
    spec = load_pipeline(ROOT / "pipelines" / "joint-inputs.toml")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "session"
        t0 = time.perf_counter()
        write_session(make_session(seed=5, duration_s=args.duration, n_trials=args.trials), root)
        calibrate_folder(root / "calib")
        print(f"{args.trials} synthetic trials of {args.duration:g} s written and calibrated in "
              f"{time.perf_counter() - t0:.1f} s; pipeline: {spec.name} ({len(spec.stages)} stages)")
        trials = sorted(root.glob("trial_*"))
        times, ok = dict.fromkeys(runs, 0.0), dict.fromkeys(runs, 0)
        with _running_cluster("cluster" in runs) as address:
            for chunk in (trials[i::args.rounds] for i in range(args.rounds)):
                for run in runs:
                    for t in chunk:
                        shutil.rmtree(t / "out", ignore_errors=True)
                    where = {"cluster": address} if run == "cluster" else {"jobs": int(run)}
                    t0 = time.perf_counter()
                    results = run_pipeline(spec, chunk, force=True, **where)
                    times[run] += time.perf_counter() - t0
                    ok[run] += sum(r.status == "ok" for r in results)
                print("  round done: " + ", ".join(f"{run} {times[run]:.1f} s" for run in runs), flush=True)
        for run in runs:
            label = "cluster (2 workers)" if run == "cluster" else f"--jobs {run}"
            print(f"  {label:>19}: {times[run]:6.1f} s  ({ok[run]}/{len(trials)} ok, "
                  f"{times[run] / len(trials):.2f} s per trial)")
        if "1" in times and "2" in times:
            print(f"  speed-up --jobs 2 / --jobs 1: {times['1'] / times['2']:.2f} x (target >= 1.7 on two cores)")
        if "2" in times and "cluster" in times:
            print(f"  throughput cluster / --jobs 2: {times['2'] / times['cluster']:.2f} (target >= 0.9)")


@contextmanager
def _running_cluster(wanted: bool):
    """The address of a 2-worker localhost Dask cluster (one thread per worker process), or None."""
    if not wanted:
        yield None
        return
    from distributed import LocalCluster

    t0 = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster:
        print(f"  (a 2-worker Dask cluster started in {time.perf_counter() - t0:.1f} s, not counted)")
        yield cluster.scheduler_address


if __name__ == "__main__":
    main()
