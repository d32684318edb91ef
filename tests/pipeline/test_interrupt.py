"""An interrupt of ``mocap run --jobs 2`` (issue 24): it stops at once, says so in one line,
exits 128 + the signal's number and keeps every trial's previous outputs.

Each test runs the command as a user does, in a fresh interpreter, with its stdout on a
pseudo-terminal (so rich draws its live progress bar, as in the report of the issue) and
in a session of its own (so that Ctrl-C can be sent to its whole process group, as a
terminal does). The signal is sent once the work is under way: when the first trial's
staging folder has a file in it (no trial published yet), or when the first trial has
published its outputs (the progress bar has counted it, other trials still to run).

These tests check behaviour: the exit status, the single line, nothing left behind (files
and processes). Their time bound (:data:`STOP_BOUND_S`) is generous, for a loaded machine;
the stop takes well under the 2 s target here (0.1-0.6 s), and ``bench/interrupt.py``
measures it. Before issue 24 (bench/interrupt.py on that revision) a Ctrl-C took 15-22 s and
one ``kill`` 8-20 s, the batch running on meanwhile, and ``kill`` exited 130.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from helpers import make_calibrated_session, mocap_argv

posix_only = pytest.mark.skipif(os.name != "posix", reason="signals, process groups and pseudo-terminals of POSIX")

REPO = Path(__file__).resolve().parents[2]
PIPELINE = REPO / "pipelines" / "joint-inputs.toml"
N_TRIALS = 4
JOBS = 2

#: Longest accepted time (s) from the signal to the command's exit. The target is 2 s; the
#: margin is for a loaded machine (the stop measured here: under 1 s).
STOP_BOUND_S = 6.0

#: Longest wait (s) for the run to reach the point where the signal is sent.
START_TIMEOUT_S = 300.0


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH")) if p)
    env["COLUMNS"] = "100"
    return env


@pytest.fixture(scope="module")
def session_with_outputs(tmp_path_factory):
    """A synthetic session of N_TRIALS trials, run once to the end: the previous outputs."""
    root = tmp_path_factory.mktemp("interrupt") / "session"
    make_calibrated_session(root, seed=11, duration_s=6.0, n_trials=N_TRIALS)
    trials = sorted(root.glob("trial_*"))
    assert len(trials) == N_TRIALS
    done = subprocess.run(mocap_argv("run", PIPELINE, *trials, "--jobs", JOBS, "--quiet"), cwd=REPO, env=_env(),
                          stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    return root


def _snapshot(out: Path) -> dict:
    """Every file under ``out`` (staging folders included): relative path -> bytes."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _identity(path: Path):
    """(inode, mtime) of a file: changes when a run replaces it (published by a rename)."""
    st = path.stat()
    return st.st_ino, st.st_mtime_ns


def _group_members(pgid: int) -> list:
    """Live (not zombie) processes of process group ``pgid``, as (pid, command line)."""
    proc = Path("/proc")
    if not proc.is_dir():       # no /proc: only whether the group still exists
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return []
        return [(pgid, "?")]
    members = []
    for d in proc.iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()       # state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            members.append((int(d.name), cmd))
    return members


def _interrupt(trials, signum, *, to_group, after, times=1):
    """Run ``mocap run --jobs 2 --force`` over ``trials``, send ``signum`` (``times`` times,
    0.03 s apart: over the whole of the stop) once the run is ``after`` "staging" (a staging folder has a file) or
    "published" (a trial's quality.json was replaced), and wait for its end.

    Returns (seconds from the first signal to the exit, exit status, stderr, terminal output,
    live processes of its group just after the exit).
    """
    import pty

    quality = {t: _identity(t / "out" / "quality.json") for t in trials}

    def reached():
        if after == "staging":
            return any(p.is_file() for t in trials for p in (t / "out").glob(".staging-*/*"))
        return any(_identity(t / "out" / "quality.json") != quality[t] for t in trials)

    master, slave = pty.openpty()
    proc = subprocess.Popen(mocap_argv("run", PIPELINE, *trials, "--force", "--jobs", JOBS), cwd=REPO, env=_env(),
                            stdin=subprocess.DEVNULL, stdout=slave, stderr=subprocess.PIPE,
                            start_new_session=True)
    os.close(slave)
    shown, err = bytearray(), bytearray()

    def drain_terminal():
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:           # EIO: every writer of the terminal has closed it
                return
            if not chunk:
                return
            shown.extend(chunk)

    readers = [threading.Thread(target=drain_terminal, daemon=True),
               threading.Thread(target=lambda: err.extend(proc.stderr.read()), daemon=True)]
    for r in readers:
        r.start()
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not reached():
            if proc.poll() is not None:
                pytest.fail(f"the run ended (exit {proc.returncode}) before it could be interrupted: "
                            f"{err.decode(errors='replace')}")
            if time.monotonic() > deadline:
                pytest.fail(f"the run did not reach {after!r} in {START_TIMEOUT_S:g} s")
            time.sleep(0.02)
        if after == "published":
            time.sleep(0.1)           # the parent has had the result: the progress bar counts it
        sent = time.monotonic()
        for i in range(times):
            if i:
                time.sleep(0.03)
            try:
                os.killpg(proc.pid, signum) if to_group else os.kill(proc.pid, signum)
            except ProcessLookupError:    # already gone (after the first signal)
                pass
        while proc.poll() is None and time.monotonic() - sent < 120:
            time.sleep(0.005)
        seconds = time.monotonic() - sent
        left = _group_members(proc.pid)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        for r in readers:
            r.join(timeout=10)
        os.close(master)
        proc.stderr.close()
    assert proc.returncode is not None
    return seconds, proc.returncode, err.decode(errors="replace"), shown.decode(errors="replace"), left


