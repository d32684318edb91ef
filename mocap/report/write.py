"""Trial report: figures (PNG) and one self-contained HTML page from a trial's ``out/`` files.

:func:`write_report` reads what the pipeline wrote (``kinematics.csv``, ``markers3d.csv``,
``joints.csv``, ``quality.json``, ``triangulation.json``, ``metrics.json``; any subset) and
writes, in ``out/report/``:

- ``path3d.png``: 3D path of the markers (and of the tip and trocar when the RCM stage ran);
- ``position.png``, ``velocity.png``, ``acceleration.png``, ``jerk.png``: per axis (and the
  magnitude for the derivatives) against time, one line per marker, filled samples marked,
  missing samples shaded;
- ``joints.png``: φ1, φ2 (rad), s3 (m) and their first and second derivatives;
- ``residuals.png``: per-camera reprojection residuals;
- ``report.html``: the quality figures of ``quality.json`` as tables, the skill metrics of
  ``metrics.json``, and every figure embedded as a base64 PNG (no external resources).

Figures are drawn with matplotlib's Agg canvas on standalone :class:`matplotlib.figure.Figure`
objects: no pyplot state, no global backend switch, nothing left open after saving.
Output is deterministic (no timestamps), so an unchanged trial gives byte-identical files.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from mocap.core.errors import MocapValueError

from .data import _load
from .figures import _FIGURE_BUILDERS, _png
from .page import _page

__all__ = ["write_report", "draw_figures", "FIGURES", "FIGURE_INPUTS", "REPORT_FORMATS"]


REPORT_FORMATS = ("png", "html")


#: Figure names, in page order (``<name>.png`` in the report folder).
FIGURES = ("path3d", "position", "velocity", "acceleration", "jerk", "joints", "dynamics", "sar", "residuals")

#: What each figure reads: the :class:`~mocap.report.data._Outputs` tables and the
#: ``quality`` sections (the JSON files and the trial's 2D data and calibration are read as
#: well). A pipeline can draw a figure before its report stage once all of these are final
#: (:mod:`mocap.pipeline.figures_ahead`); a figure reading anything more must say so here.
FIGURE_INPUTS = {
    "path3d": (("kinematics", "markers3d", "joints"), ("shaft", "rcm")),
    "position": (("kinematics", "markers3d"), ()),
    "velocity": (("kinematics", "markers3d"), ()),
    "acceleration": (("kinematics", "markers3d"), ()),
    "jerk": (("kinematics", "markers3d"), ()),
    "joints": (("joints",), ()),
    "dynamics": (("torques", "motors"), ("dynamics",)),
    "sar": (("sar_forces",), ()),
    "residuals": (("markers3d",), ("triangulation",)),
}


def draw_figures(names, outputs) -> dict:
    """Draw figures and encode them, recording the warnings each raises.

    Parameters
    ----------
    names : sequence of str
        From :data:`FIGURES`.
    outputs : mocap.report.data._Outputs

    Returns
    -------
    dict
        name -> ``(png bytes or None, text, [(warning category, message), ...])``: None and
        the reason when the outputs cannot support the figure, else the PNG and its caption.
    """
    from matplotlib import style

    drawn = {}
    for name in names:
        # matplotlib's own defaults, whatever style the calling process set (a notebook's):
        # the same figure in every process, and from one run to the next
        with warnings.catch_warnings(record=True) as caught, style.context("default"):
            warnings.simplefilter("always")
            fig, text = _FIGURE_BUILDERS[name](outputs)
            png = None if fig is None else _png(fig)
        drawn[name] = (png, text, [(w.category, w.message) for w in caught])
    return drawn


def write_report(trial_dir, *, out_dir=None, formats=REPORT_FORMATS, quality=None, staged=None,
                 preloaded=None, ahead=None, readable=None) -> dict:
    """Write a trial's figures and its HTML report.

    Parameters
    ----------
    trial_dir : path-like
        A trial folder whose ``out/`` holds the pipeline's outputs (any of
        ``kinematics.csv``, ``markers3d.csv``, ``joints.csv``, ``quality.json``;
        ``triangulation.json`` and ``metrics.json`` are used when present).
    out_dir : path-like, optional
        Where to write; default ``trial_dir/out/report``.
    formats : sequence of {"png", "html"}
        ``"png"`` writes one ``<figure>.png`` per figure (names in :data:`FIGURES`);
        ``"html"`` writes ``report.html`` with the figures embedded (it needs no PNG files).
        Without ``"png"``, figure PNGs of an earlier report in ``out_dir`` are removed: they
        were drawn from the outputs of that time, not necessarily those of the new page.
    quality : dict, optional
        The quality figures to show instead of ``out/quality.json`` (the pipeline's report
        stage runs before that file is written).
    staged : path-like, optional
        A folder of outputs not yet moved into ``out/`` (a pipeline run in progress), read
        before ``out/``.
    readable : iterable of str, optional
        The files of ``out/`` itself (relative to it, ``"markers3d.csv"``) that are the
        reported run's, the only ones of ``out/`` read and listed: the inputs a pipeline run
        read there. Default: with ``staged``, none (the run's outputs are all staged);
        without, the files ``out/quality.json`` records (its ``outputs``, ``read_from_out``
        and ``changed_after_run`` files: docs/formats.md), or every file when it records no
        run. Files of an earlier run left in ``out/`` are thus never read as this run's.
    preloaded : dict, optional
        Objects already in memory that were just written to some of the output files,
        by file name: ``"kinematics.csv"`` (:class:`~mocap.core.types.Kinematics`),
        ``"markers3d.csv"`` (:class:`~mocap.io.markers3d.Markers3D`), and
        ``"joints.csv"``, ``"torques.csv"``, ``"motors.csv"``, ``"sar_forces.csv"``
        (pandas DataFrames with the files' columns), and the trial's 2D data by its file
        name (``"points2d.csv"``, :class:`~mocap.core.types.Observations2D` as
        ``read_points2d`` returns them, for the residual figure); used instead of reading
        those files (the pipeline's report stage passes what it read and wrote: reading
        120 MB of CSV again took a 10-minute trial's report 2.5 s).
    ahead : object, optional
        Figures drawn elsewhere from these same outputs (the pipeline draws them in a
        second process while its later stages run:
        :class:`mocap.pipeline.figures_ahead.FiguresAhead`): ``ahead.names()`` gives the
        figures it will provide, and ``ahead.collect()``, called once the others are drawn
        here, returns them as :func:`draw_figures` does (one it fails to give is drawn
        here). Warnings are raised here in page order either way.

    Returns
    -------
    dict
        Paths written: figure name -> PNG path, and ``"html"`` -> the page. Figures that
        the outputs cannot support (no ``joints.csv`` for a kinematics-only trial ...) are
        left out, and the page says why.

    Raises
    ------
    InputFileError
        When the trial folder or its ``out/`` is absent or holds nothing to report, or a
        file there cannot be read (naming the file, row and field).
    MocapValueError
        On an unknown format.
    """
    from mocap.io.atomic import atomic_write, write_text_atomic

    formats = (formats,) if isinstance(formats, str) else tuple(formats)
    unknown = [f for f in formats if f not in REPORT_FORMATS]
    if unknown or not formats:
        raise MocapValueError(f"report: unknown format {unknown[0]!r}; expected 'png' and/or 'html'" if unknown
                              else "report: no format given; expected 'png' and/or 'html'")
    o = _load(trial_dir, staged, preloaded, readable=readable)
    if quality is not None:
        from mocap.io.atomic import to_jsonable

        o.quality = to_jsonable(quality)
    out_dir = Path(out_dir) if out_dir is not None else o.out.out / "report"
    figures, skipped = {}, {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        drawn = _draw_with(ahead, o)
        for name in FIGURES:
            png, text, raised = drawn[name]
            for category, message in raised:
                warnings.warn(message, category)
            if png is None:
                skipped[name] = text
            else:
                figures[name] = (png, text)
    # Warnings raised while drawing belong on the page too, and are passed on to the caller.
    if caught and o.quality is not None:
        listed = [str(w) for w in o.quality.get("warnings") or []]
        o.quality["warnings"] = listed + [m for m in dict.fromkeys(str(w.message) for w in caught) if m not in listed]
    for w in caught:
        warnings.warn(w.message if isinstance(w.message, Warning) else str(w.message), w.category, stacklevel=2)
    notes = changed_after_run_notes(o.quality)
    rcm_skipped = "rcm" in ((o.quality or {}).get("skipped") or {})
    if o.joints is None and rcm_skipped:
        notes.append("No joints.csv: the RCM stage skipped (see the stages skipped above), so the joint figures "
                     "and RCM tables are left out.")
    elif o.joints is None:
        notes.append("No joints.csv: this trial was not run through the RCM and export stages "
                     "(e.g. pipelines/kinematics.toml), so the joint figures and RCM tables are left out.")
    if o.kinematics is None:
        notes.append("No kinematics.csv: no filtered positions or derivatives; run a pipeline with the fill, "
                     "lowpass, derivatives and write_kinematics stages.")
    if "residuals" in figures and "the trial's 2D data could not be reprojected" in figures["residuals"][1]:
        notes.append("The residual figure shows summaries only: the trial's 2D data and calibration could not "
                     "be reprojected (moved, changed, or a trial that starts from 3D data).")
    written = {}
    if "png" in formats:
        for name, (png, _) in figures.items():
            path = out_dir / f"{name}.png"
            with atomic_write(path, "wb") as fh:
                fh.write(png)
            written[name] = path
    if "html" in formats:
        path = out_dir / "report.html"
        write_text_atomic(path, _page(o, figures, skipped, notes))
        written["html"] = path
    # A figure PNG not written now is an earlier report's (a figure skipped this time, or
    # none drawn: the page embeds its own), drawn from the outputs of that time.
    for name in FIGURES:
        stale = out_dir / f"{name}.png"
        if name not in written and stale.is_file():
            stale.unlink()
    return written


def changed_after_run_notes(quality) -> list:
    """One sentence per entry of ``changed_after_run`` of quality.json: a standalone command that
    rewrote outputs after the pipeline run (:mod:`mocap.pipeline.record`)."""
    notes = []
    for entry in (quality or {}).get("changed_after_run") or []:
        if not isinstance(entry, dict):
            continue
        opts = " ".join((f"--{k.replace('_', '-')}" if v else f"--no-{k.replace('_', '-')}")
                        if isinstance(v, bool) else f"--{k.replace('_', '-')} {v}"
                        for k, v in (entry.get("options") or {}).items() if v is not None)
        files = ", ".join(entry.get("files") or [])
        notes.append(f"Changed after the pipeline run: `{entry.get('command', '?')}{' ' + opts if opts else ''}` "
                     f"rewrote {files or 'some outputs'}; outputs the pipeline computed from them were not redone "
                     "(the next `mocap run` runs this trial again).")
    return notes


def _draw_with(ahead, o) -> dict:
    """Every figure, as :func:`draw_figures` returns them: those ``ahead`` does not provide
    drawn here first, then its own collected (and any it failed to give drawn here)."""
    elsewhere = set(ahead.names()) if ahead is not None else set()
    drawn = draw_figures([n for n in FIGURES if n not in elsewhere], o)
    if elsewhere:
        drawn.update({n: v for n, v in ahead.collect().items() if n in elsewhere})
        drawn.update(draw_figures([n for n in FIGURES if n not in drawn], o))
    return drawn
