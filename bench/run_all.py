"""Run every bench script that README.md and docs/ cite, in one sitting, into one record.

Run from the repository root (``make bench`` does)::

    .venv/bin/python bench/run_all.py [--profile full|quick|long | --quick] [--only NAME,...] [--out FILE]
    .venv/bin/python bench/run_all.py --update-docs [RESULT.json]     # make bench-docs
    .venv/bin/python bench/run_all.py --list | --map | --render RESULT.json | --check-docs [--strict]

* ``full`` (the default, ``make bench``): the configurations the figures in README.md and
  docs/*.md come from, cheap scripts first; about 22 minutes on an idle 2-core machine.
* ``quick`` (``--quick``, ``make bench-quick``): every script at its smallest size, a check
  that each runs and prints what the runner extracts (about 2.5 minutes); its figures mean
  nothing.
* ``long`` (``make bench-long``): the configurations left out of ``full`` because one of
  them alone takes several minutes (``bench/dynamics.py`` with every method and mode).

The scripts run one after another (never two at once) in child processes of this
interpreter, with the repository root first on ``PYTHONPATH`` (so that their own ``python -m
mocap.cli`` children import this tree's code). Nothing in the scripts is changed: the
arguments are those the documents cite. A script that fails is recorded and the run goes
on; the exit status is 1 if any failed.

Three files are written, named ``bench/results/<UTC date>-<short git rev>`` (``-dirty`` when
tracked files have uncommitted changes, ``-quick`` / ``-long`` for those profiles, ``-2``,
``-3`` … when the name is taken): the log ``.txt`` as the run goes (``.txt.partial`` until its
end: the machine, then each step's command, load average, output, exit status, wall and
CPU time); the record ``.json`` (:func:`build_record`); and its Markdown ``.md``
(:func:`render_markdown`). ``--update-docs`` rewrites the ``<!-- bench: STEP[.KEY] -->`` …
``<!-- /bench -->`` blocks of README.md and docs/*.md from a full run's record
(:func:`update_blocks`): a stamp line (date, machine, revision, command) and the step's
:class:`Figures`. bench/README.md describes the steps and their baselines.
"""


from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# bench/ holds scripts named like modules: keep it off the path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]
RESULTS = ROOT / "bench" / "results"

#: Environment variables that change what the scripts measure (thread pools, the interpreter).
TIMING_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
              "PYTHONHASHSEED", "PYTHONOPTIMIZE")
#: Distributions whose versions go in the header (the first name found of each tuple).
PACKAGES = (("numpy",), ("scipy",), ("pandas",), ("matplotlib",), ("pin",), ("opencv-python-headless",
            "opencv-python"), ("dask",), ("distributed",), ("typer",))
#: The modules whose import times the ``imports`` step reports, in the order a pipeline run meets them.
IMPORTED = ("mocap.cli", "typer", "rich", "numpy", "pandas", "scipy.signal", "pinocchio")


@dataclass
class Step:
    """One bench script (or a few commands) and what it is for.

    ``commands`` are argument lists; ``{py}`` is this interpreter, ``{tmp}`` the run's
    temporary folder, ``{session}`` the shared 10-minute session (made by the ``session``
    step, which every step that names ``{session}`` needs). ``estimate_s`` is the expected
    wall time on an idle 2-core machine, ``cites`` the figures it produces and ``where``
    the places that quote them, each ``"FILE#HEADING"`` (see :func:`find_section`);
    ``figures`` the parts of its output that the documents' blocks show (:data:`FIGURES`).
    """

    name: str
    commands: list
    estimate_s: float
    cites: str = ""
    where: tuple = ()
    figures: tuple = ()
    echo: bool = True
    post: object = None
    tags: tuple = ()
    result: dict = field(default_factory=dict)


def _py(script, *args):
    return ["{py}", f"bench/{script}", *map(str, args)]


def _session(minutes):
    return [["{py}", "-m", "mocap.cli", "synth", "{session}", "--duration", f"{60 * minutes:g}", "--trials", "1"],
            ["{py}", "-m", "mocap.cli", "calibrate", "{session}/calib"]]


def condition_numbers(path):
    """One line: the condition number of each camera's normalised DLT system in a calibration.json."""
    import json
    import statistics

    k = [c["condition_number"] for c in json.loads(Path(path).read_text())["cameras"]]
    return (f"condition numbers of the normalised systems: {', '.join(f'{x:.3f}' for x in k)} "
            f"(mean {statistics.mean(k):.3f}, median {statistics.median(k):.3f})")


def _calibration_seed1(duration_s):
    return [["{py}", "-m", "mocap.cli", "synth", "{tmp}/seed1", "--seed", "1", "--trials", "1",
             "--duration", str(duration_s)],
            ["{py}", "-m", "mocap.cli", "calibrate", "{tmp}/seed1/calib"],
            ["{py}", "bench/run_all.py", "--condition-numbers", "{tmp}/seed1/calib/calibration.json"]]


def _imports():
    code = "; ".join(f"import {m}" for m in IMPORTED if m != "typer")   # mocap.cli imports typer
    return [["{py}", "-X", "importtime", "-c", code]]


def summarise_imports(lines):
    """The cumulative import time of each module of IMPORTED, from ``python -X importtime``."""
    cum = {}
    for line in lines:
        m = re.match(r"import time:\s+\d+\s+\|\s+(\d+)\s+\|\s*(\S+)\s*$", line)
        if m and m.group(2) in IMPORTED and m.group(2) not in cum:
            cum[m.group(2)] = int(m.group(1)) / 1e6
    out = ["cumulative import times (python -X importtime, in this order, each without what was "
           "already imported):"]
    out += [f"  {name:14s} {cum[name]:6.2f} s" if name in cum else f"  {name:14s}   (not imported)"
            for name in IMPORTED]
    return out


def summarise_gap_filling(steps):
    """Pooled filled-sample RMS per method over the accuracy runs of several seeds."""
    per = {}
    seeds = 0
    for s in steps:
        if "accuracy-seeds" not in s.tags or s.result.get("rc") != 0:
            continue
        seeds += 1
        section = False
        for line in s.result.get("lines", []):
            if line.startswith("gap filling"):
                section = True
                continue
            m = re.match(r"\s+(.+?)\s+(\d+(?:\.\d+)?)\s+\((\d+) samples\)", line) if section else None
            if m:
                per.setdefault(m.group(1), []).append((float(m.group(2)), int(m.group(3))))
            elif section and line.strip() == "":
                section = False
    if seeds < 2 or not per:
        return []
    out = [f"gap filling over {seeds} seeds of bench/accuracy.py (filled samples vs truth, mm):",
           f"  {'method':28s} {'pooled RMS':>10s} {'mean of seeds':>14s} {'range':>13s}"]
    for name, vals in per.items():
        n = sum(k for _, k in vals)
        pooled = (sum(r * r * k for r, k in vals) / n) ** 0.5
        rs = [r for r, _ in vals]
        out.append(f"  {name:28s} {pooled:10.2f} {sum(rs) / len(rs):14.2f} {min(rs):6.2f}-{max(rs):.2f}")
    names = list(per)
    if len(names) >= 2 and all(len(per[k]) == seeds for k in names):
        for other in names[1:]:
            wins = sum(a[0] < b[0] for a, b in zip(per[names[0]], per[other]))
            out.append(f"  {names[0]} below {other} on {wins} of {seeds} seeds")
    return out


