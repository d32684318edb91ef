"""Camera steps: calibrate a folder, load a trial's cameras, triangulate, or start from 3D data."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning
from mocap.core.hints import did_you_mean
from mocap.io.trial import MARKERS3D_FILES, POINTS2D_FILES

from .state import TrialState


def find_calibration_points(calib_dir: Path) -> Path:
    for name in ("points2d.csv", "xypts.csv"):
        if (calib_dir / name).is_file():
            return calib_dir / name
    raise InputFileError(calib_dir, "no digitised control points: expected points2d.csv or xypts.csv")


def _calibration_inputs(calib_dir, object_path, points_path, image_height_px, *, counts=False):
    """Control points, their observations (C, M, 2) and the camera names of a calibration folder.

    With ``counts``, also the number of digitised frames averaged into each observation (C, M).
    """
    from mocap.io.calibration import default_object_path, read_object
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
        raise InputFileError(points_path, f"marker {unknown[0]!r} is not in the object file {object_path}"
                                          f"{did_you_mean(unknown[0], names)} "
                                          f"(it has {', '.join(names)})", field="marker")
    # One view per camera: average repeated frames of a static calibration.
    uv = np.nanmean(obs.uv, axis=1) if obs.uv.shape[1] > 1 else obs.uv[:, 0]
    n_frames = np.isfinite(obs.uv).all(axis=-1).sum(axis=1)                  # (C, markers)
    idx = [obs.markers.index(m) if m in obs.markers else -1 for m in names]
    full = np.full((len(obs.cameras), len(names), 2), np.nan)
    n_full = np.zeros((len(obs.cameras), len(names)))
    for j, i in enumerate(idx):
        if i >= 0:
            full[:, j] = uv[:, i]
            n_full[:, j] = n_frames[:, i]
    seen = np.isfinite(full).all(axis=-1)
    for c, cam in enumerate(obs.cameras):
        if seen[c].sum() < 6:
            raise InputFileError(points_path, f"camera {cam!r} sees {int(seen[c].sum())} control points, "
                                              "at least 6 non-coplanar points are needed", field="camera")
    if counts:
        return calib_dir, object_path, names, xyz, full, obs.cameras, n_full
    return calib_dir, object_path, names, xyz, full, obs.cameras


def _object_file_entry(object_path, output):
    try:
        return str(Path(object_path).resolve().relative_to(output.parent.resolve()))
    except ValueError:
        return str(object_path)


def calibrate_folder(calib_dir, *, object_path=None, points_path=None, output=None, method="hartley",
                     refine=False, leave_one_out=True, image_height_px=None, dltdv_out=None, camera_profile=None,
                     image_size_px=None):
    """Calibrate the cameras of ``calib_dir`` and write ``calibration.json``.

    With ``camera_profile`` (an easyWand / DLTdv8 profile, line *n* for the *n*-th camera of
    the points file) the control points are undistorted with it first, the DLT is computed
    from the undistorted pixels (as DLTdv8's calibration does), and each camera of
    ``calibration.json`` keeps the profile as its ``lens_profile``, so trials triangulate
    their raw pixels. The reprojection figures are then in undistorted pixels. The profile is in
    the pixel origin of the points: with ``image_height_px`` (lower-left points) it is flipped
    with them to mocap's upper-left origin (:meth:`CameraProfile.flipped`).

    Returns
    -------
    result : CalibrationResult
    output : Path
    object_path : Path
        The control-point file used (the shipped 1 m cube when the folder has none).
    """
    from mocap.camera.calibration import calibrate_cameras
    from mocap.io.calibration import write_calibration_json

    calib_dir, object_path, names, xyz, full, cameras = _calibration_inputs(calib_dir, object_path, points_path,
                                                                           image_height_px)
    lenses = sizes = None
    if camera_profile is not None:
        from mocap.io.camera_profile import read_camera_profile

        profiles = read_camera_profile(camera_profile)
        if image_height_px is not None:
            profiles = tuple(p.flipped(image_height_px) for p in profiles)
        if len(profiles) != len(cameras):
            raise InputFileError(camera_profile, f"{len(profiles)} camera(s) in the profile, {len(cameras)} in "
                                                 f"the control points ({', '.join(cameras)}): one line per camera, "
                                                 "in the points file's order")
        from mocap.camera.distortion import ProfileLens

        lenses = [ProfileLens(p.camera_matrix(), p.distortion()) for p in profiles]
        sizes = [p.image_size_px for p in profiles]
        full = np.stack([lens.undistort_pixels(full[c]) for c, lens in enumerate(lenses)])
    try:
        result = calibrate_cameras(xyz, full, camera_names=cameras, marker_names=names, method=method,
                                   refine=refine, leave_one_out=leave_one_out, check_scale=True)
    except MocapValueError as exc:
        raise InputFileError(object_path, str(exc)) from None
    if lenses is not None:
        from dataclasses import replace

        cams = result.cameras.with_profiles(lenses)
        infos = tuple({**info, "image_size_px": [float(v) for v in size]} for info, size in zip(cams.info, sizes))
        result = replace(result, cameras=type(cams)(cams.names, cams.dlt, infos, cams.lenses))
    if dltdv_out and needs_profile(result.cameras):
        _image_sizes(image_size_px, result.cameras)          # refused before anything is written
    output = Path(output) if output else calib_dir / "calibration.json"
    write_calibration_json(output, result.to_dict(object_file=_object_file_entry(object_path, output)))
    if dltdv_out:
        export_dltdv(result.cameras, dltdv_out, image_height_px=image_height_px, image_size_px=image_size_px)
    return result, output, object_path


def profile_path_for(dltdv_out) -> Path:
    """Where ``--dltdv-out F`` writes the camera profile: ``F``'s stem + ``_profile.txt`` beside it."""
    dltdv_out = Path(dltdv_out)
    return dltdv_out.with_name(dltdv_out.stem + "_profile.txt")


def needs_profile(cams) -> bool:
    """True when the cameras carry a lens model (Brown, or a lens profile): the export writes a profile
    (with the distortion the lens has, zero when the distortion test left every term out)."""
    return any(lens is not None for lens in cams.lenses)


def export_dltdv(cams, dltdv_out, *, image_height_px=None, image_size_px=None):
    """Write DLTdv / Argus coefficients and, for cameras with a lens model, the easyWand / DLTdv8 camera profile.

    The coefficients are those of the undistorted cameras (:meth:`CameraSet.dltdv_export`);
    the profile (:func:`profile_path_for`) gives each camera's ``K`` and distortion, so
    DLTdv8 / easyWand undistort the raw pixels with it and triangulate with the coefficients.

    Parameters
    ----------
    cams : CameraSet
    dltdv_out : path-like
    image_height_px : float, optional
        Write the coefficients and the profile lower-left (DLTdv7 / easyWand style: a profile is
        in the pixel origin of the points it is used with).
    image_size_px : (W, H) or sequence of (W, H) per camera, optional
        The images' size, which a profile states; needed when a profile is written.

    Returns
    -------
    Path or None
        The profile written, None for plain DLT cameras (coefficients only).
    """
    from mocap.io.calibration import write_dltdv_coefficients
    from mocap.io.camera_profile import profile_from_camera, write_camera_profile

    dlt, lenses = cams.dltdv_export(image_height_px=image_height_px)
    profile = None
    if needs_profile(cams):
        sizes = _image_sizes(image_size_px, cams)
        profile = profile_path_for(dltdv_out)
        lines = [profile_from_camera(K, d, size, camera=c + 1) for c, ((K, d), size) in enumerate(zip(lenses, sizes))]
        if image_height_px is not None:
            lines = [p.flipped(image_height_px) for p in lines]
        write_camera_profile(profile, lines)
    write_dltdv_coefficients(dltdv_out, dlt)
    return profile


def _image_sizes(image_size_px, cams):
    """One (W, H) per camera from ``image_size_px`` (one pair, or one per camera)."""
    if image_size_px is None:
        sizes = [tuple(info.get("image_size_px", ())) for info in cams.info]
        if all(len(s) == 2 for s in sizes):
            return sizes
        raise MocapValueError("--dltdv-out: the cameras have a lens model, so a camera profile is written "
                              "beside the coefficients, and a profile states the image size: give "
                              "--image-size W,H (pixels)")
    arr = np.asarray(image_size_px, dtype=float)
    if arr.shape == (2,):
        return [tuple(arr)] * len(cams.names)
    if arr.shape == (len(cams.names), 2):
        return [tuple(a) for a in arr]
    raise MocapValueError(f"image size: expected (W, H) or one (W, H) per camera, got shape {arr.shape}")


def read_wand_trial(trial_dir, camera_names):
    """The two shaft markers of a trial as a wand for the calibration's cameras.

    The first and last of ``trial.toml`` ``[tool] markers`` (default T1, T2), with the
    distance ``[tool] marker_spacing_m`` when given (the key the digitizer reads). Cameras of
    the calibration that the trial lacks are NaN (with a warning); a trial camera absent from the calibration is an
    error naming the trial.

    Returns
    -------
    Wand
    """
    from mocap.camera.bundle import Wand
    from mocap.io.points2d import read_points2d
    from mocap.io.trial import read_trial

    cfg = read_trial(trial_dir)
    name = str(trial_dir)
    points_path = cfg.points2d_path()
    obs = read_points2d(points_path, image_height_px=cfg.image_height_px, marker_names=cfg.dltdv_markers,
                        require_frame=points_path.name == "points2d.csv")
    extra = [c for c in obs.cameras if c not in camera_names]
    if extra:
        raise InputFileError(points_path, f"wand trial {name}: camera {extra[0]!r} is not in the calibration"
                                          f"{did_you_mean(extra[0], camera_names)} "
                                          f"(it has {', '.join(camera_names)})", field="camera")
    absent = [c for c in camera_names if c not in obs.cameras]
    if absent:
        warnings.warn(f"wand trial {name}: no observations from camera(s) {', '.join(absent)}; they are refined "
                      "from the control points only", MocapWarning, stacklevel=2)
    pair = (cfg.tool_markers[0], cfg.tool_markers[-1])
    missing = [m for m in pair if m not in obs.markers]
    if missing or pair[0] == pair[1]:
        raise InputFileError(points_path, f"wand trial {name}: needs two tool markers ([tool] markers "
                                          f"{list(cfg.tool_markers)}), the file has {', '.join(obs.markers)}",
                             field="marker")
    uv = np.full((len(camera_names), obs.uv.shape[1], 2, 2), np.nan)
    for c, cam in enumerate(obs.cameras):
        uv[camera_names.index(cam)] = obs.uv[c][:, [obs.markers.index(m) for m in pair]]
    return Wand(name=name, uv_px=uv, distance_m=cfg.marker_spacing_m)


def wand_calibrate_folder(calib_dir, wand_dirs, *, model="dlt", object_path=None, points_path=None, output=None,
                          method="hartley", refine=False, leave_one_out=True, image_height_px=None,
                          dltdv_out=None, max_frames=400, distortion_terms=("k1",), loss="soft_l1",
                          image_size_px=None, distortion_test=True):
    """Cube calibration refined by bundle adjustment on the tool markers of ``wand_dirs``.

    Returns
    -------
    cube : CalibrationResult
        The cube-only calibration the adjustment starts from.
    bundle : BundleResult
    data : dict
        The ``calibration.json`` written.
    output, object_path : Path
    """
    from mocap.camera.bundle import bundle_adjust, wand_calibration_dict
    from mocap.camera.calibration import calibrate_cameras
    from mocap.io.calibration import write_calibration_json

    calib_dir, object_path, names, xyz, full, cameras, n_frames = _calibration_inputs(
        calib_dir, object_path, points_path, image_height_px, counts=True)
    wands = [read_wand_trial(Path(d), list(cameras)) for d in wand_dirs]
    try:
        cube = calibrate_cameras(xyz, full, camera_names=cameras, marker_names=names, method=method,
                                 refine=refine, leave_one_out=leave_one_out, check_scale=True)
    except MocapValueError as exc:
        raise InputFileError(object_path, str(exc)) from None
    bundle = bundle_adjust(cube.cameras, xyz, full, wands, model=model, max_frames=max_frames,
                           distortion_terms=distortion_terms, loss=loss, leave_one_out=leave_one_out,
                           object_frames=n_frames, distortion_test=distortion_test)
    output = Path(output) if output else calib_dir / "calibration.json"
    data = wand_calibration_dict(bundle, cube, xyz, full, object_file=_object_file_entry(object_path, output))
    if dltdv_out and needs_profile(bundle.cameras):
        _image_sizes(image_size_px, bundle.cameras)          # refused before anything is written
    write_calibration_json(output, data)
    if dltdv_out:
        export_dltdv(bundle.cameras, dltdv_out, image_height_px=image_height_px, image_size_px=image_size_px)
    return cube, bundle, data, output, object_path


def load_trial_cameras(cfg, obs_cameras, *, points_path):
    """Calibration of a trial, restricted to the trial's cameras (error naming any absent)."""
    from mocap.camera.cameraset import CameraSet

    cams = CameraSet.for_trial(cfg)
    missing = [c for c in obs_cameras if c not in cams.names]
    if missing:
        raise InputFileError(points_path, f"camera {missing[0]!r} is not in the calibration {cfg.calibration}"
                                          f"{did_you_mean(missing[0], cams.names)} "
                                          f"(it has {', '.join(cams.names)})", field="camera")
    return cams.subset(obs_cameras)


def check_observations(obs, points_path, *, whole_trial=False) -> None:
    """Refuse 2D data that cannot give a 3D trajectory, in one line naming the camera or marker.

    Always: two or more cameras must have observations. With ``whole_trial`` (a pipeline
    run, which goes on to filter and differentiate): at least two frames, and every marker
    seen by two or more cameras in some frame.
    """
    seen = obs.seen                                                     # (C, T, M)
    cams = [c for c, s in zip(obs.cameras, seen.any(axis=(1, 2))) if s]
    if len(cams) < 2:
        only = f"only camera {cams[0]!r} has observations" if cams else "no camera has an observation"
        raise InputFileError(points_path, f"{only}: triangulation needs two or more cameras", field="camera")
    if not whole_trial:
        return
    if len(obs.frames) < 2:
        raise InputFileError(points_path, f"1 frame (frame {int(obs.frames[0])}): a trial needs at least 2 frames "
                                          "to fill, filter and differentiate", field="frame")
    together = seen.sum(axis=0) >= 2                                    # (T, M)
    for j, marker in enumerate(obs.markers):
        if not together[:, j].any():
            by = [c for c, s in zip(obs.cameras, seen[:, :, j].any(axis=1)) if s]
            who = f"seen by {by[0]} only" if len(by) == 1 else ("in no frame" if not by else
                                                                   f"seen by {', '.join(by)} but never two at once")
            raise InputFileError(points_path, f"marker {marker!r} is never seen by two cameras in the same frame "
                                              f"({who}): nothing to triangulate", field="marker")


def gross_error_rule(calibration_figures, cameras, gross_error_px=None):
    """The gross-error threshold for a trial's cameras (px), and how it was chosen.

    Default: :func:`mocap.camera.triangulate.gross_error_threshold` of the worst
    calibration RMS of these cameras; ``"auto"`` (the residuals' own RMS) when the
    calibration has none (a DLTdv coefficient file); a number is taken as given.
    """
    from mocap.camera.triangulate import GROSS_ERROR_FACTOR, GROSS_ERROR_FLOOR_PX, gross_error_threshold

    if gross_error_px is not None:
        if gross_error_px != "auto" and (isinstance(gross_error_px, bool) or not isinstance(gross_error_px, (int, float))
                                         or not gross_error_px > 0):
            raise MocapValueError(f"gross_error_px: expected a positive number of pixels or \"auto\", "
                                  f"got {gross_error_px!r}")
        return gross_error_px, "given" if gross_error_px != "auto" else "the residuals' own RMS"
    rms = [v for c, v in (calibration_figures.get("rms_px") or {}).items()
           if c in cameras and isinstance(v, (int, float)) and np.isfinite(v)]
    if not rms:
        return "auto", f"{GROSS_ERROR_FACTOR:g} x the residuals' RMS, at least {GROSS_ERROR_FLOOR_PX:g} px"
    return gross_error_threshold(max(rms)), (f"{GROSS_ERROR_FACTOR:g} x the calibration's RMS ({max(rms):.3g} px), "
                                             f"at least {GROSS_ERROR_FLOOR_PX:g} px")


def gross_error_report(tri, *, cameras, markers, frames, limit=1000) -> dict:
    """The observations dropped as gross errors, for triangulation.json (first ``limit``)."""
    c, t, m = np.nonzero(tri.gross_rejected) if tri.gross_rejected is not None else ((), (), ())
    rows = [{"camera": cameras[ci], "marker": markers[mi], "frame": int(frames[ti]),
             "error_px": float(tri.camera_residual_px[ci, ti, mi]),
             "point": "re-triangulated" if tri.reconstructed[ti, mi] else "not reconstructed"}
            for ci, ti, mi in zip(c[:limit], t[:limit], m[:limit])]
    return {"threshold_px": tri.gross_error_px, "n_dropped": int(len(c)), "observations": rows}


def _warn_gross_errors(report, points_path, rule) -> None:
    """One warning line naming the first dropped observations (camera, marker, frame)."""
    rows = report["observations"]
    if not rows:
        return
    shown = "; ".join(f"{r['camera']} {r['marker']} frame {r['frame']} ({r['error_px']:.4g} px, point "
                      f"{r['point']})" for r in rows[:3])
    more = f"; and {report['n_dropped'] - 3} more (triangulation.json)" if report["n_dropped"] > 3 else ""
    warnings.warn(f"{points_path}: {report['n_dropped']} observation(s) with a reprojection error over "
                  f"{report['threshold_px']:.3g} px ({rule}) dropped: {shown}{more}", MocapWarning, stacklevel=3)


def _refuse_empty(tri, obs, points_path, calibration) -> None:
    """An error, before anything is written, when no sample could be reconstructed: an empty
    markers3d.csv is not a result (docs/errors.md, "Nothing reconstructed")."""
    if tri.reconstructed.any():
        return
    n_seen = int(obs.seen.sum())
    n_gross = int(tri.gross_rejected.sum()) if tri.gross_rejected is not None else 0
    with np.errstate(invalid="ignore"):
        res = tri.camera_residual_px[np.isfinite(tri.camera_residual_px)]
    med = f", median reprojection error {np.median(res):.4g} px" if res.size else ""
    why = (f"{n_gross} of its {n_seen} observations are gross errors{med}" if n_gross
           else f"no frame and marker has observations of two cameras ({n_seen} observations)")
    raise InputFileError(points_path, f"nothing could be reconstructed ({why}): expected pixels that the "
                                      f"calibration {calibration} projects the markers to (u and v swapped? pixel "
                                      "origin ([dltdv] image_height_px)? camera order? another session's "
                                      "calibration?); nothing written")


def _warn_implausible_residuals(tri, cameras, points_path, calibration) -> None:
    """One warning line when cameras' median reprojection residuals say the calibration is wrong."""
    from mocap.camera.triangulate import IMPLAUSIBLE_MEDIAN_RESIDUAL_PX, implausible_cameras

    overall, flagged = implausible_cameras(tri.camera_residual_px)
    if not flagged:
        return
    who = ", ".join(f"{cameras[c]} {med:.4g} px" for c, med in flagged)
    warnings.warn(f"{points_path}: median reprojection residual {overall:.4g} px ({who}), over "
                  f"{IMPLAUSIBLE_MEDIAN_RESIDUAL_PX:g} px: the calibration {calibration} does not fit these "
                  "pixels (pixel origin: [dltdv] image_height_px; camera order; another session's calibration?)",
                  MocapWarning, stacklevel=3)


def triangulate_trial(trial_dir, *, weighting="depth", reject_outliers=False, outlier_threshold_px=None,
                      write=True, out_dir=None, whole_trial=False, gross_error_px=None, uncertainty=True,
                      pixel_sd_px="trial", held=None):
    """Triangulate a trial's 2D observations and write ``out/markers3d.csv``.

    ``whole_trial`` (pipeline runs) refuses a single frame or a marker that cannot be
    reconstructed anywhere (:func:`check_observations`), before anything is written.

    ``gross_error_px``: observations with a larger reprojection error are dropped and the
    point re-triangulated (:func:`gross_error_rule`; default from the calibration's RMS,
    ``float("inf")`` keeps every observation). Each drop is named in one warning line and
    listed in ``triangulation.json`` (``gross_errors``).

    With ``uncertainty`` (the default, as in the pipeline's triangulate stage; it was off
    until round 3) the markers carry their covariance (docs/uncertainty.md) and the file its
    ``x_sd_m, y_sd_m, z_sd_m`` columns; ``uncertainty=False`` writes the round-1 file.
    ``pixel_sd_px`` is "trial" (the trial's own reprojection residuals), "calibration"
    (calibration.json's) or a number. Every default is the triangulate stage's
    (docs/api.md, "Defaults").

    ``held``, a dict, receives the 2D observations read, by file name (``TrialState.tables``).

    Returns
    -------
    markers : Markers3D
    summary : dict
        Per-camera residuals (px), share of samples reconstructed per marker, options.

    Raises
    ------
    InputFileError
        Naming the 2D file, when no sample at all could be reconstructed (every observation a
        gross error: u and v swapped, another pixel origin or calibration): an empty
        ``markers3d.csv`` is not written.
    """
    from mocap.io.markers3d import Markers3D, write_markers3d
    from mocap.io.points2d import read_points2d
    from mocap.io.trial import read_trial

    cfg = read_trial(trial_dir)
    points_path = cfg.points2d_path()
    obs = read_points2d(points_path, image_height_px=cfg.image_height_px, marker_names=cfg.dltdv_markers,
                        require_frame=points_path.name == "points2d.csv")
    check_observations(obs, points_path, whole_trial=whole_trial)
    if held is not None:
        held[points_path.name] = obs
    cams = load_trial_cameras(cfg, obs.cameras, points_path=points_path)
    cal_figures = _calibration_figures(cfg.calibration)
    gross_px, rule = gross_error_rule(cal_figures, obs.cameras, gross_error_px)
    tri = cams.triangulate(obs.uv, weighting=weighting, reject_outliers=reject_outliers,
                           outlier_threshold_px=outlier_threshold_px, gross_error_px=gross_px)
    gross = gross_error_report(tri, cameras=obs.cameras, markers=obs.markers, frames=obs.frames)
    gross["rule"] = rule
    _refuse_empty(tri, obs, points_path, cfg.calibration)
    _warn_gross_errors(gross, points_path, rule)
    _warn_implausible_residuals(tri, obs.cameras, points_path, cfg.calibration)
    markers = Markers3D(
        frames=obs.frames,
        time_s=obs.frames / cfg.rate_hz,
        markers=obs.markers,
        points_m=tri.points_m,
        residual_px=tri.residual_px,
        n_cameras=tri.n_cameras,
        cameras_used=np.moveaxis(tri.used & tri.reconstructed[None], 0, -1),
    )
    unc = None
    if uncertainty:
        from dataclasses import replace

        from .steps_uncertainty import calibration_errors, lens_matrices, triangulation_covariance_for

        cov, sd_px, source = triangulation_covariance_for(      # Brown: σ of the observed pixels, then the lens
            tri, cams.dlt, obs.uv, pixel_sd_px=pixel_sd_px, calibration_path=cfg.calibration, camera_names=obs.cameras,
            lenses=lens_matrices(cams))
        cal = calibration_errors(cfg.calibration, obs.cameras, cams.dlt, tri, sd_px)
        markers = replace(markers, covariance_m2=cov, calibration_var_m2=cal["variance_m2"],
                          calibration_cov_m2=cal["covariance_m2"], calibration_model=cal["model"])
        unc = {"pixel_sd_px": dict(zip(obs.cameras, map(float, sd_px))), "pixel_sd_source": source,
               "calibration_error": cal["source"]}
    summary = triangulation_summary(tri, cameras=obs.cameras, markers=obs.markers)
    if unc is not None:
        summary["uncertainty"] = unc
    summary["options"] = {"weighting": weighting, "reject_outliers": reject_outliers,
                          "outlier_threshold_px": tri.outlier_threshold_px}
    summary["gross_errors"] = gross
    summary["calibration"] = str(cfg.calibration)
    summary["calibration_quality"] = cal_figures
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
    """Figures a user reads after triangulation.

    Per camera, ``n_used`` counts the observations that entered a solve of two or more
    cameras: the very ones ``rms_px`` and ``median_px`` are computed over (and the residual
    figure draws). ``n_single_view`` counts those of samples no other camera kept, which
    cannot be triangulated and so have no residual; ``n_rejected`` those the outlier and
    gross-error rules dropped.
    """
    per_cam = {}
    for c, name in enumerate(cameras):
        solved = tri.used[c] & tri.reconstructed
        e = tri.camera_residual_px[c][solved]
        per_cam[name] = {
            "rms_px": float(np.sqrt(np.mean(e**2))) if e.size else None,
            "median_px": float(np.median(e)) if e.size else None,
            "n_used": int(solved.sum()),
            "n_single_view": int((tri.used[c] & ~tri.reconstructed).sum()),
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
    """A trial's own 3D input (docs/formats.md: a trial that starts from 3D data)."""
    for name in MARKERS3D_FILES:
        if (folder / name).is_file():
            return folder / name
    return None


def markers3d_source(folder: Path) -> Path | None:
    """The 3D file a pipeline without a triangulate stage reads: the trial's own
    (:func:`find_markers3d_input`), else ``out/markers3d.csv`` from an earlier ``mocap
    triangulate`` or pipeline run (an input then, though it lives in ``out/``: the run's
    fingerprint hashes it); None when neither exists."""
    folder = Path(folder)
    own = find_markers3d_input(folder)
    if own is not None:
        return own
    previous = folder / "out" / "markers3d.csv"
    return previous if previous.is_file() else None


def load_markers3d_input(state: TrialState) -> None:
    """Read 3D marker data that did not come from our triangulation."""
    cfg = state.cfg
    path = markers3d_source(cfg.folder)
    if path is None:
        has_2d = any((cfg.folder / n).is_file() for n in POINTS2D_FILES)
        hint = (" (the trial has 2D data: run `mocap triangulate` first, or a pipeline with a "
                "triangulate stage)" if has_2d else "")
        raise InputFileError(cfg.folder, "no 3D marker data: expected markers3d.csv, .c3d or .trc in the "
                                         f"trial folder, or out/markers3d.csv{hint}")
    rate, field = None, "time_s"
    if path.suffix.lower() == ".c3d":
        from mocap.io.c3d import read_c3d

        c3d = read_c3d(path)
        m, rate, field = c3d.markers3d, c3d.rate_hz, "POINT:RATE"
    elif path.suffix.lower() == ".trc":
        from mocap.io.opensim import read_trc

        trc = read_trc(path)
        m, rate, field = trc.markers3d, trc.rate_hz, "DataRate"
    else:
        from mocap.io.markers3d import read_markers3d_input

        # a file without time_s needs the rate stated in trial.toml, not the 100 Hz default
        m, rate = read_markers3d_input(path, rate_hz=cfg.rate_hz if "rate_hz" in cfg.raw else None)
    # One rule for every 3D file: a rate stated in trial.toml must agree with the file's;
    # without one, the file's own rate is used (also within 1 % of the 100 Hz default).
    if rate and "rate_hz" in cfg.raw and abs(rate / cfg.rate_hz - 1.0) > 0.01:
        raise InputFileError(path, f"the file's rate is {rate:.6g} Hz but trial.toml says rate_hz = "
                                   f"{cfg.rate_hz:g}", field=field)
    if rate and "rate_hz" not in cfg.raw and rate != cfg.rate_hz:
        from dataclasses import replace

        state.cfg = replace(cfg, rate_hz=float(rate))
    if len(m.frames) < 2:
        raise InputFileError(path, f"{len(m.frames)} frame(s): a trial needs at least 2 frames to fill, filter and "
                                   "differentiate", field="frame")
    state.markers3d = m
    state.quality["input"] = {"source": str(path), "n_frames": int(len(m.frames)), "markers": list(m.markers)}
    if path.parent == cfg.folder / "out":
        # An earlier triangulation's output, read as this run's input, with its record (the
        # report shows its residuals): both stay in out/ when this run is published.
        state.read_from_out += [n for n in ("markers3d.csv", "triangulation.json") if (path.parent / n).is_file()]


def triangulate_stage(trial_dir, *, out_dir=None, whole_trial=False, held=None, weighting="depth",
                      reject_outliers=False, outlier_threshold_px=None, gross_error_px=None, uncertainty=True,
                      pixel_sd_px="trial"):
    """The triangulate stage's ``markers3d.csv`` and ``triangulation.json``, with the stage's
    defaults: the one path of the pipeline's triangulate stage and of ``mocap triangulate``,
    so that the two write the same files (uncertainty on: the ``x_sd_m, y_sd_m, z_sd_m``
    columns, unless ``uncertainty`` is false).

    ``out_dir`` defaults to the trial's ``out/``; ``whole_trial`` and ``held`` as in
    :func:`triangulate_trial` (they change what is refused and kept in memory, not what is
    written). Returns what :func:`triangulate_trial` returns.
    """
    return triangulate_trial(trial_dir, weighting=weighting, reject_outliers=reject_outliers,
                             outlier_threshold_px=outlier_threshold_px, out_dir=out_dir, whole_trial=whole_trial,
                             gross_error_px=gross_error_px, uncertainty=bool(uncertainty), pixel_sd_px=pixel_sd_px,
                             held=held)


def step_triangulate(state: TrialState, *, weighting="depth", reject_outliers=False, outlier_threshold_px=None,
                     gross_error_px=None, uncertainty=True, pixel_sd_px="trial"):
    """Triangulate the trial's 2D data; a trial that holds 3D data skips to reading it.

    ``uncertainty = false`` writes the round-1 files exactly (no ``_sd`` columns anywhere
    downstream); ``pixel_sd_px``: see :func:`triangulate_trial`.
    """
    cfg = state.cfg
    has_2d = any((cfg.folder / n).is_file() for n in POINTS2D_FILES)
    if not has_2d and find_markers3d_input(cfg.folder) is not None:
        load_markers3d_input(state)
        state.quality["triangulation"] = {"skipped": "the trial holds 3D data"}
        return
    markers, summary = triangulate_stage(cfg.folder, out_dir=cfg.out, whole_trial=True, held=state.tables,
                                         weighting=weighting, reject_outliers=reject_outliers,
                                         outlier_threshold_px=outlier_threshold_px, gross_error_px=gross_error_px,
                                         uncertainty=uncertainty, pixel_sd_px=pixel_sd_px)
    state.markers3d = markers
    state.outputs += [cfg.out / "markers3d.csv", cfg.out / "triangulation.json"]
    never = [n for n, v in summary["markers"].items() if v["reconstructed_share"] == 0]
    if never:
        warnings.warn(f"marker(s) {', '.join(never)} never triangulated (every frame seen by two or more cameras "
                      "was rejected)", MocapWarning, stacklevel=2)
    elif summary["reconstructed_share"] < 0.5:
        warnings.warn(f"only {100 * summary['reconstructed_share']:.0f} % of the samples were triangulated",
                      MocapWarning, stacklevel=2)
    cal = {"file": str(cfg.calibration), **summary.pop("calibration_quality", {})}
    state.quality["calibration"] = cal
    state.quality["triangulation"] = summary


def wand_only_calibrate_folder(calib_dir, *, model="brown", output=None, dltdv_out=None, max_frames=2000,
                               distortion_terms=("k1",), loss="soft_l1", image_size_px=None, distortion_test=True):
    """Calibrate a folder without ``object.csv`` from its wand (docs/calibration.md, wand alone).

    ``image_size_px`` (one (W, H), or one per camera) overrides calib.toml's image sizes in the
    camera profile ``dltdv_out`` writes beside the coefficients. ``distortion_test``: leave out
    the asked-for distortion terms the data do not determine (Wald test, ``--model brown``).

    Returns
    -------
    result : mocap.camera.wand_init.WandOnlyResult
    data : dict
        The ``calibration.json`` written.
    output : Path
    folder : mocap.io.wand.WandFolder
    """
    from mocap.camera.wand_init import parse_axes, wand_only_calibrate, wand_only_dict
    from mocap.io.calibration import write_calibration_json
    from mocap.io.wand import read_wand_folder

    wf = read_wand_folder(calib_dir)
    axes = None
    if wf.axes is not None:
        try:
            axes = parse_axes(wf.axes)
        except MocapValueError as exc:
            raise InputFileError(wf.config_path, str(exc), field="frame.axes") from None
        if wf.axis_uv_px is not None and wf.axis_uv_px.shape[1] != len(axes) + 1:
            raise InputFileError(wf.axis_path, f"{wf.axis_uv_px.shape[1]} axis points for axes {wf.axes!r} "
                                               f"({len(axes) + 1} expected: the origin first)")
    # read_wand_folder flipped the profile with the points ([dltdv] image_height_px): both upper-left here.
    profile = None if wf.profiles is None else [(p.camera_matrix(), p.distortion()) for p in wf.profiles]
    try:
        result = wand_only_calibrate(
            wf.uv_px, wf.image_size_px, wf.length_m, camera_names=wf.cameras, background_uv=wf.background_uv_px,
            axis_uv=wf.axis_uv_px, axes=axes, profile=profile, intrinsics=wf.intrinsics, model=model,
            distortion_terms=distortion_terms, loss=loss, max_frames=max_frames,
            origin_m=wf.origin_m, distortion_test=distortion_test)
    except MocapValueError as exc:
        # the lab frame's points and the profile fail in their own files, not in the wand's
        where = wf.wand_path
        if wf.axis_path is not None and str(exc).startswith("axis points"):
            where = wf.axis_path
        elif wf.profile_path is not None and str(exc).startswith("the camera profile"):
            where = wf.profile_path
        raise InputFileError(where, str(exc)) from None
    output = Path(output) if output else Path(calib_dir) / "calibration.json"
    files = {"wand": wf.wand_path.name, "config": wf.config_path.name}
    if wf.axis_path is not None:
        files["axis"] = wf.axis_path.name
    if wf.background_uv_px is not None:
        files["background"] = "background_xypts.csv"
    if wf.profile_path is not None:
        files["camera_profile"] = str(wf.profile_path)
    data = wand_only_dict(result, frames=wf.frames, files=files, image_size_px=wf.image_size_px)
    write_calibration_json(output, data)
    if dltdv_out:
        export_dltdv(result.cameras, dltdv_out, image_height_px=wf.image_height_px,
                     image_size_px=wf.image_size_px if image_size_px is None else image_size_px)
    return result, data, output, wf
