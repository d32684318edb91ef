"""The reconstruct step: tool markers the cameras lost, placed from the tool's pose (equations.md §g.5)."""

from __future__ import annotations

import warnings

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

from .state import TrialState


def _skip(state: TrialState, reason: str) -> None:
    state.skip("reconstruct", reason)


def step_reconstruct(state: TrialState, *, enabled=True, markers=None, max_residual_sd=5.0, max_trocar_sd=5.0,
                     miss_sd_m="measured"):
    """Place the tool markers of partly seen frames from the tool's pose fitted to their 2D points.

    For every frame not fully triangulated with at least two 2D observations of the tool's
    markers, the shaft's line pose is fitted to the reprojection error of those observations
    with the trocar (estimated from the fully measured frames) as a soft constraint; the
    markers the frame lacks are placed on it with their first-order covariance, status
    ``reconstructed``. Poses with an observation over ``max_residual_sd`` pixel SDs from its
    projection, or a miss of the trocar over ``max_trocar_sd`` prior SDs, are dropped and
    counted (quality.json ``reconstruction``).

    ``enabled = false`` switches the stage off; a trial where no frame needs it is left
    exactly as it was (no quality.json entry either). ``miss_sd_m``: the SD of the true
    line's miss of the trocar, "measured" (the fully seen frames' miss less its predicted
    noise, at least 0.25 mm) or a number of metres. The stage needs the trial's own 2D data:
    a trial that starts from 3D data is left as it is.
    """
    from mocap.core.vocabulary import RECONSTRUCTED  # noqa: F401  (the status the fill stage gives them)
    from mocap.robot.reconstruct import (
        reconstruct_tool_markers,
        tool_offsets,
        trocar_miss_scatter,
    )

    if not enabled:
        return
    for name, v in (("max_residual_sd", max_residual_sd), ("max_trocar_sd", max_trocar_sd)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
            raise MocapValueError(f"reconstruct: {name} must be a positive number of SDs, got {v!r}")
    if miss_sd_m != "measured" and (isinstance(miss_sd_m, bool) or not isinstance(miss_sd_m, (int, float))
                                    or not miss_sd_m >= 0):
        raise MocapValueError(f"reconstruct: miss_sd_m must be \"measured\" or a number of metres >= 0, "
                              f"got {miss_sd_m!r}")
    m = state.markers3d
    cfg = state.cfg
    from mocap.io.trial import POINTS2D_FILES

    if not any((cfg.folder / n).is_file() for n in POINTS2D_FILES):
        return                      # 3D input: no 2D points to fit a pose to, the trial is left as it is
    points_path = cfg.points2d_path() if m is not None else None
    obs = state.tables.get(points_path.name) if points_path is not None else None
    if m is None or obs is None or "skipped" in state.quality.get("triangulation", {}):
        _skip(state, "needs the trial's 2D observations (a triangulate stage on 2D data)")
        return
    names = state.tool_markers_for("reconstruct", markers)
    if names is None:
        return
    idx = [m.markers.index(n) for n in names]
    oidx = [obs.markers.index(n) for n in names]
    X = m.points_m[:, idx]                                                  # (T, K, 3)
    measured = np.isfinite(X).all(axis=-1)
    full = measured.all(axis=1)
    seen = np.isfinite(obs.uv[:, :, oidx]).all(axis=-1)                     # (C, T, K)
    need = ~full & (seen.sum(axis=(0, 2)) >= 2)
    if not need.any():
        return                                                             # nothing to do: the trial is unchanged
    if full.sum() < 10:
        _skip(state, f"{int(full.sum())} frame(s) with every tool marker measured: too few to place the trocar")
        return
    from mocap.robot.trocar import estimate_trocar, trocar_covariance

    from .steps_camera import load_trial_cameras

    cams = load_trial_cameras(cfg, obs.cameras, points_path=points_path)
    uv = obs.uv[:, :, oidx]
    uv = cams.undistort(uv) if cams.has_distortion else uv
    # measured markers enter with the cameras triangulation kept (gross errors left out)
    if m.cameras_used is not None:
        used = np.moveaxis(m.cameras_used[:, idx], -1, 0)                   # (C, T, K)
        uv = np.where((used | ~measured[None])[..., None], uv, np.nan)
    pixel_sd = _pixel_sd(state, obs.cameras, obs.uv)
    Xfull = np.where(full[:, None, None], X, np.nan)
    # the trocar prior's weights need the measured markers' covariances: the triangulate
    # stage's, or (uncertainty off) the same ones made here, so the switch changes no estimate
    S = m.covariance_m2 if m.covariance_m2 is not None else _marker_covariance(m, cams, pixel_sd)
    S = None if S is None else S[:, idx]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)     # the rcm stage warns about the excursion
        est = estimate_trocar(Xfull)
    trocar_cov = None
    if S is not None:
        trocar_cov = trocar_covariance(Xfull, np.where(full[:, None, None, None], S, np.nan), est.point_m).covariance_m2
    scatter = trocar_miss_scatter(Xfull, S, est.point_m)
    sd_miss = scatter["sd_m"] if miss_sd_m == "measured" else float(miss_sd_m)
    spacing, offsets_source = cfg.marker_spacing_m, "measured"
    offsets = tool_offsets(Xfull)
    if spacing is not None:
        offsets = offsets * (float(spacing) / offsets[-1])
        offsets_source = "trial.toml [tool] marker_spacing_m"
    model = m.calibration_model or {}
    dlt_cov = model.get("parameter_covariances")
    if dlt_cov is not None and not np.allclose(model.get("dlt"), cams.dlt):
        dlt_cov = None
    rec = reconstruct_tool_markers(cams.dlt, uv, X, pixel_sd, offsets, est.point_m, trocar_cov_m2=trocar_cov,
                                   miss_sd_m=sd_miss, max_residual_sd=max_residual_sd, max_trocar_sd=max_trocar_sd,
                                   dlt_covariances=dlt_cov)
    T, M = m.points_m.shape[:2]
    placed = np.zeros((T, M), bool)
    placed[:, idx] = rec.placed
    pts = np.where(placed[..., None], np.nan, m.points_m)
    pts[:, idx] = np.where(rec.placed[..., None], rec.points_m, pts[:, idx])
    cov = None
    t, k = np.nonzero(rec.placed)
    if m.covariance_m2 is not None:
        # The pose's covariance has two parts: the pixel noise's, new in every frame, goes where
        # a measured sample's goes (the fill and the low-pass reduce it); the trocar prior's
        # (its estimate, the true line's miss) is the same over many frames, so it joins the
        # calibration's part, which no filter reduces.
        slow = np.zeros(rec.placed.shape + (3, 3))
        slow[t, k] = np.einsum("nia,nja->nij", rec.trocar_sensitivity, rec.trocar_sensitivity)
        cov = np.array(m.covariance_m2, copy=True)
        cov[:, idx] = np.where(rec.placed[..., None, None], rec.covariance_m2 - slow, cov[:, idx])
        from dataclasses import replace

        if m.calibration_cov_m2 is not None:
            cal = np.array(m.calibration_cov_m2, copy=True)
        else:
            cal = np.broadcast_to(m.calibration_var_m2 * np.eye(3), (T, M, 3, 3)).copy()
        here = cal[:, idx]
        if rec.calibration_covariance_m2 is not None:     # the calibration's error as it reaches them
            here = np.where(rec.placed[..., None, None], rec.calibration_covariance_m2, here)
        cal[:, idx] = np.where(rec.placed[..., None, None], here + slow, cal[:, idx])
        state.markers3d = m = replace(m, calibration_cov_m2=cal)
    state.reconstruction = {"placed": placed, "points_m": pts, "covariance_m2": cov,
                            "residual_px": rec.residual_px}
    if cov is not None:
        # ∂X/∂ε and ∂X/∂ξ of the placed samples, for the joints (steps_uncertainty)
        state.reconstruction["trocar_sensitivity"] = (t, np.asarray(idx)[k], rec.trocar_sensitivity)
        frames = np.flatnonzero(rec.placed.any(axis=1))
        state.reconstruction["pixel_cross_m2"] = (frames, np.asarray(idx), rec.pixel_cross_m2[frames])
        if rec.calibration_sensitivity is not None:
            state.reconstruction["calibration_sensitivity"] = (t, np.asarray(idx)[k], rec.calibration_sensitivity)
    state.quality["reconstruction"] = _quality(rec, names, measured, seen, full, offsets, offsets_source, est, trocar_cov,
                                               scatter, sd_miss, pixel_sd, obs.cameras, max_residual_sd,
                                               max_trocar_sd, m.frames)
    n_drop = int(rec.dropped.sum())
    if n_drop:
        warnings.warn(f"reconstruct: {n_drop} of {int(rec.attempted.sum())} partly seen frames dropped: their tool "
                      f"pose does not fit the 2D points (> {max_residual_sd:g} pixel SDs) or misses the trocar "
                      f"(> {max_trocar_sd:g} SDs); quality.json reconstruction", MocapWarning, stacklevel=2)


