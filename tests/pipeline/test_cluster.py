"""``mocap run --scheduler`` on a real Dask cluster: a scheduler and two workers started as
separate processes on the loopback interface, against ``--jobs`` runs of the same trials."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import invoke, mocap_argv, pipeline_toml

#: joint-inputs without its two slowest stages (dynamics, report): the same file handling
#: (staging, publication, fingerprints), a fraction of the time.
PIPELINE = pipeline_toml("cluster-test", "triangulate", ("fill", {"max_gap_s": 0.2}), ("lowpass", {"cutoff_hz": 5.0}),
                         "derivatives", "write_kinematics", "shaft_check", "rcm",
                         ("export", {"formats": ["csv", "mat", "mot"]}), "export_markers", "metrics")

#: What legitimately differs between two runs of one trial, and nothing else: quality.json's
#: per-stage wall and CPU times ``parameters[].seconds`` and ``cpu_seconds``, and the creation time that scipy's savemat
#: writes into the 116-byte text header of a MAT file (joints.mat).
TIMING_KEYS = ("quality.json: parameters[].seconds and .cpu_seconds", "*.mat: header bytes 0-115 (Created on: date)")
MAT_HEADER_BYTES = 116

#: Bound on every wait for a process of the cluster or a batch, s (a loaded 2-core machine).
WAIT_S = 300


def _mocap(*args, env=None, timeout=WAIT_S):
    """``mocap ARGS`` in a fresh process (as a user runs it), bounded by ``timeout``."""
    return subprocess.run(mocap_argv(*args), capture_output=True, text=True, timeout=timeout, env=env)


def _published(trial: Path) -> dict:
    """{path in out/: bytes} of the published outputs (staging folders are not published)."""
    out = trial / "out"
    files = (p for p in out.rglob("*") if p.is_file())
    return {str(p.relative_to(out)): p.read_bytes() for p in files
            if not any(part.startswith(".staging") for part in p.relative_to(out).parts)}


def _comparable(name: str, data: bytes):
    """A file's content with the TIMING_KEYS taken out."""
    if name == "quality.json":
        body = json.loads(data)
        for step in body["parameters"]:
            step.pop("seconds")
            step.pop("cpu_seconds")
        return body
    if name.endswith(".mat"):
        assert data[:19] == b"MATLAB 5.0 MAT-file"
        return data[MAT_HEADER_BYTES:]
    return data


def _assert_same_outputs(got: dict, expected: dict, trial: str):
    assert sorted(got) == sorted(expected), f"{trial}: a different set of outputs"
    for name in expected:
        assert _comparable(name, got[name]) == _comparable(name, expected[name]), f"{trial}: {name} differs"


def _table(path: Path) -> dict:
    with open(path, newline="") as f:
        return {Path(row["trial"]).name: row for row in csv.DictReader(f)}


def _wait_for(predicate, what: str, timeout: float = WAIT_S):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"gave up waiting for {what} after {timeout} s")
        time.sleep(0.1)


