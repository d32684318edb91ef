"""The study stage: joint envelopes and drive sizing across many processed trials.

Pure computation on arrays (no files, no printing): :mod:`.quantiles` (exact percentiles in
bounded memory), :mod:`.sizing` (the motor equations and checks), :mod:`.aggregate` (the
trial-by-trial accumulation). :mod:`mocap.pipeline.study` glues the trials' files to it.
"""

from .aggregate import QUANTITIES, Study
from .quantiles import PERCENTILES, ExactQuantiles
from .sizing import CHECKS, WINDOW_S, check_drive, motor_operating_points, window_rms, window_sums

__all__ = ["CHECKS", "ExactQuantiles", "PERCENTILES", "QUANTITIES", "Study", "WINDOW_S", "check_drive",
           "motor_operating_points", "window_rms", "window_sums"]
