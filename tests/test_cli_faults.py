"""Bad input and faults through the CLI (issue 13): nothing silently wrong, nothing left behind.

Every refusal is one line on stderr naming the file and the row or key, exit status 2;
an interrupt is exit 130 (SIGINT) or 143 (SIGTERM) with one line; a rerun gives byte-identical files.
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from helpers import CONDITIONING_STAGES, invoke, mocap_argv, pipeline_toml

REPO = Path(__file__).resolve().parents[1]

#: A short pipeline (no report, no dynamics): the stages that triangulate and condition a trial.
MINI = pipeline_toml("mini", *CONDITIONING_STAGES)


def _error_line(result, code=2):
    """The single stderr line of a refusal (no traceback, nothing else)."""
    assert result.exit_code == code, result.stdout + result.stderr
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.fixture
def mini(tmp_path):
    path = tmp_path / "mini.toml"
    path.write_text(MINI)
    return path


def _set_toml(trial, old, new):
    p = trial / "trial.toml"
    text = p.read_text()
    assert old in text
    p.write_text(text.replace(old, new))


def _snapshot(folder):
    """{relative path: bytes} of every file under ``folder``."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ trial.toml keys and types

@pytest.mark.parametrize("old, new, field, hint", [
    ("cutoff_hz = 5.0", "cutof_hz = 2", "lowpass.cutof_hz", "did you mean 'cutoff_hz'"),
    ("rate_hz = 100", "ratehz = 100", "ratehz", "did you mean 'rate_hz'"),
    ("max_gap_s = 0.2", "max_gap = 0.2", "gaps.max_gap", "did you mean 'max_gap_s'"),
    ("tip_offset_m = 0.25", "tip_ofset_m = 0.25", "tool.tip_ofset_m", "did you mean 'tip_offset_m'"),
    ('trocar_m = "estimate"', 'trocar = "estimate"', "rcm.trocar", "did you mean 'trocar_m'"),
    ("order = 4", "order = 4\n[dltdv]\nimage_height = 1080", "dltdv.image_height", "did you mean 'image_height_px'"),
    ("order = 4", "order = 4\n[video]\nfiles = { cam1 = \"a.avi\" }\nmin_area = 3", "video.min_area",
     "did you mean 'min_area_px'"),
])
def test_unknown_trial_key_is_an_error_with_a_hint(copy_trial, old, new, field, hint):
    trial = copy_trial()
    _set_toml(trial, old, new)
    line = _error_line(invoke(["triangulate", trial]))
    assert "trial.toml" in line and f"field '{field}'" in line and hint in line
    assert not (trial / "out").exists()


@pytest.mark.parametrize("old, new, field, expected", [
    ("max_gap_s = 0.2", "max_gap_s = true", "gaps.max_gap_s", "number"),
    ("max_gap_s = 0.2", "max_gap_s = -1", "gaps.max_gap_s", ">= 0"),
    ("rate_hz = 100", "rate_hz = inf", "rate_hz", "finite"),
    ("rate_hz = 100", "rate_hz = nan", "rate_hz", "number"),
    ("cutoff_hz = 5.0", "cutoff_hz = inf", "lowpass.cutoff_hz", "finite"),
    ("order = 4", "order = 4.5", "lowpass.order", "whole number"),
    ("tip_offset_m = 0.25", 'tip_offset_m = "25 cm"', "tool.tip_offset_m", "number"),
    ('markers = ["T1", "T2"]', 'markers = "T1 T2"', "tool.markers", "list of names"),
    ("order = 4", "order = 4\n[video]\nreflection_mask = 1", "video.reflection_mask", "true or false"),
    ("order = 4", "order = 4\n[tool.more]\nx = 1", "tool.more", "unknown key"),
    ("rate_hz = 100", "rate_hz = 100\ndynamics = 1", "dynamics", "table"),
    ("max_gap_s = 0.2", "max_gap_s = 0.2\norder = 3", "gaps.order", "unknown key"),   # a key in the wrong table
])
def test_wrong_trial_value_is_an_error(copy_trial, old, new, field, expected):
    trial = copy_trial()
    _set_toml(trial, old, new)
    line = _error_line(invoke(["triangulate", trial]))
    assert "trial.toml" in line and f"field '{field}'" in line and expected in line


def test_misspelt_sar_override_gets_a_hint(copy_trial, tmp_path):
    trial = copy_trial()
    _set_toml(trial, "order = 4", "order = 4\n[dynamics]\nmodee = \"coupled\"")
    line = _error_line(invoke(["run", REPO / "pipelines" / "joint-inputs.toml", trial]))
    assert "trial.toml" in line and "dynamics.modee" in line and "did you mean 'mode'" in line


