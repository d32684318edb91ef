"""Write the fuzzers' seed corpus (tests/fuzz/): one small valid file per input format.

Run from the repository root (``python tests/data/fuzz_corpus/make_corpus.py``); the files
are committed, so the tests do not need to run it. Every file is written by mocap's own
writers where it has one (``write_points2d``, ``write_object``, ``write_markers3d``,
``write_c3d``, ``write_trc``, ``CameraSet.save``, ``write_dltdv_coefficients``, the
``trial.toml`` / ``session.toml`` text of ``mocap.synth``), else by this script in the
layout docs/formats.md gives (``xypts.csv``, the fuller ``trial_full.toml``) or byte by
byte from the C3D spec (tests/io/c3d_bytes.py: integer storage with analog words, DEC and
MIPS processors). README.md lists each file and where it comes from. Fixed numbers, no
randomness beyond a seeded generator, so a rerun gives the same values.
"""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "io"))

from c3d_bytes import DEC, INTEL, MIPS, build_c3d  # noqa: E402

from mocap.camera.cameraset import CameraSet  # noqa: E402
from mocap.camera.dlt import dlt_from_projection  # noqa: E402
from mocap.core.types import Markers3D, Observations2D  # noqa: E402
from mocap.io.atomic import write_text_atomic  # noqa: E402
from mocap.io.c3d import write_c3d  # noqa: E402
from mocap.io.calibration import write_dltdv_coefficients, write_object  # noqa: E402
from mocap.io.markers3d import write_markers3d  # noqa: E402
from mocap.io.opensim import write_trc  # noqa: E402
from mocap.io.points2d import write_points2d  # noqa: E402
from mocap.synth.session import session_toml, trial_toml  # noqa: E402

T, M, C = 12, 3, 2
RATE = 100.0


def cameras() -> CameraSet:
    """Two pinhole cameras 2 m from the origin, 0.5 m apart (640 x 480 px)."""
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    P = [K @ np.hstack([np.eye(3), [[dx], [0.0], [2.0]]]) for dx in (0.25, -0.25)]
    return CameraSet(("cam1", "cam2"), np.stack([dlt_from_projection(p) for p in P]))


def trajectory(rng) -> np.ndarray:
    """(T, M, 3) metres: three markers along a shaft that swings a little."""
    t = np.arange(T) / RATE
    along = np.array([0.0, 0.05, 0.10])
    base = np.stack([0.02 * np.sin(2 * np.pi * t), 0.01 * np.cos(2 * np.pi * t), 0.1 + 0.0 * t], axis=1)
    pts = base[:, None, :] + along[None, :, None] * np.array([0.2, 0.3, 0.93])
    return pts + rng.normal(0.0, 1e-4, pts.shape)


