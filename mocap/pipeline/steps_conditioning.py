"""Conditioning steps: gap filling, low-pass, derivatives, kinematics.csv and the rigid-shaft check."""

from __future__ import annotations

import warnings

import numpy as np

from mocap.core.errors import MocapValueError, MocapWarning

from .state import TrialState
from .steps_camera import load_markers3d_input


def step_fill(state: TrialState, *, max_gap_s=0.2, order=None, neighbours=None, uncertainty=True):
    """Lagrange / least-squares polynomial gap filling (mocap.conditioning).

    With ``uncertainty`` (and markers that carry a covariance) filled samples get the
    polynomial's prediction covariance; ``false`` drops the uncertainty from here on.

    Samples of the reconstruct stage enter as valid ones with their own covariance (gaps
    are what is left around them) and keep the status ``reconstructed``.
    """
    from mocap.conditioning import FILLED, MEASURED, MISSING, RECONSTRUCTED, fill_gaps_lagrange, find_segments

    if state.markers3d is None:
        load_markers3d_input(state)
    m = state.markers3d
    if not np.isfinite(m.points_m).any():  # refused before any per-marker warning
        source = state.quality.get("input", {}).get("source")
        if source:
            from mocap.core.errors import InputFileError

            raise InputFileError(source, f"no marker has a single valid 3D sample in the file's {len(m.frames)} "
                                         f"frames ({len(m.markers)} markers): nothing to process")
        raise MocapValueError("no marker has a single 3D sample: nothing to process (fewer than two cameras saw "
                              "every marker, or the 3D file holds no coordinates)")
    kw = dict(rate_hz=state.rate_hz, max_gap_s=max_gap_s, order=order, neighbours=neighbours)
    rec = state.reconstruction
    triangulated = m
    if rec is not None:                  # the fill sees the reconstructed samples as valid ones
        from dataclasses import replace

        m = state.markers3d = replace(m, points_m=rec["points_m"], covariance_m2=rec["covariance_m2"])
    try:
        if uncertainty and m.covariance_m2 is not None:
            from .steps_uncertainty import fill_with_covariance

            filled, status = fill_with_covariance(state, kw)
        else:
            state.cov_m2 = None
            filled, status = fill_gaps_lagrange(m.points_m, **kw)
    finally:
        state.markers3d = triangulated
    if rec is not None:
        status = np.where(rec["placed"] & (status == MEASURED), RECONSTRUCTED, status).astype(status.dtype)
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
        if rec is not None:
            per_marker[name]["reconstructed_share"] = float(np.mean(status[:, j] == RECONSTRUCTED))
        if not np.isfinite(m.points_m[:, j]).any():
            warnings.warn(f"marker {name!r} is never seen: all its samples are missing", MocapWarning, stacklevel=2)
    state.quality["gaps"] = {"markers": per_marker}


def step_lowpass(state: TrialState, *, cutoff_hz=5.0, order=4, dual_pass_correction=False,
                 short_segments="drop"):
    """Zero-phase Butterworth low-pass, segment by segment; ``cutoff_hz = "auto"`` runs
    Winter's residual analysis first."""
    from mocap.conditioning import MISSING, lowpass_butterworth, winter_residual_cutoff

    filled = state.require("filled_m", "lowpass")
    auto = None
    if isinstance(cutoff_hz, str):
        if cutoff_hz != "auto":
            raise MocapValueError(f"lowpass: cutoff_hz must be a number in Hz or \"auto\", got {cutoff_hz!r}")
        finite = np.isfinite(filled).all(axis=-1).all(axis=-1)
        if finite.sum() < 50:
            raise MocapValueError("lowpass: automatic cut-off needs at least 50 frames where every marker is present")
        from mocap.conditioning import find_segments

        starts, stops = find_segments(finite)
        k = int(np.argmax(stops - starts))
        res = winter_residual_cutoff(filled[starts[k]:stops[k]], rate_hz=state.rate_hz, order=order)
        cutoff_hz = float(res.cutoff_hz)
        auto = {"method": "Winter residual analysis", "cutoff_hz": cutoff_hz, "noise_rms_m": float(res.noise_rms)}
    y = lowpass_butterworth(filled, rate_hz=state.rate_hz, cutoff_hz=cutoff_hz, order=order,
                            dual_pass_correction=dual_pass_correction, short_segments=short_segments)
    if np.isfinite(filled).any() and not np.isfinite(y).any():
        _too_short(state, filled, cutoff_hz=cutoff_hz, order=order, dual_pass_correction=dual_pass_correction)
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


