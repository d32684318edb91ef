"""One RCM frame per session: every trial of a synthetic session gets the frame of its truth,
and the joints agree with the truth as well as a trial whose frame is given (docs/formats.md)."""

import json
import shutil

import numpy as np
import pandas as pd
import pytest
from helpers import make_calibrated_session

from mocap.pipeline.runner import load_pipeline, run_trial
from mocap.robot import rcm_frame_spread

PIPELINE = """name = "frame-check"
[[stages]]
stage = "triangulate"
[[stages]]
stage = "fill"
[[stages]]
stage = "lowpass"
[[stages]]
stage = "derivatives"
[[stages]]
stage = "rcm"
frame = "{frame}"
[[stages]]
stage = "export"
formats = ["csv"]
"""
JOINTS = ("phi1_rad", "phi2_rad", "s3_m")


def _pipeline(tmp_path, frame="auto"):
    path = tmp_path / f"frame-{frame}.toml"
    path.write_text(PIPELINE.format(frame=frame))
    return load_pipeline(path)


def _run(pipeline, trial):
    res = run_trial(pipeline, trial, force=True)
    assert res.status == "ok", res.reason
    q = json.loads((trial / "out" / "quality.json").read_text())
    return q, pd.read_csv(trial / "out" / "joints.csv")


def _rms(j, truth_q):
    ok = (j.status == "measured").to_numpy()
    return np.array([np.sqrt(np.mean((j[c].to_numpy()[ok] - truth_q[ok, i]) ** 2)) for i, c in enumerate(JOINTS)])


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 4, 11])
def test_every_trial_gets_the_session_frame_and_the_truth(tmp_path, seed):
    lab = make_calibrated_session(tmp_path / "s", seed=seed, duration_s=4.0, n_trials=2)
    pipe = _pipeline(tmp_path)
    frames = []
    for tr in lab.trials:
        trial = tmp_path / "s" / tr.name
        u = np.diff(tr.tool.positions_m[:, :2], axis=1)[:, 0]
        assert rcm_frame_spread(u)["tilt_deg"] < 20           # mean shaft near vertical
        q, j = _run(pipe, trial)
        assert q["rcm"]["frame_source"] == "session"
        R = np.array(q["rcm"]["frame_rotation"])
        frames.append(R)
        np.testing.assert_array_equal(R, lab.frame_rotation)
        out_of_box = _rms(j, lab.truth_joints(tr)[0])        # truth/joints.csv's frame
        tj = pd.read_csv(tmp_path / "s" / ("truth" if tr.name == "trial_01" else f"truth/{tr.name}") / "joints.csv")
        np.testing.assert_allclose(tj[list(JOINTS)].to_numpy(), lab.truth_joints(tr)[0], atol=1e-8)
        # the noise-only figure: the same trial given the frame its motion was drawn in
        (trial / "trial.toml").write_text((trial / "trial.toml").read_text().replace(
            "[rcm]\n", f"[rcm]\nframe_rotation = {tr.tool.R_lab_rcm.tolist()}\n"))
        q2, j2 = _run(pipe, trial)
        assert q2["rcm"]["frame_source"] == "trial"
        given = _rms(j2, tr.tool.joints)
        assert np.all(out_of_box <= 3 * given), (out_of_box, given)
        assert np.all(out_of_box[:2] < 0.02)
    assert all(np.array_equal(frames[0], R) for R in frames)


@pytest.mark.slow
def test_default_and_data_frames_in_a_run(tmp_path):
    lab = make_calibrated_session(tmp_path / "s", seed=2, duration_s=4.0, n_trials=1)
    trial = tmp_path / "s" / "trial_01"
    (tmp_path / "s" / "session.toml").unlink()
    q, j = _run(_pipeline(tmp_path), trial)
    assert q["rcm"]["frame_source"] == "default"               # the same frame the truth uses
    np.testing.assert_array_equal(q["rcm"]["frame_rotation"], lab.frame_rotation)
    assert np.all(_rms(j, lab.truth_joints("trial_01")[0])[:2] < 0.02)
    q, j = _run(_pipeline(tmp_path, "data"), trial)
    assert q["rcm"]["frame_source"] == "data"
    fd = q["rcm"]["frame_data"]
    assert fd["sd_deg"] > fd["threshold_deg"] and fd["n_blocks"] == len(fd["block_angles_deg"])
    assert any("poorly determined" in w for w in q["warnings"])
