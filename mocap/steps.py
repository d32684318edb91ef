"""Steps that connect files to stages: read a trial's inputs, run a stage, write its outputs.

Stage modules (``mocap.dlt``, ``mocap.conditioning``, ``mocap.rcm`` ...) never touch
files; the functions here are the glue used by the CLI and by the pipeline runner
(:mod:`mocap.pipeline`). A pipeline step takes a :class:`TrialState` and its keyword
parameters, updates the state and records what a user checks in ``state.quality``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputFileError, MocapValueError, MocapWarning


# ----------------------------------------------------------------- calibration

def find_calibration_points(calib_dir: Path) -> Path:
    for name in ("points2d.csv", "xypts.csv"):
        if (calib_dir / name).is_file():
            return calib_dir / name
    raise InputFileError(calib_dir, "no digitised control points: expected points2d.csv or xypts.csv")


def calibrate_folder(calib_dir, *, object_path=None, points_path=None, output=None, method="hartley",
                     refine=False, leave_one_out=True, image_height_px=None, dltdv_out=None):
    """Calibrate the cameras of ``calib_dir`` and write ``calibration.json``.

    Returns
    -------
    result : CalibrationResult
    output : Path
    object_path : Path
        The control-point file used (the shipped 1 m cube when the folder has none).
    """
    from .calibration import calibrate_cameras
    from .io.calibration import default_object_path, read_object, write_calibration_json, write_dltdv_coefficients
    from .io.points2d import read_points2d

    calib_dir = Path(calib_dir)
    if not calib_dir.is_dir():
        raise InputFileError(calib_dir, "calibration folder not found")
    if object_path is None:
        object_path = calib_dir / "object.csv"
        if not object_path.is_file():
            object_path = default_object_path()
    object_path = Path(object_path)
    points_path = Path(points_path) if points_path else find_calibration_points(calib_dir)
    names, xyz = read_object(object_path)
    marker_names = None
    if points_path.name.lower().startswith("xypts"):
        marker_names = names  # DLTdv point k is the object's k-th control point
    obs = read_points2d(points_path, image_height_px=image_height_px, marker_names=marker_names)
    unknown = [m for m in obs.markers if m not in names]
    if unknown:
        raise InputFileError(points_path, f"marker {unknown[0]!r} is not in the object file {object_path} "
                                          f"(it has {', '.join(names)})", field="marker")
    # One view per camera: average repeated frames of a static calibration.
    uv = np.nanmean(obs.uv, axis=1) if obs.uv.shape[1] > 1 else obs.uv[:, 0]
    idx = [obs.markers.index(m) if m in obs.markers else -1 for m in names]
    full = np.full((len(obs.cameras), len(names), 2), np.nan)
    for j, i in enumerate(idx):
        if i >= 0:
            full[:, j] = uv[:, i]
    seen = np.isfinite(full).all(axis=-1)
    for c, cam in enumerate(obs.cameras):
        if seen[c].sum() < 6:
            raise InputFileError(points_path, f"camera {cam!r} sees {int(seen[c].sum())} control points, "
                                              "at least 6 non-coplanar points are needed", field="camera")
    try:
        result = calibrate_cameras(xyz, full, camera_names=obs.cameras, marker_names=names, method=method,
                                   refine=refine, leave_one_out=leave_one_out)
    except MocapValueError as exc:
        raise InputFileError(object_path, str(exc)) from None
    output = Path(output) if output else calib_dir / "calibration.json"
    try:
        rel = str(Path(object_path).resolve().relative_to(output.parent.resolve()))
    except ValueError:
        rel = str(object_path)
    write_calibration_json(output, result.to_dict(object_file=rel))
    if dltdv_out:
        write_dltdv_coefficients(dltdv_out, result.cameras, image_height_px=image_height_px)
    return result, output, object_path


# --------------------------------------------------------------- triangulation

def load_trial_cameras(cfg, obs_cameras, *, points_path):
    """Calibration of a trial, restricted to the trial's cameras (error naming any absent)."""
    from .io.calibration import read_calibration

    cams = read_calibration(cfg.calibration, camera_names=cfg.dltdv_cameras, image_height_px=None)
    missing = [c for c in obs_cameras if c not in cams.names]
    if missing:
        raise InputFileError(points_path, f"camera {missing[0]!r} is not in the calibration {cfg.calibration} "
                                          f"(it has {', '.join(cams.names)})", field="camera")
    return cams.subset(obs_cameras)


def triangulate_trial(trial_dir, *, weighting="depth", reject_outliers=False, outlier_threshold_px=None,
                      write=True, out_dir=None):
    """Triangulate a trial's 2D observations and write ``out/markers3d.csv``.

    Returns
    -------
    markers : Markers3D
    summary : dict
        Per-camera residuals (px), share of samples reconstructed per marker, options.
    """
    from .io.markers3d import Markers3D, write_markers3d
    from .io.points2d import read_points2d
    from .io.trial import read_trial
    from .triangulate import triangulate_dlt

    cfg = read_trial(trial_dir)
    points_path = cfg.points2d_path()
    obs = read_points2d(points_path, image_height_px=cfg.image_height_px, marker_names=cfg.dltdv_markers,
                        require_frame=points_path.name == "points2d.csv")
    cams = load_trial_cameras(cfg, obs.cameras, points_path=points_path)
    tri = triangulate_dlt(cams.dlt, obs.uv, weighting=weighting, reject_outliers=reject_outliers,
                          outlier_threshold_px=outlier_threshold_px)
    markers = Markers3D(
        frames=obs.frames,
        time_s=obs.frames / cfg.rate_hz,
        markers=obs.markers,
        points_m=tri.points_m,
        residual_px=tri.residual_px,
        n_cameras=tri.n_cameras,
        cameras_used=np.moveaxis(tri.used & tri.reconstructed[None], 0, -1),
    )
    summary = triangulation_summary(tri, cameras=obs.cameras, markers=obs.markers)
    summary["options"] = {"weighting": weighting, "reject_outliers": reject_outliers,
                          "outlier_threshold_px": tri.outlier_threshold_px}
    summary["calibration"] = str(cfg.calibration)
    summary["calibration_quality"] = _calibration_figures(cfg.calibration)
    if write:
        from .io.atomic import write_json_atomic

        out = Path(out_dir) if out_dir is not None else cfg.out
        write_markers3d(out / "markers3d.csv", markers)
        write_json_atomic(out / "triangulation.json", summary)
    return markers, summary