def _pixel_sd(state, cameras, uv):
    """Per-camera pixel SD: the triangulate stage's, else the trial's own 2D tracks as the
    triangulate stage measures them (``uv``: the observed pixels, every marker)."""
    got = (state.quality.get("triangulation", {}).get("uncertainty") or {}).get("pixel_sd_px") or {}
    if all(c in got and got[c] for c in cameras):
        return np.array([float(got[c]) for c in cameras])
    from mocap.camera.triangulate import pixel_sd_from_tracks

    sd = np.asarray(pixel_sd_from_tracks(uv), dtype=float)
    return np.where(np.isfinite(sd), sd, np.nanmax(sd) if np.isfinite(sd).any() else 1.0)


def _marker_covariance(m, cams, pixel_sd):
    """(T, M, 3, 3) triangulation covariances of the markers, as the triangulate stage makes
    them with its uncertainty on (same cameras used, same lenses, same pixel SD)."""
    from mocap.camera.triangulate import triangulation_covariance

    from .steps_uncertainty import lens_matrices

    if m.cameras_used is None:
        return None
    used = np.moveaxis(m.cameras_used, -1, 0)                                # (C, T, M)
    return triangulation_covariance(cams.dlt, m.points_m, used, pixel_sd_px=pixel_sd, lenses=lens_matrices(cams))