def summarise_coverage(lines):
    """Per-seed spread of bench/uncertainty.py's coverage table (range, SD) and the trocar's mean d²."""
    head = next((ln.split() for ln in lines if ln.startswith("seed ")), None)
    rows = [ln.split() for ln in lines if re.match(r"\s*\d+\s+[\d.]+%", ln)]
    if not head or len(rows) < 2:
        return []
    names = head[1:-2]                                   # position ... s3 (the last two words: "trocar d²")
    out = [f"coverage per seed over {len(rows)} seeds (bench/uncertainty.py's rows): range, SD (n - 1)"]
    for i, name in enumerate(names, 1):
        v = [float(r[i].rstrip("%")) for r in rows]
        m = sum(v) / len(v)
        sd = (sum((x - m) ** 2 for x in v) / (len(v) - 1)) ** 0.5
        out.append(f"  {name:9s} {min(v):5.1f}-{max(v):5.1f} %   SD {sd:4.1f} %")
    d2 = [float(r[-1]) for r in rows]
    out.append(f"  trocar d²: mean {sum(d2) / len(d2):.2f} (E[chi2_3] = 3), inside the 95 % ellipsoid "
               f"(d² <= 7.815) in {sum(x <= 7.814727903251178 for x in d2)} of {len(d2)}")
    return out


ACCURACY_SEEDS = range(1, 9)
DYN_SPEED = "docs/dynamics.md#Speed: a 10-minute trial through the whole pipeline"
UNC_COST = "docs/uncertainty.md#Cost"


def profile_steps(profile):
    """The steps of a profile, cheap ones first, each with its :data:`FIGURES`."""
    steps = _profile_steps(profile)
    for s in steps:
        s.figures = FIGURES.get(s.name, ())
    return steps


def _profile_steps(profile):
    if profile == "quick":
        return [
            Step("imports", _imports(), 4, echo=False, post=summarise_imports),
            Step("calibration-seed1", _calibration_seed1(5), 5),
            Step("triangulate", [_py("triangulate.py", "--points", 20000)], 6),
            Step("conditioning", [_py("conditioning.py", 6000)], 4),
            Step("dynamics-rcm", [_py("dynamics.py", "--minutes", 0.1, "--methods", "servo,RK45",
                                      "--modes", "decoupled,coupled")], 6),
            Step("dynamics-sar", [_py("dynamics.py", "--robot", "sar", "--minutes", 0.02, "--methods",
                                      "servo,LSODA", "--modes", "decoupled,coupled")], 5),
            Step("digitize", [_py("digitize.py", "--frames", 10)], 10),
            Step("sar_tables", [_py("sar_tables.py", "--trials", 20)], 3),
            Step("accuracy-seed1", [_py("accuracy.py", "--seed", 1, "--duration", 5, "--windows", 2)], 8),
            Step("session", _session(0.1), 5),
            Step("pipeline", [_py("pipeline.py", "--session", "{session}", "--methods", "servo,RK45",
                                  "--cli-runs", 1)], 15),
            Step("pipeline-warm", [_py("pipeline.py", "--session", "{session}", "--methods", "servo,servo-nounc",
                                       "--warm", "--cli-runs", 0)], 8),
            Step("report", [_py("report.py", "--session", "{session}", "--repeat", 1)], 15),
            Step("uncertainty", [_py("uncertainty.py", "--seeds", 2, "--trocar-sessions", 20,
                                     "--cost-duration", 6)], 10, post=summarise_coverage),
            Step("uncertainty-torques", [_py("uncertainty_torques.py", "--seeds", 1, "--duration", 5)], 4),
            Step("metric-bias", [_py("metric_bias.py", "--seeds", 1, "--duration", 5)], 10),
            Step("batch", [_py("batch.py", "--trials", 4, "--duration", 2, "--runs", "1,2,cluster",
                               "--rounds", 1)], 20),
            Step("calibrate", [_py("calibrate.py", "--seeds", 1, "--calib-frames", 1, "--no-timing")], 8),
            Step("study", [_py("study.py", "--trials", "2,4", "--minutes", 0.2, "--base-s", 3)], 20),
            Step("reconstruct", [_py("reconstruct.py", "--seeds", 1, "--duration", 10, "--moving", 1)], 6),
        ]
    if profile == "long":
        return [
            Step("dynamics-rcm-all", [_py("dynamics.py")], 330,
                 "bench/dynamics.py's own default: RCM, 10 min, servo/RK45/LSODA, decoupled and coupled"),
            Step("dynamics-sar-all", [_py("dynamics.py", "--robot", "sar", "--minutes", 1)], 240,
                 "SAR, 1 min, every method and mode"),
        ]
    readme = "README.md#"
    return [
        Step("imports", _imports(), 4, "a fresh process's import times (scipy.signal, pandas, Pinocchio, "
             "typer and rich)", (readme + "Dynamics", DYN_SPEED), echo=False, post=summarise_imports),
        Step("calibration-seed1", _calibration_seed1(5), 5, "the synthetic session's calibration: reprojection "
             "per camera, control points, leave-one-out, condition number", (readme + "Calibration and triangulation",)),
        Step("triangulate", [_py("triangulate.py")], 15, "the speed table (points/s, ratio to a lstsq loop); "
             "the 10-minute trial's read / solve / write and whole command", (readme + "Triangulation speed",)),
        Step("conditioning", [_py("conditioning.py")], 40, "the chain at 60,000 frames (ms, ratio to scipy) and "
             "at 600,000 frames", (readme + "Filter",)),
        Step("dynamics-rcm", [_py("dynamics.py", "--minutes", 1, "--methods", "servo,LSODA",
                                  "--modes", "decoupled,coupled")], 15,
             "the RCM's drives alone, 1 min: real-time factors, coupled against decoupled", (readme + "Dynamics",)),
        Step("dynamics-sar", [_py("dynamics.py", "--robot", "sar", "--minutes", "0.3333", "--methods",
                                  "servo,LSODA", "--modes", "decoupled,coupled")], 45,
             "the SAR's coupled mode against decoupled on a 20 s trial (LSODA wall times, their ratio)",
             (readme + "Robots", "docs/dynamics.md#SAR: the support carries what the U-joint cannot")),
        Step("digitize", [_py("digitize.py")], 75, "centroid and 3D accuracy; camera frames/s with GREY and FFV1",
             (readme + "From video",)),
        Step("sar_tables", [_py("sar_tables.py")], 90, "Table 2, Table 3, Figure 9 (1500 trials per cell, the "
             "default seed)", (readme + "SAR",)),
        *[Step(f"accuracy-seed{s}", [_py("accuracy.py", "--seed", s)], 15,
               "seed 1: calibration, triangulated positions, the conditioning table, gap filling, trocar, tip, "
               "s3, RCM miss, shaft length SD" if s == 1 else f"seed {s} of the gap-filling summary (8 seeds)",
               tuple(readme + h for h in ("Calibration and triangulation", "Conditioning", "Gap filling",
                                          "Rigid shaft", "RCM")) if s == 1 else (readme + "Gap filling",),
               tags=("accuracy-seeds",)) for s in ACCURACY_SEEDS],
        Step("session", _session(10), 12, "the 10-minute trial (mocap synth, seed 0; mocap calibrate) that "
             "bench/pipeline.py and bench/report.py share (no figure)"),
        Step("pipeline", [_py("pipeline.py", "--session", "{session}", "--methods", "servo,RK45",
                              "--cli-runs", 5)], 115,
             "the stage table (servo and RK45), 5 fresh `mocap run` processes, servo against RK45",
             (readme + "Dynamics", DYN_SPEED)),
        Step("pipeline-warm", [_py("pipeline.py", "--session", "{session}", "--methods", "servo,servo-nounc",
                                   "--warm", "--cli-runs", 0)], 20,
             "a warm process's whole pipeline; the uncertainty's cost on the shipped pipeline (wall and CPU, "
             "with and without)", (readme + "Dynamics", readme + "Uncertainty", DYN_SPEED, UNC_COST)),
        Step("report", [_py("report.py", "--session", "{session}", "--repeat", 3)], 75,
             "the report stage against the previous drawing and plain figures (CPU s, best of 3)",
             ("docs/architecture.md#The report's figures",)),
        Step("uncertainty", [_py("uncertainty.py")], 120,
             "coverage over 40 seeds x 20 s (pooled, per-seed range and SD), 300 trocar fits, the cost on the "
             "triangulation-to-joints chain (10 minutes)",
             (readme + "Uncertainty", "docs/uncertainty.md#How well the intervals hold (coverage)", UNC_COST),
             post=summarise_coverage),
        Step("uncertainty-torques", [_py("uncertainty_torques.py")], 28,
             "the torque SDs' coverage per class of sample (filled, near a fill, near a segment end, "
             "interior) on 32 default sessions of 20 s, and the RMS of error / SD",
             ("docs/uncertainty.md#How well the intervals hold (coverage)",)),
        Step("metric-bias", [_py("metric_bias.py", "--seeds", 8)], 150,
             "the bias-corrected path length and mean speed against the truth, 8 seeds at 0.2, 0.5 and 1 px",
             ("docs/uncertainty.md#6. Skill metrics: path length and mean speed of the tip",)),
        Step("batch", [_py("batch.py", "--trials", 20, "--duration", 10, "--runs", "1,2,cluster",
                           "--rounds", 2)], 240,
             "--jobs 1, --jobs 2 and the 2-worker Dask cluster: wall times and ratios",
             (readme + "Batch", "docs/cluster.md#How fast")),
        Step("calibrate", [_py("calibrate.py", "--seeds", "1,2,3,4,5,6,7,8", "--calib-frames", "1,10")], 330,
             "the wand refinement's time and the 48-session accuracy table",
             (readme + "Wand calibration", "docs/calibration.md#Accuracy and choices (measured with "
              "`bench/calibrate.py`)")),
        Step("study", [_py("study.py", "--trials", "4,16", "--minutes", 1, "--base-s", 4)], 25,
             "`mocap study` on 4 and 16 trials of 1 minute (what the time budget allows): cold and warm against "
             "reading the files alone, peak RSS and Python-held memory at both counts (200 ten-minute trials: "
             "README, run by hand)",
             (readme + "Study", "docs/study.md#Memory and time")),
        Step("reconstruct", [_py("reconstruct.py")], 28,
             "occluded tool markers over 8 seeds with long occlusions, then 8 with a moving trocar: frames with "
             "joints with and without the stage (same run), error ratios to measured samples, coverage",
             (readme + "Reconstruction of occluded tool markers",
              "docs/equations.md#§g.5 Tool pose from partial views (the reconstruct stage)")),
    ]


