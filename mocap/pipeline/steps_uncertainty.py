"""Uncertainty glue (docs/uncertainty.md): the steps call these to carry covariances along.

Pixels -> triangulation covariance (+ the calibration's common error) -> gap-filling
prediction covariance -> low-pass and central differences (composite kernels) -> RCM joints,
rates and tip through the IK Jacobian, with the trocar's covariance from its fit. Each helper
does nothing when the covariance of the previous stage is absent (``uncertainty = false`` on
the triangulate or fill stage, or 3D input without ``_sd`` columns).
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

from .state import TrialState

PIXEL_SD_CHOICES = ("trial", "residuals", "calibration")

#: Block length of the trocar's sandwich covariance (s): longer than the low-pass's memory.
TROCAR_BLOCK_S = 1.0


def calibration_pixel_sd(calibration_path, camera_names) -> np.ndarray:
    """Per-axis pixel SD from calibration.json's residuals, pooled over the cameras.

    ``rms_px² = mean(du² + dv²)`` over a camera's n control points leaves ``2n - 11``
    degrees of freedom (the DLT has 11 parameters), so ``σ² = Σ_c n_c rms_c² / Σ_c (2n_c - 11)``
    per axis, not ``rms_px² / 2`` (which underestimates σ by a factor 1.3 with the 8-point
    cube). Pooled, because one camera's 5 degrees of freedom give a σ anywhere within
    ±60 % of the truth (0.14-0.52 px for a true 0.5 px on synthetic sessions).
    """
    body = json.loads(Path(calibration_path).read_text(encoding="utf-8"))
    cams = {c.get("name"): c for c in body.get("cameras", []) if isinstance(c, dict)}
    ss, dof = 0.0, 0
    for name in camera_names:
        c = cams.get(name, {})
        rms, n = c.get("rms_px"), c.get("n_points")
        if rms is None or not n or 2 * n <= 11:
            raise MocapValueError(f"{calibration_path}: camera {name!r} has no rms_px / n_points > 5 to take the "
                                  "pixel noise from; use pixel_sd_px = \"trial\" or a number")
        ss += n * float(rms) ** 2
        dof += 2 * n - 11
    return np.full(len(camera_names), np.sqrt(ss / dof))


def calibration_variance(calibration_path) -> float:
    """Per-axis variance of the calibration's own error, common to every sample (m²).

    ``reconstruction_rms_m² / 3``: the control points rebuilt with the calibrated cameras
    (on synthetic sessions this matched the calibration-only error of trial points within
    a factor 1.1-1.5; the leave-one-out RMS overstated it 3-6 times, being an
    extrapolation from 7 points that includes the left-out point's own pixel noise).
    0 when the file has no such figure.
    """
    try:
        body = json.loads(Path(calibration_path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return 0.0
    rms = body.get("reconstruction_rms_m") if isinstance(body, dict) else None
    return float(rms) ** 2 / 3.0 if isinstance(rms, (int, float)) and np.isfinite(rms) else 0.0


def calibration_parameter_covariances(calibration_path, camera_names, dlt):
    """(C, 11, 11) DLT parameter covariances from calibration.json and its object file, or None.

    Each camera's covariance comes from the control points it saw (the keys of its
    ``residuals_px``) with the pooled, dof-corrected σ of :func:`calibration_pixel_sd`.
    None when the file does not say which points or the object file cannot be read (then
    the isotropic :func:`calibration_variance` is used).
    """
    from mocap.camera.uncertainty import dlt_parameter_covariance
    from mocap.io.calibration import read_object

    path = Path(calibration_path)
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
        obj = Path(body["object"])
        names, points = read_object(obj if obj.is_absolute() else path.parent / obj)
        sd = calibration_pixel_sd(path, camera_names)
        cams = {c["name"]: c for c in body["cameras"]}
        covs = []
        for c, name in enumerate(camera_names):
            seen = [names.index(m) for m in cams[name]["residuals_px"] if m in names]
            covs.append(dlt_parameter_covariance(dlt[c], points[seen], pixel_sd_px=sd[c]))
        return np.asarray(covs)
    except (OSError, ValueError, KeyError, TypeError, MocapValueError, np.linalg.LinAlgError):
        return None


#: Frames per block when computing calibration sensitivities (memory ~ block x M x 3 x 11C).
_SENSITIVITY_BLOCK = 4096


def calibration_covariance_samples(dlt, parameter_covariances, points_m, used) -> np.ndarray:
    """Per-sample covariance (T, M, 3, 3) of the calibration's error.

    Exact on every 10th frame and wherever the cameras change, linearly interpolated in
    time between (:func:`~mocap.camera.uncertainty.decimated_field`: the field is smooth).
    """
    from mocap.camera.uncertainty import calibration_covariance, decimated_field, expand_field

    T, M = points_m.shape[:2]
    field = decimated_field(lambda X, U: calibration_covariance(dlt, parameter_covariances, X, U),
                            points_m, np.asarray(used).reshape(len(dlt), T, M))
    return expand_field(*field).reshape(T, M, 3, 3)


def lens_matrices(cams):
    """Each camera's ``(K, dist)`` for :func:`~mocap.camera.triangulate.triangulation_covariance`
    (None for a DLT camera), or None when no camera has a lens model."""
    return [None if x is None else (x.K, x.dist) for x in cams.lenses] if cams.has_distortion else None


def triangulation_covariance_for(tri, dlt, uv, *, pixel_sd_px, calibration_path, camera_names, lenses=None):
    """(covariance (T, M, 3, 3), pixel SD per camera (C,), calibration variance, source).

    ``uv`` are the observed pixels; ``lenses`` the Brown cameras' ``(K, dist)`` (None for
    a DLT camera): their noise reaches the undistorted pixels the triangulation solves on
    through the undistortion's Jacobian
    (:func:`~mocap.camera.triangulate.triangulation_covariance`).

    ``pixel_sd_px``: "trial" (default: the jitter of the trial's own 2D tracks,
    :func:`~mocap.camera.triangulate.pixel_sd_from_tracks`), "residuals" (the trial's
    reprojection residuals: they include the calibration's misfit, so σ comes out 10-25 %
    high on synthetic sessions), "calibration" (calibration.json, pooled) or a number.
    """
    from mocap.camera.triangulate import pixel_sd_from_residuals, pixel_sd_from_tracks, triangulation_covariance

    if isinstance(pixel_sd_px, str):
        if pixel_sd_px == "trial":
            sd = pixel_sd_from_tracks(uv)
        elif pixel_sd_px == "residuals":
            sd = pixel_sd_from_residuals(tri.camera_residual_px, tri.used)
        elif pixel_sd_px == "calibration":
            sd = calibration_pixel_sd(calibration_path, camera_names)
        else:
            raise MocapValueError(f"triangulate: pixel_sd_px must be \"trial\", \"residuals\", \"calibration\" or "
                                  f"a number of pixels, got {pixel_sd_px!r}")
        source = pixel_sd_px
    else:
        try:
            sd = np.broadcast_to(np.asarray(pixel_sd_px, dtype=float), (len(camera_names),)).copy()
        except (TypeError, ValueError):
            raise MocapValueError(f"triangulate: pixel_sd_px must be \"trial\", \"calibration\" or a number of "
                                  f"pixels (or one per camera), got {pixel_sd_px!r}") from None
        source = "given"
    sd = np.where(np.isfinite(sd), sd, np.nanmax(sd) if np.isfinite(sd).any() else 1.0)
    cov = triangulation_covariance(dlt, tri.points_m, tri.used, pixel_sd_px=sd, lenses=lenses)
    return cov, sd, source


def fill_with_covariance(state: TrialState, filled_kw: dict):
    """Gap filling with the prediction covariance; returns (filled, status) and sets state.cov_m2."""
    from mocap.conditioning import fill_gaps_with_weights

    m = state.markers3d
    filled, status, cov, weights = fill_gaps_with_weights(m.points_m, m.covariance_m2, **filled_kw)
    state.cov_m2 = cov
    state.fill_weights = weights
    return filled, status


def kinematics_covariances(state: TrialState, v_status, a_status, j_status):
    """Propagate state.cov_m2 through the low-pass and the differences; None when off."""
    from mocap.conditioning import MISSING, butterworth_sos, composite_kernels, propagate_covariance_exact

    if state.cov_m2 is None:
        return None
    lp = state.quality.get("lowpass")
    sos = None
    if state.filtered_m is not None and lp is not None:
        sos = butterworth_sos(rate_hz=state.rate_hz, cutoff_hz=lp["cutoff_hz"], order=lp["order_per_pass"],
                              dual_pass_correction=lp["dual_pass_correction"])
    kernels = composite_kernels(rate_hz=state.rate_hz, sos=sos)
    position = state.filtered_m if state.filtered_m is not None else state.filled_m
    defined = {"position": np.isfinite(position).all(axis=-1), "velocity": v_status != MISSING,
               "acceleration": a_status != MISSING, "jerk": j_status != MISSING}
    # the exact rows within a kernel half-width of a segment end or a filled sample, the
    # filled samples' covariance with their neighbours carried through the fill's weights
    segments = np.isfinite(state.filled_m).all(axis=-1)
    covs = propagate_covariance_exact(state.cov_m2, kernels, rate_hz=state.rate_hz, sos=sos, segments=segments,
                                      fill=state.fill_weights, defined=defined)
    state.kinematics_cov = covs
    state.position_kernel = kernels["position"]
    state.position_sos = sos
    cal = state.markers3d.calibration_covariance()
    state.quality["uncertainty"] = {
        "calibration_sd_m": float(np.sqrt(np.nanmedian(np.trace(cal, axis1=-2, axis2=-1)) / 3)),
        "kernel_length": int(len(kernels["position"])),
        "filter": "Butterworth filtfilt" if sos is not None else "none",
    }
    return covs


def kinematics_sd(state: TrialState, covs) -> dict:
    """The Kinematics _sd fields: per-axis SDs, the calibration's common error on positions only."""
    from mocap.conditioning import sd_from_covariance

    if covs is None:
        return {}
    from mocap.conditioning import carry_nearest

    cal = state.markers3d.calibration_covariance()
    if np.ndim(cal) == 4:                  # a smooth field: filled samples take their neighbours'
        cal = carry_nearest(cal)
    pos = covs["position"] + cal
    return {"position_sd_m": sd_from_covariance(pos), "velocity_sd_m_s": sd_from_covariance(covs["velocity"]),
            "acceleration_sd_m_s2": sd_from_covariance(covs["acceleration"]),
            "jerk_sd_m_s3": sd_from_covariance(covs["jerk"])}


