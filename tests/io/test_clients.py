"""Files that real clients read, checked by the clients themselves (not by our readers).

A pipeline run on a synthetic trial writes ``out/``; then

* C3D (``kinematics.c3d``, ``markers3d.c3d``): ezc3d and the independent ``c3d`` package
  (which refuses a header that disagrees with the parameters) read the coordinates of the
  CSV files to 1e-3 mm, and the camera mask of every measured sample names the cameras
  that saw the marker in ``points2d.csv``;
* OpenSim (``pip install opensim``): ``Storage`` and ``TimeSeriesTable`` read every row
  of ``joints.mot``, ``TimeSeriesTableVec3`` every frame of ``kinematics.trc``;
* GNU Octave (``octave-cli``): ``joints.mat`` has the Simulink From Workspace layout.

Each client test skips, with the reason, when its client is not installed; ``.ci/run``
installs them all (``pip install -e '.[test,clients]'``, Debian ``octave`` and ``chromium``)
and sets ``MOCAP_REQUIRE_CLIENTS=1``, which turns those skips into failures.
The report in headless Chromium is tested in ``tests/report/test_report.py``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import warnings

import numpy as np
import pandas as pd
import pytest
from conftest import client_module, client_program
from helpers import CONDITIONING_STAGES, copy_trial_to, pipeline_toml, run_ok

pytestmark = pytest.mark.slow  # the module's pipeline run takes ~10 s

JOINTS = ("phi1_rad", "phi2_rad", "s3_m")
DERIVATIVES = tuple(c + sfx for sfx in ("_s", "_s2") for c in JOINTS)

PIPELINE = pipeline_toml("clients", *CONDITIONING_STAGES, "rcm", ("export", {"formats": ["csv", "mat", "mot"]}),
                         ("export_markers", {"formats": ["c3d", "trc"], "units": "mm"}))


@pytest.fixture(scope="module")
def out(calibrated_session, tmp_path_factory):
    """``out/`` of trial_01 of the shared session (a copy) after triangulation, conditioning,
    RCM and every export."""
    root = tmp_path_factory.mktemp("clients")
    trial = copy_trial_to(calibrated_session, root)
    (root / "clients.toml").write_text(PIPELINE)
    run_ok(root / "clients.toml", trial)
    return trial / "out"


def wide(long: pd.DataFrame, columns, markers) -> np.ndarray:
    """(T, M, k) array of a long per-frame-and-marker table (frame-major rows)."""
    T = long["frame"].nunique()
    by_marker = [long[long.marker == m].sort_values("frame") for m in markers]
    assert all(len(b) == T for b in by_marker)
    return np.stack([b[list(columns)].to_numpy() for b in by_marker], axis=1)


def seen_by(trial, markers, frames) -> np.ndarray:
    """(T, M, 7) bool: camera i (order of first appearance in points2d.csv, as
    triangulation.json lists them) has a 2D observation of the marker in the frame."""
    p2 = pd.read_csv(trial / "points2d.csv").dropna(subset=["u_px", "v_px"])
    cameras = list(dict.fromkeys(p2.camera))
    assert cameras == list(json.loads((trial / "out" / "triangulation.json").read_text())["cameras"])
    seen = np.zeros((len(frames), len(markers), 7), bool)
    f_index = {f: i for i, f in enumerate(frames)}
    m_index = {m: j for j, m in enumerate(markers)}
    rows = p2[p2.marker.isin(markers) & p2.frame.isin(frames)]
    seen[[f_index[f] for f in rows.frame], [m_index[m] for m in rows.marker],
         [cameras.index(c) for c in rows.camera]] = True
    return seen


def c3d_package(path):
    """The ``c3d`` package's reading: labels, (T, M, 5) x, y, z (mm), residual, camera byte."""
    c3d = client_module("c3d", "pip install c3d, or make install")
    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No analog data")
        reader = c3d.Reader(fh)  # asserts that the header agrees with POINT:SCALE, RATE, USED
        frames = [p.astype(float) for _, p, _ in reader.read_frames(copy=True, check_nan=False)]
        labels = [s.strip() for s in reader.point_labels]
    return labels, np.stack(frames), reader


def ezc3d_points(path):
    import ezc3d

    c = ezc3d.c3d(str(path))
    return list(c["parameters"]["POINT"]["LABELS"]["value"]), c["data"]["points"][:3].transpose(2, 1, 0)


# --------------------------------------------------------------------------------------------- C3D

