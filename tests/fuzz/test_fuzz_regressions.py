"""Findings of the fuzz tests (tests/fuzz/), each kept as an explicit test of its minimal input.

Each test names the fuzz test that found it and what happened before the fix; each failed on
the code before its fix (the commit that added it says so).
"""

from __future__ import annotations

import pytest
from fuzzkit import memory_cap  # noqa: F401  (autouse fixture)

from mocap.core.errors import InputFileError


def _refused(read, path, *words):
    """``read(path)`` refuses the file in one line naming it (and ``words``)."""
    with pytest.raises(InputFileError) as exc:
        read(path)
    msg = str(exc.value)
    assert path.name in msg and "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    return msg


def test_calibration_json_not_utf8(tmp_path):
    """test_calibration_json: the first byte of calibration.json changed to 0x80 (not UTF-8)
    raised UnicodeDecodeError from ``CameraSet.load``."""
    from mocap.camera.cameraset import CameraSet

    path = tmp_path / "calibration.json"
    path.write_bytes(b'\x80\n  "format": "mocap.calibration/1",\n  "cameras": []\n}\n')
    _refused(CameraSet.load, path, "UTF-8")


def test_dltdv_coefficients_not_utf8(tmp_path):
    """test_dltdv_coefficients: a DLTdv coefficient CSV whose first byte is 0x80 raised
    UnicodeDecodeError from ``CameraSet.load`` / ``read_dltdv_coefficients``."""
    from mocap.camera.cameraset import CameraSet
    from mocap.io.calibration import read_dltdv_coefficients

    path = tmp_path / "coefs.csv"
    path.write_bytes(b"\x8000,400\n0,0\n160,160\n420,220\n0,0\n400,400\n120,120\n240,240\n0,0\n0,0\n0.5,0.5\n")
    _refused(CameraSet.load, path, "UTF-8")
    _refused(read_dltdv_coefficients, path, "UTF-8")


def test_xypts_huge_point_number(tmp_path):
    """test_xypts: ``pt1_cam1_X`` changed to ``pt99999999_cam1_X`` made read_xypts allocate
    (99999999, 12, 3, 2) floats (53.6 GiB: MemoryError, or the machine's memory filled) before
    it found the columns missing. Now refused before any allocation, naming the first column
    that a point numbered so would need."""
    from mocap.io.points2d import read_points2d

    path = tmp_path / "xypts.csv"
    path.write_text("pt99999999_cam1_X,pt1_cam1_Y\n1.0,2.0\n")
    _refused(read_points2d, path, "pt2_cam1_X", "missing column")


def test_xypts_point_zero(tmp_path):
    """Found while fixing the above: points and cameras are numbered from 1 (``pt0_cam1_X``
    went to the last point's slot, or raised IndexError when it was the only point)."""
    from mocap.io.points2d import read_points2d

    path = tmp_path / "xypts.csv"
    path.write_text("pt0_cam1_X,pt0_cam1_Y\n1.0,2.0\n")
    _refused(read_points2d, path, "pt0_cam1_X", "from 1")


@pytest.mark.parametrize("name", ["NA", "None", "null", "nan", "N/A"])
def test_names_that_look_missing_round_trip(tmp_path, name):
    """test_markers3d_csv_round_trip, test_points2d_round_trip, test_object_round_trip: a
    marker or camera named ``NA`` (or None, null, nan, N/A) was written, then read back as
    a missing value: "empty value, expected a name". Names are text: read as written."""
    import numpy as np

    from mocap.core.types import Markers3D, Observations2D
    from mocap.io.calibration import read_object, write_object
    from mocap.io.markers3d import read_markers3d, write_markers3d
    from mocap.io.points2d import read_points2d, write_points2d

    m = Markers3D(np.array([0]), np.array([0.0]), (name,), np.zeros((1, 1, 3)), np.full((1, 1), np.nan),
                  np.zeros((1, 1), np.int64))
    write_markers3d(tmp_path / "markers3d.csv", m)
    assert read_markers3d(tmp_path / "markers3d.csv").markers == (name,)
    obs = Observations2D((name, "cam2"), (name,), np.array([0]), np.ones((2, 1, 1, 2)))
    write_points2d(obs, tmp_path / "points2d.csv")
    back = read_points2d(tmp_path / "points2d.csv")
    assert back.cameras == (name, "cam2") and back.markers == (name,)
    write_object(tmp_path / "object.csv", [name], np.zeros((1, 3)))
    assert read_object(tmp_path / "object.csv")[0] == (name,)
    # an empty cell is still no name
    (tmp_path / "empty.csv").write_text("marker,x_m,y_m,z_m\n,0,0,0\n")
    _refused(read_object, tmp_path / "empty.csv", "empty value, expected a name")


def test_object_name_with_comma_round_trip(tmp_path):
    """test_object_round_trip: write_object wrote a marker named ``a,b`` unquoted, and the
    reader silently took ``a`` for an index column: the point came back named ``b``."""
    import numpy as np

    from mocap.io.calibration import read_object, write_object

    write_object(tmp_path / "object.csv", ["a,b", 'say "hi"'], np.arange(6.0).reshape(2, 3))
    names, pts = read_object(tmp_path / "object.csv")
    assert names == ("a,b", 'say "hi"')
    assert np.array_equal(pts, np.arange(6.0).reshape(2, 3))


