"""Test helpers built from first principles, independent of the code under test: small camera
rigs (K, R, C, not mocap.synth), smooth tracks, gap masks, a loop reference of the status rule,
and a plain C3D point reader."""

from __future__ import annotations

import numpy as np
import pytest

from mocap.camera.dlt import dlt_from_projection
from mocap.core.vocabulary import FILLED, MEASURED, MISSING

CUBE = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=float)


def look_at(center, target, up=(0.0, 0.0, 1.0)):
    """Rotation world -> camera for a camera at ``center`` looking at ``target`` (v down)."""
    z = np.asarray(target, float) - np.asarray(center, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def four_cameras(distance=4.2, height=2.0, focal=1500.0, target=(0.5, 0.5, 0.5), azimuths=(20, 110, 200, 290)):
    """(4, 11) DLT parameters, K, list of R, centres of a four-camera lab rig."""
    K = np.array([[focal, 0.0, 640.0], [0.0, focal, 512.0], [0.0, 0.0, 1.0]])
    dlts, Rs, Cs = [], [], []
    for az in azimuths:
        a = np.radians(az)
        C = np.array([target[0] + distance * np.cos(a), target[1] + distance * np.sin(a), height])
        R = look_at(C, target)
        P = K @ np.hstack([R, (-R @ C)[:, None]])
        dlts.append(dlt_from_projection(P))
        Rs.append(R)
        Cs.append(C)
    return np.array(dlts), K, Rs, np.array(Cs)


def rx(a):
    """Rotation about x by a (rad)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    """Rotation about y by a (rad)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
def small_cameras(W=320, H=256, focal=900.0, distance=4.2, height=2.0, target=(0.5, 0.5, 0.6),
                  azimuths=(20, 110, 200, 290)):
    """(4, 11) DLT of a four-camera rig imaging W x H frames (small frames keep tests fast)."""
    K = np.array([[focal, 0, W / 2], [0, focal, H / 2], [0, 0, 1.0]])
    out = []
    for az in azimuths:
        a = np.radians(az)
        C = np.array([target[0] + distance * np.cos(a), target[1] + distance * np.sin(a), height])
        R = look_at(C, target)
        out.append(dlt_from_projection(K @ np.hstack([R, (-R @ C)[:, None]])))
    return np.array(out)


def pivot_tool(T, rate=100.0, pivot=(0.5, 0.5, 0.6), d1=0.30, d2=0.15, seed=0):
    """(T, 2, 3) positions of T1 (proximal, higher) and T2, 0.15 m apart, pivoting about ``pivot``."""
    t = np.arange(T) / rate
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 2)
    a1 = 0.35 * np.sin(2 * np.pi * 0.7 * t + ph[0])
    a2 = 0.35 * np.sin(2 * np.pi * 0.45 * t + ph[1])
    u = np.stack([np.sin(a2), -np.sin(a1) * np.cos(a2), np.cos(a1) * np.cos(a2)], -1)
    P = np.asarray(pivot)
    return np.stack([P + d1 * u, P + d2 * u], 1)


# ----------------------------------------------------------------- signals (conditioning)
RATE = 100.0