def main() -> None:
    rng = np.random.default_rng(27)
    cams = cameras()
    pts = trajectory(rng)
    names = ("T1", "T2", "tip ref")         # a name with a space, as Vicon labels have
    frames = np.arange(T)

    # 2D: project, hide a few observations
    uv = cams.project(pts.reshape(-1, 3)).reshape(C, T, M, 2)
    uv[0, 3, 1] = np.nan
    uv[1, 7:9, 2] = np.nan
    obs = Observations2D(cams.names, names, frames, uv)
    write_points2d(obs, HERE / "points2d.csv")
    cols = {}
    for m in range(M):
        for c in range(C):
            cols[f"pt{m + 1}_cam{c + 1}_X"] = uv[c, :, m, 0]
            cols[f"pt{m + 1}_cam{c + 1}_Y"] = 480.0 - uv[c, :, m, 1]   # DLTdv's lower-left origin
    import pandas as pd

    text = pd.DataFrame(cols).to_csv(index=False, float_format="%.4f", na_rep="NaN", lineterminator="\n")
    write_text_atomic(HERE / "xypts.csv", text)

    # calibration
    cube = np.array([[x, y, z] for x in (0.0, 0.5) for y in (0.0, 0.5) for z in (0.0, 0.5)])
    write_object(HERE / "object.csv", [f"P{i}" for i in range(1, 9)], cube)
    write_text_atomic(HERE / "object_mm.csv", "marker,x_mm,y_mm,z_mm\n"
                      + "".join(f"P{i},{p[0] * 1e3:g},{p[1] * 1e3:g},{p[2] * 1e3:g}\n"
                                for i, p in enumerate(cube, start=1)))
    cams.save(HERE / "calibration.json", reprojection_rms_px=0.31)
    write_dltdv_coefficients(HERE / "coefs.csv", cams.dlt)

    # 3D
    pts3 = pts.copy()
    pts3[4:6, 1] = np.nan
    res = np.where(np.isfinite(pts3[..., 0]), 0.2, np.nan)
    ncam = np.where(np.isfinite(pts3[..., 0]), 2, 0).astype(np.int64)
    m3d = Markers3D(frames, frames / RATE, names, pts3, res, ncam)
    write_markers3d(HERE / "markers3d.csv", m3d)
    sd = np.where(np.isfinite(pts3), 2e-4, np.nan)
    cov = np.zeros((T, M, 3, 3))
    cov[..., [0, 1, 2], [0, 1, 2]] = sd ** 2
    write_markers3d(HERE / "markers3d_sd.csv", Markers3D(frames, frames / RATE, names, pts3, res, ncam,
                                                         covariance_m2=cov))
    write_c3d(HERE / "markers3d.c3d", m3d, rate_hz=RATE)
    write_trc(HERE / "markers3d.trc", m3d, rate_hz=RATE)
    mm = np.nan_to_num(pts3 * 1e3)
    words = np.where(np.isfinite(pts3[..., 0]), (0b110 << 8) | 3, -1)
    analog = rng.integers(-2000, 2000, (T, 4))
    build_c3d(HERE / "int_analog.c3d", processor=INTEL, scale=0.1, xyz=mm, words=words, analog=analog,
              labels=list(names), rate=RATE)
    build_c3d(HERE / "dec.c3d", processor=DEC, scale=-0.1, xyz=mm, words=words, labels=list(names), rate=RATE)
    build_c3d(HERE / "mips_analog.c3d", processor=MIPS, scale=-0.1, xyz=mm, words=words, analog=analog,
              labels=list(names), rate=RATE, analog_rate=2 * RATE, header_analog_words=4, analog_used=2)

    # settings
    trial = SimpleNamespace(rate_hz=RATE, tool=SimpleNamespace(tool_markers=("T1", "T2"), tip_offset_m=0.25))
    write_text_atomic(HERE / "trial.toml", trial_toml(trial, seed=27))
    session = SimpleNamespace(frame_rotation=[[1, 0, 0], [0, -1, 0], [0, 0, -1]], seed=27)
    write_text_atomic(HERE / "session.toml", session_toml(session))
    write_text_atomic(HERE / "trial_full.toml", TRIAL_FULL)


#: Every table of trial.toml (docs/formats.md, "trial.toml"), each with a valid value.
TRIAL_FULL = """\
rate_hz = 120
calibration = "../calib/calibration.json"

[tool]
markers = ["T1", "T2", "T3"]
tip_offset_m = 0.3
marker_spacing_m = 0.05

[rcm]
trocar_m = [0.1, 0.2, 0.3]
frame_rotation = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]

[gaps]
max_gap_s = 0.25

[lowpass]
cutoff_hz = "auto"
order = 2

[dltdv]
markers = ["T1", "T2", "T3"]
cameras = ["left", "right"]
image_height_px = 1080

[video]
files = { cam1 = "cam1.avi", cam2 = "cam2.avi" }
threshold = 200
reflection_mask = true

[sar]
length_m = 0.4
mass_kg = 0.2

[dynamics]
mode = "decoupled"
method = "servo"

[metrics]
idle_threshold_m_s = 0.01
"""


if __name__ == "__main__":
    main()
