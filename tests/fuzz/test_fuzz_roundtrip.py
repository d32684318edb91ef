"""Writer -> reader round trips for random valid tables: what a writer of mocap writes, the
reader of the same format reads back to the written precision (names, frames, times, values,
gaps), for random sizes, names (spaces, commas, quotes, non-ASCII letters, words that look
like numbers or like "missing") and values."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
from hypothesis import assume, given
from hypothesis import strategies as st

from fuzzkit import memory_cap  # noqa: F401  (autouse fixture)
from fuzzkit import ROUND_TRIP

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "io"))
from c3d_bytes import DEC, INTEL, MIPS, build_c3d  # noqa: E402

#: Names users give markers and cameras, and names that other programs' habits make tricky.
TRICKY = ["T1", "T2", "tip", "cam 1", "Derrick:RSHO", "r should", "LASI", "a,b", 'say "hi"', "it's", "Ü-marker",
          "1", "0.5", "-3", "1e5", "NA", "None", "nan", "null", "N/A", "#1", "x;y", "[0]", "ß", "点"]


def _name():
    free = st.text(alphabet=st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp", "Co", "Cn")),
                   min_size=1, max_size=10).map(str.strip).filter(bool)
    return st.one_of(st.sampled_from(TRICKY), free)


def names(n_min=1, n_max=4, ascii_only=False):
    one = st.from_regex(r"[A-Za-z][A-Za-z0-9_ :\-]{0,9}", fullmatch=True).map(str.strip).filter(bool) \
        if ascii_only else _name()
    return st.lists(one, min_size=n_min, max_size=n_max, unique=True)


RATES = st.sampled_from([25.0, 29.97, 30.0, 50.0, 59.94, 60.0, 100.0, 120.0, 200.0, 240.0, 250.0, 500.0, 1000.0])


@st.composite
def markers3d_tables(draw, *, max_frames=12, names_strategy=None, coords=None):
    """(Markers3D, rate): frames f0..f0+T-1 at ``rate``, gaps (all three coordinates NaN)."""
    from mocap.core.types import Markers3D

    mk = draw(names_strategy or names())
    T, M = draw(st.integers(1, max_frames)), len(mk)
    rate = draw(RATES)
    f0 = draw(st.integers(0, 5000))
    coords = st.floats(-10.0, 10.0, allow_nan=False) if coords is None else coords
    pts = np.array(draw(st.lists(coords, min_size=T * M * 3, max_size=T * M * 3)), float).reshape(T, M, 3)
    gap = np.array(draw(st.lists(st.booleans(), min_size=T * M, max_size=T * M))).reshape(T, M)
    pts[gap] = np.nan
    res = np.array(draw(st.lists(st.one_of(st.just(math.nan), st.floats(0.0, 50.0)), min_size=T * M,
                                 max_size=T * M))).reshape(T, M)
    ncam = np.array(draw(st.lists(st.integers(-1, 8), min_size=T * M, max_size=T * M)), np.int64).reshape(T, M)
    frames = np.arange(f0, f0 + T)
    return Markers3D(frames, frames / rate, tuple(mk), pts, res, ncam), rate


def _nan_close(a, b, atol, rtol=0.0):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, (a.shape, b.shape)
    assert np.array_equal(np.isnan(a), np.isnan(b))
    ok = ~np.isnan(a)
    np.testing.assert_allclose(a[ok], b[ok], atol=atol, rtol=rtol)


# --------------------------------------------------------------------------------------
@ROUND_TRIP
@given(data=st.data())
def test_points2d_round_trip(tmp_path, data):
    from mocap.core.types import Observations2D
    from mocap.io.points2d import read_points2d, write_points2d

    cams, mks = data.draw(names(1, 3), label="cameras"), data.draw(names(1, 4), label="markers")
    C, M, T = len(cams), len(mks), data.draw(st.integers(1, 6))
    f0 = data.draw(st.integers(0, 10000))
    uv = np.array(data.draw(st.lists(st.floats(-5000.0, 5000.0), min_size=C * T * M * 2, max_size=C * T * M * 2)))
    uv = uv.reshape(C, T, M, 2)
    seen = np.array(data.draw(st.lists(st.booleans(), min_size=C * T * M, max_size=C * T * M))).reshape(C, T, M)
    assume(seen.any())
    uv[~seen] = np.nan
    obs = Observations2D(tuple(cams), tuple(mks), np.arange(f0, f0 + T), uv)
    path = tmp_path / "points2d.csv"
    write_points2d(obs, path)
    back = read_points2d(path, require_frame=True)
    assert int(back.seen.sum()) == int(seen.sum())
    for c, t, m in zip(*np.nonzero(seen)):
        got = back.uv[back.cameras.index(cams[c]), list(back.frames).index(f0 + t), back.markers.index(mks[m])]
        np.testing.assert_allclose(got, uv[c, t, m], atol=5e-5 + 1e-12 * 5000)   # written with 4 decimals


@ROUND_TRIP
@given(table=markers3d_tables(), with_sd=st.booleans())
def test_markers3d_csv_round_trip(tmp_path, table, with_sd):
    from dataclasses import replace

    from mocap.io.markers3d import read_markers3d, read_markers3d_input, write_markers3d

    m, rate = table
    if with_sd:
        sd = np.where(np.isfinite(m.points_m), np.abs(m.points_m) * 1e-3 + 1e-5, np.nan)
        cov = np.zeros(m.points_m.shape + (3,))
        cov[..., [0, 1, 2], [0, 1, 2]] = sd ** 2
        cov[~np.isfinite(sd).all(axis=-1)] = np.nan
        m = replace(m, covariance_m2=cov)
    path = tmp_path / "markers3d.csv"
    write_markers3d(path, m)
    back = read_markers3d(path)
    assert back.markers == m.markers
    assert np.array_equal(back.frames, m.frames)
    _nan_close(back.time_s, m.time_s, atol=5e-7 + 1e-9)                 # %.6f
    _nan_close(back.points_m, m.points_m, atol=5e-7 + 1e-9)
    _nan_close(back.residual_px, m.residual_px, atol=5e-7 + 1e-9)
    assert np.array_equal(back.n_cameras, m.n_cameras)
    if with_sd:
        _nan_close(back.sd_m, m.sd_m, atol=0.0, rtol=5e-3)             # 3 significant digits
    else:
        assert back.covariance_m2 is None
    _, got_rate = read_markers3d_input(path)
    if len(m.frames) > 1:
        assert abs(got_rate / rate - 1.0) < 1e-6, (got_rate, rate)


@ROUND_TRIP
@given(table=markers3d_tables(coords=st.floats(-5.0, 5.0, allow_nan=False).filter(lambda v: abs(v) > 1e-6)),
       units=st.sampled_from(["mm", "cm", "m"]))
def test_c3d_round_trip(tmp_path, table, units):
    """write_c3d (ezc3d, then the words and scale set) -> read_c3d. A point exactly at the
    origin reads as a gap (C3D's old convention, docs/formats.md), so no coordinate is 0
    (nor so small that float32 makes it 0)."""
    from mocap.io.c3d import read_c3d, write_c3d

    m, rate = table
    path = tmp_path / "markers3d.c3d"
    write_c3d(path, m, rate_hz=rate, units=units)
    back = read_c3d(path)
    assert back.markers3d.markers == m.markers
    assert back.rate_hz == np.float32(rate)
    assert back.units == units
    assert back.first_frame == m.frames[0]
    _nan_close(back.markers3d.points_m, m.points_m, atol=1e-9, rtol=2e-7)   # float32


@ROUND_TRIP
@given(table=markers3d_tables(), units=st.sampled_from(["mm", "m"]))
def test_trc_round_trip(tmp_path, table, units):
    from mocap.io.opensim import read_trc, write_trc

    m, rate = table
    path = tmp_path / "markers3d.trc"
    write_trc(path, m, rate_hz=rate, units=units)
    back = read_trc(path)
    assert back.markers3d.markers == m.markers
    assert np.array_equal(back.markers3d.frames, m.frames)
    assert back.rate_hz == float(f"{rate:.10g}")
    _nan_close(back.markers3d.time_s, m.time_s, atol=5e-10 + 1e-12)
    _nan_close(back.markers3d.points_m, m.points_m, atol=5e-10 + 1e-12)


@ROUND_TRIP
@given(data=st.data())
def test_object_round_trip(tmp_path, data):
    from mocap.io.calibration import read_object, write_object

    mk = data.draw(names(1, 8))
    pts = np.array(data.draw(st.lists(st.floats(-100.0, 100.0), min_size=3 * len(mk), max_size=3 * len(mk))))
    pts = pts.reshape(-1, 3)
    path = tmp_path / "object.csv"
    write_object(path, mk, pts)
    got_names, got = read_object(path)
    assert got_names == tuple(mk)
    np.testing.assert_allclose(got, pts, rtol=1e-8, atol=1e-300)    # 9 significant digits


@st.composite
def camera_sets(draw):
    """A CameraSet of 1-4 pinhole cameras looking at the origin from 1-10 m."""
    from scipy.spatial.transform import Rotation

    from mocap.camera.cameraset import CameraSet
    from mocap.camera.dlt import dlt_from_projection

    cams = draw(names(1, 4))
    dlts = []
    for _ in cams:
        f = draw(st.floats(200.0, 5000.0))
        cx, cy = draw(st.floats(100.0, 2000.0)), draw(st.floats(100.0, 2000.0))
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        R = Rotation.from_rotvec(np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3)))).as_matrix()
        t = np.array([draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0)), draw(st.floats(1.0, 10.0))])
        dlts.append(dlt_from_projection(K @ np.hstack([R, t[:, None]])))
    return CameraSet(tuple(cams), np.stack(dlts))


@ROUND_TRIP
@given(cams=camera_sets())
def test_calibration_json_round_trip(tmp_path, cams):
    from mocap.camera.cameraset import CameraSet

    path = tmp_path / "calibration.json"
    cams.save(path)
    back = CameraSet.load(path)
    assert back.names == cams.names
    assert np.array_equal(back.dlt, cams.dlt)          # JSON keeps every bit of a float


@ROUND_TRIP
@given(cams=camera_sets())
def test_dltdv_coefficients_round_trip(tmp_path, cams):
    from mocap.io.calibration import read_dltdv_coefficients, write_dltdv_coefficients

    path = tmp_path / "coefs.csv"
    write_dltdv_coefficients(path, cams.dlt)
    np.testing.assert_allclose(read_dltdv_coefficients(path), cams.dlt, rtol=1e-11)   # 12 digits


@ROUND_TRIP
@given(data=st.data())
def test_c3d_layouts_round_trip(tmp_path, data):
    """C3D files packed byte by byte from the spec (tests/io/c3d_bytes.py) for a random
    processor type, integer or floating-point storage and number of analog words per frame:
    read_c3d gives back the packed positions and the invalid points as gaps."""
    from mocap.io.c3d import read_c3d

    T, M, A = data.draw(st.integers(1, 20)), data.draw(st.integers(1, 5)), data.draw(st.integers(0, 12))
    processor = data.draw(st.sampled_from([INTEL, DEC, MIPS]))
    scale = data.draw(st.sampled_from([-1.0, -0.1, 0.1, 0.05]))
    steps = np.array(data.draw(st.lists(st.integers(-20000, 20000).filter(bool), min_size=T * M * 3,
                                        max_size=T * M * 3))).reshape(T, M, 3)
    xyz = steps * abs(scale)                            # exact in either storage
    invalid = np.array(data.draw(st.lists(st.booleans(), min_size=T * M, max_size=T * M))).reshape(T, M)
    words = np.where(invalid, -1, (0b11 << 8) | 5)
    xyz[invalid] = 0.0
    analog = np.array(data.draw(st.lists(st.integers(-2000, 2000), min_size=T * A, max_size=T * A))).reshape(T, A)
    labels = data.draw(names(M, M, ascii_only=True))
    path = build_c3d(tmp_path / "layout.c3d", processor=processor, scale=scale, xyz=xyz, words=words,
                     analog=analog, labels=labels, rate=100.0)
    back = read_c3d(path)
    assert back.markers3d.markers == tuple(labels)
    want = np.where(invalid[..., None], np.nan, xyz * 1e-3)
    _nan_close(back.markers3d.points_m, want, atol=1e-12, rtol=1e-6)
