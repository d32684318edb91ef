"""Robot steps: trocar and RCM inverse kinematics, joint exports, the SAR models and the dynamics."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning

from .state import TrialState

JOINT_COLUMNS = ("phi1_rad", "phi2_rad", "s3_m")


def _tool_indices(state, step):
    """Indices of the tool markers in the kinematics, or None when the step skips (no tool)."""
    k = state.require("kinematics", step)
    names = state.tool_markers_for(step)
    return None if names is None else [k.markers.index(n) for n in names]


def _rotation_param(value, where):
    from mocap.robot import validate_rotation

    try:
        return validate_rotation(np.asarray(value, dtype=float))
    except (MocapValueError, ValueError) as exc:
        raise MocapValueError(f"{where}: {exc}") from None


def step_rcm(state: TrialState, *, trocar="trial", frame="auto", up=(0.0, 0.0, 1.0), max_phi2_deg=70.0,
             min_s3_m=0.005, min_excursion_deg=10.0, drift_window_s=0.0, limits=None, robot="rcm",
             max_trocar_miss_m=0.02):
    """Trocar point, RCM frame and inverse kinematics of the tool (docs/equations.md §f-§g).

    Parameters (pipeline file)
    --------------------------
    trocar : "trial" | "estimate" | [x, y, z]
        "trial" takes ``[rcm] trocar_m`` of trial.toml ("estimate" by default).
    frame : "auto" | "data" | 3 x 3 list
        RCM axes (columns) in the calibration frame. "auto": ``[rcm] frame_rotation`` of
        trial.toml, else of session.toml, else the default frame (z_C down, x_C
        horizontal; :func:`mocap.robot.default_rcm_frame`), the same for every trial of a
        session. "data": fitted to this trial's shaft directions (z along the mean shaft
        direction, x where the shaft moves least), with a warning when poorly
        determined (:func:`trial_rcm_frame`).
    drift_window_s : float
        > 0: also estimate the trocar over sliding windows of this length and report the drift.
    max_trocar_miss_m : float
        A given trocar farther than this (median) from the shaft lines is refused.
    limits : table, optional
        ``{phi1_rad = [lo, hi], phi2_rad = [...], s3_m = [...]}`` to check the workspace against.
    robot : str
        When ``limits`` is not given, the joint limits of this robot configuration ("rcm":
        the shipped one, or a robot TOML relative to the trial folder; "" for none).

    With marker covariances from the earlier stages the joints, their rates, the tip and
    the trocar get their uncertainty too (docs/uncertainty.md).
    """
    from mocap import robot as rcm
    from mocap.conditioning import MEASURED

    k = state.require("kinematics", "rcm")
    idx = _tool_indices(state, "rcm")
    if idx is None:
        return
    X = k.position_m[:, idx]                                   # (T, K, 3) filtered
    measured = (k.status[:, idx] == MEASURED).all(axis=1)
    X_measured = np.where(measured[:, None, None], X, np.nan)
    C, estimate = _rcm_trocar(state, trocar, X_measured, min_excursion_deg)
    R, frame_source, spread = trial_rcm_frame(state.cfg, frame=frame, up=up,
                                              directions=rcm.shaft_axis(X_measured)[1] if frame == "data" else None)
    ik = rcm.inverse_kinematics(X, trocar_m=C, R_lab_rcm=R, tip_offset_m=state.cfg.tip_offset_m,
                                max_phi2_rad=np.radians(max_phi2_deg), min_s3_m=min_s3_m)
    if estimate is None:
        _check_given_trocar(state, C, ik.miss_m[np.isfinite(ik.miss_m) & measured], max_trocar_miss_m)
    quality = _rcm_joints(state, idx, ik, C, R)
    quality["miss_predicted_rms_m"] = _predicted_miss(state, idx, X, C, ik.miss_m)
    quality.update({"trocar_source": "estimate" if estimate is not None else "given",
                    "frame_source": frame_source})
    if estimate is None:
        quality["trocar_given_in"] = _trocar_given_in(state.cfg, trocar)
    if spread is not None:
        quality["frame_data"] = spread
    if estimate is not None:
        quality["trocar_estimate"] = _trocar_estimate_quality(estimate)
    from .steps_uncertainty import joint_uncertainty

    quality.update(joint_uncertainty(state, idx, X_measured, estimate))
    if drift_window_s and drift_window_s > 0:
        quality["trocar_drift"] = _trocar_drift(state, X_measured, drift_window_s, min_excursion_deg)
    quality["workspace"] = _workspace_quality(state.joints["q"], limits, robot, state.cfg.folder)
    state.quality["rcm"] = quality


def _predicted_miss(state, idx, X, C, miss_m):
    """RMS distance from the trocar to the shaft lines that the markers' noise alone predicts,
    over the frames of ``miss_rms_m`` (None without the markers' covariances): the verdict
    compares the two (mocap.pipeline.verdict)."""
    from mocap.conditioning import MISSING

    from .steps_uncertainty import line_offset_variance

    covs = state.kinematics_cov
    if covs is None:
        return None
    ok = np.isfinite(miss_m) & ~(state.kinematics.status[:, idx] == MISSING).any(axis=1)
    if not ok.any():
        return None
    var = line_offset_variance(X[ok], covs["position"][ok][:, idx], C)
    var = var[np.isfinite(var)]
    return float(np.sqrt(np.mean(var))) if var.size else None


def _rcm_trocar(state, trocar, X_measured, min_excursion_deg):
    """The trocar point (3,) and the TrocarEstimate (None when given)."""
    from mocap import robot as rcm

    if isinstance(trocar, str) and trocar == "trial":
        trocar = state.cfg.trocar
    if isinstance(trocar, str):
        if trocar != "estimate":
            raise MocapValueError(f"rcm: trocar must be \"trial\", \"estimate\" or [x, y, z], got {trocar!r}")
        estimate = rcm.estimate_trocar(X_measured, min_excursion_deg=min_excursion_deg)
        return estimate.point_m, estimate
    C = np.asarray(trocar, dtype=float)
    if C.shape != (3,) or not np.isfinite(C).all():
        raise MocapValueError(f"rcm: trocar must be [x, y, z] in metres, got {trocar!r}")
    return C, None


#: ``rcm.frame_source`` of quality.json: where the RCM axes came from.
FRAME_SOURCES = ("pipeline", "trial", "session", "default", "data")


def trial_rcm_frame(cfg, *, frame="auto", up=(0.0, 0.0, 1.0), directions=None):
    """The RCM axes a trial uses, and where they come from: the rule of the rcm stage.

    ``frame = "auto"`` (the stage's default) takes ``[rcm] frame_rotation`` of the
    trial's trial.toml, else of the session's session.toml, else
    :func:`mocap.robot.default_rcm_frame` (z_C down, x_C horizontal along the lab axis
    most perpendicular to ``up``): never the motion, so every trial of a session gets the
    same axes. ``frame = "data"`` fits them to this trial's shaft ``directions``
    (:func:`mocap.robot.rcm_frame_from_data`) and says how well they are determined
    (:func:`mocap.robot.rcm_frame_spread`), warning when poorly. A 3 x 3 list is taken as
    given (columns = axes in the calibration frame).

    Parameters
    ----------
    cfg : mocap.io.trial.TrialConfig
        From :func:`mocap.io.trial.read_trial`.
    frame : "auto" | "data" | array_like, shape (3, 3)
    up : array_like, shape (3,)
        Lab vertical.
    directions : array_like, shape (T, 3), optional
        Shaft directions (lab frame, NaN = missing); needed for ``frame = "data"``.

    Returns
    -------
    R_lab_rcm : ndarray, shape (3, 3)
        Columns x_C, y_C, z_C in the calibration frame.
    source : str
        One of :data:`FRAME_SOURCES`.
    spread : dict or None
        For "data": :func:`mocap.robot.rcm_frame_spread` (``sd_deg``, ``tilt_deg`` ...).

    Warns
    -----
    MocapWarning
        "data" axes whose standard error exceeds ``FRAME_SPREAD_MAX_DEG``.
    """
    from mocap import robot as rcm

    if not isinstance(frame, str):
        return _rotation_param(frame, "rcm: frame"), "pipeline", None
    if frame == "data":
        if directions is None:
            raise MocapValueError("rcm: frame = \"data\" needs the shaft directions")
        R = rcm.rcm_frame_from_data(directions, up=up)
        spread = rcm.rcm_frame_spread(directions, up=up)
        sd = spread["sd_deg"]
        if sd is not None and sd > spread["threshold_deg"]:
            warnings.warn(
                f"rcm: the axes fitted to this trial's shaft directions are poorly determined: their standard "
                f"error over {spread['n_blocks']} blocks of the trial is {sd:.1f} deg (> "
                f"{spread['threshold_deg']:g} deg; mean shaft {spread['tilt_deg']:.1f} deg from vertical), so "
                "another trial would get other axes; state the robot's frame in session.toml "
                "[rcm] frame_rotation, or use frame = \"auto\"", MocapWarning, stacklevel=3)
        return R, "data", {**spread, "block_angles_deg": spread["block_angles_deg"].tolist()}
    if frame != "auto":
        raise MocapValueError(f"rcm: frame must be \"auto\", \"data\" or a 3 x 3 rotation, got {frame!r}")
    if cfg.frame_rotation is not None:
        where = f"{cfg.setting_path(cfg.frame_from)}: field 'rcm.frame_rotation'"
        return _rotation_param(cfg.frame_rotation, where), cfg.frame_from, None
    return rcm.default_rcm_frame(up), "default", None


def _trocar_given_in(cfg, trocar) -> str:
    """Where a given trocar was stated: "pipeline", "trial" or "session"."""
    return (cfg.trocar_from or "trial") if isinstance(trocar, str) and trocar == "trial" else "pipeline"


def _check_given_trocar(state, C, miss, max_trocar_miss_m):
    """A given trocar must lie on the shaft lines: far from them the joints are garbage."""
    if miss.size and np.median(miss) > max_trocar_miss_m:
        raise InputFileError(state.cfg.setting_path(state.cfg.trocar_from),
                             f"the trocar {np.round(C, 4).tolist()} m is {np.median(miss) * 1e3:.0f} mm (median) "
                             f"from the tool's shaft lines, more than {max_trocar_miss_m * 1e3:.0f} mm: it is not "
                             "the point the tool pivots about (wrong units or frame?); give it in metres in the "
                             "calibration frame, or use \"estimate\"", field="rcm.trocar_m")


def _rcm_joints(state, idx, ik, C, R) -> dict:
    """Joints, their rates and the tool velocities into state.joints; the IK quality figures."""
    from mocap import robot as rcm
    from mocap.conditioning import MISSING, central_differences, derivative_status, worst_status

    k = state.kinematics
    st = worst_status(k.status[:, idx], axis=1)                # worst status of the tool markers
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
    return {
        "trocar_m": C,
        "frame_rotation": R,
        "tip_offset_m": state.cfg.tip_offset_m,
        "miss_rms_m": float(np.sqrt(np.mean(ik.miss_m[ok] ** 2))) if ok.any() else None,
        "miss_max_m": float(np.max(ik.miss_m[ok])) if ok.any() else None,
        "n_near_singular": int(ik.near_singular.sum()),
        "tip_velocity_eq6_vs_fd_rms_m_s": float(np.sqrt(np.nanmean(dv**2))) if np.isfinite(dv).any() else None,
    }


def _trocar_estimate_quality(estimate) -> dict:
    return {
        "closest_point_m": estimate.closest_point_m, "lambda_min": estimate.lambda_min,
        "condition_number": estimate.condition_number, "along_axis_sd_factor": estimate.along_axis_sd_factor,
        "excursion_deg": estimate.excursion_deg, "n_frames": estimate.n_frames, "n_iter": estimate.n_iter,
        "converged": estimate.converged, "rms_miss_m": estimate.rms_miss_m,
    }


#: Convergence tolerance of the drift windows' trocar fits (m).
DRIFT_TOL_M = 1e-6


def _trocar_drift(state, X_measured, drift_window_s, min_excursion_deg) -> dict:
    from mocap import robot as rcm

    if len(X_measured) < 2 * drift_window_s * state.rate_hz:
        return {"skipped": f"the trial is shorter than two {drift_window_s:g} s windows"}
    # 1 um: a thousandth of the window estimates' own scatter, and half the iterations of 1 nm
    _, _, drift = rcm.estimate_trocar_windows(X_measured, rate_hz=state.rate_hz, window_s=drift_window_s,
                                              step_s=drift_window_s / 2, min_excursion_deg=min_excursion_deg,
                                              tol_m=DRIFT_TOL_M)
    return {"window_s": drift_window_s, "reference_m": drift.reference_m, "max_deviation_m": drift.max_deviation_m,
            "rms_deviation_m": drift.rms_deviation_m, "drift_rate_m_s": drift.drift_rate_m_s,
            "n_windows": drift.n_windows, "n_failed": drift.n_failed}


def _workspace_quality(q, limits, robot, folder) -> dict:
    """Joint ranges, workspace volume and the check against the robot's joint limits."""
    from mocap import robot as rcm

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
        from mocap.io.robot import load_robot_config

        rc = load_robot_config(_resolve_robot(robot, folder))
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
                          f"{sum(rep[b].n_outside for b in bad)} samples", MocapWarning, stacklevel=3)
    return ws


def joints_table(state: TrialState):
    """The joints.csv table (docs/formats.md) as a pandas DataFrame."""
    import pandas as pd

    from mocap.conditioning import STATUS_NAMES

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
    if "sd" in j:              # docs/uncertainty.md: _sd before the unit
        from mocap.core.vocabulary import sd_column

        for name, values in j["sd"].items():
            cols[sd_column(name)] = values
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


def step_export(state: TrialState, *, formats=("csv", "mat"), nan_policy="drop", mat_compression=False):
    """Write the joint inputs: ``out/joints.csv`` and ``out/joints.mat`` (Simulink From
    Workspace; see :func:`mocap.io.matlab.write_simulink_mat`). Simulink refuses NaN, so
    ``nan_policy="drop"`` leaves missing frames out of the .mat (the block interpolates
    across them); ``"error"`` refuses a trial with missing frames. ``out/joints.mot``
    (OpenSim) follows the same policy for rows with any missing value, joint or derivative:
    OpenSim's Storage stops reading at the first NaN (docs/interoperability.md).
    ``mat_compression`` zlib-compresses the .mat (a third smaller, a second more on a
    10-minute trial)."""
    from mocap.io.tables import write_table

    if state.joints is None and state.skip_after("export", "rcm"):
        return
    df = joints_table(state)
    out = state.cfg.out
    unknown = [f for f in formats if f not in ("csv", "mat", "mot")]
    if unknown:
        raise MocapValueError(f"export: unknown format {unknown[0]!r}; expected 'csv', 'mat' or 'mot'")
    if "csv" in formats:
        write_table(out / "joints.csv", df)
        state.outputs.append(out / "joints.csv")
        state.tables["joints.csv"] = df
    if "mat" in formats:
        from mocap.io.matlab import write_simulink_mat

        write_simulink_mat(out / "joints.mat", df, columns=JOINT_COLUMNS, nan_policy=nan_policy,
                           extra_columns=[c + sfx for sfx in ("_s", "_s2") for c in JOINT_COLUMNS],
                           extra_arrays={"trocar_m": state.joints["trocar_m"],
                                         "frame_rotation": state.joints["R_lab_rcm"]},
                           compress=bool(mat_compression))
        state.outputs.append(out / "joints.mat")
    if "mot" in formats:
        from mocap.io.opensim import write_mot

        cols = ["time_s", *JOINT_COLUMNS, *[c + sfx for sfx in ("_s", "_s2") for c in JOINT_COLUMNS]]
        write_mot(out / "joints.mot", df[cols], in_degrees=True, name="joints", nan_policy=nan_policy)
        state.outputs.append(out / "joints.mot")


def step_sar(state: TrialState, *, length_m=None, mass_kg=None, com_m=None, tip_force_n=(0.0, 0.0, 0.0),
             quasi_static_ratio=0.1, rotation_sar_lab=None, p_home_m="mean"):
    """Drive the SAR from the trial: joints q1..q5 with the support at the trocar, and the
    sensor force and support reaction of the static model (``out/sar_joints.csv``,
    ``out/sar_forces.csv``). Parameters may also come from trial.toml ``[sar]``.

    Frame 0 is Y-up (docs/equations.md §0); ``rotation_sar_lab`` maps calibration-frame vectors
    into it (default: lab X -> Z0, lab Y -> X0, lab Z (up) -> Y0). ``p_home_m`` is the
    robot's zero in frame 0; "mean" puts it at the mean U-joint position of the trial, so
    q1..q3 are the carriages' excursions about it.
    """
    import pandas as pd

    from mocap.conditioning import MISSING, central_differences, derivative_status
    from mocap.io.sar import vector_columns
    from mocap.io.tables import write_table
    from mocap.robot.sar import sar_joints_from_tool, static_forces

    if state.joints is None and state.skip_after("sar", "rcm"):
        return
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
    known = np.isfinite(ratio)             # no pose, or no acceleration (ends, around gaps): not judged
    quasi = np.where(known, ratio <= quasi_static_ratio, True)
    n_dyn = int((~quasi).sum())
    if n_dyn:
        warnings.warn(f"sar: {n_dyn} frames ({100 * n_dyn / T:.1f} %) exceed the quasi-static limit "
                      f"(inertial force > {quasi_static_ratio:g} x weight); the static forces are flagged there",
                      MocapWarning, stacklevel=2)
    for w in caught:
        if "quasi-static" not in str(w.message):
            warnings.warn(str(w.message), MocapWarning, stacklevel=2)
    from mocap.conditioning import STATUS_NAMES
    from mocap.core.vocabulary import combine_status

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
                           "inertial_ratio": ratio, "quasi_static": np.where(known, quasi, np.nan),
                           "status": names[combine_status(st, acc_status)]})
    out = state.cfg.out
    write_table(out / "sar_joints.csv", joints)
    write_table(out / "sar_forces.csv", forces)
    state.outputs += [out / "sar_joints.csv", out / "sar_forces.csv"]
    state.tables["sar_forces.csv"] = forces
    fa = np.linalg.norm(f.sensor_force_n, axis=1)
    state.quality["sar"] = {
        "frame": "SAR frame 0 (Y up), docs/equations.md §0",
        "length_m": float(length_m), "mass_kg": float(mass_kg), "com_m": float(com_m), "p_home_m": home,
        "support_m": sj.support_m, "ab_range_m": [float(sj.ab_m.min()), float(sj.ab_m.max())],
        "joint_ranges": {n: [float(np.nanmin(q[:, i])), float(np.nanmax(q[:, i]))]
                         for i, n in enumerate(("q1_m", "q2_m", "q3_m", "q4_rad", "q5_rad"))},
        "sensor_force_n": {"median": float(np.median(fa)), "max": float(fa.max())},
        "frames_not_quasi_static": n_dyn,
        "frames_quasi_static_unknown": int((~known).sum()),
        "max_inertial_ratio": float(np.nanmax(ratio)) if np.isfinite(ratio).any() else None,
    }


