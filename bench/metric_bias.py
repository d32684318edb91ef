"""Accuracy of the bias-corrected path length and mean speed (metrics.json) on synthetic sessions.

Run from the repository root::

    .venv/bin/python bench/metric_bias.py [--seeds 8] [--duration 20] [--noise 0.2,0.5,1]

For each seed and pixel noise: a synthetic session with the tremor off (so the truth is the
intended motion; the 5 Hz low-pass would remove the 8-12 Hz tremor anyway), calibrated, run
through triangulate -> fill -> low-pass -> derivatives -> RCM -> metrics. The truth is the tip
of ``truth/joints.csv`` over the frames where the pipeline's tip is valid (the path across
missing frames is not counted, docs/metrics.md). Printed per session: the raw and corrected
path length and mean speed against the truth (per cent), z = (corrected − truth) / SD, and the
bias estimate over the excess measured (raw − truth); then a summary per noise level
(docs/uncertainty.md §6).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [p for p in sys.path if Path(p).resolve() != ROOT / "bench"]  # keep bench/ scripts from shadowing modules
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers import run_bias_session  # noqa: E402
from mocap.conditioning.metrics import path_length, skill_metrics  # noqa: E402

def session_result(root: Path, *, seed: int, px: float, duration_s: float) -> dict:
    r, m, truth = run_bias_session(root, seed=seed, px=px, duration_s=duration_s)
    if r.status != "ok":
        raise SystemExit(f"pipeline failed (seed {seed}, {px} px): {r.reason}")
    rate = 100.0                                  # make_session's default
    res = {"seed": seed, "px": px}
    for name, tv in (("path_length", path_length(truth)),
                     ("mean_speed", skill_metrics(np.arange(len(truth)) / rate, truth, rate_hz=rate)["mean_speed_m_s"])):
        unit = "_m" if name == "path_length" else "_m_s"
        raw, corr = m[name + unit], m[f"{name}_corrected{unit}"]
        sd, bias = m[f"{name}_corrected_sd{unit}"], m[f"{name}_noise_bias{unit}"]
        res[name] = {"truth": tv, "raw_%": 100 * (raw / tv - 1), "corrected_%": 100 * (corr / tv - 1),
                     "z": (corr - tv) / sd, "bias_over_excess": bias / (raw - tv)}
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--noise", default="0.2,0.5,1", help="pixel noise levels, comma-separated (px)")
    a = ap.parse_args(argv)
    rows = []
    for px in (float(v) for v in a.noise.split(",")):
        for seed in range(a.seeds):
            with tempfile.TemporaryDirectory() as d:
                r = session_result(Path(d), seed=seed, px=px, duration_s=a.duration)
            rows.append(r)
            p, v = r["path_length"], r["mean_speed"]
            print(f"{px:4.1f} px seed {seed}: path truth {p['truth']:.4f} m raw {p['raw_%']:+5.1f} % corrected "
                  f"{p['corrected_%']:+5.1f} % z {p['z']:+.2f} bias/excess {p['bias_over_excess']:.2f} | speed raw "
                  f"{v['raw_%']:+5.1f} % corrected {v['corrected_%']:+5.1f} % z {v['z']:+.2f}", flush=True)
    print("\nsummary (min … max over seeds)")
    for px in sorted({r["px"] for r in rows}):
        rs = [r for r in rows if r["px"] == px]
        for name in ("path_length", "mean_speed"):
            col = {k: [r[name][k] for r in rs] for k in rs[0][name]}
            within = sum(abs(c) < 3 for c in col["corrected_%"])
            print(f"{px:4.1f} px {name:11s}: raw {min(col['raw_%']):+.1f} … {max(col['raw_%']):+.1f} %, corrected "
                  f"{min(col['corrected_%']):+.1f} … {max(col['corrected_%']):+.1f} % ({within} of {len(rs)} within 3 %), "
                  f"max |z| {max(map(abs, col['z'])):.2f}, bias/excess {min(col['bias_over_excess']):.2f} … "
                  f"{max(col['bias_over_excess']):.2f}")
    z = np.array([r[n]["z"] for r in rows for n in ("path_length", "mean_speed")])
    print(f"RMS z (path and speed, all sessions): {np.sqrt(np.mean(z**2)):.2f}")


if __name__ == "__main__":
    main()