@pytest.mark.parametrize("param, value, expected", [
    ("max_gap_s", "true", "number"),
    ("max_gap_s", "inf", "finite"),
])
def test_wrongly_typed_pipeline_parameter_is_an_error(copy_trial, tmp_path, param, value, expected):
    trial = copy_trial()
    pipe = tmp_path / "bad.toml"
    pipe.write_text(MINI.replace('stage = "fill"', f'stage = "fill"\n{param} = {value}'))
    line = _error_line(invoke(["run", pipe, trial]))
    assert "bad.toml" in line and f"stages[1].{param}" in line and expected in line


# ------------------------------------------------------------------ data that cannot make a trial

def test_single_frame_trial_is_refused_and_outputs_kept(copy_trial, mini):
    trial = copy_trial()
    assert invoke(["run", mini, trial]).exit_code == 0
    before = _snapshot(trial / "out")
    p = pd.read_csv(trial / "points2d.csv")
    p[p.frame == p.frame.min()].to_csv(trial / "points2d.csv", index=False)
    line = _error_line(invoke(["run", mini, trial]))
    assert "points2d.csv" in line and "1 frame" in line
    assert _snapshot(trial / "out") == before


def test_too_short_to_filter_is_refused_and_outputs_kept(copy_trial, mini):
    trial = copy_trial()
    assert invoke(["run", mini, trial]).exit_code == 0
    before = _snapshot(trial / "out")
    p = pd.read_csv(trial / "points2d.csv")
    p[p.frame < p.frame.min() + 4].to_csv(trial / "points2d.csv", index=False)
    line = _error_line(invoke(["run", mini, trial]))
    assert "'lowpass'" in line and "4 frames" in line
    assert _snapshot(trial / "out") == before


@pytest.mark.parametrize("how", ["rows removed", "cells empty"])
def test_marker_missing_in_every_frame_is_one_line(copy_trial, how):
    trial = copy_trial()
    p = pd.read_csv(trial / "points2d.csv")
    if how == "rows removed":
        p = p[p.marker != "T2"]
    else:
        p.loc[p.marker == "T2", ["u_px", "v_px"]] = np.nan
    p.to_csv(trial / "points2d.csv", index=False)
    line = _error_line(invoke(["run", REPO / "pipelines" / "joint-inputs.toml", trial]))
    assert "'T2'" in line and "trocar" not in line


def test_marker_seen_by_one_camera_only_is_one_line(copy_trial):
    trial = copy_trial()
    p = pd.read_csv(trial / "points2d.csv")
    p[(p.marker != "T2") | (p.camera == "cam3")].to_csv(trial / "points2d.csv", index=False)
    line = _error_line(invoke(["run", REPO / "pipelines" / "joint-inputs.toml", trial]))
    assert "'T2'" in line and "cam3" in line and "trocar" not in line


def test_trial_seen_by_one_camera_is_one_line(copy_trial):
    trial = copy_trial()
    p = pd.read_csv(trial / "points2d.csv")
    p[p.camera == "cam2"].to_csv(trial / "points2d.csv", index=False)
    line = _error_line(invoke(["run", REPO / "pipelines" / "joint-inputs.toml", trial]))
    assert "points2d.csv" in line and "cam2" in line and "two" in line and "trocar" not in line
    line = _error_line(invoke(["triangulate", trial]))
    assert "points2d.csv" in line and "cam2" in line


# ------------------------------------------------------------------ output folder not writable

def _deny_writes_under(monkeypatch, folder):
    """Simulate a read-only folder for root too (root ignores permission bits)."""
    import tempfile

    real_mkstemp, real_mkdir = tempfile.mkstemp, Path.mkdir
    folder = Path(folder).resolve()

    def inside(p):
        p = Path(p).resolve()
        return p == folder or folder in p.parents

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and inside(dir):
            raise PermissionError(13, "Permission denied", str(Path(dir) / "x.tmp"))
        return real_mkstemp(*args, dir=dir, **kwargs)

    def mkdir(self, *args, **kwargs):
        if inside(self) and not self.exists():
            raise PermissionError(13, "Permission denied", str(self))
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(Path, "mkdir", mkdir)