def joint_uncertainty(state: TrialState, idx, X_measured, estimate) -> dict:
    """SDs of the joints, their rates and the tip into state.joints["sd"]; quality figures.

    Noise: ``J Σ Jᵀ`` with the filtered markers' covariances (rates: the composite-kernel
    covariances of their velocity / acceleration) plus the trocar's noise covariance on s3.
    Calibration: one error δL for the whole trial, carried as sensitivities of the markers
    and of the trocar so that what it does to the direction and to the distance along the
    shaft comes out with its correlation (a common shift cancels in angles and s3). Without
    a parameter model only an isotropic variance is known: then it is added to the absolute
    positions (tip, trocar) only. Rates get no calibration term (δL is constant in time).
    """
    from mocap import robot as rcm
    from mocap.conditioning import central_differences

    covs = state.kinematics_cov
    if covs is None:
        return {}
    j, X = state.joints, state.kinematics.position_m[:, idx]
    C, R, u = j["trocar_m"], j["R_lab_rcm"], j["direction"]
    trocar_noise, out, weights = (None, {}, None) if estimate is None else _trocar_noise(state, idx, X_measured, C)
    jac = rcm.ik_jacobian(X, trocar_m=C, R_lab_rcm=R, tip_offset_m=state.cfg.tip_offset_m)
    cal_var, cal_trocar = _calibration_joint_covariance(state, idx, X, jac, u, weights)
    cal_var = cal_var + _reconstructed_trocar_variance(state, idx, jac)
    if trocar_noise is not None:
        out.update({"trocar_cov_m2": trocar_noise + cal_trocar,
                    "trocar_sd_m": np.sqrt(np.diag(trocar_noise + cal_trocar))})
    du, ddu, _ = central_differences(u, rate_hz=state.rate_hz)
    cross = _reconstructed_cross(state, idx, len(X))
    sd, full = {}, {}
    # rates: d/dt of the IK ≈ J(t) times the markers' rate, whose covariance the composite kernel gave
    for suffix, key, grad, values in (("", "position", -u, j["q"]), ("_s", "velocity", -du, j["dq"]),
                                      ("_s2", "acceleration", -ddu, j["ddq"])):
        cov = rcm.joint_covariance(jac, covs[key][:, idx], trocar_covariance=trocar_noise, s3_trocar_gradient=grad)
        if cross is not None:
            rows, term = _cross_term(jac, cross[key])
            cov[rows] += term
        full[key] = cov[:, :3, :3]
        d = np.diagonal(cov, axis1=-2, axis2=-1) + (cal_var if key == "position" else 0.0)
        if key in ("position", "velocity"):                                # the metrics' SDs and noise bias
            j["tip_noise_cov_m2" if key == "position" else "tip_velocity_noise_cov_m2_s2"] = cov[:, 3:, 3:]
        with np.errstate(invalid="ignore"):
            s = np.sqrt(np.where(d >= 0, d, np.nan))                       # (T, 6)
        for i, name in enumerate(("phi1_rad", "phi2_rad", "s3_m")):
            sd[name + suffix] = np.where(np.isfinite(values[:, i]), s[:, i], np.nan)
        if key == "position":
            for i, a in enumerate("xyz"):
                sd[f"tip_{a}_m"] = np.where(np.isfinite(j["tip_m"][:, i]), s[:, 3 + i], np.nan)
    j["sd"] = sd
    j["qva_uncertainty"] = joint_state_covariance(state, full, cal_var[:, :3], trocar_noise, (-u, -du, -ddu))
    out["joint_sd_median"] = {name: (float(np.nanmedian(v)) if np.isfinite(v).any() else None)
                              for name, v in sd.items()}
    return out


