"""Coverage of the pipeline's ±1.96σ intervals on synthetic sessions (tests and bench/uncertainty.py).

The truth each output is compared with is the synthetic motion **without tremor**, passed
through the same filter and the same differences as the data (and, for the joints, through
the same inverse kinematics with the true trocar and the pipeline's RCM frame): the 5 Hz
low-pass removes the 8-12 Hz tremor by design and lags/attenuates the intended motion a
little, and neither is noise, so only what the σ describes is left between the two.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from helpers import CONDITIONING_STAGES, pipeline_toml

#: Samples on each side that must be measured for a sample to count as interior.
INTERIOR_HALF_WIDTH = 25


def write_coverage_pipeline(path, *, uncertainty=True) -> Path:
    """Write the coverage pipeline (conditioning, RCM without a robot, CSV export) to ``path``;
    ``uncertainty=False`` turns off the triangulation's σ."""
    path = Path(path)
    triangulate = ("triangulate", {} if uncertainty else {"uncertainty": False})
    text = pipeline_toml("uncertainty-coverage", triangulate, *CONDITIONING_STAGES[1:], ("rcm", {"robot": ""}),
                         ("export", {"formats": ["csv"]}))
    path.write_text(text, encoding="utf-8")
    return path


def _interior(measured):
    from scipy import ndimage

    bad = ndimage.maximum_filter1d((~measured).astype(np.int8), size=2 * INTERIOR_HALF_WIDTH + 1, axis=0,
                                   mode="constant", cval=1)
    return bad == 0


def _inside(err, sd, mask):
    """(hits, n) of |err| <= 1.96 sd over mask (any trailing axes)."""
    ok = mask & np.isfinite(err) & np.isfinite(sd)
    return int(np.sum(np.abs(err[ok]) <= 1.96 * sd[ok])), int(ok.sum())


