"""What running a pipeline on one trial came to: :class:`TrialResult`.

Made by the runner (:func:`mocap.pipeline.runner.run_trial`) and, for a trial whose task was
lost, by the Dask dispatch (:mod:`mocap.pipeline.cluster`), which therefore need not import
the runner.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class TrialResult:
    """Outcome of one trial: ``status`` is ok, failed or up-to-date; ``moved``: the files of an
    earlier run that its publication set aside in ``out/previous/`` (relative to ``out/``)."""

    trial: str
    status: str
    reason: str = ""
    figures: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    seconds: float = 0.0
    bad_input: bool = False
    moved: list = field(default_factory=list)