def joint_state_covariance(state: TrialState, full, cal_var, trocar_noise, s3_gradients) -> dict:
    """The joints' covariance of ``(q, q', q'')`` per sample, for the dynamics' SDs.

    Diagonal blocks: the noise covariances of q, q' and q'' across the three joints at one
    sample (``J Cov(M) Jᵀ`` with the trocar on s3), plus the calibration's variance on q
    (per joint). Cross blocks: the markers' errors of one sample enter q and q'' through
    the same sample's neighbours, ``Cov(M_t, M''_t) = Σ_j h0_j h2_j Σ_{t-j}`` (h0, h2 the
    composite position and acceleration kernels); with Σ locally constant that is
    ``(c02 / c22) Cov(M''_t)``, ``c_ab = Σ_j h_a,j h_b,j``, so
    ``Cov(q, q'') = (c02/c22) Cov_noise(q'')``. ``c01`` and ``c12`` vanish (the velocity
    kernel is odd, the others even), so q' is uncorrelated with q and q'' at one sample
    except through the trocar, whose one error enters s3, s3' and s3'' as ``-u·δC``,
    ``-u'·δC``, ``-u''·δC``.

    Returns
    -------
    dict
        ``cov`` (T, 9, 9) in the order (q, q', q'') x (phi1, phi2, s3); ``systematic_q_sd``
        (T, 3), the calibration's part of q's SD (constant in time); ``noise = (kernels,
        white_cov)``, the composite kernels and ``Cov_noise(q'') / c22`` (T, 3, 3), the
        per-sample covariance of the white errors they filter; ``trocar = ((−u, −u', −u''),
        Σ_C)``; ``columns``. For the RMS SDs of the dynamics
        (:func:`mocap.robot.load_uncertainty.peak_rms_sd`).
    """
    from mocap.conditioning import composite_kernels

    kernels = composite_kernels(rate_hz=state.rate_hz, sos=state.position_sos)
    h0, h1, h2 = kernels["position"], kernels["velocity"], kernels["acceleration"]
    T = full["position"].shape[0]
    cov = np.zeros((T, 9, 9))
    g = [np.nan_to_num(x) for x in s3_gradients]
    Sc = np.zeros((3, 3)) if trocar_noise is None else np.asarray(trocar_noise, dtype=float)

    def trocar_term(a, b):
        """(T,) the trocar's covariance between s3 of blocks a and b (its only non-zero entry)."""
        return np.einsum("ti,ij,tj->t", g[a], Sc, g[b])

    keys = ("position", "velocity", "acceleration")
    for b, key in enumerate(keys):
        cov[:, 3 * b:3 * b + 3, 3 * b:3 * b + 3] = full[key]
    for i in range(3):
        cov[:, i, i] += cal_var[:, i]
    # the trocar terms touch s3 alone: entries (2, 2) of the 3 x 3 blocks, written as such
    # (no (T, 3, 3) arrays of zeros)
    a_noise = full["acceleration"].copy()
    a_noise[:, 2, 2] -= trocar_term(2, 2)
    qa = float(h0 @ h2) / float(h2 @ h2) * a_noise
    qa[:, 2, 2] += trocar_term(0, 2)
    cov[:, 0:3, 6:9] = qa
    cov[:, 6:9, 0:3] = np.swapaxes(qa, 1, 2)
    for b1, b2 in ((0, 1), (1, 2)):
        cov[:, 3 * b1 + 2, 3 * b2 + 2] = cov[:, 3 * b2 + 2, 3 * b1 + 2] = trocar_term(b1, b2)
    with np.errstate(invalid="ignore"):
        sys_sd = np.sqrt(np.maximum(np.asarray(cal_var, dtype=float), 0.0))
    return {"cov": cov, "systematic_q_sd": sys_sd, "columns": ("phi1_rad", "phi2_rad", "s3_m"),
            "noise": ((h0, h1, h2), a_noise / float(h2 @ h2)),
            "trocar": None if trocar_noise is None else (np.stack(g), Sc)}