def _stop(proc: subprocess.Popen):
    """Stop a process this test started, and its children (its own process group)."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=20)


def _parent_pid(pid: int) -> int:
    stat = Path(f"/proc/{pid}/stat").read_text()
    return int(stat.rsplit(")", 1)[1].split()[1])


def _descends_from(pid: int, roots: set) -> bool:
    """Whether ``pid`` is one of ``roots`` or a descendant of one (walks /proc)."""
    try:
        while pid > 1:
            if pid in roots:
                return True
            pid = _parent_pid(pid)
    except (OSError, ValueError, IndexError):
        return False
    return False


@pytest.fixture(scope="module")
def dask_scheduler(tmp_path_factory):
    """A Dask scheduler and two one-thread workers (each its own process, with a nanny) on
    127.0.0.1: yields (scheduler address, worker processes).

    The scheduler gives up on a task after its workers died twice (allowed-failures = 1),
    and hands a worker one task at a time (worker-saturation = 1.0), so that killing the
    process that runs one trial concerns only that trial.
    """
    pytest.importorskip("distributed")
    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1",
           "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION": "1.0"}
    procs = []

    def start(module, *args, log):
        procs.append(subprocess.Popen([sys.executable, "-m", module, *args], env=env, start_new_session=True,
                                      stdout=open(folder / log, "w"), stderr=subprocess.STDOUT))
        return procs[-1]

    try:
        start("distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
              "--scheduler-file", str(scheduler_file), log="scheduler.log")
        _wait_for(lambda: scheduler_file.is_file() and scheduler_file.stat().st_size > 0, "the scheduler file")
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [start("distributed.cli.dask_worker", "--scheduler-file", str(scheduler_file), "--nworkers", "1",
                         "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60",
                         log=f"worker{i}.log") for i in (1, 2)]
        from distributed import Client

        with Client(address, timeout=60, set_as_default=False) as client:
            client.wait_for_workers(2, timeout=WAIT_S)
        yield address, workers
    finally:
        for proc in reversed(procs):
            _stop(proc)


def _synth_calibrated(root, *, duration, trials, seed):
    """``mocap synth ROOT --duration --trials --seed``, then ``mocap calibrate ROOT/calib``."""
    synth = ["synth", root, "--duration", duration, "--trials", trials, "--seed", seed]
    for args in (synth, ["calibrate", root / "calib"]):
        r = invoke(args)
        assert r.exit_code == 0, r.stdout + r.stderr


@pytest.fixture(scope="module")
def cluster_session(tmp_path_factory):
    """Three 6 s synthetic trials and a broken one (a non-number in points2d.csv), calibrated,
    and the test pipeline file."""
    root = tmp_path_factory.mktemp("cluster") / "session"
    _synth_calibrated(root, duration=6, trials=3, seed=11)
    bad = root / "trial_bad"
    shutil.copytree(root / "trial_01", bad)
    (bad / "points2d.csv").write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,abc,3\n")
    (root / "pipeline.toml").write_text(PIPELINE)
    return root


def _trials(root):
    return [root / n for n in ("trial_01", "trial_02", "trial_03", "trial_bad")]


@pytest.mark.slow
def test_scheduler_batch_matches_jobs_1(dask_scheduler, cluster_session, tmp_path):
    address, _ = dask_scheduler
    pipeline, trials = cluster_session / "pipeline.toml", _trials(cluster_session)
    for t in trials:
        shutil.rmtree(t / "out", ignore_errors=True)
    local = _mocap("run", pipeline, *trials, "--jobs", "1")
    assert local.returncode == 1, local.stderr
    expected = {t.name: _published(t) for t in trials[:3]}
    assert all(len(files) >= 10 for files in expected.values())
    for t in trials:
        shutil.rmtree(t / "out", ignore_errors=True)

    r = _mocap("run", pipeline, *trials, "--scheduler", address, "--table", tmp_path / "batch.csv")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "trial_bad" in r.stderr and "'abc' is not a number" in r.stderr
    for t in trials[:3]:
        _assert_same_outputs(_published(t), expected[t.name], t.name)
    assert not (trials[3] / "out").exists()
    table = _table(tmp_path / "batch.csv")
    assert {n: row["status"] for n, row in table.items()} == {"trial_01": "ok", "trial_02": "ok", "trial_03": "ok",
                                                              "trial_bad": "failed"}
    assert float(table["trial_02"]["rcm_miss_mm"]) > 0 and table["trial_02"]["path_length_m"]  # figures, metrics

    # The same batch again: the workers find every good trial up to date (fingerprints), and
    # the progress callback hears of each trial once.
    from mocap.pipeline.runner import load_pipeline, run_pipeline

    heard = []
    results = run_pipeline(load_pipeline(pipeline), trials, cluster=address, on_result=heard.append)
    assert [r.status for r in results] == ["up-to-date"] * 3 + ["failed"]
    assert sorted(Path(r.trial).name for r in heard) == sorted(t.name for t in trials)
    assert [r.trial for r in results] == [str(t) for t in trials]


class _Killer(threading.Thread):
    """SIGKILLs the worker process running a trial, ``plan[trial]`` times, as soon as the
    trial's staging folder ``out/.staging-<host>-<pid>`` shows that process ``pid`` is working on it;
    only processes descended from ``workers`` (processes this test started) are killed."""

    def __init__(self, plan: dict, workers):
        super().__init__(daemon=True)
        self.plan, self.roots = dict(plan), {w.pid for w in workers}
        self.seen, self.killed, self.published_after_kill = set(), [], []
        self.done = threading.Event()

    def run(self):
        deadline = time.monotonic() + WAIT_S
        while not self.done.is_set() and any(self.plan.values()) and time.monotonic() < deadline:
            for trial in [t for t, left in self.plan.items() if left]:
                for staging in (trial / "out").glob(".staging-*"):
                    pid = int(staging.name.rsplit("-", 1)[1])
                    if (trial, pid) in self.seen or not _descends_from(pid, self.roots):
                        continue
                    self.seen.add((trial, pid))
                    os.kill(pid, signal.SIGKILL)
                    self.killed.append((trial.name, pid))
                    self.published_after_kill.append((trial, _published(trial)))
                    self.plan[trial] -= 1
            time.sleep(0.02)


@pytest.mark.slow
def test_killed_worker_keeps_previous_outputs_and_the_trial_is_retried_or_reported(dask_scheduler, cluster_session,
                                                                                   tmp_path):
    address, workers = dask_scheduler
    slow = tmp_path / "slow"   # 45 s trials: seconds of work after the staging folder appears
    _synth_calibrated(slow, duration=45, trials=2, seed=12)
    retried, lost = slow / "trial_01", slow / "trial_02"
    quick = _trials(cluster_session)[:2]
    trials = [retried, lost, *quick]
    pipeline = cluster_session / "pipeline.toml"
    first = _mocap("run", pipeline, *trials, "--jobs", "2", "--force")
    assert first.returncode == 0, first.stderr
    previous = {t: _published(t) for t in trials}

    killer = _Killer({retried: 1, lost: 2}, workers)
    killer.start()
    try:
        r = _mocap("run", pipeline, *trials, "--scheduler", address, "--force", "--table", tmp_path / "batch.csv")
    finally:
        killer.done.set()
        killer.join(timeout=10)
    assert sorted(name for name, _ in killer.killed) == ["trial_01", "trial_02", "trial_02"], killer.killed
    for trial, files in killer.published_after_kill:      # at the moment of each kill
        assert files == previous[trial], f"{trial.name}: out/ changed when its worker was killed"

    assert r.returncode == 1, r.stdout + r.stderr
    table = {row["trial"]: row for row in csv.DictReader(open(tmp_path / "batch.csv", newline=""))}
    assert table[str(retried)]["status"] == "ok"                  # given to another worker
    assert table[str(lost)]["status"] == "failed" and "died" in table[str(lost)]["reason"]
    assert all(table[str(t)]["status"] == "ok" for t in quick)
    assert str(lost) in r.stderr
    assert _published(lost) == previous[lost]                     # untouched, byte for byte
    for t in (retried, *quick):                                   # a complete new set each
        _assert_same_outputs(_published(t), previous[t], t.name)


@pytest.mark.slow
def test_local_cluster(cluster_session, tmp_path):
    pytest.importorskip("distributed")
    pipeline, trials = cluster_session / "pipeline.toml", _trials(cluster_session)[:2]
    r = _mocap("run", pipeline, *trials, "--cluster", "local:2", "--force", "--table", tmp_path / "batch.csv")
    assert r.returncode == 0, r.stdout + r.stderr
    assert [row["status"] for row in _table(tmp_path / "batch.csv").values()] == ["ok", "ok"]


@pytest.mark.slow
def test_cluster_option_errors(cluster_session):
    pytest.importorskip("distributed")
    pipeline, trial = cluster_session / "pipeline.toml", cluster_session / "trial_01"
    env = {**os.environ, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"}
    cases = [(["--scheduler", "tcp://127.0.0.1:9", "--quiet"], "--scheduler tcp://127.0.0.1:9: no Dask scheduler"),
             (["--cluster", "local:zero"], "--cluster: expected local:N"),
             (["--cluster", "tcp://127.0.0.1:9"], "--cluster: expected local:N"),
             (["--scheduler", "tcp://127.0.0.1:9", "--cluster", "local:2"], "give one of them"),
             (["--scheduler", "tcp://127.0.0.1:9", "--jobs", "2"], "drop --jobs")]
    for args, message in cases:
        r = _mocap("run", pipeline, trial, *args, env=env, timeout=120)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], (args, r.stderr)


@pytest.mark.slow
def test_local_runs_do_not_import_dask(cluster_session):
    pipeline, trials = cluster_session / "pipeline.toml", _trials(cluster_session)[:2]
    code = ("import sys\nfrom typer.testing import CliRunner\nfrom mocap.cli import app\n"
            f"r = CliRunner().invoke(app, ['run', {str(pipeline)!r}, {str(trials[0])!r}, {str(trials[1])!r}, "
            "'--jobs', '2', '--force'])\n"
            "assert r.exit_code == 0, r.output\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=WAIT_S)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
