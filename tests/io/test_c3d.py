"""C3D reading and writing (mocap.io.c3d), checked against ezc3d's raw view of real files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

ezc3d = pytest.importorskip("ezc3d")

from conftest import client_module, real_data_path  # noqa: E402

from mocap.core.errors import InputFileError, MocapValueError, MocapWarning  # noqa: E402
from mocap.io.c3d import read_c3d, write_c3d, write_c3d_points  # noqa: E402
from mocap.io.markers3d import Markers3D  # noqa: E402


def raw(path):
    """ezc3d's own reading: labels, rate, units, (T, M, 3) points in file units, residuals, masks (T, M, 7)."""
    c = ezc3d.c3d(str(path))
    p = c["parameters"]["POINT"]
    pts = c["data"]["points"][:3].transpose(2, 1, 0)
    res = c["data"]["meta_points"]["residuals"][0].T
    masks = c["data"]["meta_points"]["camera_masks"].transpose(2, 1, 0)
    return dict(labels=list(p["LABELS"]["value"]), rate=float(p["RATE"]["value"][0]), units=p["UNITS"]["value"][0],
                scale=float(p["SCALE"]["value"][0]), pts=pts, res=res, masks=masks,
                first=c["header"]["points"]["first_frame"])


def c3d_package(path):
    """The independent ``c3d`` package's reading (it checks that the header agrees with the
    parameters): (T, M, 5) x, y, z in file units, residual in file units (-1 invalid), camera
    byte (high byte of the word); and its Reader."""
    c3d = client_module("c3d", "pip install c3d, or make install")
    with open(path, "rb") as fh, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No analog data")
        reader = c3d.Reader(fh)
        frames = [p.astype(float) for _, p, _ in reader.read_frames(copy=True, check_nan=False)]
    return np.stack(frames), reader


def camera_bits(byte, n=7):
    """(..., n) bool: bit i of an integer camera byte (camera i + 1)."""
    return ((np.asarray(byte, dtype=np.int64)[..., None] >> np.arange(n)) & 1).astype(bool)


def gaps(valid_1d):
    """[(start, length)] of the runs of False."""
    v = np.asarray(valid_1d, bool)
    d = np.diff(np.concatenate(([1], v.astype(int), [1])))
    starts, stops = np.flatnonzero(d == -1), np.flatnonzero(d == 1)
    return [(int(a), int(b - a)) for a, b in zip(starts, stops)]


def write_raw(path, labels, xyz_units, *, units="mm", rate=100.0, residuals=None, params=None):
    """A C3D written directly with ezc3d (not with mocap): xyz_units (T, M, 3) in file units."""
    T, M = xyz_units.shape[:2]
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    for (name, value) in (params or {}).items():
        c.add_parameter("POINT", name, value)
    data = np.ones((4, M, T))
    data[:3] = xyz_units.transpose(2, 1, 0)
    c["data"]["points"] = data
    if residuals is not None:
        c["data"]["meta_points"] = {"residuals": np.asarray(residuals, float).T[None].copy(),
                                    "camera_masks": np.zeros((7, M, T), bool)}
    c.write(str(path))
    return path


def one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


