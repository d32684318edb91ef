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


def _marker_signal(k, name, where):
    if name not in k.markers:
        from mocap.core.hints import did_you_mean

        listed = ", ".join(k.markers[:12]) + (" ..." if len(k.markers) > 12 else "")
        raise MocapValueError(f"{where}: marker {name!r} is not in the data{did_you_mean(name, k.markers)} "
                              f"(it has {listed})")
    j = k.markers.index(name)
    return k.position_m[:, j], k.status[:, j]


def tip_metrics(k, *, tip=None, tip_status=None, tool_markers=("T1", "T2"), marker=None, markers=None, rate_hz,
                folder=None, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01, where="metrics"):
    """The ``metrics.json`` body, or None when there is nothing to measure.

    The top level holds the metrics of one signal: ``marker`` when given, else the RCM tip
    when given, else the distal tool marker when the data has it, else the first of
    ``markers``. With
    ``markers`` (any marker names of the data), ``"markers"`` holds the metrics of each.
    Returns None when no signal applies (a trial without tool markers and no named marker).
    """
    from mocap.conditioning.metrics import skill_metrics

    def measure(x, st):
        return skill_metrics(k.time_s, x, rate_hz=rate_hz, status=st, idle_threshold_m_s=idle_threshold_m_s,
                             peak_prominence_m_s=peak_prominence_m_s)

    per_marker = {name: measure(*_marker_signal(k, name, where)) for name in (markers or ())}
    if marker:
        res, source = measure(*_marker_signal(k, marker, where)), f"marker {marker}"
    elif tip is not None:
        res, source = measure(tip, tip_status), "tip (RCM stage)"
    elif tool_markers and tool_markers[-1] in k.markers:
        res, source = measure(*_marker_signal(k, tool_markers[-1], where)), f"marker {tool_markers[-1]}"
    elif markers:
        res, source = per_marker[markers[0]], f"marker {markers[0]}"
    else:
        return None
    body = {"format": "mocap.metrics/1", "trial": str(folder), "signal": source, "definitions": "docs/metrics.md",
            **res}
    if markers:
        body["markers"] = per_marker
    return body


def step_metrics(state: TrialState, *, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01, marker=None,
                 markers=None):
    """Skill metrics (docs/metrics.md) into ``out/metrics.json``.

    Of the RCM stage's tip when it ran, else of the distal tool marker; ``markers = [...]``
    (pipeline file, or trial.toml ``[metrics] markers``) adds the metrics of any named
    markers, and ``marker`` measures one named marker instead of the tip. A trial without
    tool markers and without named markers skips this stage, with the reason in
    quality.json ``skipped``."""
    from mocap.io.atomic import write_json_atomic

    k = state.require("kinematics", "metrics")
    if markers is not None and (isinstance(markers, str) or not all(isinstance(n, str) for n in markers)):
        raise MocapValueError(f"metrics: markers must be a list of marker names, got {markers!r}")
    j = state.joints or {}
    tool = state.tool_markers_for("metrics") or ()     # records a skip reason, replaced below if needed
    state.skipped.pop("metrics", None)
    body = tip_metrics(k, tip=j.get("tip_m"), tip_status=j.get("status"), tool_markers=tool,
                       marker=marker, markers=markers, rate_hz=state.rate_hz, folder=state.cfg.folder,
                       idle_threshold_m_s=idle_threshold_m_s, peak_prominence_m_s=peak_prominence_m_s)
    if body is None:
        state.skip("metrics", "no signal to measure: the data has no tool markers (trial.toml [tool] markers, "
                              "default T1, T2) and no marker is named (metrics stage `markers = [...]` or "
                              "trial.toml [metrics] markers)")
        return
    if body["signal"] == "tip (RCM stage)":
        body = _with_sds(body, state, j.get("status"))
    write_json_atomic(state.cfg.out / "metrics.json", body)
    state.outputs.append(state.cfg.out / "metrics.json")
    state.quality["metrics"] = {k2: v for k2, v in body.items() if k2 not in ("format", "trial", "definitions")}


