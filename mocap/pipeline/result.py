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
    earlier run that its publication set aside in ``out/previous/`` (relative to ``out/``).

    ``verdict`` (:mod:`mocap.pipeline.verdict`) is ``ok``, ``doubtful`` or ``failed``, with its
    ``verdict_reasons``; an up-to-date trial keeps the verdict of the run that made its outputs.
    """

    trial: str
    status: str
    reason: str = ""
    figures: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    seconds: float = 0.0
    bad_input: bool = False
    moved: list = field(default_factory=list)
    verdict: str = ""
    verdict_reasons: list = field(default_factory=list)
    #: The warnings the trial's run recorded (quality.json ``warnings``); by default
    #: ``len(warnings)`` (an up-to-date trial counts those of its recorded run, not re-shown).
    n_warnings: int = -1

    def __post_init__(self):
        if self.n_warnings < 0:
            self.n_warnings = len(self.warnings)
        if self.status == "failed":      # every way a trial fails (the runner, a lost Dask task)
            self.verdict = "failed"
            self.verdict_reasons = self.verdict_reasons or [self.reason]

    @property
    def first_reason(self) -> str:
        """The batch table's ``reason``: the verdict's first reason, else the status's."""
        return self.verdict_reasons[0] if self.verdict_reasons else self.reason