def _calibration_figures(path) -> dict:
    """The calibration's own quality figures, when its file has them (calibration.json)."""
    import json

    try:
        body = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(body, dict):
        return {}
    out = {k: body.get(k) for k in ("reconstruction_rms_m", "leave_one_out_rms_m") if k in body}
    out["rms_px"] = {c.get("name"): c.get("rms_px") for c in body.get("cameras", []) if isinstance(c, dict)}
    return out


def triangulation_summary(tri, *, cameras, markers) -> dict:
    """Figures a user reads after triangulation."""
    per_cam = {}
    for c, name in enumerate(cameras):
        e = tri.camera_residual_px[c][tri.used[c] & tri.reconstructed]
        per_cam[name] = {
            "rms_px": float(np.sqrt(np.mean(e**2))) if e.size else None,
            "median_px": float(np.median(e)) if e.size else None,
            "n_used": int(tri.used[c].sum()),
            "n_rejected": int((np.isfinite(tri.camera_residual_px[c]) & ~tri.used[c]).sum()),
        }
    rec = tri.reconstructed
    per_marker = {
        m: {"reconstructed_share": float(rec[:, j].mean()),
            "median_residual_px": (float(np.nanmedian(tri.residual_px[:, j])) if rec[:, j].any() else None)}
        for j, m in enumerate(markers)
    }
    return {"cameras": per_cam, "markers": per_marker, "reconstructed_share": float(rec.mean()),
            "n_frames": int(rec.shape[0])}


# ------------------------------------------------------------ pipeline steps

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


def find_markers3d_input(folder: Path) -> Path | None:
    """A trial's own 3D input (formats.md: a trial that starts from 3D data)."""
    for name in ("markers3d.csv", "markers3d.c3d"):
        if (folder / name).is_file():
            return folder / name
    return None


def load_markers3d_input(state: TrialState) -> None:
    """Read 3D marker data that did not come from our triangulation."""
    cfg = state.cfg
    path = find_markers3d_input(cfg.folder)
    if path is None:
        previous = cfg.folder / "out" / "markers3d.csv"      # from an earlier `mocap triangulate`
        if previous.is_file():
            path = previous
        else:
            has_2d = any((cfg.folder / n).is_file() for n in ("points2d.csv", "xypts.csv"))
            hint = (" (the trial has 2D data: run `mocap triangulate` first, or a pipeline with a "
                    "triangulate stage)" if has_2d else "")
            raise InputFileError(cfg.folder, "no 3D marker data: expected markers3d.csv or markers3d.c3d in the "
                                             f"trial folder, or out/markers3d.csv{hint}")
    rate, field = None, "time_s"
    if path.suffix.lower() == ".c3d":
        from .io.c3d import read_c3d

        c3d = read_c3d(path)
        m, rate, field = c3d.markers3d, c3d.rate_hz, "POINT:RATE"
    else:
        from .io.markers3d import read_markers3d

        m = read_markers3d(path, rate_hz=cfg.rate_hz)
        dt = np.diff(m.time_s)
        if dt.size and np.all(np.isfinite(dt)) and np.median(dt) > 0:
            rate = 1.0 / float(np.median(dt))
            if np.max(np.abs(dt * rate - 1.0)) > 0.01:
                k = int(np.argmax(np.abs(dt * rate - 1.0)))
                raise InputFileError(path, f"time_s is not evenly spaced (step {dt[k]:.6g} s at frame "
                                           f"{m.frames[k + 1]}, expected {1 / rate:.6g} s): resample first",
                                     field="time_s")
    # One rule for every 3D file: a rate stated in trial.toml must agree with the file's;
    # without one, the file's own rate is used.
    if rate and abs(rate / cfg.rate_hz - 1.0) > 0.01:
        if "rate_hz" in cfg.raw:
            raise InputFileError(path, f"the file's rate is {rate:.6g} Hz but trial.toml says rate_hz = "
                                       f"{cfg.rate_hz:g}", field=field)
        from dataclasses import replace

        state.cfg = replace(cfg, rate_hz=float(rate))
    state.markers3d = m
    state.quality["input"] = {"source": str(path), "n_frames": int(len(m.frames)), "markers": list(m.markers)}


def step_triangulate(state: TrialState, *, weighting="depth", reject_outliers=False, outlier_threshold_px=None):
    """Triangulate the trial's 2D data; a trial that holds 3D data skips to reading it."""
    cfg = state.cfg
    has_2d = any((cfg.folder / n).is_file() for n in ("points2d.csv", "xypts.csv"))
    if not has_2d and find_markers3d_input(cfg.folder) is not None:
        load_markers3d_input(state)
        state.quality["triangulation"] = {"skipped": "the trial holds 3D data"}
        return
    markers, summary = triangulate_trial(cfg.folder, weighting=weighting, reject_outliers=reject_outliers,
                                         outlier_threshold_px=outlier_threshold_px, out_dir=cfg.out)
    state.markers3d = markers
    state.outputs += [cfg.out / "markers3d.csv", cfg.out / "triangulation.json"]
    never = [n for n, v in summary["markers"].items() if v["reconstructed_share"] == 0]
    if never:
        warnings.warn(f"marker(s) {', '.join(never)} never seen by two or more cameras: nothing reconstructed",
                      MocapWarning, stacklevel=2)
    elif summary["reconstructed_share"] < 0.5:
        warnings.warn(f"only {100 * summary['reconstructed_share']:.0f} % of the samples were reconstructed",
                      MocapWarning, stacklevel=2)
    cal = {"file": str(cfg.calibration), **summary.pop("calibration_quality", {})}
    state.quality["calibration"] = cal
    state.quality["triangulation"] = summary


def step_fill(state: TrialState, *, max_gap_s=0.2, order=None, neighbours=None):
    """Lagrange / least-squares polynomial gap filling (mocap.conditioning)."""
    from .conditioning import FILLED, MISSING, fill_gaps_lagrange, find_segments

    if state.markers3d is None:
        load_markers3d_input(state)
    m = state.markers3d
    filled, status = fill_gaps_lagrange(m.points_m, rate_hz=state.rate_hz, max_gap_s=max_gap_s, order=order,
                                        neighbours=neighbours)
    state.filled_m, state.status = filled, status
    per_marker = {}
    for j, name in enumerate(m.markers):
        raw_missing = ~np.isfinite(m.points_m[:, j]).all(axis=-1)
        starts, stops = find_segments(raw_missing)
        gap_len = stops - starts
        per_marker[name] = {
            "filled_share": float(np.mean(status[:, j] == FILLED)),
            "missing_share": float(np.mean(status[:, j] == MISSING)),
            "n_gaps": int(len(starts)),
            "n_gaps_filled": int(np.sum([np.all(status[a:b, j] == FILLED) for a, b in zip(starts, stops)])),
            "longest_gap_s": float(gap_len.max() / state.rate_hz) if len(gap_len) else 0.0,
        }
        if not np.isfinite(m.points_m[:, j]).any():
            warnings.warn(f"marker {name!r} is never seen: all its samples are missing", MocapWarning, stacklevel=2)
    if not np.isfinite(m.points_m).any():
        raise MocapValueError("no marker has a single 3D sample: nothing to process (fewer than two cameras saw "
                              "every marker, or the 3D file holds no coordinates)")
    state.quality["gaps"] = {"markers": per_marker}