def _trocar_noise(state, idx, X_measured, C):
    """The trocar's noise covariance (3, 3), its quality figures and its calibration weights.

    Model-based (pixel noise of the raw samples) and empirical (block sandwich on the
    filtered samples the fit used, which also sees filter lag bending the lines off one
    point); the larger, in trace, is used. The weights ``(a, BBᵀ, F⁻¹)`` of
    :func:`mocap.robot.trocar.trocar_point_weights` carry the calibration's error into it.
    """
    from mocap.robot.trocar import trocar_uncertainty

    raw = np.where(np.isfinite(X_measured).all(axis=-1)[..., None, None], state.cov_m2[:, idx], np.nan)
    block = max(1, int(round(TROCAR_BLOCK_S * state.rate_hz)))
    model, empirical, weights = trocar_uncertainty(X_measured, raw, C, block_frames=block)
    model = model.covariance_m2
    if empirical is None:               # too short a trial for the blocks: the model alone
        warnings.warn(f"rcm: the trocar's covariance from the pixel noise only (the sandwich covariance needs at "
                      f"least 4 blocks of {TROCAR_BLOCK_S:g} s)", MocapWarning, stacklevel=2)
        return model, {"trocar_noise_cov_source": "pixel noise", "trocar_model_sd_m": np.sqrt(np.diag(model)),
                       "trocar_sandwich_sd_m": None}, weights
    use_empirical = np.trace(empirical) > np.trace(model)
    cov = empirical if use_empirical else model
    return cov, {"trocar_noise_cov_source": "block sandwich" if use_empirical else "pixel noise",
                 "trocar_model_sd_m": np.sqrt(np.diag(model)), "trocar_sandwich_sd_m": np.sqrt(np.diag(empirical))}, \
        weights


