"""Digitisation speed at 1280 x 1024: camera frames per second beside the recording rate.

Run from the repository root: ``.venv/bin/python bench/digitize.py [--frames 150]``.
Renders a four-camera trial (two markers 0.15 m apart pivoting about a point, a static
reflection, noise) into FFV1 (lossless, the default codec) and raw 8-bit (``GREY``) videos,
then times, in camera frames per second:

* detection alone (:func:`mocap.detect.detect_blobs` on frames already in memory);
* decoding alone (OpenCV/FFmpeg, one thread);
* ``digitize_trial`` end to end (decode + detect + track + label + write), without and with
  the overlay pass;

and prints each beside the recording rate of four cameras at 100 Hz (400 camera frames per
second = real time), with the real-time factor.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

# bench/ holds scripts named like standard modules : keep it off the path.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))
sys.path.insert(0, str(_HERE.parent / "tests"))

from helpers import four_cameras  # noqa: E402
from mocap.camera.cameraset import CameraSet  # noqa: E402
from mocap.video.detect import detect_blobs  # noqa: E402
from mocap.pipeline.digitize import digitize_trial  # noqa: E402
from mocap.camera.dlt import project  # noqa: E402
from mocap.io.calibration import write_calibration_json  # noqa: E402
from mocap.io.video import open_video, write_video  # noqa: E402
from mocap.video.render import render_frames  # noqa: E402
from mocap.camera.triangulate import triangulate_dlt  # noqa: E402

RATE_HZ = 100.0
NAMES = ("cam1", "cam2", "cam3", "cam4")
SIZE = (1280, 1024)
REALTIME = RATE_HZ * len(NAMES)


def pivot_tool(T, pivot=(0.5, 0.5, 0.6)):
    t = np.arange(T) / RATE_HZ
    a1 = 0.35 * np.sin(2 * np.pi * 0.7 * t + 0.3)
    a2 = 0.35 * np.sin(2 * np.pi * 0.45 * t + 1.1)
    u = np.stack([np.sin(a2), -np.sin(a1) * np.cos(a2), np.cos(a1) * np.cos(a2)], -1)
    P = np.asarray(pivot)
    return np.stack([P + 0.30 * u, P + 0.15 * u], 1)


def line(what, fps):
    print(f"  {what:<44s} {fps:8.0f} camera frames/s   recording {REALTIME:.0f}/s   "
          f"x{fps / REALTIME:5.2f} real time")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per camera")
    args = ap.parse_args()
    T = args.frames
    dlt, *_ = four_cameras()
    uv = project(dlt, pivot_tool(T))                      # (C, T, 2, 2)
    print(f"digitisation bench: {len(NAMES)} cameras, {SIZE[0]} x {SIZE[1]} px, {T} frames each, "
          f"{os.cpu_count()} CPU(s); recording rate {len(NAMES)} x {RATE_HZ:g} Hz = {REALTIME:.0f} camera frames/s")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_calibration_json(root / "calib" / "calibration.json", CameraSet(NAMES, dlt).to_dict())
        t0 = time.perf_counter()
        frames0 = None
        for codec in ("FFV1", "GREY"):
            trial = root / f"trial_{codec}"
            for c, cam in enumerate(NAMES):
                frames = list(render_frames(uv[c], size=SIZE, radius_px=5.0, blur_sigma_px=1.2,
                                            reflection=[[200, 150, 6]], rng=c)) if frames0 is None or c else frames0
                if c == 0:
                    frames0 = frames
                write_video(trial / "video" / f"{cam}.avi", frames, fps=RATE_HZ, codec=codec)
            files = ", ".join(f'{c} = "video/{c}.avi"' for c in NAMES)
            (trial / "trial.toml").write_text(f'rate_hz = {RATE_HZ:g}\n[tool]\nmarker_spacing_m = 0.15\n'
                                              f'[video]\nfiles = {{ {files} }}\n')
        print(f"  (rendering and writing the test videos: {time.perf_counter() - t0:.1f} s)")

        # Detection alone.
        t0 = time.perf_counter()
        for f in frames0:
            detect_blobs(f)
        line("detect_blobs, frames in memory (1 thread)", len(frames0) / (time.perf_counter() - t0))
        for codec in ("FFV1", "GREY"):
            r = open_video(root / f"trial_{codec}" / "video" / "cam1.avi")
            t0 = time.perf_counter()
            n = sum(1 for _ in r)
            line(f"decode only, {codec} (1 thread)", n / (time.perf_counter() - t0))
        for codec in ("FFV1", "GREY"):
            for overlay in (False, True):
                trial = root / f"trial_{codec}"
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    t0 = time.perf_counter()
                    obs = digitize_trial(trial, overlay=overlay, overwrite=True)
                    dt = time.perf_counter() - t0
                line(f"digitize_trial, {codec}{' + overlay' if overlay else ''} "
                     f"({min(len(NAMES), os.cpu_count() or 1)} threads)", len(NAMES) * T / dt)
            err = np.linalg.norm(obs.uv - uv, axis=-1)
            x_v = triangulate_dlt(dlt, obs.uv).points_m
            x_t = triangulate_dlt(dlt, uv).points_m
            d = np.linalg.norm(x_v - x_t, axis=-1)
            print(f"    accuracy ({codec}): centroid error median {np.nanmedian(err):.3f} px, "
                  f"max {np.nanmax(err):.3f} px; "
                  f"seen {obs.seen.mean():.1%}; 3D vs true 2D median {np.nanmedian(d) * 1e3:.3f} mm, "
                  f"max {np.nanmax(d) * 1e3:.3f} mm")


if __name__ == "__main__":
    main()