@pytest.mark.slow
@posix_only
@pytest.mark.parametrize("signum, to_group, after, times", [
    (signal.SIGINT, True, "staging", 1),       # Ctrl-C in a terminal: the whole process group
    (signal.SIGTERM, False, "staging", 1),     # kill PID: the main process only
    (signal.SIGINT, True, "published", 8),     # Ctrl-C again and again, with a trial published and others to run
    (signal.SIGTERM, False, "published", 1),
], ids=["sigint", "sigterm", "sigint-repeated-mid-batch", "sigterm-mid-batch"])
def test_interrupt_of_jobs_2_stops_at_once_and_keeps_previous_outputs(session_with_outputs, tmp_path,
                                                                       signum, to_group, after, times):
    root = tmp_path / "session"
    shutil.copytree(session_with_outputs, root)            # with the first run's outputs
    trials = sorted(root.glob("trial_*"))
    before = {t: _snapshot(t / "out") for t in trials}
    quality = {t: _identity(t / "out" / "quality.json") for t in trials}

    seconds, status, err, shown, left = _interrupt(trials, signum, to_group=to_group, after=after, times=times)
    name = signal.Signals(signum).name
    print(f"{name} x{times} after {after!r}: stopped in {seconds:.2f} s, exit {status}")

    assert status == 128 + signum, (status, err)             # 130 for SIGINT, 143 for SIGTERM
    assert seconds < STOP_BOUND_S, f"stopped {seconds:.2f} s after the signal"
    for text in (err, shown):       # rich's live display sends what goes to sys.stderr to the terminal
        assert "Traceback" not in text and "Exception ignored" not in text, text
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"interrupted ({name}): "), err
    assert left == [], f"processes of the run still alive after its exit: {left}"

    # Which trials this run published: their quality.json was replaced (a new file).
    finished = [t for t in trials if _identity(t / "out" / "quality.json") != quality[t]]
    m = re.search(r"(\d+) of (\d+) trials finished", lines[0])
    assert m and int(m.group(2)) == N_TRIALS, lines[0]
    assert int(m.group(1)) == len(finished), (lines[0], finished)
    assert len(finished) < N_TRIALS, "the signal came after the batch: nothing was interrupted"
    assert "previous outputs in out/ were kept" in lines[0]
    if after == "published":
        assert finished, "the first publication was seen, yet no trial is counted as finished"
    for t in trials:
        after_files = _snapshot(t / "out")
        assert not any(".staging-" in k for k in after_files), sorted(after_files)
        if t in finished:     # all of its new outputs; the same run gives byte-identical CSV files
            assert set(after_files) == set(before[t])
            assert {k: v for k, v in after_files.items() if k.endswith(".csv")} == \
                   {k: v for k, v in before[t].items() if k.endswith(".csv")}
        else:                 # untouched: every file byte for byte
            assert after_files == before[t], t.name


# ------------------------------------------------------------------ the mechanism, in this process

@posix_only
def test_exit_status_is_128_plus_the_signal():
    from mocap.pipeline.interrupt import Interrupted, exit_status

    assert exit_status(Interrupted(signal.SIGINT)) == 130
    assert exit_status(Interrupted(signal.SIGTERM)) == 143
    assert exit_status(KeyboardInterrupt()) == 130          # Python's own Ctrl-C