def _with_sds(body, state, tip_status) -> dict:
    """``path_length_sd_m``, ``path_length_noise_bias_m``, ``path_length_corrected_m``,
    ``path_length_corrected_sd_m`` after ``path_length_m`` (the same four after ``mean_speed_m_s``)
    and the note ``raw_and_corrected`` before them, when the uncertainty is on."""
    from .steps_uncertainty import metric_sds

    sds = metric_sds(state, tip_status, body)
    out = {}
    for key, value in body.items():
        if key == "path_length_m" and "path_length_corrected_m" in sds:
            out["raw_and_corrected"] = CORRECTED_NOTE
        out[key] = value
        for extra in {"path_length_m": ("path_length_sd_m", "path_length_noise_bias_m", "path_length_corrected_m",
                                        "path_length_corrected_sd_m"),
                      "mean_speed_m_s": ("mean_speed_sd_m_s", "mean_speed_noise_bias_m_s", "mean_speed_corrected_m_s",
                                         "mean_speed_corrected_sd_m_s")}.get(key, ()):
            if extra in sds:
                out[extra] = sds[extra]
    return out


#: metrics.json ``raw_and_corrected``: which of the path-length and mean-speed entries is which.
CORRECTED_NOTE = ("path_length_m and mean_speed_m_s are raw (as measured, noise included; their _sd the first-order "
                  "SD); the _noise_bias entries are the expected excess the noise adds; the _corrected entries are "
                  "raw minus that excess, with an SD that includes the correction's own uncertainty "
                  "(docs/uncertainty.md section 6)")


def metrics_from_outputs(trial_dir):
    """Write ``out/metrics.json`` from a processed trial's files (``mocap report``).

    Returns the path, or None when the trial has no kinematics.csv to measure."""
    from mocap.conditioning import STATUS_NAMES
    from mocap.io.atomic import write_json_atomic
    from mocap.io.kinematics import read_kinematics
    from mocap.io.results import read_joints
    from mocap.io.trial import read_trial

    cfg = read_trial(trial_dir)
    kin = cfg.out / "kinematics.csv"
    if not kin.is_file():
        return None
    k = read_kinematics(kin)
    tip = st = None
    if (cfg.out / "joints.csv").is_file():
        j = read_joints(cfg.out / "joints.csv").to_dataframe()
        tip = j[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy(float)
        st = j["status"].map({n: i for i, n in enumerate(STATUS_NAMES)}).fillna(2).to_numpy(int)
    q = cfg.out / "quality.json"
    rate = cfg.rate_hz
    if q.is_file():
        import json

        rate = json.loads(q.read_text()).get("rate_hz", rate)
    named = (cfg.raw.get("metrics") or {}).get("markers") if isinstance(cfg.raw.get("metrics"), dict) else None
    if named is not None:     # the pipeline's check of [metrics] markers, for `mocap report` too
        from mocap.core.params import STEP_PARAMETERS, check_value

        named = list(check_value(named, STEP_PARAMETERS["metrics"]["markers"], cfg.folder / "trial.toml",
                                 "metrics.markers"))
    body = tip_metrics(k, tip=tip, tip_status=st, tool_markers=cfg.tool_markers, markers=named, rate_hz=rate,
                       folder=cfg.folder)
    if body is None:
        return None
    write_json_atomic(cfg.out / "metrics.json", body)
    return cfg.out / "metrics.json"


def step_report(state: TrialState, *, formats=("png", "html"), figure_process="auto"):
    """Figures and a self-contained HTML page of the trial (``out/report/``); runs after the
    stages whose outputs it shows, and writes quality.json first so the page can show it.

    ``figure_process`` ("auto", true or false): draw the figures in a second process while
    the stages before this one run (:mod:`mocap.pipeline.figures_ahead`; "auto": where a
    core is free). The page and figures are the same either way."""
    from mocap.report import write_report

    from .figures_ahead import report_inputs

    # The page shows every warning and skipped stage of the run so far (quality.json gets
    # the same lists once the last stage has run).
    quality, preloaded = report_inputs(state)
    paths = write_report(state.cfg.folder, formats=tuple(formats), quality=quality, staged=state.cfg.out,
                         out_dir=state.cfg.out / "report", preloaded=preloaded, ahead=state.figures_ahead,
                         readable=state.read_from_out)
    state.outputs += list(paths.values())