def _resolve_robot(robot, folder):
    """A shipped robot name, or a robot TOML: as given when it exists, else relative to the
    trial folder (so a pipeline file can say ``robot = "robot.toml"`` for a file beside each trial)."""
    from mocap.io.robot import SHIPPED_ROBOTS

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


def with_stick(cfg, mass_kg, com_m):
    """The robot configuration with its supported link (the SAR's stick) given the mass and
    the centre-of-mass distance |AC| along the shaft that the sar stage used, so that
    torques.csv and sar_forces.csv describe the same stick. The link's inertia is scaled by
    the mass ratio (same shape of mass distribution). Returns (config, summary or None)."""
    from dataclasses import replace

    if cfg.support is None:
        return cfg, None
    links = list(cfg.links)
    for i, link in enumerate(links):
        if link.name != cfg.support.link:
            continue
        scale = float(mass_kg) / link.mass_kg if link.mass_kg > 0 else 1.0
        links[i] = replace(link, mass_kg=float(mass_kg), com_m=float(com_m) * cfg.support.axis_link,
                           inertia_kgm2=link.inertia_kgm2 * scale)
        return replace(cfg, links=tuple(links)), {
            "link": link.name, "from": "sar stage (mass_kg, com_m)", "mass_kg": float(mass_kg),
            "com_m": links[i].com_m, "inertia_kgm2": np.diag(links[i].inertia_kgm2),
            "robot_file_mass_kg": link.mass_kg, "robot_file_com_m": link.com_m}
    return cfg, None


