"""A trial folder: ``trial.toml`` (optional), 2D or 3D marker data, ``out/``.

Every key of ``trial.toml`` has a default (docs/formats.md), so a folder holding only
``points2d.csv`` next to ``../calib/calibration.json`` is a valid trial.

The set-up shared by a session's trials (the robot's RCM frame, a fixed trocar) may be
stated once in ``session.toml`` in the trial's parent folder (beside ``calib/``); a
trial inherits it, and its own ``trial.toml`` overrides it key by key.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import InputFileError
from ..core.hints import did_you_mean
from ..core.params import STEP_PARAMETERS, check_value
from .toml import read_toml

TRIAL_FILE = "trial.toml"
#: The session's set-up, in the trial's parent folder, inherited by every trial.
SESSION_FILE = "session.toml"
POINTS2D_FILES = ("points2d.csv", "xypts.csv")
#: A trial's own 3D data, read instead of 2D data (the first present, in this order).
MARKERS3D_FILES = ("markers3d.csv", "markers3d.c3d", "markers3d.trc")

#: Every key trial.toml may hold, per table ("" is the top level), with the kind of value
#: (mocap.core.params; "any": checked by the stage that reads it, e.g. ``[video]`` by digitize).
#: ``[sar]``, ``[dynamics]`` and ``[metrics]`` hold step parameters: the runner checks them by
#: the kinds declared for those steps (mocap.core.params.STEP_PARAMETERS) with the same check.
TRIAL_SCHEMA = {
    "": {"rate_hz": "positive", "calibration": "str", "tool": "table", "rcm": "table", "gaps": "table",
         "lowpass": "table", "video": "table", "dltdv": "table", "sar": "table", "dynamics": "table",
         "metrics": "table"},
    # the tip lies beyond the distal marker, along the shaft away from the proximal one
    "tool": {"markers": "names", "tip_offset_m": "non-negative", "marker_spacing_m": "positive"},
    "rcm": {"trocar_m": "any", "frame_rotation": "matrix3"},
    # the keys that override step parameters have the kinds of those parameters
    "gaps": {"max_gap_s": STEP_PARAMETERS["fill"]["max_gap_s"]},
    "lowpass": {"cutoff_hz": STEP_PARAMETERS["lowpass"]["cutoff_hz"], "order": STEP_PARAMETERS["lowpass"]["order"]},
    "dltdv": {"markers": "names", "cameras": "names", "image_height_px": "positive", "camera_profile": "str"},
    "video": {"files": "table", "threshold": "any", "min_area_px": "any", "max_area_px": "any",
              "min_roundness": "any", "max_jump_px": "any", "max_residual_px": "any",
              "reflection_mask": "bool", "overlay": "any", "roi": "table", "mask": "table", "seed": "table"},
}
KNOWN_KEYS = set(TRIAL_SCHEMA[""])

#: Every key session.toml may hold: the set-up its trials share (a trial.toml key of the
#: same name overrides it for that trial).
SESSION_SCHEMA = {
    "": {"rcm": "table"},
    "rcm": {"trocar_m": "any", "frame_rotation": "matrix3"},
}


@dataclass(frozen=True)
class TrialConfig:
    """Settings of one trial, with docs/formats.md's defaults.

    Attributes are SI. ``raw`` keeps the whole parsed TOML for stages that read their
    own tables (``[rcm]``, ``[video]`` ...).
    """

    folder: Path
    rate_hz: float = 100.0
    calibration: Path | None = None
    tool_markers: tuple = ("T1", "T2")
    tip_offset_m: float = 0.25
    marker_spacing_m: float | None = None
    trocar: object = "estimate"
    max_gap_s: float = 0.2
    cutoff_hz: float | str = 5.0       # or "auto" (Winter's residual analysis)
    filter_order: int = 4
    dltdv_markers: tuple | None = None
    dltdv_cameras: tuple | None = None
    image_height_px: float | None = None
    #: easyWand / DLTdv8 camera profile (``[dltdv] camera_profile``): raw pixels are undistorted with it.
    camera_profile: Path | None = None
    raw: dict = field(default_factory=dict)
    out_dir: Path | None = None
    #: RCM axes (columns, calibration frame) stated by trial.toml or session.toml, else None.
    frame_rotation: tuple | None = None
    #: Where ``frame_rotation`` and ``trocar`` come from: "trial", "session" or None (not stated).
    frame_from: str | None = None
    trocar_from: str | None = None
    #: The session.toml the trial inherits from (None when there is none).
    session_file: Path | None = None

    @property
    def setup_files(self) -> tuple:
        """The settings files the trial reads: trial.toml, and session.toml and the camera profile when present."""
        return ((self.folder / TRIAL_FILE,) + ((self.session_file,) if self.session_file else ())
                + ((self.camera_profile,) if self.camera_profile else ()))

    def setting_path(self, source: str | None) -> Path:
        """The file a setting of ``source`` ("trial" or "session") was read from."""
        return self.session_file if source == "session" and self.session_file else self.folder / TRIAL_FILE

    @property
    def out(self) -> Path:
        """Where outputs are written: ``folder/out``, or a staging folder during a pipeline run."""
        return self.out_dir if self.out_dir is not None else self.folder / "out"

    def points2d_path(self) -> Path:
        """The trial's 2D data file (``points2d.csv``, else ``xypts.csv``)."""
        for name in POINTS2D_FILES:
            if (self.folder / name).is_file():
                return self.folder / name
        raise InputFileError(self.folder, f"no 2D marker data: expected {' or '.join(POINTS2D_FILES)} in the trial folder")