def test_c3d_non_ascii_label_round_trip(tmp_path):
    """test_c3d_round_trip: a label ``¡`` written by write_c3d (ezc3d stores UTF-8) came back
    as ``Â¡`` (the reader decoded every label as Latin-1). Labels are UTF-8 when they decode
    as UTF-8, else Latin-1 (older files)."""
    import numpy as np

    from mocap.core.types import Markers3D
    from mocap.io.c3d import read_c3d, write_c3d

    names = ("¡", "Ü-marker", "点")
    m = Markers3D(np.arange(2), np.arange(2) / 100.0, names, np.ones((2, 3, 3)), np.full((2, 3), np.nan),
                  np.zeros((2, 3), np.int64))
    write_c3d(tmp_path / "m.c3d", m, rate_hz=100.0)
    assert read_c3d(tmp_path / "m.c3d").markers3d.markers == names


def test_c3d_latin1_label(tmp_path):
    """The other half of the fix above: a label in Latin-1 (not valid UTF-8) still reads."""
    import sys
    from pathlib import Path

    import numpy as np

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
    from c3d_bytes import build_c3d

    from mocap.io.c3d import read_c3d

    path = build_c3d(tmp_path / "l1.c3d", xyz=np.ones((2, 1, 3)), labels=["M1"])
    data = path.read_bytes()
    at = data.index(b"M1", 512)
    path.write_bytes(data[:at] + "é".encode("latin-1") + data[at + 1:])   # "é1", one byte
    assert read_c3d(path).markers3d.markers == ("é1",)


def test_dltdv_coefficients_degenerate_after_origin_flip(tmp_path):
    """test_dltdv_coefficients (profile deep): L9 of camera 1 changed from 0 to 99999999; with
    ``image_height_px`` the converted camera is degenerate, and ``CameraSet.load`` raised the
    camera's MocapValueError without naming the file."""
    from mocap.camera.cameraset import CameraSet

    path = tmp_path / "coefs.csv"
    path.write_bytes(b"400,400\n0,0\n160,160\n420,220\n0,0\n400,400\n120,120\n240,240\n99999999,0\n0,0\n0.5,0.5\n")
    _refused(lambda p: CameraSet.load(p, image_height_px=480.0), path, "describe no camera")


@pytest.mark.parametrize("name", ["00", "01", "1.50", "1e5", "-3"])
def test_names_that_look_like_numbers_round_trip(tmp_path, name):
    """test_points2d_round_trip (profile deep): a marker named ``00`` came back as ``0`` (the
    categorical columns of points2d.csv had their categories inferred as numbers), so
    cameras named ``01``, ``02`` would not have matched their calibration."""
    import numpy as np

    from mocap.core.types import Observations2D
    from mocap.io.points2d import read_points2d, write_points2d

    obs = Observations2D((name, "02"), (name,), np.array([0]), np.ones((2, 1, 1, 2)))
    write_points2d(obs, tmp_path / "points2d.csv")
    back = read_points2d(tmp_path / "points2d.csv")
    assert back.cameras == (name, "02") and back.markers == (name,)


def test_pipeline_stage_name_not_a_string(tmp_path):
    """Found by reading load_pipeline while writing the fuzzer (its mutations do not turn a
    TOML string into a list): ``stage = ["fill"]`` raised TypeError (unhashable type: 'list')."""
    from mocap.pipeline.runner import load_pipeline

    path = tmp_path / "p.toml"
    path.write_text('[[stages]]\nstage = ["fill"]\n')
    _refused(load_pipeline, path, "unknown stage ['fill']")


def _trc_with_header_values(tmp_path, **values):
    """The corpus TRC with some of line 3's header values replaced."""
    from fuzzkit import CORPUS

    lines = (CORPUS / "markers3d.trc").read_text(encoding="utf-8").split("\n")
    keys, vals = lines[1].split("\t"), lines[2].split("\t")
    for k, v in values.items():
        vals[keys.index(k)] = v
    lines[2] = "\t".join(vals)
    path = tmp_path / "markers3d.trc"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def test_trc_num_markers_inf(tmp_path):
    """test_markers3d_trc (profile deep): NumMarkers ``3`` changed to ``inf`` raised
    OverflowError (cannot convert float infinity to integer) from read_trc."""
    from mocap.io.opensim import read_trc

    _refused(read_trc, _trc_with_header_values(tmp_path, NumMarkers="inf"), "NumMarkers must be numbers")


def test_trc_num_frames_not_a_number(tmp_path):
    """Found by reading read_trc beside the finding above: a NumFrames of ``²`` (a digit to
    str.isdigit, not to float) raised ValueError; ``inf`` would have raised OverflowError.
    NumFrames is only compared with the rows, so the file reads (without the warning)."""
    import warnings

    from mocap.io.opensim import read_trc

    for value in ("²", "inf", "1e999"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            trc = read_trc(_trc_with_header_values(tmp_path, NumFrames=value))
        assert trc.markers3d.points_m.shape[:2] == (12, 3)


def test_memory_cap_is_on():
    """The guard of fuzzkit.memory_cap is active in these modules (Linux): the 53.6 GiB of the
    xypts finding above fail as a MemoryError, not by filling the machine."""
    resource = pytest.importorskip("resource")
    import numpy as np

    if not open("/proc/self/status").read().count("VmSize"):
        pytest.skip("no /proc/self/status")
    assert resource.getrlimit(resource.RLIMIT_AS)[0] != resource.RLIM_INFINITY
    with pytest.raises(MemoryError):
        np.full((99999999, 12, 3, 2), np.nan)