def _run(cmd, env):
    return subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT).stdout.strip()


def git_revision():
    rev = _run(["git", "rev-parse", "--short", "HEAD"], None) or "unknown"
    branch = _run(["git", "rev-parse", "--abbrev-ref", "HEAD"], None)
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                            cwd=ROOT).stdout
    changed = [line[3:] for line in status.splitlines() if line.strip()]      # "XY path": the paths
    return rev, branch, changed


def machine_info():
    """The machine as the header and the stamp name it: CPU model, logical CPUs, memory, OS.

    Returns
    -------
    dict
        ``cpu`` (model name, with the hypervisor when ``lscpu`` reports one), ``cpus`` (logical
        CPUs, int), ``cores`` (physical cores when ``lscpu`` tells them, else ``cpus``),
        ``topology`` (sockets x cores x threads, or ""), ``memory`` ("23.5 GiB" or "?"), ``os``,
        ``python`` and ``numpy`` (versions), ``packages`` ({distribution: version}) and
        ``environment`` (the :data:`TIMING_ENV` variables that are set).
    """
    info = {}
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True, env={**os.environ, "LC_ALL": "C"}
                                   ).stdout.splitlines():
            key, _, value = line.partition(":")
            info[key.strip()] = value.strip()
    except OSError:
        pass
    mem = "?"
    try:
        kb = int(re.search(r"MemTotal:\s+(\d+)", Path("/proc/meminfo").read_text()).group(1))
        mem = f"{kb / 1024 ** 2:.1f} GiB"
    except (OSError, AttributeError):
        pass
    cores = info.get("Core(s) per socket"), info.get("Socket(s)"), info.get("Thread(s) per core")
    cpu = info.get("Model name") or platform.processor() or "unknown CPU"
    if info.get("Hypervisor vendor"):
        cpu += f" ({info['Hypervisor vendor']} virtual machine)"
    try:
        n_cores = int(cores[0]) * int(cores[1])
    except (TypeError, ValueError):
        n_cores = os.cpu_count()
    return {"cpu": cpu, "cpus": os.cpu_count(), "cores": n_cores,
            "topology": f"{cores[1]} socket(s) x {cores[0]} core(s) x {cores[2]} thread(s)" if all(cores) else "",
            "memory": mem, "os": platform.platform(), "python": platform.python_version(),
            "numpy": package_versions().get("numpy", "?"), "packages": package_versions(),
            "environment": {k: os.environ[k] for k in TIMING_ENV if k in os.environ}}


def machine_lines(info=None):
    """The header's machine lines (``cpu:``, ``cores:``, ``memory:``, ``os:``)."""
    info = info or machine_info()
    return [f"cpu: {info['cpu']}",
            f"cores: {info['cpus']} logical CPUs" + (f" = {info['topology']}" if info["topology"] else ""),
            f"memory: {info['memory']}",
            f"os: {info['os']}"]


def package_versions():
    """``{distribution: version}`` of :data:`PACKAGES` that are installed (the first name found of each)."""
    vers = {}
    for names in PACKAGES:
        for name in names:
            try:
                vers[name] = metadata.version(name)
                break
            except metadata.PackageNotFoundError:
                continue
    return vers


def version_lines(info=None):
    """The header's ``python:``, ``packages:`` and ``environment`` lines."""
    info = info or machine_info()
    env = ", ".join(f"{k}={v}" for k, v in info["environment"].items()) or "none set"
    return [f"python: {info['python']} ({sys.executable})",
            "packages: " + ", ".join(f"{k} {v}" for k, v in info["packages"].items()),
            f"environment ({', '.join(TIMING_ENV)}): {env}"]


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def utc_now():
    return dt.datetime.now(dt.timezone.utc)


def result_path(profile, rev, dirty, now=None, results=None):
    """``<results>/<UTC date>-<rev>[-dirty][-<profile>].txt``, with ``-2``, ``-3`` … when taken.

    ``now`` defaults to the current UTC time, ``results`` to ``bench/results``; a name is taken
    when the file or its ``.partial`` exists.
    """
    results = RESULTS if results is None else Path(results)
    stem = (f"{(now or utc_now()):%Y-%m-%d}-{rev}" + ("-dirty" if dirty else "")
            + ("" if profile == "full" else f"-{profile}"))
    path, k = results / f"{stem}.txt", 1
    while path.exists() or path.with_name(path.name + ".partial").exists():
        k += 1
        path = results / f"{stem}-{k}.txt"
    return path


class Log:
    """Every line to the result file (flushed) and to stdout."""

    def __init__(self, path: Path):
        self.file = path.open("w", encoding="utf-8")

    def __call__(self, text="", to_file=True):
        for line in str(text).split("\n"):
            if to_file:
                self.file.write(line + "\n")
            print(line, flush=True)
        self.file.flush()


