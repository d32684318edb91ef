"""The report's figures drawn in a second process while the pipeline's later stages run.

Drawing the figures of a 10-minute trial takes matplotlib several seconds of one core, and
the report is the last stage. Most figures only need the outputs of early stages: the
kinematics figures need nothing after ``write_kinematics``, the residuals nothing after
``triangulate``. So, when a pipeline has a report stage, a figure is handed to a worker
process as soon as every stage that produces what it reads (:data:`PRODUCERS`, from
:data:`mocap.report.FIGURE_INPUTS`) has run, and the report stage collects the PNGs. The
figures are the ones the report stage would draw itself, byte for byte (tested): each is
drawn from the objects the report stage would be given, and none of those changes after
its producing stages.

The worker (:mod:`mocap.pipeline.figure_worker`) is a subprocess started with the first
stage; it imports matplotlib while the first stages run, ignores Ctrl-C (the parent decides
when a run stops) and is reused by later trials of the same process. It is used only where
a core is otherwise idle: not in a ``--jobs`` worker or a Dask worker (a process or thread
other than the main one of the main process), and not on a one-core machine. Whatever goes
wrong in it, the report stage draws the figure itself.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

#: The stages whose results each report input depends on (kinematics: every conditioning
#: step; joints: rcm computes them, export writes joints.csv and hands the table over).
PRODUCERS = {
    "kinematics": ("triangulate", "fill", "lowpass", "derivatives", "write_kinematics"),
    "markers3d": ("triangulate",),
    "joints": ("triangulate", "fill", "lowpass", "derivatives", "rcm", "export"),
    "torques": ("dynamics",),
    "motors": ("dynamics",),
    "sar_forces": ("sar",),
    # quality.json sections
    "shaft": ("shaft_check",),
    "rcm": ("rcm",),
    "dynamics": ("dynamics",),
    "triangulation": ("triangulate",),
}


def claim(request: Path, name: str) -> bool:
    """Take figure ``name`` of ``request`` for drawing; True for the one process (the worker
    or the report stage) that gets it (an exclusive file creation is atomic)."""
    try:
        os.close(os.open(f"{request}.{name}.claim", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


#: Longest wait (s) for one answer of the worker before it is killed and the report stage
#: draws the figures itself (a figure of a 10-minute trial takes it about 1 s).
ANSWER_TIMEOUT_S = 120.0
_FOLDER_PREFIX = "mocap-figures-"


class _Worker:
    """A ``python -m mocap.pipeline.figure_worker`` process; requests and results travel as
    pickle files in a private folder, announced by one line on its stdin / stdout each.

    A plain subprocess rather than :mod:`multiprocessing`: its ``spawn`` and ``forkserver``
    start methods import the caller's main script again in the child (re-running a user's
    script that has no ``if __name__ == "__main__"`` guard), and ``fork`` copies a process
    that may hold threads and locks. Raises OSError when it cannot be started.
    """

    def __init__(self):
        import shutil
        import subprocess
        import sys
        import tempfile

        _sweep_folders(Path(tempfile.gettempdir()))
        self.folder = Path(tempfile.mkdtemp(prefix=f"{_FOLDER_PREFIX}{os.getpid()}-"))
        # The worker imports this very mocap, wherever it was imported from.
        here = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)}
        try:
            # Unbuffered: a line read ahead into a Python buffer would be invisible to select().
            self.proc = subprocess.Popen([sys.executable, "-m", "mocap.pipeline.figure_worker", str(self.folder)],
                                         env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.DEVNULL, bufsize=0)
        except (OSError, ValueError):
            shutil.rmtree(self.folder, ignore_errors=True)
            raise
        self.sent = 0
        self.pending: list = []
        self.ready = False

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _line(self) -> bytes:
        """The worker's next line; b"" (and the worker killed) after ANSWER_TIMEOUT_S."""
        if os.name == "posix":
            import select

            ready, _, _ = select.select([self.proc.stdout], [], [], ANSWER_TIMEOUT_S)
            if not ready:
                self.stop()
                return b""
        return self.proc.stdout.readline()

    def wait_ready(self) -> bool:
        """Wait until the worker has imported what it draws with (its first line); False
        if it ended instead."""
        if not self.ready:
            self.ready = self._line().strip() == b"ready"
        return self.ready

    def submit(self, payload) -> Path:
        """Send one request ``(figure names, outputs)``; returns its path."""
        import pickle

        self.sent += 1
        request = self.folder / f"request-{self.sent}.pkl"
        with open(request, "wb") as fh:
            pickle.dump(payload, fh, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.write(f"{request}\n".encode())
        self.proc.stdin.flush()
        self.pending.append(request)
        return request

    def result(self, request: Path) -> dict:
        """What the worker drew of ``request`` (answers come in order; older requests'
        answers are read and discarded first); {} if it failed or took too long."""
        import pickle

        body = {}
        if not self.wait_ready():
            return body
        while request in self.pending:
            done = self.pending.pop(0)
            line = self._line().decode().strip()
            answer = done.with_suffix(".out")
            body = {}
            if line == f"ok {done}":
                with open(answer, "rb") as fh:
                    body = pickle.load(fh)
            for f in (done, answer, *done.parent.glob(f"{done.name}.*.claim")):
                f.unlink(missing_ok=True)
        return body

    def stop(self) -> None:
        """End the worker now (whatever it is drawing)."""
        if self.alive():
            self.proc.kill()
        self.proc.wait()

    def close(self) -> None:
        """End the worker (it finishes the figure it is drawing) and remove its folder."""
        import shutil

        try:
            self.proc.stdin.close()
            self.proc.wait(timeout=2)
        except Exception:  # noqa: BLE001 - a worker that does not end is killed
            self.stop()
        self.proc.stdout.close()
        shutil.rmtree(self.folder, ignore_errors=True)


def _sweep_folders(tmp: Path) -> None:
    """Remove the request folders of processes that are gone (a run killed with its worker)."""
    import shutil

    from .processes import pid_alive

    for folder in tmp.glob(f"{_FOLDER_PREFIX}*-*"):
        pid = folder.name[len(_FOLDER_PREFIX):].split("-", 1)[0]
        if pid.isdigit() and int(pid) != os.getpid() and not pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


_WORKER = None


def _worker() -> _Worker:
    """This process's figure worker, started on first use (and again if it died)."""
    global _WORKER
    if _WORKER is None or not _WORKER.alive():
        import atexit

        if _WORKER is not None:
            _WORKER.close()
        _WORKER = _Worker()
        atexit.register(_WORKER.close)
    return _WORKER


def wanted(setting) -> bool:
    """Whether to draw ahead: ``setting`` True / False, or ``"auto"`` (a spare core, in
    the main thread of a process that is not itself a worker)."""
    if setting is True or setting is False:
        return setting
    if setting != "auto":
        from mocap.core.errors import MocapValueError

        raise MocapValueError(f"report figure_process: expected \"auto\", true or false, got {setting!r}")
    import multiprocessing

    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return (cpus >= 2 and multiprocessing.parent_process() is None
            and threading.current_thread() is threading.main_thread())


def figure_waits(stage_names) -> dict:
    """For each report figure, the stages of this pipeline (before its report stage) that
    must have run before it can be drawn."""
    from mocap.report import FIGURE_INPUTS

    stages = list(stage_names)
    before = set(stages[:stages.index("report")]) if "report" in stages else set(stages)
    return {name: {s for key in (*tables, *sections) for s in PRODUCERS[key]} & before
            for name, (tables, sections) in FIGURE_INPUTS.items()}


class FiguresAhead:
    """Hands figures to the worker as their inputs become final; see the module docstring.

    Parameters
    ----------
    stage_names : sequence of str
        The pipeline's stages in order; only those before its report stage count.
    """

    def __init__(self, stage_names):
        from collections import Counter

        self._waits = figure_waits(stage_names)
        stages = list(stage_names)
        # A stage listed twice counts as run once its last run before the report is done.
        self._runs_left = Counter(stages[:stages.index("report")] if "report" in stages else stages)
        self._requests: dict = {}
        self._worker = _worker()       # starts importing matplotlib while the first stages run

    def stage_done(self, stage: str, state) -> None:
        """Record that ``stage`` ran; send the figures whose inputs are now final."""
        self._runs_left[stage] -= 1
        ready = [n for n, waits in self._waits.items()
                 if n not in self._requests and all(self._runs_left[s] <= 0 for s in waits)]
        if not ready:
            return
        request = None
        if self._worker.alive():       # else the report stage draws them (no restart mid-trial)
            try:
                request = self._worker.submit((ready, _outputs_for(ready, state)))
            except Exception:  # noqa: BLE001 - the report stage draws these itself
                request = None
        self._requests.update(dict.fromkeys(ready, request))

    def finish(self) -> None:
        """End of the trial (done, failed or interrupted): claim every figure the worker has
        not started, so that it skips them."""
        for name, request in self._requests.items():
            if request is not None:
                try:
                    claim(request, name)
                except OSError:
                    pass

    def names(self) -> list:
        """The figures the worker will provide. Those it has not started are taken back
        first, last first (it works from the first), for the report stage to draw
        meanwhile. In a process that has not imported matplotlib yet, the next one is left
        to the worker: importing matplotlib here costs about as much as drawing it."""
        import sys

        alive = self._worker.alive()
        unstarted = [n for n, r in self._requests.items()
                     if r is not None and not Path(f"{r}.{n}.claim").exists()]
        if alive and "matplotlib.figure" not in sys.modules:
            unstarted = unstarted[1:]
        for name in reversed(unstarted if alive else list(self._requests)):
            request = self._requests[name]
            try:
                if request is not None and (not alive or claim(request, name)):
                    self._requests[name] = None
            except OSError:              # its folder is gone with its worker
                self._requests[name] = None
        return [n for n, r in self._requests.items() if r is not None]

    def collect(self) -> dict:
        """The figures the worker drew (waiting for it), as :func:`mocap.report.draw_figures`
        returns them; any it failed to draw are left out."""
        drawn = {}
        for request in dict.fromkeys(r for r in self._requests.values() if r is not None):
            try:
                body = self._worker.result(request)
            except Exception:  # noqa: BLE001 - a broken worker: the report stage draws
                body = {}
            drawn.update({n: v for n, v in body.items() if self._requests.get(n) == request})
        return drawn


def report_inputs(state) -> tuple[dict, dict]:
    """``(quality, preloaded)`` as the report stage passes them to
    :func:`mocap.report.write_report` at this point of the run."""
    from .verdict import trial_verdict

    quality = {"rate_hz": state.rate_hz, **state.quality, "warnings": state.warning_messages(),
               "skipped": dict(state.skipped)}
    # the verdict on the stages so far (the report's first line; quality.json's is on all of them)
    quality["verdict"], quality["verdict_reasons"] = trial_verdict(quality)
    # What this run wrote and still holds need not be read back (40 MB of kinematics.csv
    # for a 10-minute trial); a file of an earlier run is never read (write_report readable=).
    written = set(state.outputs)
    preloaded = {name: obj for name, obj in (("kinematics.csv", state.kinematics), ("markers3d.csv", state.markers3d))
                 if obj is not None and state.cfg.out / name in written}
    preloaded.update(state.tables)          # read or written by this run
    return quality, preloaded


def _outputs_for(names, state):
    """The report's view of the outputs, with only what these figures read."""
    from mocap.io.atomic import to_jsonable
    from mocap.report import FIGURE_INPUTS
    from mocap.report.data import TABLE_FILES, _load

    quality, preloaded = report_inputs(state)
    fields = {t for n in names for t in FIGURE_INPUTS[n][0]}
    # Only the tables these figures read travel to the worker (the 2D data too: residuals).
    files = set(TABLE_FILES.values())
    keep = {TABLE_FILES[f] for f in fields}
    preloaded = {k: v for k, v in preloaded.items() if k in keep or (k not in files and "residuals" in names)}
    outputs = _load(state.cfg.folder, state.cfg.out, preloaded, fields=fields, readable=state.read_from_out)
    outputs.quality = to_jsonable(quality)
    m = outputs.markers3d
    if m is not None and hasattr(m, "covariance_m2") and ("position" not in names or outputs.kinematics is not None):
        # Only the position figure reads the markers' SDs from markers3d, and only without
        # kinematics (report.figures._fig_position): else the (T, M, 3, 3) covariances of the
        # triangulation and of the calibration (17 MB on a 10-minute trial) need not travel.
        import dataclasses

        light = dataclasses.replace(m, covariance_m2=None, calibration_cov_m2=None)
        outputs.markers3d = light
        outputs.held = {k: (light if v is m else v) for k, v in outputs.held.items()}
    return outputs
