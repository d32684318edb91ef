"""Trial report: figures (PNG) and one self-contained HTML page from a trial's ``out/`` files.

:func:`write_report` is the entry point (:mod:`~mocap.report.write`); the figures are in
:mod:`~mocap.report.figures`, the page in :mod:`~mocap.report.page`, and what they read in
:mod:`~mocap.report.data`.
"""

from .write import FIGURE_INPUTS, FIGURES, REPORT_FORMATS, draw_figures, write_report

__all__ = ["write_report", "draw_figures", "FIGURES", "FIGURE_INPUTS", "REPORT_FORMATS"]
