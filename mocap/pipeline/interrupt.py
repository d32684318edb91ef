"""Interrupts (Ctrl-C, ``kill``) that leave nothing behind.

Python turns SIGINT into ``KeyboardInterrupt`` but lets SIGTERM end the process at once,
so no ``finally`` runs and a staging folder stays in ``out/`` forever. Inside
:func:`signals_raise`, SIGTERM raises :class:`Interrupted` (a ``KeyboardInterrupt``) too,
so the same clean-up paths run for both; :func:`signals_deferred` holds both signals
back while files are being moved into ``out/``, so an interrupt never publishes half a
trial.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading

#: Exit status of a command stopped by an interrupt (128 + SIGINT, the shell's convention).
EXIT_INTERRUPTED = 130

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """A termination signal, raised as an exception so that clean-up code runs."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


def _raise(signum, frame):
    raise Interrupted(signum)


def signal_name(exc: BaseException) -> str:
    """``SIGTERM`` for an :class:`Interrupted`, else ``SIGINT`` (Ctrl-C)."""
    return signal.Signals(exc.signum).name if isinstance(exc, Interrupted) else "SIGINT"


@contextlib.contextmanager
def signals_raise():
    """Within the block, SIGINT and SIGTERM raise :class:`Interrupted`; handlers restored after.

    Signal handlers belong to the main thread: elsewhere the block changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, _raise) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def signals_deferred():
    """Hold SIGINT and SIGTERM back during the block; a signal that came in is delivered
    (and raises) as soon as the block ends."""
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
_cleaning_up = False


def _worker_signal(signum, frame):
    # A busy worker cleans up its trial through the exception; an idle one just leaves
    # (raising while it waits for work would print a traceback from the pool's loop). A
    # second signal (Ctrl-C reaches the whole group, then the parent's SIGTERM) must not
    # cut the first one's clean-up short, or the staging folder stays behind.
    global _cleaning_up
    if _cleaning_up:
        return
    if _busy:
        _cleaning_up = True
        raise Interrupted(signum)
    os._exit(EXIT_INTERRUPTED)


def init_worker() -> None:
    """``ProcessPoolExecutor`` initializer: signals interrupt the trial being run."""
    for s in _SIGNALS:
        signal.signal(s, _worker_signal)


def call_interruptibly(func, *args, **kwargs):
    """Run ``func`` in a worker so that a signal raises :class:`Interrupted` inside it."""
    global _busy
    _busy = True
    try:
        return func(*args, **kwargs)
    finally:
        _busy = False


def stop_workers(pool) -> None:
    """Cancel a process pool's queued work and interrupt its running workers (each cleans
    up its own staging folder), then wait for them."""
    procs = list((getattr(pool, "_processes", None) or {}).values())   # no public API for the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        with contextlib.suppress(ProcessLookupError, OSError, ValueError):
            os.kill(proc.pid, signal.SIGTERM)
    with contextlib.suppress(Exception):
        pool.shutdown(wait=True)
    for proc in procs:              # gone and reaped before the caller sweeps their folders
        with contextlib.suppress(Exception):
            proc.join(timeout=30)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5)
