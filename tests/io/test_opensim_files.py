"""TRC and MOT/STO files as OpenSim itself writes and ships them, read by mocap.io.opensim.

OpenSim (the ``opensim`` package, when installed) is the reference: the files are written
with its adapters or read back with them, never with mocap's writers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocap.io.opensim import read_mot, read_trc

# Layout of OpenSim's Rajagopal example motion_capture_walk.trc: two tabs between the
# header keys' values, marker names followed by empty cells, an empty cell for a gap,
# a tab after every value.
DOUBLE_TAB_TRC = (
    "PathFileType\t4\t(X/Y/Z)\tmotion_capture_walk.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
    "100\t\t100\t\t3\t\t2\t\tmm\t\t100\t\t1\t\t3\n"
    "Frame#\tTime\tC7\t\t\tR.ASIS\t\t\n"
    "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
    "\n"
    "1\t0.00\t10.5\t1400.25\t-3.0\t120.0\t950.5\t80.0\t\n"
    "2\t0.01\t11.5\t1401.25\t-3.5\t\t\t\t\n"
    "3\t0.02\t12.5\t1402.25\t-4.0\t122.0\t951.5\t82.0\t\n"
)
EXPECTED_MM = np.array([[[10.5, 1400.25, -3.0], [120.0, 950.5, 80.0]],
                        [[11.5, 1401.25, -3.5], [np.nan] * 3],
                        [[12.5, 1402.25, -4.0], [122.0, 951.5, 82.0]]])


def test_double_tab_header_as_in_opensims_example(tmp_path):
    """Refused on main: the empty cells shifted the values (NumMarkers read as '100')."""
    path = tmp_path / "motion_capture_walk.trc"
    path.write_text(DOUBLE_TAB_TRC)
    t = read_trc(path)
    assert t.rate_hz == 100.0 and t.units == "mm" and t.header["NumFrames"] == "3"
    assert t.markers3d.markers == ("C7", "R.ASIS")
    assert np.allclose(t.markers3d.points_m * 1e3, EXPECTED_MM, equal_nan=True, rtol=0, atol=1e-9)
    assert np.allclose(t.markers3d.time_s, [0.0, 0.01, 0.02])


def test_double_tab_trc_reads_the_same_in_opensim(tmp_path):
    osim = pytest.importorskip("opensim")
    path = tmp_path / "walk.trc"
    path.write_text(DOUBLE_TAB_TRC)
    table = osim.TimeSeriesTableVec3(str(path))  # OpenSim's TRCFileAdapter
    assert list(table.getColumnLabels()) == ["C7", "R.ASIS"]
    ref = np.array([[[table.getRowAtIndex(i)[j][k] for k in range(3)] for j in range(2)] for i in range(3)])
    ours = read_trc(path).markers3d.points_m * 1e3
    assert np.allclose(ours, ref, equal_nan=True, rtol=0, atol=1e-9)


def test_files_written_by_opensims_adapters(tmp_path):
    osim = pytest.importorskip("opensim")
    trc = osim.TimeSeriesTableVec3()
    trc.setColumnLabels(["A", "B"])
    for i in range(4):
        trc.appendRow(0.01 * i, osim.RowVectorVec3([osim.Vec3(1.0 + i, 2.0, 3.0), osim.Vec3(math.nan, 5.0, 6.0)]))
    trc.addTableMetaDataString("DataRate", "100")
    trc.addTableMetaDataString("Units", "mm")
    osim.TRCFileAdapter().write(trc, str(tmp_path / "os.trc"))
    t = read_trc(tmp_path / "os.trc")
    assert t.markers3d.markers == ("A", "B") and t.rate_hz == 100.0
    assert np.allclose(t.markers3d.points_m[:, 0, 0], [1e-3, 2e-3, 3e-3, 4e-3])
    assert np.isnan(t.markers3d.points_m[:, 1]).all()

    sto = osim.TimeSeriesTable()
    sto.setColumnLabels(["knee_angle_r", "pelvis_tx"])
    for i in range(4):
        sto.appendRow(0.01 * i, osim.RowVector([10.0 * i, 0.5]))
    sto.addTableMetaDataString("inDegrees", "yes")
    osim.STOFileAdapter().write(sto, str(tmp_path / "os.mot"))
    m = read_mot(tmp_path / "os.mot", rotational=["knee_angle_r"])
    assert m.in_degrees
    assert np.allclose(m.data["knee_angle_r_rad"], np.radians([0, 10, 20, 30]))
    assert np.allclose(m.data["pelvis_tx"], 0.5) and np.allclose(m.data["time_s"], [0, 0.01, 0.02, 0.03])