# --------------------------------------------------------------------------------------
# real files
# --------------------------------------------------------------------------------------
def test_integer_and_float_versions_of_sample01_read_the_same():
    d = real_data_path("c3d-org-samples")
    pi, pr = read_c3d(d / "Sample01_Eb015pi.c3d"), read_c3d(d / "Sample01_Eb015pr.c3d")
    assert pi.point_scale > 0 > pr.point_scale  # integer vs floating-point storage
    mi, mr = pi.markers3d, pr.markers3d
    assert mi.points_m.shape == mr.points_m.shape == (450, 26, 3)
    assert mi.markers == mr.markers and mi.markers[:3] == ("RFT1", "RFT2", "RFT3")  # 48 labels in the file, 26 used
    assert pi.rate_hz == pr.rate_hz == 50.0 and pi.units == "mm" and pi.units_scale == 1e-3
    assert np.array_equal(np.isnan(mi.points_m), np.isnan(mr.points_m))
    # integer coordinates are multiples of POINT:SCALE (mm): they agree to half a step (measured: 1e-4 mm)
    half_step_m = abs(pr.point_scale) / 2 * 1e-3
    assert np.nanmax(np.abs(mi.points_m - mr.points_m)) <= half_step_m
    assert np.array_equal(pi.status, pr.status) and np.allclose(pi.residual, pr.residual)
    assert np.array_equal(pi.camera_masks, pr.camera_masks)
    # gaps listed in PROVENANCE.md; PV2 has an interior gap
    k = mi.markers.index("PV2")
    assert gaps(np.isfinite(mi.points_m[:, k, 0])) == [(343, 12), (403, 47)]
    assert gaps(np.isfinite(mi.points_m[:, mi.markers.index("LFT1"), 0])) == [(0, 25), (445, 5)]
    assert int(np.isnan(mi.points_m[..., 0]).sum()) == 226
    # metres: raw mm / 1000
    r = raw(d / "Sample01_Eb015pr.c3d")
    assert np.allclose(mr.points_m, r["pts"] * 1e-3, equal_nan=True, rtol=0, atol=1e-12)
    assert np.array_equal(mr.frames, np.arange(450)) and np.allclose(mr.time_s[1], 0.02)


@pytest.mark.parametrize("name, file, prefix", [
    ("pyomeca-markers-analogs", "markers_analogs.c3d", "boite:"),
    ("ktk-tennis-serve-gaps", "kinematics_tennis_serve_nan.c3d", "Derrick:"),
])
def test_gaps_agree_with_ezc3d_raw(name, file, prefix):
    path = real_data_path(name) / file
    p, r = read_c3d(path), raw(path)
    m = p.markers3d
    assert list(m.markers) == r["labels"] and m.markers[0].startswith(prefix)  # Subject: prefix kept
    raw_missing = np.isnan(r["pts"]).any(axis=2) | (r["res"] < 0)
    ours_missing = np.isnan(m.points_m).any(axis=2)
    assert np.array_equal(ours_missing, raw_missing)
    assert np.array_equal(p.status == 2, raw_missing)
    raw_gaps = sum(len(gaps(~raw_missing[:, k])) for k in range(raw_missing.shape[1]))
    our_gaps = sum(len(gaps(np.isfinite(m.points_m[:, k, 0]))) for k in range(len(m.markers)))
    assert our_gaps == raw_gaps
    scale = {"mm": 1e-3, "m": 1.0}[r["units"]]
    assert np.allclose(m.points_m, r["pts"] * scale, equal_nan=True, rtol=0, atol=1e-12)
    assert p.rate_hz == r["rate"] and np.array_equal(m.frames, np.arange(m.points_m.shape[0]))


def test_pyomeca_interior_gaps_match_provenance():
    m = read_c3d(real_data_path("pyomeca-markers-analogs") / "markers_analogs.c3d").markers3d
    assert m.points_m.shape == (580, 51, 3)
    T = m.points_m.shape[0]
    interior = {lab: [g for g in gaps(np.isfinite(m.points_m[:, k, 0])) if g[0] > 0 and g[0] + g[1] < T]
                for k, lab in enumerate(m.markers)}
    interior = {k: v for k, v in interior.items() if v}
    assert len(interior) == 13 and sum(map(len, interior.values())) == 34
    assert max(g[1] for v in interior.values() for g in v) == 71
    assert interior["Daphnee:SCAP_CP"] == [(317, 15), (333, 1), (339, 71), (411, 5)]
    # box markers are rigid: a distance in mm-scale metres, about 35.7 mm
    d = np.linalg.norm(m.points_m[:, 0] - m.points_m[:, 1], axis=1)
    assert 0.030 < np.nanmedian(d) < 0.040 and np.nanstd(d) < 0.5e-3