def _substitute(arg, subst):
    """``arg`` with ``{py}``, ``{tmp}`` and ``{session}`` replaced (no other braces touched)."""
    for key, value in subst.items():
        arg = arg.replace("{" + key + "}", value)
    return arg


def run_step(step, n, total, subst, env, log):
    log(f"\n== [{n}/{total}] {step.name}" + (f": {step.cites}" if step.cites else ""))
    if step.where:
        log("   quoted in: " + "; ".join(w.replace("#", ": ", 1) for w in step.where))
    load_before, started = load(), utc_now()
    log(f"   load average before: {load_before}   started {started:%H:%M:%S} UTC   "
        f"(estimate on an idle 2-core machine: {step.estimate_s:.0f} s)")
    lines, rc = [], 0
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    for cmd in step.commands:
        argv = [_substitute(a, subst) for a in cmd]
        shown = " ".join(shlex.quote(a) for a in argv).replace(sys.executable, "python")
        log(f"$ {shown}")
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, bufsize=1)
        for line in proc.stdout:
            line = line.rstrip("\n")
            lines.append(line)
            if step.echo:
                log(line)
        rc = proc.wait()
        if rc != 0:
            if not step.echo:
                log("\n".join(lines[-20:]))
            break
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    summary = step.post(lines) if step.post and rc == 0 else []
    if summary:
        log("\n".join(summary))
    log(f"-- {step.name}: exit {rc}, wall {wall:.1f} s, CPU of its processes {cpu:.1f} s, "
        f"load average after: {load()}")
    step.result = {"rc": rc, "wall": wall, "cpu": cpu, "lines": lines, "summary": summary,
                   "load_before": load_before, "started": f"{started:%H:%M:%S}"}


#: Scripts of bench/ that README.md or docs/ name but that measure no figure: a byte-for-byte
#: comparison of two revisions' demo outputs, this runner, and the timing helpers.
NOT_FIGURES = {"bench/demo_identical.py": "compares two revisions' demo outputs byte for byte (needs OLD_REV)",
               "bench/run_all.py": "this runner", "bench/timing.py": "timing helpers the scripts import"}
#: Where README.md's bench figures live: its bold-headed sections under this heading.
MEASURED = "## Measured figures"
#: The first line of a block that a full run wrote (see :func:`stamp`).
STAMPED = re.compile(r"^_Measured \d{4}-\d\d-\d\d by `make bench` on .+_$")
CITED = re.compile(r"\bbench/[A-Za-z0-9_]+\.py\b")
MAP_BEGIN = "<!-- begin map: bench/run_all.py --map -->"
MAP_END = "<!-- end map -->"


def readme_bench_headings(text):
    """The bold headings (``**Name**`` or ``**Name:**`` at a line's start) under ``## Measured figures``."""
    lines = text.splitlines()
    try:
        first = lines.index(MEASURED)
    except ValueError:
        return []
    out = []
    for line in lines[first + 1:]:
        if line.startswith("## "):
            break
        m = re.match(r"\*\*([^*]+?):?\*\*", line)
        if m:
            out.append(m.group(1))
    return out


def find_section(text, heading):
    """Lines ``[start, end)`` of the section named ``heading`` in a Markdown text, or None.

    A bold heading under README.md's ``## Measured figures`` (``**Name**`` at a line's start) runs
    to the next bold heading or ``#`` heading and is preferred; otherwise ``heading`` is the
    text of a ``#`` heading, whose section runs to the next heading of its level or above.
    """
    lines = text.splitlines()
    if heading in readme_bench_headings(text):
        first = lines.index(MEASURED)
        for i in range(first + 1, len(lines)):
            m = re.match(r"\*\*([^*]+?):?\*\*", lines[i])
            if m and m.group(1) == heading:
                end = next((j for j in range(i + 1, len(lines))
                            if lines[j].startswith("#") or re.match(r"\*\*[^*]+\*\*", lines[j])), len(lines))
                return i, end
    for i, line in enumerate(lines):
        m = re.match(r"(#+) (.*)$", line)
        if m and m.group(2).strip() == heading:
            level = len(m.group(1))
            end = next((j for j in range(i + 1, len(lines))
                        if re.match(r"#{1,%d} " % level, lines[j])), len(lines))
            return i, end
    return None


def cited_scripts(root=ROOT):
    """``{"bench/x.py": ["README.md", "docs/y.md", ...]}``: every bench script README.md and docs/*.md name."""
    cited = {}
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        for name in CITED.findall(doc.read_text(encoding="utf-8")):
            where = doc.relative_to(root).as_posix()
            if where not in cited.setdefault(name, []):
                cited[name].append(where)
    return cited


def step_scripts(steps):
    """The ``bench/*.py`` scripts the steps' commands run."""
    return {a for s in steps for c in s.commands for a in c if CITED.fullmatch(a)}


def map_markdown(steps=None):
    """The Markdown table from each place a figure is quoted to the step and command of ``make bench``."""
    steps = profile_steps("full") if steps is None else steps
    rows = ["| where the figures are quoted | what | `make bench` step | its figures (`STEP.KEY` in a block) | command |",
            "| --- | --- | --- | --- | --- |"]
    for s in steps:
        cmd = " && ".join(" ".join(c).replace("{py}", "python") for c in s.commands)
        where = "<br>".join(w.replace("#", ": ", 1) for w in s.where) or "–"
        keys = ", ".join(f"`{f.key}`" for f in s.figures) or "–"
        rows.append(f"| {where} | {s.cites} | `{s.name}` | {keys} | `{cmd}` |")
    rows.append(f"| README.md: Gap filling | {SUMMARY_FIGURES[0].title} | `{SUMMARY_STEP}` (computed by the runner "
                f"from the `accuracy-seed*` steps) | `{SUMMARY_FIGURES[0].key}` | – |")
    return "\n".join(rows)


def check_docs(root=ROOT, strict=False):
    """What is wrong between the documents, the full profile and bench/README.md; [] when nothing.

    Checks that every bench script README.md or docs/*.md names is run by a step of the full
    profile (or is one of :data:`NOT_FIGURES`); that every step's ``where`` names a section that
    exists; that every bold-headed section under README.md's ``## Measured figures`` is some
    step's ``where`` and holds a bench block of such a step; that every block of README.md and
    docs/*.md pairs up and names a step (and figures) of the full profile; with ``strict``, that
    every block was written by a run (starts with its ``_Measured ...`` stamp); and that
    bench/README.md holds :func:`map_markdown` between its map markers.
    """
    steps = profile_steps("full")
    figs = figures_by_step("full")
    problems = []
    run = step_scripts(steps)
    for script, docs in sorted(cited_scripts(root).items()):
        if script not in run and script not in NOT_FIGURES:
            problems.append(f"{script} (cited in {', '.join(docs)}) is run by no step of `make bench`")
    texts = {}
    for s in steps:
        for w in s.where:
            doc, _, heading = w.partition("#")
            if doc not in texts:
                texts[doc] = (root / doc).read_text(encoding="utf-8") if (root / doc).exists() else ""
            if find_section(texts[doc], heading) is None:
                problems.append(f"step {s.name}: {doc} has no section {heading!r}")
    readme = (root / "README.md").read_text(encoding="utf-8")
    lines = readme.splitlines()
    for heading in readme_bench_headings(readme):
        owners = {s.name for s in steps if f"README.md#{heading}" in s.where}
        if heading == "Gap filling":
            owners.add(SUMMARY_STEP)
        if not owners:
            problems.append(f"README.md section {heading!r}: no step of `make bench` names it")
            continue
        start, end = find_section(readme, heading)
        refs = block_refs("\n".join(lines[start:end]) + "\n")
        if not any(r.partition(".")[0] in owners for r in refs):
            problems.append(f"README.md section {heading!r}: no bench block of its step(s) "
                            f"({', '.join(sorted(owners))}); add '<!-- bench: STEP -->' ... '{BLOCK_CLOSE}'")
    for doc in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        text = doc.read_text(encoding="utf-8")
        name = doc.relative_to(root).as_posix()
        opens, closes = len(BLOCK_OPEN.findall(text)), text.count(BLOCK_CLOSE)
        if opens != closes or len(BLOCK.findall(text)) != opens:
            problems.append(f"{name}: {opens} bench block openings and {closes} closings do not pair up")
        for m in BLOCK.finditer(text):
            bad = [r for r in m.group("ref").split()
                   if r.partition(".")[0] not in figs or (r.partition(".")[2] and r.partition(".")[2] not in
                                                          figs[r.partition(".")[0]])]
            if bad:
                problems.append(f"{name}: block {m.group('ref')!r} names no step or figures of the full profile: "
                                + ", ".join(bad))
            elif strict and not STAMPED.match(m.group("body").splitlines()[0] if m.group("body") else ""):
                problems.append(f"{name}: block {m.group('ref')!r} not yet written by `make bench` "
                                "(bench/run_all.py --update-docs RESULT.json)")
    bench_readme = root / "bench" / "README.md"
    text = bench_readme.read_text(encoding="utf-8") if bench_readme.exists() else ""
    if MAP_BEGIN not in text or MAP_END not in text:
        problems.append(f"bench/README.md: no map between {MAP_BEGIN} and {MAP_END}")
    elif text.split(MAP_BEGIN, 1)[1].split(MAP_END, 1)[0].strip() != map_markdown(steps):
        problems.append("bench/README.md: its map differs from `bench/run_all.py --map` (paste the latter)")
    return problems


