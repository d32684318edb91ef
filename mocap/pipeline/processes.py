"""Questions about the processes of this machine, for the sweeps of what dead runs left behind.

The staging sweep (:func:`mocap.pipeline.runner.sweep_stale_staging`) and the figure
worker's request folders (:mod:`mocap.pipeline.figures_ahead`) name their folders after the
process that made them; a folder whose process is gone is removed. This module imports
nothing of mocap, so that both may use it whatever their order.
"""

from __future__ import annotations

import os


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine is running (another user's process counts)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # another user's live process
        return True
    return True
