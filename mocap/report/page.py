"""The report's self-contained HTML page: quality tables, metrics and the embedded figures."""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

import numpy as np

from .data import _bridged, _Outputs, _saturation, _status_counts, _trocar


def _num(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _f(x, digits=3, scale=1.0) -> str:
    """A value for a table cell (plain text; :func:`_table` escapes it): fixed decimals after
    ``scale`` for numbers, yes/no for booleans, '–' when absent or not finite."""
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    if isinstance(x, (int, np.integer)) and scale == 1.0:
        return str(int(x))
    if not _num(x) or not math.isfinite(float(x)):
        return "–" if x is None or _num(x) else str(x)
    return f"{float(x) * scale:.{digits}f}"


def _g(x, digits=4) -> str:
    """A number in general format (for values whose magnitude is not known in advance)."""
    if not _num(x) or not math.isfinite(float(x)):
        return _f(x)
    return f"{float(x):.{digits}g}"


def _table(headers, rows, *, cls="") -> str:
    """HTML table; cells are already-formatted strings (escaped here)."""
    head = "".join(f"<th>{html.escape(str(h))}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows)
    c = f' class="{cls}"' if cls else ""
    return f"<table{c}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _kv(rows) -> str:
    """Two-column table: quantity (with unit), value."""
    return _table(("quantity", "value"), [r for r in rows if r is not None], cls="kv")


def _d(x) -> dict:
    return x if isinstance(x, dict) else {}


def _section_summary(o: _Outputs) -> str:
    q = o.quality or {}
    pipe = _d(q.get("pipeline"))
    rows = []
    if pipe:
        rows.append(("pipeline", f"{pipe.get('name', '?')} ({Path(str(pipe.get('file', ''))).name}, "
                                 f"digest {pipe.get('digest', '?')})"))
    if o.rate_hz:
        rows.append(("sampling rate (Hz)", _g(o.rate_hz)))
    src = o.kinematics or o.markers3d
    if src is not None:
        t = np.asarray(src.time_s, float)
        rows.append(("frames", str(len(src.frames))))
        if np.isfinite(t).any():
            rows.append(("duration (s)", _f(np.nanmax(t) - np.nanmin(t), 2)))
        rows.append(("markers", ", ".join(src.markers)))
    inp = _d(q.get("input"))
    if inp.get("source"):
        rows.append(("3D input", Path(str(inp["source"])).name))
    files = sorted(p.name for p in o.out.iterdir() if p.is_file() and not p.name.startswith("."))
    rows.append(("files in out/", ", ".join(files)))
    return "<section id='summary'><h2>Summary</h2>" + _kv(rows) + "</section>"


def _skipped_stages(q) -> dict:
    """Stage -> reason for every stage that did nothing (quality.json ``skipped``)."""
    out = {str(k): str(v) for k, v in _d(q.get("skipped")).items()}
    shaft = _d(q.get("shaft"))
    if shaft.get("skipped") and "shaft_check" not in out:       # quality.json of round 1
        out["shaft_check"] = str(shaft["skipped"])
    return out


def _section_warnings(o: _Outputs, notes) -> str:
    q = o.quality or {}
    warns = [str(w) for w in q.get("warnings") or []]
    parts = ["<section id='warnings'><h2>Warnings and notes</h2>"]
    if o.quality is None:
        parts.append("<p class='warn'>No quality.json: the tables below are incomplete.</p>")
    if warns:
        parts.append(f"<p>Warnings recorded by the pipeline (<span id='n-warnings'>{len(warns)}</span>):</p>"
                     "<ul class='warn' id='warning-list'>"
                     + "".join(f"<li>{html.escape(w)}</li>" for w in warns) + "</ul>")
    elif o.quality is not None:
        parts.append("<p>The pipeline recorded no warnings (<span id='n-warnings'>0</span>).</p>")
    skipped = _skipped_stages(q)
    if skipped:
        parts.append("<p>Stages skipped, with the reason:</p>"
                     + _table(("stage", "reason"), list(skipped.items()), cls="skipped"))
    if notes:
        parts.append("<p>Report notes:</p><ul>" + "".join(f"<li>{html.escape(n)}</li>" for n in notes) + "</ul>")
    return "".join(parts) + "</section>"


def _section_calibration(o: _Outputs) -> str:
    q = o.quality or {}
    tri = _d(q.get("triangulation")) or _d(o.triangulation)
    cal = _d(q.get("calibration")) or _d(_d(o.triangulation).get("calibration_quality"))
    if not cal and not _d(tri.get("cameras")):
        why = tri.get("skipped") or "no calibration or triangulation figures (a trial that starts from 3D data)"
        return f"<section id='calibration'><h2>Calibration and triangulation</h2><p>{html.escape(str(why))}.</p></section>"
    rms_cal = _d(cal.get("rms_px"))
    cams = _d(tri.get("cameras"))
    names = list(dict.fromkeys([*rms_cal, *cams]))
    rows = []
    for n in names:
        c = _d(cams.get(n))
        rows.append((n, _f(rms_cal.get(n), 3), _f(c.get("rms_px"), 3), _f(c.get("median_px"), 3),
                     _f(c.get("n_used")), _f(c.get("n_rejected"))))
    parts = ["<section id='calibration'><h2>Calibration and triangulation</h2>",
             _table(("camera", "calibration RMS (px)", "trial reprojection RMS (px)", "trial median (px)",
                     "observations used", "rejected"), rows)]
    opts = _d(tri.get("options"))
    parts.append(_kv([
        ("control points rebuilt, RMS (mm)", _f(cal.get("reconstruction_rms_m"), 2, 1e3)),
        ("leave-one-out, RMS (mm)", _f(cal.get("leave_one_out_rms_m"), 2, 1e3)),
        ("samples triangulated (%)", _f(tri.get("reconstructed_share"), 1, 100.0)),
        ("triangulation weighting", str(opts.get("weighting", "–"))),
        ("outlier rejection", _f(opts.get("reject_outliers")) + (
            f", threshold {_f(opts.get('outlier_threshold_px'), 2)} px" if _num(opts.get("outlier_threshold_px"))
            else "")) if opts else None,
        ("calibration file", Path(str(cal.get("file") or tri.get("calibration"))).name)
        if (cal.get("file") or tri.get("calibration")) else None,
    ]))
    return "".join(parts) + "</section>"


def _section_markers(o: _Outputs) -> str:
    q = o.quality or {}
    tri_m = _d((_d(q.get("triangulation")) or _d(o.triangulation)).get("markers"))
    gaps = _d(_d(q.get("gaps")).get("markers"))
    counted = _status_counts(o)
    counts = counted[1] if counted else {}
    names = list(dict.fromkeys([*(counted[0] if counted else ()), *tri_m, *gaps]))
    if not names:
        return ""
    rows = []
    for n in names:
        t, g, c = _d(tri_m.get(n)), _d(gaps.get(n)), _d(counts.get(n))
        frames = c.get("frames") or 0
        share = (lambda key: _f(100.0 * c[key] / frames, 1)) if frames else (lambda key: "–")
        rows.append((n, _f(t.get("reconstructed_share"), 1, 100.0), _f(t.get("median_residual_px"), 3),
                     _f(c.get("filled")), share("filled"), _f(c.get("missing")), share("missing"),
                     _f(g.get("n_gaps")), _f(g.get("n_gaps_filled")), _f(g.get("longest_gap_s"), 2)))
    total = [sum(_d(counts.get(n)).get(k, 0) for n in names) for k in ("filled", "missing")]
    what = "kinematics.csv" if o.kinematics is not None else "markers3d.csv"
    heads = ["marker", "triangulated (%)", "median residual (px)", "filled samples", "filled (%)",
             "missing samples", "missing (%)", "gaps", "gaps filled", "longest gap (s)"]
    n_pose = sum(_d(counts.get(n)).get("reconstructed", 0) for n in names)
    pose = ""
    if n_pose:       # the reconstruct stage's samples: a column only when there are some
        heads.insert(3, "from the tool's pose")
        rows = [r[:3] + (_f(_d(counts.get(r[0])).get("reconstructed")),) + r[3:] for r in rows]
        pose = (f" <span id='n-pose'>{n_pose}</span> samples were placed from the tool's pose and the trocar "
                "(status reconstructed).")
    return ("<section id='markers'><h2>Markers: triangulation, reconstruction and gaps</h2>"
            f"<p>Sample counts by status in {what}, the samples the figures draw: <span id='n-filled'>{total[0]}"
            f"</span> filled and <span id='n-missing'>{total[1]}</span> missing in all.{pose} Gaps are those of "
            "the 3D input before filling.</p>"
            + _table(tuple(heads), rows, cls="markers") + "</section>")


def _stage_params(q, stage) -> dict:
    for p in q.get("parameters") or []:
        if isinstance(p, dict) and p.get("stage") == stage:
            return _d(p.get("parameters"))
    return {}


_LOWPASS_LABELS = {
    "type": ("filter", None), "cutoff_hz": ("cut-off (Hz)", 2), "order_per_pass": ("order per pass", None),
    "passes": ("passes", None), "effective_order": ("effective order", None),
    "dual_pass_correction": ("dual-pass correction", None), "short_segments": ("short segments", None),
    "n_samples_dropped": ("samples dropped (too-short segments)", None),
}


def _section_filter(o: _Outputs) -> str:
    q = o.quality or {}
    lp, fill, der = _d(q.get("lowpass")), _stage_params(q, "fill"), _d(q.get("derivatives"))
    if not (lp or fill or der):
        return ""
    rows = [("longest gap filled (s)", _f(fill.get("max_gap_s"), 3)) if "max_gap_s" in fill else None,
            ("gap-filling polynomial order", _f(fill.get("order"))) if "order" in fill else None,
            ("gap-filling neighbours per side", _f(fill.get("neighbours"))) if fill.get("neighbours") else None]
    for key, value in lp.items():
        label, digits = _LOWPASS_LABELS.get(key, (key.replace("_", " "), 3))
        if isinstance(value, (dict, list)):
            value = json.dumps(value)
        rows.append((f"low-pass {label}", _f(value, digits) if digits is not None and _num(value) else _f(value)))
    for key, value in der.items():
        rows.append((f"derivatives: {key.replace('_', ' ')}", str(value)))
    return "<section id='filter'><h2>Gap filling, filter and derivatives</h2>" + _kv(rows) + "</section>"


def _section_shaft(o: _Outputs) -> str:
    sh = _d((o.quality or {}).get("shaft"))
    variants = [(k, _d(sh.get(k))) for k in ("raw", "filtered", "filtered_incl_filled") if _d(sh.get(k))]
    if not variants:
        msg = sh.get("skipped") if sh else None
        return ("<section id='shaft'><h2>Rigid shaft</h2><p>Skipped: " + html.escape(str(msg)) + "</p></section>") if msg else ""
    labels = {"raw": "raw (triangulated)", "filtered": "filtered, measured frames",
              "filtered_incl_filled": "filtered, measured + filled frames"}
    rows = [(labels[k], _f(v.get("mean_m"), 2, 1e3), _f(v.get("sd_m"), 3, 1e3), _f(v.get("max_abs_dev_m"), 3, 1e3),
             _f(v.get("n_frames"))) for k, v in variants]
    mk = " – ".join(map(str, sh.get("markers") or []))
    return ("<section id='shaft'><h2>Rigid shaft</h2>"
            f"<p>Distance between the tool markers {html.escape(mk)}; a rigid shaft keeps it constant.</p>"
            + _table(("data", "mean (mm)", "SD (mm)", "max |deviation| (mm)", "frames"), rows) + "</section>")


def _section_rcm(o: _Outputs) -> str:
    rcm = _d((o.quality or {}).get("rcm"))
    if not rcm:
        skipped = _skipped_stages(o.quality or {}).get("rcm")
        why = ("no RCM figures in quality.json" if o.joints is None else "quality.json has no rcm section")
        why = html.escape(f"The RCM stage skipped: {skipped}." if skipped else
                          f"{why[0].upper()}{why[1:]} (this trial's pipeline has no RCM stage).")
        return f"<section id='rcm'><h2>RCM and trocar</h2><p>{why}</p></section>"
    parts = ["<section id='rcm'><h2>RCM and trocar</h2>"]
    tr = _trocar(o)
    if tr is not None:
        parts.append("<h3>Trocar (calibration frame)</h3>"
                     + _table(("x (m)", "y (m)", "z (m)", "source"),
                              [[*(f"{v:.4f}" for v in tr), str(rcm.get("trocar_source", "–"))]], cls="trocar"))
    parts.append(_kv([
        ("tip offset from the distal marker (m)", _f(rcm.get("tip_offset_m"), 4)),
        ("RCM miss distance, RMS (mm)", _f(rcm.get("miss_rms_m"), 3, 1e3)),
        ("RCM miss distance, max (mm)", _f(rcm.get("miss_max_m"), 3, 1e3)),
        ("frames near singular", _f(rcm.get("n_near_singular"))),
        ("RCM frame (axes in the calibration frame)", _frame_line(rcm)),
        ("tip velocity eq 6 vs finite differences, RMS (m/s)", _g(rcm.get("tip_velocity_eq6_vs_fd_rms_m_s")))
        if "tip_velocity_eq6_vs_fd_rms_m_s" in rcm else None,
    ]))
    est = _d(rcm.get("trocar_estimate"))
    if est:
        parts.append("<h3>Trocar estimate: conditioning and excursion</h3>" + _kv([
            ("condition number", _f(est.get("condition_number"), 2)),
            ("smallest eigenvalue λmin", _g(est.get("lambda_min"))),
            ("shaft excursion (°)", _f(est.get("excursion_deg"), 1)),
            ("along-axis SD factor", _g(est.get("along_axis_sd_factor"), 3)),
            ("RMS distance of the shaft lines (mm)", _f(est.get("rms_miss_m"), 3, 1e3)),
            ("closest point, unconstrained (m)", ", ".join(f"{v:.4f}" for v in est["closest_point_m"]))
            if isinstance(est.get("closest_point_m"), list) and all(_num(v) for v in est["closest_point_m"]) else None,
            ("frames used", _f(est.get("n_frames"))),
            ("iterations, converged", f"{_f(est.get('n_iter'))}, {_f(est.get('converged'))}"),
        ]))
    drift = _d(rcm.get("trocar_drift"))
    if drift:
        rate = drift.get("drift_rate_m_s")
        parts.append("<h3>Trocar drift</h3>" + _kv([
            ("window (s)", _f(drift.get("window_s"), 1)),
            ("max deviation from the whole-trial trocar (mm)", _f(drift.get("max_deviation_m"), 3, 1e3)),
            ("RMS deviation (mm)", _f(drift.get("rms_deviation_m"), 3, 1e3)),
            ("drift rate x, y, z (mm/s)", ", ".join(_f(v, 4, 1e3) for v in rate)) if isinstance(rate, list) else None,
            ("windows (failed)", f"{_f(drift.get('n_windows'))} ({_f(drift.get('n_failed'))})"),
        ]))
    ws = _d(rcm.get("workspace"))
    ranges = _d(ws.get("ranges"))
    if ranges:
        rows = [(k, *(_g(v, 4) for v in r)) for k, r in ranges.items() if isinstance(r, list) and len(r) == 2]
        parts.append("<h3>Joint workspace</h3>" + _table(("joint", "min", "max"), rows))
        if _num(ws.get("volume_m3")):
            parts.append(f"<p>Workspace volume: {_f(ws['volume_m3'], 2, 1e6)} cm³.</p>")
    rot = rcm.get("frame_rotation")
    if isinstance(rot, list) and len(rot) == 3:
        parts.append("<h3>RCM frame (columns: its axes in the calibration frame)</h3>"
                     + _table(("", "x_rcm", "y_rcm", "z_rcm"),
                              [[a, *(_f(v, 4) for v in row)] for a, row in zip("xyz", rot)]))
    return "".join(parts) + "</section>"


#: What each ``rcm.frame_source`` of quality.json means, for the report.
_FRAME_SOURCES = {
    "session": "session.toml", "trial": "trial.toml", "pipeline": "the pipeline file",
    "default": "the default: no session.toml or trial.toml states one",
    "data": "fitted to this trial's shaft directions",
}


def _frame_line(rcm) -> str:
    """One line: where the RCM axes come from, x_C and z_C, and for a data frame its standard error."""
    src = str(rcm.get("frame_source", "–"))
    line = f"{src} ({_FRAME_SOURCES[src]})" if src in _FRAME_SOURCES else src
    rot = rcm.get("frame_rotation")
    if isinstance(rot, list) and len(rot) == 3 and all(isinstance(r, list) and len(r) == 3 for r in rot):
        col = [[r[i] for r in rot] for i in (0, 2)]
        if all(_num(v) for c in col for v in c):
            line += "; x_C = (" + ", ".join(f"{v:.3f}" for v in col[0]) + "), z_C = (" + \
                ", ".join(f"{v:.3f}" for v in col[1]) + ")"
    data = _d(rcm.get("frame_data"))
    if _num(data.get("sd_deg")):
        poor = _num(data.get("threshold_deg")) and data["sd_deg"] > data["threshold_deg"]
        line += f"; standard error {data['sd_deg']:.1f}°" + (" (poorly determined)" if poor else "")
    return line


def _ratio(value, limit) -> str:
    return f"{100.0 * value / limit:.0f}" if _num(value) and _num(limit) and limit > 0 and math.isfinite(limit) else "–"


def _section_dynamics(o: _Outputs) -> str:
    dyn = _d((o.quality or {}).get("dynamics"))
    if not dyn:
        return ""
    parts = ["<section id='dynamics'><h2>Dynamics: loads and drives against their ratings</h2>"]
    tq = _d(dyn.get("torques"))
    if tq:
        rows = []
        for j, v in tq.items():
            v = _d(v)
            unit = "N·m" if "peak_nm" in v else "N"
            sfx = "nm" if unit == "N·m" else "n"
            rows.append((j, unit, _g(v.get(f"peak_{sfx}")), _g(v.get(f"rms_{sfx}")), _g(v.get(f"peak_gravity_{sfx}")),
                         _f(v.get("time_of_peak_s"), 2)))
        parts.append("<h3>Joint loads (inverse dynamics)</h3>"
                     + _table(("joint", "unit", "peak", "RMS", "peak, gravity only", "time of peak (s)"), rows))
    drives, ratings, sat = _d(dyn.get("drives")), _d(dyn.get("ratings")), _saturation(o)
    if drives:
        rows = []
        for j, d in drives.items():
            d, r = _d(d), _d(ratings.get(j))
            n_sat, n = sat.get(j, (None, None))
            share = d.get("saturated_fraction")
            rows.append((j, f"{_g(d.get('peak_voltage_demand_v'))} / {_g(d.get('voltage_rating_v'))}",
                         _f(n_sat), _f(share, 2, 100.0),
                         f"{_g(d.get('peak_torque_nm'))} / {_g(r.get('peak_torque_nm'))}",
                         f"{_g(d.get('rms_torque_nm'))} / {_g(r.get('continuous_torque_nm'))}",
                         f"{_g(d.get('peak_speed_rad_s'))} / {_g(r.get('max_speed_rad_s'))}",
                         _ratio(d.get("peak_speed_rad_s"), r.get("max_speed_rad_s")),
                         f"{_g(d.get('peak_current_a'))} / {_g(r.get('peak_current_a'))}",
                         ", ".join(d.get("exceeded") or []) or "none"))
        parts.append("<h3>Drives (motor side): run against rating</h3>"
                     + _table(("joint", "peak voltage demand / rating (V)", "saturated samples", "saturated (%)",
                               "peak torque / rating (N·m)", "RMS torque / continuous rating (N·m)",
                               "peak speed / rating (rad/s)", "peak speed (% of rating)",
                               "peak current / rating (A)", "ratings exceeded"), rows, cls="drives"))
    msgs = [str(m) for m in dyn.get("exceeded") or []]
    parts.append("<p class='warn'>" + html.escape("; ".join(msgs)) + ".</p>" if msgs
                 else "<p>Every drive stays within its ratings.</p>")
    br = _bridged(o)
    parts.append(_kv([
        ("robot configuration", Path(str(dyn.get("robot_config", "–"))).name),
        ("mode, integrator", f"{dyn.get('mode', '–')}, {dyn.get('method', '–')}"),
        ("frames simulated", _f(dyn.get("n_frames"))),
        ("frames bridged (cubic spline across gaps)", _f(br[0] if br else dyn.get("bridged_frames"))),
        ("frames trimmed at the ends", _f(dyn.get("trimmed_frames"))),
    ]))
    return "".join(parts) + "</section>"


_METRIC_UNITS = (("_m_s", "m/s"), ("_hz", "Hz"), ("_m3", "m³"), ("_s", "s"), ("_m", "m"))


def _metric_label(key):
    for sfx, u in _METRIC_UNITS:
        if key.endswith(sfx):
            return key[: -len(sfx)].replace("_", " "), u
    return key.replace("_", " "), "–"


def _section_metrics(o: _Outputs) -> str:
    m = o.metrics
    if m is None:
        why = _skipped_stages(o.quality or {}).get("metrics")
        return (f"<section id='metrics'><h2>Skill metrics</h2><p>Not computed: {html.escape(why)}.</p></section>"
                if why else "")
    sig = f" of the {html.escape(str(m['signal']))}" if m.get("signal") else ""
    ref = f" Definitions: {html.escape(str(m['definitions']))}." if m.get("definitions") else ""
    keys = [k for k, v in m.items() if k not in ("format", "trial", "definitions", "signal", "raw_and_corrected")
            and not isinstance(v, (dict, list))]
    per = {str(n): _d(v) for n, v in _d(m.get("markers")).items()}
    corrected = "path_length_corrected_m" in m

    def label(k):
        name, unit = _metric_label(k)
        if k in ("path_length_m", "mean_speed_m_s"):
            name += " (raw, noise included)"
        elif "_corrected" in k:
            name = name.replace(" corrected", " (bias-corrected)")
        return name, unit

    rows = [(*label(k), _g(m[k], 4) if _num(m[k]) else _f(m[k]),
             *(_g(v.get(k), 4) if _num(v.get(k)) else _f(v.get(k)) for v in per.values())) for k in keys]
    if corrected:
        ref += (" Path length and mean speed are given twice: raw, as measured (noise lengthens them), and "
                "bias-corrected, the raw value minus the expected excess the noise adds (noise bias), with an SD "
                "that includes the correction's own uncertainty (docs/uncertainty.md §6). Compare trials with "
                "the corrected values.")
    elif "path_length_m" in m or "mean_speed_m_s" in m:
        ref += (" Path length and mean speed are raw, as measured: the noise lengthens them, and no "
                "bias-corrected values were computed (they need the uncertainty, docs/uncertainty.md §6).")
    head = ("metric", "unit", str(m.get("signal", "value")), *(f"marker {n}" for n in per))
    return (f"<section id='metrics'><h2>Skill metrics</h2><p>From metrics.json{sig}.{ref}</p>"
            + _table(head, rows) + "</section>")


def _section_parameters(o: _Outputs) -> str:
    params = (o.quality or {}).get("parameters") or []
    rows = []
    for p in params:
        if not isinstance(p, dict):
            continue
        src = _d(p.get("sources"))
        text = "; ".join(f"{k} = {json.dumps(v)}" + (f" ({src[k]})" if k in src else "")
                         for k, v in _d(p.get("parameters")).items())
        rows.append((str(p.get("stage", "?")), text or "–"))
    if not rows:
        return ""
    return ("<section id='parameters'><h2>Pipeline stages and parameters</h2>"
            + _table(("stage", "parameters (source)"), rows) + "</section>")


_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;max-width:1250px;
padding:0 1em;color:#222;line-height:1.4}
h1{border-bottom:2px solid #1f77b4;padding-bottom:.2em}h2{margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:right}th{background:#f2f4f7}
td:first-child,th:first-child{text-align:left}table.kv td:last-child,table.kv th:last-child{text-align:left}
.warn{color:#a40000}figure{margin:1.5em 0}figure img{max-width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:.92em;color:#444}nav a{margin-right:.8em}pre{background:#f7f7f7;padding:.6em;overflow:auto;
font-size:.8em}
.verdict{font-size:1.1em;padding:.3em .6em;border-left:6px solid #999}.verdict p{margin:.2em 0}
.verdict-ok{border-color:#2ca02c}.verdict-doubtful{border-color:#d62728;background:#fff3f3}
"""


# Sets data-images-loaded / data-images-total on <body> once the page has loaded (for checks in a browser).
_SCRIPT = """
window.addEventListener("load", function () {
  var imgs = document.images, n = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) { n++; } }
  document.body.dataset.imagesLoaded = String(n);
  document.body.dataset.imagesTotal = String(imgs.length);
});
"""


def _page(o: _Outputs, figures, skipped, notes) -> str:
    from mocap import __version__

    name = o.trial_dir.resolve().name
    figs = []
    for i, (fname, (png, caption)) in enumerate(figures.items(), 1):
        w, h = _png_size(png)
        data = base64.b64encode(png).decode("ascii")
        figs.append(f"<figure id='fig-{fname}'><img src=\"data:image/png;base64,{data}\" width='{w}' height='{h}' "
                    f"alt='{html.escape(fname)} figure'><figcaption><b>Figure {i} ({fname}.png).</b> "
                    f"{html.escape(caption)}</figcaption></figure>")
    if skipped:
        figs.append("<p>Figures not drawn:</p><ul>" + "".join(
            f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in skipped.items()) + "</ul>")
    sections = [
        _section_summary(o), _section_warnings(o, notes), _section_calibration(o), _section_markers(o),
        _section_filter(o), _section_shaft(o), _section_rcm(o), _section_dynamics(o), _section_metrics(o),
        "<section id='figures'><h2>Figures</h2>" + "".join(figs) + "</section>", _section_parameters(o),
    ]
    nav = "".join(f"<a href='#{s}'>{s}</a>" for s in ("summary", "warnings", "calibration", "markers", "filter",
                                                       "shaft", "rcm", "dynamics", "metrics", "figures",
                                                       "parameters")
                  if f"id='{s}'" in "".join(sections))
    raw = ""
    if o.quality is not None:
        raw = ("<details><summary>quality.json, in full</summary><pre>"
               + html.escape(json.dumps(o.quality, indent=1)) + "</pre></details>")
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>mocap report: {html.escape(name)}</title><style>{_CSS}</style>"
            f"<script>{_SCRIPT}</script></head>\n<body>"
            f"{_verdict_line(o.quality)}<h1>Trial report: {html.escape(name)}</h1>"
            f"<p>Written by mocap {html.escape(__version__)} from the files in <code>{html.escape(name)}/out/</code>. "
            "Data are SI (m, s, rad); the tables show small lengths in mm where the header says so.</p>"
            f"<nav>{nav}</nav>\n" + "\n".join(s for s in sections if s) + raw + "\n</body></html>\n")


def _verdict_line(q) -> str:
    """The page's first line: the trial's verdict (quality.json ``verdict``) and its reasons."""
    q = _d(q)
    verdict = q.get("verdict")
    if verdict not in ("ok", "doubtful", "failed"):
        text = ("no quality.json" if not q else
                "not recorded (quality.json of an earlier mocap version: run the pipeline again)")
        return f"<p id='verdict' class='verdict'>Verdict: {html.escape(text)}</p>"
    reasons = [str(r) for r in q.get("verdict_reasons") or []]
    if not reasons:
        return ("<p id='verdict' class='verdict verdict-ok'>Verdict: <b>ok</b> (no rule of docs/formats.md "
                "\"The verdict\" broken)</p>")
    items = "".join(f"<li>{html.escape(r)}</li>" for r in reasons)
    return (f"<div id='verdict' class='verdict verdict-{html.escape(verdict)}'><p>Verdict: <b>{html.escape(verdict)}"
            f"</b>: {html.escape(reasons[0])}" + (f" (and {len(reasons) - 1} more)" if len(reasons) > 1 else "")
            + f"</p><ul id='verdict-reasons'>{items}</ul></div>")


def _png_size(png: bytes) -> tuple[int, int]:
    """(width, height) in pixels from a PNG's IHDR chunk."""
    return int.from_bytes(png[16:20], "big"), int.from_bytes(png[20:24], "big")
