"""The report stage on a long trial, against the previous way of drawing it and against plain figures.

Run from the repository root:

    .venv/bin/python bench/report.py [--session DIR] [--minutes 10] [--repeat 3]

Makes a synthetic session with one trial of the given length at 100 Hz (``mocap synth DIR
--duration 600 --trials 1``, ``mocap calibrate``, then ``pipelines/joint-inputs.toml`` once),
unless ``--session`` names one whose ``trial_01/out/`` is already there. Then, in this one
process and in turn, ``--repeat`` times each, it times in CPU seconds (``time.process_time``:
the machine is shared):

- **report stage**: :func:`mocap.report.write_report` as the pipeline's report stage calls it,
  with the tables it holds in memory (the 2D data, kinematics, triangulated markers,
  joints, torques, motors: read here beforehand, untimed) and formats png + html;
- **previous**: the same with the round-2 drawing: constrained layout (its measuring pass
  and a second draw per figure) and every CSV file read back;
- **plain figures**: as many plain matplotlib figures as the report draws, of the same
  sizes and grids of axes, one 4000-point line per axes, saved as PNG: about the least a
  report of these figures can cost with matplotlib.

It prints the best time of each and the ratios to the report stage, and the time of the
first call, which imports matplotlib and fills its font caches (as in a pipeline run).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402

from bench.pipeline import make_session as calibrated_session  # noqa: E402
from bench.timing import best_of  # noqa: E402
from mocap.report import figures, write_report  # noqa: E402

PIPELINE = _HERE.parent / "pipelines" / "joint-inputs.toml"


def make_session(folder: Path, minutes: float) -> Path:
    """bench/pipeline.py's calibrated session, with its trial run through joint-inputs."""
    calibrated_session(folder, minutes)
    subprocess.run([sys.executable, "-m", "mocap.cli", "run", str(PIPELINE), str(folder / "trial_01")], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return folder


@contextlib.contextmanager
def previous_drawing():
    """The round-2 figures: constrained layout instead of fixed margins, ``savefig`` (a
    layout pass and a draw per figure) with Pillow's default compression, status names
    mapped row by row."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mocap.core.vocabulary import MISSING, STATUS_CODES
    from mocap.report import data
    from mocap.report import write as report_write

    def constrained(width_in, height_in):
        fig = Figure(figsize=(width_in, height_in), dpi=figures.DPI, layout="constrained")
        FigureCanvasAgg(fig)
        return fig

    def savefig_png(fig):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=figures.DPI)
        fig.clear()
        return buf.getvalue()

    def status_codes(series, n):
        if series is None:
            return np.zeros(n, dtype=np.int8)
        return series.astype(str).str.strip().str.lower().map(STATUS_CODES).fillna(MISSING).to_numpy(np.int8)

    saved = figures._figure, figures._place, report_write._png, figures._status_codes, data._status_codes
    figures._figure, figures._place, report_write._png = constrained, lambda fig, **kw: None, savefig_png
    figures._status_codes = data._status_codes = status_codes
    try:
        yield
    finally:
        figures._figure, figures._place, report_write._png, figures._status_codes, data._status_codes = saved


def plain_figures(layouts):
    """Plain figures of the given (width_in, height_in, rows, cols, 3d) layouts, as PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    t = np.linspace(0.0, 600.0, 4000)
    y = np.sin(t)
    out = []
    for w, h, rows, cols, is3d in layouts:
        fig = Figure(figsize=(w, h), dpi=figures.DPI)
        FigureCanvasAgg(fig)
        if is3d:
            fig.add_subplot(projection="3d").plot(t, y, y)
        else:
            for ax in fig.subplots(rows, cols, sharex=True, squeeze=False).ravel():
                ax.plot(t, y)
                ax.set_ylabel("y (m)")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=figures.DPI)
        out.append(buf.getvalue())
    return out


def layouts_of(trial, quality, preloaded):
    """(width, height, rows, cols, 3d) of each figure the report draws."""
    from mocap.report import FIGURES
    from mocap.report.data import _load

    o = _load(trial, None, preloaded)
    o.quality = quality
    found = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name in FIGURES:
            fig, _ = figures._FIGURE_BUILDERS[name](o)
            if fig is None:
                continue
            w, h = fig.get_size_inches()
            ax = fig.axes[0]
            rows, cols = ax.get_subplotspec().get_gridspec().get_geometry()
            found.append((w, h, rows, cols, ax.name == "3d"))
    return found


def best_cpu(fn, repeat):
    """Least CPU time (``time.process_time``) of ``repeat`` calls of ``fn()``, s."""
    return best_of(fn, repeat, clock=time.process_time)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--session", type=Path, help="a session made before (its trial_01/out/ is reused)")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    from mocap.io.kinematics import read_kinematics
    from mocap.io.markers3d import read_markers3d
    from mocap.io.points2d import read_points2d
    from mocap.io.results import read_joints, read_motors, read_torques
    from mocap.io.trial import read_trial

    with tempfile.TemporaryDirectory(prefix="bench-report-") as tmp:
        session = args.session or make_session(Path(tmp) / "session", args.minutes)
        trial = session / "trial_01"
        if not (trial / "out" / "kinematics.csv").is_file():
            subprocess.run([sys.executable, "-m", "mocap.cli", "run", str(PIPELINE), str(trial)], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        quality = json.loads((trial / "out" / "quality.json").read_text())
        rate = quality.get("rate_hz")
        outd = trial / "out"
        preloaded = {"kinematics.csv": read_kinematics(outd / "kinematics.csv"),
                     "markers3d.csv": read_markers3d(outd / "markers3d.csv", rate_hz=rate)}
        for name, read in (("joints.csv", read_joints), ("torques.csv", read_torques), ("motors.csv", read_motors)):
            if (outd / name).is_file():
                preloaded[name] = read(outd / name)
        cfg = read_trial(trial)
        points = cfg.points2d_path()
        preloaded[points.name] = read_points2d(points, image_height_px=cfg.image_height_px,
                                               marker_names=cfg.dltdv_markers,
                                               require_frame=points.name == "points2d.csv")
        frames = len(preloaded["kinematics.csv"].frames)
        out = Path(tmp) / "report"

        def stage():
            write_report(trial, out_dir=out, quality=quality, preloaded=preloaded)

        def previous():
            with previous_drawing():
                write_report(trial, out_dir=out, quality=quality)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            cold = best_cpu(stage, 1)             # imports and font caches, then warm for every variant alike
            layouts = layouts_of(trial, quality, preloaded)
            rows = [("report stage", best_cpu(stage, args.repeat)),
                    ("report stage, first call (matplotlib imported)", cold),
                    ("previous (constrained layout, CSVs read)", best_cpu(previous, args.repeat)),
                    ("plain figures", best_cpu(lambda: plain_figures(layouts), args.repeat))]
    new = rows[0][1]
    print(f"trial: {frames} frames, {len(layouts)} figures; best of {args.repeat}, CPU seconds")
    print(f"{'':48s} {'CPU (s)':>8s} {'/ report stage':>15s}")
    for name, sec in rows:
        print(f"{name:48s} {sec:8.2f} {sec / new:15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
