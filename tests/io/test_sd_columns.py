"""markers3d.csv and kinematics.csv with and without the _sd columns (formats.md, Round 2)."""

import numpy as np

from mocap.core.types import Kinematics, Markers3D
from mocap.core.vocabulary import MARKERS3D_COLUMNS, sd_column
from mocap.io.kinematics import read_kinematics, write_kinematics
from mocap.io.markers3d import read_markers3d, write_markers3d


def test_sd_column_names_follow_the_contract():
    assert [sd_column(c) for c in ("x_m", "vx_m_s", "ax_m_s2", "jx_m_s3", "phi1_rad", "phi1_rad_s", "s3_m",
                                   "tip_x_m")] == ["x_sd_m", "vx_sd_m_s", "ax_sd_m_s2", "jx_sd_m_s3", "phi1_sd_rad",
                                                   "phi1_sd_rad_s", "s3_sd_m", "tip_x_sd_m"]


def _markers(cov=None):
    T, M = 4, 2
    pts = np.arange(T * M * 3, dtype=float).reshape(T, M, 3) / 10
    pts[2, 1] = np.nan
    return Markers3D(np.arange(T), np.arange(T) / 100.0, ("A", "B"), pts, np.full((T, M), 0.5),
                     np.full((T, M), 3), covariance_m2=cov)


def test_markers3d_round_trip_with_and_without_sd(tmp_path):
    plain = tmp_path / "plain.csv"
    write_markers3d(plain, _markers())
    assert plain.read_text().splitlines()[0] == ",".join(MARKERS3D_COLUMNS)
    assert read_markers3d(plain).covariance_m2 is None
    cov = np.zeros((4, 2, 3, 3))
    cov[..., [0, 1, 2], [0, 1, 2]] = np.array([1e-6, 4e-6, 9e-6])
    cov[2, 1] = np.nan
    with_sd = tmp_path / "sd.csv"
    write_markers3d(with_sd, _markers(cov))
    assert with_sd.read_text().splitlines()[0].endswith(",x_sd_m,y_sd_m,z_sd_m")
    back = read_markers3d(with_sd)
    np.testing.assert_allclose(back.sd_m[0, 0], [1e-3, 2e-3, 3e-3])
    assert np.isnan(back.sd_m[2, 1]).all()


def _kinematics(with_sd):
    T, M = 5, 1
    x = np.random.default_rng(0).normal(size=(T, M, 3))
    st = np.zeros((T, M), np.int8)
    sd = {"position_sd_m": np.full((T, M, 3), 1e-3), "velocity_sd_m_s": np.full((T, M, 3), 2e-2),
          "acceleration_sd_m_s2": np.full((T, M, 3), 0.3), "jerk_sd_m_s3": np.full((T, M, 3), 4.0)} if with_sd else {}
    return Kinematics(np.arange(T), np.arange(T) / 100.0, ("A",), x, x, x, x, x, st, st, st, st, **sd)


def test_kinematics_round_trip_with_and_without_sd(tmp_path):
    p = tmp_path / "k.csv"
    write_kinematics(p, _kinematics(False))
    assert "_sd_" not in p.read_text().splitlines()[0]
    assert read_kinematics(p).velocity_sd_m_s is None
    write_kinematics(p, _kinematics(True))
    header = p.read_text().splitlines()[0].split(",")
    assert {"x_sd_m", "vx_sd_m_s", "ax_sd_m_s2", "jz_sd_m_s3"} <= set(header)
    k = read_kinematics(p)
    np.testing.assert_allclose(k.jerk_sd_m_s3, 4.0)
    np.testing.assert_allclose(k.position_sd_m, 1e-3)
