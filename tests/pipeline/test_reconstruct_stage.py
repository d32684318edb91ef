"""The reconstruct stage in the pipeline (issue 29): long occlusions, status, off switch, no change."""

import json
import shutil
import warnings
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from mocap.pipeline.runner import load_pipeline, run_trial
from helpers import pipeline_toml

AFTER = ("fill", "lowpass", "derivatives", "write_kinematics", "shaft_check", ("rcm", {"robot": ""}),
         ("export", {"formats": ["csv", "mat"]}), ("export_markers", {"formats": ["c3d", "trc"]}), "metrics")


def _write(session, root):
    from mocap.pipeline.steps_camera import calibrate_folder
    from mocap.synth.session import write_session

    write_session(session, root, overwrite=True)
    calibrate_folder(root / "calib")
    return root / "trial_01"


def _run(trial, stages, name):
    pipe = trial.parent / f"{name}.toml"
    pipe.write_text(pipeline_toml(name, *stages))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_trial(load_pipeline(pipe), trial, force=True)
    assert res.status == "ok", res.reason
    out = trial / "out"
    keep = trial.parent / f"out_{name}"
    shutil.rmtree(keep, ignore_errors=True)
    shutil.copytree(out, keep)
    return keep


@pytest.fixture(scope="module")
def occluded(tmp_path_factory):
    from mocap.synth.lab import make_session
    from mocap.synth.long_occlusions import with_long_occlusions

    root = tmp_path_factory.mktemp("recon")
    session = with_long_occlusions(make_session(seed=4, duration_s=12.0), seed=4)
    trial = _write(session, root)
    on = _run(trial, ("triangulate", "reconstruct", *AFTER), "on")
    off = _run(trial, ("triangulate", ("reconstruct", {"enabled": False}), *AFTER), "off")
    return session, on, off


def _grid(k, markers, cols):
    return np.stack([k[k.marker == m][cols].to_numpy(float) for m in markers], axis=1)


def test_long_occlusions_give_joints_where_two_observations_exist(occluded):
    session, on, off = occluded
    trial = session.trials[0]
    two = np.isfinite(trial.uv_px).all(axis=-1).sum(axis=(0, 2)) >= 2
    cols = ["phi1_rad", "phi2_rad", "s3_m"]
    j_on, j_off = pd.read_csv(on / "joints.csv"), pd.read_csv(off / "joints.csv")
    has_on = np.isfinite(j_on[cols].to_numpy(float)).all(axis=1)
    has_off = np.isfinite(j_off[cols].to_numpy(float)).all(axis=1)
    assert has_on[two].mean() >= 0.98
    assert has_off[two].mean() < 0.9                   # the occlusions do cost frames without the stage
    assert "reconstructed" in set(j_on.status) and "reconstructed" not in set(j_off.status)


def test_reconstructed_samples_have_their_status_sd_and_fit_the_truth(occluded):
    session, on, off = occluded
    trial = session.trials[0]
    markers = list(trial.markers)
    k = pd.read_csv(on / "kinematics.csv")
    st = np.stack([k[k.marker == m].status.to_numpy() for m in markers], axis=1)
    rec = st == "reconstructed"
    assert rec.sum() > 0.1 * rec.size
    truth = trial.tool.positions_m[:, :len(markers)]
    raw = _grid(k, markers, ["x_filled_m", "y_filled_m", "z_filled_m"])
    pos = _grid(k, markers, ["x_m", "y_m", "z_m"])
    sd = _grid(k, markers, ["x_sd_m", "y_sd_m", "z_sd_m"])
    assert np.isfinite(raw[rec]).all() and np.isfinite(sd[rec]).all()
    z = (np.abs(pos - truth) / sd)[rec & np.isfinite(pos).all(-1)]
    assert z.max() < 5.0 and 0.85 <= np.mean(z <= 1.96) <= 0.995
    e_rec = np.sqrt(np.mean(np.sum((raw - truth)[rec] ** 2, axis=-1)))
    e_meas = np.sqrt(np.mean(np.sum((raw - truth)[st == "measured"] ** 2, axis=-1)))
    assert e_rec < 3.5 * e_meas
    # never mixed with measured: every measured sample of the run with the stage is measured without it
    k_off = pd.read_csv(off / "kinematics.csv")
    st_off = np.stack([k_off[k_off.marker == m].status.to_numpy() for m in markers], axis=1)
    assert ((st == "measured") == (st_off == "measured")).all()
    assert not ((st_off == "missing") & (st == "measured")).any()
    # the triangulated file is the triangulation's alone
    assert (on / "markers3d.csv").read_bytes() == (off / "markers3d.csv").read_bytes()


