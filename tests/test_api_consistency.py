"""The Python API a notebook user meets (issue 27, item 5): typed readers, cameras matched by
name, short reprs, the pipeline's defaults, and docstrings that cite modules that exist."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import mocap
from mocap.core.errors import MocapValueError
from mocap.core.types import JointTrajectory, Joints, Kinematics, Markers3D, Observations2D, ResultTable, SarSamples

ROOT = Path(__file__).resolve().parents[1]
API_DOC = ROOT / "docs" / "api.md"
T, M = 4, 2


def _cameras(names=("cam1", "cam2", "cam3")):
    """Three pinhole cameras 2 m from the origin, offset in x and y (so no two are alike)."""
    from mocap.camera.cameraset import CameraSet
    from mocap.camera.dlt import dlt_from_projection

    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    offsets = [(0.5, 0.1), (0.0, -0.3), (-0.5, 0.2)]
    P = [K @ np.hstack([np.eye(3), [[dx], [dy], [2.0]]]) for dx, dy in offsets]
    return CameraSet(tuple(names), np.stack([dlt_from_projection(p) for p in P]))


def _points(T=T, M=M, seed=0):
    return np.random.default_rng(seed).uniform(-0.2, 0.2, size=(T, M, 3))


# ----------------------------------------------------------------------------- triangulate by name
def test_triangulate_takes_observations2d_and_matches_cameras_by_name():
    """On main: TypeError (an Observations2D is no array)."""
    cams, X = _cameras(), _points()
    uv = cams.project(X)                                           # (3, T, M, 2), in cams.names order
    order = [2, 0, 1]
    obs = Observations2D(tuple(cams.names[i] for i in order), ("T1", "T2"), np.arange(T), uv[order])
    tri = cams.triangulate(obs)
    np.testing.assert_allclose(tri.points_m, X, atol=1e-9)
    assert np.nanmax(tri.residual_px) < 1e-6
    np.testing.assert_array_equal(tri.used, np.ones((3, T, M), bool))   # the set's camera axis
    # The same pixels as a plain array are taken in the set's order: here the wrong one,
    # which the residuals show and nothing can refuse (the reason to pass the names).
    wrong = cams.triangulate(obs.uv)
    assert np.nanmedian(wrong.residual_px) > 1.0
    # cameras= names the rows of a plain array
    np.testing.assert_allclose(cams.triangulate(obs.uv, cameras=obs.cameras).points_m, X, atol=1e-9)


def test_observations_of_fewer_cameras_leave_the_others_unseen():
    cams, X = _cameras(), _points()
    uv = cams.project(X)
    obs = Observations2D(("cam3", "cam1"), ("T1", "T2"), np.arange(T), uv[[2, 0]])
    tri = cams.triangulate(obs)
    np.testing.assert_allclose(tri.points_m, X, atol=1e-9)
    assert not tri.used[1].any() and tri.used[[0, 2]].all() and (tri.n_cameras == 2).all()


@pytest.mark.parametrize("names, words", [
    (("cam1", "Cam2", "cam3"), ["'Cam2'", "did you mean 'cam2'?"]),
    (("cam1", "cam2", "cam9"), ["'cam9'", "camera_subset"]),
])
def test_an_uncalibrated_camera_is_refused_in_one_line(names, words):
    cams = _cameras()
    obs = Observations2D(names, ("T1", "T2"), np.arange(T), cams.project(_points()))
    with pytest.raises(MocapValueError) as err:
        cams.triangulate(obs)
    msg = str(err.value)
    assert "\n" not in msg and "'cam1', 'cam2', 'cam3'" in msg
    for w in words:
        assert w in msg


def test_triangulate_refuses_what_is_not_pixels():
    cams = _cameras()
    for bad in ({"cam1": [1.0, 2.0]}, "uv", [["a", "b"]]):
        with pytest.raises(MocapValueError, match="expected an Observations2D or an array"):
            cams.triangulate(bad)
    with pytest.raises(MocapValueError, match="C = 2 cameras"):
        cams.triangulate(np.zeros((3, 4, 2)), cameras=["cam1", "cam2"])


def test_camera_subset_names_the_missing_camera():
    obs = Observations2D(("cam1", "cam2"), ("T1",), np.arange(2), np.zeros((2, 2, 1, 2)))
    with pytest.raises(MocapValueError, match=r"'cam3' not in the observations.*'cam1', 'cam2'"):
        obs.camera_subset(["cam3"])


# ----------------------------------------------------------------------------- short reprs
def _objects(T=3000, M=3):
    """One of every type a notebook prints, with T x M samples of a recognisable value."""
    cams = _cameras()
    X = np.full((T, M, 3), 0.123456789)
    uv = np.full((3, T, M, 2), 123.456789)
    names = tuple(f"marker{i}" for i in range(M))
    t = np.arange(T) / 100.0
    z3, z2 = np.full((T, M, 3), 0.123456789), np.zeros((T, M), np.int8)
    table = pd.DataFrame({"frame": np.arange(T), "time_s": t, "phi1_rad": 0.123456789, "phi2_rad": 0.0,
                          "s3_m": 0.1, "status": "measured"})
    A = np.full((T, 3), 0.123456789)
    return [
        cams,
        Observations2D(cams.names, names, np.arange(T), uv),
        Markers3D(np.arange(T), t, names, X, np.full((T, M), 0.123456789), np.full((T, M), 3),
                  covariance_m2=np.zeros((T, M, 3, 3))),
        Kinematics(np.arange(T), t, names, z3, z3, z3, z3, z3, z2, z2, z2, z2),
        JointTrajectory(t, t, t, A, t, A, np.zeros(T, bool)),
        cams.triangulate(cams.project(X[:50])),
        Joints(table, "out/joints.csv"),
        ResultTable(table, "out/torques.csv"),
        SarSamples(A, A, A, table[["frame", "time_s"]]),
    ]


@pytest.mark.parametrize("obj", _objects(), ids=lambda o: type(o).__name__)
def test_reprs_are_short_and_show_shapes_and_names_not_data(obj):
    """On main: CameraSet, Observations2D, Markers3D ... print their arrays."""
    r = repr(obj)
    assert r.startswith(type(obj).__name__ + "(") and "\n" not in r and len(r) < 400, r
    assert "array(" not in r and "0.1234" not in r and "123.45" not in r, r
    fields = getattr(obj, "__dataclass_fields__", {})
    for name in fields:
        value = getattr(obj, name)
        if isinstance(value, np.ndarray) and name != "frames":
            assert f"{name} {tuple(value.shape)}" in r, (name, r)
    for names in ("names", "cameras", "markers"):
        if isinstance(getattr(obj, names, None), tuple):
            assert repr(getattr(obj, names)[0]) in r


def test_calibration_and_trocar_reprs_are_short():
    cams = _cameras()
    P = np.random.default_rng(1).uniform(-0.3, 0.3, size=(20, 3))
    result = mocap.calibrate_cameras(P, cams.project(P), camera_names=cams.names,
                                     marker_names=[f"p{i}" for i in range(20)])
    rng = np.random.default_rng(2)
    u = rng.normal(size=(400, 3)) * [0.4, 0.4, 0.0] + [0.0, 0.0, 1.0]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pivot = np.array([0.1, -0.2, 0.5])
    markers = np.stack([pivot - 0.3 * u, pivot - 0.1 * u], axis=1)     # (T, 2, 3): two shaft markers
    trocar = mocap.estimate_trocar(markers)
    for obj in (result, trocar):
        r = repr(obj)
        assert r.startswith(type(obj).__name__ + "(") and len(r) < 700 and "array(" not in r, r
    assert "cameras=CameraSet(cameras 3: 'cam1'" in repr(result) and "marker_names 20: 'p0'" in repr(result)
    np.testing.assert_allclose(trocar.point_m, pivot, atol=1e-6)


def test_camera_set_repr():
    assert repr(_cameras()) == "CameraSet(cameras 3: 'cam1', 'cam2', 'cam3', model dlt, dlt (3, 11))"


# ----------------------------------------------------------------------------- typed readers
def _markers3d(T=5):
    t = np.arange(T) / 100.0
    X = _points(T, M) + [0.0, 0.0, 1.0]
    return Markers3D(np.arange(T), t, ("T1", "T2"), X, np.full((T, M), 0.25), np.full((T, M), 3))


def _kinematics(T=5):
    m = _markers3d(T)
    st = np.zeros((T, M), np.int8)
    st[1, 0] = 1
    st[4, 1] = 2
    x = np.where(st[..., None] == 2, np.nan, m.points_m)
    return Kinematics(m.frames, m.time_s, m.markers, x, x, 2 * x, 3 * x, 4 * x, st, st, st, st)


def _joints_table(T=5):
    t = np.arange(T) / 100.0
    df = pd.DataFrame({"frame": np.arange(T), "time_s": t, "phi1_rad": np.sin(t), "phi2_rad": np.cos(t),
                       "s3_m": 0.1 + t})
    for c in ("phi1_rad", "phi2_rad", "s3_m"):
        df[c + "_s"] = 2.0 * df[c]
    for c in ("phi1_rad", "phi2_rad", "s3_m"):
        df[c + "_s2"] = 3.0 * df[c]
    for i, a in enumerate("xyz"):
        df[f"tip_{a}_m"] = t + i
    df["rcm_miss_m"] = 0.001
    df["status"] = ["measured", "measured", "filled", "missing", "measured"][:T]
    df["derivative_status"] = "measured"
    df["near_singular"] = [0, 1, 0, 0, 0][:T]
    return df


def _reader_cases(tmp: Path) -> dict:
    """Reader name -> (call reading a file written here, expected type)."""
    from mocap.io.c3d import C3DPoints, write_c3d
    from mocap.io.kinematics import write_kinematics
    from mocap.io.markers3d import write_markers3d
    from mocap.io.opensim import OpenSimTable, TRCMarkers, write_mot, write_trc
    from mocap.io.points2d import write_points2d
    from mocap.io.tables import write_table
    from mocap.io.trial import TrialConfig

    m = _markers3d()
    write_markers3d(tmp / "markers3d.csv", m)
    write_kinematics(tmp / "kinematics.csv", _kinematics())
    cams = _cameras()
    write_points2d(Observations2D(cams.names, m.markers, m.frames, cams.project(m.points_m)), tmp / "points2d.csv")
    write_c3d(tmp / "m.c3d", m, rate_hz=100.0)
    write_trc(tmp / "m.trc", m, rate_hz=100.0)
    joints = _joints_table()
    write_table(tmp / "joints.csv", joints)
    write_mot(tmp / "joints.mot", joints[["time_s", "phi1_rad", "phi2_rad", "s3_m"]])
    loads = pd.DataFrame({"frame": [0, 1], "time_s": [0.0, 0.01], "tau_phi1_nm": [1.5, np.nan]})
    for name in ("torques.csv", "motors.csv", "sar_joints.csv", "sar_forces.csv"):
        write_table(tmp / name, loads)
    write_table(tmp / "t_tipforce.csv", pd.DataFrame({"fdx_n": [0.1], "fdy_n": [-2.0], "fdz_n": [0.0]}))
    write_table(tmp / "batch.csv", pd.DataFrame({"trial": ["a"], "status": ["ok"], "rms_m": [0.001]}))
    cols = ("ax_m", "ay_m", "az_m", "bx_m", "by_m", "bz_m", "fx_n", "fy_n", "fz_n")
    write_table(tmp / "samples.csv", pd.DataFrame({c: [float(i), float(i) + 0.5] for i, c in enumerate(cols)}))
    (tmp / "trial").mkdir()
    return {
        "read_points2d": (lambda: mocap.read_points2d(tmp / "points2d.csv"), Observations2D),
        "read_markers3d": (lambda: mocap.read_markers3d(tmp / "markers3d.csv"), Markers3D),
        "read_kinematics": (lambda: mocap.read_kinematics(tmp / "kinematics.csv"), Kinematics),
        "read_joints": (lambda: mocap.read_joints(tmp / "joints.csv"), Joints),
        "read_torques": (lambda: mocap.read_torques(tmp / "torques.csv"), ResultTable),
        "read_motors": (lambda: mocap.read_motors(tmp / "motors.csv"), ResultTable),
        "read_sar_joints": (lambda: mocap.read_sar_joints(tmp / "sar_joints.csv"), ResultTable),
        "read_sar_forces": (lambda: mocap.read_sar_forces(tmp / "sar_forces.csv"), ResultTable),
        "read_tip_forces": (lambda: mocap.read_tip_forces(tmp / "t_tipforce.csv"), ResultTable),
        "read_batch_table": (lambda: mocap.read_batch_table(tmp / "batch.csv"), ResultTable),
        "read_sar_samples": (lambda: mocap.read_sar_samples(tmp / "samples.csv"), SarSamples),
        "read_c3d": (lambda: mocap.read_c3d(tmp / "m.c3d"), C3DPoints),
        "read_trc": (lambda: mocap.read_trc(tmp / "m.trc"), TRCMarkers),
        "read_mot": (lambda: mocap.read_mot(tmp / "joints.mot"), OpenSimTable),
        "read_trial": (lambda: mocap.read_trial(tmp / "trial"), TrialConfig),
    }


#: The readers that keep an untyped result, and why (docs/api.md says the same).
UNTYPED = {
    "read_result_table": "the untyped reader of any table of out/: the DataFrame path kept for scripts",
    "read_calibration_data": "calibration.json's raw body; CameraSet.load is its typed form",
}


def test_every_reader_returns_a_typed_object(tmp_path):
    """On main: read_joints, read_torques ... return DataFrames, read_sar_samples a bare tuple."""
    cases = _reader_cases(tmp_path)
    readers = {n for n in mocap.__all__ if n.startswith("read_")}
    assert readers == set(cases) | set(UNTYPED), "classify the new reader here and in docs/api.md"
    doc = API_DOC.read_text(encoding="utf-8")
    for name in UNTYPED:
        assert f"`{name}`" in doc or f"`mocap.{name}`" in doc, name
    for name, (read, kind) in cases.items():
        value = read()
        assert type(value) is kind and not isinstance(value, pd.DataFrame), name
        if hasattr(value, "to_dataframe"):
            assert isinstance(value.to_dataframe(), pd.DataFrame), name
        if name != "read_trial":          # TrialConfig: settings, no arrays, its dataclass repr
            assert len(repr(value)) < 600 and "array(" not in repr(value), (name, repr(value))


def test_robot_config_repr_leaves_out_the_urdf():
    cfg = mocap.load_robot_config("rcm")
    r = repr(cfg)
    assert r.startswith("RobotConfig(name=") and "<robot" not in r and len(r) < 600, r
    assert f"urdf_xml <text of {len(cfg.urdf_xml)} characters>" in r and repr(cfg.joint_names[0]) in r


def test_joints_typed_and_dataframe_access(tmp_path):
    from mocap.io.tables import write_table

    df = _joints_table()
    write_table(tmp_path / "joints.csv", df)
    j = mocap.read_joints(tmp_path / "joints.csv")
    # typed: arrays in SI units, status as codes
    np.testing.assert_allclose(j.q, df[["phi1_rad", "phi2_rad", "s3_m"]].to_numpy(), rtol=1e-8)
    np.testing.assert_allclose(j.dq, 2.0 * j.q, rtol=1e-8)
    np.testing.assert_allclose(j.ddq, 3.0 * j.q, rtol=1e-8)
    np.testing.assert_allclose(j.tip_m, df[["tip_x_m", "tip_y_m", "tip_z_m"]].to_numpy(), rtol=1e-8)
    np.testing.assert_allclose(j.phi2_rad, np.cos(df["time_s"]), rtol=1e-8)
    np.testing.assert_array_equal(j.status, [0, 0, 1, 2, 0])
    np.testing.assert_array_equal(j.near_singular, [False, True, False, False, False])
    np.testing.assert_array_equal(j.frames, np.arange(5))
    # what scripts did with the DataFrame of round 2 still works
    assert list(j.columns) == list(df.columns) and len(j) == 5 and "status" in j and list(j) == list(df.columns)
    assert isinstance(j["phi1_rad"], pd.Series) and j["status"].tolist() == df["status"].tolist()
    assert j[["phi1_rad", "s3_m"]].shape == (5, 2)
    pd.testing.assert_frame_equal(j.to_dataframe(), mocap.read_result_table(tmp_path / "joints.csv"),
                                  check_dtype=False)
    with pytest.warns(DeprecationWarning, match=r"to_dataframe\(\)\.loc"):
        assert j.loc[2, "status"] == "filled"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        j.nope  # noqa: B018
    # the copy is the user's: changing it leaves the typed table as it was
    d = j.to_dataframe()
    d["phi1_rad"] = 99.0
    assert not (j.phi1_rad == 99.0).any()
    # a table without the optional columns: None, not an error
    write_table(tmp_path / "bare.csv", df[["time_s", "phi1_rad", "phi2_rad", "s3_m"]])
    bare = mocap.read_joints(tmp_path / "bare.csv")
    assert bare.tip_m is None and bare.status is None and bare.frames is None and bare.q.shape == (5, 3)


def test_writers_take_the_typed_tables(tmp_path):
    from mocap.io.tables import write_table

    write_table(tmp_path / "joints.csv", _joints_table())
    j = mocap.read_joints(tmp_path / "joints.csv")
    mocap.write_mot(tmp_path / "j.mot", j)
    back = mocap.read_mot(tmp_path / "j.mot")
    np.testing.assert_allclose(back.data["phi1_rad"], j.phi1_rad, atol=1e-6)
    np.testing.assert_allclose(back.to_dataframe()["s3_m"], j.s3_m, atol=1e-6)
    mocap.write_simulink_mat(tmp_path / "j.mat", j, nan_policy="drop")
    mocap.write_mat(tmp_path / "t.mat", {"joints": j})
    from scipy.io import loadmat

    assert "joints" in loadmat(tmp_path / "j.mat") and "joints" in loadmat(tmp_path / "t.mat")


def test_sar_samples_still_unpack_as_four(tmp_path):
    cases = _reader_cases(tmp_path)
    s = cases["read_sar_samples"][0]()
    A, B, F, extra = s
    np.testing.assert_array_equal(A, [[0.0, 1.0, 2.0], [0.5, 1.5, 2.5]])
    np.testing.assert_array_equal(F, s.F_A_n)
    assert s.B_m is B and list(extra.columns) == []
    on_disk = pd.read_csv(tmp_path / "samples.csv")
    pd.testing.assert_frame_equal(s.to_dataframe(), on_disk, check_dtype=False)


@pytest.mark.parametrize("kind", ["markers3d", "kinematics", "points2d"])
def test_to_dataframe_is_the_table_the_writer_writes(tmp_path, kind):
    from mocap.io.kinematics import write_kinematics
    from mocap.io.markers3d import write_markers3d
    from mocap.io.points2d import write_points2d

    if kind == "markers3d":
        obj = _markers3d()
        write_markers3d(tmp_path / "f.csv", obj)
    elif kind == "kinematics":
        obj = _kinematics()
        write_kinematics(tmp_path / "f.csv", obj)
    else:
        cams, m = _cameras(), _markers3d()
        uv = cams.project(m.points_m)
        uv[1, 2, 0] = np.nan                                   # one sample not seen: no row
        obj = Observations2D(cams.names, m.markers, m.frames, uv)
        write_points2d(obj, tmp_path / "f.csv")
    on_disk = pd.read_csv(tmp_path / "f.csv")
    df = obj.to_dataframe()
    assert list(df.columns) == list(on_disk.columns) and len(df) == len(on_disk)
    for c in df.columns:
        if not pd.api.types.is_numeric_dtype(on_disk[c]):
            assert df[c].astype(str).tolist() == on_disk[c].astype(str).tolist(), c
        else:
            np.testing.assert_allclose(df[c].to_numpy(float), on_disk[c].to_numpy(float), atol=1e-4,
                                       equal_nan=True, err_msg=c)


# ----------------------------------------------------------------------------- the pipeline's defaults
#: (API function, its parameter, pipeline stage, the stage's parameter, stage value -> API value)
SAME_DEFAULTS = [
    *[("mocap.pipeline.steps_camera.triangulate_trial", p, "triangulate", p, None)
      for p in ("weighting", "reject_outliers", "outlier_threshold_px", "gross_error_px", "uncertainty",
                "pixel_sd_px")],
    *[("mocap.camera.triangulate.triangulate_dlt", p, "triangulate", p, None)
      for p in ("weighting", "reject_outliers", "outlier_threshold_px")],
    *[("mocap.conditioning.gaps.fill_gaps_lagrange", p, "fill", p, None) for p in ("max_gap_s", "order", "neighbours")],
    ("mocap.conditioning.gaps.fill_gaps_linear", "max_gap_s", "fill", "max_gap_s", None),
    *[("mocap.conditioning.filters.lowpass_butterworth", p, "lowpass", p, None)
      for p in ("cutoff_hz", "order", "dual_pass_correction")],
    *[("mocap.conditioning.metrics.skill_metrics", p, "metrics", p, None)
      for p in ("idle_threshold_m_s", "peak_prominence_m_s")],
    *[(f"mocap.robot.rcm.{f}", "max_phi2_rad", "rcm", "max_phi2_deg", math.radians)
      for f in ("inverse_kinematics", "ik_from_tip")],
    *[(f"mocap.robot.rcm.{f}", "min_s3_m", "rcm", "min_s3_m", None) for f in ("inverse_kinematics", "ik_from_tip")],
    ("mocap.robot.trocar.estimate_trocar", "min_excursion_deg", "rcm", "min_excursion_deg", None),
    *[("mocap.robot.dynamics.run_dynamics", p, "dynamics", p, None)
      for p in ("mode", "method", "simulate", "servo_rate_hz", "reference")],
    ("mocap.io.c3d.write_c3d", "units", "export_markers", "units", None),
    ("mocap.io.opensim.write_trc", "units", "export_markers", "units", None),
    ("mocap.io.opensim.write_mot", "nan_policy", "export", "nan_policy", None),
]

#: Where an API function keeps a default of its own, and why; docs/api.md ("Defaults") lists each.
#: (function, parameter, its default, the stage, the stage's parameter)
OWN_DEFAULTS = [
    ("mocap.camera.triangulate.triangulate_dlt", "gross_error_px", None, "triangulate", "gross_error_px"),
    ("mocap.conditioning.filters.lowpass_butterworth", "short_segments", "error", "lowpass", "short_segments"),
    ("mocap.io.matlab.write_simulink_mat", "nan_policy", "error", "export", "nan_policy"),
]


def _function(dotted):
    module, name = dotted.rsplit(".", 1)
    return getattr(importlib.import_module(module), name)


def _default(f, name):
    return inspect.signature(f).parameters[name].default


def _stage_default(stage, name):
    from mocap.pipeline.registry import STEPS

    d = _default(STEPS[stage], name)
    return list(d) if isinstance(d, tuple) else d


@pytest.mark.parametrize("func, param, stage, stage_param, convert", SAME_DEFAULTS,
                         ids=[f"{r[0].rsplit('.', 1)[1]}.{r[1]}" for r in SAME_DEFAULTS])
def test_api_functions_take_the_pipelines_defaults(func, param, stage, stage_param, convert):
    """On main: triangulate_trial's uncertainty is False, the stage's True."""
    mine, theirs = _default(_function(func), param), _stage_default(stage, stage_param)
    if convert is not None and theirs is not None:
        theirs = convert(theirs)
    if isinstance(mine, float) or isinstance(theirs, float):
        assert mine == pytest.approx(theirs), (func, param)
    else:
        assert mine == theirs, (func, param, mine, theirs)


def test_the_defaults_that_differ_are_the_documented_ones():
    doc = API_DOC.read_text(encoding="utf-8")
    section = doc.split("## Defaults", 1)[1].split("\n## ", 1)[0]
    for func, param, mine, stage, stage_param in OWN_DEFAULTS:
        assert _default(_function(func), param) == mine, (func, param)
        name = func.rsplit(".", 1)[1]
        assert f"`{name}`" in section and f"`{param}" in section, (name, param)
    theirs = _stage_default("lowpass", "short_segments"), _stage_default("export", "nan_policy")
    assert theirs == ("drop", "drop")          # the stages' values the section quotes
    assert '"drop"' in section


# ----------------------------------------------------------------------------- cited names resolve
_CITED = re.compile(r"(?<![\w./-])mocap(?:\.[A-Za-z_]\w*)+(?![\w/-])")


def _docstrings(path: Path):
    """Every string statement of a module: module, class, function and attribute docstrings."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            yield node.lineno, node.value.value


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    obj = mocap
    for i in range(1, len(parts)):
        try:
            obj = getattr(obj, parts[i])
            continue
        except AttributeError:
            pass
        name = ".".join(parts[:i + 1])
        try:
            if importlib.util.find_spec(name) is None:
                return False
        except (ImportError, ValueError):
            return False
        if i == len(parts) - 1:
            return True
        obj = importlib.import_module(name)
    return True