def trial_coverage(trial_dir, trial) -> dict:
    """Counts ``{quantity: (hits, n)}`` and the trocar's squared Mahalanobis distance."""
    import pandas as pd

    from mocap.conditioning import central_differences, lowpass_butterworth
    from mocap.io.kinematics import read_kinematics
    from mocap.robot import inverse_kinematics

    out = Path(trial_dir) / "out"
    k = read_kinematics(out / "kinematics.csv")
    quality = json.loads((out / "quality.json").read_text())
    tool = trial.tool
    t = trial.time_s if hasattr(trial, "time_s") else tool.time_s
    truth = tool.motion.marker_jets(t, tremor=False)[..., 0][:, :len(tool.tool_markers)]   # (T, 2, 3)
    truth_f = lowpass_butterworth(truth, rate_hz=trial.rate_hz, cutoff_hz=5.0, order=4)
    truth_v, _, _ = central_differences(truth_f, rate_hz=trial.rate_hz)
    idx = [k.markers.index(m) for m in tool.tool_markers]
    interior = _interior(k.status[:, idx] == 0)                                          # (T, 2)
    res = {
        "position": _inside(k.position_m[:, idx] - truth_f, k.position_sd_m[:, idx], interior[..., None]),
        "velocity": _inside(k.velocity_m_s[:, idx] - truth_v, k.velocity_sd_m_s[:, idx], interior[..., None]),
    }
    j = pd.read_csv(out / "joints.csv")
    R = np.asarray(quality["rcm"]["frame_rotation"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ik = inverse_kinematics(truth_f, trocar_m=tool.trocar_m, R_lab_rcm=R, tip_offset_m=tool.tip_offset_m)
    both = interior.all(axis=1)
    dphi1 = np.angle(np.exp(1j * (j["phi1_rad"].to_numpy() - ik.phi1_rad)))
    res["phi1"] = _inside(dphi1, j["phi1_sd_rad"].to_numpy(), both)
    res["phi2"] = _inside(j["phi2_rad"].to_numpy() - ik.phi2_rad, j["phi2_sd_rad"].to_numpy(), both)
    res["s3"] = _inside(j["s3_m"].to_numpy() - ik.s3_m, j["s3_sd_m"].to_numpy(), both)
    cov = np.asarray(quality["rcm"]["trocar_cov_m2"])
    e = np.asarray(quality["rcm"]["trocar_m"]) - tool.trocar_m
    res["trocar_mahalanobis2"] = float(e @ np.linalg.solve(cov, e))
    return res


def simulated_trocar_session(rng, *, n_frames=150, noise_sd_m=(0.8e-3, 0.8e-3, 2.0e-3), excursion_deg=12.0):
    """Shaft markers through a known trocar with known anisotropic noise: (markers, cov, trocar)."""
    C = rng.uniform(-0.2, 0.2, 3) + np.array([0.0, 0.0, 0.9])
    a = np.radians(excursion_deg)
    ang = rng.uniform(-a, a, (n_frames, 2))
    u = np.stack([np.sin(ang[:, 1]), -np.sin(ang[:, 0]) * np.cos(ang[:, 1]),
                  np.cos(ang[:, 0]) * np.cos(ang[:, 1])], axis=1)
    s3 = rng.uniform(0.05, 0.15, n_frames)
    d = np.stack([s3 - 0.40, s3 - 0.25], axis=1)                 # markers outside, 0.15 m apart
    cov = np.diag(np.asarray(noise_sd_m) ** 2)
    M = C + d[..., None] * u[:, None, :] + rng.normal(size=(n_frames, 2, 3)) * np.asarray(noise_sd_m)
    return M, np.broadcast_to(cov, M.shape + (3,)).copy(), C


#: Quantities of :func:`trial_coverage_by_class`.
CLASS_QUANTITIES = ("position", "velocity", "phi1", "phi2", "s3")


def write_class_coverage_pipeline(path, *, max_gap_s=0.15, torques=False) -> Path:
    """The coverage pipeline with the fill's ``max_gap_s`` (the synthetic short windows are
    0.05-0.15 s, so gaps reach ``max_gap_s``; the long windows stay missing and leave segment
    ends); ``torques`` adds the RCM dynamics without the drive simulation."""
    path = Path(path)
    stages = ["triangulate", ("fill", {"max_gap_s": max_gap_s}), *CONDITIONING_STAGES[2:], ("rcm", {"robot": ""}),
              ("export", {"formats": ["csv"]})]
    if torques:
        stages.append(("dynamics", {"robot": "rcm", "simulate": False}))
    path.write_text(pipeline_toml("uncertainty-class-coverage", *stages), encoding="utf-8")
    return path


def trial_coverage_by_class(trial_dir, trial, *, cutoff_hz=5.0) -> dict:
    """``{quantity: {class: (hits, n)}}`` of ±1.96σ against the truth, per class of sample.

    Classes: :func:`mocap.conditioning.uncertainty.sample_classes` of the kinematics' status
    (a joint takes the first class that applies to either marker). The truth is the true
    markers, missing where the data is missing, through the same low-pass on the same
    segments and the same differences (so the fill's own error counts, and the filter's edge
    treatment is the same on both sides); a joint's truth is that through the IK with the
    true trocar and the run's RCM frame. When ``torques.csv`` has ``<name>_sd_<unit>``
    columns, the torques are covered too (:func:`torque_truth`).
    """
    import pandas as pd

    from mocap.conditioning import MISSING, central_differences, lowpass_butterworth
    from mocap.conditioning.uncertainty import coverage_by_class, sample_classes
    from mocap.io.kinematics import read_kinematics
    from mocap.robot import inverse_kinematics

    out = Path(trial_dir) / "out"
    k = read_kinematics(out / "kinematics.csv")
    quality = json.loads((out / "quality.json").read_text())
    tool = trial.tool
    rate = trial.rate_hz
    t = trial.time_s if hasattr(trial, "time_s") else tool.time_s
    idx = [k.markers.index(m) for m in tool.tool_markers]
    status = k.status[:, idx]
    truth = tool.motion.marker_jets(t, tremor=True)[..., 0][:, :len(tool.tool_markers)]       # (T, 2, 3)
    truth = np.where((status != MISSING)[..., None], truth, np.nan)
    lp = quality["lowpass"]
    truth_f = lowpass_butterworth(truth, rate_hz=rate, cutoff_hz=lp["cutoff_hz"], order=lp["order_per_pass"],
                                  dual_pass_correction=lp["dual_pass_correction"], short_segments="drop")
    truth_v, _, _ = central_differences(truth_f, rate_hz=rate)
    cls = sample_classes(status, rate_hz=rate, cutoff_hz=cutoff_hz)                       # (T, 2)
    res = {"position": coverage_by_class(k.position_m[:, idx], k.position_sd_m[:, idx], truth_f, cls[..., None]),
           "velocity": coverage_by_class(k.velocity_m_s[:, idx], k.velocity_sd_m_s[:, idx], truth_v,
                                         cls[..., None])}
    j = pd.read_csv(out / "joints.csv")
    R = np.asarray(quality["rcm"]["frame_rotation"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ik = inverse_kinematics(truth_f, trocar_m=tool.trocar_m, R_lab_rcm=R, tip_offset_m=tool.tip_offset_m)
    jcls = np.where((cls >= 0).all(axis=1), cls.min(axis=1), -1)
    dphi1 = np.angle(np.exp(1j * (j["phi1_rad"].to_numpy() - ik.phi1_rad)))
    res["phi1"] = coverage_by_class(dphi1, j["phi1_sd_rad"].to_numpy(), np.zeros_like(dphi1), jcls)
    res["phi2"] = coverage_by_class(j["phi2_rad"].to_numpy(), j["phi2_sd_rad"].to_numpy(), ik.phi2_rad, jcls)
    res["s3"] = coverage_by_class(j["s3_m"].to_numpy(), j["s3_sd_m"].to_numpy(), ik.s3_m, jcls)
    torques = out / "torques.csv"
    if torques.is_file():
        tq = pd.read_csv(torques)
        sd_cols = [c for c in tq.columns if "_sd_" in c]
        if sd_cols:
            truth_tau = torque_truth(ik, R, rate, frames=tq["frame"].to_numpy() if "frame" in tq else None,
                                     missing=(status == MISSING).any(axis=1))
            for c in sd_cols:
                name = c.replace("_sd_", "_")
                if name in tq and name in truth_tau:
                    res[name] = coverage_by_class(tq[name].to_numpy(), tq[c].to_numpy(), truth_tau[name],
                                                  _frame_classes(jcls, tq))
    return res


def _frame_classes(jcls, table):
    """The joint classes at the frames of ``table`` (all frames when it has no ``frame`` column)."""
    if "frame" not in table:
        return jcls[:len(table)]
    f = table["frame"].to_numpy().astype(int)
    return np.where((f >= 0) & (f < len(jcls)), jcls[np.clip(f, 0, len(jcls) - 1)], -1)


def torque_truth(ik, R_lab_rcm, rate_hz, *, frames=None, missing=None, gravity_lab_m_s2=(0.0, 0.0, -9.81)) -> dict:
    """The shipped RCM robot's loads along the true joints: ``{torques.csv column: (n,)}``.

    The IK of the filtered true markers, missing where the data is (``missing``, (T,)), its
    rates by the same central differences as the rcm stage, the same gap bridging and inverse
    dynamics as the dynamics stage (``simulate=False``), gravity in the run's RCM frame; at
    ``frames`` (default every frame kept).
    """
    import pandas as pd

    from mocap.conditioning import central_differences
    from mocap.io.robot import load_robot_config
    from mocap.pipeline.steps_robot import prepare_joint_inputs
    from mocap.robot.dynamics import run_dynamics

    cfg = load_robot_config("rcm")
    q = np.stack([ik.phi1_rad, ik.phi2_rad, ik.s3_m], axis=1)
    if missing is not None:
        q[np.asarray(missing, bool)] = np.nan
    dq, ddq, _ = central_differences(q, rate_hz=rate_hz)
    T = len(q)
    cols = {"frame": np.arange(T), "time_s": np.arange(T) / rate_hz}
    for c, (name, unit) in enumerate((("phi1", "rad"), ("phi2", "rad"), ("s3", "m"))):
        cols[f"{name}_{unit}"], cols[f"{name}_{unit}_s"], cols[f"{name}_{unit}_s2"] = q[:, c], dq[:, c], ddq[:, c]
    df, _ = prepare_joint_inputs(pd.DataFrame(cols), [j.position_column for j in cfg.joints], gaps="bridge")
    g = np.asarray(R_lab_rcm, float).T @ np.asarray(gravity_lab_m_s2, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torques = run_dynamics(df, cfg, gravity_m_s2=g, simulate=False)[0]
    fr = df["frame"].to_numpy().astype(int)
    want = fr if frames is None else np.asarray(frames).astype(int)
    pos = np.searchsorted(fr, want)
    found = (pos < len(fr)) & (fr[np.clip(pos, 0, len(fr) - 1)] == want)
    out = {}
    for c in torques.columns:
        if c in ("frame", "time_s") or not np.issubdtype(torques[c].dtype, np.number):
            continue
        v = torques[c].to_numpy(float)
        out[c] = np.where(found, v[np.clip(pos, 0, len(fr) - 1)], np.nan)
    return out
