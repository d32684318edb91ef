"""The report's figures drawn ahead in a second process (mocap.pipeline.figures_ahead)."""

from __future__ import annotations

import re
import sys
import threading
from pathlib import Path

import pytest
from helpers import copy_trial_to, run_ok

from mocap.core.errors import MocapValueError
from mocap.pipeline import figures_ahead
from mocap.pipeline.registry import STEPS
from mocap.pipeline.runner import load_pipeline
from mocap.report import FIGURE_INPUTS, FIGURES

REPO = Path(__file__).resolve().parents[2]
JOINT_INPUTS = REPO / "pipelines" / "joint-inputs.toml"


def _pipeline(tmp_path, setting: str) -> Path:
    text = JOINT_INPUTS.read_text()
    text, n = re.subn(r'(stage = "report"[^\n]*\n)', lambda m: m.group(1) + f"figure_process = {setting}\n", text,
                      count=1)
    assert n == 1
    path = tmp_path / f"joint-inputs-{setting.strip(chr(34))}.toml"
    path.write_text(text)
    return path


def _run(calibrated_session, tmp_path, setting: str, where: str):
    """trial_01 run through joint-inputs with ``figure_process = setting``, in its own copy
    of the session (same folder names, so that the pages can be compared)."""
    trial = copy_trial_to(calibrated_session, tmp_path / where / "s")
    run_ok(_pipeline(tmp_path, setting), trial, force=True)
    return trial / "out" / "report"


def _page(report: Path) -> str:
    """report.html without what differs between two runs in two folders: the folder (in
    the paths shown) and the drive simulation's own run time."""
    text = (report / "report.html").read_text().replace(str(report.parents[2]), "ROOT")
    return re.sub(r"wall_time_s&quot;: [0-9.e+-]+", "wall_time_s&quot;: T", text)


@pytest.mark.slow
def test_figures_drawn_ahead_equal_those_drawn_by_the_report_stage(calibrated_session, tmp_path, monkeypatch):
    from_worker = []
    collect = figures_ahead.FiguresAhead.collect

    def spy(self):
        drawn = collect(self)
        from_worker.extend(drawn)
        return drawn

    monkeypatch.setattr(figures_ahead.FiguresAhead, "collect", spy)
    alone = _run(calibrated_session, tmp_path, "false", "alone")
    assert from_worker == []
    # A worker still importing matplotlib would lose every figure to the report stage on
    # this short trial: start it first. The caller's own matplotlib style (a notebook's)
    # must change neither the figures the report stage draws nor those of the worker.
    assert figures_ahead._worker().wait_ready()
    import matplotlib

    with matplotlib.rc_context({"lines.linewidth": 3.0, "axes.facecolor": "#eeeeee"}):
        ahead = _run(calibrated_session, tmp_path, "true", "ahead")
    assert from_worker, "the worker drew no figure"
    names = sorted(p.name for p in alone.iterdir())
    assert names == sorted(p.name for p in ahead.iterdir())
    assert {f"{n}.png" for n in ("position", "velocity", "joints", "dynamics", "residuals")} <= set(names)
    for name in names:
        if name.endswith(".png"):
            assert (alone / name).read_bytes() == (ahead / name).read_bytes(), name
    assert _page(alone) == _page(ahead)