def surgeon_tracks(T, M, *, rate=RATE, seed=0, fmax=2.0, speed_rms=0.1):
    """Smooth 3-D tracks (T, M, 3) in m: sums of 12 sinusoids 0.1-fmax Hz, 1/f amplitudes."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / rate
    out = np.empty((T, M, 3))
    for m in range(M):
        f = rng.uniform(0.1, fmax, (12, 3))
        ph = rng.uniform(0, 2 * np.pi, (12, 3))
        x = (np.sin(2 * np.pi * f * t[:, None, None] + ph) / f).sum(axis=1)
        v = (np.cos(2 * np.pi * f * t[:, None, None] + ph) * 2 * np.pi).sum(axis=1)
        out[:, m] = x * speed_rms / np.sqrt((v**2).sum(axis=1).mean())
    return out


def random_gap_mask(T, M, *, seed, min_len, max_len, min_sep=20, max_sep=60, margin=30):
    """(T, M) True = removed: interior gaps of min_len..max_len frames."""
    rng = np.random.default_rng(seed)
    mask = np.zeros((T, M), dtype=bool)
    for m in range(M):
        t = margin
        while t < T - margin - max_len:
            t += int(rng.integers(min_sep, max_sep))
            n = int(rng.integers(min_len, max_len + 1))
            mask[t : t + n, m] = True
            t += n
    return mask


def reference_status(valid, max_gap):
    """Loop reference of the status rule for a (T, C) validity array."""
    T, C = valid.shape
    out = np.where(valid, MEASURED, MISSING)
    for c in range(C):
        idx = np.flatnonzero(valid[:, c])
        for a, b in zip(idx[:-1], idx[1:]):
            if 1 < b - a <= max_gap + 1:
                out[a + 1 : b, c] = FILLED
    return out


def rms3(e):
    """3-D RMS of (N, 3) errors."""
    return float(np.sqrt(np.mean(np.sum(e**2, axis=-1))))


def read_c3d_points(path):
    """(T, M, 3) points in metres from a C3D; residual < 0 or NaN -> NaN."""
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d(str(path))
    pts = c["data"]["points"][:3].transpose(2, 1, 0).astype(float)
    res = c["data"]["meta_points"]["residuals"][0].T
    pts[(res < 0) | np.isnan(res)] = np.nan
    unit = c["parameters"]["POINT"]["UNITS"]["value"][0].strip()
    scale = {"m": 1.0, "mm": 1e-3, "cm": 1e-2}[unit]
    rate = float(c["parameters"]["POINT"]["RATE"]["value"][0])
    labels = [s.strip() for s in c["parameters"]["POINT"]["LABELS"]["value"]]
    return pts * scale, rate, labels


# ----------------------------------------------------------------- tool shafts (robot)
def random_rotation(seed):
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def tilt_directions(tx, ty, *, axis=np.array([0.0, 0.0, -1.0])):
    """Unit directions tilted by angles tx, ty (rad) on two axes about ``axis``."""
    axis = axis / np.linalg.norm(axis)
    e1 = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(axis, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    u = axis + np.tan(tx)[:, None] * e1 + np.tan(ty)[:, None] * e2
    return u / np.linalg.norm(u, axis=1)[:, None]


def two_marker_shafts(C, u, *, d_c, delta):
    """Markers on lines through C: centroid at distance d_c from C, separation delta."""
    m1 = C - (d_c + delta / 2) * u
    m2 = C - (d_c - delta / 2) * u
    return np.stack([m1, m2], axis=1)


C_LAB = np.array([0.41, -0.27, 1.13])


# ----------------------------------------------------------------- pipelines, sessions, the CLI
#: The stages that triangulate and condition a trial, in pipeline order (no RCM, no export).
CONDITIONING_STAGES = ("triangulate", "fill", "lowpass", "derivatives", "write_kinematics")


def pipeline_toml(name, *stages):
    """Text of a pipeline file ``name`` running ``stages`` in order.

    Each stage is a stage name or ``(name, {parameter: value})``; values (numbers, booleans,
    strings, lists of strings) are written as JSON, which TOML reads the same. A stage's
    first line is ``stage = "<name>"``.
    """
    import json

    lines = [f"name = {json.dumps(name)}"]
    for stage in stages:
        stage, params = (stage, {}) if isinstance(stage, str) else stage
        lines += ["[[stages]]", f"stage = {json.dumps(stage)}"]
        lines += [f"{key} = {json.dumps(value)}" for key, value in params.items()]
    return "\n".join(lines) + "\n"


def make_calibrated_session(root, *, seed, duration_s=20.0, **kw):
    """Synthetic session (``mocap.synth.make_session(seed=, duration_s=, **kw)``) written to
    ``root`` and calibrated; returns the SyntheticSession."""
    from pathlib import Path

    from mocap.pipeline.steps_camera import calibrate_folder
    from mocap.synth.lab import make_session
    from mocap.synth.session import write_session

    session = make_session(seed=seed, duration_s=duration_s, **kw)
    write_session(session, root, overwrite=True)
    calibrate_folder(Path(root) / "calib")
    return session


def copy_trial_to(session, root, name="trial_01"):
    """Copy trial ``name`` of the session folder ``session`` (without its out/) into ``root``,
    with calib/ and session.toml beside it (copied once); returns the copied trial folder."""
    import shutil
    from pathlib import Path

    session, root = Path(session), Path(root)
    if not (root / "calib").exists():
        shutil.copytree(session / "calib", root / "calib")
        if (session / "session.toml").is_file():
            shutil.copy2(session / "session.toml", root / "session.toml")
    shutil.copytree(session / name, root / name, ignore=shutil.ignore_patterns("out"))
    return root / name


def run_ok(pipeline, trial, **kw):
    """``run_trial(load_pipeline(pipeline), trial, **kw)``, asserting that the trial ran (status ok)."""
    from mocap.pipeline.runner import load_pipeline, run_trial

    res = run_trial(load_pipeline(pipeline), trial, **kw)
    assert res.status == "ok", res.reason
    return res


def invoke(args):
    """``mocap ARGS`` in this process (typer's CliRunner); the result has exit_code, stdout, stderr."""
    from typer.testing import CliRunner

    from mocap.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def mocap_argv(*args):
    """Command line of ``mocap ARGS`` in a fresh interpreter (for subprocess), as a user runs it."""
    import sys

    return [sys.executable, "-m", "mocap.cli", *map(str, args)]


def run_bias_session(root, *, seed, px, duration_s=20.0):
    """A calibrated synthetic session (tremor off) through triangulate -> ... -> rcm -> metrics:
    (TrialResult, metrics.json as a dict, the true tip (T, 3) m, NaN where the pipeline's tip
    is not valid). Shared by tests/pipeline/test_metrics_bias_corrected.py and bench/metric_bias.py."""
    import json
    import warnings
    from pathlib import Path

    import pandas as pd

    from mocap.pipeline.runner import load_pipeline, run_trial

    root = Path(root)
    make_calibrated_session(root, seed=seed, duration_s=duration_s, pixel_noise_px=px, tremor_scale=0.0)
    pipe = root / "p.toml"
    pipe.write_text(pipeline_toml("bias", *CONDITIONING_STAGES, ("rcm", {"robot": ""}),
                                  ("export", {"formats": ["csv"]}), "metrics"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = run_trial(load_pipeline(pipe), root / "trial_01", force=True)
    if result.status != "ok":
        return result, None, None
    out = root / "trial_01" / "out"
    tip = ["tip_x_m", "tip_y_m", "tip_z_m"]
    ok = np.isfinite(pd.read_csv(out / "joints.csv")[tip].to_numpy()).all(axis=1)
    truth = np.where(ok[:, None], pd.read_csv(root / "truth" / "joints.csv")[tip].to_numpy(), np.nan)
    return result, json.loads((out / "metrics.json").read_text()), truth
