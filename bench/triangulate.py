"""Triangulation speed: the vectorised solve against a per-point numpy.linalg.lstsq loop.

Run from the repository root: ``.venv/bin/python bench/triangulate.py [--points 100000,1000000]``.
Prints points per second for 10⁵ and 10⁶ points (or the ``--points`` sizes) seen by four cameras (some by three or two), the
loop's rate in the same run (on a sample, extrapolated), their ratio, and the time of
``mocap triangulate`` on a 10-minute 100 Hz trial split into reading, solving and writing.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bench.timing import best_of  # noqa: E402
from helpers import four_cameras  # noqa: E402
from mocap.camera.dlt import project  # noqa: E402
from mocap.camera.triangulate import triangulate_dlt  # noqa: E402


def lstsq_loop(dlt, uv):
    out = np.full((uv.shape[1], 3), np.nan)
    for n in range(uv.shape[1]):
        rows, rhs = [], []
        for c in range(len(dlt)):
            u, v = uv[c, n]
            if u != u:
                continue
            L = dlt[c]
            rows += [[L[0] - L[8] * u, L[1] - L[9] * u, L[2] - L[10] * u],
                     [L[4] - L[8] * v, L[5] - L[9] * v, L[6] - L[10] * v]]
            rhs += [u - L[3], v - L[7]]
        if len(rows) >= 4:
            out[n] = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    return out


def main(argv=None):
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", default="100000,1000000", help="comma-separated numbers of points")
    sizes = [int(n) for n in ap.parse_args(argv).points.split(",")]
    rng = np.random.default_rng(0)
    dlt, *_ = four_cameras()
    for n in sizes:
        loop_n = min(n, 20_000)
        X = rng.uniform(0, 1, (n, 3))
        uv = project(dlt, X) + rng.normal(0, 0.5, (4, n, 2))
        uv[rng.random((4, n)) < 0.1] = np.nan
        t_plain = best_of(lambda: triangulate_dlt(dlt, uv, weighting="none"))
        t_depth = best_of(lambda: triangulate_dlt(dlt, uv))
        t_loop = best_of(lambda: lstsq_loop(dlt, uv[:, :loop_n]), repeat=1) * n / loop_n
        print(f"{n:>9,d} points, 4 cameras: vectorised {n / t_plain / 1e6:6.2f} M points/s "
              f"(depth-weighted, 3 solves: {n / t_depth / 1e6:5.2f} M/s); "
              f"lstsq loop {n / t_loop / 1e3:6.1f} k points/s; ratio {t_loop / t_plain:6.0f}x "
              f"({t_loop / t_depth:5.0f}x weighted)")
    trial_timing()


def trial_timing():
    """`mocap triangulate` on 60,000 frames x 2 markers x 4 cameras: where the time goes."""
    from mocap.camera.cameraset import CameraSet
    from mocap.io.calibration import write_calibration_json
    from mocap.io.markers3d import Markers3D, write_markers3d
    from mocap.io.points2d import read_points2d, write_points2d
    from mocap.core.types import Observations2D

    rng = np.random.default_rng(1)
    dlt, *_ = four_cameras()
    T, M = 60_000, 2
    t = np.arange(T) / 100.0
    X = np.stack([0.5 + 0.2 * np.sin(t[:, None] + [0, 1]), 0.5 + 0.2 * np.cos(t[:, None] + [0, 1]),
                  0.8 + 0.1 * np.sin(0.3 * t[:, None] + [0, 2])], axis=-1)
    uv = project(dlt, X) + rng.normal(0, 0.5, (4, T, M, 2))
    uv[rng.random((4, T, M)) < 0.03] = np.nan
    with tempfile.TemporaryDirectory() as tmp:
        trial = Path(tmp) / "trial"
        trial.mkdir()
        (Path(tmp) / "calib").mkdir()
        cams = CameraSet(("cam1", "cam2", "cam3", "cam4"), dlt)
        write_calibration_json(Path(tmp) / "calib" / "calibration.json", cams.to_dict())
        write_points2d(Observations2D(cams.names, ("T1", "T2"), np.arange(T), uv), trial / "points2d.csv")
        t0 = time.perf_counter()
        obs = read_points2d(trial / "points2d.csv", require_frame=True)
        t1 = time.perf_counter()
        tri = triangulate_dlt(dlt, obs.uv)
        t2 = time.perf_counter()
        write_markers3d(trial / "out" / "markers3d.csv",
                        Markers3D(obs.frames, obs.frames / 100.0, obs.markers, tri.points_m, tri.residual_px,
                                  tri.n_cameras))
        t3 = time.perf_counter()
        import subprocess

        exe = Path(sys.executable).with_name("mocap")
        t4 = time.perf_counter()
        subprocess.run([str(exe), "triangulate", str(trial)], check=True, capture_output=True)
        t5 = time.perf_counter()
    print(f"10-minute trial (60,000 frames x 2 markers x 4 cameras, {int(np.isfinite(uv[..., 0]).sum()):,} "
          f"observations): read {t1 - t0:.2f} s, solve {t2 - t1:.2f} s, write {t3 - t2:.2f} s; "
          f"whole `mocap triangulate` command {t5 - t4:.2f} s")


if __name__ == "__main__":
    main()
