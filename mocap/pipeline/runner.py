"""Run the steps named in a ``pipelines/*.toml`` file over one trial or many.

A pipeline file is declarative::

    name = "kinematics"
    [[stages]]
    stage = "fill"            # a name from mocap.pipeline.registry.STEPS
    max_gap_s = 0.2           # keyword parameters of that step

Parameters come from the pipeline file; a trial's own ``trial.toml`` overrides the few
that describe the trial (``[gaps] max_gap_s``, ``[lowpass] cutoff_hz`` and ``order``).
Every trial records the parameters it used, its warnings and a fingerprint of its
inputs in ``out/quality.json``; a trial whose fingerprint is unchanged is skipped
unless ``force``. Trials run in worker processes (``jobs``) or on a Dask cluster
(``cluster``, :mod:`mocap.pipeline.cluster`), and a failing trial is reported without
stopping the others.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import shutil
import time
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path

from mocap.core.errors import InputFileError, MocapValueError, output_folder_error
from mocap.core.hints import did_you_mean
from mocap.io.toml import read_toml
from mocap.io.trial import MARKERS3D_FILES, POINTS2D_FILES

from .processes import pid_alive
from .result import TrialResult  # made here, and imported from here by callers

QUALITY_FORMAT = "mocap.quality/1"

#: trial.toml tables whose keys override the parameters of the step of the same name.
TRIAL_TABLES = ("sar", "dynamics", "metrics")

#: trial.toml keys that override a step parameter:
#: (step, parameter) -> (table, key, the checked TrialConfig attribute holding it).
TRIAL_OVERRIDES = {
    ("fill", "max_gap_s"): ("gaps", "max_gap_s", "max_gap_s"),
    ("lowpass", "cutoff_hz"): ("lowpass", "cutoff_hz", "cutoff_hz"),
    ("lowpass", "order"): ("lowpass", "order", "filter_order"),
}


def _keyword_parameters(step) -> list:
    """The keyword-only parameters of a step function: what a pipeline may set."""
    return [p.name for p in inspect.signature(step).parameters.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]


def check_parameter_value(stage: str, key, value, path, field) -> None:
    """A value not of the kind declared for a stage's parameter (:data:`mocap.core.params.STEP_PARAMETERS`)
    is an error naming the file and the field: the one check of pipeline files and of
    trial.toml's step tables alike (TOML ``true`` must not count as 1, nor ``"0.2"`` as a number)."""
    from mocap.core.params import STEP_PARAMETERS, check_value

    check_value(value, STEP_PARAMETERS[stage][key], path, field)


STAGING_PREFIX = ".staging-"


def _staging(trial_dir) -> Path:
    """This process's staging folder for a trial's outputs, ``out/.staging-<host>-<pid>``.

    The host is in the name because the machines of a cluster share trial folders: process
    ids of two machines may be equal, and only the machine named can tell whether its
    process is still alive.
    """
    import socket

    return Path(trial_dir) / "out" / f"{STAGING_PREFIX}{socket.gethostname()}-{os.getpid()}"


def _staging_owner(folder: Path):
    """(host, pid) of a staging folder's name; host None for the round-1 form ``.staging-<pid>``."""
    rest = folder.name[len(STAGING_PREFIX):]
    host, _, pid = rest.rpartition("-")
    return (host or None), (int(pid) if pid.isdigit() else None)


def sweep_stale_staging(trial_dirs) -> list:
    """Remove staging folders left in ``out/`` by runs of this machine that died (their process is gone).

    A live process's folder (a concurrent run) and the folders of other machines (a cluster's
    workers, whose processes this machine cannot see) are left alone. Returns the folders removed.
    """
    import socket

    here = socket.gethostname()
    removed = []
    for trial in trial_dirs:
        out = Path(trial) / "out"
        if not out.is_dir():
            continue
        for folder in sorted(out.glob(f"{STAGING_PREFIX}*")):
            host, pid = _staging_owner(folder)
            if (folder.is_dir() and pid is not None and host in (None, here) and pid != os.getpid()
                    and not pid_alive(pid)):
                shutil.rmtree(folder, ignore_errors=True)
                if not folder.exists():
                    removed.append(folder)
    return removed


@dataclass(frozen=True)
class Pipeline:
    """A parsed pipeline file: ordered (step name, parameters) pairs."""

    path: Path
    name: str
    description: str
    stages: tuple
    digest: str


