"""The state one trial's pipeline steps pass to each other."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap.core.errors import MocapValueError


@dataclass
class TrialState:
    """What the steps of one trial pass to each other.

    Arrays follow the stage modules' conventions: ``(T, M, 3)`` positions in metres,
    ``(T, M)`` status codes (``mocap.conditioning.MEASURED / FILLED / MISSING``).
    """

    cfg: object                      # mocap.io.trial.TrialConfig
    markers3d: object = None         # mocap.io.markers3d.Markers3D
    filled_m: np.ndarray | None = None
    status: np.ndarray | None = None
    filtered_m: np.ndarray | None = None
    kinematics: object = None        # mocap.io.kinematics.Kinematics
    joints: dict | None = None
    quality: dict = field(default_factory=dict)
    outputs: list = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        return self.cfg.rate_hz

    def require(self, attr, step):
        if getattr(self, attr) is None:
            raise MocapValueError(f"pipeline step {step!r} needs {attr} from an earlier step")
        return getattr(self, attr)