# ---------------------------------------------------------------------------------------------
# The figures: which part of each step's output the documents quote, and how it is rendered.


@dataclass(frozen=True)
class Figures:
    """One part of a step's output that the documents quote (a table, or a few lines).

    ``key`` names it within its step (a document's block names ``STEP.KEY``); ``title`` says
    what it is and what its ratios are against. ``start`` is a regular expression of its first
    line; it runs to the first blank line (``stop="blank"``), to the end of the output
    (``"end"``) or over ``stop`` lines (an int). With ``every`` it is instead every line that
    ``start`` matches. ``nth`` picks a later occurrence of ``start``. With ``table`` the part is
    rendered as a Markdown table, its columns split at runs of two or more spaces (as text when
    its rows do not split into the heading's columns); ``render`` overrides both.
    """

    key: str
    title: str
    start: str
    stop: object = "blank"
    every: bool = False
    nth: int = 0
    table: bool = False
    render: object = None


def extract(lines, fig):
    """The lines of ``lines`` (a step's output, list of str) that ``fig`` selects; [] when absent."""
    pat = re.compile(fig.start)
    if fig.every:
        return [ln for ln in lines if pat.search(ln)]
    hits = [i for i, ln in enumerate(lines) if pat.search(ln)]
    if len(hits) <= fig.nth:
        return []
    i = hits[fig.nth]
    if fig.stop == "end":
        j = len(lines)
    elif fig.stop == "blank":
        j = next((k for k in range(i + 1, len(lines)) if not lines[k].strip()), len(lines))
    else:
        j = i + int(fig.stop)
    part = [ln.rstrip() for ln in lines[i:j]]
    if fig.table:                       # a table ends at its first line of one cell (a note, a caption)
        end = next((k for k in range(1, len(part)) if len(re.split(r"\s{2,}", part[k].strip())) < 2), len(part))
        part = part[:end]
    return part


def _cell(text):
    return text.strip().replace("|", "\\|")


def aligned_table(lines):
    """A Markdown table from a printed table whose columns are two or more spaces apart, or None.

    The first line is the heading (a heading indented where the rows have their name counts
    as having an empty first column); rows with fewer cells are padded at the end. None when
    a row has more cells than the heading or there is no row.
    """
    if len(lines) < 2:
        return None
    head = re.split(r"\s{2,}", lines[0].strip())
    rows = [re.split(r"\s{2,}", ln.strip()) for ln in lines[1:] if ln.strip()]
    width = max(len(r) for r in rows) if rows else 0
    if lines[0][:1].isspace() and width == len(head) + 1:
        head = [""] + head
    if not rows or len(head) < 2 or width > len(head):
        return None
    out = ["| " + " | ".join(_cell(h) for h in head) + " |", "|" + " --- |" * len(head)]
    out += ["| " + " | ".join(_cell(c) for c in r + [""] * (len(head) - len(r))) + " |" for r in rows]
    return "\n".join(out)


def text_block(lines):
    """``lines`` as a fenced text block (the script's own layout kept)."""
    return "\n".join(["```text", *lines, "```"])


def render_figures(lines, fig):
    """The Markdown of ``fig`` in a step's output ``lines``; a note when the output lacks it."""
    part = extract(lines, fig)
    if not part:
        return f"_(no `{fig.key}` figures in this step's output)_"
    if fig.render:
        return fig.render(part)
    md = (aligned_table(part) if fig.table else None) or text_block(part)
    if len(part) > FOLD_LINES:          # long parts folded, so that a document still reads
        md = f"<details><summary>{len(part)} lines</summary>\n\n{md}\n\n</details>"
    return md


#: Parts of more lines than this are rendered folded (``<details>``).
FOLD_LINES = 16


TRIANGULATE_ROW = re.compile(
    r"^\s*([\d,]+) points, (\d+) cameras: vectorised\s+([\d.]+) M points/s \(depth-weighted, 3 solves:\s+"
    r"([\d.]+) M/s\); lstsq loop\s+([\d.]+) k points/s; ratio\s+(\d+)x \(\s*(\d+)x weighted\)")


def triangulate_table(lines):
    """bench/triangulate.py's rate lines as README's table: variant, rate, ratio to the lstsq loop."""
    rows = ["| points, cameras | variant | rate | against a per-point `numpy.linalg.lstsq` loop |",
            "| --- | --- | --- | --- |"]
    for ln in lines:
        m = TRIANGULATE_ROW.match(ln)
        if not m:
            return text_block(lines)
        n, cams, plain, depth, loop, r_plain, r_depth = m.groups()
        rows.append(f"| {n}, {cams} | eq 4 as printed | {plain} M points/s | {r_plain} × (loop {loop} k points/s) |")
        rows.append(f"| {n}, {cams} | default, depth re-weighting (3 solves) | {depth} M points/s | {r_depth} × |")
    return "\n".join(rows)


#: Figures of the pooled summary over the eight accuracy seeds (a pseudo-step of the record).
SUMMARY_STEP = "accuracy-summary"
SUMMARY_FIGURES = (Figures("gap", "filled-sample RMS per method pooled over the 8 seeds, and how often the default "
                           "beats each other method", r"^gap filling over", stop="end"),)


def figures_by_step(profile="full"):
    """``{step name: {key: Figures}}`` of a profile, the pooled accuracy summary included."""
    out = {s.name: {f.key: f for f in s.figures} for s in profile_steps(profile)}
    out[SUMMARY_STEP] = {f.key: f for f in SUMMARY_FIGURES}
    return out


