"""Coverage of the torque SDs on synthetic sessions (tests/pipeline/test_torque_uncertainty.py
and bench/uncertainty_torques.py).

The truth of a torque is what the pipeline would compute without noise: the true markers
(tremor off) through the same low-pass (same segments: NaN wherever the pipeline's filtered
markers are NaN) and the same differences, the true trocar, the run's RCM frame and robot,
then the same inverse dynamics. So what is left between the two is what the SD describes:
pixel noise, the calibration's error, the trocar's error and the fill's own error.

Classes: :func:`mocap.conditioning.uncertainty.sample_classes` of the tool markers' status
(filled, near_fill, edge, interior; a frame takes the first class that applies to either
marker), the same as the per-class table of bench/uncertainty.py.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np

from mocap.conditioning.uncertainty import SAMPLE_CLASSES as CLASSES

TORQUE_QUANTITIES = ("tau_phi1", "tau_phi2", "f_s3", "tau_phi1_gravity", "tau_phi2_gravity", "f_s3_gravity")


def write_torque_pipeline(path, *, uncertainty=True) -> Path:
    """Triangulate -> fill -> low-pass -> derivatives -> kinematics -> RCM -> export -> dynamics."""
    from helpers import CONDITIONING_STAGES, pipeline_toml

    path = Path(path)
    tri = ("triangulate", {} if uncertainty else {"uncertainty": False})
    path.write_text(pipeline_toml("torque-coverage", tri, *CONDITIONING_STAGES[1:], ("rcm", {"robot": ""}),
                                  ("export", {"formats": ["csv"]}), ("dynamics", {"robot": "rcm"})),
                    encoding="utf-8")
    return path


def true_torques(trial_dir, trial):
    """(truth table {column: (T,)}, torques.csv as a DataFrame, class per torques.csv row)."""
    import pandas as pd

    from mocap.conditioning import central_differences, lowpass_butterworth
    from mocap.conditioning.uncertainty import sample_classes
    from mocap.io.kinematics import read_kinematics
    from mocap.io.robot import load_robot_config
    from mocap.robot import inverse_kinematics
    from mocap.robot.dynamics import build_robot

    out = Path(trial_dir) / "out"
    k = read_kinematics(out / "kinematics.csv")
    quality = json.loads((out / "quality.json").read_text())
    tool = trial.tool
    t = trial.time_s if hasattr(trial, "time_s") else tool.time_s
    idx = [k.markers.index(m) for m in tool.tool_markers]
    truth = tool.motion.marker_jets(t, tremor=False)[..., 0][:, :len(tool.tool_markers)]      # (T, K, 3)
    seen = np.isfinite(k.position_m[:, idx]).all(axis=(1, 2))
    truth = np.where(seen[:, None, None], truth, np.nan)
    lp = quality["lowpass"]
    truth_f = lowpass_butterworth(truth, rate_hz=trial.rate_hz, cutoff_hz=lp["cutoff_hz"], order=lp["order_per_pass"],
                                  dual_pass_correction=lp["dual_pass_correction"])
    R = np.asarray(quality["rcm"]["frame_rotation"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ik = inverse_kinematics(truth_f, trocar_m=tool.trocar_m, R_lab_rcm=R, tip_offset_m=tool.tip_offset_m)
    q = np.stack([ik.phi1_rad, ik.phi2_rad, ik.s3_m], axis=1)
    dq, ddq, _ = central_differences(q, rate_hz=trial.rate_hz)
    torques = pd.read_csv(out / "torques.csv")
    rows = np.searchsorted(k.frames, torques["frame"].to_numpy())
    cfg = load_robot_config("rcm").with_gravity(R.T @ np.array([0.0, 0.0, -9.81]))
    robot = build_robot(cfg)
    qq, vv, aa = q[rows], dq[rows], ddq[rows]
    ok = np.isfinite(qq).all(axis=1) & np.isfinite(vv).all(axis=1) & np.isfinite(aa).all(axis=1)
    tau = np.full(qq.shape, np.nan)
    tau_g = np.full(qq.shape, np.nan)
    tau[ok] = robot.inverse_dynamics(qq[ok], vv[ok], aa[ok])
    tau_g[ok] = robot.gravity_torques(qq[ok])
    truth_cols = {}
    for c, j in enumerate(cfg.joints):
        truth_cols[j.torque_column] = tau[:, c]
        truth_cols[j.gravity_column] = tau_g[:, c]
    per_marker = sample_classes(k.status[:, idx], rate_hz=trial.rate_hz, cutoff_hz=lp["cutoff_hz"])
    cls = np.where((per_marker >= 0).all(axis=1), per_marker.min(axis=1), -1)[rows]
    return truth_cols, torques, cls


def torque_coverage(trial_dir, trial) -> dict:
    """``{quantity: {class: (hits, n)}}``: samples whose |torque − truth| <= 1.96 SD, per class."""
    from mocap.core.vocabulary import sd_column

    truth, torques, cls = true_torques(trial_dir, trial)
    out = {}
    for quantity in TORQUE_QUANTITIES:
        col = next(c for c in truth if c.startswith(quantity + "_") and c.count("_") == quantity.count("_") + 1)
        err = torques[col].to_numpy() - truth[col]
        sd = torques[sd_column(col)].to_numpy()
        ok = np.isfinite(err) & np.isfinite(sd)
        inside = np.abs(err) <= 1.96 * sd
        out[quantity] = {name: (int(np.sum(inside & ok & (cls == c))), int(np.sum(ok & (cls == c))))
                         for c, name in enumerate(CLASSES)}
        z = np.where(ok, err / np.where(sd > 0, sd, np.nan), np.nan)
        out[quantity]["rms_z"] = {name: (float(np.sqrt(np.nanmean(z[cls == c] ** 2)))
                                         if np.isfinite(z[cls == c]).any() else None)
                                  for c, name in enumerate(CLASSES)}
    return out
