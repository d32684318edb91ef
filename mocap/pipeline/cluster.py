"""Run a batch of trials on a Dask distributed cluster (``mocap run --scheduler`` / ``--cluster``).

Dask does the scheduling; this module submits one task per trial and turns each finished
future into a :class:`~mocap.pipeline.result.TrialResult`. A task runs
:func:`~mocap.pipeline.runner.run_trial` on a worker, so the guarantees of a local run hold
unchanged: the fingerprint skip, staging in ``out/.staging-<host>-<pid>`` and publication by
renames, and a bad trial reported without stopping the others. The workers read and write
the trial folders themselves: they need the folders at the same absolute paths as the
machine that submits (a shared filesystem) and the same version of mocap.

A worker that dies mid-trial (out of memory, killed, its machine lost) never publishes its
staging folder, so ``out/`` keeps the previous outputs; the scheduler gives the task to
another worker, up to its ``distributed.scheduler.allowed-failures`` setting (3 by default),
and after that the trial is reported as failed.

Dask is an optional dependency (``pip install mocap[cluster]``), imported only here and
only when a cluster is asked for.

The runner imports this module (lazily, for ``run_pipeline(..., cluster=...)``) and hands it
``run_trial``, the function of one trial: this module does not import the runner back.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

from mocap.core.errors import MocapValueError
from mocap.pipeline.result import TrialResult

#: ``--cluster local:N``: a LocalCluster of N worker processes on this machine.
LOCAL_PREFIX = "local:"

#: The LocalCluster's dashboard (a free port is taken instead when this one is in use).
LOCAL_DASHBOARD = "127.0.0.1:8787"

# run_trial records warnings with warnings.catch_warnings and the report draws with pyplot:
# both are process-wide state, so a worker process runs one trial at a time even when it
# was started with several threads.
_ONE_TRIAL_AT_A_TIME = threading.Lock()


def check_target(target: str, option: str = "--scheduler") -> str:
    """Check a ``--scheduler`` / ``--cluster`` value before any work is done.

    Parameters
    ----------
    target : str
        A scheduler address (``tcp://host:8786``), a scheduler file (JSON written by
        ``dask scheduler --scheduler-file``), or ``local:N``.
    option : str
        The command-line option the value came from, for the error message.

    Raises
    ------
    MocapValueError
        Dask is not installed, or ``local:N`` is malformed.
    """
    _distributed()
    if option == "--cluster" and not target.startswith(LOCAL_PREFIX):
        raise MocapValueError(f"--cluster: expected local:N (N worker processes on this machine), got {target!r}; "
                              "for a running cluster use --scheduler ADDRESS")
    local_workers(target)
    return target


def local_workers(target: str) -> int | None:
    """N of a ``local:N`` target, None for a scheduler address or file."""
    if not target.startswith(LOCAL_PREFIX):
        return None
    n = target[len(LOCAL_PREFIX):]
    if not n.isdigit() or int(n) < 1:
        raise MocapValueError(f"--cluster: expected local:N with N >= 1 worker processes, got {target!r}")
    return int(n)


def _distributed():
    try:
        import distributed
    except ImportError:
        raise MocapValueError("running on a Dask cluster needs Dask distributed: pip install 'mocap[cluster]'") from None
    return distributed


def run_trial_task(run_trial, pipeline, trial_dir: str, *, force: bool = False) -> TrialResult:
    """The Dask task of one trial: ``run_trial`` (:func:`mocap.pipeline.runner.run_trial`, sent
    by reference: the worker imports it) on a worker, one trial per process at a time."""
    if not Path(trial_dir).is_dir():
        import socket

        return TrialResult(trial_dir, "failed", f"trial folder not found on Dask worker {socket.gethostname()}: the "
                           "workers need the trial folders at the same path (a shared filesystem)", bad_input=True)
    with _ONE_TRIAL_AT_A_TIME:
        return run_trial(pipeline, trial_dir, force=force)


@contextmanager
def dask_client(target: str, on_note=None):
    """A ``distributed.Client`` of ``target`` (address, scheduler file or ``local:N``), closed on exit."""
    distributed = _distributed()
    n_local = local_workers(target)
    cluster = None
    try:
        if n_local is not None:
            cluster = distributed.LocalCluster(n_workers=n_local, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=LOCAL_DASHBOARD)
            client = distributed.Client(cluster, set_as_default=False)
        else:
            where = {"scheduler_file": target} if Path(target).is_file() else {"address": target}
            try:
                # How long to wait for an answer: Dask's distributed.comm.timeouts.connect (30 s).
                client = distributed.Client(**where, set_as_default=False)
            except (OSError, ValueError, TypeError) as exc:
                raise MocapValueError(f"--scheduler {target}: no Dask scheduler answered "
                                      f"({type(exc).__name__}: {exc})") from None
        try:
            _describe(client, n_local, on_note)
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def _describe(client, n_local, on_note) -> None:
    """One-line notes: the local dashboard, and worker settings that cost throughput."""
    if on_note is None:
        return
    if n_local is not None:
        import importlib.util

        if importlib.util.find_spec("bokeh") is None:
            on_note("Dask's dashboard needs bokeh (pip install bokeh); running without it")
        else:
            on_note(f"Dask dashboard: {client.dashboard_link}")
    workers = client.scheduler_info().get("workers", {})
    if not workers:
        on_note("the Dask scheduler has no workers yet: the trials wait for workers to join")
    threaded = sorted({w.get("nthreads", 1) for w in workers.values()} - {1})
    if threaded:
        on_note(f"Dask workers with {threaded[-1]} threads run one trial at a time each: start them with "
                "--nthreads 1 and as many --nworkers as cores")


def run_on_dask(pipeline, trial_dirs, target: str, *, run, force: bool = False, on_note=None):
    """(trial, TrialResult) pairs as each trial finishes on the Dask cluster ``target``.

    Parameters
    ----------
    pipeline : Pipeline
        A loaded pipeline (sent to the workers with each task).
    trial_dirs : list of Path
        Trial folders; they are sent as absolute paths, which the workers must see.
    target : str
        Scheduler address, scheduler file, or ``local:N``.
    run : callable
        The function of one trial, ``run(pipeline, trial_dir, force=force) -> TrialResult``
        (:func:`mocap.pipeline.runner.run_trial`); a module-level function, so that Dask sends
        it by name.
    on_note : callable, optional
        Called with one-line notes about the cluster (dashboard address, worker settings).

    Yields
    ------
    (Path, TrialResult)
        The trial as given and its result (named as given); a trial whose task was lost
        (its workers died ``allowed-failures`` times) is a failed result, never missing.
    """
    distributed = _distributed()
    with dask_client(target, on_note) as client:
        futures = {client.submit(run_trial_task, run, pipeline, str(Path(t).resolve()), force=force, pure=False): t
                   for t in trial_dirs}
        try:
            for fut in distributed.as_completed(futures, loop=client.loop):
                t = futures[fut]
                yield t, _result_of(fut, t, distributed)
        finally:
            client.cancel(list(futures))


def _result_of(fut, trial, distributed) -> TrialResult:
    """The TrialResult of a finished future, or a failed one saying what happened to the task."""
    try:
        return replace(fut.result(), trial=str(trial))
    except distributed.KilledWorker:
        return TrialResult(str(trial), "failed", "the Dask workers running this trial died (out of memory, killed or "
                           "lost); its previous outputs are kept")
    except Exception as exc:  # cancelled, lost scheduler, a worker that cannot import mocap
        return TrialResult(str(trial), "failed", f"Dask task failed: {type(exc).__name__}: {exc}")