def step_lowpass(state: TrialState, *, cutoff_hz=5.0, order=4, dual_pass_correction=False,
                 short_segments="drop"):
    """Zero-phase Butterworth low-pass, segment by segment; ``cutoff_hz = "auto"`` runs
    Winter's residual analysis first."""
    from .conditioning import MISSING, lowpass_butterworth, winter_residual_cutoff

    filled = state.require("filled_m", "lowpass")
    auto = None
    if isinstance(cutoff_hz, str):
        if cutoff_hz != "auto":
            raise MocapValueError(f"lowpass: cutoff_hz must be a number in Hz or \"auto\", got {cutoff_hz!r}")
        finite = np.isfinite(filled).all(axis=-1).all(axis=-1)
        if finite.sum() < 50:
            raise MocapValueError("lowpass: automatic cut-off needs at least 50 frames where every marker is present")
        from .conditioning import find_segments

        starts, stops = find_segments(finite)
        k = int(np.argmax(stops - starts))
        res = winter_residual_cutoff(filled[starts[k]:stops[k]], rate_hz=state.rate_hz, order=order)
        cutoff_hz = float(res.cutoff_hz)
        auto = {"method": "Winter residual analysis", "cutoff_hz": cutoff_hz, "noise_rms_m": float(res.noise_rms)}
    y = lowpass_butterworth(filled, rate_hz=state.rate_hz, cutoff_hz=cutoff_hz, order=order,
                            dual_pass_correction=dual_pass_correction, short_segments=short_segments)
    dropped = np.isfinite(filled).all(axis=-1) & ~np.isfinite(y).all(axis=-1)
    if dropped.any():
        state.status = state.status.copy()
        state.status[dropped] = MISSING
        warnings.warn(f"{int(dropped.sum())} samples in segments too short to filter were set missing",
                      MocapWarning, stacklevel=2)
    state.filtered_m = y
    gone = [n for j, n in enumerate(state.markers3d.markers)
            if np.isfinite(filled[:, j]).any() and not np.isfinite(y[:, j]).any()]
    if gone:
        warnings.warn(f"marker(s) {', '.join(gone)} left with no sample after filtering: every segment is shorter "
                      "than the filter needs", MocapWarning, stacklevel=2)
    state.quality["lowpass"] = {
        "type": "Butterworth, zero-phase (sosfiltfilt)",
        "cutoff_hz": float(cutoff_hz),
        "order_per_pass": int(order),
        "passes": 2,
        "effective_order": 2 * int(order),
        "dual_pass_correction": bool(dual_pass_correction),
        "short_segments": short_segments,
        "n_samples_dropped": int(dropped.sum()),
        **({"automatic": auto} if auto else {}),
    }


def step_derivatives(state: TrialState):
    """Central-difference velocity, acceleration and jerk, with status propagated."""
    from .conditioning import central_differences, derivative_status
    from .io.kinematics import Kinematics

    y = state.filtered_m
    if y is None:
        y = state.require("filled_m", "derivatives")
    v, a, j = central_differences(y, rate_hz=state.rate_hz)
    m = state.markers3d
    state.kinematics = Kinematics(
        frames=m.frames, time_s=m.time_s, markers=m.markers, filled_m=state.filled_m, position_m=y,
        velocity_m_s=v, acceleration_m_s2=a, jerk_m_s3=j, status=state.status,
        v_status=derivative_status(state.status, half_width=1),
        a_status=derivative_status(state.status, half_width=1),
        j_status=derivative_status(state.status, half_width=2),
    )
    state.quality["derivatives"] = {"method": "central differences (equations.md §i)",
                                    "edges": "v and a lose 1 sample, jerk 2 samples, at each segment edge"}


def step_write_kinematics(state: TrialState):
    from .io.kinematics import write_kinematics

    k = state.require("kinematics", "write_kinematics")
    path = state.cfg.out / "kinematics.csv"
    write_kinematics(path, k)
    state.outputs.append(path)


def step_shaft_check(state: TrialState, *, markers=None):
    """Rigid-shaft check: distance between the two shaft markers (the papers' ±2 mm figure)."""
    from .conditioning import MEASURED, rigid_distance

    names = tuple(markers) if markers else state.cfg.tool_markers[:2]
    m = state.markers3d
    if m is None or any(n not in m.markers for n in names) or len(names) < 2:
        state.quality["shaft"] = {"skipped": f"tool markers {list(names)} not in the data"}
        return
    ia, ib = m.markers.index(names[0]), m.markers.index(names[1])
    raw = rigid_distance(m.points_m[:, ia], m.points_m[:, ib])
    out = {"markers": list(names), "raw": _rigid_dict(raw)}
    if state.kinematics is not None:
        k = state.kinematics
        both = (k.status[:, ia] == MEASURED) & (k.status[:, ib] == MEASURED)
        xa = np.where(both[:, None], k.position_m[:, ia], np.nan)
        xb = np.where(both[:, None], k.position_m[:, ib], np.nan)
        out["filtered"] = _rigid_dict(rigid_distance(xa, xb))
        out["filtered_incl_filled"] = _rigid_dict(rigid_distance(k.position_m[:, ia], k.position_m[:, ib]))
    state.quality["shaft"] = out


def _rigid_dict(r):
    return {"mean_m": r.mean_m, "sd_m": r.sd_m, "max_abs_dev_m": r.max_abs_dev_m, "n_frames": r.n_frames}


STEPS = {
    "triangulate": step_triangulate,
    "fill": step_fill,
    "lowpass": step_lowpass,
    "derivatives": step_derivatives,
    "write_kinematics": step_write_kinematics,
    "shaft_check": step_shaft_check,
}


# ------------------------------------------------------------------- RCM (§f, §g)

JOINT_COLUMNS = ("phi1_rad", "phi2_rad", "s3_m")


