"""`mocap synth` for any duration of 1 s or more, and a demo motion the shipped robot can follow."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mocap.synth.lab import make_session


def mocap(*args):
    exe = Path(sys.executable).with_name("mocap")
    return subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=300)


@pytest.mark.slow
@pytest.mark.parametrize("duration", [1, 2, 3, 5])
def test_synth_writes_a_session_for_short_durations(tmp_path, duration):
    p = mocap("synth", tmp_path / "s", "--duration", duration, "--seed", 4)
    assert p.returncode == 0, p.stderr
    n_frames = int(round(duration * 100))
    pts = pd.read_csv(tmp_path / "s" / "trial_01" / "points2d.csv")
    assert pts["frame"].max() == n_frames - 1
    occ = pd.read_csv(tmp_path / "s" / "truth" / "occlusions.csv")
    assert len(occ) >= 1
    # Windows lie inside the trial, apart from each other and from the ends by at least 0.1 s.
    first, last = occ["frame_first"].to_numpy(), occ["frame_last"].to_numpy()
    assert first.min() >= 10 and last.max() <= n_frames - 1 - 10
    order = np.argsort(first)
    assert np.all(first[order][1:] - last[order][:-1] > 10)
    # Inside a window at most one camera sees the marker (truth points2d.csv, column visible).
    truth = pd.read_csv(tmp_path / "s" / "truth" / "points2d.csv")
    for w in occ.itertuples():
        inside = truth[(truth["marker"] == w.marker) & truth["frame"].between(w.frame_first, w.frame_last)]
        assert inside.groupby("frame")["visible"].sum().max() <= 1


def test_long_trials_keep_their_windows():
    """The 20 s default places every window with the nominal 0.5 s margins (as in round 1)."""
    s = make_session(seed=1, duration_s=20.0)
    w = s.trials[0].windows
    assert len(w) == 4
    assert min(x.frame_first for x in w) >= 50 and max(x.frame_last for x in w) <= 2000 - 1 - 50


def test_demo_motion_stays_within_the_shipped_robot_ratings():
    """The demo session (seed 1, three 20 s trials): truth joint rates times the gear ratio
    stay below 90 % of the motors' rated speed, leaving room for noise and tracking."""
    from mocap.io.robot import load_robot_config

    cfg = load_robot_config("rcm")
    joints = {j.name: j for j in cfg.joints}
    s = make_session(seed=1, n_trials=3)
    for trial in s.trials:
        for c, name in enumerate(("phi1", "phi2", "s3")):
            d = joints[name].drive
            motor_speed = np.abs(trial.tool.joints_vel[:, c]).max() * d.gear_ratio
            assert motor_speed <= 0.9 * d.ratings.max_speed_rad_s, (trial.name, name, motor_speed)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_insertion_speed_is_capped(seed):
    s = make_session(seed=seed, duration_s=30.0)
    tool = s.trials[0].tool
    tremor = np.sum(tool.motion.tremor_amp[2] * 2 * np.pi * tool.motion.tremor_freq_hz)
    assert np.abs(tool.joints_vel[:, 2]).max() <= 0.15 + tremor + 1e-9