@pytest.mark.parametrize("command", ["run", "triangulate"])
def test_read_only_out_says_what_to_fix(copy_trial, mini, monkeypatch, command):
    trial = copy_trial()
    out = trial / "out"
    out.mkdir()
    if os.geteuid() == 0:
        _deny_writes_under(monkeypatch, out)
    else:
        out.chmod(0o555)
    try:
        args = ["run", mini, trial] if command == "run" else ["triangulate", trial]
        line = _error_line(invoke(args))
    finally:
        out.chmod(0o755)
    assert str(out) in line and "not writable" in line and "internal error" not in line
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("command", ["run", "triangulate", "report"])
def test_out_that_is_a_file_is_one_line(copy_trial, mini, command):
    """A file named ``out`` where the outputs go: named, exit 2, not an internal error (audit #8)."""
    trial = copy_trial()
    out = trial / "out"
    out.write_text("not a folder\n")
    args = {"run": ["run", mini, trial], "triangulate": ["triangulate", trial], "report": ["report", trial]}[command]
    line = _error_line(invoke(args))
    assert line.startswith(f"error: {out}:") and "not usable" in line and "not a folder" in line
    assert "internal error" not in line and "Errno" not in line
    assert out.read_text() == "not a folder\n"


# ------------------------------------------------------------------ calibration units

def _object_in(calib, unit, scale, header=None):
    obj = pd.read_csv(calib / "object.csv")
    names = header or ["x_m", "y_m", "z_m"]
    out = pd.DataFrame({"marker": obj.marker, names[0]: obj.x_m * scale, names[1]: obj.y_m * scale,
                        names[2]: obj.z_m * scale})
    out.to_csv(calib / "object.csv", index=False)


def test_object_in_millimetres_is_refused(calibrated_session, tmp_path):
    calib = tmp_path / "calib"
    shutil.copytree(calibrated_session / "calib", calib)
    (calib / "calibration.json").unlink()
    _object_in(calib, "mm", 1000.0)
    line = _error_line(invoke(["calibrate", calib]))
    assert str(calib / "object.csv") in line and "millimetres" in line and "x_mm" in line
    assert not (calib / "calibration.json").exists()


def test_object_with_declared_millimetres_is_converted(calibrated_session, tmp_path):
    calib = tmp_path / "calib"
    shutil.copytree(calibrated_session / "calib", calib)
    metres = json.loads((calib / "calibration.json").read_text())
    _object_in(calib, "mm", 1000.0, header=["x_mm", "y_mm", "z_mm"])
    r = invoke(["calibrate", calib])
    assert r.exit_code == 0, r.stderr
    mm = json.loads((calib / "calibration.json").read_text())
    for a, b in zip(metres["cameras"], mm["cameras"]):
        np.testing.assert_allclose(b["center_m"], a["center_m"], rtol=1e-9)
        np.testing.assert_allclose(b["dlt"], a["dlt"], rtol=1e-6)


def test_tiny_object_in_millimetres_is_caught_by_the_camera_distance(tmp_path):
    """A 1 cm cube written in millimetres spans only 17 'm': the cameras, 4 km away, give it away."""
    from helpers import CUBE, four_cameras
    from mocap.camera.dlt import project

    dlt, *_ = four_cameras(target=(0.005, 0.005, 0.005))
    calib = tmp_path / "calib"
    calib.mkdir()
    names = [f"P{i}" for i in range(1, 9)]
    uv = project(dlt, CUBE * 0.01)                                   # (4, 8, 2) of the real 1 cm cube
    rows = [(0, f"cam{c + 1}", names[m], *uv[c, m]) for c in range(4) for m in range(8)]
    pd.DataFrame(rows, columns=["frame", "camera", "marker", "u_px", "v_px"]).to_csv(calib / "points2d.csv",
                                                                                     index=False)
    pd.DataFrame({"marker": names, "x_m": CUBE[:, 0] * 10, "y_m": CUBE[:, 1] * 10,
                  "z_m": CUBE[:, 2] * 10}).to_csv(calib / "object.csv", index=False)   # 10 mm written as metres
    line = _error_line(invoke(["calibrate", calib, "--no-loo"]))
    assert "object.csv" in line and "km" in line and "millimetres" in line
    assert not (calib / "calibration.json").exists()