def _figures():
    F = Figures
    table = r"^stage\s+servo \(s\)"
    return {
        "imports": (F("times", "cumulative import time of each module in a fresh process (python -X importtime)",
                      r"^cumulative import times"),),
        "calibration-seed1": (F("calibration", "reprojection per camera, control points rebuilt and left out, "
                                "condition numbers of the normalised systems",
                                r"^\s+cam\d+: |^control points rebuilt|^condition numbers", every=True),),
        "triangulate": (F("speed", "points/s of the vectorised solver, plain (eq 4) and depth-weighted, and its "
                          "ratio to a per-point numpy.linalg.lstsq loop timed in the same run",
                          r"points, \d+ cameras: vectorised", every=True, render=triangulate_table),
                        F("trial", "where `mocap triangulate`'s time goes on the 10-minute trial",
                          r"^10-minute trial", every=True)),
        "conditioning": (F("chain", "the whole chain (fill + low-pass + derivatives + status) in ms against "
                           "scipy's bare building blocks on the same arrays, at each size (ratio = ours / scipy)",
                           r"^== |^whole chain|^per frame", every=True),
                         F("stages", "each stage at the first size, ms, against its scipy baseline (ratio = "
                           "ours / scipy)", r"^ours\s+ms", table=True)),
        "dynamics-rcm": (F("drives", "wall time and real-time factor (trial s / wall s) of each method and "
                           "mode, in one run", r"^stage\s+wall s", table=True),),
        "dynamics-sar": (F("drives", "wall time and real-time factor (trial s / wall s) of each method and "
                           "mode, in one run", r"^stage\s+wall s", table=True),),
        "digitize": (F("speed", "camera frames/s of each path against the recording's 4 x 100 Hz (x real time)",
                       r"camera frames/s", every=True),
                     F("accuracy", "centroid and 3D accuracy against the truth", r"^\s+accuracy \(", every=True)),
        "sar_tables": (F("tables", "Table 2, Table 3, Figure 9 and the §d.4 check (errors %, beside the paper's)",
                         r"^Table 2", stop="end"),),
        "accuracy-seed1": (F("calibration", "calibration and unfiltered positions", r"^calibration:|^triangulated",
                             every=True),
                           F("conditioning", "RMS errors of measured and filled samples (vs raw truth | vs "
                             "5 Hz-filtered truth)", r"^\s+measured\s+filled"),
                           F("gap", "filled-sample RMS per gap-filling method", r"^gap filling on"),
                           F("rcm", "trocar, tip, insertion, RCM miss and shaft length", r"^trocar estimate|^tip:",
                             every=True)),
        "pipeline": (F("wall", "wall s per stage with the servo and the RK45 drives, in one run (ratio "
                       "RK45 / servo)", table, table=True),
                     F("cpu", "CPU s per stage, same runs", table, nth=1, table=True),
                     F("fresh", "fresh `mocap run` processes, start to exit; the drives and the figure worker",
                       r"^fresh `mocap run`|^figure worker|drive simulation", every=True)),
        "pipeline-warm": (F("wall", "wall s per stage in a warm process, with and without the uncertainty, in one "
                            "run (ratio without / with)", table, table=True),
                          F("cpu", "CPU s per stage, same runs", table, nth=1, table=True)),
        "report": (F("cpu", "CPU s of the report stage against the previous drawing and plain figures (ratio to "
                     "the report stage)", r"CPU \(s\)\s+/ report stage", table=True),),
        "uncertainty": (F("coverage", "pooled coverage, the trocar's ellipsoid, the cost with against without "
                          "in one run", r"^Coverage of|^all |^Trocar inside|^Cost on", every=True),
                        F("spread", "coverage per seed: range and SD", r"^coverage per seed")),
        "uncertainty-torques": (F("coverage", "share of the torques within 1.96 SD of the truth per class, "
                                  "pooled over the sessions (samples in brackets)", r"^torque\s+filled", table=True),
                                F("rms", "RMS of error / SD per class (1 when the SD is right)", r"^torque\s+filled",
                                  nth=1, table=True)),
        "batch": (F("times", "wall time of the trials with --jobs 1, --jobs 2 and the Dask cluster, and their "
                    "ratios in the same run", r"^\s+(--jobs|cluster \(|speed-up|throughput|round done)", every=True),),
        "study": (F("table", "wall and CPU s, percentile passes, peak RSS and Python-held memory of the study, "
                    "cold (CSV files parsed) and warm (its cache), against reading the trials' files alone",
                    r"^\| trials \| run", stop="end"),),
        "reconstruct": (F("pooled", "pooled over the seeds: frames with joints without / with the stage, "
                          "reconstructed over measured errors, 95 % coverage", r"^long occlusions|^pooled:|"
                          r"^\s+phi1, phi2, s3 95 %", every=True),),
        "calibrate": (F("timing", "the wand refinement's time against the cube-only DLT (baseline) in one run",
                        r"^timing:"),
                      F("accuracy1", "3D RMS error ratios to the true cameras, 1 cube frame", r"^accuracy \("),
                      F("accuracy10", "the same with 10 cube frames", r"^accuracy \(", nth=1)),
    }


FIGURES = _figures()


# ---------------------------------------------------------------------------------------------
# The record of a run (bench/results/<date>-<rev>.json), its Markdown, and the documents' blocks.

RECORD_FORMAT = "mocap-bench-1"


def display_command(cmd):
    """A step's command as the documents show it (``{py}`` as ``python``)."""
    return " ".join(shlex.quote(a) if " " in a or ";" in a else a for a in cmd).replace("{py}", "python")


def step_record(step):
    """The JSON record of a step that has run (``step.result`` filled by :func:`run_step`)."""
    r = step.result
    lines = r.get("lines", [])
    summary = r.get("summary", [])
    return {"name": step.name, "commands": [display_command(c) for c in step.commands], "cites": step.cites,
            "where": list(step.where), "estimate_s": step.estimate_s, "rc": r.get("rc"),
            "wall_s": round(r.get("wall", float("nan")), 3), "cpu_s": round(r.get("cpu", float("nan")), 3),
            "load_before": r.get("load_before", ""), "started_utc": r.get("started", ""),
            "output": lines, "summary": summary,
            "figures": {f.key: extract(lines + summary, f) for f in step.figures}}


def machine_stamp(record):
    """``AMD EPYC (KVM virtual machine), 2 cores, 23.5 GiB, Python 3.11.7, numpy 2.4.6``."""
    m = record["machine"]
    threads = f" ({m['cpus']} threads)" if m.get("cores", m["cpus"]) != m["cpus"] else ""
    return (f"{m['cpu']}, {m.get('cores', m['cpus'])} cores{threads}, {m['memory']}, Python {m['python']}, "
            f"numpy {m['numpy']}")


def stamp(record, step, source=None):
    """The italic line a document's block starts with: when, on what, by which command, from which file."""
    cmd = " && ".join(step["commands"])
    day = record["date_utc"][:10]
    src = f"; {source}" if source else ""
    by = "`make bench`" if record.get("profile") == "full" else f"`bench/run_all.py --profile {record.get('profile')}`"
    return (f"_Measured {day} by {by} on {machine_stamp(record)} (git {record['git']['rev']}{src}); "
            f"step `{step['name']}`: `{cmd}`, {step['wall_s']:.0f} s wall._")


def render_step(record, step, key=None, source=None):
    """The Markdown of one step's figures (or only ``key``'s), under its stamp line."""
    figs = figures_by_step(record.get("profile", "full")).get(step["name"], {})
    lines = step["output"] + step.get("summary", [])
    if key is not None:
        if key not in figs:
            raise KeyError(f"step {step['name']} has no figures {key!r} (it has: {', '.join(figs) or 'none'})")
        parts = [f"{figs[key].title}:\n\n{render_figures(lines, figs[key])}"]
    else:
        parts = [f"{f.title}:\n\n{render_figures(lines, f)}" for f in figs.values()] or [text_block(lines)]
    return "\n\n".join([stamp(record, step, source), *parts])


