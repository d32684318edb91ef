"""What a trial's ``out/`` folder holds, read once for the figures and the page."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError
from mocap.core.vocabulary import (
    FILLED,
    JOINT_COLUMNS,
    JOINT_NAMES,
    JOINT_UNITS,
    MEASURED,
    MISSING,
    RECONSTRUCTED,
    STATUS_CODES,
)

JOINTS = tuple(zip(JOINT_COLUMNS, ("φ1", "φ2", "s3"), (JOINT_UNITS[j] for j in JOINT_NAMES)))
"""(column, symbol, unit) of each RCM joint, for axis labels."""


@dataclass
class _Outputs:
    """What a trial's ``out/`` folder holds (None where a file is absent)."""

    trial_dir: Path
    out: Path
    quality: dict | None = None
    triangulation: dict | None = None
    metrics: dict | None = None
    kinematics: object = None            # mocap.io.kinematics.Kinematics
    markers3d: object = None             # mocap.io.markers3d.Markers3D
    joints: object = None                # pandas.DataFrame
    torques: object = None               # pandas.DataFrame (torques.csv)
    motors: object = None                # pandas.DataFrame (motors.csv)
    sar_forces: object = None            # pandas.DataFrame (sar_forces.csv)
    held: dict = field(default_factory=dict)  # objects in memory for files not read (write_report preloaded=)
    notes: list = field(default_factory=list)

    @property
    def rate_hz(self) -> float | None:
        r = (self.quality or {}).get("rate_hz")
        return float(r) if isinstance(r, (int, float)) and r > 0 else None


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputFileError(path, f"not valid JSON ({exc.msg})", row=exc.lineno) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"cannot be read ({exc})") from None
    if not isinstance(body, dict):
        raise InputFileError(path, "expected a JSON object")
    return body


class _Folders:
    """``out/`` files, looked up first in a staging folder (a pipeline run in progress).

    ``readable`` names the files of ``out/`` itself (relative to it) that belong to the run
    being reported, the only ones read; None: every file (an ``out/`` that records no run).
    A file of an earlier run, or a user's own, reads as absent.
    """

    def __init__(self, out: Path, staged: Path | None, readable=None):
        self.out, self.staged = out, staged
        self.readable = None if readable is None else frozenset(readable)

    def __truediv__(self, name) -> Path:
        if self.staged is not None and (self.staged / name).is_file():
            return self.staged / name
        if self.readable is None or str(name) in self.readable:
            return self.out / name
        return self.out / ".not-of-this-run" / name       # no such file

    def is_dir(self) -> bool:
        return self.out.is_dir() or (self.staged is not None and self.staged.is_dir())

    def iterdir(self):
        """The readable entries of the two folders, by name (staged ones first)."""
        seen = {}
        if self.out.is_dir():
            for p in self.out.iterdir():
                if self.readable is None or p.name in self.readable:
                    seen[p.name] = p
        if self.staged is not None and self.staged.is_dir():
            for p in self.staged.iterdir():
                seen[p.name] = p
        return iter(seen.values())


#: The tables of :class:`_Outputs`, by the file each comes from.
TABLE_FILES = {"kinematics": "kinematics.csv", "markers3d": "markers3d.csv", "joints": "joints.csv",
               "torques": "torques.csv", "motors": "motors.csv", "sar_forces": "sar_forces.csv"}


