"""The whole pipeline on a long trial, stage by stage: servo-rate drives beside RK45.

Run from the repository root:

    .venv/bin/python bench/pipeline.py [--minutes 10] [--session DIR] [--methods servo,RK45]

``--methods servo,servo-nounc`` compares the default with the uncertainty switched off and
prints the ratio with / without (wall and CPU, whole pipeline, same process; issue 26's
target is <= 1.35; add ``--warm`` so that neither run pays the first imports).

Makes a synthetic session with one trial of the given length at 100 Hz (``mocap synth DIR
--duration 600 --trials 1``, then ``mocap calibrate``), unless ``--session`` names one
already made, and runs ``pipelines/joint-inputs.toml`` on a copy of the trial once per
drive method (the same pipeline otherwise). Stage times come from each run's
``out/quality.json``. It prints one row per stage with the time of every method and the
ratio to the first (the new default), the totals, and how closely the drives of the two
runs agree (tracking error, current, voltage; ``motors.csv``). Last, it times a few fresh
``mocap run`` processes of the first method from start to exit (``--cli-runs``), which is
what a user waits for: interpreter start and every import included.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Run as a script, Python puts bench/ first on sys.path, where a sibling script named like a
# module would shadow it: drop bench/, add the repository root.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from mocap.pipeline.runner import load_pipeline, run_trial  # noqa: E402

PIPELINE = _HERE.parent / "pipelines" / "joint-inputs.toml"


def make_session(folder: Path, minutes: float) -> Path:
    mocap = [sys.executable, "-m", "mocap.cli"]
    t0 = time.perf_counter()
    subprocess.run([*mocap, "synth", str(folder), "--duration", str(60 * minutes), "--trials", "1"], check=True,
                   stdout=subprocess.DEVNULL)
    subprocess.run([*mocap, "calibrate", str(folder / "calib")], check=True, stdout=subprocess.DEVNULL)
    print(f"session: {folder} ({60 * minutes:g} s trial) made in {time.perf_counter() - t0:.1f} s")
    return folder


def pipeline_with_method(method: str, folder: Path) -> Path:
    """joint-inputs.toml with the dynamics stage's method replaced (nothing else changes);
    a method named ``<method>-nounc`` also switches the uncertainty off (triangulate's
    ``uncertainty = false``), to measure what the uncertainty costs."""
    text = PIPELINE.read_text()
    key = 'method = "servo"'
    if key not in text:
        raise SystemExit(f"{PIPELINE}: no line {key!r} in the dynamics stage")
    drive = method.removesuffix("-nounc")
    text = text.replace(key, f'method = "{drive}"', 1)
    if method.endswith("-nounc"):
        text = text.replace('stage = "triangulate"\n', 'stage = "triangulate"\nuncertainty = false\n', 1)
    path = folder / f"joint-inputs-{method}.toml"
    path.write_text(text)
    return path


def worker_cpu_seconds() -> float:
    """CPU seconds used so far by the report's figure worker (Linux /proc; 0 without one)."""
    import os

    from mocap.pipeline import figures_ahead

    w = figures_ahead._WORKER
    if w is None or not w.alive():
        return 0.0
    try:
        fields = Path(f"/proc/{w.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def run(session: Path, method: str, work: Path):
    trial = session / f"bench_{method}"
    shutil.rmtree(trial, ignore_errors=True)
    shutil.copytree(session / "trial_01", trial, ignore=shutil.ignore_patterns("out", ".staging*"))
    pipe = load_pipeline(pipeline_with_method(method, work))
    t0 = time.perf_counter()
    res = run_trial(pipe, trial, force=True)
    wall = time.perf_counter() - t0
    WORKER_CPU[method] = worker_cpu_seconds() - WORKER_CPU.get("_total", 0.0)
    WORKER_CPU["_total"] = WORKER_CPU[method] + WORKER_CPU.get("_total", 0.0)
    if res.status != "ok":
        raise SystemExit(f"{method}: {res.status}: {res.reason}")
    q = json.loads((trial / "out" / "quality.json").read_text())
    stages = {s["stage"]: float(s["seconds"]) for s in q["parameters"]}
    cpu = {s["stage"]: float(s.get("cpu_seconds", float("nan"))) for s in q["parameters"]}
    return trial, stages, wall, q, cpu


def fresh_cli_runs(session: Path, method: str, work: Path, runs: int) -> list[float]:
    """Wall seconds of ``mocap run`` in a new process, from its start to its exit: the
    interpreter's start, every import and the runner's own work included (the stage table
    above is the stages only, in this already started process)."""
    trial = session / f"bench_cli_{method}"
    pipeline = pipeline_with_method(method, work)
    walls = []
    for _ in range(runs):
        shutil.rmtree(trial, ignore_errors=True)
        shutil.copytree(session / "trial_01", trial, ignore=shutil.ignore_patterns("out", ".staging*"))
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mocap.cli", "run", str(pipeline), str(trial)], check=True,
                       stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
    shutil.rmtree(trial, ignore_errors=True)
    return walls


#: The figure worker's CPU seconds during each method's run (it is not in the process's own).
WORKER_CPU: dict = {}


def agreement(a: Path, b: Path) -> list[str]:
    """Largest and RMS differences of the drives between two runs (motors.csv)."""
    ma, mb = pd.read_csv(a / "out" / "motors.csv"), pd.read_csv(b / "out" / "motors.csv")
    lines = []
    for j, unit, scale, shown in (("phi1", "rad", 180 / np.pi * 3600, "arcsec"), ("phi2", "rad", 180 / np.pi * 3600,
                                                                                  "arcsec"), ("s3", "m", 1e6, "µm")):
        e = (ma[f"{j}_error_{unit}"] - mb[f"{j}_error_{unit}"]).to_numpy() * scale
        i = (ma[f"{j}_current_a"] - mb[f"{j}_current_a"]).to_numpy() * 1e3
        u = (ma[f"{j}_voltage_v"] - mb[f"{j}_voltage_v"]).to_numpy() * 1e3
        peak_e = np.abs(mb[f"{j}_error_{unit}"]).max() * scale
        peak_i = np.abs(mb[f"{j}_current_a"]).max() * 1e3
        lines.append(f"  {j}: tracking error max {np.abs(e).max():.3g} {shown} (peak {peak_e:.3g}), "
                     f"current max {np.abs(i).max():.3g} mA RMS {np.sqrt(np.mean(i * i)):.3g} mA (peak {peak_i:.3g}), "
                     f"voltage max {np.abs(u).max():.3g} mV RMS {np.sqrt(np.mean(u * u)):.3g} mV, "
                     f"saturated samples {int(ma[f'{j}_saturated'].sum())} vs {int(mb[f'{j}_saturated'].sum())}")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--session", type=Path, help="an existing synthetic session (skips synth + calibrate)")
    ap.add_argument("--methods", default="servo,RK45", help="drive methods, the first is the baseline of the ratios")
    ap.add_argument("--warm", action="store_true", help="run the first method once, untimed, so that no timed run "
                    "pays the process's first imports (a fresh `mocap run` does pay them)")
    ap.add_argument("--cli-runs", type=int, default=3, help="then time this many fresh `mocap run` processes "
                    "of the first method, start to exit (0: none)")
    args = ap.parse_args()
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    with tempfile.TemporaryDirectory(prefix="mocap-bench-") as tmp:
        work = Path(tmp)
        session = args.session or make_session(work / "session", args.minutes)
        if args.warm:
            run(session, methods[0], work)
        results = {m: run(session, m, work) for m in methods}
        first = methods[0]
        print(f"\npipeline {PIPELINE.name}, {results[first][3]['dynamics']['n_frames']} frames at "
              f"{results[first][3]['rate_hz']:g} Hz; wall seconds and CPU seconds of the process per stage "
              "(quality.json 'seconds', 'cpu_seconds'); on a busy shared machine CPU time is the stable figure")
        for what, idx in (("wall", 1), ("CPU", 4)):
            print(f"\n{what} time")
            # two spaces before each heading keep the columns apart when a heading is wider than 12
            print(f"{'stage':18s}" + "".join(f"  {m + ' (s)':>12s}" for m in methods)
                  + "".join(f"  {m + '/' + first:>12s}" for m in methods[1:]))
            for s in results[first][idx]:
                base = results[first][idx][s]
                row = f"{s:18s}" + "".join(f"{results[m][idx].get(s, float('nan')):14.2f}" for m in methods)
                row += "".join(f"{results[m][idx].get(s, float('nan')) / base:14.1f}" if base > 0 else f"{'-':>14s}"
                               for m in methods[1:])
                print(row)
            tot = {m: sum(results[m][idx].values()) for m in methods}
            print(f"{'whole pipeline':18s}" + "".join(f"{tot[m]:14.2f}" for m in methods)
                  + "".join(f"{tot[m] / tot[first]:14.1f}" for m in methods[1:]))
            rec = {m: results[m][idx].get("reconstruct") for m in methods}
            if rec[first] is not None:       # issue 29: the reconstruct stage's share (goal: <= 15 %)
                print(f"{'reconstruct share':18s}" + "".join(f"{100 * rec[m] / tot[m]:13.1f}%" if rec[m] is not None
                                                            else f"{'-':>14s}" for m in methods))
        rq = results[first][3].get("reconstruction")
        if rq is not None:                   # what the reconstruct stage had to do on this trial
            print(f"reconstruct: {rq['n_frames_reconstructed']} of {rq['n_frames_attempted']} partly seen frames "
                  f"placed ({rq['n_frames_dropped']} dropped), "
                  + ", ".join(f"{k} {v['n_reconstructed']}" for k, v in rq["markers"].items()) + " samples")
        for m in methods:                       # what the uncertainty costs: with / without, same process
            if f"{m}-nounc" in results:
                w_on, w_off = results[m][2], results[f"{m}-nounc"][2]
                c_on, c_off = sum(results[m][4].values()), sum(results[f"{m}-nounc"][4].values())
                # the report's figures are drawn by the worker or, when it is late, by the report
                # stage itself: only the sum of both is the same work from run to run
                k_on, k_off = c_on + WORKER_CPU.get(m, 0.0), c_off + WORKER_CPU.get(f"{m}-nounc", 0.0)
                print(f"uncertainty ({m}): whole pipeline with / without uncertainty = {w_on / w_off:.3f} wall "
                      f"({w_on:.2f} / {w_off:.2f} s), {c_on / c_off:.3f} CPU ({c_on:.2f} / {c_off:.2f} s), "
                      f"{k_on / k_off:.3f} CPU with the figure worker ({k_on:.2f} / {k_off:.2f} s); target <= 1.35")
        print("figure worker (a second process drawing the report's figures during the run), CPU s: "
              + ", ".join(f"{m} {WORKER_CPU.get(m, 0.0):.2f}" for m in methods))
        for m in methods:
            d = results[m][3]["dynamics"]
            print(f"{m}: drive simulation {d['solver']['wall_time_s']:.2f} s, servo rate {d['solver'].get('servo_rate_hz')}, "
                  f"nfev {d['solver']['nfev']}")
        for m in methods[1:]:
            print(f"agreement {first} vs {m} (differences; peaks of {m} in brackets):")
            print("\n".join(agreement(results[first][0], results[m][0])))
        if args.cli_runs > 0:
            walls = fresh_cli_runs(session, first, work, args.cli_runs)
            print(f"fresh `mocap run` processes ({first}), interpreter start to exit, wall s: "
                  + ", ".join(f"{w:.2f}" for w in walls) + f" (median {np.median(walls):.2f})")


if __name__ == "__main__":
    main()
