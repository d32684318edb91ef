"""Trial report: figures (PNG) and one self-contained HTML page from a trial's ``out/`` files.

:func:`write_report` is the entry point (:mod:`~mocap.report.write`); the figures are in
:mod:`~mocap.report.figures`, the page in :mod:`~mocap.report.page`, and what they read in
:mod:`~mocap.report.data`.
"""

from .write import FIGURES, REPORT_FORMATS, write_report

__all__ = ["write_report", "FIGURES", "REPORT_FORMATS"]