def test_tennis_gaps_are_the_documented_ones_and_the_rest_equals_the_complete_file():
    d = real_data_path("ktk-tennis-serve-gaps")
    full, holes = read_c3d(d / "kinematics_tennis_serve.c3d"), read_c3d(d / "kinematics_tennis_serve_nan.c3d")
    assert holes.units == "m" and holes.units_scale == 1.0
    k = holes.markers3d.markers.index("Derrick:RSHO")
    assert k == 30
    assert gaps(np.isfinite(holes.markers3d.points_m[:, k, 0])) == [
        (134, 14), (192, 4), (331, 8), (373, 13), (498, 23), (549, 7), (660, 42), (735, 12), (862, 11), (917, 11)]
    ok = np.isfinite(holes.markers3d.points_m)
    assert np.array_equal(full.markers3d.points_m[ok], holes.markers3d.points_m[ok])
    assert np.isfinite(full.markers3d.points_m).all()


@pytest.mark.parametrize("name, file", [
    ("pyomeca-markers-analogs", "markers_analogs.c3d"),
    ("c3d-org-samples", "Sample01_Eb015pi.c3d"),  # integer file with residuals > 0 and camera masks
    ("c3d-org-samples", "ezc3d_BTS.c3d"),  # labels with spaces, masks on residual-0 samples
])
def test_round_trip_reread_by_ezc3d_directly(tmp_path, name, file):
    src = real_data_path(name) / file
    p = read_c3d(src)
    out = tmp_path / "copy.c3d"
    write_c3d_points(out, p)
    a, b = raw(src), raw(out)
    used = a["pts"].shape[1]  # Sample01 lists 48 labels for 26 points
    assert b["labels"] == a["labels"][:used] and b["rate"] == a["rate"] and b["units"] == a["units"]
    assert b["first"] == a["first"]
    missing = np.isnan(a["pts"]).any(axis=2) | (a["res"] < 0)
    assert np.array_equal(np.isnan(b["pts"]).any(axis=2), missing)
    # float32 in the file: same values up to float32 rounding of the integer file's scaled values
    assert np.nanmax(np.abs(b["pts"] - a["pts"])) <= 1e-6 * np.nanmax(np.abs(a["pts"]))
    assert np.array_equal(b["res"][~missing], a["res"][~missing])
    assert (b["res"][missing] == -1).all()
    assert np.array_equal(b["masks"][~missing], a["masks"][~missing])
    assert not b["masks"][missing].any()
    # and back through our reader: nothing lost
    q = read_c3d(out)
    assert np.array_equal(q.status, p.status) and q.markers3d.markers == p.markers3d.markers
    assert np.allclose(q.markers3d.points_m, p.markers3d.points_m, equal_nan=True, rtol=1e-6, atol=0)


# --------------------------------------------------------------------------------------
# writing conventions, checked with ezc3d directly
# --------------------------------------------------------------------------------------
def synthetic(T=20, M=3, rate=100.0, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.5, 1.5, size=(T, M, 3))
    frames = np.arange(T)
    return Markers3D(frames, frames / rate, ("Tool:T1", "T2 distal", "tip"), pts,
                     np.full((T, M), np.nan), np.full((T, M), -1))


