"""OpenSim TRC and MOT/STO files (mocap.io.opensim)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest

from conftest import real_data_path

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning
from mocap.io.markers3d import Markers3D
from mocap.io.opensim import read_mot, read_sto, read_trc, write_mot, write_sto, write_trc


def trajectory(T=30, rate=120.0, seed=3):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.8, 1.2, size=(T, 3, 3))
    pts[5:9, 0] = np.nan  # first marker missing
    pts[12, 2] = np.nan  # last marker missing: the row ends with empty cells
    pts[20:, 1] = np.nan  # trailing gap
    frames = np.arange(T) + 4  # a cropped trial
    return Markers3D(frames, frames / rate, ("Tool:T1", "T2 distal", "tip"), pts,
                     np.full((T, 3), np.nan), np.full((T, 3), -1))


# --------------------------------------------------------------------------------------
# TRC
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("units, tol", [("mm", 1e-9), ("m", 1e-9)])
def test_trc_round_trip_keeps_values_gaps_names_frames(tmp_path, units, tol):
    m = trajectory()
    path = tmp_path / "t.trc"
    write_trc(path, m, rate_hz=120.0, units=units)
    back = read_trc(path)
    b = back.markers3d
    assert back.rate_hz == 120.0 and back.units == units
    assert b.markers == m.markers
    assert np.array_equal(b.frames, m.frames) and np.allclose(b.time_s, m.time_s, rtol=0, atol=1e-9)
    assert np.array_equal(np.isnan(b.points_m), np.isnan(m.points_m))
    assert np.nanmax(np.abs(b.points_m - m.points_m)) < tol


def test_trc_layout_is_what_opensim_expects(tmp_path):
    m = trajectory(T=30)
    path = tmp_path / "layout.trc"
    write_trc(path, m, rate_hz=120.0)
    lines = path.read_text().split("\n")
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    assert lines[1].split("\t") == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units",
                                    "OrigDataRate", "OrigDataStartFrame", "OrigNumFrames"]
    assert lines[2].split("\t") == ["120", "120", "30", "3", "mm", "120", "5", "30"]
    assert [c for c in lines[3].split("\t") if c] == ["Frame#", "Time", "Tool:T1", "T2 distal", "tip"]
    assert [c for c in lines[4].split("\t") if c] == [f"{a}{i}" for i in (1, 2, 3) for a in "XYZ"]
    assert lines[5] == ""
    rows = [r for r in lines[6:] if r]
    assert len(rows) == 30
    for r in rows:  # OpenSim's tokenizer: every value ends with a tab, so 2 + 3M cells even when empty
        assert r.count("\t") == 2 + 9 and r.endswith("\t")
    first = rows[0].split("\t")
    assert first[0] == "5" and float(first[1]) == pytest.approx(4 / 120)  # Frame# = frame + 1
    assert float(first[2]) == pytest.approx(m.points_m[0, 0, 0] * 1e3, abs=1e-6)  # mm
    row12 = rows[12].split("\t")
    assert row12[8:11] == ["", "", ""]  # missing last marker as empty cells


def test_pyomeca_trc_reads_and_matches_its_c3d_counterpart():
    d = real_data_path("pyomeca-markers-analogs")
    with pytest.warns(MocapWarning, match="NumFrames is 652 but the file has 93"):
        trc = read_trc(d / "markers.trc")
    m = trc.markers3d
    assert m.points_m.shape == (93, 51, 3) and trc.rate_hz == 100.0 and trc.units == "mm"
    assert m.frames[0] == 0 and m.time_s[1] == pytest.approx(0.01)
    assert m.points_m[0, 0] == pytest.approx([0.7337041, 0.0809832, 0.1918668])  # "733.7041,80.9832,191.8668" mm
    assert np.isfinite(m.points_m).all()

    from mocap.io.c3d import read_c3d

    c3d = read_c3d(d / "markers_analogs.c3d").markers3d
    # same subject and box, different trial (PROVENANCE): the same 51 markers, named without the
    # "Daphnee:" prefix and with "boite_" for "boite:"
    to_trc = {lab: lab.split(":", 1)[1] if lab.startswith("Daphnee:") else lab.replace(":", "_") for lab in c3d.markers}
    assert set(to_trc.values()) == set(m.markers)
    # the box is rigid: its 28 inter-marker distances agree between the two files (measured: <= 0.64 mm)
    box = [k for k, lab in enumerate(c3d.markers) if lab.startswith("boite:")]
    assert len(box) == 8
    diffs, dists = [], []
    for a, b in itertools.combinations(box, 2):
        ta, tb = m.markers.index(to_trc[c3d.markers[a]]), m.markers.index(to_trc[c3d.markers[b]])
        d_c3d = np.nanmedian(np.linalg.norm(c3d.points_m[:, a] - c3d.points_m[:, b], axis=1))
        d_trc = np.median(np.linalg.norm(m.points_m[:, ta] - m.points_m[:, tb], axis=1))
        diffs.append(d_c3d - d_trc)
        dists.append(d_trc)
    assert np.max(np.abs(diffs)) < 1.5e-3
    assert 0.030 < min(dists) and max(dists) < 0.51  # 35-502 mm (PROVENANCE): units really converted


def test_trc_variants_space_separated_nan_cells_short_rows(tmp_path):
    text = (
        "PathFileType 4 (X/Y/Z) x.trc\n"
        "DataRate CameraRate NumFrames NumMarkers Units OrigDataRate OrigDataStartFrame OrigNumFrames\n"
        "50 50 2 2 m 50 1 2\n"
        "Frame# Time A B\n"
        "X1 Y1 Z1 X2 Y2 Z2\n"
        "1 0.00 1 2 3 4 5 6\n"
        "2 0.02 NaN NaN NaN 7 8 9\n"
    )
    p = tmp_path / "space.trc"
    p.write_text(text)
    m = read_trc(p).markers3d
    assert m.markers == ("A", "B")
    assert np.isnan(m.points_m[1, 0]).all() and m.points_m[1, 1] == pytest.approx([7, 8, 9])
    tab = tmp_path / "short.trc"
    tab.write_text(text.replace(" ", "\t").replace("2\t0.02\tNaN\tNaN\tNaN\t7\t8\t9", "2\t0.02\t1\t1\t1"))
    m = read_trc(tab).markers3d
    assert np.isnan(m.points_m[1, 1]).all() and m.points_m[1, 0] == pytest.approx([1, 1, 1])


def _trc_text(names="A\t\t\tB\t\t", n_markers=2, row="1\t0\t1\t2\t3\t4\t5\t6"):
    return ("PathFileType\t4\t(X/Y/Z)\tx.trc\n"
            "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
            f"100\t100\t1\t{n_markers}\tmm\t100\t1\t1\n"
            f"Frame#\tTime\t{names}\n\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\n{row}\n")


@pytest.mark.parametrize("kwargs, match, row", [
    (dict(n_markers=3), "NumMarkers is 3 but line 4 names 2", 4),
    (dict(names="A\t\t\tA\t\t"), "duplicate marker name 'A'", 4),
    (dict(row="1\t0\t1\tabc\t3\t4\t5\t6"), "not a number: 'abc'", 7),
    (dict(row="1.5\t0\t1\t2\t3\t4\t5\t6"), "whole number", 7),
    (dict(row="1\t0\t1\t2\t3\t4\t5\t6\t7"), "expected 8", 7),
])
def test_trc_errors_name_file_and_row(tmp_path, kwargs, match, row):
    p = tmp_path / "bad.trc"
    p.write_text(_trc_text(**kwargs))
    with pytest.raises(InputFileError, match=match) as exc:
        read_trc(p)
    assert exc.value.row == row and str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_trc_bad_units_and_not_a_trc(tmp_path):
    p = tmp_path / "u.trc"
    p.write_text(_trc_text().replace("\tmm\t", "\tinch\t"))
    with pytest.raises(InputFileError, match="unknown units 'inch'"):
        read_trc(p)
    q = tmp_path / "n.trc"
    q.write_text("frame,x\n1,2\n")
    with pytest.raises(InputFileError, match="PathFileType"):
        read_trc(q)
    with pytest.raises(MocapValueError, match="units"):
        write_trc(tmp_path / "w.trc", trajectory(), rate_hz=100.0, units="cm")


# --------------------------------------------------------------------------------------
# MOT / STO
# --------------------------------------------------------------------------------------
def joints(N=50, rate=100.0):
    t = np.arange(N) / rate
    df = pd.DataFrame({
        "frame": np.arange(N),
        "time_s": t,
        "phi1_rad": 0.3 * np.sin(2 * np.pi * t),
        "phi2_rad": -0.2 + 0.1 * np.cos(2 * np.pi * t),
        "s3_m": 0.12 + 0.01 * t,
        "phi1_rad_s": 0.6 * np.pi * np.cos(2 * np.pi * t),
        "status": ["measured"] * N,
    })
    df.loc[7, "phi2_rad"] = np.nan
    return df


def _mot_numbers(path):
    lines = path.read_text().splitlines()
    end = lines.index("endheader")
    header = dict(line.split("=", 1) for line in lines[1:end] if "=" in line)
    labels = lines[end + 1].split("\t")
    data = np.array([[float(c) for c in r.split("\t")] for r in lines[end + 2:]])
    return lines[0], header, labels, data


def test_mot_in_degrees_layout_and_round_trip(tmp_path):
    df = joints()
    path = tmp_path / "joints.mot"
    write_mot(path, df)
    name, header, labels, data = _mot_numbers(path)
    assert name == "joints" and header["inDegrees"] == "yes"
    assert header["nRows"] == "50" and header["nColumns"] == "5"
    assert labels == ["time", "phi1", "phi2", "s3", "phi1_deg_s"]  # frame and status are not coordinates
    assert np.allclose(data[:, 1], np.degrees(df["phi1_rad"]), rtol=1e-15)
    assert np.allclose(data[:, 3], df["s3_m"], rtol=1e-15)  # translations stay in metres
    assert np.allclose(data[:, 4], np.degrees(df["phi1_rad_s"]), rtol=1e-15)
    assert np.isnan(data[7, 2]) and "NaN" in path.read_text().splitlines()[7 + 8]
    back = read_mot(path)
    assert back.in_degrees and back.name == "joints"
    assert list(back.data.columns) == ["time_s", "phi1_rad", "phi2_rad", "s3_m", "phi1_rad_s"]
    cols = list(back.data.columns)
    assert np.allclose(back.data.to_numpy(), df[cols].to_numpy(), rtol=1e-14, atol=0, equal_nan=True)


def test_sto_in_radians(tmp_path):
    df = joints()
    path = tmp_path / "joints.sto"
    write_sto(path, df, in_degrees=False, columns=["phi1_rad", "s3_m"])
    _, header, labels, data = _mot_numbers(path)
    assert header["inDegrees"] == "no" and labels == ["time", "phi1", "s3"]
    assert np.array_equal(data[:, 1], df["phi1_rad"].to_numpy())  # 17 significant digits: exact
    back = read_sto(path).data
    assert np.array_equal(back["phi1_rad"].to_numpy(), df["phi1_rad"].to_numpy())


def test_foreign_opensim_files(tmp_path):
    ik = tmp_path / "ik.mot"
    ik.write_text("Coordinates\nversion=1\nnRows=2\nnColumns=3\ninDegrees=yes\n\nUnits are S.I. units\n"
                  "endheader\ntime\tpelvis_tilt\tpelvis_tx\n0.00\t90\t0.5\n0.01\t-45\t0.6\n")
    t = read_mot(ik, rotational=["pelvis_tilt"])
    assert t.name == "Coordinates" and t.in_degrees
    assert list(t.data.columns) == ["time_s", "pelvis_tilt_rad", "pelvis_tx"]
    assert t.data["pelvis_tilt_rad"].tolist() == pytest.approx([math.pi / 2, -math.pi / 4])
    assert t.data["pelvis_tx"].tolist() == [0.5, 0.6]
    raw = read_mot(ik)  # without knowing which columns are angles: values unchanged
    assert raw.data["pelvis_tilt"].tolist() == [90, -45]
    v4 = tmp_path / "states.sto"
    v4.write_text("inDegrees=no\nDataType=double\nversion=3\nOpenSimVersion=4.4\nendheader\n"
                  "time\tq\n0\t0.1\n1\t0.2\n")
    s = read_sto(v4, rotational=["q"])
    assert not s.in_degrees and s.data["q_rad"].tolist() == [0.1, 0.2] and s.metadata["OpenSimVersion"] == "4.4"


@pytest.mark.parametrize("text, match", [
    ("x\nnRows=1\ntime\tq\n0\t1\n", "endheader"),
    ("x\nendheader\nq\ttime\n0\t1\n", "first column must be 'time'"),
    ("x\nnColumns=3\nendheader\ntime\tq\n0\t1\n", "nColumns is 3"),
    ("x\nendheader\ntime\tq\n0\t1\n1\t2\t3\n", "3 cells, expected 2"),
    ("x\nendheader\ntime\tq\n0\tone\n", "not a number: 'one'"),
])
def test_mot_errors(tmp_path, text, match):
    p = tmp_path / "bad.mot"
    p.write_text(text)
    with pytest.raises(InputFileError, match=match) as exc:
        read_mot(p)
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_mot_writer_refuses_clashing_names(tmp_path):
    df = pd.DataFrame({"time_s": [0.0, 1.0], "q_rad": [0.0, 1.0], "q_m": [0.0, 1.0]})
    with pytest.raises(MocapValueError, match="share the OpenSim name"):
        write_mot(tmp_path / "c.mot", df)
    with pytest.raises(MocapValueError, match="time_s"):
        write_mot(tmp_path / "c.mot", df.drop(columns="time_s"))
    assert not list(tmp_path.iterdir())
