"""Refusals name what the user can change: the CLI flag, not a Python keyword, and the
option, not a data file that is fine."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from helpers import invoke


def _error_line(result):
    assert result.exit_code == 2, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    return lines[0]


def test_synth_into_a_full_folder_names_the_cli_flag(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "keep.txt").write_text("x")
    line = _error_line(invoke(["synth", tmp_path / "s"]))
    assert "--overwrite" in line
    assert (tmp_path / "s" / "keep.txt").read_text() == "x"


def test_digitize_calibration_without_videos_names_no_python_keyword_as_the_way(tmp_path):
    calib = tmp_path / "calib"
    calib.mkdir()
    line = _error_line(invoke(["digitize", calib, "--calibration"]))
    assert "video" in line
    assert "pass files=" not in line           # the CLI has no files option


def _joints_trial(tmp_path, duration=1.0, rate=100.0):
    """A trial folder with a well-formed out/joints.csv (RCM joints, sine motions)."""
    t = np.arange(0, duration + 1e-9, 1 / rate)
    w = 2 * np.pi * 0.5
    cols = {"frame": np.arange(t.size), "time_s": t}
    for name, amp, off in (("phi1_rad", 0.3, 0.0), ("phi2_rad", -0.2, 0.0), ("s3_m", 0.03, 0.1)):
        cols[name] = off + amp * np.sin(w * t)
        cols[name + "_s"] = amp * w * np.cos(w * t)
        cols[name + "_s2"] = -amp * w * w * np.sin(w * t)
    cols["status"] = ["measured"] * t.size
    trial = tmp_path / "trial"
    (trial / "out").mkdir(parents=True)
    pd.DataFrame(cols).to_csv(trial / "out" / "joints.csv", index=False)
    return trial


@pytest.mark.parametrize("options, words", [
    (["--mode", "coupled", "--method", "servo"], ("servo", "coupled")),
    (["--reference", "smooth"], ("reference", "smooth")),
    (["--servo-rate", "-5"], ("servo_rate_hz", "-5")),
])
def test_dynamics_option_error_does_not_blame_joints_csv(tmp_path, options, words):
    trial = _joints_trial(tmp_path)
    ok = invoke(["dynamics", trial, "--no-simulate"])
    assert ok.exit_code == 0, ok.stdout + ok.stderr     # the joints file itself is fine
    line = _error_line(invoke(["dynamics", trial, *options]))
    assert "joints.csv" not in line
    assert all(w in line for w in words)