def _stats(x):
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    return {"rms": float(np.sqrt(np.mean(x**2))), "median": float(np.median(x)),
            "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def _quality(rec, names, measured, seen, full, offsets, offsets_source, est, trocar_cov, scatter, sd_miss, pixel_sd, cameras,
             max_residual_sd, max_trocar_sd, frames) -> dict:
    ok = rec.attempted & ~rec.dropped
    per_marker = {}
    for k, n in enumerate(names):
        one_cam = rec.placed[:, k] & (seen[:, :, k].sum(axis=0) == 1)
        per_marker[n] = {"n_reconstructed": int(rec.placed[:, k].sum()),
                         "n_one_camera": int(one_cam.sum()),
                         "n_unseen": int((rec.placed[:, k] & (seen[:, :, k].sum(axis=0) == 0)).sum()),
                         "n_dropped": int((rec.dropped & ~measured[:, k]).sum())}
    dropped_frames = np.flatnonzero(rec.dropped)
    return {
        "markers": per_marker,
        "n_frames_attempted": int(rec.attempted.sum()),
        "n_frames_reconstructed": int(ok.sum()),
        "n_frames_dropped": int(rec.dropped.sum()),
        "n_dropped_residual": int((rec.dropped & ~(rec.trocar_sd > max_trocar_sd)).sum()),
        "n_dropped_trocar": int((rec.dropped & (rec.trocar_sd > max_trocar_sd)).sum()),
        "dropped_frames": [int(frames[i]) for i in dropped_frames[:100]],
        "n_frames_fully_measured": int(full.sum()),
        "residual_px": _stats(rec.residual_px[ok]),
        "trocar_miss_m": _stats(rec.miss_m[ok]),
        "limits": {"max_residual_sd": float(max_residual_sd), "max_trocar_sd": float(max_trocar_sd)},
        "offsets_m": {n: float(o) for n, o in zip(names, offsets)},
        "offsets_source": offsets_source,
        "trocar_m": [float(v) for v in est.point_m],
        "trocar_sd_m": (None if trocar_cov is None else [float(v) for v in np.sqrt(np.diag(trocar_cov))]),
        "miss_observed_rms_m": scatter["observed_rms_m"],
        "miss_noise_rms_m": scatter["noise_rms_m"],
        "miss_sd_m": float(sd_miss),
        "pixel_sd_px": dict(zip(cameras, map(float, pixel_sd))),
    }
