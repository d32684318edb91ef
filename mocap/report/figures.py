"""The report's figures, drawn on standalone matplotlib Agg figures (no pyplot state)."""

from __future__ import annotations

import io

import numpy as np

from mocap.core.vocabulary import FILLED, MISSING, RECONSTRUCTED, combine_status, sd_column

from .data import (
    JOINTS,
    _bridged,
    _camera_residuals,
    _moving_rms,
    _Outputs,
    _positions,
    _saturation,
    _status_codes,
    _status_counts,
    _time,
    _tip,
    _trocar,
)

DPI = 100




COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#7f7f7f",
          "#d62728", "#e377c2")


FILLED_COLOR = "#e6007e"
RECONSTRUCTED_COLOR = "#00a087"   # samples placed from the tool's pose (the reconstruct stage)


TIP_COLOR = "#222222"


TROCAR_COLOR = "#ffbf00"


def _figure(width_in, height_in):
    """A standalone figure on an Agg canvas (no pyplot, no global backend change).

    No layout engine: constrained layout measured every tick label of every axes and cost a
    second draw per figure (most of the report's time on long trials); each builder places
    its axes with :func:`_place` instead, in margins sized for its labels.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _place(fig, *, left=0.8, right=0.15, top=0.5, bottom=0.55, wgap=0.0, hgap=0.15):
    """Place the figure's grid of axes in fixed margins and gaps, in inches.

    ``left`` holds the y tick labels and the y label, ``bottom`` the x tick labels, the x
    label and any legend below the axes, ``top`` the titles; ``wgap`` / ``hgap`` separate
    columns / rows of axes (their tick labels and titles). ``left`` and ``wgap`` grow when
    the y tick labels are wider than they allow. The axis labels are set where matplotlib
    would put them beside the tick labels, without measuring every tick label of the
    axes sharing an axis at each draw.
    """
    w, h = fig.get_size_inches()
    gs = fig.axes[0].get_subplotspec().get_gridspec()
    rows, cols = gs.get_geometry()
    # Margins that leave the axes no room (a legend of a hundred markers) grow the figure.
    needed = top + bottom + rows * MIN_AXES_IN + (rows - 1) * hgap
    if h < needed:
        fig.set_size_inches(w, needed)
        h = needed
    flat = [ax for ax in fig.axes if ax.name != "3d" and ax.get_subplotspec() is not None]
    first = [ax for ax in flat if ax.get_subplotspec().is_first_col()]
    others = [ax for ax in flat if not ax.get_subplotspec().is_first_col()]
    ticks = {id(ax): _y_tick_width([ax]) for ax in flat}
    if first:
        left = max(left, max(ticks[id(ax)] for ax in first) + Y_LABEL_IN)
    if others:
        wgap = max(wgap, max(ticks[id(ax)] for ax in others) + Y_LABEL_IN + 0.1)
    ax_w = max(w - left - right - (cols - 1) * wgap, 0.1) / cols
    ax_h = max(h - top - bottom - (rows - 1) * hgap, 0.1) / rows
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h,
                        wspace=wgap / ax_w, hspace=hgap / ax_h)
    from matplotlib.transforms import offset_copy

    for ax in flat:
        ax.yaxis.set_label_coords(0, 0.5, transform=offset_copy(
            ax.transAxes, fig=fig, x=-(ticks[id(ax)] + TICK_IN + LABEL_PAD_IN), units="inches"))
        ax.xaxis.set_label_coords(0.5, 0, transform=offset_copy(ax.transAxes, fig=fig, y=-X_LABEL_DROP_IN,
                                                                units="inches"))


#: Width of the characters of tick labels, inches at the default 10 pt (DejaVu Sans).
_CHAR_IN = {".": 0.045, "−": 0.117, "-": 0.05, "e": 0.085}
#: A tick and its label's pad (3.5 pt each); an axis label's pad (4 pt); inches.
TICK_IN, LABEL_PAD_IN = 7 / 72, 4 / 72
#: Room for a y label beside its tick labels (pads and the label's height), and how far
#: below an axes the top of its x label sits (tick, pad, tick label height, pad); inches.
Y_LABEL_IN, X_LABEL_DROP_IN = 0.4, 0.292


def _y_tick_width(axes) -> float:
    """Inches the widest y tick label of these axes takes, estimated from its characters
    (nothing measured; the ticks made here are those drawn)."""
    return max((sum(_CHAR_IN.get(c, 0.089) for c in t.get_text()) for ax in axes for t in ax.get_yticklabels()),
               default=0.0)


#: Height of one row of a legend below the axes (inches, "small" font).
LEGEND_ROW_IN = 0.28
#: Markers named in a legend; beyond it the last entry counts the others.
LEGEND_MAX_MARKERS = 24
#: The least height of an axes, inches: below it :func:`_place` makes the figure taller.
MIN_AXES_IN = 0.8


#: zlib level of the PNG files: 2 with RGB pixels gives the size that level 6 (Pillow's
#: default) gives with the RGBA of ``savefig``, in half the encoding time.
PNG_COMPRESS_LEVEL = 2


def _png(fig) -> bytes:
    """The figure drawn once and encoded as an RGB PNG (the figure is opaque: no alpha)."""
    from PIL import Image

    fig.canvas.draw()
    rgba = Image.frombuffer("RGBA", fig.canvas.get_width_height(), fig.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
    buf = io.BytesIO()
    rgba.convert("RGB").save(buf, format="png", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


#: Most points a time-series line is drawn with: a 10-12 inch figure at 100 dpi has about
#: 1000 pixel columns, so min/max pairs of 2000 bins draw the same picture as 60,000 samples.
MAX_LINE_POINTS = 4000
#: Most markers (crosses of filled samples) per series, and points of a 3D path.
MAX_MARKERS = 1500
MAX_PATH_POINTS = 6000


def _color(i):
    return COLORS[i % len(COLORS)]


def _bin_width(n, most):
    return max(1, int(np.ceil(n / max(1, most))))


def _thin(t, y, most=MAX_LINE_POINTS):
    """A line ``(t, y)`` reduced to what a screen can show: per bin of consecutive samples
    its minimum and maximum in time order, with a NaN point where the bin holds missing
    samples so that gaps still break the line. Short series are returned as they are."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = y.size
    if n <= most:
        return t, y
    w = _bin_width(n, most // 2)
    B = -(-n // w)
    pad = B * w - n
    yy = np.concatenate([y, np.full(pad, np.nan)]).reshape(B, w)
    real = np.ones(B * w, dtype=bool)
    real[n:] = False
    fin = np.isfinite(yy)
    gap = (~fin & real.reshape(B, w)).any(axis=1)
    lo = np.where(fin, yy, np.inf).argmin(axis=1)
    hi = np.where(fin, yy, -np.inf).argmax(axis=1)
    base = np.arange(B) * w
    first = np.minimum(base + np.minimum(lo, hi), n - 1)
    last = np.minimum(base + np.maximum(lo, hi), n - 1)
    ta = np.stack([t[first], t[last], t[last]], axis=1).reshape(-1)
    ya = np.stack([y[first], np.where(gap, np.nan, y[last]), y[last]], axis=1).reshape(-1)
    return ta, ya


def _thin_marks(mask, most=MAX_MARKERS):
    """Indices of the true samples of ``mask``, at most one per bin of ``len/most`` samples."""
    idx = np.flatnonzero(mask)
    w = _bin_width(len(mask), most)
    if w == 1:
        return idx
    return idx[np.unique(idx // w, return_index=True)[1]]


def _stride(n, most=MAX_PATH_POINTS):
    """A slice taking at most ``most`` evenly spaced samples of n (a 3D path)."""
    return slice(None, None, _bin_width(n, most))


def _shade(ax, t, mask, color, label=None):
    """Shade the time intervals where ``mask`` is true (one artist, the full axis height).

    Each run of true bins is one rectangle from its first to its last time (what
    ``fill_between(where=mask, step="mid")`` draws), with the time limits set from the
    first and last rectangle (measuring a collection of many rectangles is slow).
    """
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return
    from matplotlib.collections import PolyCollection

    t = np.asarray(t, dtype=float)
    w = _bin_width(mask.size, MAX_LINE_POINTS)
    if w > 1:  # a bin is shaded when any of its samples is
        B = -(-mask.size // w)
        mask = np.concatenate([mask, np.zeros(B * w - mask.size, bool)]).reshape(B, w).any(axis=1)
        t = t[::w]
    edges = np.diff(np.concatenate([[False], mask, [False]]).astype(np.int8))
    t0, t1 = t[np.flatnonzero(edges == 1)], t[np.flatnonzero(edges == -1) - 1]
    verts = np.stack([np.stack([t0, t0, t1, t1], axis=1), np.tile([0.0, 1.0, 1.0, 0.0], (t0.size, 1))], axis=-1)
    ax.add_collection(PolyCollection(verts, transform=ax.get_xaxis_transform(), facecolors=color, alpha=0.15,
                                     linewidths=0, label=label), autolim=False)
    ax.update_datalim([(t0[0], 0.0), (t1[-1], 0.0)], updatey=False)   # the time axis covers the shading


_BAND_NOTE = " Light bands about a line: ±2σ, where the files carry _sd columns (docs/uncertainty.md)."


def _band(ax, t, y, sd, color, *, max_bins=None):
    """Shade ±2σ about a series (docs/uncertainty.md), where its SD is known.

    Long series are drawn per bin of samples, from the bin's lowest lower bound to its
    highest upper bound, at most ``max_bins`` bins: by default one per pixel column of the
    axes (a PNG shows no more; 2,000 bins in a 330-pixel axes cost the joints' figure
    about 0.1 s of drawing). An all-missing bin stays a gap.
    """
    if sd is None or not np.isfinite(sd).any():
        return
    if max_bins is None:
        fig = ax.get_figure()
        max_bins = max(100, int(np.ceil(ax.get_position().width * fig.get_figwidth() * fig.dpi)))
    t, lo, hi = np.asarray(t, float), y - 2 * sd, y + 2 * sd
    if t.size > max_bins:
        starts = np.arange(0, t.size, -(-t.size // max_bins))
        with np.errstate(invalid="ignore"):
            t, lo, hi = t[starts], np.fmin.reduceat(lo, starts), np.fmax.reduceat(hi, starts)
    _fill(ax, t, lo, hi, color)


def _fill(ax, t, lo, hi, color):
    """The area between ``lo`` and ``hi`` (what ``fill_between`` draws: one polygon per run
    of finite samples), with the data limits taken from its points in one call."""
    from matplotlib.collections import PolyCollection

    ok = np.isfinite(t) & np.isfinite(lo) & np.isfinite(hi)
    if not ok.any():
        return
    edges = np.diff(np.concatenate([[False], ok, [False]]).astype(np.int8))
    polys = [np.concatenate([[(t[a], hi[a])], np.column_stack([t[a:b], lo[a:b]]), [(t[b - 1], hi[b - 1])],
                             np.column_stack([t[a:b], hi[a:b]])[::-1]])
             for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1))]
    ax.add_collection(PolyCollection(polys, color=color, alpha=0.25, linewidths=0), autolim=False)
    ax.update_datalim(np.concatenate([np.column_stack([t[ok], lo[ok]]), np.column_stack([t[ok], hi[ok]])]))


def _series_figure(t, values, status, markers, *, labels, unit, title, magnitude, sd=None):
    """Rows x, y, z (and |·|) against time, one line per marker.

    ``values`` (T, M, 3), ``status`` (T, M) codes; missing samples are blanked and shaded,
    filled samples drawn as crosses; ``sd`` (T, M, 3), optional: ±2σ bands on x, y, z.
    """
    missing = status == MISSING
    filled = status == FILLED
    rebuilt = status == RECONSTRUCTED
    v = np.where(missing[..., None], np.nan, values)
    comps = [v[..., 0], v[..., 1], v[..., 2]]
    if magnitude:
        comps.append(np.linalg.norm(v, axis=-1))
    fig = _figure(10, 1.9 * len(comps) + 0.8)
    axes = fig.subplots(len(comps), 1, sharex=True, squeeze=False)[:, 0]
    for i, (ax, comp, lab) in enumerate(zip(axes, comps, labels)):
        for m in range(len(markers)):
            c = _color(m)
            ax.plot(*_thin(t, comp[:, m]), color=c, lw=0.9)
            if i < 3:
                _band(ax, t, comp[:, m], None if sd is None else sd[:, m, i], c)
            f = _thin_marks(filled[:, m] & np.isfinite(comp[:, m]))
            if f.size:
                ax.plot(t[f], comp[f, m], ls="none", marker="x", ms=3.5, mew=0.9, color=FILLED_COLOR)
            f = _thin_marks(rebuilt[:, m] & np.isfinite(comp[:, m]))
            if f.size:
                ax.plot(t[f], comp[f, m], ls="none", marker="o", ms=3.0, mew=0.8, mfc="none",
                        color=RECONSTRUCTED_COLOR)
            _shade(ax, t, missing[:, m], c)
        ax.set_ylabel(f"{lab} ({unit})")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    rows = _legend(fig, markers, filled=filled.any(), missing=missing.any(), reconstructed=rebuilt.any())
    fig.suptitle(title)
    _place(fig, top=0.4, bottom=0.5 + rows * LEGEND_ROW_IN)
    return fig


def _axes_legend(ax, **kwargs):
    """A legend only when something is labelled (matplotlib warns otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _legend(fig, markers, *, filled, missing, extra=(), reconstructed=False):
    """One legend below the axes: a line per marker, then the filled / missing keys.
    Returns its number of rows (the figure's bottom margin holds them)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    shown = markers if len(markers) <= LEGEND_MAX_MARKERS else markers[:LEGEND_MAX_MARKERS - 1]
    handles = [Line2D([], [], color=_color(m), lw=1.2, label=name) for m, name in enumerate(shown)]
    if len(shown) < len(markers):       # a full-body marker set: a legend of 180 names says nothing
        handles.append(Line2D([], [], ls="none", label=f"and {len(markers) - len(shown)} more markers"))
    if filled:
        handles.append(Line2D([], [], ls="none", marker="x", ms=5, mew=1.2, color=FILLED_COLOR, label="filled"))
    if reconstructed:
        handles.append(Line2D([], [], ls="none", marker="o", ms=4, mew=1.0, mfc="none", color=RECONSTRUCTED_COLOR,
                              label="reconstructed (tool pose)"))
    if missing:
        handles.append(Patch(color="0.5", alpha=0.3, lw=0, label="missing (shaded, marker colour)"))
    handles.extend(extra)
    ncols = min(len(handles), 8)
    fig.legend(handles=handles, loc="lower center", ncols=ncols, fontsize="small", frameon=False)
    return -(-len(handles) // ncols)


def _fig_position(o: _Outputs):
    src = _positions(o)
    if src is None:
        return None, "no kinematics.csv or markers3d.csv"
    t, p, st, markers, what = src
    sd = o.kinematics.position_sd_m if o.kinematics is not None else (
        o.markers3d.sd_m if o.markers3d is not None else None)
    fig = _series_figure(t, p, st, markers, labels=("x", "y", "z"), unit="m", magnitude=False, sd=sd,
                         title=f"Marker positions ({what}), calibration frame")
    cap = (f"Marker positions ({what}) against time, calibration frame. Crosses: gap-filled samples; "
           "circles: samples reconstructed from the tool's pose and the trocar; shaded: missing samples (gaps too long to fill), where the line is broken." + _BAND_NOTE)
    return fig, cap + _count_caption(o)


def _count_caption(o: _Outputs) -> str:
    """The sample counts drawn, worded for a caption (the markers table counts the same)."""
    counted = _status_counts(o)
    if counted is None:
        return ""
    markers, c = counted
    filled, missing = (sum(c[m][k] for m in markers) for k in ("filled", "missing"))
    frames = c[markers[0]]["frames"] if markers else 0
    return (f" {filled} filled and {missing} missing samples are drawn ({len(markers)} markers × "
            f"{frames} frames).")


_DERIVATIVES = {
    "velocity": ("velocity_m_s", "v_status", ("vx", "vy", "vz", "|v|"), "m/s", "Velocity"),
    "acceleration": ("acceleration_m_s2", "a_status", ("ax", "ay", "az", "|a|"), "m/s²", "Acceleration"),
    "jerk": ("jerk_m_s3", "j_status", ("jx", "jy", "jz", "|j|"), "m/s³", "Jerk"),
}
_DERIVATIVE_SD = {"velocity": "velocity_sd_m_s", "acceleration": "acceleration_sd_m_s2", "jerk": "jerk_sd_m_s3"}


def _fig_derivative(o: _Outputs, name):
    if o.kinematics is None:
        return None, "no kinematics.csv (the derivatives come from the kinematics stages)"
    attr, st_attr, labels, unit, title = _DERIVATIVES[name]
    k = o.kinematics
    fig = _series_figure(_time(k.time_s, k.frames, o.rate_hz), getattr(k, attr), getattr(k, st_attr), k.markers,
                         labels=labels, unit=unit, magnitude=True, sd=getattr(k, _DERIVATIVE_SD[name], None),
                         title=f"{title} of the markers (filtered, central differences), calibration frame")
    cap = (f"{title} per axis and its magnitude against time, from the filtered positions. Crosses: samples "
           "whose difference stencil touches a filled sample; shaded: missing (the stencil touches a gap)." + _BAND_NOTE)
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
    filled_labelled = rebuilt_labelled = False
    if src is not None:
        _, p, st, markers, what = src
        p = np.where((st == MISSING)[..., None], np.nan, p)
        every = _stride(p.shape[0])
        for m, name in enumerate(markers):
            ax.plot(p[every, m, 0], p[every, m, 1], p[every, m, 2], color=_color(m), lw=0.8, label=name)
            f = _thin_marks((st[:, m] == FILLED) & np.isfinite(p[:, m]).all(axis=-1))
            if f.size:
                ax.scatter(p[f, m, 0], p[f, m, 1], p[f, m, 2], marker="x", s=12, color=FILLED_COLOR,
                           depthshade=False, label=None if filled_labelled else "filled")
                filled_labelled = True
            f = _thin_marks((st[:, m] == RECONSTRUCTED) & np.isfinite(p[:, m]).all(axis=-1))
            if f.size:
                ax.scatter(p[f, m, 0], p[f, m, 1], p[f, m, 2], marker="o", s=10, facecolors="none",
                           edgecolors=RECONSTRUCTED_COLOR, depthshade=False,
                           label=None if rebuilt_labelled else "reconstructed (tool pose)")
                rebuilt_labelled = True
        pts.append(p.reshape(-1, 3))
    if tip is not None:
        tp, tst = tip
        every = _stride(tp.shape[0])
        ax.plot(tp[every, 0], tp[every, 1], tp[every, 2], color=TIP_COLOR, lw=1.0, label="tip")
        f = _thin_marks((tst == FILLED) & np.isfinite(tp).all(axis=-1))
        if f.size:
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
    _place(fig, left=0.0, right=0.3, top=0.35, bottom=0.0)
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
            status = st if r == 0 else combine_status(st, dst)
            y = np.where(status == MISSING, np.nan, j[col].to_numpy(float))
            ax.plot(*_thin(t, y), color=_color(c), lw=0.9)
            sd_col = sd_column(col)
            _band(ax, t, y, j[sd_col].to_numpy(float) if sd_col in j.columns else None, _color(c))
            f = _thin_marks((status == FILLED) & np.isfinite(y))
            if f.size:
                ax.plot(t[f], y[f], ls="none", marker="x", ms=3.5, mew=0.9, color=FILLED_COLOR,
                        label=None if "filled" in labelled else "filled")
                labelled.add("filled")
            f = _thin_marks((status == RECONSTRUCTED) & np.isfinite(y))
            if f.size:
                ax.plot(t[f], y[f], ls="none", marker="o", ms=3.0, mew=0.8, mfc="none", color=RECONSTRUCTED_COLOR,
                        label=None if "reconstructed" in labelled else "reconstructed")
                labelled.add("reconstructed")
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
        fig.legend(handles, labels, loc="lower center", ncols=len(labels), fontsize="small")
    fig.suptitle("RCM joint inputs (RCM frame) and their derivatives")
    _place(fig, top=0.6, bottom=0.5 + (LEGEND_ROW_IN + 0.05 if labelled else 0), wgap=0.9, hgap=0.15)
    cap = ("RCM joint inputs against time: φ1 and φ2 (rad), insertion s3 (m), first and second derivatives. "
           "Crosses: frames computed from filled marker samples; shaded grey: missing; shaded red: frames "
           "flagged near-singular." + _BAND_NOTE)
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
            # n as triangulation.json's n_used (observations of >= 2-camera solves); the
            # rejected ones drawn besides are counted apart
            n_used = (cam_summary.get(name) or {}).get("n_used")
            extra = e.size - n_used if isinstance(n_used, int) else 0
            label = (f"{name}: RMS {rms:.2f} px, n={e.size}" if extra <= 0 else
                     f"{name}: RMS {rms:.2f} px (all drawn), n={n_used} used + {extra} rejected")
            ax_h.hist(np.minimum(e, bins[-1]), bins=bins, histtype="step", color=_color(c), lw=1.2, label=label)
            ax_t.plot(*_thin(t, _moving_rms(err[c], window, pool=True)[:, 0]),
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
        _place(fig, top=0.65, wgap=0.9)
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
            ax.plot(*_thin(t, rr[:, k]), color=_color(k), lw=1.0, label=name)
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"RMS over cameras, {window / rate:g} s window (px)")
        ax.set_title("per marker against time (markers3d.csv)")
        _axes_legend(ax, fontsize="small")
        ax.grid(alpha=0.3)
        cap.append(f"per-marker residual of markers3d.csv (RMS over the cameras) over a {window / rate:g} s window")
    fig.suptitle("Reprojection residuals")
    _place(fig, top=0.65, wgap=0.9)
    return fig, "Reprojection residuals (the trial's 2D data could not be reprojected): " + "; ".join(cap) + "."


def _fig_dynamics(o: _Outputs):
    """Joint torques / forces (full and gravity-only) and the drives' voltage and current."""
    tq = o.torques
    if tq is None:
        return None, "no torques.csv (this trial's pipeline has no dynamics stage)"
    # the load columns (tau_<j>_nm, f_<j>_n), not their gravity-only or SD companions
    joints = [c[4:-3] if c.startswith("tau_") else c[2:-2] for c in tq.columns
              if (c.startswith("tau_") or c.startswith("f_")) and "_gravity" not in c and "_sd_" not in c]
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
        sd_col = col.replace("_nm", "_sd_nm") if col.endswith("_nm") else col[:-2] + "_sd_n"
        y = tq[col].to_numpy(float)
        _band(ax, t, y, tq[sd_col].to_numpy(float) if sd_col in tq.columns else None, _color(c))
        ax.plot(*_thin(t, tq[col]), color=_color(c), lw=0.9, label="full")
        if grav in tq.columns:
            ax.plot(*_thin(t, tq[grav]), color="0.4", lw=0.8, ls="--", label="gravity only")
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
            sd_col = f"{j}_{qty.replace('_', '_sd_')}"                  # phi1_voltage_sd_v, phi1_current_sd_a
            _band(ax, tm, mo[f"{j}_{qty}"].to_numpy(float),
                  mo[sd_col].to_numpy(float) if sd_col in mo.columns else None, _color(c))
            ax.plot(*_thin(tm, mo[f"{j}_{qty}"]), color=_color(c), lw=0.8)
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
    _place(fig, top=0.6, wgap=0.9)
    sat = _saturation(o)
    counts = "; ".join(f"{j}: {n} of {total}" for j, (n, total) in sat.items())
    br = _bridged(o)
    return fig, ("Joint torques and forces along the trial, full and gravity-only. With a drive simulation, "
                 "each motor's voltage and current; the dotted lines are the voltage rating and red shading "
                 "marks the samples where the PID output is clamped"
                 + (f" (samples clamped, {counts})" if counts else "") + "."
                 + (f" Grey shading: {br[0]} frames bridged across gaps." if br and br[0] else "")
                 + (_BAND_NOTE if any("_sd_" in c for c in tq.columns) else ""))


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
                ax.plot(*_thin(t, f[col]), color=_color(i), lw=0.9, label=f"{a}₀")
        _shade(ax, t, dyn, "#d62728", label="not quasi-static")
        ax.set_title(title)
        ax.set_ylabel("force (N), SAR frame 0 (Y up)")
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        _axes_legend(ax, fontsize="small")
    fig.suptitle("SAR driven by the trial (support at the trocar): static forces")
    _place(fig, top=0.65, wgap=0.9)
    return fig, ("The static model of the surgical assistance robot along the trial: the force the robot applies "
                 "at the U-joint (what its sensor reads, with the sign of docs/equations.md §0) and the support "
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