def _tool_indices(state, step):
    k = state.require("kinematics", step)
    names = state.cfg.tool_markers
    missing = [n for n in names if n not in k.markers]
    if missing:
        raise InputFileError(state.cfg.folder / "trial.toml",
                             f"tool marker {missing[0]!r} is not in the trial's data (it has "
                             f"{', '.join(k.markers)})", field="tool.markers")
    if len(names) < 2:
        raise InputFileError(state.cfg.folder / "trial.toml", "the tool needs at least two shaft markers",
                             field="tool.markers")
    return [k.markers.index(n) for n in names]


def _rotation_param(value, where):
    from .rcm import validate_rotation

    try:
        return validate_rotation(np.asarray(value, dtype=float))
    except (MocapValueError, ValueError) as exc:
        raise MocapValueError(f"{where}: {exc}") from None


def step_rcm(state: TrialState, *, trocar="trial", frame="auto", up=(0.0, 0.0, 1.0), max_phi2_deg=70.0,
             min_s3_m=0.005, min_excursion_deg=10.0, drift_window_s=0.0, limits=None, robot="rcm",
             max_trocar_miss_m=0.02):
    """Trocar point, RCM frame and inverse kinematics of the tool (equations.md §f-§g).

    Parameters (pipeline file)
    --------------------------
    trocar : "trial" | "estimate" | [x, y, z]
        "trial" takes ``[rcm] trocar_m`` of trial.toml ("estimate" by default).
    frame : "auto" | 3 x 3 list
        RCM axes (columns) in the calibration frame; "auto" chooses them from the data
        (z along the mean shaft direction, x where the shaft moves least), or
        ``[rcm] frame_rotation`` of trial.toml when given there.
    drift_window_s : float
        > 0: also estimate the trocar over sliding windows of this length and report the drift.
    max_trocar_miss_m : float
        A given trocar farther than this (median) from the shaft lines is refused.
    limits : table, optional
        ``{phi1_rad = [lo, hi], phi2_rad = [...], s3_m = [...]}`` to check the workspace against.
    robot : str
        When ``limits`` is not given, the joint limits of this robot configuration ("rcm":
        the shipped one, or a robot TOML relative to the trial folder; "" for none).
    """
    from . import rcm
    from .conditioning import MEASURED, MISSING, central_differences, derivative_status

    k = state.require("kinematics", "rcm")
    idx = _tool_indices(state, "rcm")
    X = k.position_m[:, idx]                                   # (T, K, 3) filtered
    st = k.status[:, idx].max(axis=1)                          # worst status of the tool markers
    cfg = state.cfg
    rcm_cfg = cfg.raw.get("rcm", {}) if isinstance(cfg.raw.get("rcm", {}), dict) else {}

    if isinstance(trocar, str) and trocar == "trial":
        trocar = cfg.trocar
    estimate = None
    measured = (k.status[:, idx] == MEASURED).all(axis=1)
    if isinstance(trocar, str):
        if trocar != "estimate":
            raise MocapValueError(f"rcm: trocar must be \"trial\", \"estimate\" or [x, y, z], got {trocar!r}")
        estimate = rcm.estimate_trocar(np.where(measured[:, None, None], X, np.nan),
                                       min_excursion_deg=min_excursion_deg)
        C = estimate.point_m
    else:
        C = np.asarray(trocar, dtype=float)
        if C.shape != (3,) or not np.isfinite(C).all():
            raise MocapValueError(f"rcm: trocar must be [x, y, z] in metres, got {trocar!r}")

    if isinstance(frame, str):
        if frame != "auto":
            raise MocapValueError(f"rcm: frame must be \"auto\" or a 3 x 3 rotation, got {frame!r}")
        if "frame_rotation" in rcm_cfg:
            R = _rotation_param(rcm_cfg["frame_rotation"], f"{cfg.folder / 'trial.toml'}: field 'rcm.frame_rotation'")
            frame_source = "trial.toml"
        else:
            _, u = rcm.shaft_axis(np.where(measured[:, None, None], X, np.nan))
            R = rcm.rcm_frame_from_data(u, up=up)
            frame_source = "auto"
    else:
        R = _rotation_param(frame, "rcm: frame")
        frame_source = "pipeline"

    tip_offset = cfg.tip_offset_m
    ik = rcm.inverse_kinematics(X, trocar_m=C, R_lab_rcm=R, tip_offset_m=tip_offset,
                                max_phi2_rad=np.radians(max_phi2_deg), min_s3_m=min_s3_m)
    if estimate is None:
        # A given trocar must lie on the shaft lines: far from them the joints are garbage.
        miss = ik.miss_m[np.isfinite(ik.miss_m) & measured]
        if miss.size and np.median(miss) > max_trocar_miss_m:
            raise InputFileError(cfg.folder / "trial.toml",
                                 f"the trocar {np.round(C, 4).tolist()} m is {np.median(miss) * 1e3:.0f} mm (median) "
                                 f"from the tool's shaft lines, more than {max_trocar_miss_m * 1e3:.0f} mm: it is not "
                                 "the point the tool pivots about (wrong units or frame?); give it in metres in the "
                                 "calibration frame, or use \"estimate\"", field="rcm.trocar_m")
    q = np.stack([ik.phi1_rad, ik.phi2_rad, ik.s3_m], axis=1)   # (T, 3)
    q[st == MISSING] = np.nan
    dq, ddq, _ = central_differences(q, rate_hz=state.rate_hz)
    st_d = derivative_status(st[:, None], half_width=1)[:, 0]
    vel = rcm.tool_velocities(q[:, 0], q[:, 1], q[:, 2], dq[:, 0], dq[:, 1], dq[:, 2], ddq[:, 0], ddq[:, 1],
                              ddq[:, 2], R_lab_rcm=R)
    state.joints = {
        "q": q, "dq": dq, "ddq": ddq, "status": st, "d_status": st_d, "tip_m": ik.tip_m, "miss_m": ik.miss_m,
        "near_singular": ik.near_singular, "direction": ik.direction, "omega_rad_s": vel["omega_rad_s"],
        "tip_velocity_m_s": vel["tip_velocity_m_s"], "tip_acceleration_m_s2": vel["tip_acceleration_m_s2"],
        "trocar_m": C, "R_lab_rcm": R,
    }
    # Eqs 6-7 against finite differences of the tip: a consistency figure of the chain.
    tip_v_fd, _, _ = central_differences(ik.tip_m, rate_hz=state.rate_hz)
    dv = np.linalg.norm(vel["tip_velocity_m_s"] - tip_v_fd, axis=1)
    ok = np.isfinite(ik.miss_m) & (st != MISSING)
    quality = {
        "trocar_m": C,
        "trocar_source": "estimate" if estimate is not None else "given",
        "frame_rotation": R,
        "frame_source": frame_source,
        "tip_offset_m": tip_offset,
        "miss_rms_m": float(np.sqrt(np.mean(ik.miss_m[ok] ** 2))) if ok.any() else None,
        "miss_max_m": float(np.max(ik.miss_m[ok])) if ok.any() else None,
        "n_near_singular": int(ik.near_singular.sum()),
        "tip_velocity_eq6_vs_fd_rms_m_s": float(np.sqrt(np.nanmean(dv**2))) if np.isfinite(dv).any() else None,
    }
    if estimate is not None:
        quality["trocar_estimate"] = {
            "closest_point_m": estimate.closest_point_m, "lambda_min": estimate.lambda_min,
            "condition_number": estimate.condition_number, "along_axis_sd_factor": estimate.along_axis_sd_factor,
            "excursion_deg": estimate.excursion_deg, "n_frames": estimate.n_frames, "n_iter": estimate.n_iter,
            "converged": estimate.converged, "rms_miss_m": estimate.rms_miss_m,
        }
    if drift_window_s and drift_window_s > 0 and len(X) < 2 * drift_window_s * state.rate_hz:
        quality["trocar_drift"] = {"skipped": f"the trial is shorter than two {drift_window_s:g} s windows"}
    elif drift_window_s and drift_window_s > 0:
        _, pts, drift = rcm.estimate_trocar_windows(np.where(measured[:, None, None], X, np.nan),
                                                    rate_hz=state.rate_hz, window_s=drift_window_s,
                                                    step_s=drift_window_s / 2, min_excursion_deg=min_excursion_deg)
        quality["trocar_drift"] = {"window_s": drift_window_s, "reference_m": drift.reference_m,
                                   "max_deviation_m": drift.max_deviation_m,
                                   "rms_deviation_m": drift.rms_deviation_m, "drift_rate_m_s": drift.drift_rate_m_s,
                                   "n_windows": drift.n_windows, "n_failed": drift.n_failed}
    ranges = rcm.joint_ranges(q[:, 0], q[:, 1], q[:, 2])
    ws = {"ranges": {kk: list(v) for kk, v in ranges.items()}}
    try:
        ws["volume_m3"] = rcm.workspace_volume(ranges["phi1_rad"], ranges["phi2_rad"],
                                               max(ranges["s3_m"][0], 0.0), max(ranges["s3_m"][1], 0.0))
    except MocapValueError as exc:
        ws["volume_m3"] = None
        ws["volume_note"] = str(exc)
    limits_source = "pipeline" if limits else None
    if not limits and robot:
        from .io.robot import load_robot_config

        rc = load_robot_config(_resolve_robot(robot, cfg.folder))
        limits = {j.position_column: tuple(j.limits) for j in rc.joints if j.position_column in JOINT_COLUMNS}
        limits_source = str(rc.source or robot)
    if limits:
        ws["limits_source"] = limits_source
        rep = rcm.check_joint_limits(q[:, 0], q[:, 1], q[:, 2], {kk: tuple(v) for kk, v in limits.items()})
        ws["limits"] = {kk: {"lower": r.lower, "upper": r.upper, "within_limits": r.within_limits,
                             "n_outside": r.n_outside} for kk, r in rep.items()}
        bad = [kk for kk, r in rep.items() if not r.within_limits]
        if bad:
            warnings.warn(f"joint(s) {', '.join(bad)} leave their limits in "
                          f"{sum(rep[b].n_outside for b in bad)} samples", MocapWarning, stacklevel=2)
    quality["workspace"] = ws
    state.quality["rcm"] = quality