@pytest.mark.parametrize("name, csv, xyz", [
    ("markers3d.c3d", "markers3d.csv", ("x_m", "y_m", "z_m")),
    ("kinematics.c3d", "kinematics.csv", ("x_m", "y_m", "z_m")),  # the filtered positions
])
def test_c3d_read_by_ezc3d_and_the_c3d_package_equals_the_csv(out, name, csv, xyz):
    table = pd.read_csv(out / csv)
    markers = list(dict.fromkeys(table.marker))
    ref_mm = wide(table, xyz, markers) * 1e3
    missing = np.isnan(ref_mm).any(axis=2)
    if "status" in table.columns:
        missing |= wide(table, ["status"], markers)[..., 0] == "missing"
    assert missing.any() and not missing.all()

    labels, pts = ezc3d_points(out / name)
    assert labels == markers and pts.shape == ref_mm.shape
    assert np.isnan(pts[missing]).all()
    assert np.max(np.abs(pts[~missing] - ref_mm[~missing])) < 1e-3

    labels, q, reader = c3d_package(out / name)
    assert labels == markers and q.shape[:2] == ref_mm.shape[:2]
    assert reader.point_rate == 100.0 and reader.header.scale_factor == reader.point_scale < 0
    assert np.array_equal(q[..., 3] < 0, missing)
    assert np.max(np.abs(q[..., :3][~missing] - ref_mm[~missing])) < 1e-3


@pytest.mark.parametrize("name", ["markers3d.c3d", "kinematics.c3d"])
def test_c3d_camera_mask_of_each_measured_sample_is_the_cameras_that_saw_it(out, name):
    trial = out.parent
    table = pd.read_csv(out / ("kinematics.csv" if name == "kinematics.c3d" else "markers3d.csv"))
    markers = list(dict.fromkeys(table.marker))
    frames = np.sort(table.frame.unique())
    if "status" in table.columns:
        status = wide(table, ["status"], markers)[..., 0]
    else:  # markers3d: every reconstructed sample is measured
        status = np.where(np.isnan(wide(table, ["x_m"], markers)[..., 0]), "missing", "measured")
    measured, filled = status == "measured", status == "filled"
    assert measured.sum() > 0.8 * status.size

    _, q, _ = c3d_package(out / name)
    word = q[..., 3], q[..., 4].astype(int)
    cams = ((word[1][..., None] >> np.arange(7)) & 1).astype(bool)
    expected = seen_by(trial, markers, frames)
    assert np.array_equal(cams[measured], expected[measured])
    assert (expected[measured].sum(axis=1) >= 2).all()
    assert (word[0][measured] > 0).all()  # a measured sample has a residual of at least one step
    assert (word[0][filled] == 0).all() and (word[1][filled] == 0).all()  # the whole word 0
    assert (word[0][status == "missing"] == -1).all()
    if name == "kinematics.c3d":
        assert filled.any()


# ------------------------------------------------------------------------------------------ OpenSim

def _opensim():
    osim = client_module("opensim", "pip install opensim, or make install; wheels for CPython 3.11-3.13 on "
                                    "Linux x86_64 and Windows")
    osim.Logger.removeFileSink()  # else OpenSim writes opensim.log into the working directory
    return osim


def _complete_joint_rows(out) -> pd.DataFrame:
    j = pd.read_csv(out / "joints.csv")
    return j[np.isfinite(j[list(JOINTS + DERIVATIVES)].to_numpy()).all(axis=1)]


def test_opensim_storage_and_timeseriestable_read_every_row_of_joints_mot(out):
    osim = _opensim()
    complete = _complete_joint_rows(out)
    n_all = len(pd.read_csv(out / "joints.csv"))
    assert 0 < len(complete) < n_all  # the trial has missing frames
    storage = osim.Storage(str(out / "joints.mot"))
    assert storage.getSize() == len(complete)
    table = osim.TimeSeriesTable(str(out / "joints.mot"))
    assert table.getNumRows() == len(complete)
    assert int(table.getTableMetaDataAsString("mocap_rows_left_out")) == n_all - len(complete)
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    labels = list(table.getColumnLabels())
    assert labels == ["phi1", "phi2", "s3", "phi1_deg_s", "phi2_deg_s", "s3_m_s",
                      "phi1_deg_s2", "phi2_deg_s2", "s3_m_s2"]
    times = np.array(table.getIndependentColumn())
    assert np.allclose(times, complete.time_s, rtol=0, atol=1e-12)
    to_file = {"phi1_rad": ("phi1", 180 / np.pi), "phi2_rad": ("phi2", 180 / np.pi), "s3_m": ("s3", 1.0),
               "phi1_rad_s": ("phi1_deg_s", 180 / np.pi), "s3_m_s2": ("s3_m_s2", 1.0)}
    for ours, (label, factor) in to_file.items():
        col = table.getDependentColumn(label).to_numpy()
        assert np.allclose(col, complete[ours] * factor, rtol=1e-8, atol=1e-12), ours  # the CSV: 9 digits
    # Storage gives the same numbers at the same times
    s_times = osim.ArrayDouble()
    storage.getTimeColumn(s_times)
    assert np.allclose([s_times.get(i) for i in range(s_times.getSize())], complete.time_s, atol=1e-12)
    phi2 = osim.ArrayDouble()
    storage.getDataColumn("phi2", phi2)
    assert np.allclose([phi2.get(i) for i in range(phi2.getSize())], np.degrees(complete.phi2_rad), rtol=1e-8)