@posix_only
def test_a_second_signal_during_the_clean_up_does_not_cut_it_short():
    from mocap.pipeline.interrupt import Interrupted, signals_raise

    cleaned = False
    with pytest.raises(Interrupted) as caught:
        with signals_raise():
            try:
                signal.raise_signal(signal.SIGTERM)
            finally:                                      # the clean-up, hit by a second Ctrl-C
                signal.raise_signal(signal.SIGINT)
                cleaned = True
    assert cleaned and caught.value.signum == signal.SIGTERM     # the first signal is the one reported
    with pytest.raises(Interrupted):                       # a new block: the next signal raises again
        with signals_raise():
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@posix_only
def test_a_held_signal_that_is_ignored_does_not_hide_the_next():
    """A pool worker ignores SIGINT; the group's Ctrl-C and then the parent's SIGTERM both
    arrive while it publishes (signals_deferred): the SIGTERM must still be delivered."""
    from mocap.pipeline.interrupt import signals_deferred

    got = []
    old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
    old_term = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        with signals_deferred():
            signal.raise_signal(signal.SIGINT)
            signal.raise_signal(signal.SIGTERM)
            assert got == []                                # held during the block
        assert got == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGINT, old_int)
        signal.signal(signal.SIGTERM, old_term)


@posix_only
def test_a_command_left_by_an_interrupt_ignores_further_signals():
    """``signals_raise(final=True)`` (the CLI's): after the interrupt, while the command
    prints its line and exits, a second Ctrl-C or a ``kill`` changes nothing; left without
    an interrupt, the block restores the handlers."""
    from mocap.pipeline.interrupt import Interrupted, signals_raise

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with signals_raise(final=True):
            pass
        assert {s: signal.getsignal(s) for s in saved} == saved
        with pytest.raises(Interrupted):
            with signals_raise(final=True):
                signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)              # neither raises nor ends this process
        signal.raise_signal(signal.SIGTERM)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)


class _SignalInDel:
    """An object whose ``__del__`` receives a signal: the handler's exception is lost there
    (what a weakref callback of concurrent.futures did in the issue: "Exception ignored in")."""

    def __init__(self, signum):
        self.signum = signum

    def __del__(self):
        signal.raise_signal(self.signum)


@posix_only
def test_a_signal_lost_in_a_del_method_is_silent_and_raised_again(capfd):
    from mocap.pipeline.interrupt import Interrupted, check, signals_raise

    with signals_raise():
        obj = _SignalInDel(signal.SIGTERM)
        del obj                                            # the Interrupted raised in __del__ is lost
        with pytest.raises(Interrupted) as caught:
            check()                                        # ... and raised again here
        assert caught.value.signum == signal.SIGTERM
    check()                                                # outside the block: nothing pending
    assert "Exception ignored" not in capfd.readouterr().err

    with signals_raise():                                  # once lost, the next signal raises at once
        obj = _SignalInDel(signal.SIGINT)
        del obj
        with pytest.raises(Interrupted) as caught:
            signal.raise_signal(signal.SIGTERM)
        assert caught.value.signum == signal.SIGTERM


def _stuck(started: Path, seconds: float):
    """A trial stuck in a long computation that no signal reaches (as in a C routine)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    started.touch()
    time.sleep(seconds)
    return "finished"


def _sleeping(started: Path, seconds: float):
    started.touch()
    time.sleep(seconds)          # interruptible: SIGTERM raises in it
    return "finished"


@posix_only
def test_stop_workers_interrupts_the_busy_and_kills_the_stuck_after_the_grace(tmp_path):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from mocap.pipeline.interrupt import call_interruptibly, init_worker, stop_workers

    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("fork"),
                               initializer=init_worker)
    marks = [tmp_path / "stuck", tmp_path / "sleeping", tmp_path / "queued"]
    futures = [pool.submit(call_interruptibly, _stuck, marks[0], 60.0),
               pool.submit(call_interruptibly, _sleeping, marks[1], 60.0),
               pool.submit(call_interruptibly, _sleeping, marks[2], 60.0)]
    deadline = time.monotonic() + 120
    while not (marks[0].exists() and marks[1].exists()):
        assert time.monotonic() < deadline, "the workers did not start"
        time.sleep(0.01)
    procs = list(pool._processes.values())
    t0 = time.monotonic()
    stop_workers(pool, grace_s=0.5)
    seconds = time.monotonic() - t0
    assert not any(p.is_alive() for p in procs)
    assert 0.45 < seconds < 30, seconds           # waited out the grace for the stuck one, then killed it
    assert futures[1].result(timeout=0) is None   # interrupted: no result, no traceback
    assert not marks[2].exists()                  # the queued call never ran
    assert futures[0].done() and futures[0].exception(timeout=0) is not None    # killed: the pool is broken