def joints_table(state: TrialState):
    """The joints.csv table (formats.md) as a pandas DataFrame."""
    import pandas as pd

    from .conditioning import STATUS_NAMES

    j = state.require("joints", "export")
    k = state.kinematics
    names = np.asarray(STATUS_NAMES, dtype=object)
    cols = {"frame": k.frames, "time_s": k.time_s}
    for i, c in enumerate(JOINT_COLUMNS):
        cols[c] = j["q"][:, i]
    for i, c in enumerate(JOINT_COLUMNS):
        cols[c + "_s"] = j["dq"][:, i]
    for i, c in enumerate(JOINT_COLUMNS):
        cols[c + "_s2"] = j["ddq"][:, i]
    for i, a in enumerate("xyz"):
        cols[f"tip_{a}_m"] = j["tip_m"][:, i]
    cols["rcm_miss_m"] = j["miss_m"]
    cols["status"] = names[j["status"]]
    cols["derivative_status"] = names[j["d_status"]]
    cols["near_singular"] = j["near_singular"].astype(int)
    for i, a in enumerate("xyz"):
        cols[f"omega_{a}_rad_s"] = j["omega_rad_s"][:, i]
    for i, a in enumerate("xyz"):
        cols[f"tip_v{a}_m_s"] = j["tip_velocity_m_s"][:, i]
    for i, a in enumerate("xyz"):
        cols[f"tip_a{a}_m_s2"] = j["tip_acceleration_m_s2"][:, i]
    return pd.DataFrame(cols)


def step_export(state: TrialState, *, formats=("csv", "mat"), nan_policy="drop"):
    """Write the joint inputs: ``out/joints.csv`` and ``out/joints.mat`` (Simulink From
    Workspace; see :func:`mocap.io.matlab.write_simulink_mat`). Simulink refuses NaN, so
    ``nan_policy="drop"`` leaves missing frames out of the .mat (the block interpolates
    across them); ``"error"`` refuses a trial with missing frames."""
    from .io.tables import write_table

    df = joints_table(state)
    out = state.cfg.out
    unknown = [f for f in formats if f not in ("csv", "mat", "mot")]
    if unknown:
        raise MocapValueError(f"export: unknown format {unknown[0]!r}; expected 'csv', 'mat' or 'mot'")
    if "csv" in formats:
        write_table(out / "joints.csv", df)
        state.outputs.append(out / "joints.csv")
    if "mat" in formats:
        from .io.matlab import write_simulink_mat

        write_simulink_mat(out / "joints.mat", df, columns=JOINT_COLUMNS, nan_policy=nan_policy,
                           extra_columns=[c + sfx for sfx in ("_s", "_s2") for c in JOINT_COLUMNS],
                           extra_arrays={"trocar_m": state.joints["trocar_m"],
                                         "frame_rotation": state.joints["R_lab_rcm"]})
        state.outputs.append(out / "joints.mat")
    if "mot" in formats:
        from .io.opensim import write_mot

        cols = ["time_s", *JOINT_COLUMNS, *[c + sfx for sfx in ("_s", "_s2") for c in JOINT_COLUMNS]]
        write_mot(out / "joints.mot", df[cols], in_degrees=True, name="joints")
        state.outputs.append(out / "joints.mot")