@pytest.mark.slow
def test_a_worker_that_fails_leaves_the_figures_to_the_report_stage(calibrated_session, tmp_path, monkeypatch):
    """A worker that cannot start (here: it exits at once) changes nothing in the report."""
    alone = _run(calibrated_session, tmp_path, "false", "alone")

    class Broken(figures_ahead._Worker):
        def __init__(self):
            import subprocess
            import tempfile

            self.folder = Path(tempfile.mkdtemp(prefix="mocap-figures-test-"))
            self.proc = subprocess.Popen([sys.executable, "-c", "pass"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE)
            self.sent, self.pending, self.ready = 0, [], False

    monkeypatch.setattr(figures_ahead, "_WORKER", None)
    monkeypatch.setattr(figures_ahead, "_Worker", Broken)
    broken = _run(calibrated_session, tmp_path, "true", "broken")
    for name in sorted(p.name for p in alone.iterdir()):
        if name.endswith(".png"):
            assert (alone / name).read_bytes() == (broken / name).read_bytes(), name
    assert _page(alone) == _page(broken)
    monkeypatch.setattr(figures_ahead, "_WORKER", None)   # the next test starts a real worker again


def test_worker_answers_and_cleans_up_when_its_input_ends():
    """A request for a figure whose data are absent is answered (the figure skipped, with
    its reason); at the end of its input (a parent that died) the worker removes its folder."""
    from mocap.report.data import _Outputs

    worker = figures_ahead._Worker()
    try:
        assert worker.wait_ready()
        request = worker.submit((["sar"], _Outputs(trial_dir=Path("."), out=Path("."))))
        png, text, raised = worker.result(request)["sar"]
        assert png is None and "sar" in text.lower()
    finally:
        worker.proc.stdin.close()
        assert worker.proc.wait(timeout=30) == 0
        worker.proc.stdout.close()
    assert not worker.folder.exists()


def test_answers_already_waiting_in_the_pipe_are_read_at_once(monkeypatch):
    """"ready" and an answer written before the parent reads either: both are read without
    waiting for the timeout (a buffered reader had read both, and select() then waited)."""
    import time

    from mocap.report.data import _Outputs

    monkeypatch.setattr(figures_ahead, "ANSWER_TIMEOUT_S", 20.0)
    worker = figures_ahead._Worker()
    try:
        request = worker.submit((["sar"], _Outputs(trial_dir=Path("."), out=Path("."))))
        deadline = time.perf_counter() + 120.0
        while not request.with_suffix(".out").exists() and time.perf_counter() < deadline:
            time.sleep(0.05)       # the worker starts, says ready and answers meanwhile
        time.sleep(0.5)            # its answer line follows the .out file
        t0 = time.perf_counter()
        assert "sar" in worker.result(request)
        assert time.perf_counter() - t0 < 5.0
    finally:
        worker.close()


def test_claim_goes_to_one_taker(tmp_path):
    request = tmp_path / "request-1.pkl"
    assert figures_ahead.claim(request, "joints")
    assert not figures_ahead.claim(request, "joints")
    assert figures_ahead.claim(request, "path3d")


def test_every_figure_input_has_its_producing_stages():
    for name in FIGURES:
        tables, sections = FIGURE_INPUTS[name]
        for key in (*tables, *sections):
            assert key in figures_ahead.PRODUCERS, (name, key)
    assert {s for stages in figures_ahead.PRODUCERS.values() for s in stages} <= set(STEPS)


def test_figures_wait_for_their_stages():
    waits = figures_ahead.figure_waits(["triangulate", "fill", "lowpass", "derivatives", "write_kinematics",
                                        "shaft_check", "rcm", "export", "dynamics", "report", "metrics"])
    assert waits["residuals"] == {"triangulate"}
    assert waits["position"] == {"triangulate", "fill", "lowpass", "derivatives", "write_kinematics"}
    assert waits["path3d"] == waits["position"] | {"shaft_check", "rcm", "export"}
    assert waits["dynamics"] == {"dynamics"}
    assert waits["sar"] == set()          # no sar stage: sar_forces.csv cannot change during the run


def test_auto_only_in_the_main_thread_and_setting_checked():
    assert figures_ahead.wanted(True) is True and figures_ahead.wanted(False) is False
    seen = []
    thread = threading.Thread(target=lambda: seen.append(figures_ahead.wanted("auto")))
    thread.start()
    thread.join()
    assert seen == [False]
    with pytest.raises(MocapValueError, match="figure_process"):
        figures_ahead.wanted("sometimes")


class _Status:
    """A stand-in worker that is alive or not."""

    def __init__(self, alive: bool):
        self._alive = alive

    def alive(self):
        return self._alive


def _ahead(alive: bool, request: Path, names) -> figures_ahead.FiguresAhead:
    """A FiguresAhead whose figures ``names`` all went to ``request``; the first is being drawn."""
    ahead = figures_ahead.FiguresAhead.__new__(figures_ahead.FiguresAhead)
    ahead._worker = _Status(alive)
    ahead._requests = dict.fromkeys(names, request)
    assert figures_ahead.claim(request, names[0])
    return ahead


def test_take_back_leaves_the_worker_its_next_figure_until_matplotlib_is_imported(tmp_path, monkeypatch):
    ahead = _ahead(True, tmp_path / "request-1.pkl", ["position", "velocity", "jerk"])
    monkeypatch.delitem(sys.modules, "matplotlib.figure", raising=False)
    assert ahead.names() == ["position", "velocity"]          # jerk taken back, velocity left
    monkeypatch.setitem(sys.modules, "matplotlib.figure", object())
    assert ahead.names() == ["position"]                      # now velocity too


def test_everything_is_taken_back_from_a_dead_worker(tmp_path):
    assert _ahead(False, tmp_path / "request-1.pkl", ["position", "velocity"]).names() == []


class _Recorder:
    """A stand-in worker that records what it is sent."""

    def __init__(self, folder):
        self.folder, self.sent = folder, []

    def alive(self):
        return True

    def submit(self, payload):
        self.sent.append(payload[0])
        return self.folder / f"request-{len(self.sent)}.pkl"


def test_a_stage_listed_twice_counts_once_its_last_run_is_done(tmp_path, monkeypatch):
    worker = _Recorder(tmp_path)
    monkeypatch.setattr(figures_ahead, "_worker", lambda: worker)
    monkeypatch.setattr(figures_ahead, "_outputs_for", lambda names, state: None)
    stages = ["triangulate", "fill", "lowpass", "derivatives", "write_kinematics", "lowpass", "derivatives",
              "write_kinematics", "report"]
    ahead = figures_ahead.FiguresAhead(stages)
    for stage in stages[:5]:
        ahead.stage_done(stage, None)
    assert not any("position" in sent for sent in worker.sent)     # lowpass runs again
    for stage in stages[5:8]:
        ahead.stage_done(stage, None)
    assert any("position" in sent for sent in worker.sent)
    ahead.finish()                 # the worker is told to skip every figure it has not started
    assert all(figures_ahead.claim(r, n) is False for n, r in ahead._requests.items())


def test_a_worker_that_cannot_start_means_no_figure_process(monkeypatch, tmp_path):
    import subprocess
    import tempfile

    from mocap.pipeline.runner import _figures_ahead

    def no_python(*args, **kwargs):
        raise FileNotFoundError("no such python")

    monkeypatch.setattr(figures_ahead, "_WORKER", None)
    monkeypatch.setattr(subprocess, "Popen", no_python)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert _figures_ahead([("report", {"figure_process": True}, {})]) is None
    assert list(tmp_path.iterdir()) == []          # its request folder was removed


def test_a_worker_that_does_not_answer_is_stopped(monkeypatch, tmp_path):
    if sys.platform == "win32":
        pytest.skip("no timeout on pipes under Windows")

    class Mute(figures_ahead._Worker):
        def __init__(self):
            import subprocess

            self.folder = tmp_path
            self.proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            self.sent, self.pending, self.ready = 0, [], False

    monkeypatch.setattr(figures_ahead, "ANSWER_TIMEOUT_S", 0.5)
    worker = Mute()
    assert worker.result(worker.submit((["sar"], None))) == {}
    assert not worker.alive()
    worker.proc.stdin.close()
    worker.proc.stdout.close()


def test_request_folders_of_dead_processes_are_swept(tmp_path):
    import subprocess

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True).stdout.strip()
    stale = tmp_path / f"mocap-figures-{gone}-abc"
    mine = tmp_path / f"mocap-figures-{__import__('os').getpid()}-def"
    for folder in (stale, mine):
        folder.mkdir()
        (folder / "request-1.pkl").write_bytes(b"x")
    figures_ahead._sweep_folders(tmp_path)
    assert not stale.exists() and mine.exists()


def test_figure_process_setting_is_checked_where_it_is_written(tmp_path):
    from mocap.core.errors import InputFileError

    for bad in ('"sometimes"', "1"):
        path = tmp_path / "p.toml"
        path.write_text(f'[[stages]]\nstage = "report"\nfigure_process = {bad}\n')
        with pytest.raises(InputFileError, match="figure_process") as err:
            load_pipeline(path)
        assert "stages[0].figure_process" in str(err.value) and "p.toml" in str(err.value)


def test_report_inputs_carry_the_trial_rate(tmp_path):
    """The residual figure's moving window is in seconds of the trial's own rate (it assumed
    100 Hz when the pipeline's quality had no rate_hz)."""
    from types import SimpleNamespace

    from mocap.pipeline.state import TrialState

    state = TrialState(cfg=SimpleNamespace(rate_hz=250.0, out=tmp_path))
    quality, preloaded = figures_ahead.report_inputs(state)
    assert quality["rate_hz"] == 250.0 and preloaded == {}
