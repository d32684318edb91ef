"""``mocap study`` on 200 ten-minute trials: wall and CPU time, and peak memory against the trial count.

Run from the repository root:

    .venv/bin/python bench/study.py [--work DIR] [--trials 50,200] [--minutes 10] [--base-s 20]

Makes one short trial through the pipeline (``mocap synth --duration BASE_S``, ``mocap
calibrate``, ``pipelines/joint-inputs.toml``: a real joints.csv and torques.csv with SD
columns), replicates its rows to ``--minutes`` (frames and times renumbered, so each file is
a ten-minute trial of 60,000 rows at 100 Hz), and lays out the largest trial count as
trial folders whose ``out/`` files are hard links to those two files (the disk holds one
copy; every trial is read and parsed on its own). Then, each in a fresh process:

- **read alone** (the baseline): the study's reader (:func:`mocap.io.study.read_trial_samples`)
  on every trial's joints.csv and torques.csv, the arrays dropped after each: the least
  any study of these files costs, and the peak memory of holding one trial;
- **study, cold**: :func:`mocap.pipeline.study.run_study` with the example catalogue, an
  empty cache: it parses every CSV file, writes the cache and makes the percentile passes
  over it, then writes study.json, study.csv and report.html;
- **study, warm**: the same again, the cache in place (a second study of the same trials:
  another catalogue, another grouping);
- **study, warm, traced**: the warm study under ``tracemalloc`` and without report.html
  (whose figures tracemalloc slows the most, and whose memory does not depend on the trials):
  its peak is the memory Python and numpy hold at once for the aggregation (the resident
  size adds the interpreter, the libraries and the allocator's slack), the column that must
  not grow with the trial count once the percentiles' collections reach their cap.

It prints per trial count the wall and CPU seconds, the peak resident memory (ru_maxrss)
of each process, and their ratios: the study's time over reading alone, its memory over
reading alone (memory independent of the trial count: the same ratio at 50 and 200 trials).
The target of issue 28: 200 trials aggregated in at most 10 s.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PIPELINE = ROOT / "pipelines" / "joint-inputs.toml"
MOTORS = ROOT / "mocap" / "data" / "motors_example.toml"

CHILD = r"""
import json, resource, sys, time, tracemalloc
sys.path.insert(0, {root!r})
mode, trials, out = sys.argv[1], json.loads(sys.argv[2]), sys.argv[3]
if mode == "traced":
    tracemalloc.start()
t0, c0 = time.perf_counter(), time.process_time()
if mode == "read":
    from mocap.io.robot import load_robot_config
    from mocap.io.study import read_trial_samples
    joints = load_robot_config("rcm").joints
    n = 0
    for t in trials:
        s = read_trial_samples(t + "/out", joints)
        n += s["kin.frame"].size
        del s
    passes = 0
else:
    from mocap.pipeline.study import run_study
    res = run_study(trials, out, motors={motors!r}, report=mode != "traced")
    passes = res.passes
traced = tracemalloc.get_traced_memory()[1] / 2 ** 20 if mode == "traced" else None
print(json.dumps({{"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0, "passes": passes,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "traced_mb": traced}}))
"""


def _mocap(*args):
    subprocess.run([sys.executable, "-m", "mocap.cli", *map(str, args)], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env={**os.environ, "PYTHONPATH": str(ROOT)})


def make_trials(work: Path, n: int, minutes: float, base_s: float) -> list:
    """``n`` trial folders of ``minutes`` each (hard links to one replicated trial)."""
    import pandas as pd

    base = work / "base"
    if not (base / "trial_01" / "out" / "torques.csv").is_file():
        _mocap("synth", base, "--duration", base_s, "--trials", 1, "--seed", 2, "--overwrite")
        _mocap("calibrate", base / "calib")
        _mocap("run", PIPELINE, base / "trial_01")
    src = base / "trial_01" / "out"
    long = work / "long"
    if not (long / "torques.csv").is_file():
        long.mkdir(parents=True, exist_ok=True)
        joints = pd.read_csv(src / "joints.csv", keep_default_na=False, dtype=str)
        torques = pd.read_csv(src / "torques.csv", keep_default_na=False, dtype=str)
        n_rows = len(joints)
        reps = int(round(minutes * 60 * 100 / n_rows))
        for name, df in (("joints.csv", joints), ("torques.csv", torques)):
            parts = []
            for k in range(reps):
                d = df.copy()
                frames = d["frame"].astype(int) + k * n_rows
                d["frame"] = frames.astype(str)
                d["time_s"] = (frames / 100.0).map(lambda x: f"{x:.9g}")
                parts.append(d)
            pd.concat(parts, ignore_index=True).to_csv(long / name, index=False)
        shutil.copy2(src / "quality.json", long / "quality.json")
    trials = []
    for i in range(n):
        t = work / "trials" / f"trial_{i:03d}"
        if not (t / "out" / "torques.csv").is_file():
            (t / "out").mkdir(parents=True, exist_ok=True)
            for name in ("joints.csv", "torques.csv", "quality.json"):
                if not (t / "out" / name).exists():
                    os.link(long / name, t / "out" / name)
        trials.append(str(t))
    return trials


def child(mode, trials, out) -> dict:
    code = CHILD.format(root=str(ROOT), motors=str(MOTORS))
    r = subprocess.run([sys.executable, "-c", code, mode, json.dumps(trials), str(out)], check=True,
                       capture_output=True, text=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="Folder for the trials (default: a temporary one, removed).")
    ap.add_argument("--trials", default="50,200")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--base-s", type=float, default=20.0)
    a = ap.parse_args(argv)
    counts = [int(x) for x in a.trials.split(",")]
    tmp = None
    work = a.work
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="mocap-bench-study-")
        work = Path(tmp.name)
    try:
        t0 = time.perf_counter()
        trials = make_trials(work, max(counts), a.minutes, a.base_s)
        rows = int(sum(1 for _ in open(Path(trials[0]) / "out" / "joints.csv"))) - 1
        print(f"trials of {a.minutes:g} min ({rows} rows of joints.csv each), made in {time.perf_counter() - t0:.0f} s")
        print("| trials | run | wall s | CPU s | passes | peak RSS MB | wall / read alone | RSS / read alone "
              "| Python-held peak MB |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for n in counts:
            sel = trials[:n]
            out = work / f"study_{n}"
            shutil.rmtree(out, ignore_errors=True)
            base = child("read", sel, out)
            runs = [("read alone", base), ("study, cold", child("study", sel, out)),
                    ("study, warm", child("study", sel, out)), ("study, warm, traced", child("traced", sel, out))]
            for name, r in runs:
                held = "–" if r["traced_mb"] is None else f"{r['traced_mb']:.0f}"
                print(f"| {n} | {name} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['passes']} | {r['rss_mb']:.0f} | "
                      f"{r['wall_s'] / base['wall_s']:.2f} | {r['rss_mb'] / base['rss_mb']:.2f} | {held} |")
            cache = sum(p.stat().st_size for p in (out / "cache").glob("*.bin")) / 1e9
            print(f"|  | cache of {n} trials: {cache:.2f} GB |  |  |  |  |  |  |  |")
            shutil.rmtree(out, ignore_errors=True)
    finally:
        if tmp is not None:
            tmp.cleanup()


if __name__ == "__main__":
    main()
