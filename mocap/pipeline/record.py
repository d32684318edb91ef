"""What a standalone command (``mocap triangulate``, ``mocap dynamics``) did to a trial's
``out/`` after a pipeline run, recorded in ``out/quality.json``.

``out/quality.json`` describes the run that wrote ``out/``, and its ``fingerprint`` lets the
next ``mocap run`` skip the trial as up to date. A standalone command that rewrites some of
those outputs (``markers3d.csv``, ``torques.csv`` ...) makes ``out/`` something that pipeline
did not produce, so it:

- clears the fingerprint (``"fingerprint": null``): the next ``mocap run`` of any pipeline
  runs the trial again, replacing every output;
- replaces the section of ``quality.json`` that describes the files it rewrote
  (``triangulation``, ``dynamics``), so that ``mocap report`` shows tables that match the
  files beside them;
- appends ``{"command", "options", "files"}`` to ``changed_after_run``, which ``mocap report``
  shows as a note (outputs computed from the rewritten files were not redone;
  :func:`mocap.report.write.changed_after_run_notes`).

A trial with no ``quality.json`` (no pipeline run) or an unreadable one is left alone: there
is no recorded run to contradict, and the runner never takes such a trial as up to date.
"""

from __future__ import annotations

import json
from pathlib import Path


def record_standalone(trial_dir, command: str, options: dict, files, *, section: str | None = None,
                      summary: dict | None = None) -> Path | None:
    """Record in ``trial_dir/out/quality.json`` that ``mocap COMMAND`` rewrote ``files``.

    Parameters
    ----------
    trial_dir : path-like
    command : str
        The subcommand, e.g. ``"dynamics"``.
    options : dict
        Its options as given (name -> value), e.g. ``{"robot": "sar"}``.
    files : sequence of path-like
        The files it wrote (absolute, or relative to the trial folder).
    section : str, optional
        The ``quality.json`` key the command's ``summary`` replaces (``"dynamics"``).
    summary : dict, optional

    Returns
    -------
    Path or None
        The ``quality.json`` updated, or None when there was none to update.
    """
    from mocap.io.atomic import to_jsonable, write_json_atomic

    trial_dir = Path(trial_dir)
    q = trial_dir / "out" / "quality.json"
    try:
        body = json.loads(q.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(body, dict):
        return None
    names = []
    for f in files:
        f = Path(f)
        try:
            names.append(str(f.relative_to(trial_dir)) if f.is_absolute() else str(f))
        except ValueError:
            names.append(str(f))
    if section is not None and summary is not None:
        body[section] = to_jsonable(summary)
    changes = body.get("changed_after_run")
    body["changed_after_run"] = (changes if isinstance(changes, list) else []) + [
        {"command": f"mocap {command}", "options": to_jsonable(options), "files": names}]
    body["fingerprint"] = None      # out/ no longer is what the recorded run produced
    write_json_atomic(q, body)
    return q