def test_real_vaila_frame_in_metres_passes_the_scale_check(real_data):
    """vailá's 2.4 x 4.9 x 1.2 m frame (PROVENANCE.md: metres) still calibrates with the check on."""
    import warnings

    from mocap.camera.calibration import calibrate_cameras
    from mocap.core.errors import MocapWarning

    base = real_data("vaila-dlt3d-8cam")
    X = np.loadtxt(base / "ref3d" / "ref3d_realworld.csv", delimiter=",")
    obs = np.array([pd.read_csv(base / "pixelcoords" / f"c0{c}_markers_1_line.csv").iloc[0].to_numpy(float)[1:]
                    .reshape(-1, 2) for c in range(1, 9)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MocapWarning)
        res = calibrate_cameras(X, obs, camera_names=[f"c{i}" for i in range(1, 9)],
                                marker_names=[str(i) for i in range(25)], method="lstsq", leave_one_out=False,
                                check_scale=True)
    # PROVENANCE.md: 4.99 px RMS for camera 1; the cameras stand a few metres from the frame.
    assert res.solutions[0].rms_px == pytest.approx(4.99, abs=0.01)
    d = np.linalg.norm(np.array([i["center_m"] for i in res.cameras.info]) - X.mean(axis=0), axis=1)
    assert np.all((d > 2) & (d < 20))
    from mocap.camera.calibration import check_object_scale

    with pytest.raises(Exception, match="millimetres"):
        check_object_scale(X * 1000)


# ------------------------------------------------------------------ gross pixel errors

def _markers3d(trial):
    return pd.read_csv(trial / "out" / "markers3d.csv").set_index(["frame", "marker"])


def _typo(trial, n_cameras):
    """Set u_px = 1e6 on one observation of T1 in a frame where ``n_cameras`` cameras see it."""
    p = pd.read_csv(trial / "points2d.csv")
    seen = p[p.marker == "T1"].dropna(subset=["u_px"]).groupby("frame").camera.count()
    frame = int(seen[seen == n_cameras].index[len(seen[seen == n_cameras]) // 2])
    row = p.index[(p.frame == frame) & (p.marker == "T1") & p.u_px.notna()][1]
    cam = p.loc[row, "camera"]
    p.loc[row, "u_px"] = 1e6
    p.to_csv(trial / "points2d.csv", index=False, float_format="%.6f")
    return frame, cam


def test_pixel_typo_is_dropped_and_the_point_retriangulated(copy_trial):
    trial = copy_trial()
    assert invoke(["triangulate", trial]).exit_code == 0
    good = _markers3d(trial)
    frame, cam = _typo(trial, 4)
    r = invoke(["triangulate", trial])
    assert r.exit_code == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and f"{cam} T1 frame {frame}" in warn[0] and "re-triangulated" in warn[0]
    fixed = _markers3d(trial)
    d = np.linalg.norm(fixed.loc[(frame, "T1"), ["x_m", "y_m", "z_m"]].to_numpy(float)
                       - good.loc[(frame, "T1"), ["x_m", "y_m", "z_m"]].to_numpy(float))
    assert d < 0.003                                     # noise of 3 cameras instead of 4; it was metres
    assert fixed.loc[(frame, "T1"), "n_cameras"] == 3
    assert fixed.loc[(frame, "T1"), "residual_px"] < 5
    other, good_other = fixed.drop(index=(frame, "T1")), good.drop(index=(frame, "T1"))
    sd = ["x_sd_m", "y_sd_m", "z_sd_m"]
    pd.testing.assert_frame_equal(other.drop(columns=sd), good_other.drop(columns=sd))
    # the SDs scale with the trial's pixel noise, estimated from all its residuals: one
    # observation fewer moves that estimate a little, and the SDs with it (< 1 %)
    np.testing.assert_allclose(other[sd].to_numpy(float), good_other[sd].to_numpy(float), rtol=0.01)
    tri = json.loads((trial / "out" / "triangulation.json").read_text())
    g = tri["gross_errors"]
    assert g["n_dropped"] == 1 and g["observations"][0]["camera"] == cam and g["observations"][0]["frame"] == frame
    assert g["observations"][0]["error_px"] > 1e4


def test_pixel_typo_seen_by_two_cameras_leaves_the_point_missing(copy_trial):
    trial = copy_trial()
    frame, cam = _typo(trial, 2)
    r = invoke(["triangulate", trial])
    assert r.exit_code == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and f"frame {frame}" in warn[0] and "not reconstructed" in warn[0]
    row = _markers3d(trial).loc[(frame, "T1")]
    assert np.isnan(row.x_m) and row.n_cameras == 0


def test_normal_data_is_unchanged_by_the_gross_error_rule(copy_trial):
    """No observation of clean data comes near the threshold: the default output equals the
    triangulation with the rule switched off, byte for byte."""
    from mocap.pipeline.steps_camera import triangulate_stage

    trial = copy_trial()
    r = invoke(["triangulate", trial])
    assert r.exit_code == 0 and "warning" not in r.stderr
    default = (trial / "out" / "markers3d.csv").read_bytes()
    tri = json.loads((trial / "out" / "triangulation.json").read_text())
    assert tri["gross_errors"]["n_dropped"] == 0 and tri["gross_errors"]["threshold_px"] >= 10
    triangulate_stage(trial, gross_error_px=float("inf"))      # what `mocap triangulate` runs
    assert (trial / "out" / "markers3d.csv").read_bytes() == default


# ------------------------------------------------------------------ interrupts and stale staging

def _start(args, **kwargs):
    return subprocess.Popen(mocap_argv(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            **kwargs)


def _wait_for_staging(trials, proc, timeout=120.0):
    """Wait until a trial has a staging folder with a file in it (the run is writing).

    The first one, not all: with --jobs 2 the second worker can start late enough that the
    first trial publishes before the second writes, and waiting for both would then
    interrupt after a publication (a race of the test, seen once on a fast machine). Any
    other trial is at that moment either not started or running: both must keep their outputs."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if any(any(p.is_file() for p in Path(t, "out").glob(".staging-*/*")) for t in trials):
            return
        if proc.poll() is not None:
            pytest.fail(f"the run ended before it could be interrupted: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail("no staging folder appeared")


@pytest.mark.slow
@pytest.mark.parametrize("signum, to_group, jobs", [
    (signal.SIGINT, True, 1),        # Ctrl-C: the terminal signals the whole process group
    (signal.SIGTERM, False, 1),      # kill PID
    (signal.SIGINT, True, 2),
    (signal.SIGTERM, False, 2),
])
def test_interrupt_leaves_nothing_behind_and_keeps_outputs(copy_trial, mini, tmp_path, signum, to_group, jobs):
    trials = [copy_trial("trial_01"), copy_trial("trial_02")][:jobs]
    slow = tmp_path / "slow.toml"
    slow.write_text(MINI + '[[stages]]\nstage = "report"\n')     # the report takes seconds: time to interrupt
    before = {}
    for t in trials:
        assert invoke(["run", mini, t]).exit_code == 0
        before[t] = _snapshot(t / "out")
    proc = _start(["run", slow, *trials, "--force", "--quiet", "--jobs", jobs], start_new_session=True)
    _wait_for_staging(trials, proc)
    if to_group:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, (out, err)     # 130 for SIGINT, 143 for SIGTERM
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"interrupted ({signal.Signals(signum).name})"), err
    assert "previous outputs" in lines[0] and "kept" in lines[0]
    for t in trials:
        assert list((t / "out").glob(".staging-*")) == []
        assert _snapshot(t / "out") == before[t]


def test_stale_staging_is_swept_with_one_line(copy_trial, mini):
    trial = copy_trial()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()                                          # its pid now names no process
    stale = trial / "out" / f".staging-{dead.pid}"
    stale.mkdir(parents=True)
    (stale / "markers3d.csv").write_text("half a file")
    live = trial / "out" / f".staging-{os.getppid()}"     # a live process: a concurrent run
    live.mkdir()
    r = invoke(["run", mini, trial])
    assert r.exit_code == 0, r.stderr
    notes = [ln for ln in r.stderr.splitlines() if "staging" in ln]
    assert len(notes) == 1 and str(stale) in notes[0] and notes[0].startswith("note: removed 1 ")
    assert not stale.exists() and live.is_dir()


# ------------------------------------------------------------------ reruns and concurrent runs

def _csvs(trial):
    return {k: v for k, v in _snapshot(trial / "out").items() if k.endswith(".csv")}


def test_same_run_twice_gives_byte_identical_csvs(copy_trial, mini):
    trial = copy_trial()
    assert invoke(["run", mini, trial]).exit_code == 0
    first = _csvs(trial)
    assert set(first) >= {"markers3d.csv", "kinematics.csv"}
    assert invoke(["run", mini, trial, "--force"]).exit_code == 0
    assert _csvs(trial) == first


@pytest.mark.slow
def test_two_concurrent_runs_keep_out_consistent(copy_trial, mini):
    trial = copy_trial()
    assert invoke(["run", mini, trial]).exit_code == 0
    reference = _csvs(trial)
    procs = [_start(["run", mini, trial, "--force", "--quiet"]) for _ in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert _csvs(trial) == reference
    quality = json.loads((trial / "out" / "quality.json").read_text())
    assert all((trial / o).is_file() for o in quality["outputs"])
    assert list((trial / "out").glob(".staging-*")) == []