def render_markdown(record, source=None):
    """The whole run as Markdown: the machine, every step's stamp and figures, and the step times."""
    m, g = record["machine"], record["git"]
    out = [f"# mocap benchmarks, {record['date_utc']} UTC (`make bench`, profile {record['profile']})", "",
           "| | |", "| --- | --- |",
           f"| date | {record['date_utc']} UTC, {record['total_wall_s'] / 60:.1f} min in all |",
           f"| git | {g['rev']} (branch {g['branch']}){', uncommitted changes: ' + ', '.join(g['changed']) if g['changed'] else ''} |",
           f"| CPU | {m['cpu']} |", f"| cores | {m['cpus']} logical CPUs{' = ' + m['topology'] if m['topology'] else ''} |",
           f"| memory | {m['memory']} |", f"| OS | {m['os']} |", f"| Python | {m['python']} |",
           f"| packages | {', '.join(f'{k} {v}' for k, v in m['packages'].items())} |",
           f"| thread environment | {', '.join(f'{k}={v}' for k, v in m['environment'].items()) or 'none set'} |",
           f"| load average at start, end | {record['load_start']}; {record['load_end']} |", ""]
    for step in record["steps"]:
        if step["rc"] != 0:
            out += [f"## {step['name']}: FAILED (exit {step['rc']})", "", text_block(step["output"][-20:]), ""]
            continue
        out += [f"## {step['name']}" + (f": {step['cites']}" if step["cites"] else ""), ""]
        if step["where"]:
            out += ["Quoted in " + "; ".join(w.replace("#", ": ", 1) for w in step["where"]) + ".", ""]
        out += [render_step(record, step, source=source), ""]
    out += ["## Step times", "", "| step | exit | wall s | CPU s | estimate s | load average before |",
            "| --- | --- | --- | --- | --- | --- |"]
    out += [f"| {s['name']} | {s['rc']} | {s['wall_s']:.1f} | {s['cpu_s']:.1f} | {s['estimate_s']:.0f} | "
            f"{s['load_before']} |" for s in record["steps"]]
    return "\n".join(out) + "\n"


#: A block of a document that bench/run_all.py --update-docs rewrites: ``STEP`` or ``STEP.KEY``.
BLOCK = re.compile(r"<!-- bench: (?P<ref>[\w-]+(?:\.[\w-]+)?(?: [\w-]+(?:\.[\w-]+)?)*) -->\n(?P<body>.*?)"
                   r"<!-- /bench -->", re.S)
BLOCK_OPEN = re.compile(r"<!-- bench: ")
BLOCK_CLOSE = "<!-- /bench -->"


def block_refs(text):
    """The ``STEP`` / ``STEP.KEY`` names of a Markdown text's bench blocks, in order.

    A block names one or more, space-separated: ``<!-- bench: pipeline.fresh imports -->``.
    """
    return [r for m in BLOCK.finditer(text) for r in m.group("ref").split()]


def update_blocks(text, record, source=None, name="the document"):
    """``text`` with every bench block rewritten from ``record``; ``(new text, refs rewritten, refs kept)``.

    A block of a step that failed in the run keeps its old content (it is in the second list).
    Raises ValueError, naming ``name`` and the line, when a block is not closed or names a step
    or figures that the run's profile does not have.
    """
    opens, closes = len(BLOCK_OPEN.findall(text)), text.count(BLOCK_CLOSE)
    if opens != closes or len(BLOCK.findall(text)) != opens:
        bad = next((i for i, ln in enumerate(text.splitlines(), 1) if "<!-- bench" in ln or BLOCK_CLOSE in ln), 0)
        raise ValueError(f"{name}: {opens} bench block openings and {closes} closings do not pair up "
                         f"(near line {bad}); each block is '<!-- bench: STEP[.KEY] -->' ... '{BLOCK_CLOSE}'")
    steps = {s["name"]: s for s in record["steps"]}
    figs = figures_by_step(record.get("profile", "full"))
    done, kept = [], []

    def repl(m):
        refs = m.group("ref").split()
        line = text.count("\n", 0, m.start()) + 1
        for ref in refs:
            step_name, _, key = ref.partition(".")
            if step_name not in figs or (key and key not in figs[step_name]):
                raise ValueError(f"{name}, line {line}: block names {ref!r}, no step or figures of bench/run_all.py "
                                 f"(expected STEP or STEP.KEY, see `bench/run_all.py --list`)")
        missing = [r for r in refs if steps.get(r.partition(".")[0], {}).get("rc") != 0]
        if missing:
            kept.extend(refs)
            return m.group(0)
        done.extend(refs)
        body = "\n\n".join(render_step(record, steps[r.partition(".")[0]], r.partition(".")[2] or None, source)
                            for r in refs)
        return f"<!-- bench: {m.group('ref')} -->\n{body}\n{BLOCK_CLOSE}"

    return BLOCK.sub(repl, text), done, kept


def read_record(path):
    """A run's record from its JSON file; ValueError naming the file and what is wrong."""
    import json

    try:
        record = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise ValueError(f"{path}: cannot read it ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: line {e.lineno}: not JSON ({e.msg})") from None
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
        raise ValueError(f"{path}: field 'format': expected {RECORD_FORMAT!r} (a bench/run_all.py result file)")
    return record


def latest_full_record(results=None):
    """The newest record (by modification time) of a full run of every step in ``results``.

    ``results`` defaults to bench/results; ValueError when it holds none.
    """
    import json

    results = RESULTS if results is None else Path(results)
    found = []
    for p in results.glob("*.json"):
        try:
            r = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(r, dict) and r.get("format") == RECORD_FORMAT and r.get("profile") == "full" and not r.get("only"):
            found.append((p.stat().st_mtime, p))
    if not found:
        raise ValueError(f"{results}: no record of a full run (bench/run_all.py, `make bench`) to update from")
    return max(found)[1]


def write_staged(path, text):
    """Write ``text`` to ``path`` through a temporary file in its folder, renamed at the end."""
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def update_docs(record_path, docs=None, root=ROOT, allow_partial=False):
    """Rewrite the bench blocks of README.md and docs/*.md (or ``docs``) from a full run's record.

    Returns the lines to print. Raises ValueError (one line) when the record is not a full run
    (a quick run's figures mean nothing) or a document's blocks are malformed; no document is
    written unless every one parses.
    """
    record = read_record(record_path)
    if record.get("profile") != "full" or (record.get("only") and not allow_partial):
        raise ValueError(f"{record_path}: field 'profile': expected a full run of every step (this one: "
                         f"{record.get('profile')}{', --only ' + record['only'] if record.get('only') else ''}); "
                         "the documents are rewritten only from `make bench`")
    rp = Path(record_path).resolve()
    source = rp.relative_to(root).as_posix() if rp.is_relative_to(root) else rp.name
    docs = [root / "README.md", *sorted((root / "docs").glob("*.md"))] if docs is None else [Path(d) for d in docs]
    new = {}
    report = []
    for doc in docs:
        text = doc.read_text(encoding="utf-8")
        shown = doc.relative_to(root).as_posix() if doc.resolve().is_relative_to(root) else str(doc)
        out, done, kept = update_blocks(text, record, source, shown)
        if done or kept:
            report.append(f"{shown}: {len(done)} block(s) rewritten"
                          + (f"; kept (step failed or not run): {', '.join(kept)}" if kept else ""))
        if out != text:
            new[doc] = out
    for doc, out in new.items():
        write_staged(doc, out)
    return report or ["no bench blocks found"]