def _load(trial_dir, staged=None, preloaded=None, fields=None, readable=None) -> _Outputs:
    """Read a trial's outputs; ``preloaded`` maps a file name (``"kinematics.csv"``,
    ``"markers3d.csv"``, ``"joints.csv"`` ...) to the object just written there, used
    instead of reading it. ``fields`` names the tables to load (keys of
    :data:`TABLE_FILES`; default all), the JSON files being read in any case.

    ``readable``: the files of ``out/`` that are the reported run's (relative to ``out/``;
    staged files always are). Default: with ``staged``, none; without, those that
    ``out/quality.json`` records (:func:`mocap.io.published.recorded_files`), or every file
    when it records no run."""
    wanted = set(TABLE_FILES) if fields is None else set(fields)
    preloaded = preloaded or {}
    trial_dir = Path(trial_dir)
    if not trial_dir.is_dir():
        raise InputFileError(trial_dir, "trial folder not found")
    if readable is None and staged is None:
        from mocap.io.published import recorded_files

        readable = recorded_files(trial_dir / "out")
    elif readable is None:
        readable = ()
    out = _Folders(trial_dir / "out", Path(staged) if staged is not None else None, readable)
    expected = "kinematics.csv, markers3d.csv, joints.csv or quality.json"
    hint = "run `mocap run PIPELINE TRIAL_DIR` (e.g. pipelines/joint-inputs.toml) first"
    if out.out.is_file() and staged is None:
        raise InputFileError(out.out, "output folder not usable: this is a file, not a folder; remove or rename it")
    if not out.is_dir():
        raise InputFileError(out.out, f"nothing to report: the folder does not exist (expected {expected}); {hint}")
    names = ("kinematics.csv", "markers3d.csv", "joints.csv", "quality.json")
    if not any((out / n).is_file() for n in names):
        raise InputFileError(out.out, f"nothing to report: expected {expected} in this folder; {hint}")
    o = _Outputs(trial_dir=trial_dir, out=out, held=dict(preloaded))
    o.quality = _read_json(out / "quality.json")
    o.triangulation = _read_json(out / "triangulation.json")
    o.metrics = _read_json(out / "metrics.json")
    from mocap.core.types import ResultTable
    from mocap.io.kinematics import read_kinematics
    from mocap.io.markers3d import read_markers3d
    from mocap.io.results import read_joints, read_motors, read_sar_forces, read_torques

    tables = {"joints": read_joints, "torques": read_torques, "motors": read_motors, "sar_forces": read_sar_forces}
    readers = {"kinematics": read_kinematics, "markers3d": lambda p: read_markers3d(p, rate_hz=o.rate_hz),
               **{k: (lambda p, read=read: read(p).to_dataframe()) for k, read in tables.items()}}
    for attr, name in TABLE_FILES.items():
        if attr not in wanted:
            continue
        if name in preloaded:          # a typed table of mocap.io.results is used as its DataFrame
            held = preloaded[name]
            setattr(o, attr, held.to_dataframe() if isinstance(held, ResultTable) else held)
        elif (out / name).is_file():
            setattr(o, attr, readers[attr](out / name))
    return o


def _time(t, frames, rate_hz):
    t = np.asarray(t, dtype=float)
    if np.isnan(t).any() and rate_hz:
        t = np.where(np.isnan(t), np.asarray(frames, float) / rate_hz, t)
    return t


def _status_codes(series, n) -> np.ndarray:
    """Status text column (measured / filled / missing) to codes; measured when absent."""
    if series is None:
        return np.zeros(n, dtype=np.int8)
    import pandas as pd

    # Per distinct value, not per row (a handful of names over 60,000 rows).
    idx, names = pd.factorize(series.astype(str), use_na_sentinel=False)
    codes = np.array([STATUS_CODES.get(str(v).strip().lower(), MISSING) for v in names], dtype=np.int8)
    return codes[idx] if idx.size else np.zeros(0, dtype=np.int8)


def _positions(o: _Outputs):
    """(t, positions (T, M, 3), status (T, M), markers, what) from kinematics, else markers3d."""
    if o.kinematics is not None:
        k = o.kinematics
        return _time(k.time_s, k.frames, o.rate_hz), k.position_m, k.status, k.markers, "filtered"
    if o.markers3d is not None:
        m = o.markers3d
        status = np.where(np.isfinite(m.points_m).all(axis=-1), MEASURED, MISSING).astype(np.int8)
        return _time(m.time_s, m.frames, o.rate_hz), m.points_m, status, m.markers, "triangulated, unfiltered"
    return None


def _tip(o: _Outputs):
    j = o.joints
    if j is None or not all(f"tip_{a}_m" in j.columns for a in "xyz"):
        return None
    tip = j[[f"tip_{a}_m" for a in "xyz"]].to_numpy(float)
    st = _status_codes(j["status"] if "status" in j.columns else None, len(j))
    return np.where((st == MISSING)[:, None], np.nan, tip), st


def _trocar(o: _Outputs):
    tr = ((o.quality or {}).get("rcm") or {}).get("trocar_m")
    if isinstance(tr, list) and len(tr) == 3 and all(isinstance(v, (int, float)) for v in tr):
        return np.asarray(tr, dtype=float)
    return None