def recorded_stick(sar_quality) -> tuple | None:
    """``(mass_kg, com_m)`` the sar stage recorded (its ``quality.json`` ``sar`` section), or None."""
    sar = sar_quality if isinstance(sar_quality, dict) else {}
    return (sar["mass_kg"], sar["com_m"]) if "mass_kg" in sar and "com_m" in sar else None


def dynamics_of_joints(table, folder, *, robot="rcm", mode=None, method=None, simulate=True, gaps="bridge",
                       frame_rotation=None, gravity_lab_m_s2=(0.0, 0.0, -9.81), out_dir=None, servo_rate_hz=None,
                       reference="samples", tables=None, stick=None, joint_covariance=None):
    """Inverse dynamics and drive simulation of a joints table; writes torques.csv and
    motors.csv in ``folder/out``. Returns the summary dict. ``stick = (mass_kg, com_m)``
    replaces the supported link's inertial parameters (:func:`with_stick`).

    ``joint_covariance`` (one row per row of ``table``, see
    :func:`mocap.robot.dynamics.run_dynamics`) gives the loads their SDs; without it the
    table's joint SD columns do, when it has them. Bridged frames get none."""
    from mocap.io.robot import load_robot_config
    from mocap.io.tables import write_table
    from mocap.robot.dynamics import run_dynamics

    cfg = load_robot_config(_resolve_robot(robot, folder))
    stick_info = None
    if stick is not None:
        cfg, stick_info = with_stick(cfg, *stick)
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
    if joint_covariance is not None and list(joint_covariance.get("columns", ())) != columns:
        joint_covariance = None               # another robot's joints: its SD columns, if any
    joint_covariance = _rows_of(joint_covariance, table, df)
    torques, motors, summary = run_dynamics(df, cfg, mode=mode, method=method, gravity_m_s2=gravity,
                                            simulate=simulate, servo_rate_hz=servo_rate_hz, reference=reference,
                                            joint_covariance=joint_covariance)
    torques["bridged"] = df["bridged"].to_numpy()
    out = Path(out_dir) if out_dir is not None else Path(folder) / "out"
    write_table(out / "torques.csv", torques)
    paths = [out / "torques.csv"]
    if simulate:
        write_table(out / "motors.csv", motors)
        paths.append(out / "motors.csv")
    if tables is not None:        # the tables written, by file name (TrialState.tables)
        tables.update({p.name: df for p, df in zip(paths, (torques, motors))})
    from dataclasses import asdict

    ratings = {j.name: asdict(j.drive.ratings) for j in cfg.joints if j.actuated and j.drive is not None}
    summary = {**summary, **info, "robot_config": str(cfg.source) if cfg.source else str(robot), "ratings": ratings}
    if stick_info is not None:
        summary["supported_link"] = stick_info
    return summary, paths