def _get(table, key, kind, path, default, section=""):
    """``table[key]`` checked against ``kind`` (:func:`mocap.core.params.check_value`), or ``default``."""
    if key not in table:
        return default
    return check_value(table[key], kind, path, f"{section}.{key}" if section else key)


def read_trial(folder) -> TrialConfig:
    """Read ``folder/trial.toml`` (all keys optional) and check its values.

    Parameters
    ----------
    folder : path-like
        A trial folder.

    Returns
    -------
    TrialConfig
        Rate (Hz), calibration path, tool markers and tip offset (m), trocar, gap and filter
        settings, with formats.md's defaults for absent keys.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputFileError(folder, "trial folder not found")
    path = folder / TRIAL_FILE
    raw: dict = {}
    if path.is_file():
        raw = read_toml(path)
    check_trial_keys(raw, path)
    session_path = folder.parent / SESSION_FILE
    session = read_session(session_path) if session_path.is_file() else {}
    tool = _get(raw, "tool", "table", path, {})
    rcm = _get(raw, "rcm", "table", path, {})
    setup = {"trocar_m": (None, None), "frame_rotation": (None, None)}
    for source, table, where in (("session", session.get("rcm", {}), session_path), ("trial", rcm, path)):
        for key in setup:
            if key in table:
                setup[key] = (source, table[key])
                if key == "trocar_m":
                    _check_trocar(table[key], where)
    trocar_from, trocar = setup["trocar_m"]
    frame_from, frame = setup["frame_rotation"]
    trocar = "estimate" if trocar is None else trocar
    gaps = _get(raw, "gaps", "table", path, {})
    lowpass = _get(raw, "lowpass", "table", path, {})
    dltdv = _get(raw, "dltdv", "table", path, {})
    calib = _get(raw, "calibration", "str", path, "../calib/calibration.json")
    return TrialConfig(
        folder=folder,
        rate_hz=_get(raw, "rate_hz", "positive", path, 100.0),
        calibration=Path(os.path.normpath(folder / calib)),
        tool_markers=_get(tool, "markers", "names", path, ("T1", "T2"), "tool"),
        tip_offset_m=_get(tool, "tip_offset_m", TRIAL_SCHEMA["tool"]["tip_offset_m"], path, 0.25, "tool"),
        marker_spacing_m=_get(tool, "marker_spacing_m", "positive", path, None, "tool"),
        trocar=trocar if trocar == "estimate" else tuple(float(v) for v in trocar),
        max_gap_s=_get(gaps, "max_gap_s", TRIAL_SCHEMA["gaps"]["max_gap_s"], path, 0.2, "gaps"),
        cutoff_hz=_get(lowpass, "cutoff_hz", TRIAL_SCHEMA["lowpass"]["cutoff_hz"], path, 5.0, "lowpass"),
        filter_order=_get(lowpass, "order", TRIAL_SCHEMA["lowpass"]["order"], path, 4, "lowpass"),
        dltdv_markers=_get(dltdv, "markers", "names", path, None, "dltdv"),
        dltdv_cameras=_get(dltdv, "cameras", "names", path, None, "dltdv"),
        image_height_px=_get(dltdv, "image_height_px", "positive", path, None, "dltdv"),
        camera_profile=(None if "camera_profile" not in dltdv else
                        Path(os.path.normpath(folder / _get(dltdv, "camera_profile", "str", path, None, "dltdv")))),
        raw=raw,
        frame_rotation=None if frame is None else tuple(tuple(float(v) for v in row) for row in frame),
        frame_from=frame_from,
        trocar_from=trocar_from,
        session_file=session_path if session_path.is_file() else None,
    )


def _check_trocar(trocar, path) -> None:
    if not (trocar == "estimate" or (isinstance(trocar, list) and len(trocar) == 3
                                     and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in trocar))):
        raise InputFileError(path, f"expected \"estimate\" or [x, y, z] in metres, got {trocar!r}", field="rcm.trocar_m")


def read_session(path) -> dict:
    """Read and check a ``session.toml`` (docs/formats.md): the set-up every trial beside it inherits.

    Parameters
    ----------
    path : path-like
        The file (``<session>/session.toml``).

    Returns
    -------
    dict
        The parsed TOML (``{"rcm": {"frame_rotation": ..., "trocar_m": ...}}``, keys optional).

    Raises
    ------
    InputFileError
        Not TOML, an unknown key (with a near-miss hint) or a value of the wrong kind.
    """
    raw = read_toml(path)
    check_trial_keys(raw, path, SESSION_SCHEMA)
    _get(raw, "rcm", "table", path, {})
    return raw


def check_trial_keys(raw: dict, path, schema=None) -> None:
    """Unknown keys and wrongly typed values in trial.toml are errors, with a near-miss hint.

    A misspelt key would otherwise be ignored and its default used without a word
    (``[lowpass] cutof_hz = 2`` filtering at 5 Hz). ``schema`` is :data:`TRIAL_SCHEMA`
    by default (:data:`SESSION_SCHEMA` for session.toml).
    """
    for section, allowed in (TRIAL_SCHEMA if schema is None else schema).items():
        table = raw if section == "" else raw.get(section)
        if not isinstance(table, dict):
            continue                        # absent, or not a table: _get says so
        for key in table:
            name = f"{section}.{key}" if section else key
            if key not in allowed:
                where = f"[{section}]" if section else "the top level"
                raise InputFileError(path, f"unknown key{did_you_mean(key, allowed)}; {where} takes: "
                                           f"{', '.join(allowed)}", field=name)
            kind = allowed[key]
            if kind != "any":
                _get(table, key, kind, path, None, section)