def _moving_rms(e, window, *, pool=False):
    """RMS over a centred moving window of ``window`` samples along axis 0, ignoring NaN.

    ``e`` (T,) or (T, K); with ``pool`` the K columns are pooled into one. Returns (T, K)
    (or (T, 1)), NaN where the window holds no finite sample.
    """
    e = np.asarray(e, dtype=float)
    e = e[:, None] if e.ndim == 1 else e.reshape(len(e), -1)
    finite = np.isfinite(e)
    sq = np.where(finite, e * e, 0.0)
    cnt = finite.astype(float)
    if pool:
        sq, cnt = sq.sum(axis=1, keepdims=True), cnt.sum(axis=1, keepdims=True)
    zero = np.zeros((1, sq.shape[1]))
    cs = np.concatenate([zero, np.cumsum(sq, axis=0)])
    cn = np.concatenate([zero, np.cumsum(cnt, axis=0)])
    n = e.shape[0]
    lo = np.clip(np.arange(n) - window // 2, 0, n)
    hi = np.clip(np.arange(n) + window - window // 2, 0, n)
    count = cn[hi] - cn[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0.5, np.sqrt(np.maximum(cs[hi] - cs[lo], 0.0) / np.maximum(count, 1.0)), np.nan)


def _camera_residuals(o: _Outputs):
    """Per-camera reprojection residuals (px) of the triangulated points: (cameras, frames, (C, T, M)).

    Reprojects ``markers3d.csv`` through the trial's calibration and compares with its 2D data.
    None when that is not possible (3D-only trial, inputs moved, or data that no longer match).
    """
    if o.markers3d is None or o.triangulation is None:
        return None
    from mocap.camera.cameraset import CameraSet
    from mocap.io.points2d import read_points2d
    from mocap.io.trial import read_trial

    try:
        cfg = read_trial(o.trial_dir)
        path = cfg.points2d_path()
        obs = o.held.get(path.name)
        if obs is None:
            obs = read_points2d(path, image_height_px=cfg.image_height_px, marker_names=cfg.dltdv_markers,
                                require_frame=path.name == "points2d.csv")
        cams = CameraSet.for_trial(cfg).subset(obs.cameras)
    except (OSError, ValueError, KeyError):
        return None
    m = o.markers3d
    if set(obs.markers) != set(m.markers) or not np.isin(obs.frames, m.frames).all():
        return None
    pts = m.points_m[np.searchsorted(m.frames, obs.frames)][:, [m.markers.index(k) for k in obs.markers]]
    err = np.linalg.norm(obs.uv - cams.project(pts), axis=-1)           # (C, T, M), NaN where unseen
    return obs.cameras, obs.frames, err


def _status_counts(o: _Outputs):
    """Samples per marker by status, of the positions the figures draw (kinematics.csv, else
    markers3d.csv): ``(markers, {marker: {"frames", "measured", "filled", "missing", "reconstructed"}})``,
    or None. The markers table and the figure captions both count from here, so they agree."""
    src = _positions(o)
    if src is None:
        return None
    _, _, st, markers, _ = src
    counts = {}
    for i, name in enumerate(markers):
        s = np.asarray(st[:, i])
        counts[name] = {"frames": int(s.size), "measured": int(np.sum(s == MEASURED)),
                        "filled": int(np.sum(s == FILLED)), "missing": int(np.sum(s == MISSING)),
                        "reconstructed": int(np.sum(s == RECONSTRUCTED))}
    return tuple(markers), counts


def _saturation(o: _Outputs) -> dict:
    """Per drive of motors.csv: ``{joint: (samples with the voltage clamp hit, samples)}``."""
    mo = o.motors
    if mo is None or not len(mo):
        return {}
    return {c[: -len("_saturated")]: (int((mo[c].to_numpy(float) > 0).sum()), int(len(mo)))
            for c in mo.columns if c.endswith("_saturated")}


def _bridged(o: _Outputs):
    """(frames bridged by the dynamics stage, frames of torques.csv), or None."""
    tq = o.torques
    if tq is None or "bridged" not in tq.columns:
        return None
    return int((tq["bridged"].to_numpy(float) > 0).sum()), int(len(tq))
