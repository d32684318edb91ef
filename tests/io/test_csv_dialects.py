"""CSV inputs in the dialects Excel, LibreOffice and Google Sheets write (issue 27, item 3).

Every CSV reader is given its normal comma file and the same table rewritten by this test
in another dialect (semicolons, tabs, decimal commas quoted and not, a byte-order mark,
CRLF, Excel's trailing empty cells, UTF-16): it must return the same values. The
rewriting is the csv module's, independent of mocap. Ambiguous files are refused in one
line naming the file, the row and what was expected; the hints for missing columns and
unknown names point at the right column and at case-only differences.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap.core.errors import InputFileError
from mocap.core.hints import column_hint, did_you_mean
from mocap.io.calibration import read_dltdv_coefficients, read_object
from mocap.io.csvdialect import CsvDialect, sniff
from mocap.io.markers3d import read_markers3d
from mocap.io.points2d import read_points2d
from mocap.io.results import read_result_table
from mocap.io.sar import read_sar_samples

# ----------------------------------------------------------------- the normal files

POINTS2D = """frame,camera,marker,u_px,v_px
0,cam1,T1,649.696484,100.5
0,cam2,T1,-12.25,1e-05
0,cam1,T2,0.000125,1023.875
1,cam1,T1,,
1,cam2,T1,650,101.125
"""

XYPTS = """pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y
649.696484,100.5,320.25,240.75
NaN,NaN,321.5,241.0
650.125,-0.5,322,242.0625
"""

OBJECT = """marker,x_m,y_m,z_m
P1,0,0,0
P2,1.0,0,0
P3,0,1.25,0
P4,0,0,0.5
P5,1,1,0
P6,0.333333,0.5,1
"""

MARKERS3D = """frame,time_s,marker,x_m,y_m,z_m,residual_px,n_cameras
0,0.00,T1,0.1,0.2,0.3,0.5,3
0,0.00,T2,0.4,0.5,-0.6,0.25,2
1,0.01,T1,0.11,0.21,0.31,,3
1,0.01,T2,0.41,0.51,-0.61,0.3,4
2,0.02,T1,0.12,0.22,0.32,0.125,3
2,0.02,T2,0.42,0.52,-0.62,1.5e-3,2
"""

SAR = """ax_m,ay_m,az_m,bx_m,by_m,bz_m,fx_n,fy_n,fz_n
0.1,0.2,0.3,0.0,0.5,0.0,1.25,-9.81,0.5
0.15,0.25,0.35,0.0,0.5,0.0,1.5,-9.75,0.25
"""

RESULT = """frame,time_s,s3_m,tau_phi1_nm
0,0.0,0.1,1.5
1,0.01,0.105,-1.25
2,0.02,0.11,
"""

DLTDV = "\n".join(f"{1000.5 * (i + 1):.6g},{-0.00125 * (i + 3):.6g},{12.75 - i:.6g}" for i in range(11)) + "\n"


def _cameras(path):
    return read_dltdv_coefficients(path)


READERS = {
    "points2d.csv": (POINTS2D, read_points2d),
    "xypts.csv": (XYPTS, read_points2d),
    "object.csv": (OBJECT, read_object),
    "markers3d.csv": (MARKERS3D, read_markers3d),
    "sar_samples.csv": (SAR, read_sar_samples),
    "joints.csv": (RESULT, read_result_table),
    "coefs.csv": (DLTDV, _cameras),
}

# ----------------------------------------------------------------- the dialects

_DECIMAL = re.compile(r"[-+]?\d*\.\d+(?:[eE][-+]?\d+)?")


def rewrite(text, *, sep=",", decimal=".", quote_all=False, bom=False, crlf=False, excel_pad=0,
            encoding="utf-8", newline=None) -> bytes:
    """The table of comma-separated ``text`` written in another dialect by the csv module."""
    rows = list(csv.reader(io.StringIO(text)))
    out = io.StringIO()
    end = newline or ("\r\n" if crlf else "\n")
    writer = csv.writer(out, delimiter=sep, lineterminator=end,
                        quoting=csv.QUOTE_ALL if quote_all else csv.QUOTE_MINIMAL)
    width = max(len(r) for r in rows)
    for row in rows:
        if decimal == ",":
            row = [c.replace(".", ",") if _DECIMAL.fullmatch(c) else c for c in row]
        writer.writerow(row + [""] * excel_pad)
    if excel_pad:                                   # Excel's empty rows below the table
        for _ in range(2):
            out.write(sep * (width + excel_pad - 1) + end)
    data = out.getvalue().encode(encoding)
    return (b"\xef\xbb\xbf" + data) if bom else data


DIALECTS = {
    "semicolon": dict(sep=";"),
    "semicolon, decimal commas (European Excel)": dict(sep=";", decimal=","),
    "semicolon, quoted decimal commas": dict(sep=";", decimal=",", quote_all=True),
    "tab": dict(sep="\t"),
    "tab, decimal commas": dict(sep="\t", decimal=","),
    "comma, quoted decimal commas (LibreOffice, Sheets)": dict(sep=",", decimal=","),
    "byte-order mark (CSV UTF-8)": dict(bom=True),
    "CRLF": dict(crlf=True),
    "European Excel whole: BOM, CRLF, ;;; columns and rows": dict(sep=";", decimal=",", bom=True, crlf=True,
                                                                  excel_pad=3),
    "UTF-16 tab (Unicode Text)": dict(sep="\t", encoding="utf-16", crlf=True),
    "CR only (Excel for Mac 2011)": dict(sep=";", decimal=",", newline="\r"),
}


def assert_same(a, b, where="value"):
    """Equal values, NaN equal to NaN, exactly (no tolerance)."""
    if isinstance(a, pd.DataFrame):
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b)
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype == b.dtype, where
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


@pytest.mark.parametrize("dialect", list(DIALECTS))
@pytest.mark.parametrize("name", list(READERS))
def test_every_reader_gives_the_comma_file_values_in_every_dialect(tmp_path, name, dialect):
    text, read = READERS[name]
    (tmp_path / "normal").mkdir()
    (tmp_path / "other").mkdir()
    normal = tmp_path / "normal" / name
    normal.write_text(text)
    other = tmp_path / "other" / name
    other.write_bytes(rewrite(text, **DIALECTS[dialect]))
    before = other.read_bytes()
    assert_same(read(normal), read(other))
    assert other.read_bytes() == before                      # inputs are never modified


def test_the_normal_files_hold_the_values_written(tmp_path):
    """The reference reads are right in themselves, not only equal to each other."""
    p = tmp_path / "points2d.csv"
    p.write_bytes(rewrite(POINTS2D, sep=";", decimal=",", bom=True, crlf=True, excel_pad=3))
    obs = read_points2d(p)
    assert obs.cameras == ("cam1", "cam2") and obs.markers == ("T1", "T2")
    assert obs.uv[0, 0, 0].tolist() == [649.696484, 100.5]
    assert obs.uv[1, 0, 0].tolist() == [-12.25, 1e-05]
    assert obs.uv[0, 0, 1].tolist() == [0.000125, 1023.875]
    assert np.isnan(obs.uv[0, 1, 0]).all() and obs.uv[1, 1, 0].tolist() == [650.0, 101.125]
    q = tmp_path / "coefs.csv"
    q.write_bytes(rewrite(DLTDV, sep=";", decimal=","))
    assert ";" in q.read_text() and "1000,5" in q.read_text()
    dlt = read_dltdv_coefficients(q)
    assert dlt.shape == (3, 11) and dlt[0, 0] == 1000.5 and dlt[1, 10] == float(f"{-0.00125 * 13:.6g}")


@pytest.mark.parametrize("data, header, expected", [
    (b"frame;camera;marker;u_px;v_px\n0;cam1;T1;649,696484;100,5\n", True, CsvDialect(";", ",")),
    (b"frame;camera;marker;u_px;v_px\n0;cam1;T1;649.696484;100.5\n", True, CsvDialect(";", ".")),
    (b'frame,camera,marker,u_px,v_px\n0,cam1,T1,"649,696484","100,5"\n', True, CsvDialect(",", ",")),
    (b"a\tb\n1,5\t2,5\n", True, CsvDialect("\t", ",")),
    (b"1,5;2,5\n3,5;4,5\n", False, CsvDialect(";", ",")),                # not three columns
    (b"1.5,2.5\n3.5,4.5\n", False, CsvDialect(",", ".")),
    (b"marker\nP1\n", True, CsvDialect(",", ".")),                       # one column
    # a marker named "1,5" among decimal points: the points win
    (b'marker,x_m,y_m\n"1,5",0.5,0.25\n"2,5",1.5,1.25\n', True, CsvDialect(",", ".")),
])
def test_sniff(data, header, expected):
    assert sniff(data, header=header) == expected


# ----------------------------------------------------------------- refusals


def _error(path, read=read_points2d):
    with pytest.raises(InputFileError) as exc:
        read(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_unquoted_decimal_commas_between_commas_are_refused_naming_row_and_count(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,649,696484,100,5\n0,cam2,T1,12,25,1,5\n")
    msg = _error(p)
    assert "row 2" in msg and "7 values, expected 5 as in the header 'frame,camera,marker,u_px,v_px'" in msg
    assert "'649,696484' reads as two values" in msg and "decimal commas" in msg


def test_a_later_row_split_by_a_decimal_comma_is_refused_at_that_row(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame,camera,marker,u_px,v_px\n0,cam1,T1,650,100\n0,cam2,T1,12,25,100,5\n")
    msg = _error(p)
    assert "row 3" in msg and "7 values, expected 5" in msg and "'12,25' reads as two values" in msg


def test_object_file_with_unquoted_decimal_commas_is_refused(tmp_path):
    p = tmp_path / "object.csv"
    p.write_text("marker,x_m,y_m,z_m\nP1,0,5,0,0\nP2,1,0,0\n")
    msg = _error(p, read_object)
    assert "row 2" in msg and "5 values, expected 4" in msg


def test_trailing_separators_the_header_lacks_are_named(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame;camera;marker;u_px;v_px\n0;cam1;T1;1,5;2,5;;\n0;cam2;T1;3,5;4,5;;\n")
    msg = _error(p)
    assert "row 2" in msg and "7 values, expected 5" in msg and "ends with empty cells" in msg


def test_a_decimal_point_among_decimal_commas_is_ambiguous(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame;camera;marker;u_px;v_px\n0;cam1;T1;649,69;100,5\n0;cam2;T1;12.5;1,5\n1;cam1;T1;1,25;2,5\n")
    msg = _error(p)
    assert "row 3" in msg and "field 'u_px'" in msg and "'12.5' is not a number" in msg
    assert "decimal point" in msg and "decimal commas" in msg


def test_a_quoted_decimal_comma_among_decimal_points_is_named(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text('frame,camera,marker,u_px,v_px\n0,cam1,T1,649.69,100.5\n0,cam2,T1,"12,5",1.5\n'
                 "1,cam1,T1,1.25,2.5\n")
    msg = _error(p)
    assert "row 3" in msg and "field 'u_px'" in msg and "'12,5' is not a number (a decimal comma" in msg
    assert "write 12.5" in msg


def test_thousands_separators_are_named(tmp_path):
    p = tmp_path / "object.csv"
    p.write_text('marker,x_m,y_m,z_m\nP1,"1,234.5",0,0\nP2,1.5,0,0\nP3,0.5,0.25,0\n')
    msg = _error(p, read_object)
    assert "row 2" in msg and "field 'x_m'" in msg and "thousands separators" in msg


def test_a_file_that_is_not_utf8_names_the_row_and_what_to_save(tmp_path):
    p = tmp_path / "object.csv"
    p.write_bytes("marker;x_m;y_m;z_m\nP1;0;0;0\nT\u00e9te;1;0;0\n".encode("cp1252"))
    msg = _error(p, read_object)
    assert "row 3" in msg and "not UTF-8 text (byte 0xe9)" in msg and "CSV UTF-8" in msg


def test_dltdv_coefficients_in_european_excel_and_refused_short_row(tmp_path):
    p = tmp_path / "coefs.csv"
    lines = rewrite(DLTDV, sep=";", decimal=",").decode().splitlines()
    lines[4] = lines[4].rsplit(";", 1)[0]
    p.write_text("\n".join(lines) + "\n")
    msg = _error(p, read_dltdv_coefficients)
    assert "row 5" in msg and "2 values, expected 3 like row 1" in msg


# ----------------------------------------------------------------- hints


def test_pixel_columns_named_x_y_get_the_renaming_not_y_for_u(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame,camera,marker,x_px,y_px\n0,cam1,T1,1.5,2.5\n")
    msg = _error(p)
    assert "field 'u_px'" in msg
    assert "x_px -> u_px" in msg and "y_px -> v_px" in msg and "pixel columns" in msg
    assert "found 'y_px'" not in msg and "y_px -> u_px" not in msg


def test_the_same_hint_for_a_semicolon_file(tmp_path):
    p = tmp_path / "points2d.csv"
    p.write_text("frame;camera;marker;x_px;y_px\n0;cam1;T1;1,5;2,5\n")
    msg = _error(p)
    assert "field 'u_px'" in msg and "x_px -> u_px" in msg and "found 'y_px'" not in msg


@pytest.mark.parametrize("name, header, field, found", [
    ("points2d.csv", "frame,Camera,marker,u_px,v_px", "camera", "Camera"),
    ("points2d.csv", "frame,camera,MARKER,u_px,v_px", "marker", "MARKER"),
    ("object.csv", "Marker,x_m,y_m,z_m", "marker", "Marker"),
    ("markers3d.csv", "frame,time_s,marker,X_m,y_m,z_m", "x_m", "X_m"),
])
def test_case_only_column_differences_say_so(tmp_path, name, header, field, found):
    read = {"points2d.csv": read_points2d, "object.csv": read_object, "markers3d.csv": read_markers3d}[name]
    p = tmp_path / name
    n = header.count(",")
    p.write_text(header + "\n" + ",".join(["0"] + ["1"] * n) + "\n")
    msg = _error(p, read)
    assert f"field '{field}'" in msg
    assert f"(found '{found}': did you mean '{field}'? column names are case-sensitive)" in msg


def test_column_hint_pairs_only_equal_counts():
    expected = ["frame", "camera", "marker", "u_px", "v_px"]
    # three pixel columns for two missing: no pairing, the nearest by spelling
    hint = column_hint("u_px", ["frame", "camera", "marker", "x_px", "y_px", "w_px"], expected,
                       missing=["u_px", "v_px"])
    assert "->" not in hint
    # one missing: the single stray column of the unit is offered as before
    assert column_hint("u_px", ["frame", "camera", "marker", "x_px", "v_px"], expected,
                       missing=["u_px"]) == " (found 'x_px': misspelt?)"


def test_did_you_mean_prefers_a_case_only_difference():
    # difflib alone gives nothing for CAM1 vs cam1 (one character in common)
    assert did_you_mean("CAM1", ["cam2", "cam1", "cam3"]) == " (did you mean 'cam1'? names are case-sensitive)"
    assert did_you_mean("Cam1", ["cam1", "cam2"]) == " (did you mean 'cam1'? names are case-sensitive)"
    assert did_you_mean("cam9x", ["top", "side"]) == ""


def test_camera_named_Cam1_against_calibration_cam1(tmp_path):
    from mocap.io.calibration import write_dltdv_coefficients
    from mocap.pipeline.steps_camera import load_trial_cameras
    from helpers import four_cameras

    coefs = tmp_path / "coefs.csv"
    write_dltdv_coefficients(coefs, four_cameras()[0][:3])
    cfg = SimpleNamespace(calibration=coefs, dltdv_cameras=None, image_height_px=None)
    points = tmp_path / "points2d.csv"
    with pytest.raises(InputFileError) as exc:
        load_trial_cameras(cfg, ["Cam1", "cam2"], points_path=points)
    msg = str(exc.value)
    assert "camera 'Cam1' is not in the calibration" in msg and "did you mean 'cam1'?" in msg
    assert "field 'camera'" in msg and str(points) in msg


def test_marker_named_p1_against_object_P1(tmp_path):
    from mocap.pipeline.steps_camera import _calibration_inputs

    (tmp_path / "object.csv").write_text(OBJECT)
    (tmp_path / "points2d.csv").write_text("camera,marker,u_px,v_px\ncam1,p1,1.5,2.5\ncam2,P2,3.5,4.5\n")
    with pytest.raises(InputFileError) as exc:
        _calibration_inputs(tmp_path, None, None, None)
    msg = str(exc.value)
    assert "marker 'p1' is not in the object file" in msg and "did you mean 'P1'?" in msg


# ----------------------------------------------------------------- one helper for all


def test_every_csv_reader_of_mocap_io_goes_through_the_dialect_helper():
    """No CSV parsing in mocap/io outside csvdialect.py: no pandas.read_csv, no csv reader."""
    root = Path(__file__).resolve().parents[2] / "mocap" / "io"
    offenders = []
    for path in sorted(root.glob("*.py")):
        if path.name == "csvdialect.py":
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            code = line.split("#", 1)[0]
            if re.search(r"read_csv\(|csv\.reader\(|csv\.DictReader\(", code):
                offenders.append(f"{path.name}:{i}: {line.strip()}")
    assert not offenders, offenders


def test_an_all_numeric_file_with_unquoted_decimal_commas_is_not_read_shifted(tmp_path):
    """On main this xypts.csv was read without an error, every row's first cells taken for
    an index: cam1 got (320, 5) for (649.5, 100.25). Seen failing first."""
    p = tmp_path / "xypts.csv"
    p.write_text("pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n649,5,100,25,320,5,240,75\n650,5,101,25,321,5,241,75\n")
    msg = _error(p)
    assert "row 2" in msg and "8 values, expected 4" in msg and "'649,5' reads as two values" in msg


# ----------------------------------------------------------------- random tables


_NUMBER = st.floats(min_value=-1e7, max_value=1e7, allow_nan=False, allow_infinity=False).map(repr)


@settings(max_examples=40, deadline=None, derandomize=True, database=None)
@given(u=st.lists(st.one_of(_NUMBER, st.just("")), min_size=1, max_size=12), data=st.data(),
       dialect=st.sampled_from(sorted(DIALECTS)))
def test_random_points2d_tables_read_alike_in_every_dialect(tmp_path_factory, u, data, dialect):
    v = [("" if x == "" else data.draw(_NUMBER)) for x in u]          # both empty or both given
    rows = [f"{i // 2},cam{i % 2 + 1},T1,{a},{b}" for i, (a, b) in enumerate(zip(u, v))]
    text = "frame,camera,marker,u_px,v_px\n" + "\n".join(rows) + "\n"
    d = tmp_path_factory.mktemp("random")
    (d / "a").mkdir()
    (d / "b").mkdir()
    (d / "a" / "points2d.csv").write_text(text)
    (d / "b" / "points2d.csv").write_bytes(rewrite(text, **DIALECTS[dialect]))
    normal = read_points2d(d / "a" / "points2d.csv")
    assert_same(normal, read_points2d(d / "b" / "points2d.csv"))
    given_u = [float(x) for x in u if x != ""]
    assert sorted(normal.uv[..., 0][np.isfinite(normal.uv[..., 0])].tolist()) == sorted(given_u)


# ----------------------------------------------------------------- end to end


def test_mocap_calibrate_on_a_calibration_folder_saved_by_european_excel(copy_trial):
    """The issue's case: the calibration folder's CSV files saved by European Excel (';',
    decimal commas, BOM, CRLF, ;;; padding) calibrate to the same cameras, exit 0."""
    from helpers import invoke

    from mocap.camera.cameraset import CameraSet

    calib = copy_trial().parent / "calib"
    run = invoke(["calibrate", calib])
    assert run.exit_code == 0, run.output
    reference = CameraSet.load(calib / "calibration.json")
    rewritten = []
    for name in ("object.csv", "points2d.csv"):
        path = calib / name
        if path.is_file():
            path.write_bytes(rewrite(path.read_text(), sep=";", decimal=",", bom=True, crlf=True, excel_pad=3))
            rewritten.append(name)
    assert "points2d.csv" in rewritten
    (calib / "calibration.json").unlink()
    run = invoke(["calibrate", calib])
    assert run.exit_code == 0, run.output
    again = CameraSet.load(calib / "calibration.json")
    assert again.names == reference.names
    np.testing.assert_array_equal(again.dlt, reference.dlt)


def test_quoted_thousands_beside_decimal_points_are_refused_not_read_as_decimals(tmp_path):
    """'"1,024"' in a comma file whose other numbers have decimal points is a thousands
    separator: it was read as 1.024 (two comma cells outvoted one point cell)."""
    from mocap.core.errors import MocapValueError
    from mocap.io.points2d import read_points2d_long

    f = tmp_path / "points2d.csv"
    f.write_text('frame,camera,marker,u_px,v_px\n0,cam1,T1,"1,024",100\n1,cam1,T1,"1,025",700.5\n')
    with pytest.raises(MocapValueError, match="thousands"):
        read_points2d_long(f)