def resolve_pipeline(name_or_path) -> Path:
    """A pipeline path as given, or a bare name looked up in ./pipelines and the project's."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    stem = p.name if p.suffix == ".toml" else p.name + ".toml"
    for folder in (Path.cwd() / "pipelines", Path(__file__).resolve().parents[2] / "pipelines"):
        if (folder / stem).is_file():
            return folder / stem
    raise InputFileError(p, "pipeline file not found")


def load_pipeline(name_or_path) -> Pipeline:
    """Read and check a pipeline file (unknown steps or parameters are errors)."""
    from mocap.pipeline.registry import STEPS

    path = resolve_pipeline(name_or_path)
    data = read_toml(path)
    stages = data.get("stages")
    if not isinstance(stages, list) or not stages:
        raise InputFileError(path, "expected one or more [[stages]] tables", field="stages")
    parsed = []
    for i, st in enumerate(stages):
        where = f"stages[{i}]"
        if not isinstance(st, dict) or "stage" not in st:
            raise InputFileError(path, "each [[stages]] table needs a 'stage' name", field=where)
        name = st["stage"]
        if not isinstance(name, str) or name not in STEPS:   # (a list is no name, and unhashable)
            hint = did_you_mean(name, STEPS) if isinstance(name, str) else ""
            raise InputFileError(path, f"unknown stage {name!r}{hint}; known: {', '.join(STEPS)}",
                                 field=f"{where}.stage")
        params = {k: v for k, v in st.items() if k != "stage"}
        allowed = _keyword_parameters(STEPS[name])
        for key in params:
            if key not in allowed:
                raise InputFileError(path, f"stage {name!r} has no parameter {key!r}{did_you_mean(key, allowed)}; it takes: "
                                           f"{', '.join(allowed) or 'none'}", field=f"{where}.{key}")
            check_parameter_value(name, key, params[key], path, f"{where}.{key}")
        parsed.append((name, params))
    digest = hashlib.sha256(json.dumps(parsed, sort_keys=True, default=str).encode()).hexdigest()[:16]
    return Pipeline(path, str(data.get("name", path.stem)), str(data.get("description", "")), tuple(parsed), digest)


def step_parameters(pipeline: Pipeline, cfg) -> list:
    """(step, parameters, sources) with trial.toml overrides applied."""
    out = []
    for name, params in pipeline.stages:
        params = dict(params)
        sources = {k: "pipeline" for k in params}
        for (step, key), (table, tkey, attr) in TRIAL_OVERRIDES.items():
            if step == name and isinstance(cfg.raw.get(table), dict) and tkey in cfg.raw[table]:
                params[key] = getattr(cfg, attr)
                sources[key] = "trial.toml"
        if name in TRIAL_TABLES and isinstance(cfg.raw.get(name), dict):
            from mocap.pipeline.registry import STEPS

            allowed = _keyword_parameters(STEPS[name])
            for key, value in cfg.raw[name].items():
                if key not in allowed:
                    raise InputFileError(cfg.folder / "trial.toml", f"stage {name!r} has no parameter {key!r}"
                                         f"{did_you_mean(key, allowed)}; it takes: {', '.join(sorted(allowed))}",
                                         field=f"{name}.{key}")
                check_parameter_value(name, key, value, cfg.folder / "trial.toml", f"{name}.{key}")
                params[key] = value
                sources[key] = "trial.toml"
        out.append((name, params, sources))
    return out


def _fingerprint(pipeline: Pipeline, cfg, steps=()) -> str:
    """Hash of everything a trial's outputs depend on (contents, or size and mtime):
    the pipeline, trial.toml (its settings, less the ``[study]`` labels) and the session.toml it inherits, the calibration, the marker data (``out/markers3d.csv`` too
    when a pipeline without a triangulate stage reads it), robot files and videos."""
    h = hashlib.sha256(pipeline.digest.encode())
    files = [*cfg.setup_files, cfg.calibration]
    files += [cfg.folder / n for n in (*POINTS2D_FILES, *MARKERS3D_FILES)]
    for _, params, _ in steps:
        robot = params.get("robot")
        if isinstance(robot, str) and robot.endswith(".toml"):
            p = Path(robot)
            files.append(p if p.is_absolute() or p.is_file() else cfg.folder / p)
    h.update(json.dumps([[n, p] for n, p, _ in steps], sort_keys=True, default=str).encode())
    trial_toml = cfg.folder / "trial.toml"
    for f in files:
        f = Path(f)
        if f == trial_toml:
            # trial.toml by what it says, less its [study] table: the study's labels
            # (surgeon = "A") change no output, so adding or editing them leaves the trial up to date
            settings = {k: v for k, v in cfg.raw.items() if k != "study"}
            h.update(f"trial.toml:{json.dumps(settings, sort_keys=True, default=str)};".encode())
        elif f.is_file():
            st = f.stat()
            h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    if not any(name == "triangulate" for name, _ in pipeline.stages):
        from mocap.pipeline.steps_camera import markers3d_source

        # Without a triangulate stage the 3D data may come from out/markers3d.csv (an earlier
        # `mocap triangulate`): an input, though in out/, so rewriting it makes the trial stale.
        f = markers3d_source(cfg.folder)
        if f is not None and f.parent == cfg.folder / "out":
            st = f.stat()
            h.update(f"out/{f.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    from mocap import __version__

    h.update(__version__.encode())
    return h.hexdigest()[:20]


def _up_to_date(cfg, fingerprint) -> bool:
    q = cfg.out / "quality.json"
    if not q.is_file():
        return False
    try:
        body = json.loads(q.read_text())
    except (OSError, ValueError):
        return False
    return body.get("fingerprint") == fingerprint and all(Path(cfg.folder / o).is_file()
                                                          for o in body.get("outputs", []))


def key_figures(quality: dict) -> dict:
    """The few numbers shown in the batch table."""
    fig = {}
    tri = quality.get("triangulation", {})
    if "reconstructed_share" in tri:
        fig["triangulated_%"] = 100 * tri["reconstructed_share"]
    gaps = quality.get("gaps", {}).get("markers", {})
    if gaps:
        fig["filled_%"] = 100 * max(g["filled_share"] for g in gaps.values())
    shaft = quality.get("shaft", {}).get("filtered") or quality.get("shaft", {}).get("raw")
    if shaft and shaft.get("sd_m") is not None:
        fig["shaft_sd_mm"] = 1e3 * shaft["sd_m"]
    rcm = quality.get("rcm", {})
    if "miss_rms_m" in rcm:
        fig["rcm_miss_mm"] = 1e3 * rcm["miss_rms_m"]
    return fig


def _figures_ahead(steps):
    """A :class:`~mocap.pipeline.figures_ahead.FiguresAhead` when the pipeline's report stage
    draws PNG figures in a second process, else None."""
    params = next((p for name, p, _ in steps if name == "report"), None)
    if params is None:
        return None
    formats = params.get("formats", ("png", "html"))
    if not {"png", "html"} & set((formats,) if isinstance(formats, str) else formats):
        return None
    from .figures_ahead import FiguresAhead, wanted

    if not wanted(params.get("figure_process", "auto")):
        return None
    try:
        return FiguresAhead([name for name, _, _ in steps])
    except OSError:  # no worker process: the report stage draws every figure
        return None


def _run_steps(steps, state, used: list) -> None:
    """Run the steps in order on ``state``, recording each one's parameters and times in
    ``used``, and telling the figure process (if any) what has run."""
    from mocap.pipeline.interrupt import check
    from mocap.pipeline.registry import STEPS

    for name, params, sources in steps:
        check()     # a signal whose exception was lost (in a weakref callback) still stops the trial
        t_step, cpu_step = time.perf_counter(), time.process_time()
        try:
            STEPS[name](state, **params)
        except InputFileError:
            raise
        except MocapValueError as exc:   # a stage's own message: say which trial and stage
            raise MocapValueError(f"{state.cfg.folder}: stage {name!r}: {exc}") from None
        used.append({"stage": name, "parameters": params, "sources": sources,
                     "seconds": round(time.perf_counter() - t_step, 4),
                     # CPU time of this process: the stage's cost on a shared, busy machine
                     "cpu_seconds": round(time.process_time() - cpu_step, 4)})
        if state.figures_ahead is not None:
            state.figures_ahead.stage_done(name, state)


def run_trial(pipeline, trial_dir, *, force: bool = False) -> TrialResult:
    """Run every step of ``pipeline`` on one trial; never raises for a bad trial.

    Parameters
    ----------
    pipeline : Pipeline
        From :func:`load_pipeline`.
    trial_dir : path-like
    force : bool
        Run even when the inputs and the pipeline are unchanged since the last run.

    Returns
    -------
    TrialResult
        ``status`` "ok", "failed" or "up-to-date", the reason, figures, warnings and the
        time taken (s); the outputs reach ``trial_dir/out`` only when every step succeeded.
    """
    from mocap.io.atomic import write_json_atomic
    from mocap.io.trial import read_trial
    from mocap.pipeline.state import TrialState

    if not isinstance(pipeline, Pipeline):
        pipeline = load_pipeline(pipeline)
    trial_dir = Path(trial_dir)
    t0 = time.perf_counter()
    caught: list = []
    published = None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            cfg = read_trial(trial_dir)
            steps = step_parameters(pipeline, cfg)
            fp = _fingerprint(pipeline, cfg, steps)
            if not force and _up_to_date(cfg, fp):
                body = json.loads((cfg.out / "quality.json").read_text())
                verdict, reasons = _recorded_verdict(body)
                return TrialResult(str(trial_dir), "up-to-date", "inputs and pipeline unchanged (use --force)",
                                   key_figures(body), seconds=time.perf_counter() - t0, verdict=verdict,
                                   verdict_reasons=reasons, n_warnings=len(body.get("warnings") or []))
            # Outputs go to a staging folder and are moved into out/ only when every stage
            # has succeeded: a failed run leaves the previous outputs as they were.
            from dataclasses import replace

            staging = _staging(cfg.folder)
            shutil.rmtree(staging, ignore_errors=True)
            cfg = replace(cfg, out_dir=staging)
            state = TrialState(cfg=cfg, caught=caught)   # the report stage shows the warnings so far
            state.figures_ahead = _figures_ahead(steps)
            used = []
            try:
                _run_steps(steps, state, used)
            finally:
                if state.figures_ahead is not None:
                    state.figures_ahead.finish()
            cfg = state.cfg
        messages = _dedupe(str(w.message) for w in caught)
        quality = {
            "format": QUALITY_FORMAT,
            "trial": str(trial_dir),
            "pipeline": {"file": str(pipeline.path), "name": pipeline.name, "digest": pipeline.digest},
            "rate_hz": state.rate_hz,
            **state.quality,
            "skipped": dict(state.skipped),
            "parameters": used,
            "warnings": messages,
            "outputs": [str(Path("out") / Path(o).relative_to(staging)) for o in state.outputs]
            + ["out/quality.json"],
            **({"read_from_out": [f"out/{n}" for n in sorted(state.read_from_out)]} if state.read_from_out else {}),
            "fingerprint": fp,
        }
        from .verdict import trial_verdict

        quality["verdict"], quality["verdict_reasons"] = trial_verdict(quality)
        write_json_atomic(staging / "quality.json", quality)
        from mocap.pipeline.interrupt import signals_deferred

        with signals_deferred():        # all of the trial's new outputs, or none of them
            moved = _publish(staging, cfg.folder / "out", read=state.read_from_out)
            published = TrialResult(str(trial_dir), "ok", "", key_figures(quality), messages,
                                    time.perf_counter() - t0, moved=moved, verdict=quality["verdict"],
                                    verdict_reasons=quality["verdict_reasons"])
        return published
    except KeyboardInterrupt as exc:   # Ctrl-C, or SIGTERM inside signals_raise: leave nothing behind
        _discard(trial_dir)
        if published is not None:      # the signal came during the publication: the trial is done
            exc.published = published
        raise
    except MocapValueError as exc:
        _discard(trial_dir)
        return TrialResult(str(trial_dir), "failed", str(exc), warnings=_dedupe(str(w.message) for w in caught),
                           seconds=time.perf_counter() - t0, bad_input=True)
    except Exception as exc:  # an internal error in one trial must not stop the batch
        _discard(trial_dir)
        fault = output_folder_error(exc) if isinstance(exc, OSError) else None
        if fault is not None:  # an output folder the user must make writable
            return TrialResult(str(trial_dir), "failed", str(fault), seconds=time.perf_counter() - t0, bad_input=True)
        tb = traceback.format_exc(limit=-3).strip().splitlines()
        where = next((ln.strip() for ln in reversed(tb) if ln.strip().startswith("File ")), "")
        return TrialResult(str(trial_dir), "failed", f"internal error: {type(exc).__name__}: {exc} ({where})",
                           seconds=time.perf_counter() - t0)


def _recorded_verdict(body: dict) -> tuple:
    """The verdict quality.json records, or (from an older run) the one its figures give."""
    from .verdict import VERDICTS, trial_verdict

    if body.get("verdict") in VERDICTS and isinstance(body.get("verdict_reasons"), list):
        return body["verdict"], [str(r) for r in body["verdict_reasons"]]
    return trial_verdict(body)


def _publish(staging: Path, out: Path, read=()) -> list:
    """Move every staged file into ``out/`` (each by an atomic rename), then drop the folder;
    files of an earlier run that this one neither writes nor ``read`` go to ``out/previous/``.

    The earlier run's files are those its quality.json records (outputs, files read from
    ``out/``, files of standalone commands since: :func:`mocap.io.published.recorded_files`;
    without a record, files of mocap's output names), and the report's page and figures in
    ``out/report/`` (``mocap report`` records none). Each goes to the same path inside
    ``out/previous/``, replacing a file of that name set aside earlier, and a copy of the
    earlier quality.json goes with them; files no run recorded (a user's own) stay where they are.
    When there are none, ``out/previous/`` is left as it is and out/ gets exactly the
    staged files.

    Every move is one rename, so a publication cut short (a killed worker) loses no file: an
    earlier run's file is in ``out/`` or in ``out/previous/``. ``quality.json`` goes last: it
    holds the fingerprint, so such a publication keeps the previous fingerprint and record,
    and the next run does the trial again (instead of taking it as up to date) and sets
    aside what is left by that record.

    Parameters
    ----------
    staging : Path
        The staging folder, inside ``out``.
    out : Path
        The trial's ``out/``.
    read : iterable of str
        Files of ``out/`` this run read as inputs (relative to ``out/``): never moved.

    Returns
    -------
    list of str
        The files moved to ``out/previous/``, relative to ``out/``, sorted.
    """
    from mocap.io.published import PREVIOUS, stale_outputs
    from mocap.report import FIGURES

    staged = sorted(p for p in staging.rglob("*") if p.is_file())
    written = {p.relative_to(staging).as_posix() for p in staged}
    report = [f"report/{n}.png" for n in FIGURES] + ["report/report.html"]
    stale = stale_outputs(out, written, read, also=report)
    previous = out / PREVIOUS
    if stale and previous.exists() and not previous.is_dir():
        raise InputFileError(previous, "not a folder: mocap moves the files of an earlier run that this run "
                                       "does not write into out/previous/; rename or remove this file")
    if stale and (out / "quality.json").is_file():
        # The record of the files set aside goes with them, copied first: a publication cut
        # short keeps it in out/ too, and the next one sets aside the rest by it.
        previous.mkdir(exist_ok=True)
        tmp = previous / f".quality.json.{os.getpid()}.tmp"
        shutil.copyfile(out / "quality.json", tmp)
        os.replace(tmp, previous / "quality.json")
    for rel in stale:
        dst = previous / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if dst.is_dir() and not dst.is_symlink():
            shutil.rmtree(dst)
        os.replace(out / rel, dst)
    for folder in sorted({(out / rel).parent for rel in stale} - {out}, key=lambda f: -len(f.parts)):
        try:
            folder.rmdir()          # a folder the earlier run's files left empty (report/)
        except OSError:
            pass
    for src in sorted(staged, key=lambda p: p == staging / "quality.json"):
        dst = out / src.relative_to(staging)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    shutil.rmtree(staging, ignore_errors=True)
    return stale


def _discard(trial_dir) -> None:
    shutil.rmtree(_staging(trial_dir), ignore_errors=True)


def _dedupe(messages):
    seen, out = set(), []
    for m in messages:
        if m not in seen:
            seen.add(m)
            out.append(m)
    return out


def run_pipeline(pipeline, trial_dirs, *, jobs: int = 1, force: bool = False, on_result=None,
                 cluster: str | None = None, on_note=None) -> list:
    """Run ``pipeline`` over many trials: in this process, in ``jobs`` worker processes, or
    on a Dask cluster.

    Parameters
    ----------
    jobs : int
        Worker processes of this machine (ignored with ``cluster``).
    on_result : callable, optional
        Called with each :class:`TrialResult` as it completes (progress display).
    cluster : str, optional
        A Dask scheduler's address (``tcp://host:8786``), a scheduler file, or ``local:N``
        for a local Dask cluster of N worker processes (:mod:`mocap.pipeline.cluster`). The workers
        must see the trial folders at the same absolute paths (a shared filesystem).
    on_note : callable, optional
        Called with one-line notes about the cluster (its dashboard, worker settings).

    Returns
    -------
    list of TrialResult, in the order of ``trial_dirs``.

    Raises
    ------
    KeyboardInterrupt
        On an interrupt (:mod:`mocap.pipeline.interrupt`), once the workers are stopped and
        the staging folders removed; its attribute ``finished`` lists the TrialResults of
        the trials that came to an end (their outputs are this run's), in the given order.
    """
    if not isinstance(pipeline, Pipeline):
        pipeline = load_pipeline(pipeline)
    trial_dirs = [Path(t) for t in trial_dirs]
    late: dict = {}     # trials found finished while a pool was being stopped
    if cluster is not None:
        from mocap.pipeline.cluster import run_on_dask

        completed = run_on_dask(pipeline, trial_dirs, cluster, run=run_trial, force=force, on_note=on_note)
    elif jobs <= 1 or len(trial_dirs) <= 1:
        completed = ((t, run_trial(pipeline, t, force=force)) for t in trial_dirs)
    else:
        completed = _run_in_pool(pipeline, trial_dirs, jobs=jobs, force=force, late=late)
    from mocap.pipeline.interrupt import check

    results: dict = {}
    try:
        for t, r in completed:
            results[t] = r
            if on_result:
                on_result(r)
        check()     # a signal whose exception was lost after the last trial still ends the run as interrupted
    except KeyboardInterrupt as exc:
        getattr(completed, "close", lambda: None)()     # stops the pool's workers, fills `late`
        done = getattr(exc, "published", None)          # this process's trial, published as the signal came
        if done is not None:
            late[Path(done.trial)] = done
        results.update((t, r) for t, r in late.items() if t not in results)
        exc.finished = [results[t] for t in trial_dirs if t in results]
        raise
    finally:  # an interrupt: stop the executor now (cancels what has not started)
        getattr(completed, "close", lambda: None)()
    return [results[t] for t in trial_dirs]


def _run_in_pool(pipeline, trial_dirs, *, jobs, force, late=None):
    """(trial, TrialResult) pairs, as each trial finishes in a pool of ``jobs`` processes.

    On an interrupt (or when the generator is closed) the workers are stopped
    (:func:`~mocap.pipeline.interrupt.stop_workers`), the staging folders they leave are
    swept, and the trials that had finished but were not yet yielded go into ``late``.
    """
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from mocap.pipeline.interrupt import (blocked_in_children, call_interruptibly, check, init_worker,
                                          signals_deferred, stop_workers)

    yielded = set()
    with ProcessPoolExecutor(max_workers=jobs, initializer=init_worker) as pool:
        futures = {}
        try:
            with signals_deferred(), blocked_in_children():   # the workers start with the signals blocked
                futures = {pool.submit(call_interruptibly, run_trial, pipeline, t, force=force): t for t in trial_dirs}
            pending = set(futures)
            while pending:
                # A short timeout: a signal whose exception was lost still stops the batch.
                done, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
                check()
                for fut in done:
                    t = futures[fut]
                    r = _pool_result(fut, t)
                    yielded.add(t)
                    yield t, r
        except BaseException:     # an interrupt (or the generator closed): queued trials never start,
            stop_workers(pool)    # running ones clean up their staging folders, and what a worker
            sweep_stale_staging(trial_dirs)   # stopped too early to clean up is swept here
            for fut, t in futures.items():
                if late is not None and t not in yielded and fut.done() and not fut.cancelled() \
                        and fut.exception() is None and fut.result() is not None:
                    late[t] = fut.result()      # finished, or published as the signal came
            raise


def _pool_result(fut, trial) -> TrialResult | None:
    """The TrialResult of a finished future; a worker that died (memory, a signal) or was
    stopped before or during the trial gives a failed result naming that."""
    try:
        r = fut.result()
    except BaseException as exc:  # noqa: BLE001 - a worker that died (memory, signal)
        return TrialResult(str(trial), "failed", f"worker process failed: {type(exc).__name__}: {exc}")
    if r is None:                 # its worker was sent SIGTERM (not by this process)
        return TrialResult(str(trial), "failed", "worker process interrupted (SIGTERM) before the trial finished")
    return r