def _cited_names():
    cited = {}
    for path in sorted((ROOT / "mocap").rglob("*.py")):
        for line, text in _docstrings(path):
            for name in _CITED.findall(text):
                cited.setdefault(name.rstrip("."), f"{path.relative_to(ROOT)}:{line}")
    for n, line in enumerate(API_DOC.read_text(encoding="utf-8").splitlines(), 1):
        for name in _CITED.findall(line):
            cited.setdefault(name.rstrip("."), f"docs/api.md:{n}")
    return cited


def test_every_dotted_name_cited_in_docstrings_and_api_md_resolves():
    """On main: ``mocap.triangulate.triangulate_dlt`` (CameraSet.triangulate), ``mocap.errors``,
    ``mocap.servo``, ``mocap.tracking`` ... name no module."""
    cited = _cited_names()
    assert len(cited) > 50                       # the scan finds the names (mocap.core.errors ...)
    broken = {name: where for name, where in cited.items() if not _resolves(name)}
    assert not broken, f"cited names that do not resolve: {broken}"


def test_the_resolver_is_not_fooled():
    assert _resolves("mocap.core.errors.InputFileError") and _resolves("mocap.CameraSet.load")
    assert _resolves("mocap.sar.sensor_noise_cov") and _resolves("mocap.io.results")
    for wrong in ("mocap.triangulate", "mocap.errors.InputFileError", "mocap.core.errors.Nope", "mocap.servo"):
        assert not _resolves(wrong), wrong
    assert _CITED.findall("format `mocap.calibration/1`, see :func:`~mocap.io.results.read_joints`.") == [
        "mocap.io.results.read_joints"]