def _too_short(state: TrialState, filled, *, cutoff_hz, order, dual_pass_correction):
    """Raise the error for data with no stretch long enough to filter, naming the 3D file
    read and how many frames it holds (an InputFileError when the data came from a file)."""
    from mocap.conditioning import butterworth_sos, filtfilt_padlen, find_segments
    from mocap.core.errors import InputFileError

    sos = butterworth_sos(rate_hz=state.rate_hz, cutoff_hz=cutoff_hz, order=order,
                          dual_pass_correction=dual_pass_correction)
    need = filtfilt_padlen(sos) + 1
    T = len(filled)
    starts, stops = find_segments(np.isfinite(filled).all(axis=-1).any(axis=-1))
    longest = int((stops - starts).max()) if len(starts) else 0
    what = (f"{T} frame{'s' if T != 1 else ''} ({T / state.rate_hz:.3g} s at {state.rate_hz:g} Hz)"
            + (f", the longest stretch without a gap {longest}" if longest < T else ""))
    msg = (f"{what}: the order-{order} low-pass filter needs at least {need} consecutive frames; "
           "nothing is left to differentiate")
    source = state.quality.get("input", {}).get("source")
    if source:
        raise InputFileError(source, f"the file holds {msg}", field="frame")
    raise MocapValueError(f"every stretch of data is shorter than the filter needs: the trial has {msg}")


def step_derivatives(state: TrialState):
    """Central-difference velocity, acceleration and jerk, with status propagated."""
    from mocap.conditioning import central_differences, derivative_status
    from mocap.io.kinematics import Kinematics

    y = state.filtered_m
    if y is None:
        y = state.require("filled_m", "derivatives")
    from .steps_uncertainty import kinematics_covariances, kinematics_sd

    v, a, j = central_differences(y, rate_hz=state.rate_hz)
    m = state.markers3d
    statuses = dict(v_status=derivative_status(state.status, half_width=1),
                    a_status=derivative_status(state.status, half_width=1),
                    j_status=derivative_status(state.status, half_width=2))
    covs = kinematics_covariances(state, **statuses)
    state.kinematics = Kinematics(
        frames=m.frames, time_s=m.time_s, markers=m.markers, filled_m=state.filled_m, position_m=y,
        velocity_m_s=v, acceleration_m_s2=a, jerk_m_s3=j, status=state.status, **statuses,
        **kinematics_sd(state, covs),
    )
    state.quality["derivatives"] = {"method": "central differences (docs/equations.md §i)",
                                    "edges": "v and a lose 1 sample, jerk 2 samples, at each segment edge"}


def step_write_kinematics(state: TrialState):
    from mocap.io.kinematics import write_kinematics

    k = state.require("kinematics", "write_kinematics")
    path = state.cfg.out / "kinematics.csv"
    write_kinematics(path, k)
    state.outputs.append(path)


def step_shaft_check(state: TrialState, *, markers=None):
    """Rigid-shaft check: distance between the two shaft markers (the papers' ±2 mm figure).

    Skips, with the reason in quality.json ``skipped``, when the trial has no tool markers."""
    from mocap.conditioning import MEASURED, rigid_distance

    m = state.require("markers3d", "shaft_check")
    names = state.tool_markers_for("shaft_check", markers)
    if names is None:
        state.quality["shaft"] = {"skipped": state.skipped["shaft_check"]}
        return
    names = names[:2]
    ia, ib = m.markers.index(names[0]), m.markers.index(names[1])
    raw = rigid_distance(m.points_m[:, ia], m.points_m[:, ib])
    out = {"markers": list(names), "raw": _rigid_dict(raw)}
    if state.kinematics is not None:
        k = state.kinematics
        both = (k.status[:, ia] == MEASURED) & (k.status[:, ib] == MEASURED)
        xa = np.where(both[:, None], k.position_m[:, ia], np.nan)
        xb = np.where(both[:, None], k.position_m[:, ib], np.nan)
        out["filtered"] = _rigid_dict(rigid_distance(xa, xb))
        if state.kinematics_cov is not None and both.any():
            from .steps_uncertainty import length_variance

            cov = state.kinematics_cov["position"]
            var = length_variance(xa[both], xb[both], cov[both, ia], cov[both, ib])
            var = var[np.isfinite(var)]
            # the SD that the markers' noise alone gives the filtered length (verdict: shaft rigidity)
            out["filtered"]["sd_predicted_m"] = float(np.sqrt(np.mean(var))) if var.size else None
        out["filtered_incl_filled"] = _rigid_dict(rigid_distance(k.position_m[:, ia], k.position_m[:, ib]))
    state.quality["shaft"] = out


def _rigid_dict(r):
    return {"mean_m": r.mean_m, "sd_m": r.sd_m, "max_abs_dev_m": r.max_abs_dev_m, "n_frames": r.n_frames}