def _reconstructed_sensitivity(state, idx, n_par, key="calibration_sensitivity"):
    """(frames, positions in ``idx``, ∂X/∂ξ rows) of the reconstructed samples, or None."""
    rec = state.reconstruction
    got = None if rec is None else rec.get(key)
    if got is None or got[2].shape[-1] != n_par:
        return None
    t, marker, rows = got
    idx = np.asarray(idx, dtype=int)
    lut = np.full(max(int(idx.max()), int(marker.max(initial=0))) + 1, -1)
    lut[idx] = np.arange(len(idx))                         # marker index -> its column in idx
    kk = lut[marker]
    keep = kk >= 0
    return t[keep], kk[keep], rows[keep]


def _reconstructed_cross(state, idx, T):
    """Pixel-noise covariance between the markers of reconstructed frames, after the filter.

    A fitted pose moves its markers together, while the markers' own covariances
    (``kinematics_cov``) are per marker: the off-diagonal blocks ``Σ_kl`` (k ≠ l, from the
    pose fit) are carried through the same composite kernels, independent between frames,
    ``Σ_j h_j² Σ_kl(t - j)`` (interior kernels: no segment-end rows). Returns a dict per
    kernel of (T, K, K, 3, 3), or None.
    """
    from mocap.conditioning import composite_kernels

    rec = state.reconstruction
    got = None if rec is None else rec.get("pixel_cross_m2")
    if got is None or not len(got[0]):
        return None
    frames, ridx, blocks = got
    lut = np.full(max(int(np.max(idx)), int(np.max(ridx))) + 1, -1)
    lut[np.asarray(ridx, dtype=int)] = np.arange(len(ridx))
    pos = lut[np.asarray(idx, dtype=int)]                  # each rcm marker's place in the fit, -1: none
    K = len(idx)
    raw = np.zeros((len(frames), K, K, 3, 3))
    for a in range(K):
        for b in range(K):
            if a != b and pos[a] >= 0 and pos[b] >= 0:
                raw[:, a, b] = blocks[:, pos[a], pos[b]]
    kernels = composite_kernels(rate_hz=state.rate_hz, sos=state.position_sos)
    out = {}
    for key in ("position", "velocity", "acceleration"):
        out[key] = _convolve_sparse(frames, raw, np.asarray(kernels[key], dtype=float) ** 2, T)
    return out


