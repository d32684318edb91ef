"""Wand bundle adjustment: refinement time and the accuracy table.

Run from the repository root: ``.venv/bin/python bench/calibrate.py [--seeds 1,2,3] [--no-timing]``.

* Timing: a 60 s, 100 Hz synthetic trial (4 cameras x 2 markers); the wand refinement with
  each model (wall and CPU seconds), against the cube-only calibration with its leave-one-out
  error measured in the same run (the baseline), target <= 30 s.
* Accuracy: per seed and distortion level (none, mild k1 = -0.1, strong k1 = +0.5), the tool
  markers' 3D RMS error (mm) of a 20 s trial triangulated with the cube-only DLT, the
  wand-refined DLT, the wand-refined Brown model and the true cameras; and the same after the
  best similarity onto the truth ("shape": the part the lab frame, fixed by the cube's 8
  corners, does not explain).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

# bench/ scripts must not shadow modules when run as scripts: drop bench/ from sys.path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mocap.camera.bundle import Wand, bundle_adjust  # noqa: E402
from mocap.camera.calibration import calibrate_cameras  # noqa: E402
from mocap.camera.cameraset import CameraSet  # noqa: E402
from mocap.camera.distortion import BrownCamera  # noqa: E402
from mocap.synth import make_session  # noqa: E402

LEVELS = {"none": 0.0, "mild": -0.1, "strong": 0.5}


def true_cameras(s):
    c = s.cameras
    return CameraSet.from_models(c.names, [BrownCamera(c.K[i], [c.k1, c.k2, 0, 0, 0], c.R[i], c.t_m[i])
                                           for i in range(c.n_cameras)])


def errors_mm(cams, trial):
    """(raw RMS, RMS after the best similarity onto the truth), mm."""
    X = cams.triangulate(trial.uv_px).points_m.reshape(-1, 3)
    Y = trial.tool.positions_m[:, :2].reshape(-1, 3)
    ok = np.isfinite(X).all(axis=1)
    X, Y = X[ok], Y[ok]
    raw = np.sqrt(np.mean(np.sum((X - Y) ** 2, axis=1)))
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    U, S, Vt = np.linalg.svd((Y - my).T @ (X - mx))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    s = np.trace(np.diag(S) @ D) / np.sum((X - mx) ** 2)
    Z = s * (X - mx) @ (U @ D @ Vt).T + my
    return 1e3 * raw, 1e3 * np.sqrt(np.mean(np.sum((Z - Y) ** 2, axis=1)))


def cube(s, loo=False):
    return calibrate_cameras(s.object_points_m, s.calib_uv_px, camera_names=s.cameras.names,
                             marker_names=s.object_names, leave_one_out=loo)


def timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def timing():
    s = make_session(seed=1, duration_s=60.0)
    trial = s.trials[0]
    print(f"timing: 4 cameras x 2 markers x {trial.n_frames} frames (60 s at 100 Hz)")
    base, bw, bc = timed(lambda: cube(s, loo=True))
    print(f"  baseline, cube-only DLT with leave-one-out: {bw:.3f} s wall, {bc:.3f} s CPU")
    for model in ("dlt", "brown"):
        res, w, c = timed(lambda: bundle_adjust(base.cameras, s.object_points_m, s.calib_uv_px,
                                                [Wand(trial.name, trial.uv_px)], model=model))
        print(f"  wand {model:5s}: {w:6.2f} s wall, {c:6.2f} s CPU ({c / bc:.0f} x baseline CPU), "
              f"{res.extra['n_frames']} frames, {res.nfev} evaluations; target <= 30 s: "
              f"{'met' if w <= 30 else 'MISSED'}")
    res, w, c = timed(lambda: bundle_adjust(base.cameras, s.object_points_m, s.calib_uv_px,
                                            [Wand(trial.name, trial.uv_px)], model="brown", leave_one_out=True))
    print(f"  wand brown with leave-one-out: {w:6.2f} s wall, {c:6.2f} s CPU")


def accuracy(seeds):
    head = (f"{'seed':>4} {'distortion':>10} | {'cube DLT':>13} | {'wand DLT':>13} | {'wand brown':>13} | "
            f"{'true':>13} | ratios to true: cube, wand DLT, wand brown")
    print("\naccuracy: tool markers 3D RMS error, mm, raw / shape (after the best similarity)")
    print(head)
    rows = []
    for seed in seeds:
        for level, k1 in LEVELS.items():
            s = make_session(seed=seed, duration_s=20.0, distortion_k1=k1)
            trial = s.trials[0]
            c0 = cube(s).cameras
            wand = [Wand(trial.name, trial.uv_px)]
            e = [errors_mm(c0, trial)]
            for model in ("dlt", "brown"):
                e.append(errors_mm(bundle_adjust(c0, s.object_points_m, s.calib_uv_px, wand, model=model).cameras,
                                   trial))
            e.append(errors_mm(true_cameras(s), trial))
            t = e[-1][0]
            cells = " | ".join(f"{r:6.3f}/{sh:6.3f}" for r, sh in e)
            print(f"{seed:>4} {level + f' {k1:+.1f}':>10} | {cells} | "
                  f"{e[0][0] / t:.3f}, {e[1][0] / t:.3f}, {e[2][0] / t:.3f}", flush=True)
            rows.append(e)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1", help="comma-separated session seeds (default 1)")
    ap.add_argument("--no-timing", action="store_true")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    if not args.no_timing:
        timing()
    accuracy([int(x) for x in args.seeds.split(",")])


if __name__ == "__main__":
    main()
