"""Findings of the fuzz tests (tests/fuzz/), each kept as an explicit test of its minimal input.

Each test names the fuzz test that found it and what happened before the fix; each failed on
the code before its fix (the commit that added it says so).
"""

from __future__ import annotations

import pytest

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
