"""Which files of a trial's ``out/`` belong to the run that ``out/quality.json`` records.

A pipeline run lists what it wrote in quality.json ``outputs`` and the files it read from
``out/`` (the 3D data of an earlier triangulation) in ``read_from_out``; a standalone command
that rewrites outputs afterwards (``mocap triangulate``, ``mocap dynamics``) adds the files
it wrote to ``changed_after_run``. Together these are the recorded files of ``out/``. The next
run publishes its own outputs and sets aside, in ``out/previous/``, every recorded file that
it neither writes nor reads (:func:`stale_outputs`); the report reads only recorded files.
Files that no record names (a user's own) are neither moved nor read.

An ``out/`` that records no run (no quality.json, or one without an ``outputs`` list: only
standalone commands wrote there, ``mocap triangulate`` or ``mocap report``) is taken to hold
an earlier run's files under mocap's own output names (:data:`OUTPUT_NAMES`), and only those.

Paths here are relative to ``out/``, with ``/`` separators (``"report/joints.png"``).
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath

#: The folder of ``out/`` that holds the files an earlier run wrote and the last run that
#: set any aside did not (with that earlier run's quality.json).
PREVIOUS = "previous"

#: The files a pipeline stage or a standalone command writes at the top of ``out/`` (the
#: table "Outputs of a trial" of docs/formats.md; the report folder's files are named by
#: the caller): an earlier run's when no quality.json records one.
OUTPUT_NAMES = ("markers3d.csv", "triangulation.json", "kinematics.csv", "joints.csv", "joints.mat", "joints.mot",
                "kinematics.c3d", "kinematics.trc", "markers3d.c3d", "metrics.json", "sar_joints.csv",
                "sar_forces.csv", "torques.csv", "motors.csv", "dynamics.json")


def _inside_out(entry) -> str | None:
    """``"out/x/y.csv"`` -> ``"x/y.csv"``; None for anything that is not a file path inside
    ``out/`` (outside it, absolute, with ``..``, in ``out/previous/`` or a staging folder)."""
    if not isinstance(entry, str):
        return None
    p = PurePosixPath(entry.replace("\\", "/"))
    if p.is_absolute() or len(p.parts) < 2 or p.parts[0] != "out" or ".." in p.parts:
        return None
    rel = PurePosixPath(*p.parts[1:])
    if rel.parts[0] == PREVIOUS or rel.parts[0].startswith("."):
        return None
    return rel.as_posix()


def recorded_files(out_dir) -> set | None:
    """The files ``out_dir/quality.json`` names as its run's (``outputs``, ``read_from_out``,
    and each ``changed_after_run`` entry's ``files``), relative to ``out_dir``.

    Returns None when there is no readable quality.json with an ``outputs`` list: no run is
    recorded (a trial only a standalone command has written to), so nothing can be told apart.
    """
    try:
        body = json.loads((Path(out_dir) / "quality.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(body, dict) or not isinstance(body.get("outputs"), list):
        return None
    entries = list(body["outputs"])
    if isinstance(body.get("read_from_out"), list):
        entries += body["read_from_out"]
    for change in body.get("changed_after_run") or []:
        if isinstance(change, dict) and isinstance(change.get("files"), list):
            entries += change["files"]
    return {rel for rel in map(_inside_out, entries) if rel is not None}


def stale_outputs(out_dir, written, kept=(), also=()) -> list:
    """The files of an earlier run that a run writing ``written`` and reading ``kept`` leaves
    behind in ``out_dir``: recorded (:func:`recorded_files`; without a record, those named
    in :data:`OUTPUT_NAMES`) or named in ``also``, present, and neither written nor kept;
    ``quality.json`` is never one (each run writes its own).

    Parameters
    ----------
    out_dir : path-like
        The trial's ``out/``.
    written, kept, also : iterable of str
        Paths relative to ``out_dir``: what the run writes, what it read there (its inputs),
        and files counted as an earlier run's without a record (the report folder's figures).

    Returns
    -------
    list of str
        Sorted paths relative to ``out_dir``.
    """
    out_dir = Path(out_dir)
    recorded = recorded_files(out_dir)
    earlier = (set(OUTPUT_NAMES) if recorded is None else recorded) | set(also)
    keep = set(written) | set(kept) | {"quality.json"}
    return sorted(rel for rel in earlier - keep if (out_dir / rel).is_file())
