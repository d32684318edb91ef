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
