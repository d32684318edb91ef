"""The study's self-contained HTML page (``mocap study``): tables and figures as data: URIs.

It draws from the study's summary (study.json's body) and the torque–speed cloud the study
kept (a bounded subsample of every joint's operating points), never from the trials' files.
"""

from __future__ import annotations

import base64
import html
import io
import math

import numpy as np

from .page import _CSS, _SCRIPT, _g, _table

COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#e377c2", "#7f7f7f")


def _figure(w, h, rows=1, cols=1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    return fig, axes


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _img(data, alt, caption, n) -> str:
    return (f"<figure><img src=\"data:image/png;base64,{data}\" alt='{html.escape(alt)}'>"
            f"<figcaption><b>Figure {n}.</b> {html.escape(caption)}</figcaption></figure>")


def _cloud_figure(joint, jp, cloud, peaks, candidates, units) -> str:
    from mocap.study.sizing import joint_side_envelope

    fig, ax = _figure(10.5, 4.6)
    ax = ax[0, 0]
    pts = cloud[joint]
    if pts.shape[0]:
        ax.scatter(pts[:, 1], pts[:, 2], s=2, c="#555555", alpha=0.35, linewidths=0, label="operating points")
    if peaks[joint]:
        pk = np.asarray(peaks[joint])
        ax.scatter(pk[:, 0], pk[:, 1], s=14, c="k", marker="x", label="each trial's extremes")
    xmax = max(float(pts[:, 1].max()) if pts.shape[0] else 0.0, 1e-9)
    ymax = max(float(pts[:, 2].max()) if pts.shape[0] else 0.0, 1e-9)
    drives = [("robot file", jp.drive)] + [(c.name, c.drive) for c in candidates]
    for k, (name, drive) in enumerate(drives):
        color = COLORS[k % len(COLORS)]
        env = joint_side_envelope(drive, np.linspace(0, 1, 2))
        xs = np.linspace(0, min(env["max_speed"], 3 * xmax), 200)
        env = joint_side_envelope(drive, xs)
        top = np.minimum(env["peak"], env["voltage"])
        ax.plot(xs, top, color=color, lw=1.5, label=f"{name}: peak and voltage")
        ax.plot(xs, np.minimum(env["continuous"], env["voltage"]), color=color, lw=1, ls="--",
                label=f"{name}: continuous")
        if env["max_speed"] <= 3 * xmax:
            ax.axvline(env["max_speed"], color=color, lw=1, ls=":")
    conts = [joint_side_envelope(d, np.zeros(1))["continuous"][0] for _, d in drives]
    ax.set_xlim(0, 1.3 * xmax)
    ax.set_ylim(0, max(1.3 * ymax, min(1.15 * max(conts), 4 * ymax)))
    ax.set_xlabel(f"|{joint} rate| ({units['velocity']})")
    ax.set_ylabel(f"|{joint} load| ({units['load']})")
    ax.set_title(f"{joint}: joint load against rate, every trial")
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.subplots_adjust(left=0.09, right=0.62, top=0.92, bottom=0.12)
    return _png(fig)


def _groups_figure(body) -> str | None:
    groups = body["groups"]
    names = list(groups) or ["study"]
    scopes = groups if groups else {"study": body}
    joints = list(body["joints"])
    qs = ("velocity", "acceleration", "load", "power")
    fig, axes = _figure(2.6 * len(qs), 2.1 * len(joints), len(joints), len(qs))
    for r, j in enumerate(joints):
        for c, q in enumerate(qs):
            ax = axes[r, c]
            for k, g in enumerate(names):
                e = scopes[g]["joints"][j][q]
                vals = [e.get("p50"), e.get("p95"), e.get("p99"), e.get("max")]
                if any(v is None for v in vals):
                    continue
                ax.plot([k, k], [vals[0], vals[3]], color=COLORS[k % len(COLORS)], lw=1)
                ax.scatter([k] * 4, vals, c=COLORS[k % len(COLORS)], marker="_", s=200)
                ax.scatter([k], [vals[1]], c=COLORS[k % len(COLORS)], marker="o", s=14)
            ax.set_xticks(range(len(names)))
            ax.set_xticklabels(names, fontsize="x-small", rotation=30 if len(names) > 3 else 0)
            ax.set_title(f"{j} |{q}| ({body['joints'][j]['units'][q]})", fontsize="small")
            ax.tick_params(labelsize="x-small")
    fig.subplots_adjust(left=0.06, right=0.98, top=0.93, bottom=0.08, hspace=0.6, wspace=0.35)
    return _png(fig)


def _ranges_figure(body) -> str:
    joints = list(body["joints"])
    fig, axes = _figure(7.5, 0.9 + 0.8 * len(joints), len(joints), 1)
    for r, j in enumerate(joints):
        ax = axes[r, 0]
        rg = body["joints"][j]["range"]
        lo, hi = rg["lower_limit"], rg["upper_limit"]
        ax.barh([0], [hi - lo], left=[lo], color="#dddddd", height=0.6, label="limits")
        if rg["min"] is not None:
            ax.barh([0], [rg["max"] - rg["min"]], left=[rg["min"]], color=COLORS[r % len(COLORS)], height=0.35,
                    label="range used")
        pos = body["joints"][j]["position"]
        ax.set_yticks([])
        ax.set_ylabel(j, rotation=0, ha="right", va="center")
        pad = 0.05 * (hi - lo)
        ax.set_xlim(min(lo, rg["min"] if rg["min"] is not None else lo) - pad,
                    max(hi, rg["max"] if rg["max"] is not None else hi) + pad)
        ax.set_xlabel(body["joints"][j]["units"]["position"], fontsize="small")
        if pos.get("p50") is not None:
            ax.axvline(pos["p50"], color="k", lw=1, ls=":")
        ax.tick_params(labelsize="x-small")
    axes[0, 0].legend(fontsize="x-small", loc="upper right")
    fig.subplots_adjust(left=0.1, right=0.97, top=0.95, bottom=0.12, hspace=1.2)
    return _png(fig)


def _envelope_table(body) -> str:
    rows = []
    for j, e in body["joints"].items():
        for q in ("position", "velocity", "acceleration", "load", "power"):
            x = e[q]
            sd = f" ± {_g(x['max_sd'], 3)}" if x.get("max_sd") is not None else ""
            rows.append([j, q + ("" if q == "position" else " (abs)"), e["units"][q], _g(x["p50"]), _g(x["p95"]),
                         _g(x["p99"]), _g(x["max"]) + sd, x["max_trial"] or "–", _g(x["max_time_s"])])
    return _table(("joint", "quantity", "unit", "p50", "p95", "p99", "max (± SD at the peak)", "max in trial",
                   "at time (s)"), rows)


def _sizing_section(body) -> str:
    out = []
    for j, s in body["sizing"].items():
        rows = []
        for c in [{"name": "robot file's drive", "mass_kg": None, **s["robot_drive"]}] + s["candidates"]:
            m = c["margins"]
            f = c["figures"]
            rows.append([c["name"], _g(c["mass_kg"]), "pass" if c["pass"] else "FAIL: " + ", ".join(c["fails"]),
                         *(f"{_g(f[k]['value'])} / {_g(f[k]['rating'])} ({_g(100 * m[k], 3) if m[k] is not None and math.isfinite(m[k]) else '–'} %)"
                           for k in ("peak_torque", "rms_torque", "window_rms_torque", "speed", "voltage"))])
        out.append(f"<h3>{html.escape(j)}: lightest passing candidate "
                   f"<b>{html.escape(str(s['lightest_passing'] or 'none'))}</b></h3>")
        out.append(_table(("drive", "mass (kg)", "result", "peak |τ_m| (N·m)", "trial RMS τ_m (N·m)",
                           f"{_g(body['window_s'])} s window RMS τ_m (N·m)", "peak |ω| (rad/s)", "peak |U| (V)"), rows))
    return "".join(out)


def study_page(body: dict, *, clouds: dict, peaks: dict, robot, candidates: dict) -> str:
    """The study report as one HTML document (figures embedded as base64 PNG data: URIs).

    Parameters
    ----------
    body : dict
        study.json's content.
    clouds : dict
        joint -> array (n, 3): random key, |q̇|, |load| of the operating points kept.
    peaks : dict
        joint -> list of (|q̇|, |load|): each trial's points of largest rate and largest load.
    robot : mocap.core.robots.RobotConfig
    candidates : dict
        joint -> list of DriveCandidate.
    """
    from mocap import __version__

    figs, n = [], 0
    for jp in robot.actuated:
        n += 1
        figs.append(_img(_cloud_figure(jp.name, jp, clouds, peaks, candidates.get(jp.name, []),
                                       body["joints"][jp.name]["units"]), f"{jp.name} torque-speed", (
            f"{jp.name}: every trial's operating points (a uniform subsample of at most 8000, and each trial's "
            "extreme points) with the drives' limits seen at the joint: peak torque and the voltage line "
            "(solid, N η τ_peak and N η (k (V − k N q̇)/R − b N q̇)), continuous torque (dashed), max speed "
            "(dotted). The rotor inertia term is not in these lines; the checks include it."), n))
    n += 1
    figs.append(_img(_groups_figure(body), "distributions", (
        "Per group (or the whole study): p50 to max of each quantity's absolute value (bars at p50, p95, p99 "
        "and the max; the dot is p95), over the measured samples."), n))
    n += 1
    figs.append(_img(_ranges_figure(body), "ranges", "Joint ranges used (colour) against the robot file's "
                     "limits (grey); the dotted line is the median position.", n))
    trials = _table(("trial", "verdict", "group"), [[t["trial"], t["verdict"], t.get("group", "–")]
                                                     for t in body["trials"]])
    excl = ""
    if body["excluded"]:
        excl = "<h3>Left out (verdict not ok)</h3>" + _table(("trial", "verdict", "reasons"), [
            [e["trial"], e["verdict"], "; ".join(e["reasons"])] for e in body["excluded"]])
    if body["unreadable"]:
        excl += "<h3>Not readable</h3>" + _table(("trial", "error"), [[u["trial"], u["error"]] for u in body["unreadable"]])
    warn = "".join(f"<li>{html.escape(w)}</li>" for w in body["warnings"])
    ws = body.get("workspace")
    wsp = ""
    if ws:
        wsp = ("<section id='workspace'><h2>Workspace</h2>" + _table(("", "m³"), [
            ["used (the study's joint ranges)", _g(ws["volume_used_m3"])],
            ["robot (its limits)", _g(ws["volume_robot_m3"])],
            ["share", _g(ws["share_of_robot"])]]) + f"<p>{html.escape(ws['equation'])}.</p></section>")
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>mocap study</title><style>{_CSS}</style><script>{_SCRIPT}</script></head>\n<body>"
            f"<h1>Study: {body['n_trials']} trial(s), robot {html.escape(body['robot']['name'])}</h1>"
            f"<p>Written by mocap {html.escape(__version__)}. Percentiles over {html.escape(body['percentiles']['of'])}; "
            f"velocity, acceleration, load and power in absolute value. Sliding window: {_g(body['window_s'])} s.</p>"
            + (f"<ul class='warnings'>{warn}</ul>" if warn else "")
            + "<section id='trials'><h2>Trials</h2>" + trials + excl + "</section>"
            + "<section id='envelopes'><h2>Joint envelopes</h2>" + _envelope_table(body) + "</section>"
            + wsp
            + ("<section id='sizing'><h2>Drive sizing</h2><p>Figure / rating (margin: the share of the rating "
               "left). Motor side: ω = N q̇, τ_m = load/(N η) + J N q̈, U = R (τ_m + b ω)/k + k ω, inductance "
               "neglected.</p>" + _sizing_section(body) + "</section>" if body["sizing"] else "")
            + "<section id='figures'><h2>Figures</h2>" + "".join(figs) + "</section>"
            + "\n</body></html>\n")
