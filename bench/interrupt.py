"""How fast an interrupt stops ``mocap run --jobs 2``, and how much it prints (issue 24).

Run from the repository root: ``.venv/bin/python bench/interrupt.py [--trials 6] [--reps 3]``
(about 1 min on two cores; each kind of signal's median is printed).

Writes a synthetic session, runs the pipeline once over it (the "previous outputs"), then,
for SIGINT sent to the process group (what Ctrl-C in a terminal does) and for one SIGTERM
sent to the main process (``kill PID``), starts ``mocap run PIPELINE TRIALS --force --jobs 2``
with its progress bar on a pseudo-terminal, waits until the first trial has published its
outputs, sends the signal and measures the time until the command has exited. Each line
gives that time, the exit status, the number of stderr lines, whether stderr holds a
traceback or "Exception ignored" (there or on the terminal), the trials finished / kept, and
staging folders left.
Target: every stop within 2 s, one stderr line, nothing left behind. The behaviour (not the
speed) is tested by tests/pipeline/test_interrupt.py.
"""

from __future__ import annotations

import argparse
import os
import pty
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _mocap(*args):
    return [sys.executable, "-m", "mocap.cli", *map(str, args)]


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("COLUMNS", "100")
    return env


def _stamp(trial: Path):
    q = trial / "out" / "quality.json"
    return q.stat().st_mtime_ns if q.is_file() else None


def one_run(pipeline, trials, signum, jobs, to_group):
    """Interrupt one run after its first publication; a dict of what was seen."""
    before = {t: (_stamp(t), (t / "out" / "quality.json").read_bytes()) for t in trials}
    master, slave = pty.openpty()          # stdout a terminal: rich draws its live progress bar
    proc = subprocess.Popen(_mocap("run", pipeline, *trials, "--force", "--jobs", jobs), stdout=slave,
                            stderr=subprocess.PIPE, cwd=ROOT, env=_env(), start_new_session=True)
    os.close(slave)
    t_start = time.monotonic()
    sent = None
    shown = bytearray()        # what reached the terminal (rich's live display sends sys.stderr there)
    try:
        while proc.poll() is None:
            ready, _, _ = select.select([master], [], [], 0.02)
            if ready:
                try:
                    shown.extend(os.read(master, 65536))    # drain the terminal
                except OSError:
                    pass
            if sent is None and any(_stamp(t) != before[t][0] for t in trials):
                time.sleep(0.1)                     # the progress bar has counted it
                sent = time.monotonic()
                if to_group:
                    os.killpg(proc.pid, signum)
                else:
                    os.kill(proc.pid, signum)
            if time.monotonic() - t_start > 600:
                proc.kill()
        t_end = time.monotonic()
    finally:
        os.close(master)
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    finished = [t for t in trials if _stamp(t) != before[t][0]]
    kept = [t for t in trials if (t / "out" / "quality.json").read_bytes() == before[t][1]]
    staging = [p for t in trials for p in (t / "out").glob(".staging-*")]
    lines = [ln for ln in err.splitlines() if ln.strip()]
    term = shown.decode(errors="replace")
    return {"seconds": None if sent is None else t_end - sent, "status": proc.returncode, "lines": len(lines),
            "traceback": "Traceback" in err + term, "ignored": "Exception ignored" in err + term,
            "finished": len(finished), "kept": len(kept), "staging": len(staging),
            "first": lines[0] if lines else "", "stderr": err}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--duration", type=float, default=8.0, help="seconds of each synthetic trial")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--pipeline", default=str(ROOT / "pipelines" / "joint-inputs.toml"))
    ap.add_argument("--show", action="store_true", help="print the stderr of each run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "session"
        subprocess.run(_mocap("synth", root, "--seed", 3, "--trials", args.trials, "--duration", args.duration),
                       check=True, cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL)
        subprocess.run(_mocap("calibrate", root / "calib"), check=True, cwd=ROOT, env=_env(),
                       stdout=subprocess.DEVNULL)
        trials = sorted(root.glob("trial_*"))
        t0 = time.monotonic()
        subprocess.run(_mocap("run", args.pipeline, *trials, "--jobs", args.jobs, "--quiet"), check=True, cwd=ROOT,
                       env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        print(f"{len(trials)} trials of {args.duration:g} s, first run {time.monotonic() - t0:.1f} s "
              f"(--jobs {args.jobs}); pipeline {Path(args.pipeline).name}")
        worst = 0.0
        for name, signum, to_group in (("SIGINT to the group", signal.SIGINT, True),
                                       ("SIGTERM to the pid", signal.SIGTERM, False)):
            times = []
            for rep in range(args.reps):
                r = one_run(args.pipeline, trials, signum, args.jobs, to_group)
                secs = "never sent" if r["seconds"] is None else f"{r['seconds']:5.2f} s"
                worst = max(worst, r["seconds"] or 0.0)
                if r["seconds"] is not None:
                    times.append(r["seconds"])
                print(f"  {name} #{rep + 1}: stopped in {secs}, exit {r['status']}, {r['lines']} stderr line(s)"
                      f"{', Traceback' if r['traceback'] else ''}{', Exception ignored' if r['ignored'] else ''}; "
                      f"{r['finished']} finished, {r['kept']} kept, {r['staging']} staging left", flush=True)
                if args.show or r["lines"] != 1:
                    print("    " + "\n    ".join(r["stderr"].splitlines()[:12]))
            if times:
                print(f"  {name}: median {statistics.median(times):.2f} s over {len(times)} run(s)", flush=True)
        print(f"  slowest stop: {worst:.2f} s (target <= 2 s)")


if __name__ == "__main__":
    main()
