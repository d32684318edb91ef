"""Interrupts (Ctrl-C, ``kill``) that stop at once and leave nothing behind.

Python turns SIGINT into ``KeyboardInterrupt`` but lets SIGTERM end the process at once,
so no ``finally`` runs and a staging folder stays in ``out/`` forever. Inside
:func:`signals_raise`, SIGTERM raises :class:`Interrupted` (a ``KeyboardInterrupt``) too,
so the same clean-up paths run for both; :func:`signals_deferred` holds both signals
back while files are being moved into ``out/``, so an interrupt never publishes half a
trial.

An exception raised by a signal handler is lost when the signal lands in a weakref
callback or a ``__del__`` method: Python prints ``Exception ignored in ...`` and carries
on as if nothing had happened. So the handlers also record the signal: the hook of
unraisable exceptions drops a lost :class:`Interrupted` silently, and :func:`check`
raises it again (the runner calls it between stages and while it waits for its workers).
One signal raises one exception: a second one that comes while the first one's exception
is on its way up (a second Ctrl-C during the clean-up) is dropped, so that the clean-up
finishes. A command stopped by a signal exits with 128 + its number (:func:`exit_status`).

Worker processes of a pool (:func:`init_worker`) ignore SIGINT: Ctrl-C signals the whole
process group, and the parent alone decides how a batch stops. It sends each worker
SIGTERM (:func:`stop_workers`): a busy worker interrupts its trial, which removes its
staging folder, and runs no other; an idle one waits for the pool's shutdown. A worker
still running after :data:`STOP_GRACE_S` is killed and its staging folder swept.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time

#: Exit status of a command stopped by Ctrl-C (128 + SIGINT, the shell's convention);
#: SIGTERM gives 143 (:func:`exit_status`).
EXIT_INTERRUPTED = 130

#: Longest wait (s) for the workers of a pool to end after they were sent SIGTERM; those
#: still running are then killed (the staging folders they leave are swept).
STOP_GRACE_S = 1.0

_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: The signal that came in (main thread's handler or a worker's), None before any.
_signalled = None


class Interrupted(KeyboardInterrupt):
    """A termination signal, raised as an exception so that clean-up code runs."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


#: True while the exception of a signal is on its way up (set by the handler of
#: :func:`signals_raise`, cleared when the exception was lost and at the block's end).
_in_flight = False


def _raise(signum, frame):
    # One exception per interrupt: a second Ctrl-C (or Ctrl-C then ``kill``) while the first
    # one's clean-up runs (stopping the workers, removing staging folders) must not cut it
    # short, or worker processes and staging folders would stay behind.
    global _signalled, _in_flight
    if _in_flight:
        return
    _signalled, _in_flight = signum, True
    raise Interrupted(signum)


def signal_name(exc: BaseException) -> str:
    """``SIGTERM`` for an :class:`Interrupted`, else ``SIGINT`` (Ctrl-C)."""
    return signal.Signals(exc.signum).name if isinstance(exc, Interrupted) else "SIGINT"


