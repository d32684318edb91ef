"""What ``mocap study`` reads of a processed trial: its record and its measured samples.

A trial's record comes from ``out/quality.json`` (the verdict, the robot file, the RCM
frame) and ``trial.toml`` (the ``[study]`` keys). Its samples are the measured rows of the
joint table (``joints.csv``, or ``sar_joints.csv`` for a robot whose joints are the SAR's)
and of ``torques.csv``, only the columns the study needs, and are kept in a binary cache
(:func:`save_samples`, :func:`load_samples`) so that later passes and later studies of the
same trials need not parse the CSV files again.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.errors import InputFileError
from ..core.vocabulary import STATUS_NAMES, sd_column
from .atomic import atomic_path
from .tables import check_input_file, csv_header

#: The joint tables a study reads positions from, in the order tried.
JOINT_TABLES = ("joints.csv", "sar_joints.csv")
#: Files of out/ a study needs.
NEEDED = ("quality.json", "torques.csv")
#: Version of the sample cache's layout (a cache of another version is read again from the CSVs).
CACHE_VERSION = 3


def read_trial_record(trial_dir) -> dict:
    """The facts of a processed trial that a study needs.

    Parameters
    ----------
    trial_dir : path-like
        A trial folder holding ``out/`` (``mocap run``'s outputs).

    Returns
    -------
    dict
        ``folder`` (Path), ``verdict`` (``ok``, ``doubtful``), ``verdict_reasons`` (list),
        ``rate_hz``, ``robot`` (the robot name of its dynamics) and ``robot_config`` (the
        robot file it used, or None), ``frame_rotation`` (3 × 3 or None), ``frame_source``
        and ``study`` (trial.toml's ``[study]`` keys, string -> string).

    Raises
    ------
    InputFileError
        No trial folder, no ``out/``, no quality.json, or a quality.json without a verdict
        or without dynamics; a bad trial.toml.
    """
    from .trial import read_trial

    folder = Path(trial_dir)
    if not folder.is_dir():
        raise InputFileError(folder, "trial folder not found")
    out = folder / "out"
    if not out.is_dir():
        raise InputFileError(folder, "no out/ folder: run `mocap run` on the trial first")
    q = out / "quality.json"
    if not q.is_file():
        raise InputFileError(q, "not found: the trial has no completed run (`mocap run`)")
    try:
        body = json.loads(q.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputFileError(q, f"not readable JSON ({exc})") from None
    if not isinstance(body, dict) or body.get("verdict") not in ("ok", "doubtful"):
        raise InputFileError(q, f"expected a verdict 'ok' or 'doubtful', got {body.get('verdict')!r}",
                             field="verdict")
    dyn = body.get("dynamics")
    if not isinstance(dyn, dict):
        raise InputFileError(q, "no dynamics section: the trial's pipeline has no dynamics stage "
                                "(pipelines/joint-inputs.toml has one)", field="dynamics")
    rcm = body.get("rcm") if isinstance(body.get("rcm"), dict) else {}
    cfg = read_trial(folder)
    return {"folder": folder, "verdict": body["verdict"], "verdict_reasons": list(body.get("verdict_reasons") or []),
            "rate_hz": float(body.get("rate_hz") or cfg.rate_hz), "robot": dyn.get("robot"),
            "robot_config": dyn.get("robot_config"), "frame_rotation": rcm.get("frame_rotation"),
            "frame_source": rcm.get("frame_source"), "study": dict(cfg.raw.get("study", {}))}


def _read_columns(path, columns, optional):
    """The columns of a CSV (optional ones when present) as a DataFrame, numbers as floats."""
    from .csvdialect import read_csv_frame
    from .tables import _to_float

    wanted = set(columns) | set(optional)
    # the columns chosen by name as pandas reads the header: one dialect sniff per file
    # (a separate csv_header call sniffed it again; a third of the reading time on short trials)
    df, dialect = read_csv_frame(path, path.read_bytes(), usecols=lambda c: c.strip() in wanted,
                                 dtype={"status": str}, keep_default_na=True, na_values=["", "NaN", "nan", "NA"])
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise InputFileError(path, f"missing column; the study needs {', '.join(columns)}", field=missing[0])
    use = [c for c in (*columns, *optional) if c in df.columns]
    if df.empty:
        raise InputFileError(path, "no data rows after the header")
    for c in use:
        if c != "status":
            df[c] = _to_float(df[c], path, c, allow_empty=True, decimal=dialect.decimal)
    if "status" in df.columns:
        # an unknown status would silently drop its sample from every figure
        st = df["status"]
        bad = (st.notna() & ~st.isin(STATUS_NAMES)).to_numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputFileError(path, f"unknown status {st.iloc[i]!r}, expected one of {', '.join(STATUS_NAMES)}",
                                 row=i + 2, field="status")
    return df


def read_trial_samples(out_dir, joints) -> dict:
    """The measured samples of a trial's joint table and torques.csv, for a study.

    Parameters
    ----------
    out_dir : path-like
        The trial's ``out/``.
    joints : sequence of mocap.core.robots.JointParams
        The robot's joints: their position, rate and acceleration columns, their load
        column in torques.csv, and the SD columns beside them when present.

    Returns
    -------
    dict of ndarray
        The flat layout of :mod:`mocap.study.aggregate`: ``kin.frame``, ``kin.time_s`` and
        ``<joint>.position`` / ``.velocity`` / ``.acceleration`` (``_sd``) over the rows of
        the joint table whose ``status`` is ``measured``; ``dyn.frame``, ``dyn.time_s``,
        ``<joint>.load`` (``.load_sd``) and ``<joint>.dyn_velocity`` /
        ``.dyn_acceleration`` (``_sd``) over the measured rows of torques.csv.

    Raises
    ------
    InputFileError
        A missing file or column (naming them), a cell that is not a number.
    """
    out = Path(out_dir)
    table = None
    first = joints[0].position_column
    for name in JOINT_TABLES:
        p = out / name
        if p.is_file() and first in csv_header(p):
            table = p
            break
    if table is None:
        raise InputFileError(out, f"no joint table with column '{first}' ({' or '.join(JOINT_TABLES)})")
    kin_cols = ["frame", "time_s", "status"]
    kin_opt = []
    for j in joints:
        cols = [j.position_column, j.velocity_column, j.acceleration_column]
        kin_cols += cols
        kin_opt += [sd_column(c) for c in cols]
    kin = _read_columns(table, kin_cols, kin_opt)
    torques = check_input_file(out / "torques.csv")
    dyn = _read_columns(torques, ["frame", "time_s", "status"] + [j.torque_column for j in joints],
                        [sd_column(j.torque_column) for j in joints])
    kin_frame = kin["frame"].to_numpy(np.int64)
    km = (kin["status"] == "measured").to_numpy()
    dm = (dyn["status"] == "measured").to_numpy()
    dyn_frame = dyn["frame"].to_numpy(np.int64)[dm]
    order = np.argsort(kin_frame, kind="stable")
    at = order[np.clip(np.searchsorted(kin_frame[order], dyn_frame), 0, len(order) - 1)]
    if dyn_frame.size and not np.array_equal(kin_frame[at], dyn_frame):
        bad = dyn_frame[kin_frame[at] != dyn_frame][0]
        raise InputFileError(torques, f"frame {bad} is not in {table.name}", field="frame")
    s = {"kin.frame": kin_frame[km], "kin.time_s": kin["time_s"].to_numpy(float)[km],
         "dyn.frame": dyn_frame, "dyn.time_s": dyn["time_s"].to_numpy(float)[dm]}
    for j in joints:
        for q, col in (("position", j.position_column), ("velocity", j.velocity_column),
                       ("acceleration", j.acceleration_column)):
            s[f"{j.name}.{q}"] = kin[col].to_numpy(float)[km]
            if sd_column(col) in kin:
                s[f"{j.name}.{q}_sd"] = kin[sd_column(col)].to_numpy(float)[km]
        for q, col in (("velocity", j.velocity_column), ("acceleration", j.acceleration_column)):
            s[f"{j.name}.dyn_{q}"] = kin[col].to_numpy(float)[at]
            if sd_column(col) in kin:
                s[f"{j.name}.dyn_{q}_sd"] = kin[sd_column(col)].to_numpy(float)[at]
        s[f"{j.name}.load"] = dyn[j.torque_column].to_numpy(float)[dm]
        if sd_column(j.torque_column) in dyn:
            s[f"{j.name}.load_sd"] = dyn[sd_column(j.torque_column)].to_numpy(float)[dm]
    return s


def source_stamp(out_dir) -> str:
    """Size and modification time of the files a trial's samples come from (the cache key)."""
    out = Path(out_dir)
    parts = []
    for name in (*JOINT_TABLES, "torques.csv"):
        p = out / name
        if p.is_file():
            st = p.stat()
            parts.append(f"{name}:{st.st_size}:{st.st_mtime_ns}")
    return ";".join(parts)


_MAGIC = b"MOCAP-STUDY-CACHE\n"


def save_samples(path, samples: dict, stamp: str, series: dict | None = None) -> None:
    """Write a trial's samples (and the series the later passes read) to one cache file, atomically.

    The layout (private to mocap; any other version is read again from the CSVs): a magic
    line, a JSON header line (version, stamp, each array's part, name, dtype, length and byte
    offset), then the arrays' bytes, the ``series`` part first and contiguous so that a later
    pass reads it in one piece. The header is padded so that the arrays start 64-byte aligned.
    """
    import json

    entries, blobs, offset = [], [], 0
    for part, arrays in (("series", series or {}), ("samples", samples)):
        for name, a in arrays.items():
            a = np.ascontiguousarray(a)
            entries.append([part, name, a.dtype.str, int(a.size), offset])
            blobs.append(a)
            offset += a.nbytes
    header = json.dumps({"version": CACHE_VERSION, "stamp": stamp, "arrays": entries}).encode()
    # pad the header with spaces so that the arrays start on a 64-byte boundary (aligned when mapped)
    header += b" " * (-(len(_MAGIC) + len(header) + 1) % 64) + b"\n"
    with atomic_path(path, suffix=".bin") as tmp:
        with open(tmp, "wb") as fh:
            fh.write(_MAGIC)
            fh.write(header)
            for a in blobs:
                fh.write(a.tobytes())


def load_samples(path, stamp: str, part: str = "samples"):
    """A trial's cached ``samples`` (or ``series``), or None when the cache is absent, unreadable or stale.

    The arrays are read-only views of the file mapped into memory (no copy on the heap: the
    pages go when the last array goes, so a study's memory does not creep with the trials).
    The cache is replaced by renaming, never rewritten in place, so a mapping stays valid.
    """
    import json
    import mmap

    p = Path(path)
    try:
        with open(p, "rb") as fh:
            if fh.readline() != _MAGIC:
                return None
            head = json.loads(fh.readline())
            if head.get("version") != CACHE_VERSION or head.get("stamp") != stamp:
                return None
            base = fh.tell()
            wanted = [e for e in head["arrays"] if e[0] == part]
            if not wanted:
                return {}
            end = max(e[4] + e[3] * np.dtype(e[2]).itemsize for e in wanted)
            size = fh.seek(0, 2)
            if base + end > size:
                return None
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None
    return {name: np.frombuffer(mm, dtype=np.dtype(dtype), count=n, offset=base + off)
            for _, name, dtype, n, off in wanted}