def _convolve_sparse(frames, values, h2, T):
    """``y_t = Σ_j h2_j x_(t - j + half)`` for x non-zero at the distinct ``frames`` only."""
    half = len(h2) // 2
    if len(frames) * len(h2) > 4 * T:                      # many frames: one FFT over the trial
        from scipy.signal import fftconvolve

        dense = np.zeros((T,) + values.shape[1:])
        dense[frames] = values
        flat = dense.reshape(T, -1)
        return fftconvolve(flat, h2[:, None], mode="same", axes=0).reshape(dense.shape)
    acc = np.zeros((T,) + values.shape[1:])
    for tap, w in enumerate(h2):                           # few frames: one pass per kernel tap
        t = frames + (tap - half)
        ok = (t >= 0) & (t < T)
        acc[t[ok]] += w * values[ok]
    return acc


def _cross_term(jac, cross):
    """``Σ_(k≠l) J_k Σ_kl J_lᵀ`` for the cross-covariances (T, K, K, 3, 3): the frames where
    they are non-zero (n,) and the term there (n, 6, 6), zero elsewhere.

    Only the frames within a kernel's length of a reconstructed one carry a cross term
    (a few hundred of 60,000 on a long trial): the einsum over the whole trial cost the rcm
    stage about 1 s of CPU."""
    T, K = cross.shape[:2]
    rows = np.flatnonzero(cross.reshape(T, -1).any(axis=1))
    Jk = np.nan_to_num(jac[rows]).reshape(len(rows), 6, K, 3)
    return rows, np.einsum("tika,tklab,tjlb->tij", Jk, cross[rows], Jk)


def _reconstructed_trocar_variance(state, idx, jac):
    """(T, 6) variance of (q, tip) from the trocar prior of the reconstructed samples' poses.

    Like the calibration's, that error is common to neighbouring frames (equations.md §g.5),
    so it is added after the low-pass, with its correlation between the frame's markers:
    ``S_q = J ∂M/∂ε``.
    """
    T, K = jac.shape[0], jac.shape[2] // 3
    got = _reconstructed_sensitivity(state, idx, 2, key="trocar_sensitivity")
    var = np.zeros((T, 6))
    if got is None or not len(got[0]):
        return var
    t, kk, rows = got
    frames, inv = np.unique(t, return_inverse=True)
    S = np.zeros((len(frames), K, 3, 2))
    S[inv, kk] = rows
    Sq = jac[frames] @ S.reshape(len(frames), 3 * K, 2)             # (n, 6, 2)
    var[frames] = np.einsum("tie,tie->ti", Sq, Sq)
    return var


