"""Camera steps: calibrate a folder, load a trial's cameras, triangulate, or start from 3D data."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning

from .state import TrialState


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
    from mocap.camera.calibration import calibrate_cameras
    from mocap.io.calibration import (
        default_object_path,
        read_object,
        write_calibration_json,
        write_dltdv_coefficients,
    )
    from mocap.io.points2d import read_points2d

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
        write_dltdv_coefficients(dltdv_out, result.cameras.dltdv_coefficients(image_height_px=image_height_px))
    return result, output, object_path


def load_trial_cameras(cfg, obs_cameras, *, points_path):
    """Calibration of a trial, restricted to the trial's cameras (error naming any absent)."""
    from mocap.camera.cameraset import CameraSet

    cams = CameraSet.load(cfg.calibration, camera_names=cfg.dltdv_cameras)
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
    from mocap.camera.triangulate import triangulate_dlt
    from mocap.io.markers3d import Markers3D, write_markers3d
    from mocap.io.points2d import read_points2d
    from mocap.io.trial import read_trial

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
        from mocap.io.atomic import write_json_atomic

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
        from mocap.io.c3d import read_c3d

        c3d = read_c3d(path)
        m, rate, field = c3d.markers3d, c3d.rate_hz, "POINT:RATE"
    else:
        from mocap.io.markers3d import read_markers3d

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
