"""A missing column's "misspelt?" hint offers only a column the reader does not expect."""

from __future__ import annotations

import pytest

from mocap.core.errors import InputFileError
from mocap.io.markers3d import read_markers3d
from mocap.io.points2d import read_points2d


def _write(path, header, row):
    path.write_text(header + "\n" + row + "\n")
    return path


POINTS2D = (read_points2d, "points2d.csv", "0,cam1,T1,10.0,20.0", ("u_px", "v_px"))
MARKERS3D = (read_markers3d, "markers3d.csv", "0,0.0,T1,0.1,0.2,0.3", ("x_m", "y_m", "z_m"))


@pytest.mark.parametrize("reader, header, missing, offered", [
    (POINTS2D, "frame,camera,marker,u,v_px", "u_px", "u"),
    (POINTS2D, "frame,camera,marker,u_px,v", "v_px", "v"),
    (POINTS2D, "frame,camera,marker,U_PX,v_px", "u_px", "U_PX"),
    (MARKERS3D, "frame,time_s,marker,X,y_m,z_m", "x_m", "X"),
    (MARKERS3D, "frame,time_s,marker,x_m,y_m,z", "z_m", "z"),
])
def test_hint_names_the_stray_column_and_no_expected_one(tmp_path, reader, header, missing, offered):
    read, name, row, coordinates = reader
    with pytest.raises(InputFileError) as exc:
        read(_write(tmp_path / name, header, row))
    msg = str(exc.value)
    assert f"field '{missing}'" in msg
    hint = (f"(found '{offered}': did you mean '{missing}'? column names are case-sensitive)"
            if offered.lower() == missing else f"(found '{offered}': misspelt?)")
    assert hint in msg
    for present in coordinates:
        if present != missing:
            assert f"found '{present}'" not in msg


def test_points2d_hint_never_offers_an_expected_present_column(tmp_path):
    # u_px is missing and nothing in the file resembles it: v_px is expected and present
    path = _write(tmp_path / "points2d.csv", "frame,camera,marker,v_px", "0,cam1,T1,20.0")
    with pytest.raises(InputFileError) as exc:
        read_points2d(path)
    assert "field 'u_px'" in str(exc.value)
    assert "misspelt" not in str(exc.value)