def _calibration_joint_covariance(state, idx, X, jac, u, trocar_weights):
    """The calibration's variance of (q, tip) per frame (T, 6) and covariance of the trocar (3, 3).

    The markers' sensitivities ``∂M/∂ξ`` are exact on every 10th frame (and where the
    cameras change) and interpolated between (:func:`~mocap.camera.uncertainty.decimated_field`);
    ``S_q = J ∂M/∂ξ`` at every frame, with ``-uᵀ ∂c/∂ξ`` on s3 for an estimated trocar.
    """
    from mocap.camera.uncertainty import calibration_sensitivity, decimated_field, expand_field

    m = state.markers3d
    T, K = X.shape[:2]
    if m.calibration_model is None or m.cameras_used is None:
        var = m.calibration_var_m2
        cal = np.zeros((T, 6))
        cal[:, 3:] = var                                  # tip: absolute position
        return cal, var * np.eye(3)
    model = m.calibration_model
    used = np.moveaxis(m.cameras_used[:, idx], -1, 0)      # (C, T, K)
    # Filled samples were seen by no camera: give them every camera (the error field is smooth);
    # reconstructed ones then take the sensitivity their pose fit gave (equations.md §g.5).
    used = used | ~used.any(axis=0, keepdims=True)
    values, i0, i1, w1 = decimated_field(
        lambda P, U: calibration_sensitivity(model["dlt"], model["parameter_covariances"], P, U), X, used)
    field = (np.nan_to_num(values).astype(np.float32), i0, i1, w1.astype(np.float32))   # half the memory traffic
    n_par = values.shape[-1]
    placed = _reconstructed_sensitivity(state, idx, n_par)
    a, BB, Finv = (None, None, None) if trocar_weights is None else trocar_weights
    var, s3_row, dC = np.empty((T, 6)), np.empty((T, n_par)), np.zeros((3, n_par))
    tip = np.empty((T, 3, n_par), dtype=np.float32)        # ∂tip/∂ξ, for the metrics' SDs
    jac32 = jac.astype(np.float32)
    for s in range(0, T, _SENSITIVITY_BLOCK):              # blocks bound the (n, 3K, P) sensitivities
        blk = slice(s, min(s + _SENSITIVITY_BLOCK, T))
        n = blk.stop - blk.start
        S = expand_field(*field, rows=slice(blk.start * K, blk.stop * K)).reshape(n, K, 3, n_par)
        if placed is not None:                             # reconstructed samples: the pose fit's own
            sel = (placed[0] >= blk.start) & (placed[0] < blk.stop)
            S[placed[0][sel] - blk.start, placed[1][sel]] = placed[2][sel]
        # in float32, as the field is stored: a relative error ~1e-7 against its 1 % interpolation
        # bound, and 3 x faster than casting S to float64 for the product
        Sq = jac32[blk] @ S.reshape(n, 3 * K, n_par)       # (n, 6, P)
        var[blk] = np.einsum("tip,tip->ti", Sq, Sq, dtype=float)
        s3_row[blk] = Sq[:, 2]
        tip[blk] = Sq[:, 3:]
        if a is not None:                                  # ∂c/∂ξ = F⁻¹ Σ_t B_tB_tᵀ Σ_k a_tk ∂M_tk/∂ξ
            aBB = a[blk][:, :, None, None] * BB[blk][:, None]    # a_tk B_tB_tᵀ, (n, K, 3, 3)
            dC += _frame_sum_product(aBB.reshape(-1, 3, 3), S.reshape(-1, 3, n_par))
    state.joints["tip_calibration_sensitivity"] = tip
    if a is None:
        return var, np.zeros((3, 3))
    dC = Finv @ dC
    u0 = np.nan_to_num(u)
    s3 = s3_row.copy()                                     # s3 = (tip - C)·u: minus u ∂C/∂ξ, in row blocks
    for s in range(0, T, _FRAME_SUM_BLOCK):                # below the BLAS threading threshold
        s3[s:s + _FRAME_SUM_BLOCK] -= u0[s:s + _FRAME_SUM_BLOCK] @ dC
    var[:, 2] = np.where(np.isfinite(var[:, 2]), np.einsum("tp,tp->t", s3, s3), np.nan)
    return var, dC @ dC.T


#: Frames per BLAS call of :func:`_frame_sum_product`: (3 x 3·512) times (3·512 x P) for
#: P <= 55 parameters stays below OpenBLAS's threading threshold (m·n·k < 65,536 x 4), so
#: no call wakes the BLAS threads (which spin on a busy machine).
_FRAME_SUM_BLOCK = 512


def _frame_sum_product(A, B) -> np.ndarray:
    """``Σ_t A_t B_t`` for A (n, 3, 3) and B (n, 3, P): (3, P), as single-threaded BLAS products
    of (3, 3m) by (3m, P) over blocks of m frames (an einsum over these small axes is 8 x slower)."""
    out = np.zeros((A.shape[1], B.shape[-1]))
    for s in range(0, len(A), _FRAME_SUM_BLOCK):
        a, b = A[s:s + _FRAME_SUM_BLOCK], B[s:s + _FRAME_SUM_BLOCK]
        out += np.swapaxes(a, 0, 1).reshape(a.shape[1], -1) @ b.reshape(-1, b.shape[-1])
    return out


def calibration_errors(calibration_path, camera_names, dlt, tri, pixel_sd_px) -> dict:
    """The calibration's contribution: per-sample covariance from the DLT parameter
    covariances when they can be had, else an isotropic variance (reconstruction RMS)."""
    pcov = calibration_parameter_covariances(calibration_path, camera_names, dlt)
    if pcov is None:
        return {"variance_m2": calibration_variance(calibration_path), "covariance_m2": None, "model": None,
                "source": "isotropic, reconstruction_rms_m² / 3"}
    cov = calibration_covariance_samples(dlt, pcov, tri.points_m, tri.used)
    model = {"dlt": np.asarray(dlt, dtype=float), "parameter_covariances": pcov,
             "pixel_sd_px": np.asarray(pixel_sd_px, dtype=float)}
    return {"variance_m2": 0.0, "covariance_m2": cov, "model": model,
            "source": "DLT parameter covariance from the control points"}