def test_written_residuals_masks_and_status_follow_the_c3d_conventions(tmp_path):
    m = synthetic()
    T, M = m.points_m.shape[:2]
    status = np.zeros((T, M), int)
    status[3:6, 0] = 1  # filled
    status[10:14, 1] = 2  # missing (coordinates present but flagged)
    pts = m.points_m.copy()
    pts[15, 2] = np.nan  # missing: NaN coordinates, flagged
    status[15, 2] = 2
    m = Markers3D(m.frames, m.time_s, m.markers, pts, m.residual_px, m.n_cameras)
    step = 1 / 12  # mm, Sample01's POINT:SCALE: k * step / step is not always k in floating point
    k = 1 + 4 * np.arange(T * M).reshape(T, M)  # 1 ... 237 steps
    res_m = k * step * 1e-3
    res_m[0, 0] = np.nan  # unknown -> one step
    masks = np.zeros((T, M, 4), bool)
    masks[:, :, 0] = True
    masks[::2, :, 3] = True
    out = tmp_path / "w.c3d"
    write_c3d(out, m, rate_hz=100.0, status=status, camera_masks=masks, residual_m=res_m, point_scale=step)
    r = raw(out)  # ezc3d: labels, rate, units, coordinates, validity
    assert r["labels"] == ["Tool:T1", "T2 distal", "tip"] and r["rate"] == 100.0 and r["units"] == "mm"
    assert r["scale"] == pytest.approx(-step)
    missing = (status == 2) | np.isnan(pts).any(axis=2)
    measured, filled = (status == 0) & ~missing, status == 1
    assert np.isnan(r["pts"][missing]).all() and (r["res"][missing] == -1).all()
    assert np.allclose(r["pts"][~missing], pts[~missing] * 1e3, rtol=1e-6, atol=1e-4)
    # the c3d package: residual = low byte x |POINT:SCALE|, cameras = high byte (c3d.org)
    q, reader = c3d_package(out)
    assert reader.header.scale_factor == reader.point_scale == np.float32(-step)
    res, cams = q[..., 3], q[..., 4].astype(int)
    assert (res[missing] == -1).all() and (res[filled] == 0).all() and (cams[filled] == 0).all()
    expected_res = np.where(np.isnan(res_m), 1, k)[measured] * step  # mm, whole steps, one when unknown
    assert np.allclose(res[measured], expected_res, rtol=1e-5)
    expected_cams = np.zeros((T, M, 7), bool)
    expected_cams[..., :4] = masks
    assert np.array_equal(camera_bits(cams[measured]), expected_cams[measured])
    assert np.allclose(q[..., :3][~missing], pts[~missing] * 1e3, rtol=1e-6, atol=1e-4)
    p = read_c3d(out)
    assert np.array_equal(p.status, np.where(missing, 2, status))
    assert np.array_equal(p.markers3d.n_cameras[measured], masks[measured].sum(axis=1))
    assert (p.markers3d.n_cameras[filled] == -1).all()  # filled: the whole word is 0, no cameras


def test_default_write_metres_and_one_step_residual(tmp_path):
    m = synthetic(seed=1)
    m.points_m[4, 1] = np.nan  # without a status, NaN = missing
    out = tmp_path / "m.c3d"
    write_c3d(out, m, rate_hz=100.0, units="m")
    r = raw(out)
    assert r["units"] == "m"
    assert np.allclose(r["pts"], m.points_m, rtol=1e-6, atol=1e-7, equal_nan=True)
    step = abs(r["scale"])
    assert step == pytest.approx(np.nanmax(np.abs(m.points_m)) / 32000, rel=1e-5)  # the C3D recommendation
    ok = np.isfinite(m.points_m[..., 0])
    q, _ = c3d_package(out)
    assert np.allclose(q[..., 3][ok], step, rtol=1e-5) and q[4, 1, 3] == -1  # > 0: measured points
    assert (q[..., 4][ok] == 0).all()  # no cameras given
    st = read_c3d(out).status
    assert (st[ok] == 0).all() and st[4, 1] == 2


def test_all_zero_coordinates_and_model_outputs(tmp_path):
    xyz = np.full((6, 3, 3), 100.0)
    xyz[2, 0] = 0.0  # invalid by the old convention
    path = write_raw(tmp_path / "z.c3d", ["A", "B", "LKneeAngles"], xyz, params={"ANGLES": ["LKneeAngles"]})
    with pytest.warns(MocapWarning, match="model outputs"):
        p = read_c3d(path)
    assert p.markers3d.markers == ("A", "B") and p.skipped == ("LKneeAngles",)
    assert np.isnan(p.markers3d.points_m[2, 0]).all() and p.status[2, 0] == 2
    assert np.isfinite(p.markers3d.points_m[:, 1]).all()
    assert np.allclose(p.markers3d.points_m[0, 1], 0.1)


