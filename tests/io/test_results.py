"""Readers of the pipeline's result tables (mocap.io.results): round trips through the writer,
unit columns as floats, and one-line errors naming file, row and column."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mocap.core.errors import InputFileError
from mocap.io import results
from mocap.io.tables import write_table


def _joints(n=4):
    t = np.arange(n) / 100.0
    return pd.DataFrame({"frame": np.arange(n), "time_s": t, "phi1_rad": np.sin(t), "phi2_rad": np.cos(t),
                         "s3_m": 0.1 + t, "status": ["measured"] * (n - 1) + ["filled"]})


def test_joints_round_trip(tmp_path):
    df = _joints()
    df.loc[2, "phi2_rad"] = np.nan
    write_table(tmp_path / "joints.csv", df)
    back = results.read_joints(tmp_path / "joints.csv")
    assert list(back.columns) == list(df.columns)
    np.testing.assert_allclose(back["phi2_rad"], df["phi2_rad"], rtol=1e-8)   # 9 significant digits
    assert back["status"].tolist() == df["status"].tolist()


def test_result_tables_read_unit_columns_as_floats(tmp_path):
    df = pd.DataFrame({"frame": [0, 1], "time_s": [0.0, 0.01], "tau_phi1_nm": [1.5, np.nan],
                       "s3_voltage_v": [3.0, 4.0], "s3_saturated": [False, True]})
    for name, read in (("torques.csv", results.read_torques), ("motors.csv", results.read_motors),
                       ("sar_forces.csv", results.read_sar_forces), ("sar_joints.csv", results.read_sar_joints)):
        write_table(tmp_path / name, df)
        back = read(tmp_path / name)
        assert back["frame"].dtype == np.int64 and back["tau_phi1_nm"].dtype == float
        assert np.isnan(back["tau_phi1_nm"][1]) and back["s3_voltage_v"].tolist() == [3.0, 4.0]


def test_bad_cell_names_file_row_and_column(tmp_path):
    p = tmp_path / "torques.csv"
    p.write_text("frame,time_s,tau_phi1_nm\n0,0.0,1.0\n1,0.01,abc\n")
    with pytest.raises(InputFileError, match=r"torques.csv.*row 3.*tau_phi1_nm|torques.csv.*tau_phi1_nm.*row 3"):
        results.read_torques(p)
    with pytest.raises(InputFileError, match="missing column"):
        results.read_joints(p)
    with pytest.raises(InputFileError, match="file not found"):
        results.read_motors(tmp_path / "absent.csv")


def test_tip_forces_and_batch_table(tmp_path):
    write_table(tmp_path / "t_tipforce.csv", pd.DataFrame({"fdx_n": [0.1], "fdy_n": [-2.0], "fdz_n": [0.0],
                                                             "valid": [1], "reason": [""]}))
    assert results.read_tip_forces(tmp_path / "t_tipforce.csv")["fdy_n"].tolist() == [-2.0]
    write_table(tmp_path / "batch.csv", pd.DataFrame({"trial": ["a", "b"], "status": ["ok", "failed"],
                                                      "reason": ["", "bad"], "rms_m": [0.001, np.nan]}))
    b = results.read_batch_table(tmp_path / "batch.csv")
    assert b["status"].tolist() == ["ok", "failed"] and b["rms_m"].dtype == float