def metric_sds(state: TrialState, tip_status, metrics) -> dict:
    """SDs, noise biases and bias-corrected values of the tip's path length and mean speed
    (metrics.json; ``metrics`` holds the raw ``path_length_m`` and ``mean_speed_m_s``), or {}
    without uncertainty.

    First order through the metrics' gradients w.r.t. the tip positions
    (:func:`mocap.conditioning.metrics.metric_standard_deviations`): the tip's noise,
    correlated in time as the low-pass correlates it, and the calibration's error, one
    draw for the whole trial, through the tip's sensitivities. The corrected values subtract
    the noise's expected excess (:func:`mocap.conditioning.metrics.corrected_metrics`).
    """
    from mocap.conditioning.metrics import corrected_metrics, metric_standard_deviations

    j = state.joints or {}
    if "tip_noise_cov_m2" not in j or state.position_kernel is None:
        return {}
    from mocap.conditioning.metrics import metric_noise_bias

    out = metric_standard_deviations(j["tip_m"], rate_hz=state.rate_hz, noise_cov_m2=j["tip_noise_cov_m2"],
                                     noise_kernel=state.position_kernel, status=tip_status,
                                     calibration_sensitivity=j.get("tip_calibration_sensitivity"))
    out.update(metric_noise_bias(j["tip_m"], rate_hz=state.rate_hz, noise_cov_m2=j["tip_noise_cov_m2"],
                                 velocity_noise_cov_m2_s2=j["tip_velocity_noise_cov_m2_s2"],
                                 noise_kernel=state.position_kernel, status=tip_status, sos=state.position_sos,
                                 exact_edges=True))
    out.update(corrected_metrics({**out, **metrics}))
    return out


def line_offset_variance(X, cov_m2, point_m) -> np.ndarray:
    """Expected squared distance that the markers' noise alone puts between a fixed point
    and the shaft line fitted to them, per frame (the verdict's "predicted miss").

    The line through K markers (centroid and total-least-squares direction) moves at the
    point's place along it by ``Π⊥ Σ_k w_k δX_k`` with ``w_k = 1/K + s s_k / Σ s_j²``
    (``s``, ``s_k``: positions of the point and of the markers along the line from the
    centroid, ``Π⊥ = I - u uᵀ``); the markers' errors are independent, so the expected
    squared distance is ``Σ_k w_k² tr(Π⊥ Σ_k Π⊥)``. For K = 2 and a point beyond the
    distal marker by the marker spacing this is ``tr(Π⊥ Σ_1 Π⊥) + 4 tr(Π⊥ Σ_2 Π⊥)``.

    Parameters
    ----------
    X : ndarray, shape (T, K, 3)
        Marker positions, m (NaN = missing).
    cov_m2 : ndarray, shape (T, K, 3, 3)
        Their noise covariances, m².
    point_m : array_like, shape (3,)
        The fixed point (the trocar), m.

    Returns
    -------
    ndarray, shape (T,)
        m²; NaN where a marker is missing.
    """
    X = np.asarray(X, dtype=float)
    c = X.mean(axis=1)                                           # (T, 3)
    d = X - c[:, None]
    if X.shape[1] == 2:
        u = X[:, 1] - X[:, 0]
    else:
        u = np.array([np.linalg.svd(np.nan_to_num(di), full_matrices=False)[2][0] for di in d])
    with np.errstate(invalid="ignore", divide="ignore"):
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
        s_k = np.einsum("tkj,tj->tk", d, u)                     # (T, K)
        s = np.einsum("tj,tj->t", np.asarray(point_m, float) - c, u)
        w = 1.0 / X.shape[1] + s[:, None] * s_k / np.sum(s_k**2, axis=1, keepdims=True)
    P = np.eye(3) - u[:, :, None] * u[:, None, :]                # (T, 3, 3)
    tr = np.einsum("tij,tkjl,tli->tk", P, np.asarray(cov_m2, float), P)   # tr(Π⊥ Σ_k Π⊥)
    return np.sum(w**2 * tr, axis=1)


def length_variance(Xa, Xb, cov_a, cov_b) -> np.ndarray:
    """Variance of the distance between two markers that their noise alone gives, per frame:
    ``uᵀ (Σ_a + Σ_b) u`` with ``u`` the unit vector between them (m², shape (T,))."""
    u = np.asarray(Xb, float) - np.asarray(Xa, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return np.einsum("ti,tij,tj->t", u, np.asarray(cov_a, float) + np.asarray(cov_b, float), u)
