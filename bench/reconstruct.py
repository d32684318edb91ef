"""The reconstruct stage (issue 29) on synthetic trials with long occlusions, and with a moving trocar.

Run from the repository root:

    .venv/bin/python bench/reconstruct.py [--seeds 8] [--duration 20] [--moving 8] [--moving-mm 3]

For each seed: a synthetic session (``mocap.synth.make_session``) with
:func:`mocap.synth.long_occlusions.with_long_occlusions` (one marker blind for 0.3-2 s
windows over 12 % of the frames, single-camera stretches over 8 %), calibrated, then
triangulate -> reconstruct -> fill -> lowpass -> derivatives -> kinematics -> rcm ->
joints.csv twice: with the reconstruct stage and with it switched off (``enabled = false``,
the baseline measured in the same run). Printed per seed and pooled:

* the share of frames with joints, among the frames with two or more 2D observations of
  the tool (goal >= 98 % with the stage; about 73-80 % without);
* the 3D error (RMS, against the truth) of reconstructed samples over that of measured ones,
  raw (``x_filled_m``) and filtered (``x_m``) (goal <= 2);
* the RMS error of φ1, φ2, s3 on reconstructed frames over the measured frames' (goal <= 2);
* the coverage of the 95 % intervals ``x_m ± 1.96 x_sd_m`` and ``q ± 1.96 q_sd`` on
  reconstructed samples (goal 0.90-0.985), and the largest ``|error| / SD``.

``--moving N`` repeats N seeds with the trocar moving with the tissue
(:func:`~mocap.synth.long_occlusions.with_trocar_motion`, 3 mm) and states the same figures
(goal: no reconstructed sample further from the truth than 5 SDs).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

STAGES_AFTER = ("fill", "lowpass", "derivatives", "write_kinematics", "shaft_check")


def _pipeline(path: Path, enabled: bool) -> Path:
    lines = ['name = "reconstruct-bench"', "[[stages]]", 'stage = "triangulate"',
             "[[stages]]", 'stage = "reconstruct"', f"enabled = {'true' if enabled else 'false'}"]
    for s in STAGES_AFTER:
        lines += ["[[stages]]", f'stage = "{s}"']
    lines += ["[[stages]]", 'stage = "rcm"', 'robot = ""', "[[stages]]", 'stage = "export"', 'formats = ["csv"]']
    path.write_text("\n".join(lines) + "\n")
    return path


def make_trial(root: Path, seed: int, duration_s: float, *, moving_m: float = 0.0):
    """A calibrated synthetic session with long occlusions (and a moving trocar); its session object."""
    from mocap.pipeline.steps_camera import calibrate_folder
    from mocap.synth.lab import make_session
    from mocap.synth.long_occlusions import with_long_occlusions, with_trocar_motion
    from mocap.synth.session import write_session

    s = make_session(seed=seed, duration_s=duration_s)
    if moving_m:
        s = with_trocar_motion(s, amplitude_m=moving_m, seed=seed)
    s = with_long_occlusions(s, seed=seed)
    write_session(s, root, overwrite=True)
    calibrate_folder(root / "calib")
    return s


def run(root: Path, enabled: bool):
    from mocap.pipeline.runner import load_pipeline, run_trial

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_trial(load_pipeline(_pipeline(root / f"p_{enabled}.toml", enabled)), root / "trial_01", force=True)
    if res.status != "ok":
        raise SystemExit(f"{root}: {res.reason}")
    out = root / "trial_01" / "out"
    q = json.loads((out / "quality.json").read_text())
    return pd.read_csv(out / "kinematics.csv"), pd.read_csv(out / "joints.csv"), q


def figures(session, root: Path) -> dict:
    trial = session.trials[0]
    T = trial.n_frames
    two_obs = np.isfinite(trial.uv_px).all(axis=-1).sum(axis=(0, 2)) >= 2         # (T,)
    k_on, j_on, q_on = run(root, True)
    k_off, j_off, _ = run(root, False)
    markers = list(trial.markers)
    truth = trial.tool.positions_m[:, :len(markers)]                                   # (T, K, 3)

    def grid(k, cols):
        k = k.set_index(["frame", "marker"])
        return np.stack([np.stack([k.xs(m, level="marker")[c].to_numpy(float) for c in cols], axis=-1)
                         for m in markers], axis=1)

    st = np.stack([k_on[k_on.marker == m].status.to_numpy() for m in markers], axis=1)   # (T, K)
    filled = grid(k_on, ["x_filled_m", "y_filled_m", "z_filled_m"])
    pos = grid(k_on, ["x_m", "y_m", "z_m"])
    sd = grid(k_on, ["x_sd_m", "y_sd_m", "z_sd_m"])
    rec, meas = st == "reconstructed", st == "measured"
    ok = np.isfinite(pos).all(-1)

    def rms(e, sel):
        e = np.linalg.norm(e[sel], axis=-1)
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    raw_r, raw_m = rms(filled - truth, rec), rms(filled - truth, meas)
    fil_r, fil_m = rms(pos - truth, rec & ok), rms(pos - truth, meas & ok)
    z = np.abs(pos - truth) / sd
    zr = z[rec & ok]
    cover = float(np.mean(zr <= 1.96)) if zr.size else float("nan")
    # joints
    tj = pd.read_csv(root / "truth" / "joints.csv")
    cols = ["phi1_rad", "phi2_rad", "s3_m"]
    q = j_on[cols].to_numpy(float)
    qt = tj[cols].to_numpy(float)
    qsd = j_on[["phi1_sd_rad", "phi2_sd_rad", "s3_sd_m"]].to_numpy(float)
    jst = j_on.status.to_numpy()
    jr, jm = (jst == "reconstructed") & np.isfinite(q).all(1), (jst == "measured") & np.isfinite(q).all(1)
    eq = q - qt
    eq = eq - np.nanmean(eq[jm], axis=0)         # the trocar's / frame's common offset, the same on every frame
    q_rms_r = np.sqrt(np.mean(eq[jr] ** 2, axis=0))
    q_rms_m = np.sqrt(np.mean(eq[jm] ** 2, axis=0))
    q_cover = np.mean(np.abs(q[jr] - qt[jr]) <= 1.96 * qsd[jr], axis=0)
    q_cover_m = np.mean(np.abs(q[jm] - qt[jm]) <= 1.96 * qsd[jm], axis=0)
    has_on = np.isfinite(j_on[cols].to_numpy(float)).all(1)
    has_off = np.isfinite(j_off[cols].to_numpy(float)).all(1)
    rq = q_on.get("reconstruction", {})
    times = {p["stage"]: p["seconds"] for p in q_on["parameters"]}
    return {
        "frames": T, "two_obs_share": float(two_obs.mean()),
        "joints_share_off": float(has_off[two_obs].mean()), "joints_share_on": float(has_on[two_obs].mean()),
        "n_reconstructed": int(rec.sum()), "n_dropped": int(rq.get("n_frames_dropped", 0)),
        "raw_rec_mm": 1e3 * raw_r, "raw_meas_mm": 1e3 * raw_m, "filt_rec_mm": 1e3 * fil_r, "filt_meas_mm": 1e3 * fil_m,
        "cover95": cover, "max_z": float(zr.max()) if zr.size else float("nan"),
        "q_ratio": (q_rms_r / q_rms_m).tolist(), "q_cover95": q_cover.tolist(), "q_cover95_meas": q_cover_m.tolist(),
        "_qz": np.abs(q[jr] - qt[jr]) / qsd[jr],
        "residual_px_rms": (rq.get("residual_px") or {}).get("rms"), "miss_sd_mm": 1e3 * rq.get("miss_sd_m", np.nan),
        "stage_share": times.get("reconstruct", 0.0) / sum(times.values()),
        "_z": zr, "_q": (eq[jr], eq[jm]),
    }


def report(rows, title):
    print(f"\n{title}")
    print(f"{'seed':>4s} {'2obs%':>6s} {'joints% off':>11s} {'on':>6s} {'n_rec':>6s} {'drop':>5s} "
          f"{'raw rec/meas mm':>16s} {'filt rec/meas mm':>17s} {'cov95':>6s} {'max z':>6s} "
          f"{'phi1,phi2,s3 RMS ratio':>24s} {'q cov95':>17s} {'stage%':>7s}")
    for seed, r in rows:
        print(f"{seed:4d} {100 * r['two_obs_share']:6.1f} {100 * r['joints_share_off']:11.1f} "
              f"{100 * r['joints_share_on']:6.1f} {r['n_reconstructed']:6d} {r['n_dropped']:5d} "
              f"{r['raw_rec_mm']:7.2f}/{r['raw_meas_mm']:<7.2f}  {r['filt_rec_mm']:7.2f}/{r['filt_meas_mm']:<7.2f}  "
              f"{r['cover95']:6.3f} {r['max_z']:6.2f} {','.join(f'{v:.2f}' for v in r['q_ratio']):>24s} "
              f"{','.join(f'{v:.2f}' for v in r['q_cover95']):>17s} {100 * r['stage_share']:6.1f}%")
    z = np.concatenate([r["_z"] for _, r in rows])
    er = np.concatenate([r["_q"][0] for _, r in rows])
    em = np.concatenate([r["_q"][1] for _, r in rows])
    qr = np.sqrt(np.mean(er**2, axis=0)) / np.sqrt(np.mean(em**2, axis=0))
    raw = np.sqrt(np.mean([r["raw_rec_mm"] ** 2 for _, r in rows])) / np.sqrt(np.mean([r["raw_meas_mm"] ** 2
                                                                                         for _, r in rows]))
    filt = np.sqrt(np.mean([r["filt_rec_mm"] ** 2 for _, r in rows])) / np.sqrt(np.mean([r["filt_meas_mm"] ** 2
                                                                                           for _, r in rows]))
    print(f"pooled: joints share off {100 * np.mean([r['joints_share_off'] for _, r in rows]):.1f} % -> on "
          f"{100 * np.mean([r['joints_share_on'] for _, r in rows]):.1f} % (min {100 * min(r['joints_share_on'] for _, r in rows):.1f} %) "
          f"of the frames with >= 2 observations; 3D error rec/meas raw {raw:.2f}, filtered {filt:.2f}; "
          f"phi1, phi2, s3 RMS rec/meas {', '.join(f'{v:.2f}' for v in qr)}; 95 % coverage {np.mean(z <= 1.96):.3f}, "
          f"max |e|/SD {z.max():.2f}, share over 5 SD {np.mean(z > 5):.4f}")
    qz = np.concatenate([r["_qz"] for _, r in rows])
    qm = np.mean([r["q_cover95_meas"] for _, r in rows], axis=0)
    print(f"        phi1, phi2, s3 95 % coverage on reconstructed frames {', '.join(f'{v:.3f}' for v in np.mean(qz <= 1.96, axis=0))} "
          f"(measured frames {', '.join(f'{v:.3f}' for v in qm)}); max |e|/SD {', '.join(f'{v:.2f}' for v in qz.max(axis=0))}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--moving", type=int, default=8, help="seeds with a moving trocar (0: none)")
    ap.add_argument("--moving-mm", type=float, default=3.0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mocap-recon-") as tmp:
        rows = []
        for seed in range(args.seeds):
            root = Path(tmp) / f"s{seed}"
            s = make_trial(root, seed, args.duration)
            rows.append((seed, figures(s, root)))
            shutil.rmtree(root)
        if rows:
            report(rows, f"long occlusions, fixed trocar ({args.seeds} seeds, {args.duration:g} s at 100 Hz)")
        rows = []
        for seed in range(args.moving):
            root = Path(tmp) / f"m{seed}"
            s = make_trial(root, 100 + seed, args.duration, moving_m=1e-3 * args.moving_mm)
            rows.append((100 + seed, figures(s, root)))
            shutil.rmtree(root)
        if rows:
            report(rows, f"long occlusions, trocar moving by about {args.moving_mm:g} mm (0.18-0.33 Hz)")
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
