"""A 3D file too short to filter is refused naming the file and its frame count."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mocap.io.c3d import write_c3d
from mocap.io.markers3d import Markers3D
from mocap.pipeline.runner import load_pipeline, run_trial

KINEMATICS = Path(__file__).resolve().parents[2] / "pipelines" / "kinematics.toml"


@pytest.mark.parametrize("T", [2, 10])
def test_a_c3d_too_short_to_filter_is_named_with_its_frames(tmp_path, T):
    """Before: '<trial>: every stretch of data is shorter ...' named neither the file nor its 2 frames."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (T, 2, 3))
    m = Markers3D(np.arange(T), np.arange(T) / 100.0, ("T1", "T2"), pts, np.full((T, 2), np.nan),
                  np.full((T, 2), -1))
    trial = tmp_path / "short"
    trial.mkdir()
    write_c3d(trial / "markers3d.c3d", m, rate_hz=100.0)
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "failed"
    assert "\n" not in res.reason
    assert str(trial / "markers3d.c3d") in res.reason
    assert f"the file holds {T} frames ({T / 100:.3g} s at 100 Hz)" in res.reason
    assert "at least 16 consecutive frames" in res.reason  # order 4: sosfiltfilt pads 15 samples


def test_a_c3d_without_a_single_valid_sample_is_one_line_and_no_warning_per_marker(tmp_path):
    """BTK's parameterOverflow.c3d (106 markers, all zero) printed one 'never seen' warning per
    marker before the refusal."""
    T, M = 40, 30
    names = tuple(f"M{i}" for i in range(M))
    m = Markers3D(np.arange(T), np.arange(T) / 100.0, names, np.full((T, M, 3), np.nan),
                  np.full((T, M), np.nan), np.full((T, M), -1))
    trial = tmp_path / "empty"
    trial.mkdir()
    write_c3d(trial / "markers3d.c3d", m, rate_hz=100.0)
    res = run_trial(load_pipeline(KINEMATICS), trial)
    assert res.status == "failed" and res.bad_input
    assert "\n" not in res.reason and str(trial / "markers3d.c3d") in res.reason
    assert "no marker has a single valid 3D sample in the file's 40 frames (30 markers)" in res.reason
    assert not [w for w in res.warnings if "never seen" in str(w)]