def build_record(steps, profile, only, start, end, info, git, load_start, load_end):
    """The JSON record of a run: when, on what, and every step's command, times and output."""
    rev, branch, changed = git
    recs = [step_record(s) for s in steps]
    summary = summarise_gap_filling(steps)
    if summary:
        recs.append({"name": SUMMARY_STEP, "commands": ["bench/run_all.py: the accuracy-seed* steps pooled"],
                     "cites": "gap filling pooled over the accuracy seeds", "where": ["README.md#Gap filling"],
                     "estimate_s": 0, "rc": 0, "wall_s": 0.0, "cpu_s": 0.0, "load_before": "", "started_utc": "",
                     "output": summary, "summary": [],
                     "figures": {f.key: extract(summary, f) for f in SUMMARY_FIGURES}})
    return {"format": RECORD_FORMAT, "profile": profile, "only": only or "",
            "date_utc": f"{start:%Y-%m-%d %H:%M:%S}", "total_wall_s": round((end - start).total_seconds(), 1),
            "git": {"rev": rev + ("-dirty" if changed else ""), "branch": branch, "changed": list(changed)},
            "machine": info, "load_start": load_start, "load_end": load_end, "steps": recs}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    quick = os.environ.get("BENCH_QUICK", "").strip() not in ("", "0")
    ap.add_argument("--profile", choices=("full", "quick", "long"), default="quick" if quick else "full",
                    help="default: full, or quick when the environment sets BENCH_QUICK=1")
    ap.add_argument("--quick", action="store_const", const="quick", dest="profile",
                    help="the same as --profile quick: every script at its smallest size (figures meaningless)")
    ap.add_argument("--only", help="comma-separated step names (see --list); the session step is added "
                    "when a step needs it")
    ap.add_argument("--list", action="store_true", help="print the steps, their commands and estimates; run nothing")
    ap.add_argument("--out", type=Path, help="result log (default: bench/results/<UTC date>-<rev>.txt); the "
                    "record and its Markdown go beside it (.json, .md)")
    ap.add_argument("--render", type=Path, metavar="RESULT_JSON", help="print a run's record as Markdown; run nothing")
    ap.add_argument("--update-docs", nargs="?", const="latest", metavar="RESULT_JSON", help="rewrite the bench "
                    "blocks of README.md and docs/*.md from a full run's record (default: the newest full run in "
                    "bench/results); run nothing")
    ap.add_argument("--map", action="store_true", help="print the Markdown map from the documents' figures to "
                    "the steps (bench/README.md holds it); run nothing")
    ap.add_argument("--check-docs", action="store_true", help="check that every bench script the documents cite "
                    "is run, every README bench section is mapped and holds a block of its step, every block "
                    "names a step, and bench/README.md's map is current; exit 1 if not")
    ap.add_argument("--strict", action="store_true", help="with --check-docs: a block not yet written by "
                    "`make bench` is a problem too")
    ap.add_argument("--condition-numbers", type=Path, metavar="CALIBRATION_JSON", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.condition_numbers:
        print(condition_numbers(args.condition_numbers))
        return 0
    if args.map:
        print(map_markdown())
        return 0
    if args.check_docs:
        problems = check_docs(strict=args.strict)
        print("\n".join(problems) if problems else "documents, steps and bench/README.md agree")
        return 1 if problems else 0
    if args.render or args.update_docs:
        try:
            if args.render:
                print(render_markdown(read_record(args.render)), end="")
            else:
                record = latest_full_record() if args.update_docs == "latest" else Path(args.update_docs)
                print(f"from {record}:")
                print("\n".join(update_docs(record)))
        except (ValueError, KeyError) as e:
            print(f"error: {e.args[0]}", file=sys.stderr)
            return 2
        return 0

    steps = profile_steps(args.profile)
    if args.only:
        wanted = {w.strip() for w in args.only.split(",") if w.strip()}
        unknown = wanted - {s.name for s in steps}
        if unknown:
            print(f"error: --only: no step {', '.join(sorted(unknown))} in profile {args.profile} "
                  f"(steps: {', '.join(s.name for s in steps)})", file=sys.stderr)
            return 2
        if any("{session}" in a for s in steps if s.name in wanted for c in s.commands for a in c):
            wanted.add("session")
        steps = [s for s in steps if s.name in wanted]
    estimate = sum(s.estimate_s for s in steps)
    if args.list:
        for s in steps:
            print(f"{s.name:18s} ~{s.estimate_s:4.0f} s  " + " && ".join(display_command(c) for c in s.commands))
            if s.cites:
                print(f"{'':26s}{s.cites}")
        print(f"estimated total on an idle 2-core machine: {estimate / 60:.1f} min")
        return 0

    git = git_revision()
    rev, branch, changed = git
    path = args.out or result_path(args.profile, rev, bool(changed))
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    log = Log(partial)
    start = utc_now()
    log(f"# mocap benchmarks, profile {args.profile} (bench/run_all.py)")
    log(f"date: {start:%Y-%m-%d %H:%M:%S} UTC")
    log(f"git: {rev} (branch {branch})" + (f", with uncommitted changes to {len(changed)} tracked file(s): "
                                           + ", ".join(changed) if changed else ", work tree clean"))
    info = machine_info()
    log("\n".join(machine_lines(info) + version_lines(info)))
    load_start = load()
    log(f"load average at start (1, 5, 15 min): {load_start}"
        + ("   NOTE: the machine is not idle" if os.getloadavg()[0] > 0.5 else ""))
    log(f"steps: {len(steps)}, estimated {estimate / 60:.1f} min on an idle 2-core machine")

    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           "PYTHONPATH": os.pathsep.join([str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep)
                                                         if p])}
    with tempfile.TemporaryDirectory(prefix="mocap-bench-all-") as tmp:
        subst = {"py": sys.executable, "tmp": tmp, "session": str(Path(tmp) / "session")}
        for n, step in enumerate(steps, 1):
            run_step(step, n, len(steps), subst, env, log)
    summary = summarise_gap_filling(steps)
    if summary:
        log("\n== summary")
        log("\n".join(summary))
    end = utc_now()
    total = (end - start).total_seconds()
    log(f"\n== steps ({start:%Y-%m-%d} from {start:%H:%M} UTC, git {rev})")
    log(f"{'step':20s} {'exit':>4s} {'wall s':>8s} {'CPU s':>8s} {'estimate s':>10s}")
    for s in steps:
        r = s.result
        log(f"{s.name:20s} {r.get('rc', '-'):>4} {r.get('wall', float('nan')):8.1f} "
            f"{r.get('cpu', float('nan')):8.1f} {s.estimate_s:10.0f}")
    failed = [s.name for s in steps if s.result.get("rc") != 0]
    load_end = load()
    log(f"total wall {total / 60:.1f} min; load average at the end: {load_end}"
        + (f"; FAILED: {', '.join(failed)}" if failed else "; every step exited 0"))
    import json

    record = build_record(steps, args.profile, args.only, start, end, info, git, load_start, load_end)
    json_path, md_path = path.with_suffix(".json"), path.with_suffix(".md")
    write_staged(json_path, json.dumps(record, indent=1, ensure_ascii=False) + "\n")
    shown = {p: (p.relative_to(ROOT).as_posix() if p.resolve().is_relative_to(ROOT) else str(p))
             for p in (path, json_path, md_path)}
    write_staged(md_path, render_markdown(record, shown[json_path]))
    log.file.close()
    partial.replace(path)
    print(f"\nresults: {shown[path]} (log), {shown[json_path]} (record), {shown[md_path]} (tables)")
    if args.profile == "full" and not args.only:
        print(f"to rewrite the documents' bench blocks from it: {Path(sys.executable).name} bench/run_all.py "
              f"--update-docs {shown[json_path]}")
    return 1 if failed else 0

if __name__ == "__main__":
    sys.exit(main())