def test_quality_counts_residuals_and_c3d_word(occluded):
    from mocap.io.c3d import read_c3d
    from mocap.core.vocabulary import FILLED

    session, on, _ = occluded
    markers = list(session.trials[0].markers)
    q = json.loads((on / "quality.json").read_text())["reconstruction"]
    k = pd.read_csv(on / "kinematics.csv")
    for m in markers:
        assert q["markers"][m]["n_reconstructed"] == int(((k.marker == m) & (k.status == "reconstructed")).sum())
        assert q["markers"][m]["n_one_camera"] + q["markers"][m]["n_unseen"] == q["markers"][m]["n_reconstructed"]
    assert q["n_frames_reconstructed"] + q["n_frames_dropped"] == q["n_frames_attempted"]
    assert 0.2 < q["residual_px"]["rms"] < 1.5            # pixel noise 0.5 px
    assert q["offsets_m"][markers[-1]] == pytest.approx(session.trials[0].tool.marker_spacing_m, abs=1e-3)
    assert q["miss_sd_m"] < 1e-3                          # a fixed trocar: the prior stays near its floor
    # C3D: a reconstructed sample is written as a fill (word 0: no camera, no residual)
    c = read_c3d(on / "kinematics.c3d")
    st = np.stack([k[k.marker == m].status.to_numpy() for m in markers], axis=1)
    cols = [list(c.markers3d.markers).index(m) for m in markers]
    assert (c.status[:, cols][st == "reconstructed"] == FILLED).all()


def test_kinematics_round_trip_keeps_the_status(occluded):
    from mocap.core.vocabulary import RECONSTRUCTED
    from mocap.io.kinematics import read_kinematics

    _, on, _ = occluded
    k = read_kinematics(on / "kinematics.csv")
    df = pd.read_csv(on / "kinematics.csv")
    assert (k.status == RECONSTRUCTED).sum() == (df.status == "reconstructed").sum() > 0


def test_nothing_to_reconstruct_leaves_every_output_unchanged(tmp_path):
    """Gaps where no camera sees the tool (filled when short, missing when long) and nothing
    else: the stage has nothing to do, and the outputs are byte for byte those of a pipeline
    without it."""
    from mocap.synth.lab import make_session

    s = make_session(seed=7, duration_s=6.0, gap_rate=0.0, n_short_windows=0, n_long_windows=0)
    t = s.trials[0]
    uv = np.array(t.uv_px, copy=True)
    uv[:, 150:160] = np.nan                 # 0.1 s: filled
    uv[:, 300:360] = np.nan                 # 0.6 s: missing
    s = replace(s, trials=(replace(t, uv_px=uv, visible=np.isfinite(uv).all(-1)),))
    trial = _write(s, tmp_path)
    with_stage = _run(trial, ("triangulate", "reconstruct", *AFTER), "with")
    without = _run(trial, ("triangulate", *AFTER), "without")
    files = sorted(p.name for p in with_stage.iterdir() if p.is_file())
    assert files == sorted(p.name for p in without.iterdir() if p.is_file())
    for name in files:
        if name != "quality.json":
            a, b = (with_stage / name).read_bytes(), (without / name).read_bytes()
            if name.endswith(".mat"):      # scipy's MAT header text holds the time of writing
                a, b = a[128:], b[128:]
            assert a == b, name
    qa, qb = (json.loads((d / "quality.json").read_text()) for d in (with_stage, without))
    for key in ("parameters", "pipeline", "fingerprint"):   # the stage list and its timings
        qa.pop(key), qb.pop(key)
    assert "reconstruction" not in qa and qa == qb
    k = pd.read_csv(with_stage / "kinematics.csv")
    assert {"filled", "missing"} <= set(k.status) and "reconstructed" not in set(k.status)


def test_cross_covariance_filter_agrees_with_scipy():
    """The reconstructed poses' cross-covariances through h² (steps_uncertainty): few frames
    (one pass per tap) and many (FFT) against scipy's convolution of the dense series."""
    from scipy.signal import fftconvolve

    from mocap.pipeline.steps_uncertainty import _convolve_sparse

    rng = np.random.default_rng(0)
    T, h2 = 3000, rng.random(133)
    for n in (50, 2900):
        f = np.sort(rng.choice(T, n, replace=False))
        v = rng.normal(size=(n, 2, 2, 3, 3))
        dense = np.zeros((T, 2, 2, 3, 3))
        dense[f] = v
        ref = fftconvolve(dense.reshape(T, -1), h2[:, None], mode="same", axes=0).reshape(dense.shape)
        np.testing.assert_allclose(_convolve_sparse(f, v, h2, T), ref, atol=1e-12)
