"""The state one trial's pipeline steps pass to each other."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError

DEFAULT_TOOL_MARKERS = ("T1", "T2")
"""The tool markers assumed when trial.toml names none (docs/formats.md, trial.toml)."""


@dataclass
class TrialState:
    """What the steps of one trial pass to each other.

    Arrays follow the stage modules' conventions: ``(T, M, 3)`` positions in metres,
    ``(T, M)`` status codes (``mocap.conditioning.MEASURED / FILLED / MISSING``).

    ``skipped`` maps a stage name to the reason it did nothing (``quality.json``
    ``skipped``); ``caught`` is the runner's live list of warnings, so that the report
    stage can show every warning recorded before it.
    """

    cfg: object                      # mocap.io.trial.TrialConfig
    markers3d: object = None         # mocap.io.markers3d.Markers3D
    filled_m: np.ndarray | None = None
    status: np.ndarray | None = None
    filtered_m: np.ndarray | None = None
    kinematics: object = None        # mocap.io.kinematics.Kinematics
    joints: dict | None = None
    cov_m2: np.ndarray | None = None          # (T, M, 3, 3) per-sample covariance after filling
    # The reconstruct stage's samples (placed (T, M) bool, points_m, covariance_m2 with them
    # merged into the triangulated ones): the fill stage takes them as valid samples and gives
    # them the status RECONSTRUCTED; markers3d stays the triangulated data.
    reconstruction: dict | None = None
    fill_weights: object = None               # mocap.conditioning.gaps.FillWeights of that fill
    kinematics_cov: dict | None = None        # position/velocity/acceleration/jerk (T, M, 3, 3)
    position_kernel: np.ndarray | None = None  # the low-pass's impulse response (its noise correlation)
    position_sos: np.ndarray | None = None     # the low-pass's second-order sections (None: no filter)
    quality: dict = field(default_factory=dict)
    outputs: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    caught: list = field(default_factory=list)
    # What this run read or wrote, by file name ("points2d.csv", "joints.csv" DataFrame ...):
    # the report stage draws them without reading the files again.
    tables: dict = field(default_factory=dict)
    figures_ahead: object = None     # mocap.pipeline.figures_ahead.FiguresAhead, when the report draws ahead
    # Files of the trial's out/ this run read as inputs (relative to out/: "markers3d.csv"):
    # kept there at publication, and the only files of out/ the report stage reads.
    read_from_out: list = field(default_factory=list)

    @property
    def rate_hz(self) -> float:
        return self.cfg.rate_hz

    def require(self, attr, step):
        if getattr(self, attr) is None:
            raise MocapValueError(f"pipeline step {step!r} needs {attr} from an earlier step")
        return getattr(self, attr)

    def skip(self, stage: str, reason: str) -> None:
        """Record that ``stage`` did nothing, and why (shown in quality.json and the report)."""
        self.skipped[stage] = reason

    def warning_messages(self) -> list:
        """The warnings recorded so far in this trial's run, each once, in order."""
        seen, out = set(), []
        for w in self.caught:
            m = str(getattr(w, "message", w))
            if m not in seen:
                seen.add(m)
                out.append(m)
        return out

    def _marker_names(self) -> tuple:
        for src in (self.kinematics, self.markers3d):
            if src is not None:
                return tuple(src.markers)
        return ()

    def tool_markers_for(self, stage: str, names=None):
        """The tool's shaft markers for a stage that needs the tool, or None after recording
        why the stage skips.

        The markers come from ``names`` (a pipeline parameter), else trial.toml
        ``[tool] markers``, else the default ``T1, T2``. Markers that trial.toml names must
        be in the data (an error naming the field otherwise: the trial contradicts its own
        file); markers from the pipeline or the default that the data lacks make the stage
        skip, so that one pipeline runs on any 3D source.
        """
        raw_tool = self.cfg.raw.get("tool") if isinstance(self.cfg.raw.get("tool"), dict) else {}
        in_data = self._marker_names()
        if names:
            names, source = tuple(names), "the pipeline's"
        elif "markers" in raw_tool:
            names, source = tuple(self.cfg.tool_markers), "trial.toml"
        else:
            names, source = DEFAULT_TOOL_MARKERS, "default"
        missing = [n for n in names if n not in in_data]
        if source == "trial.toml":
            from mocap.core.hints import did_you_mean

            where = self.cfg.folder / "trial.toml"
            if missing:
                listed = ", ".join(in_data[:12]) + (" ..." if len(in_data) > 12 else "")
                raise InputFileError(where, f"tool marker {missing[0]!r} is not in the trial's data"
                                            f"{did_you_mean(missing[0], in_data)} (it has {listed})",
                                     field="tool.markers")
            if len(names) < 2:
                raise InputFileError(where, "the tool needs at least two shaft markers", field="tool.markers")
            return names
        if missing or len(names) < 2:
            if source == "default":
                why = (f"the trial names no tool markers (trial.toml [tool] markers) and the data has no "
                       f"{' / '.join(names)} (the default tool markers)")
            else:
                why = f"the tool markers {', '.join(names)} named by the pipeline are not all in the data"
            self.skip(stage, f"needs the tool: {why}")
            return None
        return names

    def skip_after(self, stage: str, upstream: str) -> bool:
        """Skip ``stage`` (and return True) when the ``upstream`` stage it needs was skipped."""
        if upstream in self.skipped:
            self.skip(stage, f"needs the output of the {upstream} stage, which skipped")
            return True
        return False
