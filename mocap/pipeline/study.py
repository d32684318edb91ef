"""``mocap study``: processed trials' files -> the study stage -> study.json, study.csv, report.html.

Never re-runs a stage: it reads each trial's ``out/`` (quality.json, the joint table,
torques.csv) and ``trial.toml``'s ``[study]`` keys. The trials are streamed one at a time
(:class:`mocap.study.Study`): the first pass parses each trial's CSV files and keeps its
measured samples in ``STUDY_DIR/cache/`` (one ``.npz`` per trial, keyed by the files' sizes
and modification times); the passes the exact percentiles need after it, and later
studies of the same trials, read that cache. Memory holds one trial's samples and the
accumulators, whatever the number of trials (docs/study.md).
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import socket
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError, OptionError

#: The files a study writes into STUDY_DIR.
STUDY_FILES = ("study.json", "study.csv", "report.html")
#: The group of a trial whose trial.toml has no ``[study]`` value for the ``--group-by`` key.
UNSET_GROUP = "(unset)"
FORMAT = "mocap.study/1"


@dataclass
class StudyRun:
    """What :func:`run_study` did: the files written and the trials it could not use."""

    out_dir: Path
    files: dict
    included: list
    excluded: list = field(default_factory=list)      # [{trial, verdict, reasons}]
    unreadable: list = field(default_factory=list)    # [{trial, error}]
    warnings: list = field(default_factory=list)
    lightest: dict = field(default_factory=dict)      # joint -> name or None
    passes: int = 0


def _cache_name(folder: Path) -> str:
    return hashlib.sha1(str(folder.resolve()).encode()).hexdigest()[:20] + ".bin"


def _choose_robot(robot, records):
    from mocap.io.robot import load_robot_config

    if robot is not None:
        return load_robot_config(robot)
    for r in records:
        cfg = r.get("robot_config")
        if isinstance(cfg, str) and Path(cfg).is_file():
            return load_robot_config(cfg)
        if isinstance(r.get("robot"), str):
            try:
                return load_robot_config(r["robot"])
            except MocapValueError:
                continue
    return load_robot_config("rcm")


def run_study(trial_dirs, out_dir, *, robot=None, motors=None, group_by=None, include_doubtful=False,
              window_s=None, report=True, on_trial=None) -> StudyRun:
    """Aggregate processed trials into a study (docs/study.md).

    Parameters
    ----------
    trial_dirs : sequence of path-like
        Trial folders with ``out/`` from ``mocap run``.
    out_dir : path-like
        STUDY_DIR: ``study.json``, ``study.csv``, ``report.html`` (and ``cache/``).
    robot : str or path-like, optional
        Robot file (or shipped name) whose joints, limits and drives the study uses; by
        default the one the first trial's dynamics used.
    motors : path-like, optional
        A ``MOTORS.toml`` catalogue of candidate drives.
    group_by : str, optional
        A ``[study]`` key of trial.toml: trials are also aggregated per value.
    include_doubtful : bool
        Aggregate trials whose verdict is ``doubtful`` too (default: listed, left out).
    window_s : float, optional
        Sliding window of the thermal RMS checks (s); default :data:`mocap.study.WINDOW_S`.
    report : bool
        Write report.html.
    on_trial : callable, optional
        ``on_trial(trial, error_or_None)`` after each trial's first reading (progress, messages).

    Returns
    -------
    StudyRun

    Raises
    ------
    MocapValueError
        No trial could be aggregated; a bad robot file or catalogue; a bad option.
    """
    from mocap.io.motors import read_motor_catalogue
    from mocap.io.study import load_samples, read_trial_record, read_trial_samples, save_samples, source_stamp
    from mocap.study import WINDOW_S, Study
    from mocap.study.aggregate import pass_series

    window_s = WINDOW_S if window_s is None else float(window_s)
    if not (math.isfinite(window_s) and window_s > 0):
        raise OptionError(f"--window: expected a window length > 0 s, got {window_s:g}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise OptionError(f"--out {out_dir}: exists and is not a folder (the study writes a folder)")
    run = StudyRun(out_dir=out_dir, files={}, included=[])
    records, seen = [], {}
    for t in trial_dirs:
        key = Path(t).resolve()
        if key in seen:
            # overlapping globs (trial_* trial_02) would weigh the trial's samples twice
            run.warnings.append(f"{t}: given twice (as {seen[key]}): counted once")
            continue
        seen[key] = str(t)
        try:
            records.append(read_trial_record(t))
        except (MocapValueError, OSError) as exc:
            run.unreadable.append({"trial": str(t), "error": str(exc)})
            if on_trial:
                on_trial(str(t), str(exc))
    chosen = []
    for r in records:
        if r["verdict"] == "ok" or include_doubtful:
            chosen.append(r)
        else:
            run.excluded.append({"trial": str(r["folder"]), "verdict": r["verdict"], "reasons": r["verdict_reasons"]})
    cfg = _choose_robot(robot, chosen or records)
    candidates = {}
    if motors is not None:
        candidates = read_motor_catalogue(motors, joints=[j.name for j in cfg.actuated])
    study = Study(cfg.joints, candidates, window_s=window_s)
    cache = out_dir / "cache"
    used = []
    for r in chosen:
        name = str(r["folder"])
        try:
            # the joints' columns in the key: a study of another robot in this folder reads its own
            columns = ",".join(f"{j.position_column}:{j.torque_column}" for j in cfg.joints)
            stamp = source_stamp(r["folder"] / "out") + "|" + columns
            path = cache / _cache_name(r["folder"])
            samples = load_samples(path, stamp)
            if samples is None:
                samples = read_trial_samples(r["folder"] / "out", cfg.joints)
                save_samples(path, samples, stamp, pass_series(samples, cfg.joint_names))
        except (MocapValueError, OSError) as exc:
            run.unreadable.append({"trial": name, "error": str(exc)})
            if on_trial:
                on_trial(name, str(exc))
            continue
        group = None
        if group_by is not None:
            group = r["study"].get(group_by, UNSET_GROUP)
        if not (samples["kin.frame"].size and samples["dyn.frame"].size):
            # aggregated, yet it weighs nothing (or nothing in the sizing): say so
            what = ("joint table: it adds nothing to the figures" if not samples["kin.frame"].size else
                    "torques.csv: it adds nothing to the load, power and sizing figures")
            run.warnings.append(f"{name}: no measured sample in its {what}")
        study.add_trial(name, samples, r["rate_hz"], group)
        del samples
        used.append((r, path, stamp, group))
        if on_trial:
            on_trial(name, None)
    if not used:
        why = "; ".join(f"{u['trial']}: {u['error']}" for u in run.unreadable[:1]) or \
              (f"every trial's verdict is not ok ({len(run.excluded)}; --include-doubtful takes them)"
               if run.excluded else "no trial given")
        raise MocapValueError(f"no trial to aggregate: {why}")
    while study.needs_pass:
        study.begin_pass()
        for r, path, stamp, group in used:
            series = load_samples(path, stamp, "series")
            if series is None:          # the cache went away or the trial changed meanwhile
                raise InputFileError(r["folder"] / "out", "its files changed while the study read them")
            study.feed_trial(str(r["folder"]), series, group)
        study.end_pass()
        run.passes += 1
    run.included = [str(r["folder"]) for r, *_ in used]
    run.warnings += _frame_warnings([r for r, *_ in used])
    run.warnings += _robot_warnings([r for r, *_ in used], cfg)
    if group_by is not None and not any(group_by in r["study"] for r, *_ in used):
        # a mistyped key would otherwise give one silent group
        run.warnings.append(f"--group-by {group_by}: no trial has this key in its trial.toml [study] table; "
                            f"all are in the group {UNSET_GROUP}")
    body = _study_json(study, cfg, run, records=[r for r, *_ in used], motors=motors, group_by=group_by,
                       include_doubtful=include_doubtful)
    run.lightest = {j: s["lightest_passing"] for j, s in body["sizing"].items()} if candidates else {}
    _publish(out_dir, body, study, cfg, candidates, report, run)
    return run


def _frame_warnings(records) -> list:
    frames = [(str(r["folder"]), r.get("frame_rotation")) for r in records if r.get("frame_rotation") is not None]
    if len(frames) < 2:
        return []
    ref = np.asarray(frames[0][1], dtype=float)
    differ = [t for t, f in frames[1:] if not np.allclose(np.asarray(f, dtype=float), ref, atol=1e-6)]
    data = [str(r["folder"]) for r in records if r.get("frame_source") == "data"]
    out = []
    if differ:
        out.append(f"{len(differ)} trial(s) have another RCM frame than {frames[0][0]} (first: {differ[0]}): their "
                   "joint angles are in other axes, so the envelopes mix frames; state the frame once in "
                   "session.toml (docs/formats.md, 'The RCM frame')")
    if data:
        out.append(f"{len(data)} trial(s) use the frame fitted to their own motion (frame = \"data\"; first: "
                   f"{data[0]}): not comparable across trials")
    return out


def _robot_warnings(records, cfg) -> list:
    other = [str(r["folder"]) for r in records if isinstance(r.get("robot"), str) and r["robot"] != cfg.name]
    if other:
        return [f"{len(other)} trial(s) ran their dynamics with another robot than {cfg.name!r} (first: {other[0]}): "
                "their torques.csv loads are that robot's"]
    return []


def _study_json(study, cfg, run, *, records, motors, group_by, include_doubtful) -> dict:
    from mocap import __version__
    from mocap.study.quantiles import PERCENTILES

    res = study.result()
    trials = [{"trial": str(r["folder"]), "verdict": r["verdict"], "study": r["study"],
               **({"group": r["study"].get(group_by, UNSET_GROUP)} if group_by else {})} for r in records]
    return {
        "format": FORMAT, "mocap_version": __version__,
        "robot": {"name": cfg.name, "source": None if cfg.source is None else str(cfg.source)},
        "motors": None if motors is None else str(motors),
        "group_by": group_by, "include_doubtful": bool(include_doubtful),
        "percentiles": {"of": "the samples whose status is measured, numpy's default method (linear)",
                        "levels": list(PERCENTILES)},
        "window_s": study.window_s, "n_trials": res["n_trials"],
        "trials": trials, "excluded": run.excluded, "unreadable": run.unreadable, "warnings": run.warnings,
        "joints": res["joints"], "workspace": res["workspace"], "sizing": res["sizing"],
        "groups": res["groups"],
    }


def _csv_columns(kinds) -> list:
    units = {"revolute": ("rad", "nm"), "prismatic": ("m", "n")}
    cols = ["trial", "group", "verdict", "joint", "n_samples", "n_load_samples", "duration_s"]
    per = [("position_min", "{u}"), ("position_max", "{u}"), ("velocity_max", "{u}_s"),
           ("acceleration_max", "{u}_s2"), ("load_max", "{f}"), ("load_rms", "{f}"), ("load_window_rms", "{f}")]
    for stem, unit in per:
        for k in ("revolute", "prismatic"):
            if k in kinds:
                u, f = units[k]
                cols.append(f"{stem}_{unit.format(u=u, f=f)}")
    cols += ["power_max_w", "out_of_limits", "motor_peak_torque_nm", "motor_rms_torque_nm",
             "motor_window_rms_torque_nm", "motor_max_speed_rad_s", "motor_peak_voltage_v"]
    return cols


def _csv_text(study, cfg, records) -> str:
    import csv
    import io

    verdicts = {str(r["folder"]): r["verdict"] for r in records}
    kinds = {j.kind for j in cfg.joints}
    cols = _csv_columns(kinds)
    units = {"revolute": ("rad", "nm"), "prismatic": ("m", "n")}
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)

    def cell(x):
        if x is None:
            return ""
        if isinstance(x, float):
            return "" if not math.isfinite(x) else f"{x:.9g}"
        return str(x)

    for row in study.rows:
        u, f = units[row["kind"]]
        vals = {"trial": row["trial"], "group": row["group"], "verdict": verdicts.get(row["trial"]),
                "joint": row["joint"], "n_samples": row["n_samples"], "n_load_samples": row["n_load_samples"],
                "duration_s": row["duration_s"], f"position_min_{u}": row["position_min"],
                f"position_max_{u}": row["position_max"], f"velocity_max_{u}_s": row["velocity_max"],
                f"acceleration_max_{u}_s2": row["acceleration_max"], f"load_max_{f}": row["load_max"],
                f"load_rms_{f}": row["load_rms"], f"load_window_rms_{f}": row["load_window_rms"],
                "power_max_w": row["power_max"], "out_of_limits": row["out_of_limits"],
                "motor_peak_torque_nm": row.get("motor_peak_torque"), "motor_rms_torque_nm": row.get("motor_rms_torque"),
                "motor_window_rms_torque_nm": row.get("motor_window_rms_torque"),
                "motor_max_speed_rad_s": row.get("motor_max_speed"), "motor_peak_voltage_v": row.get("motor_peak_voltage")}
        w.writerow([cell(vals.get(c)) for c in cols])
    return buf.getvalue()


def _publish(out_dir: Path, body, study, cfg, candidates, report, run) -> None:
    """Write every file into a staging folder inside STUDY_DIR, then rename each into place."""
    import json

    from mocap.io.atomic import ordinary_permissions, to_jsonable

    out_dir.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".staging-{socket.gethostname()}-{os.getpid()}-", dir=out_dir))
    ordinary_permissions(stage, directory=True)
    try:
        texts = {"study.json": json.dumps(to_jsonable(body), indent=2, ensure_ascii=False) + "\n",
                 "study.csv": _csv_text(study, cfg, body["trials"] and [
                     {"folder": t["trial"], "verdict": t["verdict"]} for t in body["trials"]])}
        if report:
            from mocap.report.study import study_page

            texts["report.html"] = study_page(body, clouds=study.cloud, peaks=study.cloud_peaks, robot=cfg,
                                              candidates=candidates)
        for name, text in texts.items():
            p = stage / name
            p.write_text(text, encoding="utf-8", newline="")
            ordinary_permissions(p)
        for name in texts:
            os.replace(stage / name, out_dir / name)
            run.files[name] = out_dir / name
    finally:
        shutil.rmtree(stage, ignore_errors=True)