def test_opensim_timeseriestablevec3_reads_every_frame_of_the_trc(out):
    osim = _opensim()
    k = pd.read_csv(out / "kinematics.csv")
    markers = list(dict.fromkeys(k.marker))
    ref_mm = wide(k, ("x_m", "y_m", "z_m"), markers) * 1e3
    T = ref_mm.shape[0]
    table = osim.TimeSeriesTableVec3(str(out / "kinematics.trc"))
    assert table.getNumRows() == T and list(table.getColumnLabels()) == markers
    assert table.getTableMetaDataAsString("Units") == "mm"
    assert float(table.getTableMetaDataAsString("DataRate")) == 100.0
    times = np.array(table.getIndependentColumn())
    assert np.allclose(times, np.sort(k.time_s.unique()), rtol=0, atol=1e-9)
    flat = table.flatten()  # columns <marker>_1, _2, _3
    got = np.stack([np.stack([flat.getDependentColumn(f"{m}_{i}").to_numpy() for i in (1, 2, 3)], axis=1)
                    for m in markers], axis=1)  # (T, M, 3)
    missing = np.isnan(ref_mm).any(axis=2)
    assert missing.any()
    assert np.isnan(got[missing]).all()
    assert np.max(np.abs(got[~missing] - ref_mm[~missing])) < 1e-3


# ------------------------------------------------------------------------------------- GNU Octave

OCTAVE_CHECK = r"""
S = load('{mat}');
j = S.joints;
assert(isstruct(j) && isfield(j, 'time') && isfield(j, 'signals'));
assert(isfield(j.signals, 'values') && isfield(j.signals, 'dimensions'));
assert(isa(j.time, 'double') && isa(j.signals.values, 'double'));
assert(iscolumn(j.time) && all(diff(j.time) > 0));
assert(all(isfinite(j.signals.values(:))));
assert(j.signals.dimensions == columns(j.signals.values));
assert(rows(j.signals.values) == rows(j.time));
assert(isequal(S.time, j.time));
assert(isequal(S.phi1_rad, [j.time, j.signals.values(:, 1)]));
assert(isequal(S.s3_m, [j.time, j.signals.values(:, 3)]));
assert(iscellstr(S.joints_labels) && isequal(S.joints_labels, {{'phi1_rad', 'phi2_rad', 's3_m'}}));
dlmwrite('{txt}', [j.time, j.signals.values], 'precision', '%.17g');
printf('ok %d %d\n', rows(j.time), j.signals.dimensions);
"""


def test_octave_loads_joints_mat_with_the_simulink_from_workspace_layout(out, tmp_path):
    octave = client_program(["octave-cli"], "Debian/Ubuntu: apt-get install octave")
    txt = tmp_path / "joints.txt"
    script = tmp_path / "check.m"
    script.write_text(OCTAVE_CHECK.format(mat=out / "joints.mat", txt=txt))
    res = subprocess.run([octave, "--no-gui", "--norc", "--quiet", "--no-window-system", str(script)],
                         capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
    j = pd.read_csv(out / "joints.csv")
    finite = j[np.isfinite(j[list(JOINTS)].to_numpy()).all(axis=1)]
    assert 0 < len(finite) < len(j)  # missing frames are left out of the .mat (From Workspace refuses NaN)
    assert res.stdout.split() == ["ok", str(len(finite)), "3"]
    got = np.loadtxt(txt, delimiter=",")
    assert got.shape == (len(finite), 4)
    assert np.array_equal(got[:, 0], finite.time_s.to_numpy())
    # joints.csv holds 9 significant digits; the .mat holds the doubles
    assert np.allclose(got[:, 1:], finite[list(JOINTS)].to_numpy(), rtol=1e-8, atol=1e-12)


def test_c3d_input_keeps_its_camera_masks_in_kinematics_c3d(tmp_path):
    """A C3D from another system (c3d.org Sample01, AMASS): the measured samples of
    out/kinematics.c3d carry the cameras the source file gives them, read by the c3d package."""
    from conftest import real_data_path

    src = real_data_path("c3d-org-samples") / "Sample01_Eb015pr.c3d"
    trial = tmp_path / "sample01"
    trial.mkdir()
    shutil.copy(src, trial / "markers3d.c3d")
    (trial / "trial.toml").write_text("rate_hz = 50\n")
    (tmp_path / "p.toml").write_text(pipeline_toml("p", *CONDITIONING_STAGES[1:], "export_markers"))
    run_ok(tmp_path / "p.toml", trial)
    labels_in, q_in, _ = c3d_package(src)
    labels_out, q_out, reader = c3d_package(trial / "out" / "kinematics.c3d")
    assert labels_out == labels_in[: q_in.shape[1]] and reader.point_rate == 50.0
    k = pd.read_csv(trial / "out" / "kinematics.csv")
    status = wide(k, ["status"], labels_out)[..., 0]
    measured = status == "measured"
    assert measured.sum() > 10000
    assert np.array_equal(q_out[..., 4][measured], q_in[..., 4][measured])  # camera bytes of the source
    assert (q_out[..., 3][measured] > 0).all() and (q_out[..., 4][status == "filled"] == 0).all()
