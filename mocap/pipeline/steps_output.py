"""Output steps: marker exports (C3D, TRC), skill metrics and the report."""

from __future__ import annotations

import numpy as np

from mocap.core.errors import MocapValueError

from .state import TrialState


def step_export_markers(state: TrialState, *, formats=("c3d", "trc"), units="mm"):
    """Write the conditioned (filtered) marker trajectories for other tools:
    ``out/kinematics.c3d`` (measured samples with the mask of the cameras that saw them,
    filled samples with residual 0 and an empty camera mask, missing samples invalid: C3D
    conventions) and ``out/kinematics.trc`` (OpenSim). The raw triangulated trajectories go
    to ``out/markers3d.c3d`` when the trial was triangulated."""
    from mocap.io.c3d import write_c3d
    from mocap.io.markers3d import Markers3D
    from mocap.io.opensim import write_trc

    k = state.require("kinematics", "export_markers")
    unknown = [f for f in formats if f not in ("c3d", "trc")]
    if unknown:
        raise MocapValueError(f"export_markers: unknown format {unknown[0]!r}; expected 'c3d' or 'trc'")
    T, M = k.status.shape
    filtered = Markers3D(k.frames, k.time_s, k.markers, k.position_m, np.full((T, M), np.nan),
                         np.full((T, M), -1))
    out = state.cfg.out
    m = state.markers3d
    # C3D camera masks hold 7 cameras: the first 7 of the calibration's.
    masks = m.cameras_used[..., :7] if m is not None and m.cameras_used is not None else None
    if "c3d" in formats:
        from mocap.conditioning import MEASURED

        kin_masks = None if masks is None else masks & (k.status == MEASURED)[..., None]
        write_c3d(out / "kinematics.c3d", filtered, rate_hz=state.rate_hz, status=k.status, units=units,
                  camera_masks=kin_masks)
        state.outputs.append(out / "kinematics.c3d")
        if m is not None and "triangulation" in state.quality and "skipped" not in state.quality["triangulation"]:
            write_c3d(out / "markers3d.c3d", m, rate_hz=state.rate_hz, units=units, camera_masks=masks)
            state.outputs.append(out / "markers3d.c3d")
    if "trc" in formats:
        write_trc(out / "kinematics.trc", filtered, rate_hz=state.rate_hz, units=units)
        state.outputs.append(out / "kinematics.trc")


def tip_metrics(k, *, tip=None, tip_status=None, tool_markers=("T1", "T2"), marker=None, rate_hz,
                folder=None, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01) -> dict:
    """The ``metrics.json`` body: skill metrics of the RCM tip when given, else of the
    distal tool marker (or ``marker``) of the kinematics ``k``."""
    from mocap.conditioning.metrics import skill_metrics

    if marker is None and tip is not None:
        signal, st, source = tip, tip_status, "tip (RCM stage)"
    else:
        name = marker or tool_markers[-1]
        if name not in k.markers:
            raise MocapValueError(f"metrics: marker {name!r} is not in the data (it has {', '.join(k.markers)})")
        j = k.markers.index(name)
        signal, st, source = k.position_m[:, j], k.status[:, j], f"marker {name}"
    res = skill_metrics(k.time_s, signal, rate_hz=rate_hz, status=st, idle_threshold_m_s=idle_threshold_m_s,
                        peak_prominence_m_s=peak_prominence_m_s)
    return {"format": "mocap.metrics/1", "trial": str(folder), "signal": source, "definitions": "docs/metrics.md",
            **res}


def step_metrics(state: TrialState, *, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01, marker=None):
    """Skill metrics of the instrument tip (docs/metrics.md) into ``out/metrics.json``.

    Uses the RCM stage's tip when it ran, else the distal tool marker (or ``marker``)."""
    from mocap.io.atomic import write_json_atomic

    k = state.require("kinematics", "metrics")
    j = state.joints or {}
    body = tip_metrics(k, tip=j.get("tip_m"), tip_status=j.get("status"), tool_markers=state.cfg.tool_markers,
                       marker=marker, rate_hz=state.rate_hz, folder=state.cfg.folder,
                       idle_threshold_m_s=idle_threshold_m_s, peak_prominence_m_s=peak_prominence_m_s)
    write_json_atomic(state.cfg.out / "metrics.json", body)
    state.outputs.append(state.cfg.out / "metrics.json")
    state.quality["metrics"] = {k2: v for k2, v in body.items() if k2 not in ("format", "trial", "definitions")}


def metrics_from_outputs(trial_dir):
    """Write ``out/metrics.json`` from a processed trial's files (``mocap report``).

    Returns the path, or None when the trial has no kinematics.csv to measure."""
    import pandas as pd

    from mocap.conditioning import STATUS_NAMES
    from mocap.io.atomic import write_json_atomic
    from mocap.io.kinematics import read_kinematics
    from mocap.io.trial import read_trial

    cfg = read_trial(trial_dir)
    kin = cfg.out / "kinematics.csv"
    if not kin.is_file():
        return None
    k = read_kinematics(kin)
    tip = st = None
    if (cfg.out / "joints.csv").is_file():
        j = pd.read_csv(cfg.out / "joints.csv")
        tip = j[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy(float)
        st = j["status"].map({n: i for i, n in enumerate(STATUS_NAMES)}).fillna(2).to_numpy(int)
    q = cfg.out / "quality.json"
    rate = cfg.rate_hz
    if q.is_file():
        import json

        rate = json.loads(q.read_text()).get("rate_hz", rate)
    body = tip_metrics(k, tip=tip, tip_status=st, tool_markers=cfg.tool_markers, rate_hz=rate, folder=cfg.folder)
    write_json_atomic(cfg.out / "metrics.json", body)
    return cfg.out / "metrics.json"


def step_report(state: TrialState, *, formats=("png", "html")):
    """Figures and a self-contained HTML page of the trial (``out/report/``); runs after the
    stages whose outputs it shows, and writes quality.json first so the page can show it."""
    from mocap.report import write_report

    paths = write_report(state.cfg.folder, formats=tuple(formats), quality=state.quality, staged=state.cfg.out,
                         out_dir=state.cfg.out / "report")
    state.outputs += list(paths.values())


