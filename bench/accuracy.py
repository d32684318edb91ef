"""Accuracy of the whole chain on the synthetic session, against its truth.

Run from the repository root: ``.venv/bin/python bench/accuracy.py [--seed 1] [--duration 60]``.
Generates a session, calibrates it, runs ``pipelines/joint-inputs.toml`` and prints RMS
errors of position, velocity, acceleration and jerk (measured and filled samples apart),
both against the raw truth and against the truth passed through the same 5 Hz
zero-phase filter: the filter removes the 8-12 Hz tremor by design, so the second
figure is the error the pipeline adds, the first what a user sees. Then the gap-filling
error of the default against linear interpolation and a cubic through 2 + 2 samples, and
the trocar and joint errors.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]  # keep bench/ scripts from shadowing modules
sys.path.insert(0, str(ROOT))

from mocap.conditioning import fill_gaps_lagrange, lowpass_butterworth  # noqa: E402
from mocap.synth.session import write_session  # noqa: E402
from mocap.pipeline.runner import load_pipeline, run_trial  # noqa: E402
from mocap.pipeline.steps_camera import calibrate_folder  # noqa: E402
from mocap.synth.lab import make_session  # noqa: E402

GROUPS = {
    "position (mm)": (["x_m", "y_m", "z_m"], 1e3),
    "velocity (mm/s)": (["vx_m_s", "vy_m_s", "vz_m_s"], 1e3),
    "acceleration (m/s^2)": (["ax_m_s2", "ay_m_s2", "az_m_s2"], 1.0),
    "jerk (m/s^3)": (["jx_m_s3", "jy_m_s3", "jz_m_s3"], 1.0),
}


def rms3(e):
    e = e[np.isfinite(e).all(axis=1)]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else float("nan")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--windows", type=int, default=15, help="short (< 0.2 s) occlusion windows per trial")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "session"
        t0 = time.perf_counter()
        write_session(make_session(seed=args.seed, duration_s=args.duration, n_short_windows=args.windows), root)
        cal, _, _ = calibrate_folder(root / "calib")
        res = run_trial(load_pipeline(ROOT / "pipelines" / "joint-inputs.toml"), root / "trial_01")
        assert res.status == "ok", res.reason
        elapsed = time.perf_counter() - t0
        k = pd.read_csv(root / "trial_01" / "out" / "kinematics.csv")
        truth = pd.read_csv(root / "truth" / "markers3d.csv")
        truth = truth[truth.marker != "tip"]
        j = pd.read_csv(root / "trial_01" / "out" / "joints.csv")
        tj = pd.read_csv(root / "truth" / "joints.csv")
        q = json.loads((root / "trial_01" / "out" / "quality.json").read_text())
        troc = json.loads((root / "truth" / "trocar.json").read_text())
        raw3d = pd.read_csv(root / "trial_01" / "out" / "markers3d.csv")

    print(f"synthetic session seed {args.seed}, {args.duration:g} s at 100 Hz, 0.5 px noise, "
          f"{args.windows} short occlusion windows "
          f"(generate + calibrate + pipeline: {elapsed:.1f} s)")
    print(f"calibration: control points {cal.reconstruction_rms_m * 1e3:.2f} mm RMS, "
          f"leave-one-out {cal.leave_one_out_rms_m * 1e3:.2f} mm RMS")
    m = k.merge(truth, on=["frame", "marker"], suffixes=("", "_t"))
    m3 = raw3d.merge(truth, on=["frame", "marker"], suffixes=("", "_t"))
    print(f"triangulated (unfiltered) position: {rms3(m3[['x_m', 'y_m', 'z_m']].to_numpy() - m3[['x_m_t', 'y_m_t', 'z_m_t']].to_numpy()) * 1e3:.2f} mm RMS")

    # The truth through the same filter, per marker.
    markers = sorted(m.marker.unique())
    T = int(m.frame.max()) + 1
    filt = {}
    for name, (cols, _) in GROUPS.items():
        tcols = [c + "_t" for c in cols]
        arr = np.stack([m[m.marker == mk].sort_values("frame")[tcols].to_numpy() for mk in markers], axis=1)
        filt[name] = lowpass_butterworth(arr, rate_hz=100.0, cutoff_hz=5.0, order=4)
    print(f"\n{'':22s} {'measured':>22s} {'filled':>22s}   (vs raw truth | vs 5 Hz-filtered truth)")
    for name, (cols, scale) in GROUPS.items():
        est = np.stack([m[m.marker == mk].sort_values("frame")[cols].to_numpy() for mk in markers], axis=1)
        tru = np.stack([m[m.marker == mk].sort_values("frame")[[c + "_t" for c in cols]].to_numpy() for mk in markers], axis=1)
        st = np.stack([m[m.marker == mk].sort_values("frame")["status"].to_numpy() for mk in markers], axis=1)
        row = []
        for s in ("measured", "filled"):
            sel = st == s
            row.append(f"{rms3((est - tru)[sel]) * scale:9.3g} | {rms3((est - filt[name])[sel]) * scale:9.3g}")
        size = rms3(tru.reshape(-1, 3)) * scale
        print(f"{name:22s} {row[0]:>22s} {row[1]:>22s}   (truth RMS {size:.3g})")

    # Gap filling on its own: the same gaps, three methods, raw triangulated data.
    pts = np.stack([raw3d[raw3d.marker == mk].sort_values("frame")[["x_m", "y_m", "z_m"]].to_numpy() for mk in markers], axis=1)
    tru = np.stack([truth[truth.marker == mk].sort_values("frame")[["x_m", "y_m", "z_m"]].to_numpy() for mk in markers], axis=1)
    print("\ngap filling on the triangulated data (filled samples vs truth, mm RMS):")
    for label, kw in (("default (cubic LS over 8+8)", {}), ("linear", {"order": 1, "neighbours": 1}),
                      ("cubic LS over 6+6", {"order": 3, "neighbours": 6}),
                      ("cubic through 2+2", {"order": 3, "neighbours": 2})):
        f, s = fill_gaps_lagrange(pts, rate_hz=100.0, max_gap_s=0.2, **kw)
        print(f"  {label:28s} {rms3((f - tru)[s == 1]) * 1e3:6.2f}  ({int((s == 1).sum())} samples)")

    ok = (j.status == "measured").to_numpy()
    tip = j[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy() - tj[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy()
    print(f"\ntrocar estimate: {np.linalg.norm(np.array(q['rcm']['trocar_m']) - troc['trocar_m']) * 1e3:.2f} mm from "
          f"the truth (excursion {q['rcm']['trocar_estimate']['excursion_deg']:.1f} deg, cond "
          f"{q['rcm']['trocar_estimate']['condition_number']:.1f})")
    print(f"tip: {rms3(tip[ok]) * 1e3:.2f} mm RMS; insertion s3: "
          f"{np.sqrt(np.mean((j.s3_m - tj.s3_m)[ok] ** 2)) * 1e3:.2f} mm RMS; rcm miss "
          f"{q['rcm']['miss_rms_m'] * 1e3:.2f} mm RMS; shaft length SD {q['shaft']['filtered']['sd_m'] * 1e3:.2f} mm "
          f"(raw {q['shaft']['raw']['sd_m'] * 1e3:.2f} mm)")


if __name__ == "__main__":
    main()