# --------------------------------------------------------------- SAR (§b-§e)

def step_sar(state: TrialState, *, length_m=None, mass_kg=None, com_m=None, tip_force_n=(0.0, 0.0, 0.0),
             quasi_static_ratio=0.1, rotation_sar_lab=None, p_home_m="mean"):
    """Drive the SAR from the trial: joints q1..q5 with the support at the trocar, and the
    sensor force and support reaction of the static model (``out/sar_joints.csv``,
    ``out/sar_forces.csv``). Parameters may also come from trial.toml ``[sar]``.

    Frame 0 is Y-up (equations.md §0); ``rotation_sar_lab`` maps calibration-frame vectors
    into it (default: lab X -> Z0, lab Y -> X0, lab Z (up) -> Y0). ``p_home_m`` is the
    robot's zero in frame 0; "mean" puts it at the mean U-joint position of the trial, so
    q1..q3 are the carriages' excursions about it.
    """
    import pandas as pd

    from .conditioning import MISSING, central_differences, derivative_status
    from .io.sar import vector_columns
    from .io.tables import write_table
    from .sar import sar_joints_from_tool, static_forces

    missing = [n for n, v in (("length_m", length_m), ("mass_kg", mass_kg), ("com_m", com_m)) if v is None]
    if missing:
        raise MocapValueError(f"sar: set {', '.join(missing)} in the pipeline file or in trial.toml [sar]")
    j = state.require("joints", "sar")
    k = state.kinematics
    T = len(k.frames)
    ok = (j["status"] != MISSING) & np.isfinite(j["tip_m"]).all(axis=1) & np.isfinite(j["direction"]).all(axis=1)
    if not ok.any():
        raise MocapValueError("sar: no frame with a valid tool pose")
    home = 0.0 if isinstance(p_home_m, str) else np.asarray(p_home_m, float)
    if isinstance(p_home_m, str) and p_home_m != "mean":
        raise MocapValueError(f"sar: p_home_m must be [x, y, z] in metres or \"mean\", got {p_home_m!r}")
    sj = sar_joints_from_tool(j["tip_m"][ok], j["direction"][ok], support_m=j["trocar_m"], L=length_m,
                              R_sar_lab=rotation_sar_lab, p_home=home)
    if isinstance(p_home_m, str):
        home = sj.point_a_m.mean(axis=0)
        sj = sar_joints_from_tool(j["tip_m"][ok], j["direction"][ok], support_m=j["trocar_m"], L=length_m,
                                  R_sar_lab=rotation_sar_lab, p_home=home)

    def full(a, fill=np.nan):
        out = np.full((T,) + a.shape[1:], fill, dtype=float if fill is not None else a.dtype)
        out[ok] = a
        return out

    q, A, D = full(sj.q), full(sj.point_a_m), full(sj.point_d_m)
    u0 = (D - A) / float(length_m)
    com = A + float(com_m) * u0
    _, acc, _ = central_differences(com, rate_hz=state.rate_hz)
    st = np.where(ok, j["status"], MISSING).astype(np.int8)
    acc_status = derivative_status(st[:, None], half_width=1)[:, 0]
    acc_ok = ok & np.isfinite(acc).all(axis=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        f = static_forces(A[ok], sj.support_m, mass_kg=mass_kg, com_m=com_m, L=length_m,
                          tip_force_n=np.asarray(tip_force_n, float),
                          accel_com=np.where(acc_ok[ok, None], acc[ok], 0.0), quasi_static_ratio=quasi_static_ratio)
    ratio = full(f.inertial_ratio)
    ratio[~acc_ok] = np.nan
    quasi = np.where(np.isfinite(ratio), ratio <= quasi_static_ratio, True)
    n_dyn = int((~quasi).sum())
    if n_dyn:
        warnings.warn(f"sar: {n_dyn} frames ({100 * n_dyn / T:.1f} %) exceed the quasi-static limit "
                      f"(inertial force > {quasi_static_ratio:g} x weight); the static forces are flagged there",
                      MocapWarning, stacklevel=2)
    for w in caught:
        if "quasi-static" not in str(w.message):
            warnings.warn(str(w.message), MocapWarning, stacklevel=2)
    from .conditioning import STATUS_NAMES

    names = np.asarray(STATUS_NAMES, dtype=object)
    base = {"frame": k.frames, "time_s": k.time_s}
    dq, ddq, _ = central_differences(q, rate_hz=state.rate_hz)
    qnames = ("q1_m", "q2_m", "q3_m", "q4_rad", "q5_rad")
    joints = pd.DataFrame({**base, **{n: q[:, i] for i, n in enumerate(qnames)},
                           **{n + "_s": dq[:, i] for i, n in enumerate(qnames)},
                           **{n + "_s2": ddq[:, i] for i, n in enumerate(qnames)},
                           **vector_columns("a", "m", A), **vector_columns("d", "m", D),
                           "ab_m": full(sj.ab_m), "miss_m": full(sj.miss_m),
                           "near_gimbal_lock": full(sj.near_gimbal_lock.astype(float), np.nan),
                           "status": names[st]})
    forces = pd.DataFrame({**base, **vector_columns("fa_", "n", full(f.sensor_force_n)),
                           **vector_columns("fb_", "n", full(f.support_force_n)),
                           **vector_columns("fd_", "n", full(f.tip_force_n)),
                           "inertial_ratio": ratio, "quasi_static": quasi.astype(int),
                           "status": names[np.maximum(st, acc_status)]})
    out = state.cfg.out
    write_table(out / "sar_joints.csv", joints)
    write_table(out / "sar_forces.csv", forces)
    state.outputs += [out / "sar_joints.csv", out / "sar_forces.csv"]
    fa = np.linalg.norm(f.sensor_force_n, axis=1)
    state.quality["sar"] = {
        "frame": "SAR frame 0 (Y up), equations.md §0",
        "length_m": float(length_m), "mass_kg": float(mass_kg), "com_m": float(com_m), "p_home_m": home,
        "support_m": sj.support_m, "ab_range_m": [float(sj.ab_m.min()), float(sj.ab_m.max())],
        "joint_ranges": {n: [float(np.nanmin(q[:, i])), float(np.nanmax(q[:, i]))]
                         for i, n in enumerate(("q1_m", "q2_m", "q3_m", "q4_rad", "q5_rad"))},
        "sensor_force_n": {"median": float(np.median(fa)), "max": float(fa.max())},
        "frames_not_quasi_static": n_dyn,
        "max_inertial_ratio": float(np.nanmax(ratio)) if np.isfinite(ratio).any() else None,
    }


# ----------------------------------------------------- trajectories and metrics

def step_export_markers(state: TrialState, *, formats=("c3d", "trc"), units="mm"):
    """Write the conditioned (filtered) marker trajectories for other tools:
    ``out/kinematics.c3d`` (measured samples with the mask of the cameras that saw them,
    filled samples with residual 0 and an empty camera mask, missing samples invalid: C3D
    conventions) and ``out/kinematics.trc`` (OpenSim). The raw triangulated trajectories go
    to ``out/markers3d.c3d`` when the trial was triangulated."""
    from .io.c3d import write_c3d
    from .io.markers3d import Markers3D
    from .io.opensim import write_trc

    k = state.require("kinematics", "export_markers")
    unknown = [f for f in formats if f not in ("c3d", "trc")]
    if unknown:
        raise MocapValueError(f"export_markers: unknown format {unknown[0]!r}; expected 'c3d' or 'trc'")
    T, M = k.status.shape
    filtered = Markers3D(k.frames, k.time_s, k.markers, k.position_m, np.full((T, M), np.nan),
                         np.full((T, M), -1))
    out = state.cfg.out
    m = state.markers3d
    # C3D camera masks hold 7 cameras: the first 7 of the calibration's.
    masks = m.cameras_used[..., :7] if m is not None and m.cameras_used is not None else None
    if "c3d" in formats:
        from .conditioning import MEASURED

        kin_masks = None if masks is None else masks & (k.status == MEASURED)[..., None]
        write_c3d(out / "kinematics.c3d", filtered, rate_hz=state.rate_hz, status=k.status, units=units,
                  camera_masks=kin_masks)
        state.outputs.append(out / "kinematics.c3d")
        if m is not None and "triangulation" in state.quality and "skipped" not in state.quality["triangulation"]:
            write_c3d(out / "markers3d.c3d", m, rate_hz=state.rate_hz, units=units, camera_masks=masks)
            state.outputs.append(out / "markers3d.c3d")
    if "trc" in formats:
        write_trc(out / "kinematics.trc", filtered, rate_hz=state.rate_hz, units=units)
        state.outputs.append(out / "kinematics.trc")


def tip_metrics(k, *, tip=None, tip_status=None, tool_markers=("T1", "T2"), marker=None, rate_hz,
                folder=None, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01) -> dict:
    """The ``metrics.json`` body: skill metrics of the RCM tip when given, else of the
    distal tool marker (or ``marker``) of the kinematics ``k``."""
    from .metrics import skill_metrics

    if marker is None and tip is not None:
        signal, st, source = tip, tip_status, "tip (RCM stage)"
    else:
        name = marker or tool_markers[-1]
        if name not in k.markers:
            raise MocapValueError(f"metrics: marker {name!r} is not in the data (it has {', '.join(k.markers)})")
        j = k.markers.index(name)
        signal, st, source = k.position_m[:, j], k.status[:, j], f"marker {name}"
    res = skill_metrics(k.time_s, signal, rate_hz=rate_hz, status=st, idle_threshold_m_s=idle_threshold_m_s,
                        peak_prominence_m_s=peak_prominence_m_s)
    return {"format": "mocap.metrics/1", "trial": str(folder), "signal": source, "definitions": "docs/metrics.md",
            **res}


def step_metrics(state: TrialState, *, idle_threshold_m_s=0.005, peak_prominence_m_s=0.01, marker=None):
    """Skill metrics of the instrument tip (docs/metrics.md) into ``out/metrics.json``.

    Uses the RCM stage's tip when it ran, else the distal tool marker (or ``marker``)."""
    from .io.atomic import write_json_atomic

    k = state.require("kinematics", "metrics")
    j = state.joints or {}
    body = tip_metrics(k, tip=j.get("tip_m"), tip_status=j.get("status"), tool_markers=state.cfg.tool_markers,
                       marker=marker, rate_hz=state.rate_hz, folder=state.cfg.folder,
                       idle_threshold_m_s=idle_threshold_m_s, peak_prominence_m_s=peak_prominence_m_s)
    write_json_atomic(state.cfg.out / "metrics.json", body)
    state.outputs.append(state.cfg.out / "metrics.json")
    state.quality["metrics"] = {k2: v for k2, v in body.items() if k2 not in ("format", "trial", "definitions")}


def metrics_from_outputs(trial_dir):
    """Write ``out/metrics.json`` from a processed trial's files (``mocap report``).

    Returns the path, or None when the trial has no kinematics.csv to measure."""
    import pandas as pd

    from .conditioning import STATUS_NAMES
    from .io.atomic import write_json_atomic
    from .io.kinematics import read_kinematics
    from .io.trial import read_trial

    cfg = read_trial(trial_dir)
    kin = cfg.out / "kinematics.csv"
    if not kin.is_file():
        return None
    k = read_kinematics(kin)
    tip = st = None
    if (cfg.out / "joints.csv").is_file():
        j = pd.read_csv(cfg.out / "joints.csv")
        tip = j[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy(float)
        st = j["status"].map({n: i for i, n in enumerate(STATUS_NAMES)}).fillna(2).to_numpy(int)
    q = cfg.out / "quality.json"
    rate = cfg.rate_hz
    if q.is_file():
        import json

        rate = json.loads(q.read_text()).get("rate_hz", rate)
    body = tip_metrics(k, tip=tip, tip_status=st, tool_markers=cfg.tool_markers, rate_hz=rate, folder=cfg.folder)
    write_json_atomic(cfg.out / "metrics.json", body)
    return cfg.out / "metrics.json"


def step_report(state: TrialState, *, formats=("png", "html")):
    """Figures and a self-contained HTML page of the trial (``out/report/``); runs after the
    stages whose outputs it shows, and writes quality.json first so the page can show it."""
    from .report import write_report

    paths = write_report(state.cfg.folder, formats=tuple(formats), quality=state.quality, staged=state.cfg.out,
                         out_dir=state.cfg.out / "report")
    state.outputs += list(paths.values())


# -------------------------------------------------------------- dynamics (§h)

def _resolve_robot(robot, folder):
    """A shipped robot name, or a robot TOML: as given when it exists, else relative to the
    trial folder (so a pipeline file can say ``robot = "robot.toml"`` for a file beside each trial)."""
    from .io.robot import SHIPPED_ROBOTS

    if isinstance(robot, str) and robot in SHIPPED_ROBOTS:
        return robot
    p = Path(robot)
    return p if p.is_absolute() or p.is_file() else Path(folder) / p


def prepare_joint_inputs(table, columns, *, gaps="bridge"):
    """Make a gap-free reference for the dynamics from a joints table.

    Frames at the ends without positions and derivatives are trimmed. Interior gaps are
    bridged with a cubic spline through the valid positions (values and derivatives from
    the spline) when ``gaps="bridge"``, or refused when ``gaps="error"``.

    Returns
    -------
    table : pandas.DataFrame
        The rows kept, with a ``bridged`` column (1 where the values come from the spline).
    info : dict
        ``trimmed_frames``, ``bridged_frames``.
    """
    from scipy.interpolate import CubicSpline

    if gaps not in ("bridge", "error"):
        raise MocapValueError(f"dynamics: gaps must be \"bridge\" or \"error\", got {gaps!r}")
    allcols = [c + sfx for c in columns for sfx in ("", "_s", "_s2")]
    missing = [c for c in ["time_s", *allcols] if c not in table.columns]
    if missing:
        raise MocapValueError(f"dynamics: the joints table has no column {missing[0]!r}")
    t_all = table["time_s"].to_numpy(float)
    if np.any(np.diff(t_all) <= 0):
        k = int(np.argmax(np.diff(t_all) <= 0)) + 1
        raise MocapValueError(f"dynamics: time_s must increase strictly (row {k + 2}: {t_all[k]:g} s after "
                              f"{t_all[k - 1]:g} s)")
    ok = np.isfinite(table[allcols].to_numpy(float)).all(axis=1)
    if ok.sum() < 4:
        raise MocapValueError("dynamics: fewer than 4 frames with joint positions and derivatives")
    first, last = int(np.argmax(ok)), len(ok) - int(np.argmax(ok[::-1]))
    df = table.iloc[first:last].reset_index(drop=True).copy()
    ok = ok[first:last]
    df["bridged"] = 0
    if not ok.all():
        if gaps == "error":
            k = int(np.argmin(ok))
            raise MocapValueError(f"dynamics: {int((~ok).sum())} frames without joint data, first at frame "
                                  f"{int(df['frame'].iloc[k])}; fill them or use gaps = \"bridge\"")
        t = df["time_s"].to_numpy(float)
        for c in columns:
            spline = CubicSpline(t[ok], df[c].to_numpy(float)[ok])
            for sfx, nu in (("", 0), ("_s", 1), ("_s2", 2)):
                col = df[c + sfx].to_numpy(float).copy()
                col[~ok] = spline(t[~ok], nu)
                df[c + sfx] = col
        df.loc[~ok, "bridged"] = 1
    return df, {"trimmed_frames": int(len(table) - len(df)), "bridged_frames": int((~ok).sum())}


def dynamics_of_joints(table, folder, *, robot="rcm", mode=None, method=None, simulate=True, gaps="bridge",
                       frame_rotation=None, gravity_lab_m_s2=(0.0, 0.0, -9.81), out_dir=None, servo_rate_hz=None,
                       reference="samples"):
    """Inverse dynamics and drive simulation of a joints table; writes torques.csv and
    motors.csv in ``folder/out``. Returns the summary dict."""
    from .dynamics import run_dynamics
    from .io.robot import load_robot_config
    from .io.tables import write_table

    cfg = load_robot_config(_resolve_robot(robot, folder))
    columns = [j.position_column for j in cfg.joints]
    df, info = prepare_joint_inputs(table, columns, gaps=gaps)
    if info["bridged_frames"]:
        warnings.warn(f"dynamics: {info['bridged_frames']} frames without joint data were bridged with a cubic "
                      "spline (column 'bridged' in torques.csv)", MocapWarning, stacklevel=2)
    if cfg.support is not None and cfg.support.distance_column in df.columns:
        d = df[cfg.support.distance_column].to_numpy(float)
        ok = np.isfinite(d)
        if ok.any() and not ok.all():  # |AB| of bridged frames, linear between its neighbours
            df[cfg.support.distance_column] = np.interp(np.arange(d.size), np.flatnonzero(ok), d[ok])
    gravity = None
    if frame_rotation is not None and cfg.base_frame == "rcm":
        gravity = np.asarray(frame_rotation, float).T @ np.asarray(gravity_lab_m_s2, float)
    torques, motors, summary = run_dynamics(df, cfg, mode=mode, method=method, gravity_m_s2=gravity,
                                            simulate=simulate, servo_rate_hz=servo_rate_hz, reference=reference)
    torques["bridged"] = df["bridged"].to_numpy()
    out = Path(out_dir) if out_dir is not None else Path(folder) / "out"
    write_table(out / "torques.csv", torques)
    paths = [out / "torques.csv"]
    if simulate:
        write_table(out / "motors.csv", motors)
        paths.append(out / "motors.csv")
    summary = {**summary, **info, "robot_config": str(cfg.source) if cfg.source else str(robot)}
    return summary, paths


def step_dynamics(state: TrialState, *, robot="rcm", mode=None, method=None, simulate=True, gaps="bridge",
                  gravity_lab_m_s2=(0.0, 0.0, -9.81), servo_rate_hz=None, reference="samples"):
    """Pinocchio inverse dynamics and DC-motor + PID drives along the trial's joints
    (equations.md §h): ``out/torques.csv`` and ``out/motors.csv``. ``robot`` is "rcm",
    "sar" or a robot TOML (relative to the trial folder); ``[dynamics]`` of trial.toml
    overrides these parameters."""
    if robot == "sar":
        path = state.cfg.out / "sar_joints.csv"
        if not path.is_file():
            raise MocapValueError("dynamics: robot 'sar' needs the sar stage first (out/sar_joints.csv)")
        import pandas as pd

        table, R = pd.read_csv(path), None
    else:
        table = joints_table(state)
        R = state.joints["R_lab_rcm"]
    summary, paths = dynamics_of_joints(table, state.cfg.folder, robot=robot, mode=mode, method=method,
                                        simulate=simulate, gaps=gaps, frame_rotation=R,
                                        gravity_lab_m_s2=gravity_lab_m_s2, out_dir=state.cfg.out,
                                        servo_rate_hz=servo_rate_hz, reference=reference)
    state.outputs += paths
    state.quality["dynamics"] = summary


STEPS.update({"rcm": step_rcm, "export": step_export, "sar": step_sar, "export_markers": step_export_markers,
              "metrics": step_metrics, "dynamics": step_dynamics, "report": step_report})