def exit_status(exc: BaseException) -> int:
    """The exit status of a command stopped by ``exc``: 128 + the signal's number, the
    shell's convention (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + int(exc.signum if isinstance(exc, Interrupted) else signal.SIGINT)


def check() -> None:
    """Raise :class:`Interrupted` if a signal came in (inside :func:`signals_raise`, or in a
    pool worker) whose exception was lost in a weakref callback or a ``__del__`` method,
    or caught by code that did not pass it on."""
    global _in_flight
    if _signalled is not None:
        _in_flight = True
        raise Interrupted(_signalled)


def _quiet_unraisable(previous):
    """A ``sys.unraisablehook`` that drops a lost :class:`Interrupted` (:func:`check` raises
    it again) and hands anything else to ``previous``."""
    def hook(unraisable):
        global _in_flight
        if isinstance(unraisable.exc_value, Interrupted):
            _in_flight = False          # lost: the next signal raises again
            return
        previous(unraisable)
    return hook


@contextlib.contextmanager
def signals_raise(final: bool = False):
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted`; handlers restored after.

    Signal handlers belong to the main thread: elsewhere the block changes nothing.

    Parameters
    ----------
    final : bool
        The block is the whole of a command, which ends when an interrupt leaves it: the
        signals are then ignored instead of restored, so that a second Ctrl-C cannot cut
        the command's one line and its exit short (Python's own handler would print a
        traceback, or end the process by SIGINT, status -2).
    """
    global _signalled, _in_flight
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _signalled, _in_flight = None, False
    old = {s: signal.signal(s, _raise) for s in _SIGNALS}
    old_hook = sys.unraisablehook
    sys.unraisablehook = _quiet_unraisable(old_hook)
    interrupted = False
    try:
        yield
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        for s, handler in old.items():
            signal.signal(s, signal.SIG_IGN if final and interrupted else handler)
        sys.unraisablehook = old_hook
        _signalled, _in_flight = None, False


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM back during the block; a signal that came in is delivered
    (and raises) as soon as the block ends.

    The signals are held by a recording handler rather than by the thread's signal mask:
    a signal the mask holds back from the main thread may reach another thread of the
    process, and Python would still run its handler in the main thread.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list = []
    old = {s: signal.signal(s, lambda signum, frame: held.append(signum)) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        # Delivered to the handler it would have met. A signal that handler ignores (SIGINT in
        # a pool worker, which the parent stops) must not hide one that came with it (the
        # parent's SIGTERM after the group's Ctrl-C).
        live = [s for s in held if old[s] != signal.SIG_IGN]
        if live:
            signal.raise_signal(live[0])


@contextlib.contextmanager
def blocked_in_children():
    """Block SIGINT and SIGTERM in this thread during the block, so that the processes it
    starts begin with them blocked (a signal mask survives ``fork`` and ``exec``): a Ctrl-C
    before a pool worker has set its handlers (:func:`init_worker`, which unblocks them)
    then cannot print a traceback from it."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


# ---------------------------------------------------------------- worker processes

_busy = False
_raised = False


def _worker_signal(signum, frame):
    # SIGTERM, from the parent's stop_workers (or a user's kill). A busy worker interrupts
    # its trial, once: a second signal must not cut the first one's clean-up short. An idle
    # one remembers it and runs no further trial (call_interruptibly); the pool's shutdown
    # ends it (exiting here would break the pool and make it kill the busy workers).
    global _signalled, _raised
    _signalled = signum
    if _busy and not _raised:
        _raised = True
        raise Interrupted(signum)


def init_worker() -> None:
    """``ProcessPoolExecutor`` initializer: SIGINT is ignored (the parent decides), SIGTERM
    interrupts the trial being run; the signals blocked by :func:`blocked_in_children` are
    unblocked."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _worker_signal)
    sys.unraisablehook = _quiet_unraisable(sys.unraisablehook)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def call_interruptibly(func, *args, **kwargs):
    """Run ``func`` in a pool worker so that SIGTERM raises :class:`Interrupted` inside it.

    Returns what ``func`` returns; None when the worker was interrupted before or during
    the call, unless ``func`` had published its outputs when the signal came (its result
    then rides on the exception as ``published``, and is returned).
    """
    global _busy
    if _signalled is not None:
        return None
    try:
        try:
            _busy = True
            return func(*args, **kwargs)
        finally:
            _busy = False
    except KeyboardInterrupt as exc:
        return getattr(exc, "published", None)


def stop_workers(pool, grace_s: float = STOP_GRACE_S) -> None:
    """Cancel a process pool's queued work, interrupt its running workers (each removes its
    own staging folder), kill those still running after ``grace_s`` seconds, and wait
    until the pool and its processes are gone."""
    from multiprocessing.connection import wait

    procs = list((getattr(pool, "_processes", None) or {}).values())   # no public API for the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(ProcessLookupError, OSError, ValueError):
            os.kill(proc.pid, signal.SIGTERM)
    # Wait on the processes' sentinels, not join(): the pool's own thread reaps them too.
    running = {proc.sentinel: proc for proc in procs}
    deadline = time.monotonic() + grace_s
    while running and time.monotonic() < deadline:
        with contextlib.suppress(OSError, ValueError):
            for ended in wait(list(running), timeout=max(0.0, deadline - time.monotonic())):
                running.pop(ended, None)
    for proc in running.values():                 # stuck in a long computation
        with contextlib.suppress(Exception):
            proc.kill()
    with contextlib.suppress(Exception):
        pool.shutdown(wait=True)
    for proc in procs:              # gone and reaped before the caller sweeps their folders
        with contextlib.suppress(Exception):
            proc.join(timeout=5)