def _rows_of(joint_covariance, table, df):
    """The joints' covariance on the rows the dynamics kept (trimmed ends), NaN on bridged ones."""
    if joint_covariance is None:
        return None
    rows = np.searchsorted(table["frame"].to_numpy(), df["frame"].to_numpy())
    bridged = df["bridged"].to_numpy(bool)
    if rows.size and rows[-1] - rows[0] == rows.size - 1:   # a run of rows (only the ends trimmed): views
        rows = slice(int(rows[0]), int(rows[-1]) + 1)

    def taken(x):
        """x's kept rows, NaN on the bridged ones (a copy only where it must differ from x)."""
        x = x[rows]
        if bridged.any():
            x = x.copy() if isinstance(rows, slice) else x
            x[bridged] = np.nan                 # a bridged frame carries no propagated error
        return x

    out = {**joint_covariance, "cov": taken(joint_covariance["cov"])}
    if joint_covariance.get("systematic_q_sd") is not None:
        out["systematic_q_sd"] = joint_covariance["systematic_q_sd"][rows]
    if joint_covariance.get("noise") is not None:
        kernels, white = joint_covariance["noise"]
        out["noise"] = (kernels, taken(white))
    if joint_covariance.get("trocar") is not None:
        grads, tcov = joint_covariance["trocar"]
        out["trocar"] = (grads[:, rows], tcov)
    return out