def test_cm_units_and_first_frame(tmp_path):
    path = write_raw(tmp_path / "cm.c3d", ["A"], np.full((4, 1, 3), 12.5), units="cm", rate=60.0)
    p = read_c3d(path)
    assert np.allclose(p.markers3d.points_m, 0.125) and p.rate_hz == 60.0
    m = synthetic(T=5)
    m = Markers3D(m.frames + 7, m.time_s, m.markers, m.points_m, m.residual_px, m.n_cameras)
    write_c3d(tmp_path / "f.c3d", m, rate_hz=100.0)
    q = read_c3d(tmp_path / "f.c3d")
    assert raw(tmp_path / "f.c3d")["first"] == 7 and q.first_frame == 7
    assert np.array_equal(q.markers3d.frames, np.arange(5))  # frames from 0 on read (formats.md)


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("cut", ["half", "minus10", "header"])
def test_truncated_c3d_is_a_clear_error(tmp_path, cut):
    src = real_data_path("pyomeca-markers-analogs") / "markers_analogs.c3d"
    data = src.read_bytes()
    n = {"half": len(data) // 2, "minus10": len(data) - 10, "header": 300}[cut]
    bad = tmp_path / "cut.c3d"
    bad.write_bytes(data[:n])
    with pytest.raises(InputFileError) as exc:
        read_c3d(bad)
    msg = one_line(exc)
    assert str(bad) in msg
    assert ("truncated" in msg) or ("not a readable C3D" in msg)


def test_garbage_and_empty_files(tmp_path):
    g = tmp_path / "noise.c3d"
    g.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(InputFileError, match="not a readable C3D") as exc:
        read_c3d(g)
    assert str(g) in one_line(exc)
    e = tmp_path / "empty.c3d"
    e.write_bytes(b"")
    with pytest.raises(InputFileError, match="empty file"):
        read_c3d(e)
    with pytest.raises(InputFileError, match="not found"):
        read_c3d(tmp_path / "absent.c3d")


def test_c3d_without_points(tmp_path):
    c = ezc3d.c3d()
    c["parameters"]["ANALOG"]["RATE"]["value"] = [1000.0]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ["emg"]
    c["data"]["analogs"] = np.zeros((1, 1, 100))
    del c["data"]["rotations"]  # ezc3d cannot write empty rotations without points
    path = tmp_path / "analog_only.c3d"
    c.write(str(path))
    with pytest.raises(InputFileError, match="no 3D points") as exc:
        read_c3d(path)
    assert str(path) in one_line(exc)


def test_duplicate_and_empty_labels_are_renamed_with_one_warning(tmp_path):
    """Vicon/BTS files repeat labels (c3d.org sample06, sample28) and MotionMonitor leaves them
    empty (sample24); ezc3d reads them, so mocap reads them under unique names."""
    xyz = np.arange(5 * 4 * 3, dtype=float).reshape(5, 4, 3) + 1.0
    path = write_raw(tmp_path / "dup.c3d", ["T1", "T2", "T1", "T1"], xyz)
    with pytest.warns(MocapWarning, match="3 'T1' -> 'T1_2', point 4 'T1' -> 'T1_3'") as rec:
        p = read_c3d(path)
    assert len(rec) == 1 and str(path) in str(rec[0].message)
    assert p.markers3d.markers == ("T1", "T2", "T1_2", "T1_3")
    assert np.allclose(p.markers3d.points_m * 1e3, xyz)  # the positions stay with their points
    path = write_raw(tmp_path / "empty.c3d", ["A", "", "point2"], xyz[:, :3])
    with pytest.warns(MocapWarning, match="point 2 '' -> 'point2_1'"):
        assert read_c3d(path).markers3d.markers == ("A", "point2_1", "point2")


def test_unknown_units(tmp_path):
    path = write_raw(tmp_path / "u.c3d", ["A"], np.ones((3, 1, 3)), units="furlong")
    with pytest.raises(InputFileError, match="unknown units 'furlong'"):
        read_c3d(path)


def test_writer_refuses_what_c3d_cannot_hold(tmp_path):
    m = synthetic()
    dup = Markers3D(m.frames, m.time_s, ("A", "B", "A"), m.points_m, m.residual_px, m.n_cameras)
    with pytest.raises(MocapValueError, match="duplicate marker name 'A' at positions 1 and 3"):
        write_c3d(tmp_path / "x.c3d", dup, rate_hz=100.0)
    irregular = Markers3D(m.frames, m.time_s ** 1.5, m.markers, m.points_m, m.residual_px, m.n_cameras)
    with pytest.raises(MocapValueError, match="not evenly spaced"):
        write_c3d(tmp_path / "x.c3d", irregular, rate_hz=100.0)
    pts = m.points_m.copy()
    pts[2, 1] = np.nan
    gap = Markers3D(m.frames, m.time_s, m.markers, pts, m.residual_px, m.n_cameras)
    with pytest.raises(MocapValueError, match="NaN coordinates"):
        write_c3d(tmp_path / "x.c3d", gap, rate_hz=100.0, status=np.zeros((20, 3), int))
    with pytest.raises(MocapValueError, match="7 cameras"):
        write_c3d(tmp_path / "x.c3d", m, rate_hz=100.0, camera_masks=np.zeros((20, 3, 8), bool))
    assert not list(tmp_path.iterdir())  # nothing half-written left behind


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    m = synthetic()
    out = tmp_path / "keep.c3d"
    write_c3d(out, m, rate_hz=100.0)
    before = out.read_bytes()

    def boom(self, path, **kw):
        with open(path, "wb") as fh:
            fh.write(b"partial")
        raise RuntimeError("disk full")

    monkeypatch.setattr(ezc3d.c3d, "write", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_c3d(out, m, rate_hz=100.0, units="m")
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["keep.c3d"]


def test_no_warning_on_clean_real_file():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_c3d(real_data_path("c3d-org-samples") / "ezc3d_BTS.c3d")


# --------------------------------------------------------------------------------------
# the residual / camera word (c3d.org), on files nobody here wrote
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("file", ["Sample01_Eb015pi.c3d", "Sample01_Eb015pr.c3d", "Sample02_pc_real.c3d",
                                  "ezc3d_BTS.c3d"])
def test_residual_word_of_real_files_agrees_with_the_c3d_package(file):
    path = real_data_path("c3d-org-samples") / file
    p = read_c3d(path)
    q, reader = c3d_package(path)
    assert reader.header.scale_factor == reader.point_scale  # these files keep header and parameters in step
    invalid = q[..., 3] < 0
    assert np.array_equal(p.status == 2, invalid)
    ok = ~invalid
    assert np.allclose(p.residual[ok], q[..., 3][ok], rtol=1e-6, atol=0)
    masks = p.camera_masks if p.camera_masks is not None else np.zeros(p.status.shape + (7,), bool)
    assert np.array_equal(masks[ok], camera_bits(q[..., 4][ok].astype(int)))


@pytest.mark.parametrize("file", ["Sample01_Eb015pi.c3d", "Sample01_Eb015pr.c3d", "Sample02_pc_real.c3d"])
def test_measured_points_of_the_c3d_org_samples_were_seen_by_two_cameras_or_more(file):
    """A 3D reconstruction needs two cameras: a reading of the word that puts the mask in the
    right byte finds >= 2 bits on every measured point (the swapped reading finds single bits)."""
    p = read_c3d(real_data_path("c3d-org-samples") / file)
    measured = p.status == 0
    n_cam = p.camera_masks.sum(axis=2)
    assert measured.sum() > 2900 and n_cam[measured].min() == 2
    assert n_cam[measured].max() <= 7
    steps = p.residual[measured] / abs(p.point_scale)
    assert np.allclose(steps, np.round(steps), atol=1e-3) and steps.min() >= 1 and steps.max() <= 255
    # Sample01: the 19 residual-0 (interpolated) samples name no camera, as the spec says
    if file.startswith("Sample01"):
        assert (p.status == 1).sum() == 19 and not p.camera_masks[p.status == 1].any()


def test_round_trip_of_a_real_file_reads_the_same_in_the_c3d_package(tmp_path):
    src = real_data_path("c3d-org-samples") / "Sample01_Eb015pr.c3d"
    out = tmp_path / "copy.c3d"
    write_c3d_points(out, read_c3d(src))
    a, _ = c3d_package(src)
    b, reader = c3d_package(out)
    assert reader.header.scale_factor == reader.point_scale == np.float32(-1 / 12)
    assert np.array_equal(a[..., 3:], b[..., 3:])  # residual and camera byte, word for word
    ok = a[..., 3] >= 0
    assert np.allclose(a[..., :3][ok], b[..., :3][ok], rtol=0, atol=1e-4)


def test_decode_and_encode_the_point_word():
    from mocap.io.c3d import decode_point_words, encode_point_words

    # 0x3E10: cameras 2-6 (high byte 0b0111110), 16 steps; 0x0301: cameras 1-2, 1 step
    res, masks = decode_point_words([0x3E10, 0x0301, 0, -1, np.nan], scale=-0.5)
    assert res.tolist() == [8.0, 0.5, 0.0, -1.0, -1.0]
    assert masks[0].tolist() == [False, True, True, True, True, True, False]
    assert masks[1].tolist() == [True, True, False, False, False, False, False]
    assert not masks[2:].any()
    w = encode_point_words(np.array([[0, 0, 1, 2]]), np.array([[16, 1, 9, 9]]), masks[None, [0, 1, 0, 0]])
    assert w.tolist() == [[0x3E10, 0x0301, 0, -1]]


def test_dec_floats():
    from mocap.io.c3d import dec_to_float

    # DEC F-floating by hand: 1.0 = 0.1b x 2**1 -> word 0x4080, 0x0000; 769 = 0.1100000001b x 2**10
    # -> exponent 138: words 0x4540, 0x4000; both little-endian on disk
    raw = bytes([0x80, 0x40, 0x00, 0x00, 0x40, 0x45, 0x00, 0x40])
    assert dec_to_float(np.frombuffer(raw, np.uint8)).tolist() == [1.0, 769.0]


def test_more_than_65535_frames_are_stated_where_readers_look_and_read_back_whole(tmp_path):
    """A 70,000-frame trial (11.7 min at 100 Hz): the header's 16-bit range cannot hold it,
    so TRIAL:ACTUAL_START_FIELD/END_FIELD and POINT:LONG_FRAMES say it. The ``c3d`` package
    reads every frame (it reads TRIAL:ACTUAL_END_FIELD), and so does read_c3d; ezc3d (which
    trusts the header) reads the first 65535, equal to the written ones."""
    T = 70_000
    t = np.arange(T)
    xyz = np.stack([t * 1e-5, np.sin(t * 1e-3), np.full(T, 0.25)], axis=1)[:, None, :]
    m = Markers3D(t, t / 100.0, ("T1",), xyz, np.zeros((T, 1)), np.full((T, 1), 2))
    path = tmp_path / "long.c3d"
    write_c3d(path, m, rate_hz=100.0, units="mm")

    pts, reader = c3d_package(path)
    assert reader.frame_count == T and pts.shape[0] == T
    np.testing.assert_allclose(pts[:, 0, :3] / 1000.0, xyz[:, 0], atol=1e-6)

    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)     # nothing unannounced, nothing assumed
        ours = read_c3d(path)
    assert ours.markers3d.points_m.shape == (T, 1, 3)
    np.testing.assert_allclose(ours.markers3d.points_m, xyz, atol=1e-6)

    c = raw(path)
    n = c["pts"].shape[0]
    assert n >= 65535
    np.testing.assert_allclose(c["pts"][:65535, 0] / 1000.0, xyz[:65535, 0], atol=1e-6)


def test_a_long_file_written_by_the_c3d_package_is_read_whole_from_trial_actual_end_field(tmp_path):
    """The ``c3d`` package states 70,000 frames in TRIAL:ACTUAL_END_FIELD and POINT:LONG_FRAMES
    (its header says 65535): read_c3d reads all of them, without a warning."""
    c3d = client_module("c3d", "pip install c3d, or make install")
    T = 70_000
    x = np.arange(T, dtype=np.float32)
    writer = c3d.Writer(point_rate=100.0, point_units="mm")
    empty = np.zeros((0, 0), dtype=np.float32)
    frames = [(np.array([[v, 2.0, 3.0, 0.0, 0.0]], dtype=np.float32), empty) for v in x]
    writer.add_frames(frames)
    writer.set_point_labels(["T1"])
    path = tmp_path / "c3d_package_long.c3d"
    with open(path, "wb") as fh:
        writer.write(fh)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MocapWarning)
        ours = read_c3d(path)
    assert ours.markers3d.points_m.shape == (T, 1, 3)
    np.testing.assert_allclose(ours.markers3d.points_m[:, 0, 0], x.astype(float) / 1000.0, rtol=0, atol=1e-12)
