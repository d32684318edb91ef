"""The report's figures, drawn on standalone matplotlib Agg figures (no pyplot state)."""

from __future__ import annotations

import io

import numpy as np

from mocap.core.vocabulary import FILLED, MISSING

from .data import (
    JOINTS,
    _camera_residuals,
    _moving_rms,
    _Outputs,
    _positions,
    _status_codes,
    _time,
    _tip,
    _trocar,
)

DPI = 100




COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#7f7f7f",
          "#d62728", "#e377c2")


FILLED_COLOR = "#e6007e"


TIP_COLOR = "#222222"


TROCAR_COLOR = "#ffbf00"


def _figure(width_in, height_in):
    """A standalone figure on an Agg canvas (no pyplot, no global backend change)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    fig.clear()
    return buf.getvalue()


def _color(i):
    return COLORS[i % len(COLORS)]


def _shade(ax, t, mask, color, label=None):
    """Shade the time intervals where ``mask`` is true (one artist, the full axis height)."""
    if mask.any():
        ax.fill_between(t, 0, 1, where=mask, step="mid", transform=ax.get_xaxis_transform(),
                        color=color, alpha=0.15, lw=0, label=label)


def _series_figure(t, values, status, markers, *, labels, unit, title, magnitude):
    """Rows x, y, z (and |·|) against time, one line per marker.

    ``values`` (T, M, 3), ``status`` (T, M) codes; missing samples are blanked and shaded,
    filled samples drawn as crosses.
    """
    missing = status == MISSING
    filled = status == FILLED
    v = np.where(missing[..., None], np.nan, values)
    comps = [v[..., 0], v[..., 1], v[..., 2]]
    if magnitude:
        comps.append(np.linalg.norm(v, axis=-1))
    fig = _figure(10, 1.9 * len(comps) + 0.8)
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)[:, 0]
    for ax, comp, lab in zip(axes, comps, labels):
        for m in range(len(markers)):
            c = _color(m)
            ax.plot(t, comp[:, m], color=c, lw=0.9)
            f = filled[:, m] & np.isfinite(comp[:, m])
            if f.any():
                ax.plot(t[f], comp[f, m], ls="none", marker="x", ms=3.5, mew=0.9, color=FILLED_COLOR)
            _shade(ax, t, missing[:, m], c)
        ax.set_ylabel(f"{lab} ({unit})")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _legend(fig, markers, filled=filled.any(), missing=missing.any())
    fig.suptitle(title)
    return fig


def _axes_legend(ax, **kwargs):
    """A legend only when something is labelled (matplotlib warns otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _legend(fig, markers, *, filled, missing, extra=()):
    """One legend above the axes: a line per marker, then the filled / missing keys."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=_color(m), lw=1.2, label=name) for m, name in enumerate(markers)]
    if filled:
        handles.append(Line2D([], [], ls="none", marker="x", ms=5, mew=1.2, color=FILLED_COLOR, label="filled"))
    if missing:
        handles.append(Patch(color="0.5", alpha=0.3, lw=0, label="missing (shaded, marker colour)"))
    handles.extend(extra)
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 8), fontsize="small",
               frameon=False)


def _fig_position(o: _Outputs):
    src = _positions(o)
    if src is None:
        return None, "no kinematics.csv or markers3d.csv"
    t, p, st, markers, what = src
    fig = _series_figure(t, p, st, markers, labels=("x", "y", "z"), unit="m", magnitude=False,
                         title=f"Marker positions ({what}), calibration frame")
    cap = (f"Marker positions ({what}) against time, calibration frame. Crosses: gap-filled samples; "
           "shaded: missing samples (gaps too long to fill), where the line is broken.")
    return fig, cap


_DERIVATIVES = {
    "velocity": ("velocity_m_s", "v_status", ("vx", "vy", "vz", "|v|"), "m/s", "Velocity"),
    "acceleration": ("acceleration_m_s2", "a_status", ("ax", "ay", "az", "|a|"), "m/s²", "Acceleration"),
    "jerk": ("jerk_m_s3", "j_status", ("jx", "jy", "jz", "|j|"), "m/s³", "Jerk"),
}


def _fig_derivative(o: _Outputs, name):
    if o.kinematics is None:
        return None, "no kinematics.csv (the derivatives come from the kinematics stages)"
    attr, st_attr, labels, unit, title = _DERIVATIVES[name]
    k = o.kinematics
    fig = _series_figure(_time(k.time_s, k.frames, o.rate_hz), getattr(k, attr), getattr(k, st_attr), k.markers,
                         labels=labels, unit=unit, magnitude=True,
                         title=f"{title} of the markers (filtered, central differences), calibration frame")
    cap = (f"{title} per axis and its magnitude against time, from the filtered positions. Crosses: samples "
           "whose difference stencil touches a filled sample; shaded: missing (the stencil touches a gap).")
    return fig, cap


def _fig_path3d(o: _Outputs):
    src = _positions(o)
    tip = _tip(o)
    trocar = _trocar(o)
    if src is None and tip is None:
        return None, "no kinematics.csv, markers3d.csv or tip in joints.csv"
    fig = _figure(8, 7)
    ax = fig.add_subplot(projection="3d")
    pts = []
    filled_labelled = False
    if src is not None:
        _, p, st, markers, what = src
        p = np.where((st == MISSING)[..., None], np.nan, p)
        for m, name in enumerate(markers):
            ax.plot(p[:, m, 0], p[:, m, 1], p[:, m, 2], color=_color(m), lw=0.8, label=name)
            f = (st[:, m] == FILLED) & np.isfinite(p[:, m]).all(axis=-1)
            if f.any():
                ax.scatter(p[f, m, 0], p[f, m, 1], p[f, m, 2], marker="x", s=12, color=FILLED_COLOR,
                           depthshade=False, label=None if filled_labelled else "filled")
                filled_labelled = True
        pts.append(p.reshape(-1, 3))
    if tip is not None:
        tp, tst = tip
        ax.plot(tp[:, 0], tp[:, 1], tp[:, 2], color=TIP_COLOR, lw=1.0, label="tip")
        f = (tst == FILLED) & np.isfinite(tp).all(axis=-1)
        if f.any():
            ax.scatter(tp[f, 0], tp[f, 1], tp[f, 2], marker="x", s=12, color=FILLED_COLOR, depthshade=False,
                       label=None if filled_labelled else "filled")
        pts.append(tp)
        # A few shaft positions, proximal marker to tip, to show the tool pivoting at the trocar.
        shaft = ((o.quality or {}).get("shaft") or {}).get("markers") or []
        if src is not None and shaft and shaft[0] in src[3] and len(src[2]) == len(tp):
            prox = np.where((src[2] == MISSING)[..., None], np.nan, src[1])[:, src[3].index(shaft[0])]
            ok = np.flatnonzero(np.isfinite(prox).all(axis=1) & np.isfinite(tp).all(axis=1))
            for n, i in enumerate(ok[np.linspace(0, ok.size - 1, min(10, ok.size)).astype(int)] if ok.size else []):
                seg = np.stack([prox[i], tp[i]])
                ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="0.55", lw=0.7, ls="--",
                        label="shaft (10 instants)" if n == 0 else None)
    if trocar is not None:
        ax.scatter(*trocar, marker="*", s=260, color=TROCAR_COLOR, edgecolors="k", linewidths=0.8,
                   depthshade=False, label="trocar (RCM)", zorder=10)
        pts.append(trocar[None])
    allp = np.concatenate(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    if allp.size:
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        mid, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3) * 1.05
        ax.set(xlim=(mid[0] - half, mid[0] + half), ylim=(mid[1] - half, mid[1] + half),
               zlim=(mid[2] - half, mid[2] + half))
        ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=22, azim=-60)
    _axes_legend(ax, loc="upper left", fontsize="small")
    ax.set_title("3D path, calibration frame (equal axes)")
    cap = "3D path of the tool markers" + (" (filtered)" if src is not None and src[4] == "filtered" else "")
    if tip is not None:
        cap += ", of the tip (black) with the shaft drawn at 10 instants (dashed)"
    if trocar is not None:
        cap += "; the star is the trocar (remote centre of motion) of quality.json"
    return fig, cap + ". Crosses: gap-filled samples. Axes have equal scales."


def _fig_joints(o: _Outputs):
    j = o.joints
    if j is None:
        return None, "no joints.csv (this trial's pipeline has no RCM / export stage)"
    t = j["time_s"].to_numpy(float)
    st = _status_codes(j["status"] if "status" in j.columns else None, len(j))
    dst = _status_codes(j["derivative_status"] if "derivative_status" in j.columns else None, len(j))
    near = j["near_singular"].to_numpy(float) > 0 if "near_singular" in j.columns else np.zeros(len(j), bool)
    fig = _figure(12, 8)
    axes = fig.subplots(3, 3, sharex=True)
    names = (("", "", "{}"), ("_s", "/s", "d{}/dt"), ("_s2", "/s²", "d²{}/dt²"))
    labelled = set()
    for c, (base, sym, unit) in enumerate(JOINTS):
        for r, (sfx, usfx, fmt) in enumerate(names):
            ax = axes[r, c]
            col = base + sfx
            ax.grid(alpha=0.3)
            ax.set_ylabel(f"{fmt.format(sym)} ({unit}{usfx})")
            if col not in j.columns:
                ax.text(0.5, 0.5, f"{col} not in joints.csv", transform=ax.transAxes, ha="center", va="center")
                continue
            status = st if r == 0 else np.maximum(st, dst)
            y = np.where(status == MISSING, np.nan, j[col].to_numpy(float))
            ax.plot(t, y, color=_color(c), lw=0.9)
            f = (status == FILLED) & np.isfinite(y)
            if f.any():
                ax.plot(t[f], y[f], ls="none", marker="x", ms=3.5, mew=0.9, color=FILLED_COLOR,
                        label=None if "filled" in labelled else "filled")
                labelled.add("filled")
            if (status == MISSING).any():
                _shade(ax, t, status == MISSING, "0.5", label=None if "missing" in labelled else "missing (shaded)")
                labelled.add("missing")
            if near.any():
                _shade(ax, t, near, "#d62728", label=None if "near" in labelled else "near singular")
                labelled.add("near")
        axes[0, c].set_title({"phi1_rad": "φ1", "phi2_rad": "φ2", "s3_m": "s3 (insertion)"}[base])
        axes[-1, c].set_xlabel("time (s)")
    if labelled:
        handles, labels = [], []
        for ax in axes.ravel():
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in labels:
                    handles.append(h)
                    labels.append(lab)
        fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize="small")
    fig.suptitle("RCM joint inputs (RCM frame) and their derivatives")
    cap = ("RCM joint inputs against time: φ1 and φ2 (rad), insertion s3 (m), first and second derivatives. "
           "Crosses: frames computed from filled marker samples; shaded grey: missing; shaded red: frames "
           "flagged near-singular.")
    return fig, cap


def _fig_residuals(o: _Outputs):
    tri = o.triangulation or (o.quality or {}).get("triangulation") or {}
    cam_summary = tri.get("cameras") if isinstance(tri.get("cameras"), dict) else {}
    rate = o.rate_hz or 100.0
    window = max(1, int(round(0.5 * rate)))
    threshold = (tri.get("options") or {}).get("outlier_threshold_px")
    per_cam = _camera_residuals(o)
    if per_cam is not None:
        cams, frames, err = per_cam
        m = o.markers3d
        t = _time(m.time_s, m.frames, o.rate_hz)[np.searchsorted(m.frames, frames)]
        fig = _figure(12, 5)
        ax_h, ax_t = fig.subplots(1, 2, width_ratios=(1, 1.6))
        finite = err[np.isfinite(err)]
        top = float(np.percentile(finite, 99.5)) * 1.2 if finite.size else 1.0
        bins = np.linspace(0.0, max(top, 1e-3), 60)
        for c, name in enumerate(cams):
            e = err[c][np.isfinite(err[c])]
            if not e.size:
                continue
            rms = float(np.sqrt(np.mean(e**2)))
            ax_h.hist(np.minimum(e, bins[-1]), bins=bins, histtype="step", color=_color(c), lw=1.2,
                      label=f"{name}: RMS {rms:.2f} px, n={e.size}")
            ax_t.plot(t, _moving_rms(err[c], window, pool=True)[:, 0],
                      color=_color(c), lw=1.0, label=name)
        if isinstance(threshold, (int, float)):
            ax_h.axvline(threshold, color="k", ls=":", lw=1, label=f"outlier threshold {threshold:.2f} px")
        ax_h.set_xlabel("reprojection residual (px)")
        ax_h.set_ylabel("observations")
        _axes_legend(ax_h, fontsize="small")
        ax_h.set_title("distribution per camera (last bin: at or above)")
        ax_t.set_xlabel("time (s)")
        ax_t.set_ylabel(f"RMS residual over {window / rate:g} s (px)")
        ax_t.set_title("per camera against time (all markers)")
        _axes_legend(ax_t, fontsize="small", ncols=min(len(cams), 6))
        for ax in (ax_h, ax_t):
            ax.grid(alpha=0.3)
        fig.suptitle("Reprojection residuals of the triangulated markers")
        cap = ("Per-camera reprojection residuals: distance in pixels between each 2D observation and the "
               "projection of its triangulated 3D point (observations the triangulation rejected included). "
               f"Left: distribution; right: RMS over a {window / rate:g} s moving window.")
        return fig, cap
    # Fallback: the summary of triangulation.json and markers3d's per-point residual.
    res = o.markers3d.residual_px if o.markers3d is not None else None
    has_res = res is not None and np.isfinite(res).any()
    rows = [(n, c.get("rms_px"), c.get("median_px")) for n, c in cam_summary.items() if isinstance(c, dict)]
    rows = [r for r in rows if isinstance(r[1], (int, float))]
    if not rows and not has_res:
        return None, "no reprojection residuals (markers3d.csv has no residual_px and there is no triangulation.json)"
    panels = int(bool(rows)) + int(has_res)
    fig = _figure(12 if panels == 2 else 10, 5)
    axes = list(np.atleast_1d(fig.subplots(1, panels)))
    cap = []
    if rows:
        ax = axes.pop(0)
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r[1] for r in rows], 0.4, label="RMS", color=_color(0))
        ax.bar(x + 0.2, [r[2] if isinstance(r[2], (int, float)) else np.nan for r in rows], 0.4, label="median",
               color=_color(1))
        ax.set_xticks(x, [r[0] for r in rows])
        ax.set_ylabel("reprojection residual (px)")
        ax.set_title("per camera (triangulation.json)")
        _axes_legend(ax, fontsize="small")
        ax.grid(alpha=0.3, axis="y")
        cap.append("left: per-camera RMS and median from triangulation.json")
    if has_res:
        ax = axes.pop(0)
        m = o.markers3d
        t = _time(m.time_s, m.frames, o.rate_hz)
        rr = _moving_rms(res, window)
        for k, name in enumerate(m.markers):
            ax.plot(t, rr[:, k], color=_color(k), lw=1.0, label=name)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"RMS over cameras, {window / rate:g} s window (px)")
        ax.set_title("per marker against time (markers3d.csv)")
        _axes_legend(ax, fontsize="small")
        ax.grid(alpha=0.3)
        cap.append(f"per-marker residual of markers3d.csv (RMS over the cameras) over a {window / rate:g} s window")
    fig.suptitle("Reprojection residuals")
    return fig, "Reprojection residuals (the trial's 2D data could not be reprojected): " + "; ".join(cap) + "."


def _fig_dynamics(o: _Outputs):
    """Joint torques / forces (full and gravity-only) and the drives' voltage and current."""
    tq = o.torques
    if tq is None:
        return None, "no torques.csv (this trial's pipeline has no dynamics stage)"
    joints = [c[4:-3] if c.startswith("tau_") else c[2:-2] for c in tq.columns
              if (c.startswith("tau_") or c.startswith("f_")) and "_gravity" not in c]
    if not joints:
        return None, "torques.csv has no joint columns"
    t = tq["time_s"].to_numpy(float)
    mo = o.motors if o.motors is not None and len(o.motors) else None
    drives = ((o.quality or {}).get("dynamics") or {}).get("drives") or {}
    fig = _figure(4 * len(joints), 7 if mo is not None else 3.8)
    axes = fig.subplots(3 if mo is not None else 1, len(joints), sharex=True, squeeze=False)
    for c, j in enumerate(joints):
        col = f"tau_{j}_nm" if f"tau_{j}_nm" in tq.columns else f"f_{j}_n"
        grav = col.replace("_nm", "_gravity_nm") if col.endswith("_nm") else col.replace("_n", "_gravity_n")
        unit = "N·m" if col.endswith("_nm") else "N"
        ax = axes[0, c]
        ax.plot(t, tq[col], color=_color(c), lw=0.9, label="full")
        if grav in tq.columns:
            ax.plot(t, tq[grav], color="0.4", lw=0.8, ls="--", label="gravity only")
        if "bridged" in tq.columns:
            _shade(ax, t, tq["bridged"].to_numpy() > 0, "0.5", label="bridged gap")
        ax.set_title(j)
        ax.set_ylabel(f"{'torque' if unit == 'N·m' else 'force'} ({unit})")
        ax.grid(alpha=0.3)
        if c == 0:
            _axes_legend(ax, fontsize="small")
        if mo is None or f"{j}_voltage_v" not in mo.columns:
            continue
        tm = mo["time_s"].to_numpy(float)
        sat = mo[f"{j}_saturated"].to_numpy() > 0 if f"{j}_saturated" in mo.columns else np.zeros(len(mo), bool)
        for r, (qty, label) in enumerate((("voltage_v", "voltage (V)"), ("current_a", "current (A)")), start=1):
            ax = axes[r, c]
            ax.plot(tm, mo[f"{j}_{qty}"], color=_color(c), lw=0.8)
            rating = (drives.get(j) or {}).get("voltage_rating_v") if qty == "voltage_v" else None
            if rating:
                for sgn in (1, -1):
                    ax.axhline(sgn * rating, color="#d62728", lw=0.8, ls=":")
            _shade(ax, tm, sat, "#d62728", label="voltage clamp" if (r == 1 and c == 0) else None)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if r == 1 and c == 0:
                _axes_legend(ax, fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("Dynamics: joint loads (Pinocchio inverse dynamics) and the DC-motor drives")
    return fig, ("Joint torques and forces along the trial, full and gravity-only. With a drive simulation, "
                 "each motor's voltage and current; the dotted lines are the voltage rating and red shading "
                 "marks the samples where the PID output is clamped.")


def _fig_sar(o: _Outputs):
    """SAR static model along the trial: sensor force at A and support reaction at B."""
    f = o.sar_forces
    if f is None:
        return None, "no sar_forces.csv (this trial's pipeline has no sar stage)"
    t = f["time_s"].to_numpy(float)
    dyn = f["quasi_static"].to_numpy() == 0 if "quasi_static" in f.columns else np.zeros(len(f), bool)
    fig = _figure(12, 5)
    axes = fig.subplots(1, 2, sharex=True)
    for ax, prefix, title in ((axes[0], "fa_", "sensor force F_A on the manipulator at A"),
                              (axes[1], "fb_", "support reaction F_B at the trocar")):
        for i, a in enumerate("xyz"):
            col = f"{prefix}{a}_n"
            if col in f.columns:
                ax.plot(t, f[col], color=_color(i), lw=0.9, label=f"{a}₀")
        _shade(ax, t, dyn, "#d62728", label="not quasi-static")
        ax.set_title(title)
        ax.set_ylabel("force (N), SAR frame 0 (Y up)")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        _axes_legend(ax, fontsize="small")
    fig.suptitle("SAR driven by the trial (support at the trocar): static forces")
    return fig, ("The static model of the surgical assistance robot along the trial: the force the robot applies "
                 "at the U-joint (what its sensor reads, with the sign of equations.md §0) and the support "
                 "reaction. Red shading marks frames whose centre-of-mass acceleration exceeds the quasi-static "
                 "limit, where these static forces are only indicative.")


_FIGURE_BUILDERS = {
    "path3d": _fig_path3d,
    "position": _fig_position,
    "velocity": lambda o: _fig_derivative(o, "velocity"),
    "acceleration": lambda o: _fig_derivative(o, "acceleration"),
    "jerk": lambda o: _fig_derivative(o, "jerk"),
    "joints": _fig_joints,
    "dynamics": _fig_dynamics,
    "sar": _fig_sar,
    "residuals": _fig_residuals,
}
