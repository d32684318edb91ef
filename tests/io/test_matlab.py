"""MATLAB export (mocap.io.matlab), read back with scipy.io.loadmat."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.io import loadmat

from mocap.core.errors import MocapValueError
from mocap.io.matlab import matlab_name, unit_from_name, write_mat, write_simulink_mat


def joints(N=40, rate=100.0):
    t = np.arange(N) / rate
    return pd.DataFrame({
        "frame": np.arange(N),
        "time_s": t,
        "phi1_rad": 0.3 * np.sin(2 * np.pi * t),
        "phi2_rad": 0.1 * np.cos(2 * np.pi * t),
        "s3_m": 0.12 + 0.01 * t,
        "phi1_rad_s2": -1.2 * np.pi ** 2 * np.sin(2 * np.pi * t),
        "status": ["measured"] * (N - 1) + ["filled"],
    })


def test_tables_become_structs_with_t_fields_and_units(tmp_path):
    df = joints()
    markers = pd.DataFrame({"time_s": df["time_s"], "Daphnee:C7_x_m": np.linspace(0, 1, len(df))})
    R = np.arange(9.0).reshape(3, 3)
    path = tmp_path / "trial.mat"
    write_mat(path, {"joints": df, "markers": markers, "frame_rotation": R},
              units={"frame_rotation": "1", "joints": {"frame": "sample"}})
    S = loadmat(path)  # the plain MATLAB view: 1x1 struct arrays, N x 1 columns
    j = S["joints"][0, 0]
    assert j["t"].shape == (40, 1) and np.array_equal(j["t"][:, 0], df["time_s"])
    for col in ("phi1_rad", "phi2_rad", "s3_m", "phi1_rad_s2", "frame"):
        assert j[col].shape == (40, 1) and np.array_equal(j[col][:, 0], df[col])
    assert [str(s[0]) for s in j["status"][:, 0]][-2:] == ["measured", "filled"]
    assert np.array_equal(S["frame_rotation"], R)
    u = loadmat(path, simplify_cells=True)["units"]
    assert u["joints"]["t"] == "s" and u["joints"]["phi1_rad"] == "rad" and u["joints"]["s3_m"] == "m"
    assert u["joints"]["phi1_rad_s2"] == "rad/s^2" and u["joints"]["frame"] == "sample"
    assert u["frame_rotation"] == "1"
    mk = loadmat(path, simplify_cells=True)["markers"]
    assert "Daphnee_C7_x_m" in mk and np.atleast_1d(mk["columns"]).tolist() == ["Daphnee:C7_x_m"]  # original name kept
    assert u["markers"]["Daphnee_C7_x_m"] == "m"


def test_names_and_units_helpers():
    assert matlab_name("Daphnee:C7") == "Daphnee_C7" and matlab_name("3d") == "x3d"
    assert len(matlab_name("a" * 100)) == 63
    assert [unit_from_name(n) for n in ("time_s", "s3_m_s", "tau_phi1_nm", "f_s3_n", "status")] == \
        ["s", "m/s", "N*m", "N", ""]


def test_write_mat_refuses_bad_variable_names(tmp_path):
    with pytest.raises(MocapValueError, match="not a valid MATLAB variable name"):
        write_mat(tmp_path / "x.mat", {"2joints": joints()})
    with pytest.raises(MocapValueError, match="reserved"):
        write_mat(tmp_path / "x.mat", {"units": joints()})
    assert not list(tmp_path.iterdir())


def test_simulink_file_structure_with_time_and_tx_matrices(tmp_path):
    df = joints()
    path = tmp_path / "joint_inputs.mat"
    write_simulink_mat(path, df)
    S = loadmat(path)
    assert S["time"].shape == (40, 1) and np.array_equal(S["time"][:, 0], df["time_s"])
    js = S["joints"][0, 0]
    assert np.array_equal(js["time"][:, 0], df["time_s"])
    sig = js["signals"][0, 0]
    assert sig["values"].shape == (40, 3)
    assert np.array_equal(sig["values"], df[["phi1_rad", "phi2_rad", "s3_m"]].to_numpy())
    assert float(sig["dimensions"].squeeze()) == 3.0
    for col in ("phi1_rad", "phi2_rad", "s3_m"):  # [t, x] for one From Workspace block per joint
        assert S[col].shape == (40, 2) and S[col].dtype == np.float64
        assert np.array_equal(S[col][:, 0], df["time_s"]) and np.array_equal(S[col][:, 1], df[col])
    simple = loadmat(path, simplify_cells=True)
    assert list(simple["joints_labels"]) == ["phi1_rad", "phi2_rad", "s3_m"]
    assert list(simple["joints_units"]) == ["rad", "rad", "m"]


def test_simulink_needs_finite_increasing_data(tmp_path):
    df = joints()
    df.loc[[5, 6], "phi2_rad"] = np.nan
    with pytest.raises(MocapValueError, match=r"2 row\(s\) with NaN/Inf \(first at row 5, time 0.05 s; columns \['phi2_rad'\]\)"):
        write_simulink_mat(tmp_path / "s.mat", df)
    write_simulink_mat(tmp_path / "s.mat", df, nan_policy="drop")
    S = loadmat(tmp_path / "s.mat")
    assert S["time"].shape == (38, 1) and np.isfinite(S["joints"][0, 0]["signals"][0, 0]["values"]).all()
    assert 0.05 not in S["time"][:, 0]
    bad = joints()
    bad.loc[3, "time_s"] = bad.loc[2, "time_s"]
    with pytest.raises(MocapValueError, match="strictly increasing"):
        write_simulink_mat(tmp_path / "t.mat", bad)
    with pytest.raises(MocapValueError, match="not in the table"):
        write_simulink_mat(tmp_path / "t.mat", df, columns=("phi1_rad", "q9_rad"))