def step_dynamics(state: TrialState, *, robot="rcm", mode=None, method=None, simulate=True, gaps="bridge",
                  gravity_lab_m_s2=(0.0, 0.0, -9.81), servo_rate_hz=None, reference="samples"):
    """Pinocchio inverse dynamics and DC-motor + PID drives along the trial's joints
    (docs/equations.md §h): ``out/torques.csv`` and ``out/motors.csv``. ``robot`` is "rcm",
    "sar" or a robot TOML (relative to the trial folder); ``[dynamics]`` of trial.toml
    overrides these parameters."""
    if robot == "sar" and state.skip_after("dynamics", "sar"):
        return
    if robot != "sar" and state.joints is None and state.skip_after("dynamics", "rcm"):
        return
    if robot == "sar":
        path = state.cfg.out / "sar_joints.csv"
        if not path.is_file():
            raise MocapValueError("dynamics: robot 'sar' needs the sar stage first (out/sar_joints.csv)")
        from mocap.io.results import read_sar_joints

        table, R, unc = read_sar_joints(path).to_dataframe(), None, None
        stick = recorded_stick(state.quality.get("sar"))
    else:
        stick = None
        table = joints_table(state)
        R = state.joints["R_lab_rcm"]
        unc = state.joints.get("qva_uncertainty")
    summary, paths = dynamics_of_joints(table, state.cfg.folder, robot=robot, mode=mode, method=method,
                                        simulate=simulate, gaps=gaps, frame_rotation=R,
                                        gravity_lab_m_s2=gravity_lab_m_s2, out_dir=state.cfg.out,
                                        servo_rate_hz=servo_rate_hz, reference=reference, tables=state.tables,
                                        stick=stick, joint_covariance=unc)
    state.outputs += paths
    state.quality["dynamics"] = summary
